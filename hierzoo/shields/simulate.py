"""``simulate``: one-step ``simulate`` veto, the paper's appendix shield.

A proposal whose predicted max ρ exceeds ``rho_max`` (0.98, as in the appendix), or whose
simulation fails in any way, is vetoed and do-nothing is executed instead.
"""

from __future__ import annotations

from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import Proposal
from hierzoo.shields.base import Shield, Verdict, is_do_nothing


class SimulateShield(Shield):
    """Veto to do-nothing when the one-step prediction is unsafe."""

    name = "simulate"

    def __init__(self, rho_max: float = 0.98):
        if not 0.0 < rho_max:
            raise ValueError(f"rho_max must be positive, got {rho_max}")
        self.rho_max = rho_max

    def check(self, obs: BaseObservation, proposal: Proposal) -> Verdict:
        pred, sims = self.predict(obs, proposal)
        if (pred.ok and pred.max_rho <= self.rho_max) or is_do_nothing(proposal.action):
            return Verdict(proposal.action, False, False, pred.max_rho, pred.max_rho, sims)
        fallback = self.fallback()
        executed = self.grounder.predict(obs, fallback)
        reason = pred.reason or f"predicted max rho {pred.max_rho:.3f} > {self.rho_max}"
        return Verdict(fallback, True, False, pred.max_rho, executed.max_rho, sims + 1, reason)

    def __repr__(self) -> str:
        return f"SimulateShield(rho_max={self.rho_max})"
