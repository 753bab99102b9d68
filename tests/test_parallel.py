"""The planners' parallel face: PettingZoo's parallel API, and one step = one AEC cycle."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14
from pettingzoo.test import parallel_api_test

import hierzoo
from hierzoo.cycle import play_cycle


@pytest.mark.parametrize("options", [{"grid": CASE14}, {"grid": CASE14, "planners": 2},
                                     {"grid": "l2rpn_idf_2023", "zones": "areas"}])
def test_parallel_env_passes_pettingzoos_parallel_api_test(options):
    env = hierzoo.parallel_env(max_steps=12, **options)
    parallel_api_test(env, num_cycles=25)
    env.close()


def _highest_allowed(view: dict[str, np.ndarray]) -> int:
    return int(np.flatnonzero(view["action_mask"])[-1])


def test_a_parallel_step_is_one_aec_cycle():
    """The same choices (each planner's highest allowed action) from the same seed: the
    parallel env and the AEC env through play_cycle give the same steps, verdicts and
    loadings, and the parallel infos carry the verdict and the flows."""
    par = hierzoo.parallel_env(grid=CASE14, planners=2, shield="safer", max_steps=15)
    aec = hierzoo.env(grid=CASE14, planners=2, shield="safer", max_steps=15)
    obs, _ = par.reset(seed=3)
    aec.reset(seed=3)
    trail_par, trail_aec = [], []
    while par.agents:
        obs, rewards, term, trunc, infos = par.step({a: _highest_allowed(o) for a, o in obs.items()})
        info = infos["planner_0"]
        trail_par.append((info["max_rho"], info["vetoed"], info["simulations"], rewards["planner_1"]))
    while not (aec.terminations["shield_0"] or aec.truncations["shield_0"]):
        info = play_cycle(aec, lambda agent, view, ctx: _highest_allowed(view))
        trail_aec.append((info["max_rho"], info["vetoed"], info["simulations"],
                          aec.rewards["planner_1"]))
    assert trail_par == trail_aec and len(trail_par) > 1
    assert all(t[2] > 0 for t in trail_par)  # the shield's simulations are in the infos
    with pytest.raises(RuntimeError, match="call reset"):
        par.step({})
    par.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        par.step({"planner_0": 0})
    par.close()
    aec.close()


def test_zone_rewards_sum_each_zones_margin_and_the_shield_keeps_the_teams():
    from hierzoo.env_options import EnvOptionError
    from hierzoo.grid.rewards import zone_margin

    par = hierzoo.parallel_env(grid=CASE14, planners=2, planner_rewards="zone", max_steps=3)
    par.reset(seed=0)
    _, rewards, *_ = par.step({"planner_0": 0, "planner_1": 0})
    aec = par.aec
    obs = aec.grid_observation
    for agent in par.possible_agents:
        lines = aec.grounders[agent].zone_lines
        assert 0 < len(lines) < obs.n_line
        assert rewards[agent] == pytest.approx(zone_margin(obs, lines, False))
        assert rewards[agent] == pytest.approx(float(np.sum(1 - np.minimum(obs.rho[lines], 1) ** 2)))
    assert rewards["planner_0"] != rewards["planner_1"]
    assert aec.rewards["shield_0"] not in (rewards["planner_0"], rewards["planner_1"])
    par.close()
    with pytest.raises(EnvOptionError, match="planner_rewards must be"):
        hierzoo.parallel_env(grid=CASE14, planner_rewards="mine")


def test_torchrl_trains_hierzoos_policy_through_its_pettingzoo_wrapper():
    """TorchRL's PettingZooWrapper over the parallel face (2 planners, one group): 300 steps
    collected by ``rollout`` with hierzoo's size-agnostic policy shared by the planners,
    then policy-gradient updates that move the weights."""
    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # the test extra's ".[marl]"

    from hierzoo.planners.policy import RowPolicy

    torch.manual_seed(0)
    par = hierzoo.parallel_env(grid=CASE14, planners=2, shield="safer", max_steps=50)
    env = PettingZooWrapper(env=par, use_mask=True, categorical_actions=True, seed=0,
                            done_on_any=True)
    assert env.group_map == {"planner": ["planner_0", "planner_1"]}
    net = RowPolicy()
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-2)
    before = [p.detach().clone() for p in net.parameters()]

    def policy(td):
        with torch.no_grad():
            logits, _ = net(td["planner", "observation", "observation"],
                            td["planner", "action_mask"])
        td["planner", "action"] = torch.distributions.Categorical(logits=logits).sample()
        return td

    steps = 0
    for _ in range(3):
        data = env.rollout(100, policy=policy, break_when_any_done=False)
        steps += data.batch_size[0]
        rows = data["planner", "observation", "observation"]  # (steps, planners, rows, dim)
        logits, values = net(rows.flatten(0, 1), data["planner", "action_mask"].flatten(0, 1))
        logp = torch.distributions.Categorical(logits=logits).log_prob(
            data["planner", "action"].flatten())
        reward = data["next", "planner", "reward"].flatten()
        advantage = (reward - reward.mean()) / (reward.std() + 1e-6)
        loss = -(logp * advantage).mean() + 0.5 * ((values - reward) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        assert torch.isfinite(loss)
    assert steps == 300
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))
    env.close()
