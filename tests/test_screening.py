"""The batched line screen must give obs.simulate's verdict, candidate by candidate.

simulate is the reference: a candidate is unsafe when simulate raises, reports an
exception in ``info`` or ends the episode, or when its max rho reaches the threshold.
"""

from __future__ import annotations

import numpy as np
import pytest
from grid2op.Parameters import Parameters

from hierzoo.grid.grids import make_grid_env
from hierzoo.predict.screening import LineScreen

THRESHOLD = 0.98
TOL = 1e-6  # simulate reports rho in float32: about 2e-7 is rounding


def simulated_rho(obs, env, line: int, status: int) -> float:
    """Max rho that one-step simulate reports, NaN when it flags the action."""
    act = env.action_space({"set_line_status": [(line, status)]})
    try:
        sim, _, done, info = obs.simulate(act)
    except Exception:  # noqa: BLE001 - any failure of simulate means unsafe
        return np.nan
    tripped = (np.asarray(info["disc_lines"]) >= 0).any()  # a predicted cascade is unsafe
    return np.nan if (done or info["exception"] or tripped) else float(sim.rho.max())


def unsafe(rho: float) -> bool:
    return bool(np.isnan(rho) or rho >= THRESHOLD)


def random_ish_action(env, obs, rng: np.random.Generator):
    """Do nothing most of the time; sometimes cut or restore a line or split a substation,
    so the states visit lines out, cooldowns, bus splits and overloads."""
    u = rng.random()
    if u < 0.15:
        return env.action_space({"set_line_status": [(int(rng.integers(env.n_line)), -1)]})
    if u < 0.3 and (~obs.line_status).any():
        line = int(rng.choice(np.flatnonzero(~obs.line_status)))
        return env.action_space({"set_line_status": [(line, 1)]})
    if u < 0.4:
        sub = int(rng.integers(env.n_sub))
        if env.sub_info[sub] >= 4:
            conf = rng.integers(1, 3, size=env.sub_info[sub])
            return env.action_space({"set_bus": {"substations_id": [(sub, conf)]}})
    return env.action_space({})


@pytest.mark.slow
@pytest.mark.parametrize(
    ("grid", "steps", "seed"),
    [("l2rpn_case14_sandbox", 40, 0), ("l2rpn_icaps_2021", 30, 2)],
)
def test_batched_agrees_with_simulate_on_every_line(grid: str, steps: int, seed: int) -> None:
    env = make_grid_env(grid, seed=seed)
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed, options={"time serie id": 0})
    screen = LineScreen(env)
    lines = list(range(env.n_line))
    checked = batched = unsafe_nan = reconnections = 0
    worst = 0.0
    for _ in range(steps):
        for status, run in ((-1, screen.screen), (1, screen.screen_reconnect)):
            cand = lines if status == -1 else np.flatnonzero(~obs.line_status).tolist()
            if not cand:
                continue
            got = run(obs, cand)
            batched += screen.last.batched
            for line, value in zip(cand, got, strict=True):
                ref = simulated_rho(obs, env, line, status)
                assert unsafe(value) == unsafe(ref), (grid, line, status, value, ref)
                assert np.isnan(value) == np.isnan(ref), (grid, line, status, value, ref)
                if not np.isnan(ref):
                    worst = max(worst, abs(value - ref))
                    assert abs(value - ref) <= TOL, (grid, line, status, value, ref)
                checked += 1
                unsafe_nan += int(np.isnan(ref))
                reconnections += int(status == 1)
        obs, _, done, _ = env.step(random_ish_action(env, obs, rng))
        if done:
            obs = env.reset(seed=seed + 1, options={"time serie id": 1})
    assert checked >= steps * env.n_line
    assert unsafe_nan > 0  # islanding outages were among the candidates, and agreed
    assert reconnections > 0
    assert batched >= 0.75 * checked  # the batch, not its fallback, answered most


def test_cascade_is_unsafe_in_the_batch_and_in_simulate() -> None:
    """case14, chronic 0: cutting line 9 pushes line 13 to rho 3.3 in the analysis; simulate
    trips line 13 and reports 1.7. Both must call the candidate unsafe (NaN)."""
    env = make_grid_env("l2rpn_case14_sandbox", seed=0)
    obs = env.reset(seed=0, options={"time serie id": 0})
    strict = LineScreen(env, fallback=False)
    values = strict.screen(obs, range(env.n_line))
    assert np.isnan(values[9]) and np.isfinite(values[0])
    _, _, _, info = obs.simulate(env.action_space({"set_line_status": [(9, -1)]}))
    assert info["disc_lines"][13] >= 0
    assert np.isnan(simulated_rho(obs, env, 9, -1))


def _split_keeping_alone(env, sub: int, line: int) -> np.ndarray:
    """Substation configuration with every element on bus 2 but ``line`` (origin end)."""
    start = int(env.sub_info[:sub].sum())
    conf = np.full(env.sub_info[sub], 2)
    conf[type(env).line_or_pos_topo_vect[line] - start] = 1
    return conf


@pytest.mark.parametrize(
    ("sub", "line", "fails"),
    [(8, 19, True), (4, 17, False)],  # sub 8 holds a shunt, sub 4 nothing else
)
def test_outage_that_empties_a_bus(sub: int, line: int, fails: bool) -> None:
    """The outage leaves the line's bus with nothing but (maybe) a shunt. lightsim drops
    an empty bus, but a lone shunt makes simulate's power flow fail: the analysis (which
    masks both) must not be trusted for the latter."""
    env = make_grid_env("l2rpn_case14_sandbox", seed=0)
    obs = env.reset(seed=0, options={"time serie id": 0})
    conf = _split_keeping_alone(env, sub, line)
    obs, _, done, _ = env.step(env.action_space({"set_bus": {"substations_id": [(sub, conf)]}}))
    assert not done
    value = LineScreen(env).screen(obs, [line])[0]
    ref = simulated_rho(obs, env, line, -1)
    assert np.isnan(ref) == fails
    assert np.isnan(value) == fails
    if not fails:
        assert abs(value - ref) <= TOL


def test_cooldown_and_lines_already_out() -> None:
    """A status change in cooldown is illegal (simulate reports IllegalAction: unsafe);
    cutting a line already out, once legal, is do-nothing for simulate."""
    param = Parameters()
    param.NB_TIMESTEP_COOLDOWN_LINE = 3
    env = make_grid_env("l2rpn_case14_sandbox", seed=0, param=param)
    obs = env.reset(seed=0, options={"time serie id": 0})
    obs, *_ = env.step(env.action_space({"set_line_status": [(3, -1)]}))
    screen = LineScreen(env)
    assert obs.time_before_cooldown_line[3] > 0
    assert np.isnan(screen.screen(obs, [3])[0]) and np.isnan(simulated_rho(obs, env, 3, -1))
    assert np.isnan(screen.screen_reconnect(obs, [3])[0])
    while obs.time_before_cooldown_line[3] > 0:
        obs, *_ = env.step(env.action_space({}))
    for status, run in ((-1, screen.screen), (1, screen.screen_reconnect)):
        value = run(obs, [3])[0]
        assert screen.last.batched == 1
        assert abs(value - simulated_rho(obs, env, 3, status)) <= TOL
