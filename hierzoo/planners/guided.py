"""A learned planner that prunes the search teacher's search: the policy ranks, a bounded search decides.

An imitated policy (``train/imitate.py``) ranks the intents well but cannot see their
outcomes: its first choice matches the search teacher's in about half the states in danger,
its first three in most (``checkpoints/README.md``). So in danger (max ρ above ``rho_danger``)
this planner grounds only the policy's ``top_k`` legal acting intents and keeps the one
predicted least loaded, or do nothing when none beats doing nothing by ``min_gain``; out of
danger it plays the policy's own choice (with ``reconnect_below``, after one grounding of a
reconnection when a line can come back: the search teacher's rule). With ``watch_above``,
once per visit of the band just below danger it grounds the policy's first acting intent
and plays it if it beats doing nothing: margin kept before a jump in load that a planner
waiting for ``rho_danger`` would meet a step late.

The score is the search teacher's one-step rule (:class:`hierzoo.planners.teacher.SearchTeacher`:
a disconnection pays 0.05), read from predictions already paid for: a grounded intent's
score is its grounding's predicted max ρ (the grounding rejects any candidate whose
simulation trips a line), and do nothing's prediction is shared with the shield
(:meth:`hierzoo.actions.intents.Grounder.predict_do_nothing`). A step in danger therefore
costs at most ``top_k`` groundings and one simulation.

With ``optimised``, optim's sized redispatch and curtailment is one more candidate in
danger, and its way back to the reference dispatch is played when safe (two power flows and
a convex program a step in danger; shipped in ``hier.pt``).
"""

from __future__ import annotations

import inspect
import json
import math
import os
from typing import Any

import numpy as np
import torch
from grid2op.Action import BaseAction

from hierzoo.actions.intents import INTENTS, Proposal
from hierzoo.checks import checked_flags, checked_integers, checked_numbers
from hierzoo.planner import PlannerContext
from hierzoo.planners.optim import OptimPlanner
from hierzoo.planners.policy import CheckpointError, PolicyPlanner, RowPolicy, load_policy
from hierzoo.planners.teacher import DISCONNECT_PENALTY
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
                 watch_reset: float = 0.05, optimised: bool = False):
        """``penalties`` ({intent: added to its score}, default a disconnection's 0.05, the
        teacher's rule) price what the one-step score cannot see: a switched-off line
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
        ``optimised``: in danger, the relieving move of ``optim`` (redispatch, curtailment
        and storage sized by a DC program, :mod:`hierzoo.planners.optim`) is one more
        candidate, played as the ``redispatch`` intent when predicted below the best
        intent's prediction plus penalty (below doing nothing by ``min_gain`` when no intent
        beats it; the margin is the intents' alone, measured both ways on stress_val: the
        same 52 episodes); below optim's ``rho_safe`` its recovery (back toward the
        reference dispatch) is played when there is something to undo. A zonal planner
        moves its own zone's units only (:mod:`hierzoo.planners.optim`)."""
        if mode != "hierarchical":
            raise ValueError("the guided planner ranks intents: it needs a hierarchical policy")
        checked_flags(optimised=optimised)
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
        self._optim = OptimPlanner() if optimised else None
        # the zones (by their lines) that made their preventive try in this visit of the band:
        # one planner object plays every zonal planner agent
        self._watched: set[bytes] = set()

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._watched.clear()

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
    def simulations(self) -> int:
        """Power flows of the search (the evaluation loop reads it like the expert's)."""
        return self._search_flows

    @torch.no_grad()
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        rows = torch.as_tensor(observation["observation"]).unsqueeze(0)
        mask = torch.as_tensor(observation["action_mask"], dtype=torch.bool).unsqueeze(0)
        logits = self.net(rows, mask)[0][0].numpy()
        if context is None:
            raise ValueError("the guided planner searches: call act(observation, context)")
        return self._choose(logits, mask, context)

    def _choose(self, logits: np.ndarray, mask: torch.Tensor, context: PlannerContext) -> int:
        """The policy's intent, searched in danger and in the watch band (danger judged on
        the planner's zone: the whole grid with one planner)."""
        rho = float(context.observation.rho[context.zone_lines].max(initial=0.0))
        if rho > self.rho_danger:
            best, score = self._best_of(logits, mask, context, self.top_k)
            if self._optim is not None:
                return self._or_optimised(best, score, context, mask)
            return best
        if self.watch_above is not None:
            zone = np.asarray(context.zone_lines).tobytes()
            if rho > self.watch_above and zone not in self._watched:
                self._watched.add(zone)
                choice = self._best_of(logits, mask, context, 1)[0]
                if choice:
                    return choice
            elif rho <= self.watch_above - self.watch_reset:
                self._watched.discard(zone)
        if self._optim is not None and rho < self._optim.settings.rho_safe:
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


def search_options(options: Any) -> dict[str, Any]:
    """``options`` (a checkpoint's ``search`` key) as :class:`GuidedPlanner` keyword
    arguments, or a ValueError naming what is wrong with them."""
    known = inspect.signature(GuidedPlanner.__init__).parameters.keys() - {"self", "net", "mode"}
    if not isinstance(options, dict) or set(options) - known:
        bad = sorted(set(options) - known) if isinstance(options, dict) else options
        raise ValueError(f"search options {bad!r} are not among {', '.join(sorted(known))}")
    return options


def search_problem(text: str) -> str:
    """Why ``text`` is no JSON object of :class:`GuidedPlanner` options ("" when it is one):
    ``train/imitate.py --search`` checks it before any episode is played."""
    try:
        GuidedPlanner(RowPolicy(), **search_options(json.loads(text)))
    except json.JSONDecodeError as exc:
        return f"not JSON ({exc.msg}): give an object such as '{{\"top_k\": 3}}'"
    except (ValueError, TypeError) as exc:
        return str(exc)
    return ""
