"""The batched screening path changes costs, never decisions: same verdicts as simulate."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14, ICAPS

import hierzoo
from hierzoo.actions.intents import INTENTS
from hierzoo.planners.expert import ExpertPlanner
from hierzoo.planners.scripted import RandomPlanner
from hierzoo.predict.simulation import RHO_TOL


def trace(grid, mode, shield, batched, cycles, seed=3, planner=None):
    env = hierzoo.env(grid=grid, mode=mode, shield=shield, batched=batched, max_steps=cycles)
    env.reset(seed=seed)
    planner = planner or RandomPlanner(seed)
    out = []
    for agent in env.agent_iter():
        obs, _r, term, trunc, info = env.last()
        if term or trunc:
            break
        if agent == "shield_0":
            action = int(np.flatnonzero(obs["action_mask"])[0])
            raw = env.unwrapped
            v = raw.shield_verdict
            out.append((action, v.vetoed, v.replaced, v.proposal_rho, v.executed_rho,
                        str(v.action.as_dict())))
        else:
            action = planner.act(obs, env.unwrapped.planner_context(agent))
        env.step(action)
    return out, env.unwrapped.grounder


@pytest.mark.parametrize(("grid", "mode", "shield", "cycles"), [
    (CASE14, "hierarchical", "simulate", 60),
    (CASE14, "flat", "projection", 60),
    (CASE14, "flat", "cbf", 40),
    (ICAPS, "hierarchical", "projection", 25),
])
def test_batched_and_simulated_paths_decide_alike(grid, mode, shield, cycles):
    fast, grounder = trace(grid, mode, shield, True, cycles)
    slow, _ = trace(grid, mode, shield, False, cycles)
    # same decisions and actions; loadings within RHO_TOL (rounding them would split ties)
    assert [(f[:3], f[5]) for f in fast] == [(s[:3], s[5]) for s in slow]
    for f, s in zip(fast, slow, strict=True):
        for a, b in ((f[3], s[3]), (f[4], s[4])):
            assert a == b or abs(a - b) <= RHO_TOL, (f, s)
    assert len(fast) >= min(cycles, 20)
    assert grounder.screen is not None


def test_expert_decides_alike_batched_or_simulated():
    # always "in danger": up to 30 predictions a step (reconnections, splits, cuts)
    fast, _ = trace(CASE14, "flat", "none", True, 30, planner=ExpertPlanner(rho_danger=0.0))
    slow, _ = trace(CASE14, "flat", "none", False, 30, planner=ExpertPlanner(rho_danger=0.0))
    assert [f[5] for f in fast] == [s[5] for s in slow]
    assert len(fast) == 30 and sum(f[5] != "{}" for f in fast) >= 3  # it acted (4 here)


def test_line_intents_use_the_batch():
    env = hierzoo.env(grid=ICAPS, mode="hierarchical", shield="none")
    env.reset(seed=0)
    raw = env.unwrapped
    proposal = raw.grounder.ground(raw.grid_observation, "disconnect_line")
    assert raw.grounder.screen.last.batched >= 10  # the batch, not simulate, answered
    assert proposal.kind == "disconnect_line" and proposal.prediction.ok
    assert INTENTS.index("disconnect_line") == 1


def test_copy_free_simulation_matches_grid2op_simulate():
    from hierzoo.grid.grids import make_grid_env
    from hierzoo.predict.simulation import simulate_step

    for grid in (CASE14, ICAPS):
        env = make_grid_env(grid, seed=0)
        obs, space = env.reset(), env.action_space
        for _step in range(8):
            for action in [space({})] + [space({"set_line_status": [(line, -1)]})
                                         for line in range(0, env.n_line, 4)]:
                ref_obs, ref_r, ref_done, ref_info = obs.simulate(action)
                ref_rho = ref_obs.rho.copy()
                sim_obs, r, done, info = simulate_step(obs, action)
                assert done == ref_done and bool(info["exception"]) == bool(ref_info["exception"])
                assert r == ref_r
                if not done:
                    np.testing.assert_array_equal(sim_obs.rho, ref_rho)
            obs, _, done, _ = env.step(space({}))
            assert not done
