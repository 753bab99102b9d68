"""The state one-step ``obs.simulate(do_nothing)`` solves, built in lightsim without grid2op.

A do-nothing simulate costs about 1 ms, nearly all grid2op bookkeeping (``_ObsEnv.init``
then ``BaseEnv.step``) around a 0.04 ms AC solve. When nothing in simulate's step would
change the power flow beyond "this topology, the t+1 forecast injections plus the actual
dispatch, the observed shunts", :class:`FastBase` sets exactly those on its own copy of the
simulation backend's ``GridModel`` and solves it the way ``LightSimBackend.runpf`` does.
With redispatching in force, the productions come from :mod:`hierzoo.predict.dispatch` (grid2op's
own redispatch solver, replayed on the observation's dispatch state).

:func:`fast_base_ineligible` names what would make the shortcut unsure (curtailment,
storage, maintenance starting or forced at t+1, detached elements, forecasts it does not
understand, a dispatch step :mod:`hierzoo.predict.dispatch` cannot replay); the caller then pays
the do-nothing simulate.
Agreement with ``obs.simulate`` is tested on case14 and icaps (``tests/test_fastbase.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from grid2op.Observation import BaseObservation

from hierzoo.predict.simulation import ZERO_TOL

_INJECTIONS = frozenset({"load_p", "load_q", "prod_p", "prod_v"})


@dataclass
class BaseState:
    """A solved do-nothing state: the grid (never modified afterwards) and what it shows."""

    grid: object
    """lightsim ``GridModel`` holding the solved state (copy it before changing it)."""
    V: np.ndarray
    topo: np.ndarray
    """grid2op topology vector (bus 1/2, -1 when disconnected)."""
    status: np.ndarray
    rho_max: float
    limit: np.ndarray
    """Thermal limits (A)."""
    sh_bus: np.ndarray
    """Local bus of each shunt (-1 when disconnected)."""
    last_topo: np.ndarray
    """Bus of every element at its last connection: where grid2op reconnects a line."""
    amps: np.ndarray | None = None
    """Flows at the origin side (A), when the state was not checked by simulate itself."""


def fingerprint(obs: BaseObservation) -> tuple:
    """What identifies the content of an observation for one-step simulate (cheap)."""
    return (int(obs.current_step), obs.rho.tobytes(), obs.topo_vect.tobytes(),
            obs.gen_p.tobytes(), obs.load_p.tobytes(), obs.target_dispatch.tobytes(),
            obs.actual_dispatch.tobytes(), id(obs._forecasted_inj))


def fast_base_ineligible(obs: BaseObservation, fast: FastBase) -> str | None:
    """Why one-step simulate's step may add something to the power flow (None: it won't).

    Mirrors what ``_ObsEnv.init`` and ``BaseEnv.step`` (grid2op 1.12.6) would do besides
    setting the topology, forecast injections and shunts.
    """
    sim_env = getattr(obs, "_obs_env", None)
    forecasts = getattr(obs, "_forecasted_inj", None)
    if sim_env is None or not forecasts or len(forecasts) < 2 or obs.action_helper is None:
        return "no simulation env or no t+1 forecast"
    inj = forecasts[1][1]
    if set(inj) != {"injection"} or not set(inj["injection"]) <= _INJECTIONS:
        return "forecast does more than set injections"
    if any(not np.isfinite(v).all() for v in inj["injection"].values()):
        return "forecast leaves values unset"
    state = obs._env_internal_params.get("_dispatch_state")
    if state is None:
        return "unknown dispatch state"
    # redispatching is replayed by hierzoo.predict.dispatch (grid2op's own solver); storage,
    # curtailment and detachment, which the feasibility guard may clamp, are not
    if sim_env._parameters.STOP_EP_IF_GEN_BREAK_CONSTRAINTS:
        return "generator constraints checked after the power flow"
    for name in ("storage_power", "action_storage"):
        if np.abs(np.asarray(state.get(name, 0.0))).max(initial=0.0) > ZERO_TOL:
            return f"{name} in force"
    for name in ("sum_curtailment_mw", "detached_elements_mw", "amount_storage"):
        if abs(float(state.get(name, 0.0))) > ZERO_TOL:
            return f"{name} in force"
    if ((np.abs(np.asarray(state["limit_curtailment"]) - 1.0) >= ZERO_TOL).any()
            or (obs.curtailment_limit < 1.0).any()):
        return "curtailment in force"
    if obs.n_storage:
        return "storage units"
    if obs.load_detached.any() or obs.gen_detached.any() or (obs.topo_vect[fast.inj_pos] < 1).any():
        return "detached or disconnected injections"
    # _update_vector_with_timestep(1): maintenance starting at t+1 cuts lines; a line in
    # maintenance is forced off (a no-op only if it already is)
    tnm = obs.time_next_maintenance
    if (tnm == 1).any() or ((tnm == 0) & obs.line_status).any():
        return "maintenance at t+1"
    # BaseObservation stores the env's line status as -1/+1 for _ObsEnv._reset_to_orig_state
    if not np.array_equal(obs._env_internal_params["_line_status_env"] == 1, obs.line_status):
        return "env line status differs from the observation"
    return None


class FastBase:
    """Builds and solves, on its own ``GridModel``, the do-nothing state of one-step simulate."""

    def __init__(self, obs: BaseObservation) -> None:
        backend = obs._obs_env.backend
        cls = type(backend)
        self.grid = backend._grid.copy()
        self.n_sub = int(cls.n_sub)
        self.nb_bus = int(backend.nb_bus_total)
        self.max_it, self.tol = backend.max_it, backend.tol
        self.initdc = bool(backend.initdc)
        self.pu_to_kv = np.asarray(backend.prod_pu_to_kv)
        self.shunts = bool(cls.shunts_data_available)
        self.sh_vnkv = np.asarray(backend._sh_vnkv, dtype=np.float64) if self.shunts else None
        self.sh_sub = np.asarray(cls.shunt_to_subid, dtype=int) if self.shunts else None
        self.inj_pos = np.concatenate([cls.load_pos_topo_vect, cls.gen_pos_topo_vect]).astype(int)
        self.all_topo = np.ones(cls.dim_topo, dtype=bool)
        self.all_gen = np.ones(cls.n_gen, dtype=bool)
        self.all_load = np.ones(cls.n_load, dtype=bool)
        self.line_or_pos = cls.line_or_pos_topo_vect
        self.n_line = int(cls.n_line)
        self.stops = bool(backend._stop_if_load_disco and backend._stop_if_gen_disco)

    @staticmethod
    def forecast_p(obs: BaseObservation) -> np.ndarray:
        """The productions ``_ObsEnv.init`` sets (float32): the t+1 forecast, else the
        observation's; simulate's step then adds the actual dispatch."""
        inj = obs._forecasted_inj[1][1]["injection"]
        return np.asarray(inj.get("prod_p", obs._get_gen_p_for_forecasts()), dtype=np.float32)

    def solve(self, obs: BaseObservation, gen_p: np.ndarray) -> BaseState | None:
        """The solved state with productions ``gen_p`` (MW, from
        :func:`hierzoo.predict.dispatch.next_setpoints`), or None when the power flow fails
        (simulate must tell)."""
        grid = self.grid
        # _ObsEnv.init: topology and line status of the observation, injections of the
        # observation (previous values for detached ones) overridden by the t+1 forecast
        topo = np.asarray(obs.topo_vect, dtype=np.int32)
        inj = obs._forecasted_inj[1][1]["injection"]
        f32 = np.float32
        gen_v = np.asarray(inj.get("prod_v", obs._get_gen_v_for_forecasts()), dtype=f32)
        load_p = np.asarray(inj.get("load_p", obs._get_load_p_for_forecasts()), dtype=f32)
        load_q = np.asarray(inj.get("load_q", obs._get_load_q_for_forecasts()), dtype=f32)
        # LightSimBackend.apply_action, everything "changed" (init's all_changed())
        grid.update_topo(self.all_topo, topo)
        grid.update_gens_p(self.all_gen, gen_p)
        grid.update_gens_v(self.all_gen, gen_v / self.pu_to_kv)
        grid.update_loads_p(self.all_load, load_p)
        grid.update_loads_q(self.all_load, load_q)
        sh_bus = self._set_shunts(obs) if self.shunts else np.zeros(0, dtype=int)
        V = self._runpf(grid)
        if V is None or not self._read_back_ok(grid):
            return None
        amps = line_amps(grid)
        limit = np.asarray(obs._thermal_limit, dtype=float)  # _reset_to_orig_state sets it
        # grid2op zeroes non-finite flows (LightSimBackend.runpf) and keeps rho in float32
        rho = (np.nan_to_num(amps, nan=0.0, posinf=0.0, neginf=0.0) / limit).astype(f32)
        last = np.array(obs._prev_conn._topo_vect, dtype=int)
        last[topo > 0] = topo[topo > 0]  # BaseEnv.step registers the buses it applied
        return BaseState(grid=grid.copy(), V=V, topo=topo.astype(int), status=topo[
            self.line_or_pos] > 0, rho_max=float(rho.max()), limit=limit, sh_bus=sh_bus,
            last_topo=last, amps=amps)

    def _set_shunts(self, obs: BaseObservation) -> np.ndarray:
        """Shunts as ``Backend.get_shunt_info_from_obs`` gives them to ``_ObsEnv.init``."""
        grid, bus = self.grid, np.asarray(obs._shunt_bus, dtype=int)
        with np.errstate(divide="ignore", invalid="ignore"):  # disconnected: v = 0, unused
            mults = (self.sh_vnkv / obs._shunt_v.astype(np.float64)) ** 2
            sh_p = (obs._shunt_p.astype(np.float64) * mults).astype(np.float32)
            sh_q = (obs._shunt_q.astype(np.float64) * mults).astype(np.float32)
        for sh, b in enumerate(bus.tolist()):
            if b < 1:
                grid.deactivate_shunt(sh)
                continue
            grid.reactivate_shunt(sh)
            grid.change_bus_shunt(sh, int(self.sh_sub[sh] + (b - 1) * self.n_sub))
            grid.change_p_shunt(sh, float(sh_p[sh]))
            grid.change_q_shunt(sh, float(sh_q[sh]))
        return bus

    def _runpf(self, grid) -> np.ndarray | None:
        """``LightSimBackend.runpf`` (AC): flat or DC start, then Newton-Raphson."""
        return run_ac(grid, self.nb_bus, self.initdc, self.max_it, self.tol)

    def _read_back_ok(self, grid) -> bool:
        """What ``LightSimBackend.runpf`` checks after solving (else simulate raises)."""
        return results_ok(grid) or not self.stops


def run_ac(grid, nb_bus: int, initdc: bool, max_it: int, tol: float) -> np.ndarray | None:
    """Solve ``grid`` as ``LightSimBackend.runpf`` does (None when it diverges)."""
    V = np.ones(nb_bus, dtype=complex)
    if initdc:
        grid.deactivate_result_computation()
        V = grid.dc_pf(V, max_it, tol)
        grid.reactivate_result_computation()
        if V.shape[0] == 0:
            return None
    V = grid.ac_pf(V.copy(), max_it, tol)
    return None if V.shape[0] == 0 else V


def line_amps(grid) -> np.ndarray:
    """Flows at the origin side of every line then transformer (A), grid2op's order."""
    return 1e3 * np.concatenate([grid.get_line_res1_full()[3], grid.get_trafo_res1_full()[3]])


def results_ok(grid) -> bool:
    """Every load and generator energised, angles sane: ``LightSimBackend.runpf``'s checks."""
    load_v = np.asarray(grid.get_loads_res_full()[2])
    gen_v = np.asarray(grid.get_gen_res_full()[2])
    if not (np.isfinite(load_v).all() and (load_v > 0).all()):
        return False
    if not (np.isfinite(gen_v).all() and (gen_v > 0).all()):
        return False
    theta = np.concatenate([grid.get_line_res1_full()[4], grid.get_line_res2_full()[4],
                            grid.get_trafo_res1_full()[4], grid.get_trafo_res2_full()[4]])
    return bool((np.abs(np.nan_to_num(theta)) < 1e6).all())
