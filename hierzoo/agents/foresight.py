"""A teacher with foresight: it plays sequences searched on copies of the real future.

It bounds what a student can learn, and may see what no deployed planner sees
(:mod:`hierzoo.agents.privileged`): copies of the grid2op env that replay the same chronic,
locked outage and opponent exactly. It keeps a **plan**, the actions of the next
``horizon`` steps and the loadings they lead to, played on one copy kept ahead in time:

1. Every step the ahead copy is stepped once more by the **continuation policy** (the
   expert's one-step rule, :class:`hierzoo.agents.expert.ExpertPlanner`: it keeps acting in
   danger), so the plan always looks ``horizon`` steps ahead. The real step replays the
   plan's first action; copies are exact, so the real state is the one the plan predicted
   (checked every step: a mismatch drops the plan, counted in :attr:`divergences`).
2. When the plan ends in a game over within the horizon, it **searches** from the real
   state: candidate first actions (do nothing, disconnections of the most loaded lines,
   reconnections, the catalogued splits of the substations around the most loaded lines,
   reverts of split substations, each generator's largest redispatch up and down, and the
   best splits combined with the best redispatches), ranked by a one-step prediction, the
   ``width`` best rolled out on copies (the candidate, then the continuation policy) to the
   horizon. When no rollout survives, the ``beam`` longest (the dying plan among them) are
   branched again: right after the actions the search chose, and at and a few steps
   before the action that ended them, with the same candidates there, up to
   ``max_rollouts`` rollouts per search. The sequence that survives to the horizon (or to
   the episode's end) with the lowest worst max ρ becomes the plan; when none does, the
   longest-lived one does, and the next search waits 2, 4, 8 … steps with half the
   rollouts each time (a grid no sequence saves would otherwise pay a search a step).

With ``optimised=True`` the relieving move of the ``optim`` operator (redispatch,
curtailment and storage sized by a DC program, :func:`hierzoo.agents.optim.optimal_redispatch`)
joins the candidates, alone and added to the best splits (each sized at the state the split
leads to), and the continuation policy plays it in danger when the expert would do nothing.

Its actions are concrete grid2op actions (executed through the hook), so it plays in the
flat layout and returns do nothing as its index. Every power flow it computes is counted in
:attr:`simulations`: a copy's ``env.step``, each one-step prediction of the search and of
the continuation policy. Copies (about 30 ms each on case14) are counted in :attr:`copies`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import islice

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation

from hierzoo.actions.catalog import build_catalog
from hierzoo.actions.intents import Candidate, Grounder
from hierzoo.agents.candidate_rows import (
    RANKER_FILE,
    CandidateRanker,
    candidate_rows,
    shipped_ranker,
    substation_hops,
)
from hierzoo.agents.expert import ExpertPlanner
from hierzoo.agents.optim import optimal_redispatch
from hierzoo.agents.planners import Planner, PlannerContext, checked_flags
from hierzoo.agents.privileged import FuturePort
from hierzoo.predict.screening import LineScreen
from hierzoo.predict.simulation import Prediction, predict, simulate_step, summarise

#: Steps before a rollout's game over at which a failed rollout is branched again.
BRANCH_BEFORE_END = (0, 2, 5)
#: Disconnections tried at a search node: of the most loaded lines.
HOT_LINES = 5


@dataclass
class Rollout:
    """A sequence from the real state, played on a copy: its actions and where they lead."""

    actions: list[BaseAction] = field(default_factory=list)
    rhos: list[np.ndarray] = field(default_factory=list)
    """Line loadings after each action survived (one fewer than the actions after a game over)."""
    env: BaseEnv | None = None
    """The copy, in the state after the last action (None once closed)."""
    fixed: int = 0
    """Leading actions a branch of this rollout keeps (those chosen by the search)."""
    over: bool = False
    """Its last action ended the game."""
    ended: bool = False
    """It reached the episode's end alive."""

    def score(self, horizon: int) -> tuple[int, float, int]:
        """Larger is better: steps survived (the horizon once there), then the lowest worst
        max ρ, then the fewest actions that change something."""
        alive = horizon if self.ended else min(len(self.rhos), horizon)
        worst = max((float(r.max()) for r in self.rhos), default=np.inf)
        return alive, -worst, -sum(a.can_affect_something() for a in self.actions)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


class ForesightPlanner(Planner):
    """Plans ``horizon`` steps ahead on copies of the real future; searches when the plan dies."""

    name = "foresight"
    mode = "flat"
    privileged = True
    """It is given the real future (:func:`hierzoo.agents.privileged.bind_privileged`)."""

    def __init__(self, horizon: int = 12, width: int = 8, beam: int = 3,
                 max_rollouts: int = 32, combined: int = 3, continuation_simulations: int = 30,
                 optimised: bool = False, rank_top: int | None = None,
                 rank_splits: int | None = None, retry_growth: int = 2,
                 enough: int | None = None, ranker: str | None = None, replan: bool = False):
        """``continuation_simulations``: the continuation expert's one-step predictions per
        step in danger (its ``max_simulations``: 10 instead of the expert's 30 lost stress_wide
        0000@204/L15 at step 28, which 30 saves). ``optimised``: the relieving move of
        :func:`hierzoo.agents.optim.optimal_redispatch` (redispatch, curtailment and storage
        sized by a DC program) is a candidate, alone and joined to the best splits, and the
        continuation policy plays it in danger when the expert would do nothing (off by
        default: the measured ``foresight`` runs are without it, docs/FORESIGHT.md).
        ``rank_top``: the continuation expert simulates in danger only the ``rank_top``
        candidates the shipped ranker orders first (``expert_ranked``,
        :mod:`hierzoo.agents.candidate_rows`; None: its whole list). ``rank_splits``: each
        search node predicts only the ``rank_splits`` catalogued splits the shipped ranker
        orders first (None: every split around the hottest lines, two thirds of a node's
        predictions on case14). ``retry_growth``: after ``f`` searches in a row that find no
        surviving sequence, the next waits ``retry_growth ** f`` steps. ``enough``: a node
        stops rolling out its candidates once this many of its rollouts survive (None: its
        ``width`` best, always). ``ranker``: the ranker file of ``rank_top`` and
        ``rank_splits``, a name in ``checkpoints/`` or a path (None: ``expert_ranker.pt``).
        ``replan``: the plan is rebuilt from the real state every step, so a searched
        sequence is played one action at a time, each chosen anew: the bound of a student
        that picks one concrete move a step with the teacher's foresight (docs/FORESIGHT.md)."""
        if min(horizon, width, beam, max_rollouts) < 1 or combined < 0:
            raise ValueError("horizon, width, beam and max_rollouts must be >= 1, combined >= 0")
        if retry_growth < 1:
            raise ValueError(f"retry_growth must be >= 1, got {retry_growth}")
        checked_flags(optimised=optimised, replan=replan)
        self.retry_growth = retry_growth
        self.replan = replan
        if enough is not None and enough < 1:
            raise ValueError(f"enough must be >= 1 or None, got {enough}")
        self.enough = enough
        if rank_splits is not None and rank_splits < 1:
            raise ValueError(f"rank_splits must be >= 1 or None, got {rank_splits}")
        self.horizon, self.width, self.beam = horizon, width, beam
        self.max_rollouts, self.combined = max_rollouts, combined
        self.optimised = optimised
        self.simulations = 0
        """Power flows computed so far: copies' steps and one-step predictions (read by the
        episode loop)."""
        self.copies = 0
        self.searches = 0
        self.rollouts = 0
        self.divergences = 0
        """Real steps whose state differed from the plan's prediction (0 when copies are exact)."""
        self.moves: list[tuple[int, float, bool, BaseAction]] = []
        """Per search: the step, max ρ there, whether the sequence found survives, its first
        move (``eval/foresight_probe.py --moves`` prints them; never reset)."""
        self._port: FuturePort | None = None
        self._grounder: Grounder | None = None
        ranked = rank_top is not None or rank_splits is not None
        if ranker is not None and not ranked:
            raise ValueError("ranker names the file of rank_top or rank_splits: set one of them")
        self._ranker = shipped_ranker(ranker or RANKER_FILE) if ranked else None
        self.rank_splits = rank_splits
        self._expert = ExpertPlanner(max_simulations=continuation_simulations, rank_top=rank_top or 1,
                                     ranker=None if rank_top is None else self._ranker)
        self._plan: Rollout | None = None
        self._expected: np.ndarray | None = None
        self._step_index = 0
        self._failures = 0
        self._retry_at = 0

    @property
    def ranker(self) -> CandidateRanker | None:
        """The ranker of ``rank_top`` and ``rank_splits`` (the ``ranker`` file), or None."""
        return self._ranker

    # ----- the privileged hook ----------------------------------------------------------------
    def bind_future(self, port: FuturePort) -> None:
        """Called by the episode loop before each episode (teachers only)."""
        self._port = port

    def reset(self, seed: int | None = None) -> None:
        self._drop()
        self._step_index = self._failures = self._retry_at = 0

    # ----- one step -------------------------------------------------------------------------
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        if self._port is None:
            raise RuntimeError("the foresight teacher needs the real future: play it through "
                               "hierzoo.evaluation's episode loop, which binds it")
        assert context is not None, "the foresight teacher reads the live observation"
        self._port.execute(self._next_action(context.observation))
        return 0

    def _next_action(self, obs: BaseObservation) -> BaseAction:
        """This step's action: the plan's first, after a search when the plan dies."""
        if self.replan:
            self._drop()
        plan = self._current_plan(obs.rho)
        if plan.over and self._step_index >= self._retry_at:
            tried = self._first_try(obs)
            if tried is not None:  # another move's plan survives: followed, no search
                plan.close()
                plan = self._plan = tried
            else:
                before = self.simulations
                plan = self._plan = self._search(obs, plan)
                self.moves.append((self._step_index, float(obs.rho.max()), self._survives(plan),
                                   plan.actions[0]))
                self._searched(plan, self.simulations - before)
                # a search that finds no surviving sequence is retried later, ever less
                # often (a grid that no sequence saves would otherwise pay for one a step)
                self._failures = 0 if self._survives(plan) else self._failures + 1
                self._retry_at = self._step_index + self.retry_growth ** self._failures
        self._step_index += 1
        self._about_to_play(plan)
        return self._advance(plan)

    def _about_to_play(self, plan: Rollout) -> None:
        """Called with the plan whose first action this step plays (a hook; nothing here)."""

    def _first_try(self, obs: BaseObservation) -> Rollout | None:
        """When the plan dies, a surviving plan to follow instead of searching (a hook:
        None here, so the search runs)."""
        return None

    def _searched(self, plan: Rollout, flows: int) -> None:
        """Called after each search with the plan it chose and its power flows (a hook)."""

    # ----- the plan, kept across steps while the real state is the predicted one ---------------
    def _plan_holds(self, rho: np.ndarray) -> bool:
        """Is the real state (loadings ``rho``) the one the plan predicted? (Copies are exact.)"""
        return self._expected is None or np.allclose(self._expected, rho, atol=1e-6)

    def _current_plan(self, rho: np.ndarray) -> Rollout:
        """The plan from the real state (loadings ``rho``), extended to the horizon: the one
        kept, or a new one when the real state is not the one it predicted."""
        if not self._plan_holds(rho):
            self.divergences += 1
            self._drop()
        if self._plan is None or not self._plan.actions:
            self._drop()
            self._plan = self._fresh_plan()
        self._extend(self._plan)
        return self._plan

    def _fresh_plan(self) -> Rollout:
        """A new plan from the real state (a hook: here, an empty one on a fresh copy)."""
        return Rollout(env=self._copy(None))

    def _extend(self, r: Rollout) -> None:
        """Play the continuation policy on ``r``'s copy until the horizon or its end."""
        while r.env is not None and not (r.over or r.ended) and len(r.actions) < self.horizon:
            self._step(r, self._continuation(r.env.current_obs))

    def _advance(self, plan: Rollout) -> BaseAction:
        """The plan's first action, taken off it; the state it predicts is checked next step."""
        action = plan.actions.pop(0)
        self._expected = plan.rhos.pop(0) if plan.rhos else None
        plan.fixed = max(0, plan.fixed - 1)
        return action

    def _drop(self) -> None:
        if self._plan is not None:
            self._plan.close()
        self._plan, self._expected = None, None

    # ----- the search -------------------------------------------------------------------------
    def _search(self, obs: BaseObservation, baseline: Rollout) -> Rollout:
        """The best sequence found from the real state (``baseline``: the plan that dies)."""
        self.searches += 1
        budget = max(self.max_rollouts >> self._failures, self.width)
        roots = self._expand(Rollout(), obs, None, budget, skip=baseline.actions[0])
        budget -= len(roots)
        done = [baseline, *roots]
        frontier = sorted(done, key=self._key, reverse=True)[: self.beam]
        while budget > 0 and frontier and not self._survives(max(done, key=self._key)):
            grown: list[Rollout] = []
            for parent in frontier:
                for b in self._branch_points(parent):
                    node = self._replay(parent.actions[:b]) if budget > 0 else None
                    if node is None:
                        continue
                    head = Rollout(parent.actions[:b], parent.rhos[:b])
                    kids = self._expand(head, node.current_obs, node, budget,
                                        skip=parent.actions[b])
                    budget -= len(kids)
                    grown += kids
                    if any(map(self._survives, kids)):
                        break
            done += grown
            frontier = sorted(grown, key=self._key, reverse=True)[: self.beam]
        winner = max(done, key=self._key)
        for r in done:
            if r is not winner:
                r.close()
        return winner

    def _key(self, r: Rollout) -> tuple[int, float, int]:
        return r.score(self.horizon)

    def _survives(self, r: Rollout) -> bool:
        return r.ended or (not r.over and len(r.rhos) >= self.horizon)

    @staticmethod
    def _branch_points(r: Rollout) -> list[int]:
        """Where to try another action in a failed rollout (the actions before are kept): right
        after the search's choices, and at and a few steps before the action that ended it."""
        dead = len(r.rhos)
        points = {r.fixed, *(dead - k for k in BRANCH_BEFORE_END)}
        return sorted(b for b in points if max(r.fixed, 1) <= b < len(r.actions))

    def _expand(self, head: Rollout, obs: BaseObservation, node: BaseEnv | None, budget: int,
                skip: BaseAction | None = None) -> list[Rollout]:
        """Roll out the best ``width`` candidates at ``obs``, the state after ``head``'s actions
        (``node``: a copy there, closed here; None: the real state)."""
        cands = [a for a in self._candidates(obs) if skip is None or a != skip]
        out = []
        for action in cands[: min(self.width, budget)]:
            r = Rollout(list(head.actions), list(head.rhos), self._copy(node),
                        fixed=len(head.actions) + 1)
            self.rollouts += 1
            self._step(r, action)
            self._extend(r)
            out.append(r)
            if self.enough is not None and sum(map(self._survives, out)) >= self.enough:
                break
        if node is not None:
            node.close()
        return out

    def _replay(self, actions: list[BaseAction]) -> BaseEnv | None:
        """A copy of the real env after ``actions`` (None if they end the game)."""
        env = self._copy(None)
        for a in actions:
            _, _, done, _ = env.step(a)
            self.simulations += 1
            if done:
                env.close()
                return None
        return env

    # ----- stepping copies ---------------------------------------------------------------------
    def _copy(self, env: BaseEnv | None) -> BaseEnv:
        """A copy of ``env``, or of the real env when None."""
        assert self._port is not None
        self.copies += 1
        return self._port.copy() if env is None else env.copy()

    def _step(self, r: Rollout, action: BaseAction) -> None:
        assert r.env is not None
        obs, _, done, info = r.env.step(action)
        self.simulations += 1
        r.actions.append(action)
        if done and not (obs.current_step >= obs.max_step and not info.get("exception")):
            r.over = True
            return
        r.rhos.append(np.array(obs.rho, dtype=float))
        r.ended = bool(done)

    # ----- candidates and the continuation policy ----------------------------------------------
    def _grounder_for(self) -> Grounder:
        if self._grounder is None:
            env = self._catalogue_env()
            self._grounder = Grounder(env.action_space, build_catalog(env), budget=16,
                                      screen=LineScreen(env, fallback=True))
            env.close()
        return self._grounder

    def _catalogue_env(self) -> BaseEnv:
        """An env of the grid to build the action catalogue from, once (the caller closes
        it): the catalogue and the line screen read only the grid, not its state."""
        return self._copy(None)

    def _continuation(self, obs: BaseObservation, expert: ExpertPlanner | None = None) -> BaseAction:
        """The expert's one-step rule at ``obs`` (a copy's), its power flows counted
        (``expert``: another expert's rule, else the continuation's)."""
        g = self._grounder_for()
        expert = expert or self._expert
        before = expert.simulations
        index = expert.act({"action_mask": g.flat_mask(obs)}, PlannerContext(obs, "flat", g))
        self.simulations += expert.simulations - before
        if index or not self.optimised or float(obs.rho.max()) <= self._expert.rho_danger:
            return g.flat_proposal(obs, index).action
        move, noop = self.optimised_move(obs, g.do_nothing())
        if move is None or noop is None:
            return g.do_nothing()
        self.simulations += 1
        check = predict(obs, move)
        return move if check.ok and check.max_rho < noop - self._expert.min_gain else g.do_nothing()

    def optimised_move(self, obs: BaseObservation, action: BaseAction
                   ) -> tuple[BaseAction | None, float | None]:
        """``action`` joined by optim's relieving move sized at the state ``action`` leads to
        (one simulate), and that state's predicted max ρ; (None, None) when it fails."""
        self.simulations += 1
        try:
            base, _, done, info = simulate_step(obs, action)
            summary = summarise(base, done, info)
            move = optimal_redispatch(obs, base) if summary.ok else None
        except Exception:  # noqa: BLE001 - a failed simulation or program offers nothing
            return None, None
        if move is None:
            return None, summary.max_rho if summary.ok else None
        return (action + move if action.can_affect_something() else move), summary.max_rho

    def _candidates(self, obs: BaseObservation) -> list[BaseAction]:
        """First actions worth rolling out at ``obs``: do nothing, then the rest by their
        one-step predicted max ρ (those predicted unsafe left out)."""
        g = self._grounder_for()
        scored, flows = first_moves(g, obs, self._splits(g, obs), self.combined)
        self.simulations += flows
        if self.optimised:
            splits = [c for _, c in scored if c.kind == "topology"][: self.combined]
            joined = (self.optimised_move(obs, a)[0] for a in [g.do_nothing(), *(s.action for s in splits)])
            scored += self._predicted(g, obs, [Candidate("optimised", -1, a) for a in joined if a is not None])
            scored.sort(key=lambda s: s[0].max_rho)
        return [g.do_nothing(), *(c.action for _, c in scored)]

    def _splits(self, g: Grounder, obs: BaseObservation) -> list[Candidate]:
        """The topology candidates at ``obs``: all, or the ranker's first ``rank_splits``."""
        index = g.hot_topologies(obs)
        if self.rank_splits is not None and len(index) > self.rank_splits:
            assert self._ranker is not None
            flat = [g.layout.topology(i) for i in index]
            rows = candidate_rows(obs, g.layout, g.catalog.topologies, flat, substation_hops(obs))
            index = [index[j] for j in self._ranker.order(rows)[: self.rank_splits]]
        return [g.topology_candidate(obs, i) for i in index]

    def _predicted(self, g: Grounder, obs: BaseObservation, cands: list[Candidate]
                   ) -> list[tuple[Prediction, Candidate]]:
        """(prediction, candidate) of the candidates predicted safe, least loaded first."""
        scored, flows = predicted_safe(g, obs, cands)
        self.simulations += flows
        return scored


def predicted_safe(g: Grounder, obs: BaseObservation, cands: list[Candidate]
                   ) -> tuple[list[tuple[Prediction, Candidate]], int]:
    """(prediction, candidate) of the candidates predicted safe, least loaded first, and the
    power flows the predictions cost."""
    preds, flows = g.predict_many(obs, cands)
    return sorted(((p, c) for p, c in zip(preds, cands, strict=True) if p.ok),
                  key=lambda s: s[0].max_rho), flows


def first_moves(g: Grounder, obs: BaseObservation, splits: list[Candidate] | None = None,
                combined: int = 3) -> tuple[list[tuple[Prediction, Candidate]], int]:
    """The search's first moves at ``obs`` predicted safe, least loaded first, with their
    predictions, and the power flows they cost: disconnections of the ``HOT_LINES`` most
    loaded lines, reconnections, ``splits`` (None: every topology candidate), reverts,
    redispatches, and the ``combined`` best splits each joined with the ``combined - 1`` best
    redispatches. Simulation only, no privilege: the teacher's candidates and a deployed
    student's."""
    lines = list(islice(g.candidates(obs, "disconnect_line"), HOT_LINES))
    splits = list(g.candidates(obs, "topology")) if splits is None else splits
    cands = [*lines, *g.candidates(obs, "reconnect_line"), *splits,
             *g.candidates(obs, "revert_topology"), *g.candidates(obs, "redispatch")]
    scored, flows = predicted_safe(g, obs, cands)
    best_splits = [c for _, c in scored if c.kind == "topology"][:combined]
    moves = [c for _, c in scored if c.kind == "redispatch"][: max(combined - 1, 0)]
    mixed, more = predicted_safe(g, obs, [Candidate("combined", -1, s.action + m.action)
                                          for s in best_splits for m in moves])
    return sorted(scored + mixed, key=lambda s: s[0].max_rho), flows + more
