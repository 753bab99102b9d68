"""Any hierzoo controller as a ``grid2op.Agent.BaseAgent``, for grid2op's Runner and scores.

L2RPN tooling (``grid2op.Runner``, ``ScoreL2RPN2020``, ``ScoreICAPS2021``) drives agents,
not PettingZoo envs. :class:`HierzooAgent` walks the same data path as one AEC cycle of
:class:`hierzoo.raw_env` (planner observation → planner → grounding → shield → executed
action) with the same grounder bounds, so the Runner and hierzoo's own loop play the same
episodes the same way::

    agent = HierzooAgent(env, "expert")
    Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent).run(2)

The agent also stands in for the raw env that scripted planners look at (``mode``,
``grounder``, ``grid_observation``). Power flows it computes are counted in
``simulations``.

:func:`l2rpn_score` scores an agent with the competition score of its grid:
``ScoreL2RPN2020`` (case14 family) or ``ScoreICAPS2021`` (icaps). Both work offline on
the bundled data, but only as grid2op defines them: whole chronics from their first step
(optionally capped by ``max_step``), not hierzoo's 200-step episodes at start offsets or
its locked outages. grid2op caches its reference runs (do nothing, reconnection) inside the
dataset folder, reuses them without checking the seeds, and recomputes them only when more
scenarios or steps are asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from grid2op.Action import BaseAction
from grid2op.Agent import BaseAgent
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation

from hierzoo.catalog import build_catalog
from hierzoo.controllers import ControllerSpec, resolve_controller
from hierzoo.intents import INTENTS, Grounder, Proposal
from hierzoo.shields import Verdict, make_shield


class HierzooAgent(BaseAgent):
    """A hierzoo planner and shield acting through grid2op's agent interface."""

    def __init__(self, env: BaseEnv, controller: str | ControllerSpec,
                 checkpoint: str | Path | None = None, budget: int = 16,
                 topologies_per_sub: int = 8, shield_options: dict[str, Any] | None = None):
        super().__init__(env.action_space)
        self.spec = (controller if isinstance(controller, ControllerSpec)
                     else resolve_controller(controller, checkpoint))
        self.mode = self.spec.mode
        self.grounder = Grounder(env.action_space,
                                 build_catalog(env, topologies_per_sub=topologies_per_sub),
                                 budget=budget)
        self.shield = make_shield(self.spec.shield, **(shield_options or {}))
        self.shield.bind(self.grounder)
        self.planner = self.spec.make_planner()
        self.simulations = 0
        self.last_verdict: Verdict | None = None
        self._obs: BaseObservation | None = None

    @property
    def grid_observation(self) -> BaseObservation:
        """The observation being acted on (what scripted planners simulate from)."""
        if self._obs is None:
            raise RuntimeError("no observation yet: act() has not been called")
        return self._obs

    def seed(self, seed: int) -> tuple:
        """grid2op seeds agents per episode (``agent_seeds``): the planner is seeded too."""
        self.planner.reset(int(seed))
        return super().seed(seed)

    def reset(self, obs: BaseObservation) -> None:
        self._obs = obs

    def act(self, observation: BaseObservation, reward: float, done: bool = False) -> BaseAction:
        self._obs = observation
        g = self.grounder
        if self.mode == "hierarchical":
            view = {"observation": g.intent_rows(observation),
                    "action_mask": g.intent_mask(observation)}
        else:
            view = {"observation": g.flat_rows(observation),
                    "action_mask": g.flat_mask(observation)}
        before = getattr(self.planner, "simulations", 0)
        choice = int(self.planner.act(view, self))
        if not view["action_mask"][choice]:
            choice = 0  # like the AEC env with on_masked="noop"
        proposal: Proposal = (g.ground(observation, INTENTS[choice]) if self.mode == "hierarchical"
                              else g.flat_proposal(observation, choice))
        verdict = self.shield.check(observation, proposal)
        self.last_verdict = verdict
        self.simulations += (proposal.simulations + verdict.simulations
                             + getattr(self.planner, "simulations", 0) - before)
        decision = 2 if verdict.replaced else 1 if verdict.vetoed else 0  # as the AEC shield
        return (proposal.action, g.do_nothing(), verdict.action)[decision]

    def __repr__(self) -> str:
        return f"HierzooAgent({self.spec.name!r})"


def l2rpn_score(env: BaseEnv, agent: BaseAgent, nb_scenario: int | None = None,
                max_step: int = -1, seed: int = 0) -> dict[str, Any]:
    """The L2RPN competition score of ``agent`` on ``env``'s first ``nb_scenario`` chronics.

    Returns the mean score, per-chronic scores (icaps: (total, operation, alarm)), steps
    survived and steps played per chronic.
    """
    from grid2op.utils import ScoreICAPS2021, ScoreL2RPN2020

    n = nb_scenario or len(env.chronics_handler.real_data.available_chronics())
    seeds = list(range(seed, seed + n))
    cls = ScoreICAPS2021 if "icaps" in env.env_name else ScoreL2RPN2020
    scorer = cls(env, nb_scenario=n, env_seeds=seeds, agent_seeds=seeds, max_step=max_step,
                 nb_process_stats=1, verbose=0)
    scores, survived, played = scorer.get(agent)
    per = [tuple(float(x) for x in s) if isinstance(s, tuple) else float(s) for s in scores]
    totals = [p[0] if isinstance(p, tuple) else p for p in per]
    return {"score_class": cls.__name__, "score": sum(totals) / n, "scores": per,
            "steps": [int(x) for x in survived], "max_steps": [int(x) for x in played]}
