"""A learned planner that prunes the teacher's search: the policy ranks, a bounded search decides.

An imitated policy (:mod:`train.imitate`) ranks the intents well but cannot see their
outcomes: on the DAgger data of ``runs/imitate_s1`` its first choice matched the search
teacher's acting intent in 74% of the danger states, its two first choices in 96%.
So in danger this planner grounds only the policy's ``top_k`` legal intents (2 by
default, instead of the teacher's five) and keeps the best of them and doing nothing by the
teacher's score (:meth:`hierzoo.agents.teacher.SearchTeacher.danger_scores`: one-step prediction
with the protections' overflow timers); out of danger it plays the policy's own choice
(reconnect, revert a split or do nothing), with no search at all. The search is bounded
by ``top_k`` × the grounding budget plus one simulation per step in danger.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from hierzoo.agents.planners import PlannerContext
from hierzoo.agents.policy import PolicyPlanner, RowPolicy, load_policy
from hierzoo.agents.teacher import SearchTeacher


class GuidedPlanner(PolicyPlanner):
    """The policy's choice out of danger; in danger, the best of its ``top_k`` intents."""

    name = "guided"

    def __init__(self, net: RowPolicy, mode: str = "hierarchical", top_k: int = 2,
                 rho_danger: float = 0.95):
        if mode != "hierarchical":
            raise ValueError("the guided planner ranks intents: it needs a hierarchical policy")
        if top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k}")
        super().__init__(net, mode, greedy=True)
        self.top_k = top_k
        self.scorer = SearchTeacher(rho_danger=rho_danger)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, greedy: bool = True) -> GuidedPlanner:
        net, data = load_policy(path)
        return cls(net, data.get("mode", "hierarchical"))

    @property
    def simulations(self) -> int:
        """Power flows of the search (the evaluation loop reads it like the expert's)."""
        return self.scorer.simulations

    @torch.no_grad()
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        rows = torch.as_tensor(observation["observation"]).unsqueeze(0)
        mask = torch.as_tensor(observation["action_mask"], dtype=torch.bool).unsqueeze(0)
        logits = self.net(rows, mask)[0][0].numpy()
        assert context is not None, "the guided planner searches: it needs the planner context"
        if float(context.observation.rho.max()) <= self.scorer.rho_danger:
            return int(logits.argmax())
        legal = [int(k) for k in np.argsort(-logits, kind="stable") if k and mask[0, k]]
        scores = self.scorer.danger_scores(context, legal[: self.top_k])
        return int(min(scores, key=lambda k: (scores[k], k)))
