"""A learned planner that prunes the search teacher's search: the policy ranks, a bounded search decides.

An imitated policy (:mod:`train.imitate`) ranks the intents well but cannot see their
outcomes: its first choice matches the search teacher's in about half the states in danger,
its first three in most (``docs/IMITATION.md``). So in danger (max ρ above ``rho_danger``)
this planner grounds only the policy's ``top_k`` legal acting intents and keeps the one
predicted least loaded, or do nothing when none beats doing nothing by ``min_gain``; out of
danger it plays the policy's own choice (with ``reconnect_below``, after one grounding of a
reconnection when a line can come back: the search teacher's rule). With ``watch_above``,
once per visit of the band just below danger it grounds the policy's first acting intent
and plays it if it beats doing nothing: margin kept before a jump in load that a planner
waiting for ``rho_danger`` would meet a step late.

The score is the search teacher's one-step rule (:class:`hierzoo.agents.teacher.CautiousTeacher`:
a disconnection pays 0.05), read from predictions already paid for: a grounded intent's
score is its grounding's predicted max ρ (the grounding rejects any candidate whose
simulation trips a line), and do nothing's prediction is shared with the shield
(:meth:`hierzoo.actions.intents.Grounder.predict_do_nothing`). A step in danger therefore
costs at most ``top_k`` groundings and one simulation.

Two more keys (issue 23, ``docs/FORESIGHT.md``): ``optimised`` adds optim's sized
redispatch and curtailment as a candidate in danger, and its way back to the reference
dispatch when safe (two power flows and a convex program a step in danger; shipped in
``hier.pt``); ``forecast_search`` checks each move on forecast envs and follows a searched
sequence when the move's plan dies (:meth:`hierzoo.agents.forecast_foresight.ForecastForesight.consult`:
several times the flows, not shipped).
"""

from __future__ import annotations

import inspect
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import INTENTS, Proposal, kind_of
from hierzoo.agents.candidate_rows import ranker_path
from hierzoo.agents.forecast_foresight import ForecastForesight
from hierzoo.agents.move_student import DEPLOY_KEYS, MoveStudent
from hierzoo.agents.optim import OptimPlanner
from hierzoo.agents.planners import PlannerContext, checked_flags, checked_integers, checked_numbers
from hierzoo.agents.policy import CheckpointError, PolicyPlanner, RowPolicy, load_policy
from hierzoo.agents.teacher import DISCONNECT_PENALTY
from hierzoo.predict.simulation import Prediction

RECONNECT = INTENTS.index("reconnect_line")
REDISPATCH = INTENTS.index("redispatch")


class GuidedPlanner(PolicyPlanner):
    """The policy's choice out of danger; in danger, the best of its ``top_k`` intents."""

    name = "guided"

    def __init__(self, net: RowPolicy, mode: str = "hierarchical", top_k: int = 3,
                 rho_danger: float = 0.95, penalties: dict[str, float] | None = None,
                 min_gain: float = 0.01, stop_below: float | None = None,
                 reconnect_below: float | None = None, watch_above: float | None = None,
                 watch_reset: float = 0.05, forecast_search: dict[str, Any] | None = None,
                 forecast_default: str = "policy", optimised: bool = False,
                 policy_when_doomed: bool = False, student: dict[str, Any] | None = None):
        """``penalties`` ({intent: added to its score}, default a disconnection's 0.05, the
        teacher_dp rule) price what the one-step score cannot see: a switched-off line
        weakens the grid for the steps after, a redispatch is a setpoint that stays; an
        intent priced ``inf`` is never grounded.
        ``stop_below``: the search stops at the first intent, in the policy's order, whose
        prediction plus penalty is at or below it (``None``: always ground all ``top_k``);
        a penalised intent predicted safe does not end the search for an unpenalised one.
        ``reconnect_below``: out of danger, a line that can be switched back is, when its
        grounded reconnection is predicted at or below this max ρ (the search teacher's
        rule; ``None``: the policy alone decides).
        ``watch_above``: between it and ``rho_danger`` the planner grounds the policy's first
        acting intent and plays it when it beats doing nothing by ``min_gain``: margin kept
        before a jump in load, not restored after it (``None``: no preventive action). It
        tries once per visit of the band, a visit ending when max ρ falls to
        ``watch_above - watch_reset``: a grid that lingers in the band pays for one try,
        not one a step.
        ``forecast_search``: options of :class:`~hierzoo.agents.forecast_foresight.ForecastForesight`
        (``look_above``, ``horizon``, ``width``, ``max_rollouts``, ...). Its look-ahead on
        forecast envs checks this planner's move, and a searched sequence predicted to
        survive replaces it (``None``: no look-ahead). It plans for the whole grid: zonal
        planners (more than one) play without it. ``forecast_default``: the move it checks
        in danger, ``policy`` (this planner's) or ``expert`` (the expert's one-step rule, as
        ``foresight_forecast`` plays; with ``optimised``, when the expert's move's plan dies,
        optim's relieving move's plan is tried before the search and followed when it
        survives).
        ``optimised``: in danger, the relieving move of ``optim`` (redispatch, curtailment
        and storage sized by a DC program, :mod:`hierzoo.agents.optim`) is one more
        candidate, played as the ``redispatch`` intent when predicted below the best
        intent's prediction plus penalty (below doing nothing by ``min_gain`` when no intent
        beats it; the margin is the intents' alone, measured both ways on stress_val: the
        same 52 episodes, docs/FORESIGHT.md); below optim's ``rho_safe`` its recovery (back toward the
        reference dispatch) is played when there is something to undo. A whole-grid
        operator: a zonal planner (``planners=N``) plays without it.
        ``policy_when_doomed``: with ``forecast_default`` expert, a step whose look-ahead finds
        no surviving plan (:attr:`ForecastForesight.doomed`) plays this planner's own move,
        as it would with no look-ahead, instead of the expert's.
        ``student``: a student of concrete moves consulted in danger
        (:class:`~hierzoo.agents.move_student.MoveStudent`): ``file`` (a name in
        ``checkpoints/`` or a path), ``top_k`` (its moves simulated at most), ``when``:
        ``first`` (its first safe move plays, the intents' search only when it has none) or
        ``fallback`` (consulted only when the intents' best is predicted, penalty included,
        at or above max ρ 1 − ``min_gain``, or doing nothing, when no intent beats it, at or
        above 1 or unsafe) or ``doomed`` (with ``forecast_search``: its move is
        the one tried where the default move's plan on forecasts dies, before any search:
        the states it was taught on)."""
        if mode != "hierarchical":
            raise ValueError("the guided planner ranks intents: it needs a hierarchical policy")
        checked_flags(optimised=optimised, policy_when_doomed=policy_when_doomed)
        checked_numbers(rho_danger=rho_danger, min_gain=min_gain, watch_reset=watch_reset)
        checked_numbers(none_ok=True, stop_below=stop_below, reconnect_below=reconnect_below,
                        watch_above=watch_above)
        checked_integers(1, top_k=top_k)
        penalties = {"disconnect_line": DISCONNECT_PENALTY} if penalties is None else dict(penalties)
        unknown = sorted(set(penalties) - set(INTENTS[1:]))
        if unknown:
            raise ValueError(f"penalties name no acting intent: {unknown}; choose among "
                             f"{', '.join(INTENTS[1:])}")
        super().__init__(net, mode, greedy=True)
        self.top_k, self.rho_danger, self.min_gain = top_k, rho_danger, min_gain
        self.penalty = [float(penalties.get(k, 0.0)) for k in INTENTS]
        self.stop_below = stop_below
        self.reconnect_below = reconnect_below
        self.watch_above, self.watch_reset = watch_above, watch_reset
        self._search_flows = 0
        if forecast_default not in ("policy", "expert"):
            raise ValueError(f"forecast_default must be 'policy' or 'expert', got {forecast_default!r}")
        self.forecast_default = forecast_default
        self.policy_when_doomed = policy_when_doomed
        self._optim = OptimPlanner() if optimised else None
        self._student, self._student_when = _student(student, rho_danger)
        if self._student_when == "doomed" and forecast_search is None:
            raise ValueError("student when 'doomed' consults it where the forecast plan dies: "
                             "it needs forecast_search")
        try:
            self._forecast_search = None if forecast_search is None else ForecastForesight(**forecast_search)
        except TypeError as exc:
            raise ValueError(f"forecast_search options: {exc}; see ForecastForesight") from None
        # the zones (by their lines) that made their preventive try in this visit of the band:
        # one planner object plays every zonal planner agent
        self._watched: set[bytes] = set()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._watched.clear()
        if self._forecast_search is not None:
            self._forecast_search.reset(seed)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, greedy: bool = True) -> GuidedPlanner:
        """The checkpoint's ``search`` key (a dict of this class's options) sets the search."""
        return cls.from_policy(*load_policy(path), path, greedy)

    @classmethod
    def from_policy(cls, net: RowPolicy, data: dict[str, Any], path: str | os.PathLike,
                    greedy: bool = True) -> GuidedPlanner:
        try:
            return cls(net, data.get("mode", "hierarchical"), **search_options(data.get("search", {})))
        except ValueError as exc:
            raise CheckpointError(f"checkpoint {path}: {exc}") from None

    @property
    def forecast_search(self) -> ForecastForesight | None:
        """The look-ahead that checks this planner's moves (the ``forecast_search`` key), or None."""
        return self._forecast_search

    @property
    def student(self) -> MoveStudent | None:
        """The student of concrete moves consulted in danger (the ``student`` key), or None."""
        return self._student

    @property
    def simulations(self) -> int:
        """Power flows of the search (the evaluation loop reads it like the expert's)."""
        return self._search_flows

    @property
    def flows_by_part(self) -> dict[str, int] | None:
        """:attr:`simulations` split as the look-ahead's
        (:attr:`~hierzoo.agents.forecast_foresight.ForecastForesight.flows_by_part`), with
        ``planner`` for this planner's own groundings and programs; None with no look-ahead."""
        if self._forecast_search is None:
            return None
        search = self._forecast_search
        return {"planner": self._search_flows - search.simulations, **search.flows_by_part}

    @torch.no_grad()
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        rows = torch.as_tensor(observation["observation"]).unsqueeze(0)
        mask = torch.as_tensor(observation["action_mask"], dtype=torch.bool).unsqueeze(0)
        logits = self.net(rows, mask)[0][0].numpy()
        if context is None:
            raise ValueError("the guided planner searches: call act(observation, context)")
        if self._forecast_search is None or not _whole_grid(context):
            return self._choose(logits, mask, context)  # zonal planners: no look-ahead (one grid)
        return self._looked_ahead(observation, context, lambda: self._choose(logits, mask, context))

    def _looked_ahead(self, observation: dict[str, np.ndarray], context: PlannerContext,
                      choose: Callable[[], int]) -> int:
        """``choose()``'s intent, unless the look-ahead follows a searched sequence."""
        assert self._forecast_search is not None and _whole_grid(context)
        chosen: list[int] = []

        def decide(obs: BaseObservation) -> BaseAction:
            chosen.append(choose())
            if not chosen[0]:
                return context.do_nothing()
            proposal = context.ground(INTENTS[chosen[0]])
            self._search_flows += proposal.simulations
            return proposal.action

        def relieving(obs: BaseObservation) -> BaseAction | None:
            found = self._relieving_move(context, bool(observation["action_mask"][REDISPATCH]))
            return None if found is None else found[0]

        search = self._forecast_search
        expert = (self.forecast_default == "expert"
                  and float(context.observation.rho.max()) > self.rho_danger)
        # behind the expert's move, optim's is tried before any search (idf: 13 -> 16 of 20)
        fallback = relieving if expert and self._optim is not None else None
        if self._student_when == "doomed":  # where the default's plan dies: the student's move

            def fallback(obs: BaseObservation) -> BaseAction | None:
                assert self._student is not None
                before = self._student.simulations
                proposal = self._student.first_move(context, observation["action_mask"])
                self._search_flows += self._student.simulations - before
                return None if proposal is None else proposal.action

        before = search.simulations
        action = search.consult(context.observation, search.expert_move if expert else decide, fallback)
        self._search_flows += search.simulations - before
        if chosen and not search.following:
            return chosen[0]  # the policy's own move, grounded as usual
        if expert and self.policy_when_doomed and search.doomed:
            return choose()  # nothing seen survives: the move it plays with no look-ahead
        kind = kind_of(action)
        if kind == "do_nothing" or not observation["action_mask"][INTENTS.index(kind)]:
            return 0
        context.offer(kind, Proposal(action, kind))
        return INTENTS.index(kind)

    def _choose(self, logits: np.ndarray, mask: torch.Tensor, context: PlannerContext) -> int:
        """The policy's intent, searched in danger and in the watch band."""
        rho = float(context.observation.rho.max())
        if rho > self.rho_danger:
            if self._student_when == "first" and (choice := self._consult(context, mask)) is not None:
                return choice
            best, score = self._best_of(logits, mask, context, self.top_k)
            chosen = best
            if self._optim is not None and _whole_grid(context):
                chosen = self._or_optimised(best, score, context, mask)
            stuck = chosen == best and score >= 1.0  # optim's move, or a best below 1: not stuck
            if (self._student_when == "fallback" and stuck
                    and (choice := self._consult(context, mask)) is not None):
                return choice
            return chosen
        if self.watch_above is not None:
            zone = np.asarray(context.zone_lines).tobytes()
            if rho > self.watch_above and zone not in self._watched:
                self._watched.add(zone)
                choice = self._best_of(logits, mask, context, 1)[0]
                if choice:
                    return choice
            elif rho <= self.watch_above - self.watch_reset:
                self._watched.discard(zone)
        if (self._optim is not None and rho < self._optim.settings.rho_safe
                and _whole_grid(context)):
            before = self._optim.simulations
            choice = self._optim.recover(context.observation, context, mask[0].numpy())
            self._search_flows += self._optim.simulations - before
            if choice:
                return choice
        if self.reconnect_below is not None and mask[0, RECONNECT]:
            proposal = context.ground("reconnect_line")
            self._search_flows += proposal.simulations
            if (proposal.kind == "reconnect_line" and proposal.prediction is not None
                    and proposal.prediction.max_rho <= self.reconnect_below):
                return RECONNECT
        return int(logits.argmax())

    def _consult(self, context: PlannerContext, mask: torch.Tensor) -> int | None:
        """The student's choice in danger (its flows counted), or None when it has none."""
        assert self._student is not None
        before = self._student.simulations
        choice = self._student.choose(context, mask[0].numpy())
        self._search_flows += self._student.simulations - before
        return choice

    def _or_optimised(self, best: int, score: float, context: PlannerContext,
                      mask: torch.Tensor) -> int:
        """``best`` (``score`` from :meth:`_best_of`), or optim's relieving move offered as
        the ``redispatch`` intent when its prediction plus ``min_gain`` is below ``score``."""
        found = self._relieving_move(context, bool(mask[0, REDISPATCH]))
        if found is None or not found[1].max_rho + self.min_gain < score:
            return best
        context.offer("redispatch", Proposal(found[0], "redispatch", prediction=found[1]))
        return REDISPATCH

    def _relieving_move(self, context: PlannerContext,
                        allowed: bool) -> tuple[BaseAction, Prediction] | None:
        """optim's relieving move at this step and its prediction (its flows counted), or None."""
        assert self._optim is not None
        before = self._optim.simulations
        found = self._optim.relieving_move(context.observation, context, allowed)
        self._search_flows += self._optim.simulations - before
        return found

    def _best_of(self, logits: np.ndarray, mask: torch.Tensor, context: PlannerContext,
                 top_k: int) -> tuple[int, float]:
        """The least loaded of the policy's ``top_k`` legal acting intents, by prediction
        plus penalty, or do nothing (0) when none beats doing nothing by ``min_gain``; and
        the bar another candidate must pass: the winner's prediction plus penalty plus
        ``min_gain`` (do nothing's prediction when no intent won)."""
        legal = [int(k) for k in np.argsort(-logits, kind="stable")
                 if k and mask[0, k] and math.isfinite(self.penalty[k])]
        noop, flows = context.predict_do_nothing()
        self._search_flows += flows
        best, best_score = 0, noop.max_rho if noop.ok else math.inf
        for k in legal[:top_k]:
            proposal = context.ground(INTENTS[k])
            self._search_flows += proposal.simulations
            if proposal.kind == "do_nothing" or proposal.prediction is None:
                continue  # nothing safe to run in this intent
            priced = proposal.prediction.max_rho + self.penalty[k]
            if priced + self.min_gain < best_score:
                best, best_score = k, priced + self.min_gain
            if self.stop_below is not None and priced <= self.stop_below:
                break
        return best, best_score


def _student(options: dict[str, Any] | None, rho_danger: float) -> tuple[MoveStudent | None, str | None]:
    """The ``student`` option's planner and its ``when``, or (None, None)."""
    if options is None:
        return None, None
    keys = {"file", "when", *DEPLOY_KEYS}
    unknown = sorted(set(options) - keys) if isinstance(options, dict) else options
    if unknown or "file" not in options:
        raise ValueError(f"student options {unknown!r}: give file, and optionally "
                         f"{', '.join(sorted(keys - {'file'}))}")
    when = options.get("when", "first")
    if when not in ("first", "fallback", "doomed"):
        raise ValueError(f"student when must be 'first', 'fallback' or 'doomed', got {when!r}")
    deploy = {k: v for k, v in options.items() if k in DEPLOY_KEYS}
    student = MoveStudent.from_checkpoint(ranker_path(str(options["file"])), rho_danger=rho_danger,
                                          **deploy)
    return student, when


def _whole_grid(context: PlannerContext) -> bool:
    """Does this planner's zone cover the whole grid (one planner)?"""
    return len(context.zone_lines) == len(context.observation.rho)


def search_options(options: Any) -> dict[str, Any]:
    """``options`` (a checkpoint's ``search`` key) as :class:`GuidedPlanner` keyword
    arguments, or a ValueError naming what is wrong with them."""
    known = inspect.signature(GuidedPlanner.__init__).parameters.keys() - {"self", "net", "mode"}
    if not isinstance(options, dict) or set(options) - known:
        bad = sorted(set(options) - known) if isinstance(options, dict) else options
        raise ValueError(f"search options {bad!r} are not among {', '.join(sorted(known))}")
    return options
