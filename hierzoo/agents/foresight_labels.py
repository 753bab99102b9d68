"""Foresight in the student's own action space: soft labels a student of intents can learn.

:class:`~hierzoo.agents.foresight.ForesightPlanner` searches concrete sequences that no
planner of intents can play. A student (:class:`hierzoo.agents.policy.RowPolicy`,
hierarchical) chooses one of the six intents, which the executor grounds. So this teacher
asks, at each state, **which intents, grounded as the executor grounds them now, then
followed by the continuation policy (the expert's one-step rule) for ``horizon`` steps on
copies of the real future, survive**. It keeps the foresight teacher's plan (one copy kept
``horizon`` steps ahead, one power flow a step while the student follows it):

- the plan survives the horizon and the grid is out of danger: the plan's first action is
  the label (its intent, :func:`hierzoo.actions.intents.kind_of`, when the mask allows it),
  at no search;
- the plan dies within the horizon (**before danger too**: that is what teaches acting
  early), or max ρ is above ``rho_danger``: every legal intent is grounded and rolled out,
  and each is scored ``LIFE_STEP × (horizon - steps survived) + worst max ρ`` (+ ``min_gain``
  to act), lower is better. With a temperature, :func:`hierzoo.agents.teacher.teacher_target`
  turns the scores into a distribution that puts its mass on the intents whose sequences
  survive, by their margins (a sequence that lives one step less weighs ``exp(-10/T)``). The best rollout becomes the
  plan, so a student that follows it pays nothing more the next steps.

As a controller (``foresight_intents``) it plays its best intent: the bound of what a
student of intents can learn from foresight. It is a teacher: privileged like
``foresight``, never deployed.
"""

from __future__ import annotations

import numpy as np

from hierzoo.actions.intents import INTENTS, kind_of
from hierzoo.agents.foresight import ForesightPlanner, Rollout
from hierzoo.agents.planners import PlannerContext

#: A step of life lost within the horizon outweighs any loading (ρ ≥ 2 trips at once).
LIFE_STEP = 10.0


class IntentForesight(ForesightPlanner):
    """Scores the intents by rollouts on copies of the real future (soft labels)."""

    name = "foresight_intents"
    mode = "hierarchical"
    privileged = True

    def __init__(self, horizon: int = 12, continuation_simulations: int = 10,
                 rho_danger: float = 0.95, min_gain: float = 0.01):
        """``continuation_simulations``: the continuation expert's predictions per step in
        danger (10: six rollouts per search, not one); ``rho_danger``: above it every intent is
        scored even when the plan survives (soft labels where the student must act)."""
        super().__init__(horizon=horizon, continuation_simulations=continuation_simulations)
        self.rho_danger, self.min_gain = rho_danger, min_gain
        self.labelled = 0
        """States scored by rollouts (the rest took the plan's first action)."""
        self.last_scores: dict[int, float] = {}
        """The last state's scores (what :meth:`intent_scores` returned)."""
        self.last_survivors: list[int] = []
        """The last scored state's intents whose sequences live to the horizon."""

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "the foresight labeller grounds intents: it needs the context"
        scores = self.intent_scores(context, observation["action_mask"].astype(bool))
        return int(min(scores, key=lambda k: (scores[k], k)))

    def intent_scores(self, context: PlannerContext, mask: np.ndarray) -> dict[int, float]:
        """{intent: score}, lower is better; one intent (score 0) when the plan needs no search."""
        if self._port is None:
            raise RuntimeError("the foresight labeller needs the real future: bind it with "
                               "hierzoo.agents.privileged.bind_privileged(planner, env)")
        obs = context.observation
        plan = self._current_plan(obs.rho)
        danger = float(obs.rho.max()) > self.rho_danger
        planned = INTENTS.index(kind_of(plan.actions[0]))
        if self._survives(plan) and not danger and mask[planned]:
            return self._follow(plan, {planned: 0.0})
        self.labelled += 1
        rollouts = {int(k): self._rollout(context, int(k), plan) for k in np.flatnonzero(mask)}
        rollouts = {k: r for k, r in rollouts.items() if r is not None}
        scores = {k: self._score(r) + (self.min_gain if k else 0.0) for k, r in rollouts.items()}
        best = min(scores, key=lambda k: (scores[k], k))
        self.last_survivors = sorted(k for k, r in rollouts.items() if self._survives(r))
        self._plan = rollouts[best]
        for r in [plan, *rollouts.values()]:
            if r is not self._plan:
                r.close()  # closing twice is harmless (the plan may be a rollout too)
        return self._follow(self._plan, scores)

    def _follow(self, plan: Rollout, scores: dict[int, float]) -> dict[int, float]:
        """Take the plan's first action off it (the label needs no execution) and return
        ``scores``."""
        self._advance(plan)
        self.last_scores = scores
        return scores

    def _rollout(self, context: PlannerContext, intent: int, plan: Rollout) -> Rollout | None:
        """The intent grounded as the executor grounds it, then the continuation (None: the
        intent grounds to nothing safe). When that is the plan's own first action, the plan is
        that rollout already (copies are exact): it is not played twice."""
        proposal = context.ground(INTENTS[intent])
        self.simulations += proposal.simulations
        if intent and proposal.kind == "do_nothing":
            return None
        if plan.actions and proposal.action == plan.actions[0]:
            return plan
        r = Rollout(env=self._copy(None))
        self.rollouts += 1
        self._step(r, proposal.action)
        self._extend(r)
        return r

    def _score(self, r: Rollout) -> float:
        alive, neg_worst, _ = r.score(self.horizon)
        return LIFE_STEP * (self.horizon - alive) + (-neg_worst if np.isfinite(neg_worst) else 2.0)
