"""Into grid2op's own tools: the BaseAgent adapter in Runner agrees with hierzoo's loop."""

from __future__ import annotations

import math

import pytest
from grid2op.Agent import BaseAgent
from grid2op.Runner import Runner

import hierzoo  # noqa: E402
from hierzoo.controllers import resolve_controller  # noqa: E402
from hierzoo.evaluation.episodes import run_episode  # noqa: E402
from hierzoo.evaluation.scenarios import episode_seed, get_scenario  # noqa: E402
from hierzoo.grid.grids import make_grid_env  # noqa: E402
from hierzoo.grid2op_agent import HierzooAgent, l2rpn_score  # noqa: E402


def _runner(scenario: str, controller: str, episodes: list[int], max_steps: int) -> list[int]:
    """Steps survived per episode when grid2op's Runner drives the adapter."""
    scen = get_scenario(scenario)
    env = make_grid_env(scen.grid)
    agent = HierzooAgent(env, controller)
    eps = [scen.episodes[i] for i in episodes]
    opts = [{k: v for k, v in scen.reset_options(ep, max_steps).items()
             if k not in ("time serie id", "max step")} for ep in eps]
    seeds = [episode_seed(0, i) for i in episodes]
    runner = Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent)
    res = runner.run(len(eps), episode_id=[ep.chronic_index for ep in eps], max_iter=max_steps,
                     env_seeds=seeds, agent_seeds=seeds, reset_options=opts)
    env.close()
    return [int(r[3]) for r in res]


def _hierzoo(scenario: str, controller: str, episodes: list[int], max_steps: int) -> list[int]:
    scen = get_scenario(scenario)
    spec = resolve_controller(controller)
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": max_steps}, **spec.env_kwargs())
    planner = spec.make_planner()
    steps = [run_episode(env, planner, scen, scen.episodes[i], episode_seed(0, i),
                                  controller, max_steps)["steps"] for i in episodes]
    env.close()
    return steps


@pytest.mark.parametrize("scenario,controller,episodes,max_steps", [
    ("nominal", "random", [0, 1, 2, 3], 60),  # game overs within a few steps
    ("nominal", "random+shield", [0, 1], 40),
    ("nominal", "expert", [0, 1], 60),
    # icaps' opponent attacks here; only starts 0 are compared: with "init ts", grid2op's
    # own reset lets the previous episode shape the opponent (hierzoo._grid2op.canonical_opponent)
    ("icaps", "reconnect", [0, 1], 100),
])
def test_runner_and_hierzoo_loop_agree_on_survival(scenario, controller, episodes, max_steps):
    runner = _runner(scenario, controller, episodes, max_steps)
    assert runner == _hierzoo(scenario, controller, episodes, max_steps)
    if controller == "random":
        assert min(runner) < max_steps  # the comparison includes failures


def test_adapter_is_a_base_agent_and_counts_simulations():
    env = make_grid_env("l2rpn_case14_sandbox", seed=0)
    agent = HierzooAgent(env, "random+shield")
    assert isinstance(agent, BaseAgent)
    agent.seed(0)
    obs = env.reset()
    for _ in range(5):
        obs, _r, done, _info = env.step(agent.act(obs, 0.0))
        if done:
            break
    assert agent.simulations > 0 and agent.last_verdict is not None
    env.close()


@pytest.mark.parametrize("grid,score_class", [("l2rpn_case14_sandbox", "ScoreL2RPN2020"),
                                              ("l2rpn_icaps_2021", "ScoreICAPS2021")])
def test_l2rpn_scores_on_bundled_data(grid, score_class):
    env = make_grid_env(grid)
    result = l2rpn_score(env, HierzooAgent(env, "expert"), nb_scenario=1, max_step=20)
    assert result["score_class"] == score_class
    assert math.isfinite(result["score"]) and result["steps"] == [20]
    env.close()
