"""Any hierzoo controller as a ``grid2op.Agent.BaseAgent``, for grid2op's Runner and scores.

L2RPN tooling (``grid2op.Runner``, ``ScoreL2RPN2020``, ``ScoreICAPS2021``) drives agents,
not PettingZoo envs. :class:`HierzooAgent` decides through the same
:class:`~hierzoo.cycle.DecisionCycle` as :class:`hierzoo.raw_env` (planner views → planner
→ grounding → shield → executed action), with the same bounds, so the Runner and hierzoo's
own loop execute the same action at every step (tested, for every built-in shield and a
custom one)::

    agent = HierzooAgent(env, "expert", shield="projection")   # or shield=MyShield()
    Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent).run(2)

A planner's masked choice executes do nothing (the env's ``on_masked="noop"``). Power
flows it computes are counted in ``simulations``.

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

from hierzoo.controllers import ControllerSpec, resolve_controller
from hierzoo.cycle import Decision, DecisionCycle
from hierzoo.shields import Shield, Verdict


class HierzooAgent(BaseAgent):
    """A hierzoo planner and shield acting through grid2op's agent interface.

    ``shield`` (a name or any :class:`~hierzoo.shields.Shield`) replaces the controller
    name's shield; naming a shield in both places is an error.
    """

    def __init__(self, env: BaseEnv, controller: str | ControllerSpec,
                 checkpoint: str | Path | None = None, *, shield: str | Shield | None = None,
                 budget: int = 16, topologies_per_sub: int = 8, batched: bool = True,
                 shield_options: dict[str, Any] | None = None, strict: bool = False):
        super().__init__(env.action_space)
        self.spec = (controller if isinstance(controller, ControllerSpec)
                     else resolve_controller(controller, checkpoint))
        if shield is not None and self.spec.shield != "none":
            raise ValueError(f"controller {self.spec.name!r} already names shield "
                             f"{self.spec.shield!r}: drop it from the name or from shield=")
        zonal = {} if self.spec.zonal is None else self.spec.zonal.env_kwargs()
        self.cycle = DecisionCycle(
            env, mode=self.spec.mode, shield=self.spec.shield if shield is None else shield,
            **{"planners": 1, **zonal}, budget=budget, topologies_per_sub=topologies_per_sub,
            batched=batched, shield_options=shield_options, strict=strict)
        self.mode = self.spec.mode
        self.shield = self.cycle.shield
        self.planner = self.spec.make_planner()
        self.simulations = 0
        self.last_decision: Decision | None = None

    @property
    def last_verdict(self) -> Verdict | None:
        return self.last_decision.verdict if self.last_decision else None

    def seed(self, seed: int) -> tuple:
        """grid2op seeds agents per episode (``agent_seeds``): the planner is seeded too."""
        self.planner.reset(int(seed))
        return super().seed(seed)

    def act(self, observation: BaseObservation, reward: float, done: bool = False) -> BaseAction:
        cycle = self.cycle
        before = self.planner.simulations
        choices = {}
        for agent in cycle.planners:
            if cycle.idle(agent, observation):  # as play_cycle: an idle zone is not asked
                choices[agent] = 0
                continue
            view = cycle.view(agent, observation)
            choice = int(self.planner.act(view, cycle.context(agent, observation)))
            choices[agent] = choice if view["action_mask"][choice] else 0
        decision = cycle.decide(observation, choices)
        self.last_decision = decision
        self.simulations += (decision.proposal.simulations + decision.verdict.simulations
                             + self.planner.simulations - before)
        return cycle.executable(decision)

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
