"""The expert operator: the L2RPN-style scripted baseline grid operators recognise.

It plays in the flat action layout (do nothing, line switches, catalogued splits), so it
runs in the same AEC env as every other planner and any shield can be put after it:

1. Out of danger (max ρ ≤ ``rho_danger``, 0.95): do nothing, except reconnect a line that
   is out and off cooldown when its simulated reconnection keeps max ρ below
   ``rho_safe`` (1.0); the best of up to ``max_reconnections`` is taken.
2. In danger: simulate do nothing, then a bounded candidate set (reconnections, catalogued
   splits of the substations at the ends of the most loaded lines, hottest first, and
   disconnections of the most loaded lines) and take the lowest predicted max ρ if it
   beats do nothing by ``min_gain``; otherwise do nothing.

At most ``max_simulations`` (30) simulations per step, and none while out of danger with
every line in. With a ``ranker`` (:class:`hierzoo.agents.candidate_rows.CandidateRanker`,
learned by ``train/rank_expert.py`` from this expert's own simulations), only the
``rank_top`` candidates it scores best are simulated in danger: do nothing and 3 power
flows a step in danger instead of about 26. ``observer(context, do_nothing, predictions)``,
when set, is shown every danger step's predictions (the ranker's labels are made so; with
``observe_all``, those of the whole list, still playing the best of the ranker's first).

**Per zone.** Run as one of several zonal planners (``planners=N``), the expert is a
regional operator: it judges danger on the lines touching its zone (a zone far from the
overload does nothing and simulates nothing), and its candidates are its zone's
(reconnections and disconnections of those lines, splits of its substations), since its
mask and its hot substations are the zone's. With one planner the zone is the whole grid
and nothing changes. The flat layout has no "revert a split" action, so splits the expert makes
stay until another split of the same substation is chosen; the hierarchical intents
(``revert_topology``) are what a learned planner uses for that.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hierzoo.agents.candidate_rows import CandidateRanker, candidate_rows, substation_hops
from hierzoo.agents.planners import Planner, PlannerContext
from hierzoo.predict.simulation import Prediction, least_loaded


class ExpertPlanner(Planner):
    """Acts only when the grid is in danger; simulates a bounded set; keeps the best."""

    name = "expert"
    mode = "flat"

    def __init__(self, rho_danger: float = 0.95, rho_safe: float = 1.0,
                 max_simulations: int = 30, max_reconnections: int = 4,
                 max_disconnections: int = 4, min_gain: float = 0.01,
                 ranker: CandidateRanker | None = None, rank_top: int = 3,
                 escalate_above: float | None = None, escalate_top: int | None = None):
        """``escalate_above`` (with a ranker): when neither do nothing nor the ranker's first
        are predicted below this max ρ, the rest of the list is simulated too and the best of
        all is played (None: never): the ranker saves flows where its first are good enough.
        ``escalate_top``: an escalation simulates only the ranker's first ``escalate_top``
        (None: the whole list)."""
        if max_simulations < 2:
            raise ValueError("max_simulations must be >= 2 (do nothing and one candidate)")
        if rank_top < 1:
            raise ValueError(f"rank_top must be >= 1, got {rank_top}")
        self.ranker, self.rank_top = ranker, rank_top
        self.escalate_above, self.escalate_top = escalate_above, escalate_top
        if escalate_top is not None and escalate_top < 1:
            raise ValueError(f"escalate_top must be >= 1 or None, got {escalate_top}")
        self.escalations = 0
        """Danger steps at which the ranker's first were not enough and more were simulated."""
        self.escalation_flows = 0
        """The power flows those escalations added (never reset, like :attr:`simulations`)."""
        self.last_prediction: Prediction | None = None
        """The one-step prediction of the move the last :meth:`act` returned, when it made one."""
        self.observer: Callable[[PlannerContext, Prediction, list[tuple[int, Prediction]]], None] | None = None
        self.observe_all = False
        """Show the observer every listed candidate, simulated, not only the ranker's first."""
        self.rho_danger, self.rho_safe = rho_danger, rho_safe
        self.max_simulations = max_simulations
        self.max_reconnections, self.max_disconnections = max_reconnections, max_disconnections
        self.min_gain = min_gain
        self.simulations = 0
        """Power flows computed so far (read by the evaluation loop, never reset)."""

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "the expert simulates: it needs the planner context"
        obs, layout = context.observation, context.layout
        self.last_prediction = None
        mask = observation["action_mask"].astype(bool)
        reco = [layout.reconnect(li) for li in np.flatnonzero(layout.reconnections(mask))]
        reco = reco[: self.max_reconnections]
        rho = obs.rho[context.zone_lines]
        if float(rho.max(initial=0.0)) <= self.rho_danger:
            if not reco:
                return 0
            best, pred = self._best(context, reco)
            return best if pred is not None and pred.max_rho < self.rho_safe else 0
        base = self._simulate(context, 0)
        base_rho = base.max_rho if base.ok else np.inf
        room = self.max_simulations - 1 - len(reco)
        hottest = context.zone_lines[np.argsort(-rho, kind="stable")]
        disc = [layout.disconnect(li) for li in hottest if mask[layout.disconnect(li)]][: min(self.max_disconnections, room // 2)]
        topo = [i for i in context.hot_topologies() if mask[i]][: room - len(disc)]
        listed = reco + topo + disc
        order = self._ranked(context, listed)
        cands = order if self.ranker is None else order[: self.rank_top]
        # an observer of every candidate (the ranker's labels on its own states) pays for all
        shown = listed if self.observe_all and self.observer is not None else cands
        preds = [(index, self._simulate(context, index)) for index in shown]
        if self.observer is not None:
            self.observer(context, base, preds)
        chosen = set(cands)
        best, pred = self._least_loaded([(i, p) for i, p in preds if i in chosen])
        known = min(base_rho, np.inf if pred is None else pred.max_rho)
        if self.escalate_above is not None and len(chosen) < len(listed) and known >= self.escalate_above:
            self.escalations += 1
            seen, before = {i for i, _ in preds}, self.simulations
            preds += [(i, self._simulate(context, i)) for i in order[: self.escalate_top] if i not in seen]
            self.escalation_flows += self.simulations - before
            best, pred = self._least_loaded(preds)
        if pred is not None and pred.max_rho < base_rho - self.min_gain:
            self.last_prediction = pred
            return best
        self.last_prediction = base
        return 0

    # ----- helpers ---------------------------------------------------------------------------
    def _simulate(self, context: PlannerContext, index: int) -> Prediction:
        self.simulations += 1
        return context.predict(context.flat_action(index))

    def _ranked(self, context: PlannerContext, indices: list[int]) -> list[int]:
        """``indices`` in the ranker's order (as listed with no ranker or at most ``rank_top``)."""
        if self.ranker is None or len(indices) <= self.rank_top:
            return indices
        obs = context.observation
        rows = candidate_rows(obs, context.layout, context.topologies, indices, substation_hops(obs))
        return [indices[i] for i in self.ranker.order(rows)]

    def _best(self, context: PlannerContext, indices: list[int]) -> tuple[int, Prediction | None]:
        """The flat index with the lowest predicted max ρ among those that simulate safely
        (the grounding's rule: near-ties go to the first)."""
        return self._least_loaded([(index, self._simulate(context, index)) for index in indices])

    @staticmethod
    def _least_loaded(preds: list[tuple[int, Prediction]]) -> tuple[int, Prediction | None]:
        safe = [(index, pred) for index, pred in preds if pred.ok]
        if not safe:
            return 0, None
        return safe[least_loaded([pred for _, pred in safe])]
