"""The foresight search without the privilege: sequences searched on forecast envs.

:class:`~hierzoo.agents.foresight.ForesightPlanner` searches copies of the *real* future, a
privilege no deployed planner has. This planner runs the same plan-and-search on what a
deployed planner may use: its observation and grid2op's forecasts. Each copy is a forecast
env (``obs.get_env_from_external_forecasts``) that starts from the observed state (line
status, topology, overflow timers, cooldowns, dispatch) and plays the observation's own
forecast of the next step, held for the rest of the horizon (persistence: the bundled
grids forecast one step ahead). Searching it measures how much of the teacher's gain
survives without the real future, and it is the search a student may learn to prune.

What changes against the teacher:

- the plan is a prediction, not the real future: it is kept while the real loadings stay
  within ``tolerance`` of what it predicted (a larger gap drops it and counts a
  divergence), and re-planned from the observation otherwise;
- predictions at a forecast node go through ``simulate`` at ``time_step=0`` (the node's
  own injections; :func:`hierzoo.predict.simulation.simulate_step`);
- the chosen action is offered as the grounding of its kind of intent
  (:meth:`~hierzoo.agents.planners.PlannerContext.offer`), so it plays in the hierarchical
  layout and any shield judges it; an intent the mask forbids is not played.

Every power flow is counted in :attr:`simulations`, as the teacher counts them; building a
forecast env or copying one is counted in :attr:`copies`.
"""

from __future__ import annotations

import numpy as np
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import INTENTS, Proposal, kind_of
from hierzoo.agents.foresight import ForesightPlanner
from hierzoo.agents.planners import PlannerContext

#: A forecast env holds this many horizons of rows: a plan kept for several real steps is
#: extended a step per step on the env it was built on.
PLAN_ROWS = 4


def forecast_env(obs: BaseObservation, steps: int) -> BaseEnv:
    """A grid2op env at ``obs``'s state that plays ``steps`` steps of its forecast: the
    observation's forecast rows, the last one held to ``steps`` (the caller closes it)."""
    load_p, load_q, gen_p, gen_v, _ = obs.get_forecast_arrays()

    def rows(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a)[:steps]
        return np.concatenate([a, np.repeat(a[-1:], steps - len(a), axis=0)])

    env = obs.get_env_from_external_forecasts(rows(load_p), rows(load_q), rows(gen_p), rows(gen_v))
    env.reset()
    return env


class ForecastForesight(ForesightPlanner):
    """The teacher's plan-and-search, played on forecast envs built from the observation."""

    name = "foresight_forecast"
    mode = "hierarchical"
    privileged = False

    def __init__(self, tolerance: float = 0.03, **options):
        """``tolerance``: the largest gap between a line's real and planned loading at which
        the plan is kept. ``options``: those of
        :class:`~hierzoo.agents.foresight.ForesightPlanner` (horizon, width, ...)."""
        super().__init__(**options)
        if not tolerance >= 0:
            raise ValueError("tolerance must be >= 0")
        self.tolerance = tolerance
        self._obs: BaseObservation | None = None
        self._root: BaseEnv | None = None

    def bind_future(self, port) -> None:  # pragma: no cover - never privileged
        raise RuntimeError("foresight_forecast plays on forecasts, never the real future")

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._close_root()

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "foresight_forecast reads the live observation"
        self._obs = context.observation
        self._close_root()
        action = self._next_action(self._obs)
        kind = kind_of(action)
        if kind == "do_nothing" or not observation["action_mask"][INTENTS.index(kind)]:
            return 0
        context.offer(kind, Proposal(action, kind))
        return INTENTS.index(kind)

    def _plan_holds(self, rho: np.ndarray) -> bool:
        """A forecast plan holds while every line's real loading is within ``tolerance`` of it."""
        return self._expected is None or float(np.abs(self._expected - rho).max()) <= self.tolerance

    # ----- copies are forecast envs -------------------------------------------------------------
    def _copy(self, env: BaseEnv | None) -> BaseEnv:
        """A copy of ``env``, or of a forecast env at this step's observation when None."""
        self.copies += 1
        if env is not None:
            return env.copy()
        if self._root is None:
            assert self._obs is not None, "act() sets the observation before any copy"
            # rows for a kept plan to extend into, a step per real step
            self._root = forecast_env(self._obs, PLAN_ROWS * self.horizon)
        return self._root.copy()

    def _close_root(self) -> None:
        if self._root is not None:
            self._root.close()
            self._root = None
