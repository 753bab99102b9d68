"""The teacher-only hook: the real future of an episode, for planners that declare it.

No deployed planner sees the environment: it reads its view and its
:class:`~hierzoo.agents.planners.PlannerContext` (the observation, ``simulate`` and
forecasts). A *teacher* that bounds what a student can learn may see more: copies of the
grid2op env that play the real future of the same chronic, with the same locked outage
and opponent (grid2op's ``env.copy()``, exact: ``tests/test_foresight.py``), and it may
execute a concrete action that no planner layout holds (a redispatch, a split with a
redispatch).

The hook is given by the evaluation's episode loop
(:func:`hierzoo.evaluation.episodes.run_episode`) through :func:`bind_privileged`, and only
to a planner whose class says ``privileged = True`` (:class:`hierzoo.agents.foresight.ForesightPlanner`).
Learned planners and the shipped ``hier+safer`` never declare it, and the context they get
holds no reference to the env.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv


class FuturePort:
    """What a privileged planner may do beyond its context: copy the env, read the chronic's
    coming injections, execute an action."""

    __slots__ = ("_raw",)

    def __init__(self, raw_env: Any):
        self._raw = raw_env

    def copy(self) -> BaseEnv:
        """A copy of the grid2op env in its current state (the caller closes it)."""
        return self._raw.grid_env.copy()

    def injections(self, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The chronic's next ``steps`` rows (fewer at its end): load p and q, production p
        and voltage, as the real env will play them (an exact forecast; the caller reads)."""
        data = self._raw.grid_env.chronics_handler.real_data.data
        rows = slice(data.current_index + 1, data.current_index + 1 + steps)
        return tuple(np.asarray(a[rows], dtype=np.float32)
                     for a in (data.load_p, data.load_q, data.prod_p, data.prod_v))

    def execute(self, action: BaseAction) -> None:
        """Execute ``action`` at this step in place of the planners' grounded proposals
        (the shield still judges it); valid for one step."""
        self._raw.cycle.override = action


def is_privileged(planner: Any) -> bool:
    """Does ``planner``'s class (or ``planner``, a class) declare itself a teacher that may
    see the real future? An instance attribute does not count."""
    cls = planner if isinstance(planner, type) else type(planner)
    return getattr(cls, "privileged", False) is True


def bind_privileged(planner: Any, raw_env: Any) -> None:
    """Give ``raw_env``'s future to ``planner`` if (and only if) it is privileged."""
    if is_privileged(planner):
        planner.bind_future(FuturePort(raw_env.unwrapped))
