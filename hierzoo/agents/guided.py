"""A learned planner that prunes the search teacher's search: the policy ranks, a bounded search decides.

An imitated policy (:mod:`train.imitate`) ranks the intents well but cannot see their
outcomes: its first choice matches the search teacher's in about half the states in danger,
its first three in most (``docs/IMITATION.md``). So in danger (max ρ above ``rho_danger``)
this planner grounds only the policy's ``top_k`` legal acting intents and keeps the one
predicted least loaded, or do nothing when none beats doing nothing by ``min_gain``; out of
danger it plays the policy's own choice, with no search at all.

The score is the search teacher's one-step rule (:class:`hierzoo.agents.teacher.CautiousTeacher`
with ``disconnect_penalty``), read from predictions already paid for: a grounded intent's
score is its grounding's predicted max ρ (the grounding rejects any candidate whose
simulation trips a line), and do nothing's prediction is shared with the shield
(:meth:`hierzoo.actions.intents.Grounder.predict_do_nothing`). A step in danger therefore
costs at most ``top_k`` groundings and one simulation.
"""

from __future__ import annotations

import inspect
import math
import os

import numpy as np
import torch

from hierzoo.actions.intents import INTENTS
from hierzoo.agents.planners import PlannerContext
from hierzoo.agents.policy import CheckpointError, PolicyPlanner, RowPolicy, load_policy

DISCONNECT = INTENTS.index("disconnect_line")


class GuidedPlanner(PolicyPlanner):
    """The policy's choice out of danger; in danger, the best of its ``top_k`` intents."""

    name = "guided"

    def __init__(self, net: RowPolicy, mode: str = "hierarchical", top_k: int = 3,
                 rho_danger: float = 0.95, disconnect_penalty: float = 0.05,
                 min_gain: float = 0.01, stop_below: float | None = None):
        """``disconnect_penalty`` is added to a disconnection's score (a switched-off line
        weakens the grid for the steps the one-step score does not see: the teacher_dp rule).
        ``stop_below``: the search stops at the first intent, in the policy's order, whose
        grounding is predicted at or below it (``None``: always ground all ``top_k``)."""
        if mode != "hierarchical":
            raise ValueError("the guided planner ranks intents: it needs a hierarchical policy")
        if isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1:
            raise ValueError(f"top_k must be an integer >= 1, got {top_k!r}")
        super().__init__(net, mode, greedy=True)
        self.top_k, self.rho_danger = top_k, rho_danger
        self.disconnect_penalty, self.min_gain = disconnect_penalty, min_gain
        self.stop_below = stop_below
        self._search_flows = 0

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, greedy: bool = True) -> GuidedPlanner:
        """The checkpoint's ``search`` key (a dict of this class's options) sets the search."""
        net, data = load_policy(path)
        search = data.get("search", {})
        known = inspect.signature(cls.__init__).parameters.keys() - {"self", "net", "mode"}
        if not isinstance(search, dict) or set(search) - known:
            bad = sorted(set(search) - known) if isinstance(search, dict) else search
            raise CheckpointError(f"checkpoint {path}: search key holds {bad!r}, not options "
                                  f"among {', '.join(sorted(known))}: fix or retrain it")
        try:
            return cls(net, data.get("mode", "hierarchical"), **search)
        except ValueError as exc:
            raise CheckpointError(f"checkpoint {path}: {exc}") from None

    @property
    def simulations(self) -> int:
        """Power flows of the search (the evaluation loop reads it like the expert's)."""
        return self._search_flows

    @torch.no_grad()
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        rows = torch.as_tensor(observation["observation"]).unsqueeze(0)
        mask = torch.as_tensor(observation["action_mask"], dtype=torch.bool).unsqueeze(0)
        logits = self.net(rows, mask)[0][0].numpy()
        if context is None:
            raise ValueError("the guided planner searches: call act(observation, context)")
        if float(context.observation.rho.max()) <= self.rho_danger:
            return int(logits.argmax())
        legal = [int(k) for k in np.argsort(-logits, kind="stable") if k and mask[0, k]]
        noop, flows = context.predict_do_nothing()
        self._search_flows += flows
        best, best_score = 0, noop.max_rho if noop.ok else math.inf
        for k in legal[: self.top_k]:
            proposal = context.ground(INTENTS[k])
            self._search_flows += proposal.simulations
            if proposal.kind == "do_nothing" or proposal.prediction is None:
                continue  # nothing safe to run in this intent
            score = proposal.prediction.max_rho + self.min_gain
            score += self.disconnect_penalty if k == DISCONNECT else 0.0
            if score < best_score:
                best, best_score = k, score
            if self.stop_below is not None and proposal.prediction.max_rho <= self.stop_below:
                break
        return best
