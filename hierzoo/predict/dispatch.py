"""The generator setpoints one-step ``obs.simulate`` gives the backend when dispatch is in force.

Once any redispatch has been asked, grid2op keeps target and actual dispatch apart and every
later simulate runs its redispatch solver (SLSQP, ~0.5 ms) inside a ~1.8 ms step. The power
flow only sees the result: the t+1 forecast productions plus the new actual dispatch.
:func:`next_setpoints` replays what ``BaseEnv.step`` (grid2op 1.12.6) does to the dispatch
state for do-nothing or a pure redispatch action: the state ``_ObsEnv.init`` restores from
the observation, ``_get_already_modified_gen``, ``_prepare_redisp``'s refusals, grid2op's
own curtailment and detachment modules and **its own redispatch solver** with the
constraints it builds, then ``_BackendAction.set_redispatch``. Whatever it cannot vouch for
(storage or curtailment to clamp, min up/down times, detachment, another solver, unusual
parameters) is :data:`UNSURE`: the caller asks simulate.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
from grid2op.Action import BaseAction
from grid2op.dtypes import dt_float
from grid2op.Environment.dispatch import (
    DefaultRedispatchSolver,
    RedispatchConstraints,
    RedispatchResult,
    RedispatchState,
)
from grid2op.Environment.dispatch.dispatchTypes import dispatch_contributions
from grid2op.Observation import BaseObservation

from hierzoo.predict.simulation import ZERO_TOL

#: outcome: simulate would append an exception to ``info`` (refused redispatch, solver
#: failed: a game over), which :func:`hierzoo.predict.simulation.predict` calls unsafe.
REFUSED = "refused"
#: outcome: this replay cannot tell; simulate must answer.
UNSURE = "unsure"
_RESTORED = all(f.metadata["restore"] for f in fields(RedispatchState))


class _NothingDetached:
    """The ``_BackendAction`` queries of the detachment module when no element is detached
    (the callers reject observations with detached or disconnected injections)."""

    def __init__(self, n_gen: int, n_load: int) -> None:
        self.gens, self.loads = np.zeros(n_gen, dtype=bool), np.zeros(n_load, dtype=bool)

    def get_gen_detached(self) -> np.ndarray:
        return self.gens

    def get_load_detached(self) -> np.ndarray:
        return self.loads


def dispatch_unsure(sim_env) -> str | None:
    """Why :func:`next_setpoints` cannot replay this simulation env's step (None: it can)."""
    cls, params = type(sim_env), sim_env._parameters
    if not _RESTORED:
        return "dispatch state not fully restored by _ObsEnv.init"
    if not cls.redispatching_unit_commitment_availble or cls.n_storage:
        return "no redispatching or storage units"
    if cls.detachment_is_allowed:
        return "detachment allowed"
    if type(sim_env._redispatch_solver) is not DefaultRedispatchSolver:
        return "another redispatch solver"
    if not sim_env._ignore_min_up_down_times or params.STOP_EP_IF_GEN_BREAK_CONSTRAINTS:
        return "generator constraints checked"  # a dispatch may switch a unit on or off
    return None


def next_setpoints(obs: BaseObservation, action: BaseAction, forecast_p: np.ndarray
                   ) -> np.ndarray | str:
    """Active setpoints (MW, float32) simulate's step sends the backend for ``action``
    (do-nothing or a pure redispatch) from ``obs``, or :data:`REFUSED` / :data:`UNSURE`.

    ``forecast_p`` is the t+1 forecast production ``_ObsEnv.init`` puts in its backend
    action (float32). The caller has checked the observation (no storage, curtailment or
    detached element in force: :func:`hierzoo.predict.fastbase.fast_base_ineligible`).
    """
    sim_env, cls = obs._obs_env, type(obs)
    saved = obs._env_internal_params["_dispatch_state"]
    redisp = np.asarray(action._redispatch) if action._modif_redispatch else None
    if redisp is None and not _any_dispatch(saved, sim_env._tol_poly):
        return forecast_p.copy()  # _make_redisp runs no solver: the forecast as is
    if dispatch_unsure(sim_env) is not None:
        return UNSURE
    if action._modif_curtailment or (np.abs(saved["limit_curtailment"] - 1.0) >= ZERO_TOL).any():
        return UNSURE  # the curtailment module would act (and write the env's action)
    state = sim_env._dispatch_state.copy()  # _ObsEnv.init: reset, then load_from the obs
    state.load_from(saved)
    new_p = 1.0 * forecast_p  # _ObsEnv._get_new_prod_setpoint (no injection in the action)
    # BaseEnv.step: curtailment (none in force: only the state's sums move), detachment
    sim_env._curtailment_module.compute(action, new_p, state)
    sim_env._detachment_module.compute(new_p, new_p.copy(), np.zeros(cls.n_load, dtype=dt_float),
                                       state, _NothingDetached(cls.n_gen, cls.n_load))
    if redisp is not None:
        _apply_request(state, redisp)
    if not _prepare_ok(sim_env, state, redisp, new_p):
        return REFUSED
    if (sim_env._parameters.LIMIT_INFEASIBLE_CURTAILMENT_STORAGE_ACTION
            and abs(state.amount_storage - state.sum_curtailment_mw) >= sim_env._tol_poly):
        return UNSURE  # the feasibility guard would clamp storage / curtailment
    outcome = _make_redisp(obs, sim_env, state, new_p)
    if isinstance(outcome, str):
        return outcome
    out = forecast_p.copy()  # _BackendAction.set_redispatch: ValueStore._change_val_float
    moved = np.abs(state.actual_dispatch) >= ZERO_TOL
    out[moved] += state.actual_dispatch[moved]
    return out


def _any_dispatch(saved: dict, tol: float) -> bool:
    """Whether do-nothing's step could move the dispatch (else it keeps it all at zero)."""
    for name in ("target_dispatch", "actual_dispatch"):
        if np.asarray(saved[name]).any():
            return True
    return any(abs(float(saved[name])) >= 0.1 * tol for name in (
        "amount_storage", "sum_curtailment_mw", "sum_curtailment_mw_prev",
        "detached_elements_mw", "detached_elements_mw_prev"))


def _apply_request(state: RedispatchState, redisp: np.ndarray) -> None:
    """``BaseEnv._get_already_modified_gen``: the request joins the target dispatch."""
    is_redisped = np.abs(redisp) > ZERO_TOL
    already = state.already_modified_gen
    state.target_dispatch[already] += redisp[already]
    first = (~already) & is_redisped
    state.target_dispatch[first] = state.actual_dispatch[first] + redisp[first]
    already[is_redisped] = True


def _prepare_ok(sim_env, state: RedispatchState, redisp: np.ndarray | None,
                new_p: np.ndarray) -> bool:
    """``BaseEnv._prepare_redisp`` raises no ``IllegalRedispatching`` (which simulate puts
    in ``info["exception"]``)."""
    cls = type(sim_env)
    target = state.target_dispatch
    if (redisp is not None and (np.abs(redisp) <= ZERO_TOL).all()
            and (np.abs(target) <= ZERO_TOL).all() and (np.abs(state.actual_dispatch) <= ZERO_TOL).all()):
        return True
    if (target > cls.gen_pmax - cls.gen_pmin).any() or (target < cls.gen_pmin - cls.gen_pmax).any():
        return False
    if redisp is not None and sim_env._forbid_dispatch_off and redisp[np.abs(new_p) <= ZERO_TOL].any():
        return False
    return True


def _make_redisp(obs: BaseObservation, sim_env, state: RedispatchState, new_p: np.ndarray
                 ) -> None | str:
    """``BaseEnv._make_redisp``: grid2op's solver, when its condition calls for it, updates
    ``state.actual_dispatch`` (None), or fails (:data:`REFUSED`: a game over)."""
    if not sim_env._parameters.ENV_DOES_REDISPATCHING:
        state.actual_dispatch[:] = state.target_dispatch.copy()
        return None
    tol = sim_env._tol_poly
    mismatch = np.abs(state.actual_dispatch - state.target_dispatch)
    if not (abs(state.actual_dispatch.sum()) >= tol or np.max(mismatch) >= tol
            or any(abs(v) >= tol for v in dispatch_contributions(state).values())):
        return None
    if int(obs.current_step) + 1 == 0:
        return UNSURE  # nb_time_step 0: grid2op resets gen_activeprod_t_redisp first
    constraints = RedispatchConstraints.from_state(new_p, state, sim_env)
    result = sim_env._redispatch_solver.solve(constraints, state)
    if not isinstance(result, RedispatchResult):
        return UNSURE
    if not result.success:
        return REFUSED
    state.actual_dispatch[:] = result.actual_dispatch
    return None
