"""The foresight search without the privilege: sequences searched on forecast envs.

:class:`~hierzoo.agents.foresight.ForesightPlanner` searches copies of the *real* future, a
privilege no deployed planner has. This planner runs the same plan-and-search on what a
deployed planner may use: its observation and grid2op's forecasts. Each copy is a forecast
env (``obs.get_env_from_external_forecasts``) that starts from the observed state (line
status, topology, overflow timers, cooldowns, dispatch) and plays, by default, the
observation's own injections again as its first step ahead, then the observation's
forecast of the next step, held for the rest of the horizon (the bundled grids forecast
one step ahead; ``first_step`` and :func:`held_forecast` say why the first step is the
observation's). Searching it measures how much of the teacher's gain
survives without the real future, and it is the search a student may learn to prune.

What changes against the teacher:

- **the default move plays unless a searched sequence is followed.** The default move is
  the expert's, decided once on the real observation (:meth:`ForecastForesight.consult`
  takes any other: the shipped guided planner's, :mod:`hierzoo.agents.guided`). Every step
  the plan, that move then the expert's continuation on a forecast env from the real state,
  looks ``horizon`` steps ahead; while it survives, the default move is played. When it
  dies, the search runs, and a sequence it finds that survives the horizon is followed
  while its loadings stay within ``tolerance`` of the real ones (a larger gap drops it: a
  divergence). A forecast held flat is often pessimistic (loads fall as often as they
  rise), so a warning alone never replaces the default move: only a searched way out does.
  Playing the plan's own moves instead (decided at predicted states) lost episodes the
  expert survives (docs/FORESIGHT.md);
- predictions at a forecast node go through ``simulate`` at ``time_step=0`` (the node's
  own injections; :func:`hierzoo.predict.simulation.simulate_step`);
- the chosen action is offered as the grounding of its kind of intent
  (:meth:`~hierzoo.agents.planners.PlannerContext.offer`), so it plays in the hierarchical
  layout and any shield judges it; an intent the mask forbids is not played.

:class:`ExactForecastForesight` feeds the same search the chronic's real coming injections
(a teacher: :mod:`hierzoo.agents.privileged`). It measures what the search would buy with a
perfect forecast, and so how much of the gap to the teacher is the forecast's; its options
play only the next real row, or only the real loads or production, to split that gap.

Every power flow is counted in :attr:`simulations`, as the teacher counts them; building a
forecast env or copying one is counted in :attr:`copies`. :attr:`flows_by_part` says what
they paid for (``eval/flow_split.py`` prints it per run): the default moves, the fallback
moves' plans that were followed, the searches (whose sequence was followed or not), the rest
being the look-ahead's checks.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv
from grid2op.Exceptions import Grid2OpException
from grid2op.Observation import BaseObservation

from hierzoo.actions.intents import INTENTS, Proposal, kind_of
from hierzoo.agents.foresight import ForesightPlanner, Rollout
from hierzoo.agents.planners import PlannerContext, checked_flags
from hierzoo.agents.privileged import FuturePort
from hierzoo.predict.simulation import Prediction, predict

#: What :attr:`ForecastForesight.flows_by_part` splits the power flows into.
FLOW_PARTS = ("default", "check", "fallback", "search_followed", "search_unfollowed")


class ForecastUnavailable(RuntimeError):
    """A forecast env could not be built at this step (its first power flow diverged)."""


#: What a forecast env's first step ahead plays (:func:`held_forecast`).
FIRST_STEPS = ("now", "forecast")

#: A forecast env holds this many horizons of rows: a plan kept for several real steps is
#: extended a step per step on the env it was built on.
PLAN_ROWS = 4


def checked_first_step(first_step: str) -> str:
    """``first_step`` if it is one of :data:`FIRST_STEPS` (else a one-line error)."""
    if first_step not in FIRST_STEPS:
        raise ValueError(f"first_step={first_step!r}: one of {', '.join(FIRST_STEPS)}")
    return first_step


def held_forecast(obs: BaseObservation, first_step: str = "now") -> tuple[np.ndarray, ...]:
    """The rows a forecast env plays when no better forecast is given: load p, load q,
    production p and voltage. ``get_forecast_arrays`` starts with the observation's own
    injections, then the t+1 forecast; ``first_step="now"`` keeps both, so the first step
    ahead replays the observation's injections (a persistence step) and the t+1 forecast is
    held from the second (what every forecast search measured here played: 55 of 100 on
    stress_val against 53 with ``"forecast"``, which plays the t+1 forecast from the first
    step; docs/FORESIGHT.md)."""
    rows = obs.get_forecast_arrays()[:4]
    drop_now = checked_first_step(first_step) == "forecast"
    return tuple(a[1:] if drop_now and len(a) > 1 else a for a in rows)


def forecast_env(obs: BaseObservation, steps: int,
                 injections: tuple[np.ndarray, ...] | None = None) -> BaseEnv:
    """A grid2op env at ``obs``'s state that plays ``steps`` steps of a forecast (the caller
    closes it): ``injections`` (load p, load q, production p, voltage rows from the next
    step on), else :func:`held_forecast`'s rows; the last row is held to ``steps``."""
    if injections is None:
        injections = held_forecast(obs)

    def rows(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a)[:steps]
        return np.concatenate([a, np.repeat(a[-1:], steps - len(a), axis=0)])

    env = obs.get_env_from_external_forecasts(*(rows(a) for a in injections))
    env.reset()
    return env


class ForecastForesight(ForesightPlanner):
    """The teacher's plan-and-search, played on forecast envs built from the observation."""

    name = "foresight_forecast"
    mode = "hierarchical"
    privileged = False

    def __init__(self, tolerance: float = 0.03, horizon: int = 4,
                 look_above: float | None = None, skip_below: float | None = None,
                 flows_per_step: float | None = None, flows_at_start: float = 0.0,
                 reuse_within: float | None = None, escalate_above: float | None = None,
                 escalate_top: int | None = None, escalate_per_step: float | None = None,
                 escalate_at_start: float = 0.0, first_step: str = "now", **options):
        """``tolerance``: the largest gap between a line's real and followed loading at which
        a searched sequence is kept. ``horizon``: 4 steps (a forecast held flat for 12 warns
        of deaths that do not come, and costs 3x; docs/FORESIGHT.md). ``look_above``: below
        this max ρ the default move is played with no look-ahead (None: look ahead every
        step).
        ``skip_below``: no look-ahead when the default move's one-step prediction (one power
        flow) is below this max ρ: on a forecast held flat, a move that leaves no line
        overloaded is followed by no game over the look-ahead could see.
        ``flows_per_step``, ``flows_at_start``: a budget. The look-ahead runs only while the
        power flows this planner has spent in the episode stay below ``flows_at_start +
        flows_per_step`` × steps played (None: no budget); a searched sequence being followed
        is followed to its end.
        ``reuse_within``: a plan whose next action is this step's default move, and whose
        loadings the real ones still match within this gap, is kept and extended by one step
        instead of rebuilt from the new observation (a step of look-ahead a step, not
        ``horizon``; its forecast env is then up to ``(PLAN_ROWS - 1) × horizon`` steps old;
        None: rebuilt every step).
        ``escalate_above``: with ``rank_top``, the default move's ranked expert simulates its
        whole list when neither do nothing nor the ranker's first are predicted below this
        max ρ (:class:`~hierzoo.agents.expert.ExpertPlanner`; the continuation's never does:
        everywhere, it cost 13.4 flows a step on stress_wide; None: never), and
        ``escalate_top`` how many of the ranker's first it then simulates (None: all).
        ``escalate_per_step``, ``escalate_at_start``: a budget of the escalations alone. The
        default move escalates only while the flows its escalations added in the episode stay
        below ``escalate_at_start + escalate_per_step`` × steps played (None: no budget), so
        one long crisis cannot spend a whole episode's flows on its wider lists.
        ``first_step``: what the forecast envs' first step ahead plays, ``"now"`` (the
        observation's injections, then the t+1 forecast held) or ``"forecast"`` (the t+1
        forecast from the first step; :func:`held_forecast`).
        ``options``: those of :class:`~hierzoo.agents.foresight.ForesightPlanner` (width,
        beam, ...)."""
        super().__init__(horizon=horizon, **options)
        self.first_step = checked_first_step(first_step)
        if not tolerance >= 0:
            raise ValueError("tolerance must be >= 0")
        self.tolerance, self.look_above = tolerance, look_above
        self.skip_below = skip_below
        if flows_per_step is not None and not (flows_per_step >= 0 and flows_at_start >= 0):
            raise ValueError("flows_per_step and flows_at_start must be >= 0")
        self.flows_per_step, self.flows_at_start = flows_per_step, flows_at_start
        if reuse_within is not None and not reuse_within >= 0:
            raise ValueError("reuse_within must be >= 0 or None")
        self.reuse_within = reuse_within
        self._default_expert = self._expert
        if escalate_above is not None:
            if self._expert.ranker is None:
                raise ValueError("escalate_above widens a ranked default move: set rank_top too")
            self._default_expert = copy.copy(self._expert)  # the same ranker, its own counts
            self._default_expert.escalate_above = escalate_above
            self._default_expert.escalate_top = escalate_top
        elif escalate_per_step is not None:
            raise ValueError("escalate_per_step budgets escalations: set escalate_above too")
        if escalate_per_step is not None and not (escalate_per_step >= 0 and escalate_at_start >= 0):
            raise ValueError("escalate_per_step and escalate_at_start must be >= 0")
        self._escalate_above = escalate_above
        self.escalate_per_step, self.escalate_at_start = escalate_per_step, escalate_at_start
        self._escalated_before = 0
        self._root_step = 0
        """The step the last forecast env was built at (a kept plan plays on it)."""
        self._spent_before = 0
        self._obs: BaseObservation | None = None
        self._root: BaseEnv | None = None
        self._following = False
        """Is this step's action a searched sequence's (else the default move)?"""
        self._doomed = False
        self._decide: Callable[[BaseObservation], BaseAction] = self.expert_move
        self._decided: BaseAction | None = None
        self._fallback: Callable[[BaseObservation], BaseAction | None] | None = None
        self._parts = dict.fromkeys(FLOW_PARTS, 0)
        self.forecast_failures = 0
        """Steps whose forecast env could not be built: the default move played, unchecked
        (counted over the planner's life, as :attr:`searches` is)."""
        self._known: tuple[BaseObservation, BaseAction, Prediction | None] | None = None
        """The last expert move's observation, the move and its one-step prediction
        (``skip_below`` reads it instead of predicting the move again)."""

    def bind_future(self, port) -> None:  # pragma: no cover - never privileged
        raise RuntimeError("foresight_forecast plays on forecasts, never the real future")

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._close_root()
        self._following = False
        self._spent_before = self.simulations
        self._escalated_before = self._default_expert.escalation_flows

    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        assert context is not None, "foresight_forecast reads the live observation"
        action = self.consult(context.observation, self.expert_move)
        kind = kind_of(action)
        if kind == "do_nothing" or not observation["action_mask"][INTENTS.index(kind)]:
            return 0
        context.offer(kind, Proposal(action, kind))
        return INTENTS.index(kind)

    def consult(self, obs: BaseObservation, decide: Callable[[BaseObservation], BaseAction],
                fallback: Callable[[BaseObservation], BaseAction | None] | None = None
                ) -> BaseAction:
        """This step's action: the next one of a searched sequence being followed, else the
        default move ``decide(obs)`` (decided on the real observation, once). The look-ahead
        starts its plan with that move; when the plan dies within the horizon, the search
        runs, and a sequence it finds that survives is followed from this step on.
        ``fallback(obs)``, when given, is a second move (or None) tried first when the
        default's plan dies: its plan, that move then the continuation, is followed like a
        searched sequence when it survives the horizon, and no search runs. :attr:`following`
        says whether this step plays a followed sequence (else the default move)."""
        self._obs, self._decide, self._decided, self._fallback = obs, decide, None, fallback
        self._doomed = False
        self._close_root()
        if self._plan is not None and not self._following and not self._reusable(self._plan):
            self._drop()  # no searched sequence to follow: look ahead afresh from the real state
        if not self._following and self._calm(obs):
            self._step_index += 1
            return self._decision()  # calm: the default move, no look-ahead
        try:
            action = self._next_action(obs)
        except ForecastUnavailable:  # no look-ahead this step: the default move, as when calm
            self.forecast_failures += 1
            self._drop()
            self._following = False
            self._step_index += 1
            return self._decision()
        return action if self._following else self._decision()

    def _reusable(self, plan: Rollout) -> bool:
        """May ``plan`` be kept (``reuse_within``): it plays this step's default move next, and
        its forecast env has rows left for it to be extended?"""
        return (self.reuse_within is not None and bool(plan.actions) and not plan.over
                and self._step_index - self._root_step < (PLAN_ROWS - 1) * self.horizon
                and plan.actions[0] == self._decision())

    def _calm(self, obs: BaseObservation) -> bool:
        """Is no look-ahead needed: max ρ below ``look_above``, the budget spent, or the
        default move predicted below ``skip_below``?"""
        if self.look_above is not None and float(obs.rho.max(initial=0.0)) < self.look_above:
            return True
        if self.flows_per_step is not None and not self._within(
                self.simulations - self._spent_before, self.flows_at_start, self.flows_per_step):
            return True  # the budget is spent: the default move, unchecked
        if self.skip_below is None:
            return False
        decided = self._decision()
        known = self._known
        check = known[2] if known is not None and known[0] is obs and known[1] is decided else None
        if check is None:  # the expert's own prediction of its move is reused, else one flow
            self.simulations += 1
            check = predict(obs, decided)
        return check.ok and check.max_rho < self.skip_below

    def expert_move(self, obs: BaseObservation) -> BaseAction:
        """The expert's one-step move at ``obs`` (this planner's own default), its power
        flows counted in :attr:`simulations`."""
        if self.escalate_per_step is not None:  # escalate while the budget lasts
            allowed = self._within(self._default_expert.escalation_flows - self._escalated_before,
                                   self.escalate_at_start, self.escalate_per_step)
            self._default_expert.escalate_above = self._escalate_above if allowed else None
        move = self._continuation(obs, self._default_expert)
        self._known = (obs, move, self._default_expert.last_prediction)
        return move

    @property
    def flows_by_part(self) -> dict[str, int]:
        """:attr:`simulations` split by what they paid for (:data:`FLOW_PARTS`): the
        default moves (``decide``'s flows only when it counts them here, as the expert's
        move does), the followed plans of ``consult``'s fallback moves, the searches whose
        sequence was followed or not, and the checks (the look-ahead's plans, fallback
        plans that died and ``skip_below``'s predictions: the rest)."""
        parts = dict(self._parts)
        parts["check"] = self.simulations - sum(parts.values())
        return parts

    def _within(self, spent: int, at_start: float, per_step: float) -> bool:
        """Are ``spent`` flows this episode below a budget of ``at_start + per_step`` × steps?"""
        return spent < at_start + per_step * self._step_index

    @property
    def escalation_flows(self) -> int:
        """The power flows the default move's escalations added (part of ``default``)."""
        return self._default_expert.escalation_flows

    @property
    def doomed(self) -> bool:
        """Did this step's look-ahead find no plan that survives its horizon (the default
        move is then played with nothing seen to say it helps)?"""
        return self._doomed

    @property
    def following(self) -> bool:
        """Does this step play a searched sequence (else the default move)?"""
        return self._following

    def _decision(self) -> BaseAction:
        """The default move at the real observation, decided once a step."""
        if self._decided is None:
            assert self._obs is not None
            before = self.simulations
            self._decided = self._decide(self._obs)
            self._parts["default"] += self.simulations - before
        return self._decided

    def _first_try(self, obs: BaseObservation) -> Rollout | None:
        """The fallback move's plan when it survives the horizon (its flows counted as
        ``fallback``), else None (a plan that dies was a check, counted as one)."""
        move = None if self._fallback is None else self._fallback(obs)
        if move is None or move == self._decision():
            return None
        before = self.simulations
        plan = Rollout(env=self._copy(None), fixed=1)
        self._step(plan, move)
        self._extend(plan)
        if not self._survives(plan):
            plan.close()
            return None
        self._parts["fallback"] += self.simulations - before
        return plan

    def _searched(self, plan: Rollout, flows: int) -> None:
        followed = plan.fixed > 0 and self._survives(plan)  # what _about_to_play will find
        self._parts["search_followed" if followed else "search_unfollowed"] += flows

    def _fresh_plan(self) -> Rollout:
        """A plan that starts with the default move (the continuation extends it)."""
        plan = Rollout(env=self._copy(None))
        self._step(plan, self._decision())
        return plan

    def _about_to_play(self, plan: Rollout) -> None:
        # a searched sequence is followed while it is predicted to survive; otherwise the
        # plan only warns (the expert plays), as a forecast held flat is often pessimistic
        survives = self._survives(plan)
        self._following, self._doomed = plan.fixed > 0 and survives, not survives

    def _plan_holds(self, rho: np.ndarray) -> bool:
        """A forecast plan holds while every line's real loading is within ``tolerance`` of
        it (``reuse_within`` for a plan kept that was not being followed)."""
        gap = self.tolerance if self._following or self.reuse_within is None else self.reuse_within
        return self._expected is None or float(np.abs(self._expected - rho).max()) <= gap

    # ----- copies are forecast envs -------------------------------------------------------------
    def _copy(self, env: BaseEnv | None) -> BaseEnv:
        """A copy of ``env``, or of a forecast env at this step's observation when None."""
        self.copies += 1
        if env is not None:
            return env.copy()
        if self._root is None:
            assert self._obs is not None, "act() sets the observation before any copy"
            # rows for a kept plan to extend into, a step per real step
            steps = PLAN_ROWS * self.horizon
            try:
                self._root = forecast_env(self._obs, steps, self.coming_injections(steps))
            except Grid2OpException as exc:  # its initial power flow diverged
                raise ForecastUnavailable(str(exc)[:200]) from exc
            self._root_step = self._step_index
        return self._root.copy()

    def coming_injections(self, steps: int) -> tuple[np.ndarray, ...]:
        """The forecast the copies play from this step: up to ``steps`` rows of load p, load q,
        production p and voltage, the last row held (here the observation's own,
        :func:`held_forecast`). A hook: :class:`ExactForecastForesight`'s are the chronic's."""
        return held_forecast(self._obs, self.first_step)

    def _catalogue_env(self) -> BaseEnv:
        """A one-step env on the observation's own injections: this step's forecast env may
        not build (its first power flow may diverge), the observed state always does."""
        assert self._obs is not None
        self.copies += 1
        return forecast_env(self._obs, 1, tuple(a[:1] for a in held_forecast(self._obs)))

    def _close_root(self) -> None:
        if self._root is not None:
            self._root.close()
            self._root = None


class ExactForecastForesight(ForecastForesight):
    """The same search fed the chronic's real coming injections: a teacher (privileged), the
    bound of what a better forecast could buy the search above (docs/FORESIGHT.md)."""

    name = "foresight_exact_forecast"
    privileged = True

    def __init__(self, exact_rows: int | None = None, exact_loads: bool = True,
                 exact_production: bool = True, **options):
        """``exact_rows``: how many of the real coming rows are played, the last one then held
        (None: the whole horizon; 1: only the next step is known). ``exact_loads``,
        ``exact_production``: which injections are the real ones; the others are the
        search's own rows (:func:`held_forecast` as ``first_step`` says; voltages follow
        production). They split the gap between the forecast search and this one."""
        super().__init__(**options)
        checked_flags(exact_loads=exact_loads, exact_production=exact_production)
        if exact_rows is not None and exact_rows < 1:
            raise ValueError(f"exact_rows={exact_rows}: at least 1 (None: every row)")
        self.exact_rows = exact_rows
        self.exact_loads, self.exact_production = exact_loads, exact_production

    def bind_future(self, port: FuturePort) -> None:
        self._port = port

    def coming_injections(self, steps: int) -> tuple[np.ndarray, ...]:
        assert self._port is not None, "play it through the episode loop, which binds it"
        load_p, load_q, gen_p, gen_v = self._port.injections(self.exact_rows or steps)
        if not (self.exact_loads and self.exact_production):
            held = super().coming_injections(steps)
            if not self.exact_loads:
                load_p, load_q = held[0], held[1]
            if not self.exact_production:
                gen_p, gen_v = held[2], held[3]
        return load_p, load_q, gen_p, gen_v


class WatchfulForecastForesight(ForecastForesight):
    """``foresight_forecast`` that looks ahead only at max ρ 0.9 and above: the expert alone
    on a calm grid, where the look-ahead's 4 flows a step found nothing to do."""

    name = "foresight_forecast_watch"

    def __init__(self, look_above: float = 0.9, **options):
        super().__init__(look_above=look_above, **options)
