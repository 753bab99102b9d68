"""The planners' parallel face: a PettingZoo ``ParallelEnv`` for multi-agent trainers.

TorchRL's MAPPO, BenchMARL and RLlib's multi-agent stack consume PettingZoo's *parallel*
API. :func:`parallel_env` takes the options of :func:`hierzoo.env` and exposes the planners
only: they act at once, and the step then runs what the AEC env runs between its turns
(the planners' proposals grounded and merged, the coordinator, the shield's verdict, the
grid step). The AEC env stays the reference: one parallel step is exactly one AEC cycle,
with the shield following its mask.

| | |
|---|---|
| agents | ``planner_0`` … ``planner_{n-1}`` (no shield agent: it runs inside ``step``) |
| actions, observations | each planner's, as in :mod:`hierzoo.aec` (``{"observation", "action_mask"}``) |
| rewards | the team's Grid2Op reward of the step, the same for every planner |
| termination | game over terminates every planner; ``max_steps`` or the chronic's end truncates; the agents list is then empty |
| infos | the AEC env's :data:`~hierzoo.aec.INFO_KEYS`: the verdict (``vetoed``, ``replaced``), power flows (``simulations``), ``max_rho`` … |
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from hierzoo.aec import raw_env
from hierzoo.cycle import play_cycle


class ParallelGridEnv(ParallelEnv):
    """hierzoo's planners acting at once; the shield and the grid step inside :meth:`step`."""

    metadata = {"name": "hierzoo_parallel_v0", "render_modes": ["human", "ansi"],
                "is_parallelizable": True}

    def __init__(self, **options: Any):
        self.aec = raw_env(**options)
        self.possible_agents = list(self.aec.planners)
        self.agents: list[str] = []
        self.render_mode = self.aec.render_mode

    def observation_space(self, agent: str) -> gym.spaces.Space:
        return self.aec.observation_space(agent)

    def action_space(self, agent: str) -> gym.spaces.Space:
        return self.aec.action_space(agent)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, Any], dict[str, dict[str, float]]]:
        self.aec.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return ({a: self.aec.observe(a) for a in self.agents},
                {a: dict(self.aec.infos[a]) for a in self.agents})

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("the episode is over (game over or step cap): call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"step() needs an action for every planner: missing {missing}")
        play_cycle(self.aec, actions)  # the planners in the AEC order, then the shield
        agents, aec = self.agents, self.aec
        rewards = {a: aec.rewards[a] for a in agents}
        terminations = {a: aec.terminations[a] for a in agents}
        truncations = {a: aec.truncations[a] for a in agents}
        infos = {a: dict(aec.infos[a]) for a in agents}
        observations = {a: aec.observe(a) for a in agents}
        if any(terminations.values()) or any(truncations.values()):
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def render(self) -> str | None:
        return self.aec.render()

    def close(self) -> None:
        self.aec.close()

    def state(self) -> np.ndarray:
        """The whole grid for a centralised critic: the shield's view (grid context and
        the last verdict), the same on every grid size."""
        return self.aec.observe("shield_0")["observation"]


def parallel_env(**options: Any) -> ParallelGridEnv:
    """A :class:`ParallelGridEnv` with the options of :func:`hierzoo.env` (``grid``,
    ``planners``, ``zones``, ``shield``, ``judge_merge`` …)."""
    return ParallelGridEnv(**options)
