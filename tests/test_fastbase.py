"""The fast path (base built in lightsim, one solve per topology candidate) must give
``obs.simulate``'s verdict on every candidate, and never reuse a base for another state."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import CASE14, ICAPS
from test_screening import random_ish_action

from hierzoo._grid2op import ambiguity_checked
from hierzoo.actions.catalog import build_catalog
from hierzoo.actions.intents import Grounder
from hierzoo.grid.grids import make_grid_env
from hierzoo.predict.fastbase import fast_base_ineligible
from hierzoo.predict.screening import LineScreen
from hierzoo.predict.simulation import predict

TOL = 1e-6


def candidates(g: Grounder, obs) -> list:
    """Do nothing, every line switched, every catalogued split."""
    acts = [g.do_nothing()]
    acts += [g.line_action(line, -1 if obs.line_status[line] else 1) for line in range(obs.n_line)]
    acts += [g.topology_action(obs, i) for i in range(len(g.catalog.topologies))]
    return acts


def assert_agrees(screen: LineScreen, g: Grounder, obs) -> int:
    for act in candidates(g, obs):
        fast, ref = screen.predict(obs, act), predict(obs, act)
        assert fast.ok == ref.ok, (act.as_dict(), fast, ref)
        if ref.ok:
            assert abs(fast.max_rho - ref.max_rho) <= TOL, (act.as_dict(), fast, ref)
    return len(candidates(g, obs))


@pytest.mark.parametrize(("grid", "steps", "seed"), [(CASE14, 12, 5), (ICAPS, 5, 1)])
def test_fast_predictions_agree_with_simulate(grid: str, steps: int, seed: int) -> None:
    env = make_grid_env(grid, seed=seed)
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed, options={"time serie id": 0})
    screen, g = LineScreen(env), Grounder(env.action_space, build_catalog(env))
    checked = 0
    for _ in range(steps):
        ctx = screen.base(obs)
        if ctx is not None and ctx.amps is not None:  # built without simulate: check it
            ref = obs.simulate(env.action_space({}))[0].rho
            np.testing.assert_allclose(ctx.amps / ctx.limit, ref, atol=TOL, rtol=0)
        checked += assert_agrees(screen, g, obs)
        obs, _, done, _ = env.step(random_ish_action(env, obs, rng))
        if done:
            obs = env.reset()
    assert screen.bases.fast >= steps // 2  # the fast base is the common case
    assert checked > 0


def test_a_base_is_never_reused_for_another_state() -> None:
    env = make_grid_env(CASE14, seed=0)
    env.reset()
    screen = LineScreen(env)
    live = env.current_obs
    first = screen.base(live)
    assert screen.base(live) is first and screen.bases.reused == 1
    env.step(env.action_space({"set_line_status": [(3, -1)]}))
    live.update(env, with_forecast=True)  # same object, new state
    second = screen.base(live)
    assert second is not first and not second.status[3]
    ref = live.simulate(env.action_space({}))[0].rho
    assert abs(second.base_rho - float(ref.max())) <= TOL
    other = live.copy()  # equal content, other object: its own base
    assert screen.base(other) is not second


def test_empty_candidate_lists_cost_nothing() -> None:
    env = make_grid_env(CASE14, seed=0)
    obs = env.reset()
    screen = LineScreen(env)
    assert screen.screen(obs, []).size == 0 and screen.screen_reconnect(obs, []).size == 0
    assert screen.bases.fast == screen.bases.simulated == 0


def redispatch_candidates(g: Grounder, env, obs) -> list:
    """The grounder's moves, beyond the ramps (ambiguous), on a non-redispatchable unit."""
    acts = [g.redispatch_action(gen, mw) for gen, mw in g.redispatch_moves(obs)]
    for gen in np.flatnonzero(env.gen_redispatchable):
        acts.append(g.redispatch_action(gen, env.gen_max_ramp_up[gen] + 1.0))
        acts.append(g.redispatch_action(gen, -env.gen_max_ramp_down[gen]))
    acts.append(g.redispatch_action(int(np.flatnonzero(~env.gen_redispatchable)[0]), 1.0))
    return acts


def test_dispatch_in_force_agrees_with_simulate() -> None:
    """With redispatching in force, the base and one-unit redispatches go through grid2op's
    own solver and one AC solve: same verdict and rho as simulate, and the action left as
    simulate leaves it (checked for ambiguity)."""
    env = make_grid_env(CASE14, seed=3)
    obs = env.reset(seed=3, options={"time serie id": 0})
    screen, g = LineScreen(env), Grounder(env.action_space, build_catalog(env))
    rng = np.random.default_rng(3)
    fast_redisp = 0
    for step in range(8):
        if step < 6:  # stack targets on unit 0 and 1: dispatch is in force from step 1
            obs, _, done, _ = env.step(g.redispatch_action(step % 2, 5.0 if step < 4 else -8.0))
        else:
            obs, _, done, _ = env.step(random_ish_action(env, obs, rng))
        assert not done
        assert np.abs(obs.target_dispatch).max() > 0
        assert fast_base_ineligible(obs, screen.fast_base(obs)) is None
        for act in redispatch_candidates(g, env, obs) + candidates(g, obs)[:6]:
            ref_act, before = copy.deepcopy(act), screen.bases.predicted
            fast, ref = screen.predict(obs, act), predict(obs, ref_act)
            fast_redisp += bool(act.redispatch.any()) and screen.bases.predicted > before
            assert fast.ok == ref.ok, (step, act.as_dict(), fast, ref)
            if ref.ok:
                assert abs(fast.max_rho - ref.max_rho) <= TOL, (step, act.as_dict(), fast, ref)
            if act.redispatch.any():
                assert ambiguity_checked(act) == ambiguity_checked(ref_act)
    assert screen.bases.fast >= 6  # not when the base nears a protection
    assert fast_redisp >= 40, screen.bases  # the redispatches, answered without simulate


def test_a_target_beyond_pmax_is_refused_as_by_simulate() -> None:
    """A redispatch whose target would pass pmax - pmin raises IllegalRedispatching in
    simulate's step (unsafe); answered so without simulate."""
    env = make_grid_env(CASE14, seed=0)
    obs = env.reset(seed=0, options={"time serie id": 0})
    screen, g = LineScreen(env), Grounder(env.action_space, build_catalog(env))
    gen = 5  # pmax - pmin 100 MW, ramps of 15 MW
    for _ in range(6):
        obs, _, done, _ = env.step(g.redispatch_action(gen, 15.0))
        assert not done
    assert obs.target_dispatch[gen] == 90.0
    act, before = g.redispatch_action(gen, 15.0), screen.bases.predicted
    fast, ref = screen.predict(obs, act), predict(obs, g.redispatch_action(gen, 15.0))
    assert not ref.ok and not fast.ok and screen.bases.predicted == before + 1
    fine = g.redispatch_action(gen, -15.0)
    fast, ref = screen.predict(obs, fine), predict(obs, g.redispatch_action(gen, -15.0))
    assert ref.ok and fast.ok and abs(fast.max_rho - ref.max_rho) <= TOL


def test_maintenance_falls_back_to_simulate() -> None:
    env = make_grid_env(CASE14, seed=0)
    screen = LineScreen(env)
    maint = env.reset().copy()
    maint.time_next_maintenance[5] = 1  # a maintenance starting at t+1 cuts line 5
    assert fast_base_ineligible(maint, screen.fast_base(maint)) == "maintenance at t+1"

