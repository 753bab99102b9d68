"""The planner protocol and what a planner sees (beside the shield protocol, :mod:`hierzoo.shields.base`).

A planner maps one planner view (``{"observation", "action_mask"}``) to an action index.
Beside the view it gets a :class:`PlannerContext`: the live grid observation, the action
layout and the few queries a scripted operator needs (predict an action, build a flat
action, the substations around the overload). Learned planners read the view alone; no
planner sees the environment.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions.catalog import Topology
from hierzoo.actions.intents import INTENTS, Candidate, Grounder, Proposal, kind_of
from hierzoo.actions.layout import FlatLayout
from hierzoo.predict.simulation import Prediction


class PlannerContext:
    """Read-only context of one planner at one step: the observation and its queries."""

    __slots__ = ("_grounder", "mode", "observation")

    def __init__(self, observation: BaseObservation, mode: str, grounder: Grounder):
        self.observation = observation
        """The live grid2op observation (do not modify it)."""
        self.mode = mode
        """``hierarchical`` (intents) or ``flat`` (concrete actions)."""
        self._grounder = grounder

    @property
    def layout(self) -> FlatLayout:
        """Which flat index means what on this grid (in ``flat`` mode)."""
        return self._grounder.layout

    @property
    def grounder(self) -> Grounder:
        """The grounder of this planner's zone: its candidates and one-step predictions, for
        a planner that builds its own list of moves."""
        return self._grounder

    @property
    def topologies(self) -> tuple[Topology, ...]:
        """The catalogued splits (``layout.topology(i)`` is split ``i``)."""
        return self._grounder.catalog.topologies

    def flat_action(self, index: int) -> BaseAction:
        """The concrete action of flat index ``index`` in this state."""
        return self._grounder.flat_proposal(self.observation, index).action

    def predict(self, action: BaseAction) -> Prediction:
        """One-step prediction of ``action`` (batched base or ``obs.simulate``)."""
        return self._grounder.predict(self.observation, action)

    def predict_do_nothing(self) -> tuple[Prediction, int]:
        """Do nothing's one-step prediction, shared with the shield on this step, and the
        power flows this call spent (0 when it was made already)."""
        return self._grounder.predict_do_nothing(self.observation)

    def ground(self, intent: str) -> Proposal:
        """What the executor would make of ``intent`` now (bounded search, counted)."""
        return self._grounder.ground(self.observation, intent)

    def do_nothing(self) -> BaseAction:
        """The empty action of this grid."""
        return self._grounder.do_nothing()

    def candidates(self, kind: str) -> list[Candidate]:
        """The grounder's bounded candidates of ``kind`` at this observation, with no power
        flow (:meth:`~hierzoo.actions.intents.Grounder.candidates`)."""
        return list(self._grounder.candidates(self.observation, kind))

    def offer(self, intent: str, proposal: Proposal) -> None:
        """Make ``proposal`` this step's grounding of ``intent`` (hierarchical mode), so that
        choosing ``intent`` plays it: how a scripted planner that builds its own concrete
        action (sized by optimisation: :mod:`hierzoo.planners.optim`) plays it. The planner
        counts the power flows it spent; grounding the offer costs none."""
        if intent not in INTENTS or intent == "do_nothing":
            raise ValueError(f"cannot offer an action as {intent!r}: use one of {INTENTS[1:]}")
        self._grounder.context(self.observation).grounded[intent] = proposal

    def play(self, action: BaseAction) -> None:
        """Make ``action`` this planner's proposal for this step, whatever index it returns:
        how an agent that builds grid2op actions itself (:mod:`hierzoo.planners.external`)
        plays. The shield judges it as any proposal; an object that is not an action of
        this grid is a ``TypeError`` (the planner's episode fails)."""
        if not isinstance(action, type(self._grounder.do_nothing())):
            raise TypeError(f"a planner played a {type(action).__name__}, not an action of "
                            "this grid (build it from the action space it was given)")
        self._grounder.context(self.observation).played = Proposal(
            action, kind_of(action), -1)

    @property
    def zone(self) -> np.ndarray:
        """The planner's substations, a mask (all True with one planner)."""
        return self._grounder.zone

    @property
    def zone_lines(self) -> np.ndarray:
        """Indices of the lines touching the planner's zone (every line with one planner)."""
        return self._grounder.zone_lines

    def hot_subs(self) -> list[int]:
        """Substations at the ends of the most loaded lines of the planner's zone."""
        return self._grounder.hot_subs(self.observation)

    def hot_topologies(self) -> list[int]:
        """Flat indices of the catalogued splits of :meth:`hot_subs`, hottest first (the
        grounder's topology candidates, in their order)."""
        layout = self._grounder.layout
        return [layout.topology(i) for i in self._grounder.hot_topologies(self.observation)]


class Planner(ABC):
    """Chooses one planner action per AEC cycle."""

    name = "planner"
    simulations: int = 0
    """Power flows the planner computed itself since it was made (the expert's predictions,
    a search's groundings); the evaluation loop counts its growth over an episode."""

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Called at the start of each episode; seed any randomness here."""

    @abstractmethod
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        """An action allowed by ``observation["action_mask"]``; ``context`` is this step's
        :class:`PlannerContext` (``None`` only where no grid is live, as in unit tests)."""
