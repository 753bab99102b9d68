"""The two-level grid-operation environment: planners propose, a shield disposes.

One AEC cycle is one Grid2Op step: every planner acts in turn, then the shield, then the
grid steps on the executed action. The shield is deterministic: its action mask allows
exactly the decision of the configured :class:`~hierzoo.shields.Shield`, so any masked
policy (even ``action_space.sample(mask)``) executes the shield faithfully.

The environment is **not parallelizable**: the shield observes the planners' proposal in
the middle of the cycle, which PettingZoo's ``aec_to_parallel`` does not allow for.

| | |
|---|---|
| agents | ``planner_0`` … ``planner_{n-1}``, then ``shield_0`` |
| planner action | ``Discrete(A)``: an intent (``mode="hierarchical"``, A = 6 on every grid) or a concrete action (``mode="flat"``: do nothing, each line off/on, catalogued splits) |
| planner observation | ``{"observation": Box(A, ROW_DIM), "action_mask": Box(A,) int8}``: one row of size-agnostic features per action (:mod:`hierzoo.features`) |
| shield action | ``Discrete(3)``: 0 accept, 1 veto (execute do-nothing), 2 replace (execute the shield's correction) |
| shield observation | ``{"observation": Box(SHIELD_DIM,), "action_mask": Box(3,) int8}``: grid context, the proposal's kind and predicted loadings; the mask holds the shield's verdict |
| rewards | every agent gets the Grid2Op reward of the step (:class:`hierzoo.rewards.MarginReward` unless ``reward_class`` says otherwise; a cooperative team: the shield's reward is informational) |
| termination | game over terminates every agent; ``max_steps`` (or the chronic's end) truncates |
| info (every agent) | numeric, fixed keys :data:`INFO_KEYS` |

With several planners (``zones="auto"``, the default), the grid is split into connected
zones (:mod:`hierzoo.zones`), one per planner: each planner sees and acts on the lines
touching its zone, its substations and its generators (``raw_env.zones`` maps substations
to planners); with ``zones="shared"`` every planner sees the whole grid. Each grounds its
own intent and the proposals are merged by :func:`combine`: in planner order, each
planner's action is added unless it touches a line, substation or generator already acted
on, or would exceed the grid's limits on lines and substations changed per step.

Predictions (of the grounding, the shields and the expert) are made on one solved base
state per step unless ``batched=False`` (:mod:`hierzoo.screening`): line-switch
candidates in one contingency analysis, bus splits by one AC solve each; they reproduce
``obs.simulate``'s verdicts and hand anything they cannot vouch for back to ``simulate``,
so the option changes costs, not decisions.

Shields that simulate need the live Grid2Op observation: :attr:`raw_env.grid_observation`
(and :attr:`raw_env.grid_env`) give it to them and to anyone else, by design.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import Environment
from grid2op.Observation import BaseObservation
from pettingzoo import AECEnv
from pettingzoo.utils import AgentSelector, wrappers
from pettingzoo.utils.env_logger import EnvLogger

from hierzoo import features as F
from hierzoo.catalog import build_catalog
from hierzoo.env_options import check_env_options
from hierzoo.failures import FAILURE_MODES, classify
from hierzoo.grids import make_grid_env
from hierzoo.intents import INTENTS, Grounder, Proposal
from hierzoo.reset_options import check_reset_options, check_seed, reset_grid
from hierzoo.screening import LineScreen
from hierzoo.shields import NOT_PREDICTED, Shield, Verdict, make_shield
from hierzoo.zones import split_zones

MODES = ("hierarchical", "flat")
SHIELD_ACTIONS = ("accept", "veto", "replace")
SHIELD_DIM = F.GLOBAL_DIM + len(F.KINDS) + 4
INFO_KEYS: tuple[str, ...] = (
    "step", "max_rho", "proposal_rho", "executed_rho", "vetoed", "replaced", "simulations",
    "kind", "executed_kind", "illegal", "game_over", "failure_code",
)
#: Predicted loadings in observations are clipped here (a failed simulation is inf).
RHO_CLIP = 5.0


class MaskedActionError(ValueError):
    """A planner or the shield chose an action its mask forbids."""


def _kind_of(action: BaseAction) -> str:
    if not action.can_affect_something():
        return "do_nothing"
    if np.any(action.redispatch):
        return "redispatch"
    status = action.line_set_status
    if np.any(status < 0):
        return "disconnect_line"
    if np.any(status > 0):
        return "reconnect_line"
    return "topology"


def combine(proposals: list[Proposal], limits: tuple[int, int]) -> Proposal:
    """Merge planners' proposals in order, skipping conflicts and moves over the limits."""
    active = [p for p in proposals if p.action.can_affect_something()]
    sims = sum(p.simulations for p in proposals)
    if len(active) <= 1:
        chosen = active[0] if active else proposals[0]
        return Proposal(chosen.action, chosen.kind, chosen.target, chosen.prediction, sims)
    max_lines, max_subs = limits
    merged = active[0].action.copy()
    lines, subs = (x.copy() for x in merged.get_topological_impact())
    gens = merged.redispatch != 0
    for p in active[1:]:
        p_lines, p_subs = p.action.get_topological_impact()
        p_gens = p.action.redispatch != 0
        conflict = np.any(lines & p_lines) or np.any(subs & p_subs) or np.any(gens & p_gens)
        if conflict or (lines | p_lines).sum() > max_lines or (subs | p_subs).sum() > max_subs:
            continue
        merged += p.action
        lines, subs, gens = lines | p_lines, subs | p_subs, gens | p_gens
    return Proposal(merged, _kind_of(merged), -1, None, sims)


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
        zones: str = "auto",
        shield_options: dict[str, Any] | None = None,
        render_mode: str | None = None,
        **grid_options: Any,
    ):
        check_env_options(locals())  # EnvOptionError before any grid is built
        super().__init__()
        if not isinstance(planners, int) or planners < 1:
            raise ValueError(f"planners must be an integer >= 1, got {planners!r}")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}: use one of {', '.join(MODES)}")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {max_steps}")
        if zones not in ("auto", "shared"):
            raise ValueError(f"zones must be 'auto' or 'shared', got {zones!r}")
        if on_masked not in ("raise", "noop"):
            raise ValueError(f"on_masked must be 'raise' or 'noop', got {on_masked!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}")
        self.grid = grid
        self.mode = mode
        self.max_steps = max_steps
        self.on_masked = on_masked
        self.render_mode = render_mode
        self._grid_env: Environment = make_grid_env(
            grid, seed=seed, locked_outages=locked_outages, **grid_options
        )
        params = self._grid_env.parameters
        self._limits = (int(params.MAX_LINE_STATUS_CHANGED), int(params.MAX_SUB_CHANGED))
        self.grounder = Grounder(
            self._grid_env.action_space,
            build_catalog(self._grid_env, topologies_per_sub=topologies_per_sub),
            budget=budget,
            screen=LineScreen(self._grid_env, fallback=False) if batched else None,
        )
        self.possible_agents = [f"planner_{i}" for i in range(planners)] + ["shield_0"]
        self.planners = self.possible_agents[:-1]
        cls = type(self._grid_env)
        if planners > 1 and zones == "auto":
            self.zones = split_zones(cls.n_sub, cls.line_or_to_subid, cls.line_ex_to_subid,
                                     planners)
            self.grounders = {
                a: Grounder(self._grid_env.action_space, self.grounder.catalog, budget,
                            self.grounder.screen, zone=self.zones == i)
                for i, a in enumerate(self.planners)
            }
        else:
            self.zones = np.zeros(cls.n_sub, dtype=int)
            self.grounders = dict.fromkeys(self.planners, self.grounder)
        self.shield = make_shield(shield, **(shield_options or {}))
        self.shield.bind(self.grounder)

        n_act = len(INTENTS) if mode == "hierarchical" else self.grounder.n_flat
        planner_obs = gym.spaces.Dict({
            "observation": gym.spaces.Box(-np.inf, np.inf, (n_act, F.ROW_DIM), np.float32),
            "action_mask": gym.spaces.Box(0, 1, (n_act,), np.int8),
        })
        shield_obs = gym.spaces.Dict({
            "observation": gym.spaces.Box(-np.inf, np.inf, (SHIELD_DIM,), np.float32),
            "action_mask": gym.spaces.Box(0, 1, (len(SHIELD_ACTIONS),), np.int8),
        })
        self.observation_spaces = {a: planner_obs for a in self.planners}
        self.observation_spaces["shield_0"] = shield_obs
        self.action_spaces = {a: gym.spaces.Discrete(n_act) for a in self.planners}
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
        are checked first (:mod:`hierzoo.reset_options`): a bad one is a one-line
        ``ResetOptionError`` naming it and its valid range."""
        if seed is not None:
            self._grid_env.seed(check_seed(seed))  # ResetOptionError if bad
        options = check_reset_options(self._grid_env, options)  # ResetOptionError if bad
        outage = options.pop("outage_lines", None)
        known = type(self._grid_env).KEYS_RESET_OPTIONS
        unknown = sorted(k for k in options if k not in known)
        if unknown:
            warnings.warn(f"reset options {unknown} ignored: Grid2Op knows {sorted(known)} and "
                          "hierzoo adds 'outage_lines'", stacklevel=2)
            options = {k: v for k, v in options.items() if k in known}
        if outage is not None:
            from hierzoo.outages import reset_with_outage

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
        self._proposal: Proposal | None = None
        self._verdict: Verdict | None = None
        self._views: dict[str, dict[str, np.ndarray]] = {}  # this phase's, built on demand
        info = dict.fromkeys(INFO_KEYS, 0.0)
        info.update(max_rho=float(self._obs.rho.max()), proposal_rho=NOT_PREDICTED,
                    executed_rho=NOT_PREDICTED, failure_code=-1.0)
        self.infos = {a: dict(info) for a in self.agents}

    def observe(self, agent: str) -> dict[str, np.ndarray]:
        if agent not in self._views:
            self._views[agent] = (self._shield_view() if agent == "shield_0"
                                  else self._planner_observation(agent))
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
            text += (f"  executed {_kind_of(v.action):15s} {verdict:8s}"
                     f" predicted {v.proposal_rho:.3f} -> {v.executed_rho:.3f}")
        if self.render_mode == "human":
            print(text)
            return None
        return text

    def close(self) -> None:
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
    def proposal(self) -> Proposal | None:
        """The merged proposal of this cycle, once every planner has acted."""
        return self._proposal

    @property
    def shield_verdict(self) -> Verdict | None:
        """The shield's verdict on this cycle's proposal (before the grid steps)."""
        return self._verdict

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
            g = self.grounders[agent]
            mask = (g.intent_mask if self.mode == "hierarchical" else g.flat_mask)(self._obs)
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

    def _planner_observation(self, agent: str) -> dict[str, np.ndarray]:
        g, obs = self.grounders[agent], self._obs
        if self.mode == "hierarchical":
            return {"observation": g.intent_rows(obs), "action_mask": g.intent_mask(obs)}
        return {"observation": g.flat_rows(obs), "action_mask": g.flat_mask(obs)}

    def _shield_view(self) -> dict[str, np.ndarray]:
        out = np.zeros(SHIELD_DIM, dtype=np.float32)
        out[: F.GLOBAL_DIM] = self.grounder.context(self._obs).globals
        mask = np.array([1, 0, 0], dtype=np.int8)
        if self._proposal is not None and self._verdict is not None:
            v = self._verdict
            out[F.GLOBAL_DIM + F.KIND_INDEX[self._proposal.kind]] = 1.0
            out[-4:] = (min(v.proposal_rho, RHO_CLIP), min(v.executed_rho, RHO_CLIP),
                        v.vetoed, v.replaced)
            mask[:] = 0
            mask[self._decision(v)] = 1
        return {"observation": out, "action_mask": mask}

    @staticmethod
    def _decision(v: Verdict) -> int:
        return 2 if v.replaced else 1 if v.vetoed else 0

    def _propose(self) -> None:
        proposals = []
        for agent in self.planners:
            choice = self._intents[agent]
            g = self.grounders[agent]
            if self.mode == "hierarchical":
                proposals.append(g.ground(self._obs, INTENTS[choice]))
            else:
                proposals.append(g.flat_proposal(self._obs, choice))
        self._proposal = combine(proposals, self._limits)
        self._verdict = self.shield.check(self._obs, self._proposal)
        self._views.pop("shield_0", None)  # the shield's view now shows the verdict

    def _grid_step(self, decision: int) -> None:
        proposal, verdict = self._proposal, self._verdict
        assert proposal is not None and verdict is not None
        executed = proposal.action if decision == 0 else (
            verdict.action if decision == 2 or verdict.vetoed else self.grounder.do_nothing())
        # grid2op 1.12.6 marks an action "checked, not ambiguous" even when its check found
        # it ambiguous, so an action simulated once would run unchecked: judge it again
        executed._cached_is_not_ambiguous = False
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
            "vetoed": float(decision != 0),
            "replaced": float(decision == 2),
            "simulations": float(proposal.simulations + verdict.simulations),
            "kind": float(F.KIND_INDEX[proposal.kind]),
            "executed_kind": float(F.KIND_INDEX[proposal.kind if decision == 0 else _kind_of(executed)]),
            "illegal": float(bool(info.get("is_illegal") or info.get("is_ambiguous"))),
            "game_over": float(game_over),
            "failure_code": float(FAILURE_MODES.index(self.failure_mode)) if self.failure_mode else -1.0,
        }
        for a in self.agents:
            self.rewards[a] = float(reward)
            self.infos[a] = dict(step_info)
            self.terminations[a] = game_over
            self.truncations[a] = not game_over and (done or capped)
        self._accumulate_rewards()
        self._intents = {}
        self._proposal = None
        self._verdict = None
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
