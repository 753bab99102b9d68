"""Shields that judge each action by more than its one-step prediction, in one loop.

Shaped like grid2op's ``GreedyAgent``: a list of actions to test, a judgement of each,
the first one that passes is executed. :class:`SearchShield` tests the proposal first; when
it fails, do nothing and then up to ``search`` actions of the projection shield's
neighbourhood (fewest changed settings first). A judgement starts from the one-step
prediction (batched for the alternatives): an action predicted unsafe one step ahead is
never looked at further and ranks behind every action predicted safe. When nothing
passes, the least bad action tested is executed, the proposal on a tie, so the shield never
trades the proposal for something it judges worse (so a do-nothing proposal with
``search=0`` is executed unjudged, unless ``report_do_nothing``). Subclasses implement
:meth:`judge`.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from itertools import islice

from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import Candidate, Proposal
from hierzoo.predict.simulation import Prediction
from hierzoo.shields.base import Shield, Verdict, is_do_nothing
from hierzoo.shields.projection import NEIGHBOURHOOD, nearest


@dataclass(frozen=True)
class Judgement:
    """What a shield found out about one action beyond its one-step prediction."""

    passes: bool
    badness: tuple[float, ...]
    """Ranks failing actions: smaller is better (compared as tuples)."""
    simulations: int = 0
    """Power flows spent on this judgement."""
    violations: int = -1
    """Contingencies violated (N-1 shields), -1 when not computed."""
    reason: str = ""


class SearchShield(Shield):
    """Accept the proposal if :meth:`judge` passes it, else the first passing alternative."""

    #: Judge a do-nothing proposal even when nothing else would be tried (to report on it).
    report_do_nothing: bool = False

    def __init__(self, rho_max: float = 0.98, search: int = 0, pool: int = 48):
        if rho_max <= 0 or search < 0 or pool < 1:
            raise ValueError(f"need rho_max > 0, search >= 0 and pool >= 1, got {rho_max}, "
                             f"{search}, {pool}")
        self.rho_max = rho_max
        self.search = search
        self.pool = pool

    @abstractmethod
    def judge(self, obs: BaseObservation, action: BaseAction) -> Judgement:
        """Judge an action already predicted safe one step ahead."""

    def _judge(self, obs: BaseObservation, action: BaseAction, pred: Prediction) -> Judgement:
        if not pred.ok:
            return Judgement(False, (2.0,), reason=pred.reason or "simulation failed")
        if pred.max_rho > self.rho_max:
            return Judgement(False, (1.0, pred.max_rho),
                             reason=f"predicted max rho {pred.max_rho:.3f} > {self.rho_max}")
        return self.judge(obs, action)

    def alternatives(self, obs: BaseObservation, proposal: Proposal) -> list[Candidate]:
        """Do nothing (unless proposed), then the ``search`` nearest neighbours."""
        g = self.grounder
        out = [] if is_do_nothing(proposal.action) else [Candidate("do_nothing", -1, g.do_nothing())]
        if self.search:
            pools = [islice(g.candidates(obs, kind), self.pool) for kind in NEIGHBOURHOOD]
            near = nearest((c for p in pools for c in p), proposal.action)
            out += [c for _, c in near[: self.search]]
        return out

    def check(self, obs: BaseObservation, proposal: Proposal) -> Verdict:
        if is_do_nothing(proposal.action) and not self.search and not self.report_do_nothing:
            return self.unjudged(proposal)
        pred, sims = self.predict(obs, proposal)
        first = self._judge(obs, proposal.action, pred)
        sims += first.simulations
        if first.passes:
            return Verdict(proposal.action, False, False, pred.max_rho, pred.max_rho, sims,
                           "", first.violations)
        best = (first, proposal.action, pred)
        cands = self.alternatives(obs, proposal)
        preds, flows = self.grounder.predict_many(obs, cands) if cands else ([], 0)
        sims += flows
        for cand, cand_pred in zip(cands, preds, strict=True):
            j = self._judge(obs, cand.action, cand_pred)
            sims += j.simulations
            if j.passes:
                return Verdict(cand.action, True, not is_do_nothing(cand.action), pred.max_rho,
                               cand_pred.max_rho, sims, f"{first.reason}: {cand.kind} passes",
                               j.violations)
            if j.badness < best[0].badness:
                best = (j, cand.action, cand_pred)
        j, action, best_pred = best
        if action is proposal.action and (pred.ok or is_do_nothing(action)):
            return Verdict(action, False, False, pred.max_rho, pred.max_rho, sims,
                           f"{first.reason}; nothing tested does better", j.violations)
        if action is proposal.action:  # a failed simulation is never kept: do nothing
            action = self.grounder.do_nothing()
            best_pred, j = self.grounder.predict(obs, action), Judgement(False, ())
            sims += 1
        return Verdict(action, True, not is_do_nothing(action), pred.max_rho, best_pred.max_rho,
                       sims, f"{first.reason}; least bad action tested", j.violations)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(rho_max={self.rho_max}, search={self.search})"
