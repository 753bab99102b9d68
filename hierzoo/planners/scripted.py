"""The scripted planners: do nothing, random, and reconnect (grid2op's RecoPowerlineAgent)."""

from __future__ import annotations

import numpy as np

from hierzoo.actions.intents import INTENTS
from hierzoo.planner import Planner, PlannerContext


class DoNothingPlanner(Planner):
    name = "donothing"

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        return 0


class RandomPlanner(Planner):
    """Uniform over the currently legal actions (the paper's "random" planner)."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        return int(self.rng.choice(np.flatnonzero(observation["action_mask"])))


class ReconnectPlanner(Planner):
    """Reconnect a line whenever one can be (grid2op's RecoPowerlineAgent), else do nothing."""

    name = "reconnect"

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "the reconnect planner reads the action layout"
        mask = observation["action_mask"]
        if context.mode == "hierarchical":
            reco = INTENTS.index("reconnect_line")
            return reco if mask[reco] else 0
        legal = np.flatnonzero(context.layout.reconnections(mask))
        return context.layout.reconnect(legal[0]) if len(legal) else 0

