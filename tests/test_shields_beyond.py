"""The ``lookahead`` and ``n1`` shields: what they catch that one-step simulate does not, and
agreement with grid2op's own simulate and forecast env on every candidate of sampled states."""

from __future__ import annotations

import copy
import datetime

import numpy as np
import pytest
from conftest import CASE14, ICAPS, run_cycles

import hierzoo
from hierzoo import _grid2op
from hierzoo.actions.intents import Grounder, Proposal
from hierzoo.controllers import resolve_controller
from hierzoo.cycle import play_cycle
from hierzoo.planners.scripted import DoNothingPlanner, RandomPlanner
from hierzoo.predict.simulation import predict
from hierzoo.shields import LookaheadShield, N1Shield, SimulateShield, make_shield
from hierzoo.shields.projection import distance


def live_state(grid: str, steps: int, seed: int = 0):
    """A raw env stepped ``steps`` times by doing nothing, and shields' grounders on it:
    batched (the env's) and unbatched (plain simulate)."""
    env = hierzoo.env(grid=grid, max_steps=None, seed=seed)
    env.reset(seed=seed)
    raw = env.unwrapped
    for _ in range(steps):
        play_cycle(env, DoNothingPlanner())
    unbatched = Grounder(raw.grid_env.action_space, raw.grounder.catalog, screen=None)
    return raw, raw.grounder, unbatched


def bound(shield, grounder):
    shield.bind(grounder)
    return shield


def sample(grounder, obs, per_kind: int = 5):
    kinds = ("disconnect_line", "reconnect_line", "topology", "revert_topology")
    out = [grounder.do_nothing()]
    for kind in kinds:
        out += [c.action for c in list(grounder.candidates(obs, kind))[:per_kind]]
    return out


# ----- n1 ---------------------------------------------------------------------------------
def reference_n1(obs, action, lines):
    """Max ρ after ``action`` plus each outage, by grid2op's simulate, protections and
    the rules' limits off (an outage is an event, not an action)."""
    space = obs.action_helper
    params = copy.deepcopy(_grid2op.simulation_parameters(obs))
    relaxed = copy.deepcopy(params)
    relaxed.NO_OVERFLOW_DISCONNECTION = True
    relaxed.MAX_LINE_STATUS_CHANGED = relaxed.MAX_SUB_CHANGED = 999
    obs.change_forecast_parameters(relaxed)
    try:
        out = []
        for line in lines:
            # both ends set to -1, so that the outage wins over a split that moves the line
            outage = space({"set_bus": {"lines_or_id": [(line, -1)], "lines_ex_id": [(line, -1)]}})
            sim, _, done, info = obs.simulate(action + outage)
            bad = done or info["exception"] or info["is_illegal"] or info["is_ambiguous"]
            out.append(np.inf if bad else float(sim.rho.max()))
        return np.array(out)
    finally:
        obs.change_forecast_parameters(params)


def test_n1_rejects_an_action_that_one_step_simulate_accepts():
    raw, grounder, _ = live_state(CASE14, 10)
    obs = raw.grid_observation
    probe = bound(N1Shield(), grounder)
    noop_rho, _ = probe.analyse(obs, grounder.do_nothing())
    limit = float(np.nanmax(noop_rho)) + 0.01  # doing nothing is N-1 secure under this limit
    lines = probe.lines(obs)
    for cand in grounder.candidates(obs, "disconnect_line"):
        one_step = bound(SimulateShield(), grounder).check(obs, Proposal(cand.action, cand.kind))
        if one_step.vetoed:
            continue
        rho, _ = probe.analyse(obs, cand.action)
        if np.nanmax(rho) > limit:
            break
    else:
        pytest.fail("no line switch found that simulate accepts and N-1 rejects")
    verdict = bound(N1Shield(n1_rho_max=limit), grounder).check(obs, Proposal(cand.action, cand.kind))
    assert verdict.vetoed and distance(verdict.action, grounder.do_nothing()) == 0
    assert verdict.contingencies_violated == 0
    # grid2op's own simulate of the action plus the worst outage confirms the violation
    worst = lines[int(np.nanargmax(rho))]
    assert reference_n1(obs, cand.action, [worst])[0] > limit


@pytest.mark.slow
@pytest.mark.parametrize("grid, steps", [(CASE14, 10), (CASE14, 150), (ICAPS, 30)])
def test_n1_agrees_with_simulate_on_every_candidate(grid, steps):
    raw, batched, unbatched = live_state(grid, steps)
    obs = raw.grid_observation
    sb, su = bound(N1Shield(), batched), bound(N1Shield(), unbatched)
    projected = bound(make_shield("n1_projection"), batched)
    lines = sb.lines(obs)
    checked = 0
    for action in sample(batched, obs, per_kind=3 if grid == ICAPS else 4):
        if not predict(obs, action).ok:
            continue
        rb, ru = sb.analyse(obs, action)[0], su.analyse(obs, action)[0]
        ref = reference_n1(obs, action, lines)
        for ours in (rb, ru):
            out = np.isnan(ours)  # the action took that line out itself
            assert np.array_equal(np.isinf(ours[~out]), np.isinf(ref[~out]))
            fin = np.isfinite(ours)
            np.testing.assert_allclose(ours[fin], ref[fin], atol=1e-4)
        vb = sb.check(obs, Proposal(action, "x"))
        vu = su.check(obs, Proposal(action, "x"))
        assert (vb.vetoed, vb.contingencies_violated) == (vu.vetoed, vu.contingencies_violated)
        assert distance(vb.action, vu.action) == 0
        # searching the neighbourhood never executes a less secure state than the proposal's
        proposal_violations = int((rb[~np.isnan(rb)] > 1.0 + 1e-6).sum())
        searched = projected.check(obs, Proposal(action, "x"))
        assert searched.contingencies_violated <= min(proposal_violations, vb.contingencies_violated)
        checked += 1
    assert checked >= 5


# ----- lookahead ----------------------------------------------------------------------------
def ramped(obs, factors):
    """``obs`` given forecasts for more steps: t+1's injections scaled by ``factors``."""
    stamp, inj = _grid2op.forecasts(obs)[1]
    extra = []
    for k, f in enumerate(factors, start=2):
        scaled = {key: (np.asarray(v) * f if key != "prod_v" else np.asarray(v))
                  for key, v in inj["injection"].items()}
        extra.append((stamp + datetime.timedelta(minutes=5 * (k - 1)), {"injection": scaled}))
    _grid2op.set_forecasts(obs, list(_grid2op.forecasts(obs)) + extra)
    return obs


def chained(obs, action, steps):
    """Max ρ per step of grid2op's own chained simulate: ``action``, then do nothing."""
    out, cur = [], obs
    for k in range(steps):
        cur, *_ = cur.simulate(action if k == 0 else obs.action_helper({}))
        out.append(float(cur.rho.max()))
    return out


def test_lookahead_rejects_an_overload_that_appears_after_the_first_step():
    raw, grounder, _ = live_state(CASE14, 10)
    obs = raw.grid_observation
    one_step = bound(SimulateShield(), grounder)
    noop = grounder.do_nothing()
    forecasts = list(_grid2op.forecasts(obs))
    found = None
    for cand in grounder.candidates(obs, "disconnect_line"):
        if not 0.85 < predict(obs, cand.action).max_rho <= 0.98:
            continue
        for factor in np.arange(1.01, 1.2, 0.01):  # loads and productions ramp up after t+1
            _grid2op.set_forecasts(obs, forecasts)
            ramped(obs, [factor, factor])
            rho = chained(obs, cand.action, 3)
            if rho[0] <= 0.98 < max(rho[1:]) and max(chained(obs, noop, 3)) <= 0.98:
                found = cand
                break
        if found:
            break
    assert found, "no line switch whose overload a load ramp delays past the first step"
    assert not one_step.check(obs, Proposal(found.action, found.kind)).vetoed
    verdict = bound(LookaheadShield(horizon=3), grounder).check(obs, Proposal(found.action, "x"))
    assert verdict.vetoed and distance(verdict.action, noop) == 0
    assert verdict.reason.startswith("step 2") or verdict.reason.startswith("step 3")


def reference_rollout(obs, action, horizon):
    """Max ρ per step: one-step simulate, then grid2op's forecast env on the held forecast
    (its first step differs from simulate by up to 0.05 in ρ, measured; later ones agree)."""
    sim, _, done, info = obs.simulate(action)
    ok = not (done or info["exception"] or info["is_illegal"] or info["is_ambiguous"]
              or (np.asarray(info["disc_lines"]) >= 0).any())
    out = [float(sim.rho.max()) if ok else np.inf]
    lp, lq, gp, gv, _ = obs.get_forecast_arrays()
    rows = [np.vstack([a[:1]] + [a[-1:]] * horizon) for a in (lp, lq, gp, gv)]
    fenv = obs.get_env_from_external_forecasts(*rows, with_maintenance=True)
    fenv.reset()
    try:
        for k in range(horizon):
            o, _, done, info = fenv.step(action if k == 0 else fenv.action_space({}))
            bad = done or info["exception"] or (np.asarray(info["disc_lines"]) >= 0).any()
            if k:
                out.append(np.inf if bad else float(o.rho.max()))
            if bad or not np.isfinite(out[-1]):
                break
    finally:
        fenv.close()
    return out


@pytest.mark.slow
@pytest.mark.parametrize("grid, steps", [(CASE14, 40), (ICAPS, 30)])
def test_lookahead_agrees_with_the_forecast_env_on_every_candidate(grid, steps):
    raw, batched, unbatched = live_state(grid, steps)
    obs = raw.grid_observation
    sb, su = bound(LookaheadShield(), batched), bound(LookaheadShield(), unbatched)
    for action in sample(batched, obs, per_kind=3):
        ref = reference_rollout(obs, action, sb.horizon)
        safe = 0
        while safe < len(ref) and ref[safe] <= sb.rho_max:
            safe += 1
        steps_ok, peak, _ = sb.rollout(obs, action)
        assert steps_ok == safe
        if safe:
            assert peak == pytest.approx(max(ref[:safe]), abs=1e-5)
        vb = sb.check(obs, Proposal(action, "x"))
        vu = su.check(obs, Proposal(action, "x"))
        assert vb.vetoed == vu.vetoed and distance(vb.action, vu.action) == 0
        if safe == sb.horizon:
            assert not vb.vetoed
        elif vb.vetoed:  # what replaced it rolls out at least as far
            assert sb.rollout(obs, vb.action)[0] >= steps_ok


# ----- plugging in ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["n1", "lookahead", "n1_projection", "lookahead_projection"])
def test_shield_by_name_in_the_env_and_controllers(name):
    env = hierzoo.env(grid=CASE14, shield=name, mode="hierarchical", max_steps=5)
    env.reset(seed=0)
    seen = []
    run_cycles(env, RandomPlanner(seed=0), 5,
               lambda raw, p, v, a: seen.append(v.contingencies_violated))
    infos = env.unwrapped.infos["planner_0"]
    assert len(seen) == 5 and all(isinstance(x, float) for x in infos.values())
    if name.startswith("n1"):
        assert all(x >= 0 for x in seen) and infos["n1_violations"] == seen[-1]
    else:
        assert seen == [-1] * 5 and infos["n1_violations"] == -1.0
    assert resolve_controller(f"expert+{name}").shield == name
    assert type(make_shield(name)).name == name
    with pytest.raises(ValueError, match="horizon"):
        LookaheadShield(horizon=0)
    with pytest.raises(ValueError, match="contingencies"):
        N1Shield(contingencies=0)
