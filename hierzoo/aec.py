"""The two-level grid-operation environment: planners propose, a shield disposes.

One AEC cycle is one Grid2Op step: every planner acts in turn, then the shield, then the
grid steps on the executed action. The shield is deterministic: its action mask allows
exactly the decision of the configured :class:`~hierzoo.shields.Shield`, so any masked
policy (even ``action_space.sample(mask)``) executes the shield faithfully.

The environment is **not parallelizable**: the shield observes the planners' proposal in
the middle of the cycle, which PettingZoo's ``aec_to_parallel`` does not allow for. For
trainers of the parallel API, :func:`hierzoo.parallel_env` exposes the planners alone, the
shield running inside its step (:mod:`hierzoo.parallel`).

| | |
|---|---|
| agents | ``planner_0`` … ``planner_{n-1}``, then ``shield_0`` |
| planner action | ``Discrete(A)``: an intent (``mode="hierarchical"``, A = 6 on every grid) or a concrete action (``mode="flat"``: do nothing, each line off/on, catalogued splits) |
| planner observation | ``{"observation": Box(A, ROW_DIM), "action_mask": Box(A,) int8}``: one row of size-agnostic features per action (:mod:`hierzoo.actions.features`) |
| shield action | ``Discrete(3)``: 0 accept, 1 veto (execute do-nothing), 2 replace (execute the shield's correction) |
| shield observation | ``{"observation": Box(SHIELD_DIM,), "action_mask": Box(3,) int8}``: grid context, the proposal's kind and predicted loadings; the mask holds the shield's verdict |
| rewards | every agent gets the Grid2Op reward of the step (:class:`hierzoo.grid.rewards.MarginReward` unless ``reward_class`` says otherwise; a cooperative team: the shield's reward is informational); with ``planner_rewards="zone"`` each planner gets its zone's margin instead (:func:`hierzoo.grid.rewards.zone_margin`: the same sum over the lines touching its zone, 0 at a game over) |
| termination | game over terminates every agent; ``max_steps`` (or the chronic's end) truncates |
| info (every agent) | numeric, fixed keys :data:`INFO_KEYS` |

With several planners the grid is split into zones (:mod:`hierzoo.grid.zones`), one per
planner: ``zones="auto"`` (the default) cuts the graph into ``planners`` connected zones,
``zones="areas"`` takes the grid's own areas from its rules (``RulesByArea`` on
``l2rpn_idf_2023``: a planner each), and a path reads a JSON partition (substation → zone).
Each planner sees and acts on the lines touching its zone, its substations and its units
(``raw_env.zones`` maps substations to planners) and grounds its intents with ⌈budget / N⌉
simulations; with ``zones="shared"`` every planner sees the whole grid and has the whole
budget. The proposals are merged by :func:`hierzoo.cycle.combine`: in planner order, each
is added unless it touches what an earlier one acts on, or the grid's rules object refuses
the merge with it (per area where the grid has areas). Three options coordinate the
zones: ``judge_merge`` predicts the merge as a whole and sends the best subset when it is
worse than a part; ``idle_zones`` lets a zone with no danger of its own propose nothing
(the zones that act share the step's budget); ``sequential`` grounds each planner's intent
beside what the earlier planners proposed, predicted together (the AEC order).

Predictions (of the grounding, the shields and the expert) are made on one solved base
state per step unless ``batched=False`` (:mod:`hierzoo.predict.screening`): line-switch
candidates in one contingency analysis, bus splits by one AC solve each; they reproduce
``obs.simulate``'s verdicts and hand anything they cannot vouch for back to ``simulate``,
so the option changes costs, not decisions.

What happens between the planners' choices and ``env.step`` (grounding, merging, the
shield's verdict, the executed action) is :class:`hierzoo.cycle.DecisionCycle`'s job, the
same object grid2op's Runner path uses. A shield that raises or breaks its contract fails
safe (do nothing, ``shield_failures`` counted in the infos, one warning), or raises with
``strict=True``; ``shield_deadline`` (seconds, off by default) counts a slow verdict as a
failure too.

Shields that simulate need the live Grid2Op observation: :attr:`raw_env.grid_observation`
(and :attr:`raw_env.grid_env`) give it to them and to anyone else, by design.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from grid2op.Environment import Environment
from grid2op.Observation import BaseObservation
from pettingzoo import AECEnv
from pettingzoo.utils import AgentSelector, wrappers
from pettingzoo.utils.env_logger import EnvLogger

from hierzoo.actions import features as F
from hierzoo.actions.intents import Grounder, Proposal, kind_of
from hierzoo.cycle import SHIELD_ACTIONS, Decision, DecisionCycle
from hierzoo.env_options import check_env_options
from hierzoo.grid.failures import FAILURE_MODES, classify
from hierzoo.grid.grids import make_grid_env
from hierzoo.grid.reset_options import check_reset_options, check_seed, reset_grid
from hierzoo.grid.rewards import zone_margin
from hierzoo.planner import PlannerContext
from hierzoo.shields import NOT_PREDICTED, Shield, Verdict

SHIELD_DIM = F.GLOBAL_DIM + len(F.KINDS) + 4
INFO_KEYS: tuple[str, ...] = (
    "step", "max_rho", "proposal_rho", "executed_rho", "vetoed", "replaced", "simulations",
    "kind", "executed_kind", "illegal", "game_over", "failure_code", "shield_failures",
    "n1_violations", "merge_skipped",
)
#: Predicted loadings in observations are clipped here (a failed simulation is inf).
RHO_CLIP = 5.0


class MaskedActionError(ValueError):
    """A planner or the shield chose an action its mask forbids."""


class raw_env(AECEnv):  # noqa: N801 - PettingZoo's naming convention
    """Hierarchical (or flat) shielded control of one Grid2Op grid. See the module doc."""

    metadata = {"name": "hierzoo_v0", "render_modes": ["human", "ansi"], "is_parallelizable": False}

    def __init__(
        self,
        grid: str = "l2rpn_case14_sandbox",
        planners: int = 1,
        shield: str | Shield | None = "simulate",
        mode: str = "hierarchical",
        max_steps: int | None = 200,
        budget: int = 16,
        topologies_per_sub: int = 8,
        seed: int | None = None,
        on_masked: str = "raise",
        locked_outages: bool = False,
        batched: bool = True,
        zones: str | Path = "auto",
        judge_merge: bool = False,
        idle_zones: bool = False,
        sequential: bool = False,
        planner_rewards: str = "team",
        shield_options: dict[str, Any] | None = None,
        strict: bool = False,
        shield_deadline: float | None = None,
        render_mode: str | None = None,
        grid_env: Environment | None = None,
        **grid_options: Any,
    ):
        """``grid_env``: a Grid2Op env of ``grid`` (from :func:`hierzoo.make_grid_env`) to
        drive instead of building one, for callers that play many controllers on one grid
        (evaluation workers: a build costs a second, a reset fixes every episode); it stays
        the caller's to close, and ``seed``, ``locked_outages`` and ``grid_options`` are
        then its builder's."""
        check_env_options(locals())  # EnvOptionError before any grid is built
        super().__init__()
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {max_steps}")
        if on_masked not in ("raise", "noop"):
            raise ValueError(f"on_masked must be 'raise' or 'noop', got {on_masked!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}")
        self.grid = grid
        self.mode = mode
        self.max_steps = max_steps
        self.on_masked = on_masked
        self.render_mode = render_mode
        self.planner_rewards = planner_rewards
        if grid_env is not None:  # its dataset's folder is named after the grid
            name = Path(grid_env.get_path_env()).name
            if name != grid or seed is not None or locked_outages or grid_options:
                raise ValueError(f"grid_env is an env of {name!r}, built with its own options: "
                                 f"give grid={name!r} and no seed, locked_outages or grid "
                                 "options beside it")
        self._owns_grid_env = grid_env is None
        self._grid_env: Environment = grid_env or make_grid_env(
            grid, seed=seed, locked_outages=locked_outages, **grid_options
        )
        try:
            self.cycle = DecisionCycle(
                self._grid_env, mode=mode, shield=shield, planners=planners, zones=zones,
                judge_merge=judge_merge, idle_zones=idle_zones, sequential=sequential,
                budget=budget, topologies_per_sub=topologies_per_sub, batched=batched,
                shield_options=shield_options, strict=strict, deadline=shield_deadline,
            )
        except BaseException:  # e.g. a shield option its constructor refuses: no env leaks
            if self._owns_grid_env:
                self._grid_env.close()
            raise
        self.possible_agents = [*self.cycle.planners, "shield_0"]
        self.planners = self.cycle.planners
        planner_obs = gym.spaces.Dict({
            "observation": gym.spaces.Box(-np.inf, np.inf, (self.cycle.n_actions, F.ROW_DIM),
                                          np.float32),
            "action_mask": gym.spaces.Box(0, 1, (self.cycle.n_actions,), np.int8),
        })
        shield_obs = gym.spaces.Dict({
            "observation": gym.spaces.Box(-np.inf, np.inf, (SHIELD_DIM,), np.float32),
            "action_mask": gym.spaces.Box(0, 1, (len(SHIELD_ACTIONS),), np.int8),
        })
        self.observation_spaces = {a: planner_obs for a in self.planners}
        self.observation_spaces["shield_0"] = shield_obs
        self.action_spaces = {a: gym.spaces.Discrete(self.cycle.n_actions) for a in self.planners}
        self.action_spaces["shield_0"] = gym.spaces.Discrete(len(SHIELD_ACTIONS))
        self._obs: BaseObservation | None = None
        self.agents: list[str] = []

    # ----- PettingZoo API -------------------------------------------------------------------
    def observation_space(self, agent: str) -> gym.spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """Start an episode. ``options`` go to Grid2Op's reset ("time serie id", "init ts",
        "max step", "init state"), except ``"outage_lines"``: lines forced out from the first
        step and locked for the episode (needs ``locked_outages=True``). The seed and options
        are checked first (:mod:`hierzoo.grid.reset_options`): a bad one is a one-line
        ``ResetOptionError`` naming it and its valid range."""
        options = check_reset_options(self._grid_env, options)  # ResetOptionError if bad
        if seed is not None:
            self._grid_env.seed(check_seed(seed))  # ResetOptionError if bad
        outage = options.pop("outage_lines", None)
        known = type(self._grid_env).KEYS_RESET_OPTIONS
        unknown = sorted(k for k in options if k not in known)
        if unknown:
            warnings.warn(f"reset options {unknown} ignored: Grid2Op knows {sorted(known)} and "
                          "hierzoo adds 'outage_lines'", stacklevel=2)
            options = {k: v for k, v in options.items() if k in known}
        if outage is not None:
            from hierzoo.grid.outages import reset_with_outage

            self._obs = reset_with_outage(self._grid_env, list(outage), options)
        else:
            self._obs = reset_grid(self._grid_env, options)  # ResetOptionError if it fails
        self.agents = list(self.possible_agents)
        self._selector = AgentSelector(self.agents)
        self.agent_selection = self._selector.reset()
        self.rewards = dict.fromkeys(self.agents, 0.0)
        self._cumulative_rewards = dict.fromkeys(self.agents, 0.0)
        self.terminations = dict.fromkeys(self.agents, False)
        self.truncations = dict.fromkeys(self.agents, False)
        self.steps = 0
        self.last_verdict: Verdict | None = None
        self.last_grid_info: dict[str, Any] = {}
        self.failure_mode = ""
        self._intents: dict[str, int] = {}
        self._decision: Decision | None = None
        self._views: dict[str, dict[str, np.ndarray]] = {}  # this phase's, built on demand
        info = dict.fromkeys(INFO_KEYS, 0.0)
        info.update(max_rho=float(self._obs.rho.max()), proposal_rho=NOT_PREDICTED,
                    executed_rho=NOT_PREDICTED, failure_code=-1.0, n1_violations=-1.0)
        self.infos = {a: dict(info) for a in self.agents}

    def observe(self, agent: str) -> dict[str, np.ndarray]:
        if agent not in self._views:
            self._views[agent] = (self._shield_view() if agent == "shield_0"
                                  else self.cycle.view(agent, self._obs))
        return {k: v.copy() for k, v in self._views[agent].items()}

    def step(self, action: int | None) -> None:
        if not self.agents:
            raise RuntimeError("the episode is over (game over or step cap): call reset() first")
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            return
        action = self._checked(agent, action)
        self._cumulative_rewards[agent] = 0.0
        self._clear_rewards()
        if agent == "shield_0":
            self._grid_step(action)
        else:
            self._intents[agent] = action
            if len(self._intents) == len(self.planners):
                self._propose()
        self.agent_selection = self._selector.next()

    def render(self) -> str | None:
        if self.render_mode is None or self._obs is None:
            return None
        v = self.last_verdict
        text = f"step {self.steps:4d}  max rho {self._obs.rho.max():.3f}"
        if v is not None:
            verdict = "replaced" if v.replaced else "vetoed" if v.vetoed else "accepted"
            text += (f"  executed {kind_of(v.action):15s} {verdict:8s}"
                     f" predicted {v.proposal_rho:.3f} -> {v.executed_rho:.3f}")
        if self.render_mode == "human":
            print(text)
            return None
        return text

    def close(self) -> None:
        if self._owns_grid_env:
            self._grid_env.close()

    # ----- accessors for shields, evaluation and tools --------------------------------------
    @property
    def grid_env(self) -> Environment:
        """The underlying Grid2Op environment (LightSimBackend)."""
        return self._grid_env

    @property
    def grid_observation(self) -> BaseObservation:
        """The live Grid2Op observation of the current step (what shields simulate from)."""
        if self._obs is None:
            raise RuntimeError("no observation yet: call reset() first")
        return self._obs

    @property
    def grounder(self) -> Grounder:
        """The grid's grounding executor (the whole grid; shields are bound to it)."""
        return self.cycle.grounder

    @property
    def grounders(self) -> dict[str, Grounder]:
        """Each planner's grounding executor (its zone's)."""
        return self.cycle.grounders

    @property
    def shield(self) -> Shield:
        return self.cycle.shield

    @property
    def zones(self) -> np.ndarray:
        """The planner index of every substation."""
        return self.cycle.zones

    @property
    def decision(self) -> Decision | None:
        """This cycle's decision (proposal, verdict, executed action), once every planner
        has acted and before the grid steps."""
        return self._decision

    @property
    def proposal(self) -> Proposal | None:
        """The merged proposal of this cycle, once every planner has acted."""
        return self._decision.proposal if self._decision else None

    @property
    def shield_verdict(self) -> Verdict | None:
        """The shield's verdict on this cycle's proposal (before the grid steps)."""
        return self._decision.verdict if self._decision else None

    def planner_context(self, agent: str) -> PlannerContext:
        """What ``agent`` may read beside its observation (for scripted planners)."""
        return self.cycle.context(agent, self.grid_observation)

    # ----- internals -------------------------------------------------------------------------
    def _checked(self, agent: str, action: Any) -> int:
        space = self.action_spaces[agent]
        try:
            value = int(action)
        except (TypeError, ValueError, OverflowError):  # OverflowError: inf
            raise ValueError(f"{agent}: action {action!r} is not an integer in [0, {space.n})") from None
        if value != action or not 0 <= value < space.n:
            raise ValueError(f"{agent}: action {action!r} is outside Discrete({space.n})")
        if agent == "shield_0":
            if agent not in self._views:
                self._views[agent] = self._shield_view()
            mask = self._views[agent]["action_mask"]
        elif value == 0:  # a planner's 0 is do nothing, legal at every step
            return 0
        elif agent in self._views:
            mask = self._views[agent]["action_mask"]
        else:  # the mask alone: feature rows are built only for those who observe
            mask = self.cycle.mask(agent, self._obs)
        if not mask[value]:
            if self.on_masked == "raise" or agent == "shield_0":
                names = SHIELD_ACTIONS if agent == "shield_0" else None
                label = names[value] if names else value
                raise MaskedActionError(
                    f"{agent}: action {label} is masked out now (legal: {np.flatnonzero(mask).tolist()});"
                    " sample from observation['action_mask'] or build the env with on_masked='noop'"
                )
            value = 0
        return value

    def _shield_view(self) -> dict[str, np.ndarray]:
        out = np.zeros(SHIELD_DIM, dtype=np.float32)
        out[: F.GLOBAL_DIM] = self.grounder.context(self._obs).globals
        mask = np.array([1, 0, 0], dtype=np.int8)
        if self._decision is not None:
            v = self._decision.verdict
            out[F.GLOBAL_DIM + F.KIND_INDEX[self._decision.proposal.kind]] = 1.0
            out[-4:] = (min(v.proposal_rho, RHO_CLIP), min(v.executed_rho, RHO_CLIP),
                        v.vetoed, v.replaced)
            mask[:] = 0
            mask[self._decision.code] = 1
        return {"observation": out, "action_mask": mask}

    def _propose(self) -> None:
        self._decision = self.cycle.decide(self._obs, self._intents)
        self._views.pop("shield_0", None)  # the shield's view now shows the verdict

    def _grid_step(self, code: int) -> None:
        decision = self._decision
        assert decision is not None and code == decision.code  # the mask allows nothing else
        proposal, verdict = decision.proposal, decision.verdict
        executed = self.cycle.executable(decision)
        obs, reward, done, info = self._grid_env.step(executed)
        self._obs = obs
        self.steps += 1
        self.last_verdict = verdict
        self.last_grid_info = info
        reached_end = obs.current_step >= obs.max_step
        game_over = bool(done) and not (reached_end and not info.get("exception"))
        capped = self.max_steps is not None and self.steps >= self.max_steps
        if game_over or done or capped:
            self.failure_mode = classify(game_over, info)
        step_info = {
            "step": float(self.steps),
            "max_rho": float(obs.rho.max()) if not game_over else float("inf"),
            "proposal_rho": float(verdict.proposal_rho),
            "executed_rho": float(verdict.executed_rho),
            "vetoed": float(code != 0),
            "replaced": float(code == 2),
            "simulations": float(proposal.simulations + verdict.simulations),
            "kind": float(F.KIND_INDEX[proposal.kind]),
            "executed_kind": float(F.KIND_INDEX[proposal.kind if code == 0 else kind_of(executed)]),
            "illegal": float(bool(info.get("is_illegal") or info.get("is_ambiguous"))),
            "game_over": float(game_over),
            "failure_code": float(FAILURE_MODES.index(self.failure_mode)) if self.failure_mode else -1.0,
            "shield_failures": float(bool(decision.failure)),
            "n1_violations": float(verdict.contingencies_violated),
            "merge_skipped": float(proposal.skipped),
        }
        zonal = self.planner_rewards == "zone"
        for a in self.agents:
            self.rewards[a] = float(reward) if not zonal or a == "shield_0" else zone_margin(
                obs, self.cycle.grounders[a].zone_lines, game_over)
            self.infos[a] = dict(step_info)
            self.terminations[a] = game_over
            self.truncations[a] = not game_over and (done or capped)
        self._accumulate_rewards()
        self._intents = {}
        self._decision = None
        self._views = {}
        if self.render_mode == "human":
            self.render()


class _OrderEnforcing(wrappers.OrderEnforcingWrapper):
    """PettingZoo's order enforcing, but stepping a finished episode is an error, not a log."""

    def last(self, observe: bool = True) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """``AECEnv.last`` of the wrapped env: the same tuple, without a dozen attribute
        lookups through the wrapper on every call of the agent loop."""
        if not self._has_reset:
            EnvLogger.error_observe_before_reset()
        return self.env.last(observe)

    def step(self, action: Any) -> None:
        if self._has_reset and not self.agents:
            raise RuntimeError("the episode is over (game over or step cap): call reset() first")
        super().step(action)


def env(**kwargs: Any) -> AECEnv:
    """The wrapped environment (order enforcing); see :class:`raw_env` for the options."""
    return _OrderEnforcing(raw_env(**kwargs))
