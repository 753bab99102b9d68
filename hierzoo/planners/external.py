"""Any grid2op agent as a hierzoo planner: ``--controller agent:MODULE:CLASS[+SHIELD]``.

The agents this field runs are grid2op ``BaseAgent``\\ s. :class:`AgentPlanner` plays one in
hierzoo's episodes (the same starts, locked outages, seeds, records, traces and report):

- the agent is built once per process as ``CLASS(action_space)``, the grid's own action
  space, the first time it acts (grid2op's ``DoNothingAgent``, ``RandomAgent`` and
  l2rpn-baselines' agents take that; a class that needs more is wrapped in a small
  subclass or factory function of the same signature);
- each step it gets ``agent.act(observation, reward=0.0, done=False)`` with the live grid2op
  observation (hierzoo's episodes do not pass rewards to planners), after ``agent.seed(seed)``
  and ``agent.reset(observation)`` at an episode's first step where it has them;
- its action is the step's proposal (:meth:`hierzoo.planner.PlannerContext.play`): with
  ``+SHIELD`` a hierzoo shield judges it; grid2op still judges it on ``env.step``.

An agent that raises fails its episode (``failure_mode="error"``), not the run. A bad
spelling, a missing module or class is one :class:`AgentSpecError` line, up front.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from hierzoo.planner import Planner, PlannerContext


class AgentSpecError(ValueError):
    """``agent:MODULE:CLASS`` that cannot be loaded (one line: what and the way out)."""


def agent_class(spec: str) -> Any:
    """The class (or factory) named by ``MODULE:CLASS``, imported; :class:`AgentSpecError`
    if the spelling is wrong, the module is missing or has no such name."""
    module, sep, name = spec.partition(":")
    if not sep or not module or not name or ":" in name:
        raise AgentSpecError(f"agent {spec!r}: spell it agent:MODULE:CLASS, e.g. "
                             "agent:grid2op.Agent:DoNothingAgent")
    try:
        found = getattr(importlib.import_module(module), name, None)
    except ImportError as exc:
        raise AgentSpecError(f"agent {spec!r}: cannot import {module!r} ({exc}): install it "
                             "or put it on PYTHONPATH") from None
    if not callable(found):
        raise AgentSpecError(f"agent {spec!r}: module {module!r} has no class or function "
                             f"{name!r}")
    return found


class AgentPlanner(Planner):
    """A grid2op agent behind hierzoo's planner protocol (flat mode; it always answers do
    nothing's index and plays its own action through the context)."""

    def __init__(self, spec: str):
        self.spec = spec
        self.name = f"agent:{spec}"
        self._build = agent_class(spec)
        self._agent: Any = None
        self._seed: int | None = None
        self._fresh = True

    def reset(self, seed: int | None = None) -> None:
        self._seed, self._fresh = seed, True

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        if context is None:  # no grid is live: nothing to hand the agent
            return 0
        obs = context.observation
        if self._agent is None:
            self._agent = self._build(context.grounder.space)
        if self._fresh:
            self._fresh = False
            if self._seed is not None and hasattr(self._agent, "seed"):
                self._agent.seed(self._seed)
            if hasattr(self._agent, "reset"):
                self._agent.reset(obs)
        context.play(self._agent.act(obs, 0.0, False))
        return 0
