"""The student of concrete moves: the teacher's foresight, learned, a few power flows a step.

``train/imitate_moves.py`` teaches a scorer of concrete moves (flow-free rows,
:mod:`hierzoo.agents.move_rows`) to put first the moves whose futures the replanning
foresight teacher saw survive. This planner plays it:

1. Out of danger (max ρ ≤ ``rho_danger``) a line that can come back is reconnected when its
   grounded reconnection is predicted below max ρ 1 (the expert's rule); else do nothing.
2. In danger it lists the moves the teacher chooses among, with no power flow: line
   switches around the hottest lines, reconnections, the catalogued splits there and the
   reverts of split substations, each generator's redispatch up and down, and every join of
   one such split with one such redispatch. The student scores them all; the first
   ``top_k`` are simulated in its order and the first predicted safe (no game over a step
   on) is played, unless do nothing comes first. A step in danger costs at most ``top_k``
   power flows and one program-free scoring.

The move plays as the grounding of its kind of intent
(:meth:`~hierzoo.agents.planners.PlannerContext.offer`), so any shield judges it; a kind the
mask forbids is skipped.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from grid2op.Action import BaseAction

from hierzoo.actions.intents import INTENTS, Proposal, kind_of
from hierzoo.agents.candidate_rows import CandidateRanker, load_ranker
from hierzoo.agents.foresight import first_moves
from hierzoo.agents.move_rows import MOVE_ROW_DIM, move_rows
from hierzoo.agents.planners import Planner, PlannerContext, checked_integers, checked_numbers
from hierzoo.agents.policy import CheckpointError

#: The kinds of move listed in danger, as the teacher's candidates.
LISTED = ("disconnect_line", "reconnect_line", "topology", "revert_topology", "redispatch")
#: The options a student's file may set (its ``deploy`` key).
DEPLOY_KEYS = ("pool", "width", "top_k")


def listed_moves(context: PlannerContext, max_disconnections: int = 4) -> list[BaseAction]:
    """Do nothing, then every move of the kinds the teacher chooses among, with no power
    flow: line switches (the ``max_disconnections`` hottest), reconnections, splits, reverts,
    redispatches, and every join of one split with one redispatch."""
    listed = {kind: [c.action for c in context.candidates(kind)] for kind in LISTED}
    listed["disconnect_line"] = listed["disconnect_line"][:max_disconnections]
    joins = [split + shift for split in listed["topology"] for shift in listed["redispatch"]]
    return [context.do_nothing(), *(a for kind in LISTED for a in listed[kind]), *joins]


class MoveStudent(Planner):
    """In danger, the student's first moves, simulated in its order; the first safe one plays."""

    name = "move_student"
    mode = "hierarchical"

    def __init__(self, student: CandidateRanker, top_k: int = 3, rho_danger: float = 0.95,
                 max_disconnections: int = 4, pool: str = "listed", width: int = 8):
        """``top_k``: moves simulated at most per step in danger. ``max_disconnections``:
        of the hottest lines, how many may be switched off (the expert's 4). ``pool``:
        ``listed`` (every listed move scored flow-free, its first ``top_k`` simulated) or
        ``searched`` (the teacher's own first moves, :func:`~hierzoo.agents.foresight.first_moves`:
        every candidate simulated, do nothing and the ``width - 1`` predicted least loaded
        kept, and the student chooses among them, as it was taught: a power flow a
        candidate)."""
        checked_integers(top_k=top_k, width=width, max_disconnections=max_disconnections)
        checked_numbers(rho_danger=rho_danger)
        if pool not in ("listed", "searched"):
            raise ValueError(f"pool must be 'listed' or 'searched', got {pool!r}")
        if width < 2:
            raise ValueError(f"width must be >= 2 (do nothing and one move), got {width}")
        self.pool, self.width = pool, width
        if student.row_dim != MOVE_ROW_DIM:
            raise ValueError(f"the student scores rows of width {student.row_dim}, the moves' "
                             f"are {MOVE_ROW_DIM}: train it with train/imitate_moves.py")
        if top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k}")
        self.student, self.top_k, self.rho_danger = student, top_k, rho_danger
        self.max_disconnections = max_disconnections
        self.simulations = 0

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, **options) -> MoveStudent:
        """The student in ``path`` (``train/imitate_moves.py``'s ``student.pt``, read as
        data), deployed as the file's ``deploy`` key says (the pool it was taught on), unless
        ``options`` say otherwise."""
        student = load_ranker(path, row_dim=MOVE_ROW_DIM)
        deploy = torch.load(path, map_location="cpu", weights_only=True).get("deploy", {})
        known = {k: v for k, v in deploy.items() if k in DEPLOY_KEYS} if isinstance(deploy, dict) else {}
        try:
            return cls(student, **known | options)
        except (TypeError, ValueError) as exc:  # a hand-edited deploy key
            raise CheckpointError(f"student {path}: {exc}") from None

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "the student lists moves: it needs the planner context"
        mask = observation["action_mask"]
        if float(context.observation.rho.max()) <= self.rho_danger:
            return self._reconnection(context, mask)
        choice = self.choose(context, mask)
        return 0 if choice is None else choice

    def choose(self, context: PlannerContext, mask: np.ndarray) -> int | None:
        """In danger: the intent of the student's first move among its ``top_k`` predicted
        safe (offered as that intent's grounding), 0 when do nothing comes first, None when
        none of them is safe (a planner that consults the student then decides itself)."""
        if self.pool == "searched":
            return self._searched(context, mask)
        moves = self.moves(context)
        order = self.student.order(move_rows(context.observation, moves))
        for index in order[: self.top_k]:
            move = moves[int(index)]
            kind = kind_of(move)
            if kind == "do_nothing":
                return 0  # the student's first choice is to wait
            if not mask[INTENTS.index(kind)]:
                continue
            self.simulations += 1
            prediction = context.predict(move)
            if prediction.ok:
                context.offer(kind, Proposal(move, kind, prediction=prediction))
                return INTENTS.index(kind)
        return None

    def moves(self, context: PlannerContext) -> list[BaseAction]:
        """Do nothing and every move the teacher chooses among in danger, joins included."""
        return listed_moves(context, self.max_disconnections)

    def first_move(self, context: PlannerContext, mask: np.ndarray) -> Proposal | None:
        """The student's first move among the teacher's first moves that the mask allows
        (``pool`` searched; do nothing included), with the prediction that listed it (a
        shield reuses it), not offered; None when none is allowed."""
        scored, flows = first_moves(context.grounder, context.observation)
        self.simulations += flows
        pool = [Proposal(context.do_nothing(), "do_nothing"),
                *(Proposal(c.action, kind_of(c.action), prediction=p) for p, c in scored)][: self.width]
        for index in self.student.order(move_rows(context.observation, [p.action for p in pool])):
            proposal = pool[int(index)]
            if proposal.kind == "do_nothing" or mask[INTENTS.index(proposal.kind)]:
                return proposal
        return None

    def _searched(self, context: PlannerContext, mask: np.ndarray) -> int | None:
        """The student's first among the teacher's first moves (all predicted safe)."""
        proposal = self.first_move(context, mask)
        if proposal is None:
            return None
        if proposal.kind == "do_nothing":
            return 0
        context.offer(proposal.kind, proposal)
        return INTENTS.index(proposal.kind)

    def _reconnection(self, context: PlannerContext, mask: np.ndarray) -> int:
        reconnect = INTENTS.index("reconnect_line")
        if not mask[reconnect]:
            return 0
        proposal = context.ground("reconnect_line")
        self.simulations += proposal.simulations
        safe = proposal.prediction is not None and proposal.prediction.max_rho < 1.0
        return reconnect if proposal.kind == "reconnect_line" and safe else 0
