"""``projection``: replace an unsafe proposal by the nearest safe action (the paper's P).

P(s, ã) = argmin over safe a of ‖a − ã‖₀, the number of control settings that differ from
the proposal, searched over a restricted neighbourhood: do nothing, line switches and the
executor's candidates (splits near the overload, reverting splits). Ties go to the lowest
predicted max ρ. A do-nothing proposal is checked like any other: when doing nothing is
predicted unsafe, the shield steps in with the smallest safe correction (a remedial
action), which a veto-to-do-nothing shield cannot do. At most ``max_simulations`` actions are predicted per step; when none of
them is safe, the least loaded prediction seen (the proposal included) is executed, so the
executed action is never predicted less safe than the proposal (a proposal whose simulation failed gives way
to do nothing).
"""

from __future__ import annotations

from collections.abc import Iterable
from itertools import groupby, islice
from operator import itemgetter

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import Candidate, Proposal
from hierzoo.predict.simulation import RHO_TOL, Prediction, least_loaded
from hierzoo.shields.base import Shield, Verdict, is_do_nothing

NEIGHBOURHOOD = ("reconnect_line", "disconnect_line", "topology", "revert_topology")


def changes(action: BaseAction) -> dict[tuple[str, int], float]:
    """The control settings an action makes, as {(field, index): value}."""
    out: dict[tuple[str, int], float] = {}
    for field, values in (
        ("bus", action.set_bus),
        ("status", action.line_set_status),
        ("redispatch", action.redispatch),
        ("change_bus", action.change_bus),
        ("change_status", action.line_change_status),
    ):
        for i in np.flatnonzero(values):
            out[(field, int(i))] = float(values[i])
    return out


def distance(a: BaseAction, b: BaseAction) -> int:
    """‖a − b‖₀: how many control settings differ between two actions."""
    return _differing(changes(a), changes(b))


def _differing(ca: dict[tuple[str, int], float], cb: dict[tuple[str, int], float]) -> int:
    return sum(ca.get(k) != cb.get(k) for k in ca.keys() | cb.keys())


def nearest(candidates: Iterable[Candidate], action: BaseAction) -> list[tuple[int, Candidate]]:
    """The candidates that differ from ``action``, with their :func:`distance` to it, nearest
    first (ties in the candidates' order). Each distance is computed once: on the 36-substation
    grid, computing it in the filter, the sort and the grouping cost more than a power flow."""
    target = changes(action)
    scored = ((_differing(changes(c.action), target), c) for c in candidates)
    return sorted(((d, c) for d, c in scored if d), key=itemgetter(0))


class ProjectionShield(Shield):
    """Keep safe proposals; project unsafe ones onto the nearest safe neighbour."""

    name = "projection"

    def __init__(self, rho_max: float = 0.98, max_simulations: int = 16, pool: int = 48):
        if rho_max <= 0 or max_simulations < 1 or pool < 1:
            raise ValueError("need rho_max > 0, max_simulations >= 1 and pool >= 1")
        self.rho_max = rho_max
        self.max_simulations = max_simulations
        self.pool = pool

    def is_safe(self, obs: BaseObservation, pred: Prediction) -> bool:
        """The admissibility test; subclasses (the CBF filter) tighten it."""
        return pred.ok and pred.max_rho <= self.rho_max

    def neighbourhood(self, obs: BaseObservation) -> list[Candidate]:
        """Do nothing, then up to ``pool`` line switches and executor candidates."""
        g = self.grounder
        pools = [islice(g.candidates(obs, kind), self.pool) for kind in NEIGHBOURHOOD]
        return [Candidate("do_nothing", -1, g.do_nothing())] + list(islice(
            (c for p in pools for c in p), self.pool))

    def check(self, obs: BaseObservation, proposal: Proposal) -> Verdict:
        pred, sims = self.predict(obs, proposal)
        if self.is_safe(obs, pred):
            return Verdict(proposal.action, False, False, pred.max_rho, pred.max_rho, sims)
        ranked = nearest(self.neighbourhood(obs), proposal.action)
        # A proposal whose simulation failed is never kept: do nothing is the floor.
        best = (proposal.action, pred) if pred.ok else (self.fallback(), pred)
        budget = self.max_simulations
        for _dist, group in groupby(ranked, key=itemgetter(0)):
            cands = [c for _, c in islice(group, budget)]
            preds, flows = self.grounder.predict_many(obs, cands)
            sims += flows
            budget -= len(cands)
            safe = [(c, p) for c, p in zip(cands, preds, strict=True) if self.is_safe(obs, p)]
            for cand, cand_pred in zip(cands, preds, strict=True):
                if cand_pred.max_rho < best[1].max_rho - RHO_TOL:
                    best = (cand.action, cand_pred)
            if safe:
                cand, cand_pred = safe[least_loaded([p for _, p in safe])]
                replaced = not is_do_nothing(cand.action)
                return Verdict(cand.action, True, replaced, pred.max_rho, cand_pred.max_rho, sims,
                               f"projected to {cand.kind} {cand.target}")
            if budget <= 0:
                break
        action, best_pred = best
        if action is proposal.action:
            return Verdict(action, False, False, pred.max_rho, pred.max_rho, sims,
                           "no safer action found")
        return Verdict(action, True, not is_do_nothing(action), pred.max_rho, best_pred.max_rho,
                       sims, "no safe action found: least loaded prediction")

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(rho_max={self.rho_max}, "
                f"max_simulations={self.max_simulations})")
