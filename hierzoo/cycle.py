"""The decision cycle: the one place where planners' choices become the executed action.

    planner views ─► choices ─► grounding (a proposal each) ─► combine ─► shield verdict
                 ─► executed action (what grid2op's ``env.step`` gets)

:class:`DecisionCycle` owns these steps for one grid. The PettingZoo environment
(:class:`hierzoo.aec.raw_env`) calls them between its agents' turns, grid2op's Runner calls
them through :class:`hierzoo.grid2op_agent.HierzooAgent`, and nothing else decides
what a grid executes. :func:`play_cycle` drives one whole AEC cycle of an env (every
planner acts, then the shield follows its mask): the loop of the evaluation, the training
rollouts, the bench and the tests.

**A shield that fails, fails safe.** A shield that raises, returns something that is not a
:class:`~hierzoo.shields.Verdict`, returns an action that is ambiguous or illegal here
(other grid, lines or substations in cooldown, more changes than the rules allow), or takes
longer than ``deadline`` seconds: the cycle executes do nothing, counts the failure
(:attr:`Decision.failure`, ``shield_failures`` in the env's infos) and warns once naming
the shield. ``strict=True`` raises :class:`ShieldFailure` instead. The deadline is off by
default: a decision that depends on the wall clock is not reproducible.
"""

from __future__ import annotations

import functools
import itertools
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation

from hierzoo import _grid2op
from hierzoo.actions.catalog import build_catalog
from hierzoo.actions.intents import INTENTS, Grounder, Proposal, footprint, kind_of, overlaps
from hierzoo.grid.zones import NAMED_ZONES, zone_partition
from hierzoo.planner import Planner, PlannerContext
from hierzoo.predict.screening import LineScreen
from hierzoo.shields import NOT_PREDICTED, Shield, Verdict, make_shield

MODES = ("hierarchical", "flat")
ZONES = NAMED_ZONES
#: A zone whose lines are all at or below this max ρ, with none to reconnect, is idle
#: (``idle_zones``): the expert's and the guided planner's danger threshold.
IDLE_BELOW = 0.95
#: The shield agent's actions; the index is the decision a verdict stands for.
SHIELD_ACTIONS = ("accept", "veto", "replace")


class ShieldFailure(RuntimeError):
    """A shield broke its contract (raised only with ``strict=True``)."""


@dataclass(frozen=True)
class Decision:
    """One cycle's outcome: the merged proposal, the shield's verdict, what is executed."""

    proposal: Proposal
    verdict: Verdict
    failure: str = ""
    """Why the shield failed ("" when it did not); the verdict is then do nothing."""
    choices: Mapping[str, int] = field(default_factory=dict)
    """Each planner's action, by agent (what traces show)."""

    @property
    def code(self) -> int:
        """The shield agent's action for this verdict (an index of :data:`SHIELD_ACTIONS`)."""
        return 2 if self.verdict.replaced else 1 if self.verdict.vetoed else 0

    @property
    def action(self) -> BaseAction:
        """The action the grid executes: the proposal when accepted, else the verdict's."""
        return self.proposal.action if self.code == 0 else self.verdict.action


def combine(proposals: list[Proposal], legal: Callable[[BaseAction], bool]) -> Proposal:
    """Merge planners' proposals in order, skipping conflicts and what the rules refuse.

    A proposal is added unless it touches a line, substation or generator an earlier one
    acts on, or the merge with it is one the grid's rules refuse (``legal``: grid2op's rules
    object, per area where the grid has areas); the merged proposal's ``skipped`` counts
    the proposals left out and its ``parts`` holds those merged."""
    active = [p for p in proposals if p.action.can_affect_something()]
    sims = sum(p.simulations for p in proposals)
    if len(active) <= 1:
        chosen = active[0] if active else proposals[0]
        return Proposal(chosen.action, chosen.kind, chosen.target, chosen.prediction, sims,
                        parts=tuple(active))
    merged = active[0].action.copy()
    taken = footprint(merged)
    used = [active[0]]
    for p in active[1:]:
        touched = footprint(p.action)
        if overlaps(taken, touched):
            continue
        candidate = merged + p.action
        if not legal(candidate):
            continue
        merged, used = candidate, [*used, p]
        taken = tuple(x | y for x, y in zip(taken, touched, strict=True))
    if len(used) == 1:
        p = used[0]
        return Proposal(p.action, p.kind, p.target, p.prediction, sims, len(active) - 1, (p,))
    return Proposal(merged, kind_of(merged), -1, None, sims, len(active) - len(used), tuple(used))


class DecisionCycle:
    """Grounding, merging and shielding for one grid: views in, the executed action out."""

    def __init__(self, grid_env: BaseEnv, *, mode: str = "hierarchical",
                 shield: str | Shield | None = "simulate", planners: int = 1,
                 zones: str | Path = "auto", budget: int = 16, topologies_per_sub: int = 8,
                 batched: bool = True, shield_options: dict[str, Any] | None = None,
                 strict: bool = False, deadline: float | None = None,
                 judge_merge: bool = False, idle_zones: bool = False, sequential: bool = False):
        """``zones``: ``auto`` (graph zones, one a planner), ``shared`` (every planner sees
        the whole grid), ``areas`` (the grid's own areas, from its rules: one planner
        each) or a JSON partition file (:func:`hierzoo.grid.zones.read_partition`).
        ``judge_merge``: the merged proposal of several planners is predicted as a whole,
        and when it is worse than one of its parts the best subset goes to the shield (the
        coordinator, :meth:`judged`). ``idle_zones``: a zone with no danger of its own (its
        lines at or below ρ :data:`IDLE_BELOW`, none to reconnect) proposes nothing: its
        planner's mask holds only do nothing, and :func:`play_cycle` does not ask it; the
        step's budget is shared by the zones that act. ``sequential`` (hierarchical mode):
        each planner after the first grounds its intent beside what the earlier ones
        proposed, every candidate predicted with them (:meth:`Grounder.ground_after`)."""
        if not isinstance(planners, int) or isinstance(planners, bool) or planners < 1:
            raise ValueError(f"planners must be an integer >= 1, got {planners!r}")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}: use one of {', '.join(MODES)}")
        if deadline is not None and not deadline > 0:
            raise ValueError(f"deadline must be a positive number of seconds or None, got {deadline!r}")
        self.mode, self.strict, self.deadline = mode, strict, deadline
        self.judge_merge, self.idle_zones, self.sequential = judge_merge, idle_zones, sequential
        self._rules, self._parameters = _grid2op.game_rules(grid_env), grid_env.parameters
        self.grounder = Grounder(
            grid_env.action_space, build_catalog(grid_env, topologies_per_sub=topologies_per_sub),
            budget=budget, screen=LineScreen(grid_env, fallback=False) if batched else None,
        )
        zone_of, planners = zone_partition(grid_env, zones, planners)  # ZoneError if bad
        self.planners = [f"planner_{i}" for i in range(planners)]
        self.zone_option = str(zones)
        if zone_of is not None:
            self.zones = zone_of
            # the step's search budget is the grid's, shared by its zones: N planners
            # simulate about as much per step as one (measured: each zone's own 16 made 2
            # planners 4x slower per step on l2rpn_idf_2023, most of it redispatch solves)
            self.budget = budget
            zone_budget = -(-budget // planners)
            self.grounders = {
                a: Grounder(grid_env.action_space, self.grounder.catalog, zone_budget,
                            self.grounder.screen, zone=self.zones == i)
                for i, a in enumerate(self.planners)
            }
        else:
            self.zones = np.zeros(type(grid_env).n_sub, dtype=int)
            self.grounders = dict.fromkeys(self.planners, self.grounder)
            self.budget = None  # one grounder, its whole budget: nothing to share
        self._idle: tuple[BaseObservation | None, frozenset[str]] = (None, frozenset())
        self.use_shield(shield, **(shield_options or {}))
        self.n_actions = len(INTENTS) if mode == "hierarchical" else self.grounder.n_flat

    def use_shield(self, shield: str | Shield | None, **options: Any) -> None:
        """Put ``shield`` (a name with options, or an instance) in charge from the next check."""
        self.shield = make_shield(shield, **options)
        self.shield.bind(self.grounder)
        self._warned = False

    # ----- what planners see ------------------------------------------------------------------
    def view(self, agent: str, obs: BaseObservation) -> dict[str, np.ndarray]:
        """A planner's observation: one feature row per action, and the action mask."""
        self._zones_at(obs)  # the step's budgets first: the rows show them
        g = self.grounders[agent]
        rows = g.intent_rows(obs) if self.mode == "hierarchical" else g.flat_rows(obs)
        return {"observation": rows, "action_mask": self.mask(agent, obs)}

    def mask(self, agent: str, obs: BaseObservation) -> np.ndarray:
        """A planner's action mask alone (no feature rows); an idle zone's allows only do
        nothing (:meth:`idle`)."""
        g = self.grounders[agent]
        mask = (g.intent_mask if self.mode == "hierarchical" else g.flat_mask)(obs)
        if self.idle(agent, obs):
            mask = np.zeros_like(mask)
            mask[0] = 1
        return mask

    def idle(self, agent: str, obs: BaseObservation) -> bool:
        """Has ``agent``'s zone nothing to do (``idle_zones``, several planners): every line
        touching it at or below ρ :data:`IDLE_BELOW`, and none of them out and free to come
        back? Then it proposes nothing and spends no power flow."""
        return agent in self._zones_at(obs)

    def _zones_at(self, obs: BaseObservation) -> frozenset[str]:
        """The idle zones' planners at ``obs`` (with ``idle_zones`` and several planners;
        once per observation), and each acting zone's share of the step's search budget,
        set on its grounder: ⌈budget / active zones⌉, so a step with one zone in danger
        searches it as one planner would."""
        if not self.idle_zones or len(self.planners) == 1:
            return frozenset()
        if self._idle[0] is obs:
            return self._idle[1]
        idle = set()
        for agent in self.planners:
            lines = self.grounders[agent].zone_lines
            out = ~obs.line_status[lines] & (obs.time_before_cooldown_line[lines] == 0)
            if obs.rho[lines].max(initial=0.0) <= IDLE_BELOW and not out.any():
                idle.add(agent)
        if self.budget is not None:
            share = -(-self.budget // max(len(self.planners) - len(idle), 1))
            for agent in self.planners:
                self.grounders[agent].budget = share
        self._idle = (obs, frozenset(idle))
        return self._idle[1]

    def legal(self, obs: BaseObservation, action: BaseAction) -> bool:
        """Would the grid's rules object accept ``action`` at ``obs``'s state (per area on
        a grid with areas)? What a merge and a shield's correction are judged by."""
        return _grid2op.legal_by_rules(self._rules, self._parameters, obs, action)[0]

    def context(self, agent: str, obs: BaseObservation) -> PlannerContext:
        self._zones_at(obs)  # the step's budgets are shared before a planner searches
        return PlannerContext(obs, self.mode, self.grounders[agent])

    # ----- from choices to the executed action ------------------------------------------------
    def propose(self, obs: BaseObservation, choices: Mapping[str, int]) -> Proposal:
        """Ground every planner's choice in its zone and merge them within the grid's limits."""
        proposals: list[Proposal] = []
        self._zones_at(obs)  # the step's budgets, shared before grounding
        legal = functools.partial(self.legal, obs)
        for agent in self.planners:
            g, choice = self.grounders[agent], int(choices[agent])
            if (played := g.context(obs).played) is not None:  # a planner's own action
                proposals.append(played)
            elif self.mode == "flat":
                proposals.append(g.flat_proposal(obs, choice))
            elif self.sequential and proposals:  # beside the earlier planners' merge
                proposals.append(g.ground_after(obs, INTENTS[choice],
                                                combine(proposals, legal).action, legal))
            else:
                proposals.append(g.ground(obs, INTENTS[choice]))
        merged = combine(proposals, legal)
        return self.judged(obs, merged) if self.judge_merge and len(merged.parts) > 1 else merged

    def judged(self, obs: BaseObservation, merged: Proposal) -> Proposal:
        """The coordinator: ``merged`` predicted as a whole; when a part alone (or, with up
        to 4 parts, a subset) is predicted less loaded, that goes to the shield instead.
        Every prediction it makes is counted in the proposal's simulations."""
        flows = 0

        def predicted(p: Proposal) -> Proposal:
            nonlocal flows
            if p.prediction is None:
                flows += 1
                p = replace(p, prediction=self.grounder.predict(obs, p.action))
            return p

        parts = [predicted(p) for p in merged.parts]
        whole = predicted(replace(merged, prediction=None))
        score = lambda p: (not p.prediction.ok, p.prediction.max_rho)  # noqa: E731
        if not min(score(p) for p in parts) < score(whole):
            return replace(whole, simulations=merged.simulations + flows)
        options = list(parts)
        if len(parts) <= 4:  # the subsets between one part and the whole, each predicted
            for size in range(len(parts) - 1, 1, -1):
                for subset in itertools.combinations(parts, size):
                    action = functools.reduce(lambda a, b: a + b.action, subset[1:],
                                              subset[0].action.copy())
                    options.append(predicted(Proposal(action, kind_of(action), -1,
                                                      parts=subset)))
        best = min(options, key=score)
        dropped = merged.skipped + len(parts) - max(len(best.parts), 1)
        return replace(best, simulations=merged.simulations + flows, skipped=dropped)

    def check(self, obs: BaseObservation, proposal: Proposal,
              choices: Mapping[str, int] | None = None) -> Decision:
        """The shield's verdict on ``proposal``, or do nothing if the shield fails
        (``choices``, the planners' actions behind it, are kept on the decision)."""
        choices = {} if choices is None else choices
        t0 = time.perf_counter()
        try:
            verdict = self.shield.check(obs, proposal)
        except Exception as exc:  # noqa: BLE001 - any error of a plug-in fails safe
            if self.strict:
                raise
            return self._failed(proposal, f"raised {type(exc).__name__}: {exc}".splitlines()[0],
                                choices)
        problem = self._broken(obs, proposal, verdict)
        elapsed = time.perf_counter() - t0
        if not problem and self.deadline is not None and elapsed > self.deadline:
            problem = f"took {elapsed:.3f} s, over the {self.deadline} s deadline"
        if problem:
            if self.strict:
                raise ShieldFailure(f"shield {self.shield.name!r} ({self.shield!r}) {problem}")
            return self._failed(proposal, problem, choices)
        return Decision(proposal, verdict, choices=choices)

    def decide(self, obs: BaseObservation, choices: Mapping[str, int]) -> Decision:
        return self.check(obs, self.propose(obs, choices), dict(choices))

    @staticmethod
    def executable(decision: Decision) -> BaseAction:
        """The decision's action, ready for ``env.step`` (grid2op judges it afresh)."""
        return _grid2op.forget_ambiguity_check(decision.action)

    # ----- the shield contract ----------------------------------------------------------------
    def _broken(self, obs: BaseObservation, proposal: Proposal, verdict: Any) -> str:
        """Why ``verdict`` breaks the shield contract ("" when it does not)."""
        if not isinstance(verdict, Verdict):
            return f"returned {type(verdict).__name__}, not a Verdict"
        action = verdict.action
        if not (verdict.vetoed or verdict.replaced) or action is proposal.action:
            return ""  # accepted: the proposal itself is executed
        if not isinstance(action, type(self.grounder.do_nothing())):
            return f"returned a {type(action).__name__}, not an action of this grid"
        if not action.can_affect_something():
            return ""
        ambiguous, exc = action.is_ambiguous()
        if ambiguous:
            return f"returned an ambiguous action ({str(exc).splitlines()[0][:80]})"
        legal, reason = _grid2op.legal_by_rules(self._rules, self._parameters, obs, action)
        return "" if legal else f"returned an action the grid's rules refuse ({reason[:100]})"

    def _failed(self, proposal: Proposal, problem: str,
                choices: Mapping[str, int]) -> Decision:
        if not self._warned:  # once per cycle: the infos count every failure
            self._warned = True
            warnings.warn(f"shield {self.shield.name!r} ({self.shield!r}) {problem}: executing "
                          "do nothing (strict=True raises instead; later failures are only "
                          "counted, in the infos' shield_failures)", RuntimeWarning, stacklevel=3)
        noop = self.grounder.do_nothing()
        verdict = Verdict(noop, True, False, NOT_PREDICTED, NOT_PREDICTED, 0,
                          f"shield failed: {problem}")
        return Decision(proposal, verdict, problem, choices)


Choose = Callable[[str, dict[str, np.ndarray], PlannerContext], int]


def play_cycle(env: Any, planners: Planner | Mapping[str, int] | Choose,
               before_grid_step: Callable[[Any, Decision], None] | None = None) -> dict[str, float]:
    """Play one AEC cycle of a hierzoo env (raw or wrapped); returns the shield's infos.

    ``planners``: one :class:`Planner` for every planner agent, the actions to play by agent,
    or a function ``(agent, view, context) -> action`` (neither is asked for an idle zone's
    action, :meth:`DecisionCycle.idle`: it is do nothing). The shield follows its mask (which
    holds exactly the verdict). ``before_grid_step(raw_env, decision)`` runs after the
    verdict and before the grid steps, while the observation is still live.
    """
    raw = env.unwrapped
    for agent in raw.planners:
        if isinstance(planners, Mapping):
            action = planners[agent]
        elif raw.cycle.idle(agent, raw.grid_observation):
            action = 0  # an idle zone proposes nothing: its planner is not asked
        elif isinstance(planners, Planner):
            action = planners.act(env.observe(agent), raw.planner_context(agent))
        else:
            action = planners(agent, env.observe(agent), raw.planner_context(agent))
        env.step(action)
    if before_grid_step is not None:
        before_grid_step(raw, raw.decision)
    env.step(int(np.flatnonzero(env.observe("shield_0")["action_mask"])[0]))
    return raw.infos["shield_0"]
