"""A search teacher in the intent space: the bound that imitating it can reach.

The student (:class:`hierzoo.planners.policy.RowPolicy` in ``mode="hierarchical"``) chooses one of
the six intents, and the executor grounds it (the lowest one-step predicted max ρ among at
most ``budget`` candidates). This teacher chooses among the same intents, so its choices are
labels the student can copy, but it pays for a longer view:

1. Out of danger (max ρ ≤ ``rho_danger``): reconnect a line when the grounded reconnection
   is predicted below ``rho_safe``; otherwise, with split substations and max ρ below
   ``revert_below``, put one back on one bus when that is predicted to stay below
   ``revert_below`` (tidying up keeps the splits free for the next emergency); else nothing.
2. In danger: ground every legal intent, then score each grounded action (and do nothing)
   by its **look-ahead**: the action on the step's forecast (t+1), then ``horizon - 1``
   more steps of doing nothing on injections extrapolated linearly from the forecast
   (case14 forecasts only one step), chained in grid2op's ``Simulator``. The score is the
   worst max ρ over the horizon plus a penalty for each line the protections would trip:
   ``trip_penalty`` at t+1 (certain), ``late_trip_penalty`` later (the next steps' actions
   may still avoid it, and doing nothing after the action is pessimistic: the expert
   survives some cases by moving the overload every step). The simulator has no
   protections, so the overflow
   timers are carried here: a line above ρ 1 for more than the grid's allowed steps, or
   above the hard threshold, trips; the look stops at the first trip); a failed power flow
   is infinite. The best intent is taken if it beats doing nothing by ``min_gain``; a
   disconnection pays ``disconnect_penalty`` more (0.05).
   Carrying the timers is what lets it move an overload from one line to another before a
   line's timer runs out (measured on stress case 0001@48/L17: without them the teacher
   chose do nothing at step 2 and lost the line, the expert survived by alternating splits).

It reads only its :class:`~hierzoo.planner.PlannerContext` (observation, mode,
grounding). Power flows it computes itself are counted in :attr:`simulations`; the
executor's grounding of the chosen intent is counted by the env, as for any planner.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo import _grid2op
from hierzoo.actions.intents import INTENTS
from hierzoo.planner import Planner, PlannerContext

RECONNECT = INTENTS.index("reconnect_line")
DISCONNECT = INTENTS.index("disconnect_line")
REVERT = INTENTS.index("revert_topology")
#: The teacher's price of a disconnection in danger (also the guided planner's default).
DISCONNECT_PENALTY = 0.05


class SearchTeacher(Planner):
    """Grounds every intent in danger and keeps the one with the best short look-ahead."""

    name = "teacher"
    mode = "hierarchical"

    def __init__(self, rho_danger: float = 0.95, rho_safe: float = 1.0, horizon: int = 1,
                 min_gain: float = 0.01, revert_below: float = 0.8, trip_penalty: float = 10.0,
                 late_trip_penalty: float = 0.0, disconnect_penalty: float = DISCONNECT_PENALTY):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1 step, got {horizon}")
        self.rho_danger, self.rho_safe, self.horizon = rho_danger, rho_safe, horizon
        self.min_gain, self.revert_below = min_gain, revert_below
        self.trip_penalty, self.late_trip_penalty = trip_penalty, late_trip_penalty
        self.disconnect_penalty = disconnect_penalty
        """Added to the score of ``disconnect_line`` in danger: a switched-off line weakens
        the grid for the steps after the one the score sees (measured on stress case
        0001@48/L17: every one-step teacher switched off line 7 at step 196-198, predicted
        0.03 below the expert's split, and lost the grid a step later). The default is the
        rule of the teacher ``hier.pt`` imitates."""
        self.simulations = 0
        """Power flows computed by the teacher itself (read by the evaluation loop)."""

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "the search teacher grounds intents: it needs the context"
        if context.mode != "hierarchical":
            raise ValueError("the search teacher chooses intents: run it in mode='hierarchical'")
        mask = observation["action_mask"].astype(bool)
        scores = self.intent_scores(context, mask)
        return int(min(scores, key=lambda k: (scores[k], k))) if scores else 0

    def intent_scores(self, context: PlannerContext, mask: np.ndarray) -> dict[int, float]:
        """{intent: score} of the intents worth choosing now (lower is better; the chosen one
        is the minimum). Out of danger at most one intent is returned, with score 0."""
        obs = context.observation
        rho = float(obs.rho.max())
        if rho <= self.rho_danger:
            if mask[RECONNECT]:
                p = self._ground(context, "reconnect_line")
                if p is not None and p.max_rho < self.rho_safe:
                    return {RECONNECT: 0.0}
            if mask[REVERT] and rho < self.revert_below:
                p = self._ground(context, "revert_topology")
                if p is not None and p.max_rho < self.revert_below:
                    return {REVERT: 0.0}
            return {0: 0.0}
        return self.danger_scores(context, [int(k) for k in np.flatnonzero(mask) if k])

    def danger_scores(self, context: PlannerContext, intents: list[int]) -> dict[int, float]:
        """{intent: look-ahead score} of do nothing and of each of ``intents`` grounded
        (an intent with nothing safe to ground is left out); acting pays ``min_gain``."""
        obs = context.observation
        sim = obs.get_simulator()
        flows = self._injections(obs)
        self._protections(obs)
        noop = context.do_nothing()
        scores = {0: self._look_ahead(sim, noop, noop, flows)}
        for k in intents:
            proposal = context.ground(INTENTS[k])
            self.simulations += proposal.simulations
            if proposal.kind == "do_nothing":  # nothing safe in this intent
                continue
            scores[k] = self._look_ahead(sim, proposal.action, noop, flows) + self.min_gain
            if k == DISCONNECT:
                scores[k] += self.disconnect_penalty
        return scores

    # ----- helpers -----------------------------------------------------------------------
    def _ground(self, context: PlannerContext, kind: str) -> Any:
        proposal = context.ground(kind)
        self.simulations += proposal.simulations
        return proposal.prediction if proposal.kind == kind else None

    def _injections(self, obs: BaseObservation) -> list[tuple[np.ndarray, ...]]:
        """(gen_p, load_p, load_q) for t+1 … t+horizon: the forecast, then its linear trend."""
        load_p, load_q, gen_p, _, _ = obs.get_forecast_arrays()
        d_gen, d_lp, d_lq = gen_p[1] - gen_p[0], load_p[1] - load_p[0], load_q[1] - load_q[0]
        pmax = type(obs).gen_pmax
        out = []
        for h in range(1, self.horizon + 1):
            g = np.clip(gen_p[1] + (h - 1) * d_gen, 0.0, pmax)
            out.append((g, load_p[1] + (h - 1) * d_lp, load_q[1] + (h - 1) * d_lq))
        return out

    def _protections(self, obs: BaseObservation) -> None:
        """The overflow timers and thresholds of this grid, read from the observation."""
        params = _grid2op.simulation_parameters(obs)
        self._allowed = int(params.NB_TIMESTEP_OVERFLOW_ALLOWED)
        self._hard = float(params.HARD_OVERFLOW_THRESHOLD)
        self._timers = np.asarray(obs.timestep_overflow, dtype=int)

    def _look_ahead(self, sim: Any, action: BaseAction, noop: BaseAction,
                    flows: list[tuple[np.ndarray, ...]]) -> float:
        """Worst max ρ over the horizon, ``action`` now then do nothing, plus the trips'
        penalty; inf on failure."""
        worst, state, timers = 0.0, sim, self._timers.copy()
        for h, (gen_p, load_p, load_q) in enumerate(flows):
            act = action if h == 0 else noop
            try:
                state = state.predict(act, new_gen_p=gen_p, new_load_p=load_p,
                                      new_load_q=load_q, do_copy=h == 0)
            except Exception:  # noqa: BLE001 - any simulator failure is unsafe
                return float("inf")
            self.simulations += 1
            if not state.converged:
                return float("inf")
            line_rho = np.asarray(state.current_obs.rho, dtype=float)
            rho = float(line_rho.max())
            if not np.isfinite(rho):
                return float("inf")
            worst = max(worst, rho)
            timers = np.where(line_rho > 1.0, timers + 1, 0)
            trips = int(np.count_nonzero((timers > self._allowed) | (line_rho > self._hard)))
            if trips:
                return worst + trips * (self.trip_penalty if h == 0 else self.late_trip_penalty)
        return worst


def teacher_target(teacher: Planner, env: Any, mask: np.ndarray, temperature: float,
                   student_mask: np.ndarray | None = None) -> tuple[int, np.ndarray, int]:
    """An imitation label of ``env``'s state: (label, target distribution over the intents
    (one-hot at T=0), the teacher's own choice).

    The label and target are the teacher's best among the intents ``student_mask`` allows
    (default ``mask``): with do nothing masked out in danger, its best acting intent. When
    the teacher scored none of them (nothing safe to ground) the target is all zeros (no
    loss) and the label is the teacher's own choice."""
    student_mask = mask if student_mask is None else student_mask
    target = np.zeros(len(mask), np.float32)
    if not hasattr(teacher, "intent_scores"):  # a teacher without scores: its choice only
        label = teacher.act({"action_mask": mask}, env.planner_context("planner_0"))
        if student_mask[label]:
            target[label] = 1.0
        return label, target, label
    scores = teacher.intent_scores(env.planner_context("planner_0"), mask)
    own = int(min(scores, key=lambda k: (scores[k], k)))
    scores = {k: v for k, v in scores.items() if student_mask[k]}
    if not scores:
        return own, target, own
    label = int(min(scores, key=lambda k: (scores[k], k)))
    finite = {k: v for k, v in scores.items() if np.isfinite(v)}
    if temperature <= 0 or len(finite) < 2:
        target[label] = 1.0
        return label, target, own
    best = scores[label]
    for k, v in finite.items():
        target[k] = np.exp(-(v - best) / temperature)
    return label, target / target.sum(), own
