"""Scripted planners: do-nothing, uniform random over the mask, reconnect when possible.

A planner maps one planner observation (``{"observation", "action_mask"}``) to an action
index. Scripted ones may also look at the raw env (its ``mode``), learned ones never do.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from hierzoo.intents import INTENTS


class Planner(ABC):
    """Chooses one planner action per AEC cycle."""

    name = "planner"

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Called at the start of each episode; seed any randomness here."""

    @abstractmethod
    def act(self, observation: dict[str, np.ndarray], env: Any) -> int:
        """An action allowed by ``observation["action_mask"]``."""


class DoNothingPlanner(Planner):
    name = "donothing"

    def act(self, observation: dict[str, np.ndarray], env: Any) -> int:
        return 0


class RandomPlanner(Planner):
    """Uniform over the currently legal actions (the paper's "random" planner)."""

    name = "random"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, observation: dict[str, np.ndarray], env: Any) -> int:
        return int(self.rng.choice(np.flatnonzero(observation["action_mask"])))


class ReconnectPlanner(Planner):
    """Reconnect a line whenever one can be (grid2op's RecoPowerlineAgent), else do nothing."""

    name = "reconnect"

    def act(self, observation: dict[str, np.ndarray], env: Any) -> int:
        mask = observation["action_mask"]
        if env.mode == "hierarchical":
            reco = INTENTS.index("reconnect_line")
            return reco if mask[reco] else 0
        n_line = env.grounder.catalog.n_line
        legal = np.flatnonzero(mask[1 + n_line : 1 + 2 * n_line])
        return int(1 + n_line + legal[0]) if len(legal) else 0


PLANNERS: dict[str, type[Planner]] = {
    p.name: p for p in (DoNothingPlanner, RandomPlanner, ReconnectPlanner)
}
