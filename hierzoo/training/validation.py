"""Learning curves: the current policy, greedy, on a fixed validation set."""

from __future__ import annotations

from typing import Any

import numpy as np

from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed
from hierzoo.evaluation.training_episodes import validation_scenario
from hierzoo.planners.policy import PolicyPlanner, RowPolicy


class Validator:
    """Plays :func:`validation_scenario` (training-pool outages at their own starts) behind
    the rollout shield in the learner's process and returns ``charts/val_*`` scalars. It
    touches no generator of the training, so a run with validation has the weights of one
    without."""

    def __init__(self, grid: str, episodes: int, mode: str, shield: str, budget: int):
        self.scenario = validation_scenario(grid, episodes)
        self.env_kwargs = {"mode": mode, "shield": shield, "budget": budget}
        self.env: Any = None

    def __call__(self, net: RowPolicy, mode: str) -> dict[str, float]:
        if self.scenario is None:  # no training pool on this grid
            return {}
        if self.env is None:
            import hierzoo

            self.env = hierzoo.raw_env(**self.scenario.env_kwargs(), **self.env_kwargs)
        planner = PolicyPlanner(net, mode)
        records = [run_episode(self.env, planner, self.scenario, ep, episode_seed(0, ep.index),
                               "validation", self.scenario.max_steps)
                   for ep in self.scenario.episodes]
        return {f"charts/val_{name}": float(np.mean([r[key] for r in records]))
                for name, key in (("survival", "survived"), ("length", "steps"),
                                  ("return", "reward"), ("vetoes", "vetoes"))}

    def close(self) -> None:
        """Close the validation env (built at the first call)."""
        if self.env is not None:
            self.env.close()
            self.env = None
