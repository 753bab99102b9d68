"""``none``: pass every proposal through unchecked (the ablations' "no shield")."""

from __future__ import annotations

from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import Proposal
from hierzoo.shields.base import NOT_PREDICTED, Shield, Verdict


class NoShield(Shield):
    """Executes the proposal as it is; reports the grounding's prediction if there was one."""

    name = "none"

    def check(self, obs: BaseObservation, proposal: Proposal) -> Verdict:
        rho = proposal.prediction.max_rho if proposal.prediction else NOT_PREDICTED
        return Verdict(proposal.action, vetoed=False, proposal_rho=rho, executed_rho=rho)
