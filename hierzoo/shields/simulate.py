"""``simulate``: one-step ``simulate`` veto, the paper's appendix shield.

A proposal whose predicted max ρ exceeds ``rho_max`` (0.98, as in the appendix), or whose
simulation fails in any way, is vetoed and do-nothing is executed instead. A do-nothing
proposal is its own fallback: it is accepted without a simulation (its predicted max ρ is
reported when the planner made one, ``NOT_PREDICTED`` otherwise).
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
        if is_do_nothing(proposal.action):  # its own fallback: no veto to decide, no power flow
            return self.unjudged(proposal)
        pred, sims = self.predict(obs, proposal)
        if pred.ok and pred.max_rho <= self.rho_max:
            return Verdict(proposal.action, False, False, pred.max_rho, pred.max_rho, sims)
        fallback = self.fallback()
        executed, spent = (self.grounder.predict_do_nothing(obs) if is_do_nothing(fallback)
                           else (self.grounder.predict(obs, fallback), 1))
        reason = pred.reason or f"predicted max rho {pred.max_rho:.3f} > {self.rho_max}"
        return Verdict(fallback, True, False, pred.max_rho, executed.max_rho, sims + spent, reason)

    def __repr__(self) -> str:
        return f"SimulateShield(rho_max={self.rho_max})"
