"""Batched screening of line-switch candidates, with the verdict of one-step ``obs.simulate``.

A simulate-based shield judging every single-line disconnection of a step pays one full
grid2op step per line (about 220 ms for icaps' 59 lines). :class:`LineScreen` answers the
same question for about the cost of two simulations: one do-nothing ``obs.simulate`` puts
the observation's simulation backend in exactly the state every one-step simulate starts
from (forecasted injections for t+1, redispatching, ramps, storage, curtailment, planned
maintenance, thermal limits), then one lightsim2grid contingency analysis solves all the
outages on a copy of that grid, and per-candidate AC power flows on copies solve the
reconnections.

The batched numbers are what ``obs.simulate`` would report only when simulate's own step
adds nothing to the power flow. Whenever that is not certain, the candidate is handed to
``obs.simulate`` itself (or :class:`ScreenUnavailable` is raised with ``fallback=False``):

- the do-nothing simulation ended the episode, raised, or tripped a line: no usable base;
- the outcome would trip a protection (hard overflow, or a soft overflow whose counter
  runs out): simulate then cascades and reports the post-cascade state (on case14, outage
  of line 9 overloads line 13 to rho 3.3; simulate trips it and reports 1.7);
- the contingency diverged (simulate starts from another point, it might converge);
- the outage islands buses and the analysis did not keep the island lightsim would keep;
- the line is in maintenance, or the env's rules are not grid2op's default ones.

Values are ``max(rho)`` after the switch. NaN means simulate would flag the action: end
the episode (the outage splits the grid: simulate's power flow fails) or report
``IllegalAction`` in ``info`` (the line is in cooldown; simulate then shows do-nothing's
rho, but the action is not taken). Callers must treat NaN as unsafe. Each call makes one
``obs.simulate`` of its own (plus one per fallback), which counts against any simulate
budget of the env.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation
from grid2op.Rules import PreventReconnection
from lightsim2grid.lightsim2grid_cpp import ContingencyAnalysisCPP
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from hierzoo.simulation import predict, simulate_step

#: relative margin around protection thresholds: a flow this close to a trip is simulated.
TRIP_MARGIN = 1e-6


class ScreenUnavailable(RuntimeError):
    """The batched path cannot vouch for these candidates: ask ``obs.simulate``.

    ``lines`` are the candidates needing simulate; ``partial`` holds the batched answers
    (NaN at ``lines``) in the order of the request.
    """

    def __init__(self, reason: str, lines: Sequence[int], partial: np.ndarray) -> None:
        super().__init__(f"{reason}: lines {list(lines)}")
        self.reason = reason
        self.lines = list(lines)
        self.partial = partial


@dataclass
class ScreenStats:
    """What the last call did: how many candidates were batched and why others were not."""

    batched: int = 0
    simulated: dict[int, str] = field(default_factory=dict)


class LineScreen:
    """Screens single-line disconnections (and reconnections) of one observation in a batch.

    Built once per grid env; every call works on the observation it is given, so the same
    screen serves any episode of that env. ``fallback=True`` answers the candidates the
    batch cannot vouch for with ``obs.simulate``; ``fallback=False`` raises
    :class:`ScreenUnavailable` instead.
    """

    def __init__(self, env: BaseEnv, *, fallback: bool = True) -> None:
        cls = type(env)
        self.fallback = fallback
        self.n_sub = cls.n_sub
        self._action_space = env.action_space
        # under these rules a status change in cooldown is illegal, and one line is allowed
        self._known_rules = (
            isinstance(env._legalActClass, type)
            and issubclass(env._legalActClass, PreventReconnection)
            and env.parameters.MAX_LINE_STATUS_CHANGED >= 1
        )
        self._do_nothing = env.action_space({})
        self._line_or_pos = cls.line_or_pos_topo_vect
        self._line_ex_pos = cls.line_ex_pos_topo_vect
        self._sub_of_pos = np.empty(cls.dim_topo, dtype=int)
        self._sub_of_pos[cls.load_pos_topo_vect] = cls.load_to_subid
        self._sub_of_pos[cls.gen_pos_topo_vect] = cls.gen_to_subid
        self._sub_of_pos[self._line_or_pos] = cls.line_or_to_subid
        self._sub_of_pos[self._line_ex_pos] = cls.line_ex_to_subid
        self._sub_of_pos[cls.storage_pos_topo_vect] = cls.storage_to_subid
        self._injection_pos = np.concatenate(
            [cls.load_pos_topo_vect, cls.gen_pos_topo_vect, cls.storage_pos_topo_vect]
        ).astype(int)
        self.last = ScreenStats()

    # -- public API -------------------------------------------------------------------

    def screen(self, obs: BaseObservation, lines: Sequence[int]) -> np.ndarray:
        """Max rho after disconnecting each of ``lines``, as ``obs.simulate`` (time_step=1)."""
        return self._run(obs, [int(x) for x in lines], reconnect=False)

    def screen_reconnect(self, obs: BaseObservation, lines: Sequence[int]) -> np.ndarray:
        """Max rho after reconnecting each of ``lines`` at the buses grid2op restores."""
        return self._run(obs, [int(x) for x in lines], reconnect=True)

    # -- internals --------------------------------------------------------------------

    def _run(self, obs: BaseObservation, lines: list[int], reconnect: bool) -> np.ndarray:
        self.last = ScreenStats()
        out = np.full(len(lines), np.nan)
        todo: dict[int, str] = {}  # candidate index -> why simulate must answer it
        base_obs, _, done, info = simulate_step(obs, self._do_nothing)
        if done or info["exception"] or (np.asarray(info["disc_lines"]) >= 0).any():
            todo = {i: "no usable do-nothing base" for i in range(len(lines))}
        else:
            # the backend now holds the state one-step simulate works on, solved
            sim_env = obs._obs_env
            ctx = _Base(self, obs, base_obs, sim_env)
            solver = ctx.reconnections if reconnect else ctx.outages
            todo = solver(lines, out)
            self.last.batched = len(lines) - len(todo)
        if todo:
            self._simulate(obs, lines, todo, out, reconnect)
        return out

    def _simulate(
        self,
        obs: BaseObservation,
        lines: list[int],
        todo: dict[int, str],
        out: np.ndarray,
        reconnect: bool,
    ) -> None:
        self.last.simulated = {lines[i]: why for i, why in todo.items()}
        if not self.fallback:
            reason = "; ".join(sorted(set(todo.values())))
            raise ScreenUnavailable(reason, [lines[i] for i in todo], out.copy())
        status = 1 if reconnect else -1
        for i in todo:
            act = self._action_space({"set_line_status": [(lines[i], status)]})
            pred = predict(obs, act)
            out[i] = pred.max_rho if pred.ok else np.nan


class _Base:
    """The solved do-nothing state of one simulate call, and the checks made against it."""

    def __init__(
        self, screen: LineScreen, obs: BaseObservation, base_obs: BaseObservation, sim_env: BaseEnv
    ) -> None:
        self.s = screen
        self.obs = obs
        self.backend = sim_env.backend
        # copies: simulate_step's observation is overwritten by the next simulation
        self.topo = np.array(base_obs.topo_vect, dtype=int)
        self.status = np.array(base_obs.line_status, dtype=bool)
        self.base_rho = float(base_obs.rho.max())
        self.limit = np.asarray(self.backend.get_thermal_limit(), dtype=float)
        self.no_trip = bool(sim_env._no_overflow_disconnection)
        self.hard = np.asarray(sim_env._hard_overflow_threshold, dtype=float)
        self.soft = float(sim_env._parameters.SOFT_OVERFLOW_THRESHOLD)
        # for time_step=1 the simulated counter starts at the observed one
        counter = np.asarray(obs.timestep_protection_engaged, dtype=int)
        self.soft_trips = counter + 1 > np.asarray(sim_env._nb_ts_max_protection_counter)
        # simulate answers a status change in cooldown with IllegalAction in info (unsafe);
        # maintenance and unknown rules are left to simulate itself
        self.cooldown = np.asarray(obs.time_before_cooldown_line) > 0
        self.unsure = np.asarray(obs.time_next_maintenance) == 0
        if not screen._known_rules:
            self.unsure[:] = True
        # global bus of every element (lightsim numbering), -1 when disconnected
        self.bus = np.where(self.topo > 0, screen._sub_of_pos + (self.topo - 1) * screen.n_sub, -1)
        self.used_bus = np.unique(self.bus[self.bus >= 0])
        self.shunt_bus = np.zeros(0, dtype=int)
        if type(self.backend).shunts_data_available:
            sh = np.asarray(self.backend.sh_bus, dtype=int)
            sub = np.asarray(type(self.backend).shunt_to_subid, dtype=int)
            self.shunt_bus = np.where(sh > 0, sub + (sh - 1) * screen.n_sub, -1)
        # lightsim keeps islands as they are (simulate then fails) unless it may disconnect
        self.islands_fail = not bool(getattr(self.backend, "_automatically_disconnect", True))

    def _rho_or_trip(self, amps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Max rho of each solved case (rows of ``amps``); whether simulate's protections
        would surely act on it (a predicted trip: unsafe); whether it is too close to a
        threshold to tell (simulate must answer)."""
        ratio = np.nan_to_num(amps, nan=0.0) / self.limit
        rho = ratio.max(axis=-1)
        if self.no_trip:
            none = np.zeros(rho.shape, dtype=bool)
            return rho, none, none
        hi, lo = 1.0 + TRIP_MARGIN, 1.0 - TRIP_MARGIN
        soft = self.soft_trips
        sure = (ratio > hi * self.hard) | ((ratio > hi * self.soft) & soft)
        maybe = (ratio > lo * self.hard) | ((ratio > lo * self.soft) & soft)
        return rho, sure.any(axis=-1), (maybe & ~sure).any(axis=-1)

    def outages(self, lines: list[int], out: np.ndarray) -> dict[int, str]:
        todo: dict[int, str] = {}
        rows: list[int] = []
        for i, line in enumerate(lines):
            if self.unsure[line]:
                todo[i] = "maintenance or unknown rules"
            elif self.cooldown[line]:
                out[i] = np.nan  # IllegalAction
            elif not self.status[line]:
                out[i] = self.base_rho  # already out: simulate sees do-nothing
            else:
                rows.append(i)
        if not rows:
            return todo
        ca = ContingencyAnalysisCPP(self.backend._grid)
        ca.change_algorithm(self.backend._grid.get_algo_type())
        # solve an outage that cuts off injection-free buses on the rest of the grid, as
        # lightsim does in simulate (it drops the buses outside the main component)
        ca.handle_disconnected_grid = True
        ca.add_multiple_n1(sorted({lines[i] for i in rows}))
        ca.compute(self.backend.V.copy(), self.backend.max_it, self.backend.tol)
        ca.compute_flows()
        row_of = {tuple(c)[0]: r for r, c in enumerate(ca.my_defaults())}
        order = np.array([row_of[lines[i]] for i in rows])
        rho, trip, near = self._rho_or_trip(1e3 * np.asarray(ca.get_flows())[order])
        live = (np.abs(ca.get_voltages()) > 0.0)[order]
        conv = np.asarray(ca.converged_mask(), dtype=bool)[order]
        odd = ~(conv & live[:, self.used_bus].all(axis=1))  # diverged or islanded
        for k, i in enumerate(rows):
            if odd[k]:
                n_islands, kept = self._islands(lines[i], live[k])
                if n_islands > 1 and self.islands_fail:
                    out[i] = np.nan  # simulate's power flow fails on a split grid
                    continue
                if not (conv[k] and kept):
                    todo[i] = "diverged" if not conv[k] else "island handled otherwise"
                    continue
            if near[k]:
                todo[i] = "near a protection threshold"
            elif trip[k]:
                out[i] = np.nan  # simulate would trip a line: a predicted cascade is unsafe
            else:
                out[i] = rho[k]
        return todo

    def reconnections(self, lines: list[int], out: np.ndarray) -> dict[int, str]:
        todo: dict[int, str] = {}
        last = self.backend_last_topo()
        for i, line in enumerate(lines):
            pos = [self.s._line_or_pos[line], self.s._line_ex_pos[line]]
            if self.unsure[line]:
                todo[i] = "maintenance or unknown rules"
                continue
            if self.cooldown[line]:
                out[i] = np.nan  # IllegalAction
                continue
            if self.status[line]:
                out[i] = self.base_rho  # already in: simulate sees do-nothing
                continue
            if (last[pos] < 1).any():
                todo[i] = "no bus to restore"
                continue
            grid = self.backend._grid.copy()
            mask = np.zeros(self.topo.size, dtype=bool)
            mask[pos] = True
            grid.update_topo(mask, last.astype(np.int32))
            v = grid.ac_pf(self.backend.V.copy(), self.backend.max_it, self.backend.tol)
            if v.shape[0] == 0:
                todo[i] = "diverged"
                continue
            amps = 1e3 * np.concatenate(
                [grid.get_line_res1_full()[3], grid.get_trafo_res1_full()[3]]
            )
            rho, trip, near = self._rho_or_trip(amps)
            if near:
                todo[i] = "near a protection threshold"
            elif trip:
                out[i] = np.nan  # a predicted trip is unsafe
            else:
                out[i] = rho
        return todo

    def backend_last_topo(self) -> np.ndarray:
        """Bus of every element at its last connection: where grid2op reconnects a line."""
        return np.asarray(self.obs._obs_env._backend_action.last_topo_registered.values, dtype=int)

    def _islands(self, line: int, live: np.ndarray) -> tuple[int, bool]:
        """Islands of occupied buses once ``line`` is out, and whether the contingency
        analysis kept every occupied bus energised.

        A bus is occupied when a load, generator, storage unit, shunt or line end stays on
        it. lightsim drops an emptied bus, but without automatic disconnection a second
        occupied island (even a lone shunt, case14 sub 8 after a bus split) makes the
        admittance matrix singular and simulate fails.
        """
        s = self.s
        keep = self.status.copy()
        keep[line] = False
        a, b = self.bus[s._line_or_pos][keep], self.bus[s._line_ex_pos][keep]
        graph = coo_matrix((np.ones(a.size), (a, b)), shape=(live.size, live.size))
        _, label = connected_components(graph, directed=False)
        held = np.concatenate([self.bus[s._injection_pos], self.shunt_bus, a, b])
        held = np.unique(held[held >= 0])
        return int(np.unique(label[held]).size), bool(live[held].all())
