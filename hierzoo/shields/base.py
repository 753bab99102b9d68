"""The shield protocol: take the live observation and a proposal, return what to execute.

A shield is deterministic and owns one method, :meth:`Shield.check`. The environment
calls :meth:`Shield.bind` once with the grid's :class:`~hierzoo.actions.intents.Grounder`, which
gives the shield the action space and the bounded candidate lists (for fallbacks and
projections). Writing a new shield is one short file: subclass, set ``name``, implement
``check`` (see ``examples/custom_shield.py``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import Grounder, Proposal
from hierzoo.predict.simulation import Prediction

#: Reported as predicted max ρ when nothing was simulated (numeric, so infos stay numeric).
NOT_PREDICTED = -1.0


@dataclass
class Verdict:
    """What the shield decided about one proposal."""

    action: BaseAction
    """The action to execute."""
    vetoed: bool
    """True when the executed action is not the proposal."""
    replaced: bool = False
    """True when the proposal was replaced by a corrective action (not the plain fallback)."""
    proposal_rho: float = NOT_PREDICTED
    """Predicted max ρ of the proposal (inf: its simulation failed)."""
    executed_rho: float = NOT_PREDICTED
    """Predicted max ρ of the executed action."""
    simulations: int = 0
    """Simulations this check spent."""
    reason: str = ""
    contingencies_violated: int = -1
    """Single-line outages of the contingency list the executed action's predicted state
    does not survive under the N-1 limit (-1: not computed, as by one-step shields)."""


class Shield(ABC):
    """Base class of all shields: bind to a grid once, then check each proposal."""

    name: ClassVar[str] = "shield"
    grounder: Grounder

    def bind(self, grounder: Grounder) -> None:
        """Attach to one grid's action space and candidate lists."""
        self.grounder = grounder

    @abstractmethod
    def check(self, obs: BaseObservation, proposal: Proposal) -> Verdict:
        """Decide what to execute instead of (or as) ``proposal`` from state ``obs``."""

    # Helpers for subclasses --------------------------------------------------------------
    def predict(self, obs: BaseObservation, proposal: Proposal) -> tuple[Prediction, int]:
        """The proposal's prediction, reusing the grounding's one (same obs, same action)."""
        if proposal.prediction is not None:
            return proposal.prediction, 0
        return self.grounder.predict(obs, proposal.action), 1

    @staticmethod
    def unjudged(proposal: Proposal) -> Verdict:
        """Accept ``proposal`` without a power flow (a do-nothing proposal of a shield whose
        fallback is do nothing: no verdict could differ), reporting the prediction a planner
        made of it, if any."""
        rho = proposal.prediction.max_rho if proposal.prediction else NOT_PREDICTED
        return Verdict(proposal.action, False, False, rho, rho, 0)

    def fallback(self) -> BaseAction:
        """The conservative action executed after a veto: do nothing."""
        return self.grounder.do_nothing()

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def is_do_nothing(action: BaseAction) -> bool:
    """True for an action that changes nothing on the grid."""
    return not action.can_affect_something()
