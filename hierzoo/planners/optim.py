"""``optim``: the operator users would pick instead, after l2rpn-baselines' ``OptimCVXPY``.

Continuous controls sized by a convex program on a DC model of the grid
(:mod:`hierzoo.predict.dc_model`, :mod:`hierzoo.predict.dc_opf`), in OptimCVXPY's three modes:

1. **Danger** (max ρ > ``rho_danger``, 0.95): relieve. Redispatch, curtailment and storage
   that bring every line's DC flow under ``margin`` (0.9) of its limit, each move priced
   (redispatch 0.03, curtailment 0.1, storage 0.3 per MW², OptimCVXPY's defaults) against
   10 per MW² over a line's margin (OptimCVXPY: 1; see ``relieve_flow_weight``).
2. **Safe** (max ρ < ``rho_safe``, 0.85): recover. Reconnect the first line out and off
   cooldown (as OptimCVXPY does), and move back toward the reference state: no redispatch,
   no curtailment, storage at half its capacity, as far as the lines stay within
   ``margin`` of their limits.
3. In between: do nothing (no oscillation between the two).

The chosen action is checked with ``obs.simulate`` before it is played, like the expert's
choices: relieving is played when predicted safe and below do nothing's max ρ by
``min_gain``; recovering when predicted safe and out of danger; otherwise do nothing (the
reconnection alone when only the dispatch part fails). Every power flow is counted in
:attr:`OptimPlanner.simulations`: two per acting step (the base, then the check). A solver
that reports no optimal solution means do nothing, never a crash.

**Where it differs from OptimCVXPY 0.8.0** (whose code no longer runs on grid2op 1.12.6,
lightsim2grid 1.2, numpy 2 and cvxpy 1.9):

- the DC model is anchored on the AC flows of the next step: the base is ``obs.simulate``
  of do nothing (or of the reconnection), and the DC model only says how the controls move
  those flows (PTDF sensitivities), where OptimCVXPY solves the whole DC flow from the
  current injections (loads rescaled to match) and corrects it by half the previous
  step's error;
- one control per generator, renewable and storage unit instead of one per bus split back
  by margins; line limits are soft in both modes (a heavy weight when recovering), so the
  program always has an answer; the storage target is weighted in MW of the move, not MWh;
- the action is checked by ``simulate`` and falls back to do nothing; OptimCVXPY plays
  what the optimiser returns;
- it plays in hierzoo's hierarchical layout: the concrete action is offered as the step's
  grounding of the ``redispatch`` intent (``reconnect_line`` when it reconnects), so any
  shield can follow it. As one of several zonal planners it is a regional operator: it
  judges danger on its zone's lines and moves its zone's units only (the program still
  sees every line's flow), so zones' moves never touch the same unit.

:func:`optimal_redispatch` exposes the relieving move alone, for searches that want it as a
candidate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo._grid2op import dc_susceptances
from hierzoo.actions.intents import INTENTS, Proposal
from hierzoo.planner import Planner, PlannerContext
from hierzoo.predict.dc_model import dc_model, element_buses, line_limits_mw
from hierzoo.predict.dc_opf import DispatchProblem, solve_dispatch
from hierzoo.predict.simulation import UNSAFE_RHO, Prediction, predict, simulate_step, summarise

REDISPATCH = INTENTS.index("redispatch")
RECONNECT = INTENTS.index("reconnect_line")


@dataclass(frozen=True)
class OptimSettings:
    """Thresholds, margins and prices (OptimCVXPY's defaults where it has one)."""

    rho_danger: float = 0.95
    rho_safe: float = 0.85
    margin: float = 0.9
    """Flows are kept under this share of each line's MW limit."""
    penalty_redispatch: float = 0.03
    penalty_curtailment: float = 0.1
    penalty_storage: float = 0.3
    relieve_flow_weight: float = 10.0
    """Price per MW² of a line over its margin when relieving. OptimCVXPY's 1 leaves most
    of a case14 overload in place (its sensitivities are small beside the move prices);
    tuned on ``stress`` only: 1 → 14/20, 10 → 15/20, 100 → 15/20."""
    recover_weight: float = 1.0
    """Price per MW² of staying away from the reference state when recovering."""
    recover_flow_weight: float = 1000.0
    """Price per MW² of a line over its margin when recovering (nearly a hard limit)."""
    storage_target: float = 0.5
    """Recovered state of charge, as a share of each unit's capacity."""
    margin_rounding: float = 0.01
    """MW kept off every bound (grid2op refuses a redispatch a hair above a ramp)."""
    margin_sparse: float = 5e-3
    """Moves below this (MW) are none."""
    min_gain: float = 0.01


@dataclass
class _Controls:
    """Which units the program moves and how, on one base state."""

    gens: np.ndarray
    renewables: np.ndarray
    storages: np.ndarray
    problem: DispatchProblem
    base_p: np.ndarray
    """Renewables' output at the base state (MW)."""
    before_curtail: np.ndarray
    """Renewables' output without curtailment at the base state (MW)."""


_SUSCEPTANCES: dict[type, np.ndarray] = {}


def _susceptances(obs: BaseObservation) -> np.ndarray:
    """The grid's line susceptances, read once per grid (observation class)."""
    key = type(obs)
    if key not in _SUSCEPTANCES:
        _SUSCEPTANCES[key] = dc_susceptances(obs)
    return _SUSCEPTANCES[key]


def _controls(obs: BaseObservation, base: BaseObservation, susceptance: np.ndarray,
              recover: bool, settings: OptimSettings, zone: np.ndarray | None = None) -> _Controls:
    """The program of ``obs``'s next step, moving from ``base`` (its predicted state), with
    the units of the substations ``zone`` (a mask; None: every unit) as its controls."""
    space = obs.action_helper
    model = dc_model(base, susceptance)
    n_sub, pad = obs.n_sub, settings.margin_rounding
    gen_bus = element_buses(obs.gen_to_subid, base.gen_bus, n_sub)
    live = (gen_bus >= 0) & model.in_island[np.maximum(gen_bus, 0)]
    gens = np.flatnonzero(obs.gen_redispatchable & live & (obs.gen_p > 0)
                          if space.supports_type("redispatch") else np.zeros(0, bool))
    renewables = np.flatnonzero(obs.gen_renewable & live if space.supports_type("curtail")
                                else np.zeros(0, bool))
    stor_bus = element_buses(obs.storage_to_subid, base.storage_bus, n_sub)
    storages = np.flatnonzero((stor_bus >= 0) & model.in_island[np.maximum(stor_bus, 0)]
                              if obs.n_storage and space.supports_type("set_storage")
                              else np.zeros(0, bool))
    if zone is not None:  # a regional operator moves its own units only
        gens, renewables = (g[zone[obs.gen_to_subid[g]]] for g in (gens, renewables))
        storages = storages[zone[obs.storage_to_subid[storages]]]
    base_p = base.gen_p[renewables].astype(float)
    before = np.maximum(base.gen_p_before_curtail[renewables].astype(float), base_p)
    up = np.maximum(obs.gen_margin_up[gens] - pad, 0.0)
    down = np.maximum(obs.gen_margin_down[gens] - pad, 0.0)
    if recover:  # only lift curtailment when recovering, only add it when relieving
        c_low, c_up = -np.maximum(before - base_p - pad, 0.0), np.zeros(renewables.size)
    else:
        c_low, c_up = np.zeros(renewables.size), np.maximum(base_p - pad, 0.0)
    per_hour = 60.0 / obs.delta_time
    charge = obs.storage_charge[storages]
    s_up = np.minimum(obs.storage_max_p_absorb[storages],
                      (obs.storage_Emax[storages] - charge) * per_hour)
    s_down = np.minimum(obs.storage_max_p_prod[storages],
                        (charge - obs.storage_Emin[storages]) * per_hour)
    s_up, s_down = np.maximum(s_up - pad, 0.0), np.maximum(s_down - pad, 0.0)
    buses = np.concatenate([gen_bus[gens], gen_bus[renewables], stor_bus[storages]])
    sign = np.concatenate([np.ones(gens.size), -np.ones(renewables.size + storages.size)])
    problem = DispatchProblem(
        sensitivity=model.ptdf[:, buses] * sign, base_flow=base.p_or.astype(float),
        limit=line_limits_mw(base), monitored=model.connected & base.line_status,
        lower=np.concatenate([-down, c_low, -s_down]),
        upper=np.concatenate([up, c_up, s_up]), balance=sign)
    return _Controls(gens, renewables, storages, problem, base_p, before)


def _to_action(obs: BaseObservation, controls: _Controls, x: np.ndarray, sparse: float,
               into: BaseAction | None = None) -> BaseAction | None:
    """The grid2op action of the program's controls (None when every move is below ``sparse``)."""
    space = obs.action_helper
    n_g, n_r = controls.gens.size, controls.renewables.size
    redisp, curtail, storage = x[:n_g], x[n_g:n_g + n_r], x[n_g + n_r:]
    act = space({}) if into is None else into.copy()
    moved = False
    if (np.abs(redisp) > sparse).any():
        act.update({"redispatch": [(int(g), float(r)) for g, r in zip(controls.gens, redisp, strict=True)
                                   if abs(r) > sparse]})
        moved = True
    if (np.abs(curtail) > sparse).any():
        limit = np.full(obs.n_gen, -1.0)
        for g, c, p, free in zip(controls.renewables, curtail, controls.base_p,
                                 controls.before_curtail, strict=True):
            if abs(c) > sparse:  # a lift to the uncurtailed output lifts the limit entirely
                limit[g] = obs.gen_pmax[g] if p - c >= free - sparse else max(p - c, 0.0)
        act.curtail_mw = limit
        moved = True
    if (np.abs(storage) > sparse).any():
        setpoint = np.zeros(obs.n_storage)
        setpoint[controls.storages] = np.where(np.abs(storage) > sparse, storage, 0.0)
        act.storage_p = setpoint
        moved = True
    return act if moved else None


def optimal_redispatch(obs: BaseObservation, base: BaseObservation | None = None,
                       settings: OptimSettings | None = None) -> BaseAction | None:
    """The redispatch, curtailment and storage move that relieves ``obs``'s lines, or None.

    The convex program of danger mode (every line's DC flow under ``settings.margin`` of its
    limit, each MW priced) moving from ``base``: the state the move will meet, e.g. the
    observation ``obs.simulate`` predicts for do nothing (or for a topology action the move
    will join). Without ``base`` it moves from ``obs`` itself and computes no power flow.
    None when the solvers find no optimum or every move is below ``settings.margin_sparse``.
    The move is not checked: simulate it before playing it. Needs a LightSimBackend.
    """
    settings = settings or OptimSettings()
    controls = _controls(obs, obs if base is None else base, _susceptances(obs), False, settings)
    zero = np.zeros(controls.problem.lower.size)
    weight = _prices(controls, settings)
    solution = solve_dispatch(controls.problem, zero, weight, settings.margin,
                              settings.relieve_flow_weight)
    return None if solution is None else _to_action(obs, controls, solution.controls,
                                                    settings.margin_sparse)


def _zone(context: PlannerContext) -> np.ndarray | None:
    """The substations a planner's units must lie in (None for the whole grid: one planner)."""
    zone = context.zone
    return None if zone.all() else zone


def _prices(controls: _Controls, settings: OptimSettings) -> np.ndarray:
    return np.concatenate([np.full(controls.gens.size, settings.penalty_redispatch),
                           np.full(controls.renewables.size, settings.penalty_curtailment),
                           np.full(controls.storages.size, settings.penalty_storage)])


class OptimPlanner(Planner):
    """Relieves overloads by optimised dispatch; recovers the reference state when safe."""

    name = "optim"
    mode = "hierarchical"

    def __init__(self, settings: OptimSettings | None = None):
        self.settings = settings or OptimSettings()
        if not 0 < self.settings.rho_safe <= self.settings.rho_danger:
            raise ValueError("optim needs 0 < rho_safe <= rho_danger")
        self.simulations = 0
        """Power flows computed so far (read by the evaluation loop, never reset)."""
        self.solver_failures = 0
        """Programs no solver solved (do nothing was played)."""

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "optim simulates: it needs the planner context"
        obs, s = context.observation, self.settings
        max_rho = float(obs.rho[context.zone_lines].max(initial=0.0))  # its zone's danger
        mask = observation["action_mask"]
        if max_rho > s.rho_danger:
            return self.relieve(obs, context, mask)
        if max_rho < s.rho_safe:
            return self.recover(obs, context, mask)
        return 0

    # ----- the two modes ------------------------------------------------------------------
    def relieve(self, obs: BaseObservation, context: PlannerContext, mask: np.ndarray) -> int:
        """Danger mode: the relieving move offered as the ``redispatch`` intent (else 0)."""
        found = self.relieving_move(obs, context, bool(mask[REDISPATCH]))
        return 0 if found is None else self._offer(context, "redispatch", *found)

    def relieving_move(self, obs: BaseObservation, context: PlannerContext,
                       allowed: bool = True) -> tuple[BaseAction, Prediction] | None:
        """The relieving move and its prediction when it is predicted safe and beats do
        nothing by ``min_gain``; None otherwise, or when not ``allowed`` (the program is
        solved all the same). Nothing is offered: the caller decides."""
        s = self.settings
        base, pred = self._base(obs, context.do_nothing())
        controls = _controls(obs, base or obs, _susceptances(obs), False, s, _zone(context))
        action = self._solve(obs, controls, np.zeros(controls.problem.lower.size),
                             _prices(controls, s), s.relieve_flow_weight)
        if action is None or not allowed:
            return None
        check = self._predict(obs, action)
        return (action, check) if check.ok and check.max_rho < pred.max_rho - s.min_gain else None

    def recover(self, obs: BaseObservation, context: PlannerContext, mask: np.ndarray) -> int:
        """Safe mode: a reconnection and the move back toward the reference state, offered
        as an intent when predicted out of danger (else 0)."""
        s = self.settings
        free = np.flatnonzero(~obs.line_status & (obs.time_before_cooldown_line == 0))
        reconnect = (obs.action_helper({"set_line_status": [(int(free[0]), 1)]})
                     if free.size and mask[RECONNECT] else None)
        zone = _zone(context)
        if reconnect is None and not self._off_reference(obs, zone):
            return 0
        base, pred = self._base(obs, context.do_nothing() if reconnect is None else reconnect)
        if base is None:
            return 0
        controls = _controls(obs, base, _susceptances(obs), True, s, zone)
        target = self._reference_moves(obs, controls)
        action = self._solve(obs, controls, target, np.full(target.size, s.recover_weight),
                             s.recover_flow_weight, into=reconnect)
        intent = "redispatch" if reconnect is None else "reconnect_line"
        if action is not None and mask[INTENTS.index(intent)]:
            check = self._predict(obs, action)
            if check.ok and check.max_rho < s.rho_danger:
                return self._offer(context, intent, action, check)
        if reconnect is not None and pred.max_rho < s.rho_danger:
            return self._offer(context, "reconnect_line", reconnect, pred)
        return 0

    # ----- helpers ---------------------------------------------------------------------------
    def _off_reference(self, obs: BaseObservation, zone: np.ndarray | None = None) -> bool:
        """Whether anything is left to undo: dispatch, curtailment, storage off target (of
        the units of ``zone``, every unit when None)."""
        sparse = self.settings.margin_sparse
        gens = np.ones(obs.n_gen, bool) if zone is None else zone[obs.gen_to_subid]
        if (np.abs(obs.target_dispatch[gens]) > sparse).any():
            return True
        if ((obs.gen_p_before_curtail - obs.gen_p)[obs.gen_renewable & gens] > sparse).any():
            return True
        if obs.n_storage and obs.action_helper.supports_type("set_storage"):
            units = np.ones(obs.n_storage, bool) if zone is None else zone[obs.storage_to_subid]
            target = self.settings.storage_target * obs.storage_Emax
            step_mwh = obs.storage_max_p_absorb * obs.delta_time / 60.0
            off = np.abs(obs.storage_charge - target) > 0.5 * step_mwh + sparse
            return bool((off & units).any())
        return False

    def _reference_moves(self, obs: BaseObservation, controls: _Controls) -> np.ndarray:
        """The moves that would reach the reference state at once (the program's target)."""
        target_soc = self.settings.storage_target * obs.storage_Emax[controls.storages]
        per_hour = 60.0 / obs.delta_time
        return np.concatenate([
            -obs.target_dispatch[controls.gens].astype(float),
            -(controls.before_curtail - controls.base_p),
            (target_soc - obs.storage_charge[controls.storages]) * per_hour,
        ])

    def _solve(self, obs: BaseObservation, controls: _Controls, target: np.ndarray,
               weight: np.ndarray, flow_weight: float,
               into: BaseAction | None = None) -> BaseAction | None:
        solution = solve_dispatch(controls.problem, target, weight, self.settings.margin,
                                  flow_weight)
        if solution is None:
            self.solver_failures += 1
            return None
        return _to_action(obs, controls, solution.controls, self.settings.margin_sparse, into)

    def _base(self, obs: BaseObservation, action: BaseAction
              ) -> tuple[BaseObservation | None, Prediction]:
        """The predicted next state of ``action`` (None when the simulation failed) and its
        summary; the returned observation is a copy, so later simulations leave it be."""
        self.simulations += 1
        try:
            sim_obs, _reward, done, info = simulate_step(obs, action)
        except Exception as exc:  # noqa: BLE001 - a failed simulation is an unsafe one
            return None, Prediction(UNSAFE_RHO, False, f"simulate raised {type(exc).__name__}")
        pred = summarise(sim_obs, done, info)
        return (sim_obs.copy() if pred.ok else None), pred

    def _predict(self, obs: BaseObservation, action: BaseAction) -> Prediction:
        self.simulations += 1
        return predict(obs, action)

    @staticmethod
    def _offer(context: PlannerContext, intent: str, action: BaseAction,
               prediction: Prediction) -> int:
        context.offer(intent, Proposal(action, intent, prediction=prediction))
        return INTENTS.index(intent)
