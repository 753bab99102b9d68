"""``safer``: the one-step veto, but it never trades an improvement for doing nothing.

The paper's ``simulate`` shield replaces any proposal predicted above ρ_max by do nothing,
even when the grid is already overloaded and the proposal was the best way down: under a
forced outage that veto can be the fatal move. ``safer`` keeps a proposal that is predicted
safe, *or* predicted strictly less loaded than doing nothing (whose prediction the veto
needs anyway), and otherwise vetoes like ``simulate``. Same cost: at most two simulations.
"""

from __future__ import annotations

from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import Proposal
from hierzoo.predict.simulation import RHO_TOL
from hierzoo.shields.base import Verdict
from hierzoo.shields.simulate import SimulateShield


class SaferShield(SimulateShield):
    """Veto unsafe proposals unless they beat do nothing by prediction."""

    name = "safer"

    def check(self, obs: BaseObservation, proposal: Proposal) -> Verdict:
        verdict = super().check(obs, proposal)
        if verdict.vetoed and verdict.proposal_rho < verdict.executed_rho - RHO_TOL:
            return Verdict(proposal.action, False, False, verdict.proposal_rho,
                           verdict.proposal_rho, verdict.simulations,
                           "unsafe, but safer than doing nothing")
        return verdict
