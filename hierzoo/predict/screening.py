"""One-step predictions with the verdict of ``obs.simulate``, without paying a simulate each.

A simulate-based shield judging every single-line disconnection of a step pays one full
grid2op step per line (about 65 ms for icaps' 59 lines). :class:`LineScreen` answers the
same questions from one solved **base**: the state every one-step simulate starts from
(t+1 forecast injections, the observed topology and shunts, thermal limits). The base is
built directly in lightsim (:mod:`hierzoo.predict.fastbase`; with redispatching in force, the
productions from grid2op's own redispatch solver, :mod:`hierzoo.predict.dispatch`) when nothing
else in simulate's step could change the power flow, else by one do-nothing
``obs.simulate`` (curtailment, storage, maintenance in play), and is cached per
observation. On it:

- :meth:`LineScreen.screen` solves every single-line outage in one lightsim2grid
  contingency analysis (AC); :meth:`LineScreen.screen_reconnect` one AC solve per
  reconnection;
- :meth:`LineScreen.predict` answers do-nothing, one line switch, a bus split of one
  substation or a redispatch of one generator by one AC solve on a copy, and anything
  else (several generators, redispatch with topology, …) by simulate.

The answers are what ``obs.simulate`` would report only when simulate's own step adds
nothing to the power flow. Whenever that is not certain, the candidate is handed to
``obs.simulate`` itself (or :class:`ScreenUnavailable` is raised with ``fallback=False``):

- the do-nothing simulation ended the episode, raised, or tripped a line: no usable base;
- the outcome would trip a protection (hard overflow, or a soft overflow whose counter
  runs out) or comes within ``TRIP_MARGIN`` of it: simulate then cascades and reports the
  post-cascade state (on case14, outage of line 9 overloads line 13 to rho 3.3; simulate
  trips it and reports 1.7), so a sure trip is unsafe and a near one is simulated;
- the solve diverged (simulate starts from another point, it might converge);
- the outage islands buses and the analysis did not keep the island lightsim would keep;
- the line is in maintenance, or the env's rules are not grid2op's default ones.

Values are ``max(rho)`` after the action. NaN means simulate would flag it: end the
episode (the grid splits into occupied islands: simulate's power flow fails) or report
``IllegalAction`` in ``info`` (line or substation in cooldown; simulate then shows
do-nothing's rho, but the action is not taken). Callers must treat NaN as unsafe.
Agreement with ``obs.simulate`` is tested on case14 and icaps (``tests/test_screening.py``,
``tests/test_fastbase.py``, ``tests/test_batched.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation
from grid2op.Rules import AlwaysLegal, DefaultRules, PreventReconnection
from lightsim2grid.lightsim2grid_cpp import ContingencyAnalysisCPP

from hierzoo.predict.dispatch import REFUSED, next_setpoints
from hierzoo.predict.fastbase import (
    BaseState,
    FastBase,
    fast_base_ineligible,
    fingerprint,
    line_amps,
    results_ok,
    run_ac,
)
from hierzoo.predict.simulation import UNSAFE_RHO, Prediction, predict, simulate_step

#: relative margin around protection thresholds: a flow this close to a trip is simulated.
TRIP_MARGIN = 1e-6


class ScreenUnavailable(RuntimeError):
    """The batched path cannot vouch for these candidates: ask ``obs.simulate``.

    ``lines`` are the candidates needing simulate; ``partial`` holds the batched answers
    (NaN at ``lines``) in the order of the request.
    """

    def __init__(self, reason: str, lines: Sequence[int], partial: np.ndarray) -> None:
        super().__init__(f"{reason}: lines {list(lines)}")
        self.lines = list(lines)
        self.partial = partial


@dataclass
class ScreenStats:
    """What the last call did: how many candidates were batched and why others were not."""

    batched: int = 0
    simulated: dict[int, str] = field(default_factory=dict)


@dataclass
class BaseStats:
    """How the do-nothing bases were obtained since the screen was built."""

    fast: int = 0
    """Built in lightsim directly (:mod:`hierzoo.predict.fastbase`)."""
    simulated: int = 0
    """By one do-nothing ``obs.simulate`` (the fast path was not sure, or the state trips)."""
    reused: int = 0
    """Served from the cache (same observation)."""
    ineligible: dict[str, int] = field(default_factory=dict)
    """Why the fast base was not taken, with how often."""
    predicted: int = 0
    """Actions :meth:`LineScreen.predict` answered from the base."""
    predict_simulated: int = 0
    """Actions it handed to ``obs.simulate``."""


#: Action parts no fast path answers: an action touching one of them is simulated.
_UNANSWERED = ("_modif_inj", "_modif_shunt", "_modif_change_bus", "_modif_change_status",
               "_modif_storage", "_modif_curtailment", "_modif_alarm", "_modif_alert",
               "_modif_detach_load", "_modif_detach_gen", "_modif_detach_storage")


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
        # rules under which a pure redispatch is always legal (they look at topology only)
        self._redisp_rules = env._legalActClass in (DefaultRules, AlwaysLegal)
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
        self._shunt_sub = np.asarray(cls.shunt_to_subid if cls.shunts_data_available else [],
                                     dtype=int)
        self._use_fast = cls.n_storage == 0
        self._fast: FastBase | None = None
        self._cache: tuple[BaseObservation, tuple, _Base | None] | None = None
        self.last = ScreenStats()
        self.bases = BaseStats()

    # -- public API -------------------------------------------------------------------

    def screen(self, obs: BaseObservation, lines: Sequence[int]) -> np.ndarray:
        """Max rho after disconnecting each of ``lines``, as ``obs.simulate`` (time_step=1)."""
        return self._run(obs, [int(x) for x in lines], reconnect=False)

    def screen_reconnect(self, obs: BaseObservation, lines: Sequence[int]) -> np.ndarray:
        """Max rho after reconnecting each of ``lines`` at the buses grid2op restores."""
        return self._run(obs, [int(x) for x in lines], reconnect=True)

    def predict(self, obs: BaseObservation, action: BaseAction) -> Prediction:
        """:func:`hierzoo.predict.simulation.predict`'s answer, from the shared base when it can.

        Pure topology actions (do nothing, one line's status, one substation's buses) are
        solved on the cached do-nothing base with simulate's rules (illegal, trips,
        islands, divergence: unsafe or left to simulate), and so is a redispatch of one
        generator on a base built without simulate (its setpoints by grid2op's own
        solver, :mod:`hierzoo.predict.dispatch`). Anything else, and anything the base cannot
        vouch for, is simulated.
        """
        change = self._change(action)
        try:
            if change is None:
                rho = None
            elif change[0] == "redispatch":
                rho = self._redispatch(obs, action)
            else:
                base = self.base(obs)
                rho = base.judge(change) if base is not None else None
        except Exception:  # noqa: BLE001 - a failing fast path falls back to simulate
            rho = None
        if rho is None:
            self.bases.predict_simulated += 1
            return predict(obs, action)
        self.bases.predicted += 1
        if np.isfinite(rho):
            return Prediction(float(rho), True)
        return Prediction(UNSAFE_RHO, False, "fast path: illegal, split grid or protection trip")

    def post_grid(self, obs: BaseObservation, action: BaseAction
                  ) -> tuple[object, np.ndarray, _Base] | None:
        """The grid (not solved) and topology one-step simulate of ``action`` would solve,
        built on the cached base, with the base it came from; None when the fast paths of
        :meth:`predict` would not answer for it (ask simulate). For the N-1 analysis of an
        action already predicted safe (:mod:`hierzoo.predict.contingency`)."""
        change = self._change(action)
        ctx = self.base(obs) if change is not None else None
        if ctx is None:
            return None
        topo, grid = ctx.topo.copy(), ctx.grid.copy()
        if change[0] == "redispatch":
            if ctx.amps is None or not self._redisp_rules or action.is_ambiguous()[0]:
                return None
            gen_p = next_setpoints(obs, action, self._fast.forecast_p(obs))
            if isinstance(gen_p, str):
                return None
            grid.update_gens_p(np.ones(gen_p.size, dtype=bool), gen_p)
            return grid, topo, ctx
        if change[0] == "line":
            _, line, status = change
            pos = np.array([self._line_or_pos[line], self._line_ex_pos[line]])
            if status not in (-1, 1) or ctx.unsure[line] or ctx.cooldown[line]:
                return None
            buses = np.full(2, -1) if status < 0 else ctx.last_topo[pos]
            if status > 0 and (buses < 1).any():
                return None
        elif change[0] == "sub":
            _, sub, pos, buses = change
            if not self._known_rules or ctx.sub_cooldown[sub] or (topo[pos] < 1).any():
                return None
        else:
            return grid, topo, ctx
        topo[pos] = buses
        mask = np.zeros(topo.size, dtype=bool)
        mask[pos] = True
        grid.update_topo(mask, topo.astype(np.int32))
        return grid, topo, ctx

    # -- internals --------------------------------------------------------------------

    def _redispatch(self, obs: BaseObservation, action: BaseAction) -> float | None:
        """Max rho after a one-generator redispatch (NaN: unsafe; None: ask simulate).

        As simulate's step: an ambiguous action (non-redispatchable unit, beyond its
        ramps, ...) is refused; under grid2op's own rules a redispatch is legal; then
        the dispatch (refused or a failed solver: unsafe), then one AC solve.
        """
        if not self._redisp_rules:
            return None
        if action.is_ambiguous()[0]:
            return np.nan
        base = self.base(obs)
        if base is None or base.amps is None:  # the base needed simulate: so does this
            return None
        gen_p = next_setpoints(obs, action, self._fast.forecast_p(obs))
        if isinstance(gen_p, str):
            return np.nan if gen_p == REFUSED else None
        return base.redispatch(gen_p)

    def _change(self, action: BaseAction) -> tuple | None:
        """("noop",), ("line", id, status), ("sub", id, positions, buses) or
        ("redispatch",) (one generator) when that is all ``action`` does; None otherwise."""
        a = action
        if any(getattr(a, flag) for flag in _UNANSWERED) or a.backend_dependant_callback is not None:
            return None
        if a._modif_redispatch + a._modif_set_status + a._modif_set_bus > 1:
            return None
        if a._modif_redispatch:
            return ("redispatch",) if np.count_nonzero(a._redispatch) == 1 else None
        if a._modif_set_status:
            lines = np.flatnonzero(a._set_line_status)
            if lines.size != 1:
                return None
            return ("line", int(lines[0]), int(a._set_line_status[lines[0]]))
        if a._modif_set_bus:
            pos = np.flatnonzero(a._set_topo_vect)
            subs = np.unique(self._sub_of_pos[pos])
            if subs.size != 1:
                return None
            return ("sub", int(subs[0]), pos, np.asarray(a._set_topo_vect[pos], dtype=int))
        return ("noop",)

    def _global_bus(self, topo: np.ndarray) -> np.ndarray:
        """lightsim's bus of every element (sub + (bus - 1) * n_sub), -1 when disconnected."""
        return np.where(topo > 0, self._sub_of_pos + (topo - 1) * self.n_sub, -1)


    def _run(self, obs: BaseObservation, lines: list[int], reconnect: bool) -> np.ndarray:
        self.last = ScreenStats()
        out = np.full(len(lines), np.nan)
        if not lines:
            return out
        base = self.base(obs)
        if base is None:
            todo = {i: "no usable do-nothing base" for i in range(len(lines))}
        else:
            solver = base.reconnections if reconnect else base.outages
            todo = solver(lines, out)
            self.last.batched = len(lines) - len(todo)
        if todo:
            self._simulate(obs, lines, todo, out, reconnect)
        return out

    def fast_base(self, obs: BaseObservation) -> FastBase:
        """The lightsim grid the fast bases are built on (made from ``obs`` on first use)."""
        if self._fast is None:
            self._fast = FastBase(obs)
        return self._fast

    def base(self, obs: BaseObservation) -> _Base | None:
        """The solved do-nothing state one-step simulate starts from (None: unusable).

        Cached for the last observation: the key holds the object itself (so its id is
        not reused) and a fingerprint of what it says, so an observation updated in place
        (or any other one) gets a fresh base. Built in lightsim directly when
        :func:`hierzoo.predict.fastbase.fast_base_ineligible` finds nothing simulate's own step
        would add, else by one do-nothing simulate.
        """
        key = fingerprint(obs)
        cached = self._cache
        if cached is not None and cached[0] is obs and cached[1] == key:
            self.bases.reused += 1
            return cached[2]
        self._cache = None
        base = self._fast_base(obs)
        if base is None:
            self.bases.simulated += 1
            base = self._simulated_base(obs)
        else:
            self.bases.fast += 1
        self._cache = (obs, key, base)
        return base

    def _fast_base(self, obs: BaseObservation) -> _Base | None:
        if not self._use_fast:
            return None
        if self._fast is None and getattr(obs, "_obs_env", None) is None:
            return None
        why = fast_base_ineligible(obs, self.fast_base(obs)) or self._fast_state(obs)
        if isinstance(why, BaseState):
            base = _Base(self, obs, why, obs._obs_env)
            if not base.base_trip_or_near():
                return base
            why = "base trips or nears a protection"
        self.bases.ineligible[why] = self.bases.ineligible.get(why, 0) + 1
        return None

    def _fast_state(self, obs: BaseObservation) -> BaseState | str:
        """The do-nothing state built in lightsim, or why not (an eligible observation)."""
        gen_p = next_setpoints(obs, self._do_nothing, self._fast.forecast_p(obs))
        if isinstance(gen_p, str):
            return f"do-nothing dispatch {gen_p}"
        state = self._fast.solve(obs, gen_p)
        return "base power flow failed" if state is None else state

    def _simulated_base(self, obs: BaseObservation) -> _Base | None:
        base_obs, _, done, info = simulate_step(obs, self._do_nothing)
        if done or info["exception"] or (np.asarray(info["disc_lines"]) >= 0).any():
            return None
        # the backend now holds the state one-step simulate works on, solved: keep a copy
        sim_env = obs._obs_env
        backend = sim_env.backend
        state = BaseState(
            grid=backend._grid.copy(),
            V=np.array(backend.V, dtype=complex),
            topo=np.array(base_obs.topo_vect, dtype=int),
            status=np.array(base_obs.line_status, dtype=bool),
            rho_max=float(base_obs.rho.max()),
            limit=np.asarray(backend.get_thermal_limit(), dtype=float),
            sh_bus=np.asarray(backend.sh_bus, dtype=int) if type(backend).shunts_data_available
            else np.zeros(0, dtype=int),
            last_topo=np.array(sim_env._backend_action.last_topo_registered.values, dtype=int),
        )
        return _Base(self, obs, state, sim_env)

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
    """A solved do-nothing state of one-step simulate, and the checks made against it."""

    def __init__(
        self, screen: LineScreen, obs: BaseObservation, state: BaseState, sim_env: BaseEnv
    ) -> None:
        self.s = screen
        self.obs = obs
        self.grid, self.V = state.grid, state.V
        self.max_it, self.tol = sim_env.backend.max_it, sim_env.backend.tol
        self.nb_bus = int(sim_env.backend.nb_bus_total)
        self.initdc = bool(sim_env.backend.initdc)
        self.topo = state.topo
        self.status = state.status
        self.base_rho = state.rho_max
        self.limit = state.limit
        self.last_topo = state.last_topo
        self.amps = state.amps
        self.no_trip = bool(sim_env._no_overflow_disconnection)
        self.hard = np.asarray(sim_env._hard_overflow_threshold, dtype=float)
        self.soft = float(sim_env._parameters.SOFT_OVERFLOW_THRESHOLD)
        # for time_step=1 the simulated counter starts at the observed one
        counter = np.asarray(obs.timestep_protection_engaged, dtype=int)
        self.soft_trips = counter + 1 > np.asarray(sim_env._nb_ts_max_protection_counter)
        # simulate answers a status change in cooldown with IllegalAction in info (unsafe);
        # maintenance and unknown rules are left to simulate itself
        self.cooldown = np.asarray(obs.time_before_cooldown_line) > 0
        self.sub_cooldown = np.asarray(obs.time_before_cooldown_sub) > 0
        self.unsure = np.asarray(obs.time_next_maintenance) == 0
        if not screen._known_rules:
            self.unsure[:] = True
        # global bus of every element (lightsim numbering), -1 when disconnected
        self.bus = screen._global_bus(self.topo)
        self.used_bus = np.unique(self.bus[self.bus >= 0])
        self.shunt_bus = np.zeros(0, dtype=int)
        if state.sh_bus.size:
            sub = screen._shunt_sub
            self.shunt_bus = np.where(state.sh_bus > 0, sub + (state.sh_bus - 1) * screen.n_sub, -1)
        # lightsim keeps islands as they are (simulate then fails) unless it may disconnect
        self.islands_fail = not bool(getattr(sim_env.backend, "_automatically_disconnect", True))

    def base_trip_or_near(self) -> bool:
        """Whether the do-nothing state itself would (or might) trip a protection."""
        _, trip, near = self._rho_or_trip(self.amps)
        return bool(trip or near)

    def judge(self, change: tuple) -> float | None:
        """Max rho after a pure topology change (NaN: unsafe; None: ask simulate)."""
        if change[0] == "noop":
            return self.base_rho
        out = np.full(1, np.nan)
        if change[0] == "line":
            _, line, status = change
            if status not in (-1, 1):
                return None
            todo = (self.outages if status < 0 else self.reconnections)([line], out)
            return None if todo else float(out[0])
        return self.split(*change[1:])

    def redispatch(self, gen_p: np.ndarray) -> float | None:
        """Max rho with the generators at ``gen_p`` (MW) instead of the base's setpoints:
        one AC solve from simulate's start (NaN: a protection trips; None: ask simulate)."""
        grid = self.grid.copy()
        grid.update_gens_p(np.ones(gen_p.size, dtype=bool), gen_p)
        return self._solved(grid)

    def split(self, sub: int, pos: np.ndarray, buses: np.ndarray) -> float | None:
        """Max rho after setting the buses of elements ``pos`` of substation ``sub``.

        lightsim puts bus 2 of a substation at global bus ``sub + n_sub``; the solve
        mirrors ``LightSimBackend.runpf`` (DC start, then Newton) on a copy of the base.
        """
        if not self.s._known_rules:
            return None
        if self.sub_cooldown[sub]:
            return np.nan  # IllegalAction (PreventReconnection: substation in cooldown)
        if (self.topo[pos] < 1).any() or not np.isin(buses, (1, 2)).all():
            return None  # reconnects or disconnects elements: simulate
        topo = self.topo.copy()
        topo[pos] = buses
        n_islands, _ = self._islands_of(self.s._global_bus(topo), self.status, None)
        if n_islands > 1:
            # a second occupied island: simulate's power flow fails (as in _islands)
            return np.nan if self.islands_fail else None
        grid = self.grid.copy()
        mask = np.zeros(topo.size, dtype=bool)
        mask[pos] = True
        grid.update_topo(mask, topo.astype(np.int32))
        return self._solved(grid)

    def _solved(self, grid) -> float | None:
        """Max rho of ``grid``, a changed copy of the base, solved as
        ``LightSimBackend.runpf`` does (NaN: a protection trips; None: diverged, odd results
        or too near a threshold: simulate must answer)."""
        if run_ac(grid, self.nb_bus, self.initdc, self.max_it, self.tol) is None:
            return None  # diverged: simulate reports it
        if not results_ok(grid):
            return None
        rho, trip, near = self._rho_or_trip(line_amps(grid))
        if near:
            return None
        return np.nan if trip else float(rho)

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
        ca = ContingencyAnalysisCPP(self.grid)
        ca.change_algorithm(self.grid.get_algo_type())
        # solve an outage that cuts off injection-free buses on the rest of the grid, as
        # lightsim does in simulate (it drops the buses outside the main component)
        ca.handle_disconnected_grid = True
        ca.add_multiple_n1(sorted({lines[i] for i in rows}))
        ca.compute(self.V.copy(), self.max_it, self.tol)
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
        last = self.last_topo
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
            grid = self.grid.copy()
            mask = np.zeros(self.topo.size, dtype=bool)
            mask[pos] = True
            grid.update_topo(mask, last.astype(np.int32))
            v = grid.ac_pf(self.V.copy(), self.max_it, self.tol)
            if v.shape[0] == 0:
                todo[i] = "diverged"
                continue
            rho, trip, near = self._rho_or_trip(line_amps(grid))
            if near:
                todo[i] = "near a protection threshold"
            elif trip:
                out[i] = np.nan  # a predicted trip is unsafe
            else:
                out[i] = rho
        return todo

    def _islands(self, line: int, live: np.ndarray) -> tuple[int, bool]:
        """Islands of occupied buses once ``line`` is out, and whether the contingency
        analysis kept every occupied bus energised.

        A bus is occupied when a load, generator, storage unit, shunt or line end stays on
        it. lightsim drops an emptied bus, but without automatic disconnection a second
        occupied island (even a lone shunt, case14 sub 8 after a bus split) makes the
        admittance matrix singular and simulate fails.
        """
        keep = self.status.copy()
        keep[line] = False
        return self._islands_of(self.bus, keep, live)

    def _islands_of(self, bus: np.ndarray, keep: np.ndarray, live: np.ndarray | None
                    ) -> tuple[int, bool]:
        """Count islands of the occupied buses when elements sit on ``bus`` and the lines
        ``keep`` are in; and whether ``live`` (if given) energises every occupied one."""
        s = self.s
        a, b = bus[s._line_or_pos][keep], bus[s._line_ex_pos][keep]
        held = np.concatenate([bus[s._injection_pos], self.shunt_bus, a, b])
        held = np.unique(held[held >= 0])
        n = _count_components(held, a, b)
        return n, True if live is None else bool(live[held].all())


def _count_components(nodes: np.ndarray, a: np.ndarray, b: np.ndarray) -> int:
    """Connected components among ``nodes`` joined by edges ``a``-``b`` (union-find: the
    graphs have a few dozen buses, so this beats building a sparse matrix)."""
    parent = {int(x): int(x) for x in nodes}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for u, v in zip(a.tolist(), b.tolist(), strict=True):
        ru, rv = find(u), find(v)
        if ru != rv:
            parent[ru] = rv
    return len({find(x) for x in parent})
