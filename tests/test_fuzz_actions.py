"""Generated action sequences on case14 and icaps, both modes, every built-in shield.

Each move is valid (from the mask), masked, out of range, of a wrong type, ``None`` while
alive, a reset, or anything after the end. A valid move makes a valid transition; any other
raises a documented one-line error and leaves the env as it was; and on every executed
step the shield invariant holds (:func:`fuzzing.check_shield_invariant`).
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest
from fuzzing import (
    CASE14,
    GRIDS,
    ICAPS,
    MODES,
    SHIELD_NAMES,
    assert_documented,
    assert_valid_observations,
    check_shield_invariant,
    count,
    examples,
    pooled_env,
    runs_after_reset,
)
from hypothesis import given
from hypothesis import strategies as st

import hierzoo

MOVES = ("valid",) * 12 + ("masked", "out_of_range", "wrong_type", "none", "reset")
WRONG_TYPES = ("1", 1.5, math.nan, math.inf, -math.inf, [0], (0,), {}, b"0", 1 + 0j,
               np.array([0, 1]), object())
OUT_OF_RANGE = (-1, 10**9, -(10**9), "n", "n+7")
#: No call may hang: a step (grounding and shield included) returns within this (generous
#: on a loaded 2-core machine; a step costs milliseconds).
HANG_S = 30.0


def _episode_start(data, env) -> None:
    grid_env = env.unwrapped.grid_env
    n_chronics = len(grid_env.chronics_handler.real_data.subpaths)
    opts = {"time serie id": data.draw(st.integers(0, n_chronics - 1), label="chronic"),
            "init ts": data.draw(st.integers(1, 250), label="init ts")}
    lines = data.draw(st.lists(st.integers(0, grid_env.n_line - 1), max_size=1), label="outage")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env.reset(seed=data.draw(st.integers(0, 2**16), label="seed"),
                      options={**opts, "outage_lines": lines})
    except ValueError as exc:  # an outage that islands the grid or cascades at reset
        assert_documented(exc, ("outage",))
        env.reset(seed=0, options=opts)


def _action(data, env, move: str):
    """The value a move sends, and whether hierzoo must accept it."""
    if not env.agents:
        return data.draw(st.sampled_from([0, None, 1])), False  # after the end: refused
    agent = env.agent_selection
    if env.terminations[agent] or env.truncations[agent]:
        return (None, True) if move in ("valid", "none") else (0, False)
    n = env.action_space(agent).n
    mask = env.observe(agent)["action_mask"]
    legal, masked = np.flatnonzero(mask), np.flatnonzero(mask == 0)
    if move == "masked" and masked.size:
        return int(data.draw(st.sampled_from(masked.tolist()))), False
    if move in ("valid", "masked"):
        value = data.draw(st.sampled_from(legal.tolist()))
        return data.draw(st.sampled_from([int, np.int64, np.int32]))(value), True
    if move == "out_of_range":
        value = data.draw(st.sampled_from(OUT_OF_RANGE))
        return {"n": n, "n+7": n + 7}.get(value, value), False
    if move == "wrong_type":
        return data.draw(st.sampled_from(WRONG_TYPES)), False
    return None, False  # "none" while alive


def _play(data, env, moves: list[str]) -> None:
    raw = env.unwrapped
    for move in moves:
        if move == "reset":
            env.reset(seed=data.draw(st.integers(0, 2**16), label="seed"))
            count("actions", "reset")
            continue
        label = move if env.agents and not (env.terminations[env.agent_selection]
                                            or env.truncations[env.agent_selection]) \
            else "after the end" if not env.agents else "dead agent"
        action, accepted = _action(data, env, move)
        before = (env.agent_selection if env.agents else None, raw.steps, list(env.agents))
        shield_turn = bool(env.agents) and env.agent_selection == "shield_0" and accepted \
            and action is not None
        if shield_turn:
            count("shield steps", f"{raw.shield.name}:{check_shield_invariant(raw, int(action))}")
        t0 = time.perf_counter()
        try:
            env.step(action)
        except Exception as exc:  # noqa: BLE001 - judged below
            assert time.perf_counter() - t0 < HANG_S, "a refused call took too long"
            assert not accepted, f"{move} action {action!r} refused: {exc!r}"
            assert_documented(exc)
            after = (env.agent_selection if env.agents else None, raw.steps, list(env.agents))
            assert after == before, "a refused action changed the env"
            count("actions", f"{label}: refused")
            continue
        assert time.perf_counter() - t0 < HANG_S, f"{move} step took over {HANG_S} s"
        assert accepted, f"{move} action {action!r} of {before[0]} was accepted"
        count("actions", f"{label}: stepped")
        if env.agents:
            assert_valid_observations(env)


@examples(ci=40)
@given(st.data(), st.sampled_from(GRIDS), st.sampled_from(MODES), st.sampled_from(SHIELD_NAMES),
       st.lists(st.sampled_from(MOVES), min_size=4, max_size=40))
@pytest.mark.slow
def test_fuzz_action_sequences(data, grid, mode, shield, moves):
    env = pooled_env(grid, mode, shield)
    _episode_start(data, env)
    _play(data, env, moves)
    runs_after_reset(env)
    count("action sequences", f"{grid.split('_')[1]} {mode}")


@pytest.mark.parametrize("agent_turn", [0, 1])
def test_wrong_types_regression(agent_turn):
    """Found by the fuzzer: ``math.inf`` ended in a bare OverflowError."""
    env = pooled_env(CASE14, "hierarchical", "simulate")
    env.reset(seed=0)
    if agent_turn:
        env.step(0)
    for action in WRONG_TYPES:
        with pytest.raises(ValueError) as err:
            env.step(action)
        assert_documented(err.value, (env.agent_selection,))
    runs_after_reset(env)


@pytest.mark.parametrize("grid", [CASE14, ICAPS])
def test_calls_before_reset_are_order_errors(grid):
    env = hierzoo.env(grid=grid, max_steps=2)
    for call in (lambda: env.step(0), lambda: env.observe("planner_0"), lambda: env.last()):
        with pytest.raises(AssertionError) as err:
            call()
        assert_documented(err.value)
    with pytest.raises(RuntimeError) as err:
        env.unwrapped.step(0)
    assert_documented(err.value, ("reset",))
    runs_after_reset(env)
    env.close()
