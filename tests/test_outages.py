"""Locked outages: out from the first observation, locked all episode, never carried over."""

from __future__ import annotations

import numpy as np
import pytest
from grid2op.Opponent import OpponentSpace

from hierzoo import _grid2op
from hierzoo.grid.grids import make_grid_env
from hierzoo.grid.outages import (
    InfeasibleOutageError,
    LockedOutageOpponent,
    OutageCascadeError,
    reset_with_outage,
)

GRID = "l2rpn_case14_sandbox"


@pytest.fixture(scope="module")
def env():
    e = make_grid_env(GRID, seed=0, locked_outages=True)
    yield e
    e.close()


@pytest.fixture(scope="module")
def plain_env():
    e = make_grid_env(GRID, seed=0)
    yield e
    e.close()


def _out(obs) -> list[int]:
    return np.flatnonzero(~obs.line_status).tolist()


def _do_nothing(env, obs) -> tuple[int, float]:
    """Steps survived and max rho (including the first observation) under do-nothing."""
    steps, done, max_rho = 0, False, float(obs.rho.max())
    while not done:
        obs, _, done, _ = env.step(env.action_space())
        steps += 1
        if not done:
            max_rho = max(max_rho, float(obs.rho.max()))
    return steps, max_rho


def test_opponent_installed(env):
    assert isinstance(_grid2op.opponent(env), LockedOutageOpponent)


@pytest.mark.parametrize("init_ts,line", [(None, 5), (48, 3), (144, 3)])
def test_locked_line_stays_out_under_reconnecting_agent(env, init_ts, line):
    opts = {"time serie id": 1, "max step": 60}
    if init_ts is not None:
        opts["init ts"] = init_ts
    obs = reset_with_outage(env, [line], opts)
    assert _out(obs) == [line]
    assert obs.time_before_cooldown_line[line] >= 60
    reco = env.action_space({"set_line_status": [(line, 1)]})
    sim_obs, _, _, sim_info = obs.simulate(reco)
    assert not sim_obs.line_status[line] and sim_info["is_illegal"]
    steps, done = 0, False
    while not done:
        obs, _, done, info = env.step(reco)
        steps += 1
        assert not obs.line_status[line], f"line {line} back in at step {steps}"
        assert info["is_illegal"]
    assert steps == 60  # the lock did not kill the grid here: the whole episode was played


def test_no_carry_over_into_next_episode(env):
    reset_with_outage(env, [4, 10], {"time serie id": 0})
    for _ in range(20):
        env.step(env.action_space())
    for init_ts in (48, 144):
        obs = reset_with_outage(env, [], {"time serie id": 0, "init ts": init_ts})
        assert _out(obs) == [] and obs.time_before_cooldown_line.max() == 0
        obs, *_ = env.step(env.action_space())
        assert _out(obs) == []
    # a direct env.reset (bypassing reset_with_outage) must not replay the attack either
    reset_with_outage(env, [4, 10], {"time serie id": 0})
    env.step(env.action_space())
    obs = env.reset(options={"time serie id": 0, "init ts": 48})
    assert _out(obs) == []
    obs, *_ = env.step(env.action_space())
    assert _out(obs) == []


def test_stock_opponent_space_would_carry_over():
    """Documents why LockedOutageSpace exists: the stock space replays the old attack."""
    e = make_grid_env(GRID, seed=0, locked_outages=True, opponent_space_type=OpponentSpace)
    reset_with_outage(e, [4, 10], {"time serie id": 0})
    e.step(e.action_space())
    obs = e.reset(options={"time serie id": 0, "init ts": 48})
    assert _out(obs) == [4, 10]
    e.close()


def test_other_lines_out_and_plain_reset(env):
    obs = reset_with_outage(env, [10, 4], {"time serie id": 2, "init ts": 240, "max step": 10})
    assert _out(obs) == [4, 10]
    obs = reset_with_outage(env, [], {"time serie id": 2, "init ts": 240})
    assert _out(obs) == []
    assert _grid2op.opponent(env).lines == []


# (chronic, init ts, line) -> do-nothing steps, as measured with a plain "init state" outage
# (the DESIGN.md reference: 3, 3 and 27 steps at the start of chronic 0000). Line 9's outage
# also trips line 13 at reset, with "init state" alone too: allow_cascade compares like for like.
REFERENCE_CASES = [(0, None, 8, 3), (0, None, 9, 3), (0, None, 17, 27), (1, 48, 3, 200)]


@pytest.mark.parametrize("chronic,init_ts,line,expected_steps", REFERENCE_CASES)
def test_do_nothing_matches_init_state_outage(
    env, plain_env, chronic, init_ts, line, expected_steps
):
    opts = {"time serie id": chronic, "max step": 200}
    if init_ts is not None:
        opts["init ts"] = init_ts
    locked = _do_nothing(env, reset_with_outage(env, [line], opts, allow_cascade=True))
    ref_obs = plain_env.reset(options={**opts, "init state": {"set_line_status": [(line, -1)]}})
    reference = _do_nothing(plain_env, ref_obs)
    assert locked[0] == reference[0] == expected_steps
    assert locked[1] == pytest.approx(reference[1], abs=1e-6)


def test_cascade_at_reset_is_reported(env):
    with pytest.raises(OutageCascadeError, match="13") as info:
        reset_with_outage(env, [9], {"time serie id": 0, "init ts": 48})
    assert info.value.tripped == [13]
    obs = reset_with_outage(env, [9], {"time serie id": 0, "init ts": 48}, allow_cascade=True)
    assert _out(obs) == [9, 13]
    assert obs.time_before_cooldown_line[9] > 0 and obs.time_before_cooldown_line[13] == 0


def test_islanding_outage_is_infeasible(env):
    with pytest.raises(InfeasibleOutageError, match="18"):
        reset_with_outage(env, [18], {"time serie id": 0})
    obs = reset_with_outage(env, [], {"time serie id": 0})  # the env is still usable
    assert _out(obs) == []


def test_bad_arguments(env):
    with pytest.raises(ValueError):
        reset_with_outage(env, [99])
    with pytest.raises(ValueError):
        reset_with_outage(env, [1], {"init state": {}})
    plain = make_grid_env(GRID, seed=0)
    with pytest.raises(TypeError):
        reset_with_outage(plain, [1])
    plain.close()
