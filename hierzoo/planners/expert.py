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
every line in.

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

import numpy as np

from hierzoo.planner import Planner, PlannerContext
from hierzoo.predict.simulation import Prediction, least_loaded


class ExpertPlanner(Planner):
    """Acts only when the grid is in danger; simulates a bounded set; keeps the best."""

    name = "expert"
    mode = "flat"

    def __init__(self, rho_danger: float = 0.95, rho_safe: float = 1.0,
                 max_simulations: int = 30, max_reconnections: int = 4,
                 max_disconnections: int = 4, min_gain: float = 0.01):
        if max_simulations < 2:
            raise ValueError("max_simulations must be >= 2 (do nothing and one candidate)")
        self.rho_danger, self.rho_safe = rho_danger, rho_safe
        self.max_simulations = max_simulations
        self.max_reconnections, self.max_disconnections = max_reconnections, max_disconnections
        self.min_gain = min_gain
        self.simulations = 0
        """Power flows computed so far (read by the evaluation loop, never reset)."""

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "the expert simulates: it needs the planner context"
        obs, layout = context.observation, context.layout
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
        best, pred = self._best(context, reco + topo + disc)
        return best if pred is not None and pred.max_rho < base_rho - self.min_gain else 0

    # ----- helpers ---------------------------------------------------------------------------
    def _simulate(self, context: PlannerContext, index: int) -> Prediction:
        self.simulations += 1
        return context.predict(context.flat_action(index))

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
