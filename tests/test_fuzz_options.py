"""Generated ``hierzoo.env(...)`` and ``reset(options=...)`` inputs: a valid env (and
episode) or one documented one-line error naming the option, and the env runs after it."""

from __future__ import annotations

import math
import warnings

import pytest
from fuzzing import (
    CASE14,
    GRIDS,
    MODES,
    SHIELD_NAMES,
    assert_documented,
    assert_valid_observations,
    count,
    examples,
    pooled_env,
    runs_after_reset,
)
from hypothesis import example, given
from hypothesis import strategies as st

import hierzoo
from hierzoo.grid.reset_options import ResetOptionError, last_start

# ----- hierzoo.env(...) ----------------------------------------------------------------------
#: option -> (valid values, invalid values). An invalid one must be refused by name.
ENV_OPTIONS: dict[str, tuple[list, list]] = {
    "grid": ([CASE14], ["no_such_grid", 5, None, ""]),
    "planners": ([1, 2, 3], [0, -1, True, 2.0, "2", None, 15]),
    "mode": (list(MODES), ["deep", None, 1, "Flat"]),
    "shield": ([*SHIELD_NAMES, None], ["magic", 5, 0.98]),
    "max_steps": ([1, 5, None, 10**6], [0, -1, 2.5, "abc", True, math.inf]),
    "budget": ([1, 16], [0, -3, 1.5, "x", None]),
    "topologies_per_sub": ([0, 2, 8], [-1, "a", 1.5]),
    "seed": ([None, 0, 2**31 - 1], [-1, 2**31, 2**32 - 1, "x", 1.5]),
    "on_masked": (["raise", "noop"], [3, "skip", None]),
    "locked_outages": ([True, False], ["yes", 1, None]),
    "batched": ([True, False], ["no", None, 0]),
    "zones": (["auto", "shared"], [None, "x"]),
    "render_mode": ([None, "ansi"], ["rgb", 1]),
    "shield_options": ([None, {}], [5, "rho_max", {"x": 1}, {"rho_max": "a"},
                                     {"rho_max": math.nan}, {"rho_max": -1.0}]),
    "foo": ([], [1]),
    "reward_class": ([], [5, "MarginReward"]),
    "backend": ([], [None]),
}


@st.composite
def env_kwargs(draw) -> tuple[dict, list[str]]:
    """A few options, each valid or not; returns the kwargs and the invalid ones' names."""
    names = draw(st.lists(st.sampled_from(sorted(ENV_OPTIONS)), max_size=3, unique=True))
    kwargs, bad = {"grid": CASE14}, []
    for name in names:
        valid, invalid = ENV_OPTIONS[name]
        use_bad = not valid or draw(st.booleans())
        kwargs[name] = draw(st.sampled_from(invalid if use_bad else valid))
        if use_bad:
            bad.append(name)
    return kwargs, bad


@pytest.mark.slow
@examples(ci=30)
@given(env_kwargs())
@example(({"grid": CASE14, "max_steps": "abc"}, ["max_steps"]))  # was: '<' not supported
@example(({"grid": CASE14, "budget": 1.5}, ["budget"]))  # was: accepted
@example(({"grid": CASE14, "batched": "no"}, ["batched"]))  # was: accepted as True
@example(({"grid": CASE14, "shield_options": {"rho_max": "a"}}, ["shield_options"]))
@example(({"grid": CASE14, "foo": 1}, ["foo"]))  # was: grid2op's error listing its kwargs
@example(({"grid": CASE14, "planners": True}, ["planners"]))  # was: one planner
@example(({"grid": CASE14, "seed": 1.5}, ["seed"]))  # was: accepted, truncated
@example(({"grid": CASE14, "planners": 3}, []))  # three planners, then the shield
def test_fuzz_env_options(case):
    kwargs, bad = case
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = hierzoo.env(**kwargs)
    except Exception as exc:  # noqa: BLE001 - judged below
        assert bad, f"valid options {kwargs} refused: {exc!r}"
        # the message names the option, its inner key or the value it refused
        names = tuple(bad) + tuple(str(kwargs[b]) for b in bad) + tuple(
            str(k) for b in bad if isinstance(kwargs[b], dict) for k in kwargs[b])
        assert_documented(exc, names)
        count("env options", "refused")
        return
    assert not bad, f"invalid options {bad} accepted: {kwargs}"
    try:
        runs_after_reset(env)
    finally:
        env.close()
    count("env options", "built and ran")


# ----- reset(options=...) -------------------------------------------------------------------
@st.composite
def reset_options(draw, grid_env) -> tuple[dict, list[str]]:
    """Reset options on this grid, each valid or not, and the invalid ones' keys."""
    n_chronics = len(grid_env.chronics_handler.real_data.subpaths)
    top = last_start(grid_env, None)
    n_line = grid_env.n_line
    pools: dict[str, tuple] = {
        "time serie id": (st.integers(0, n_chronics - 1),
                          st.sampled_from([-5, 99, n_chronics, 1.0, None, "9999", True])),
        "init ts": (st.integers(1, top),
                    st.sampled_from([0, -1, top + 1, top + 2, 10**6, 1.5, "5", None])),
        "max step": (st.integers(1, 600), st.sampled_from([-1, 0, 2.5, "10", None])),
        "outage_lines": (st.lists(st.integers(0, n_line - 1), max_size=2, unique=True),
                         st.one_of(st.sampled_from([[n_line], [-1], 3, "3", [1.5], [None],
                                                    [True], {"a": 1}]),
                                   st.integers(0, n_line - 1).map(lambda x: [x, x]))),
        "init state": (st.just({}), st.sampled_from([5, "x", [1]])),
        "init datetime": (st.nothing(), st.sampled_from([5, "yesterday", "2019-13-40 99:99"])),
        "thermal limit": (st.nothing(), st.sampled_from([[1.0], "x", [-1.0] * n_line,
                                                         [math.nan] * n_line])),
        "init_ts": (st.nothing(), st.integers(1, 5)),  # a typo: warned about, ignored
    }
    keys = draw(st.lists(st.sampled_from(sorted(pools)), max_size=3, unique=True))
    opts, bad = {}, []
    for key in keys:
        good, wrong = pools[key]
        use_bad = good.is_empty or draw(st.booleans())
        opts[key] = draw(wrong if use_bad else good)
        if use_bad and key != "init_ts":
            bad.append(key)
    if "init state" in opts and "outage_lines" in opts and "init state" not in bad:
        bad.append("init state")  # documented: a locked outage sets "init state" itself
    if "init ts" in opts and "init ts" not in bad and "time serie id" in opts \
            and "time serie id" not in bad:  # a valid start must fit its own chronic
        opts["init ts"] = min(opts["init ts"], last_start(grid_env, opts["time serie id"]))
    return opts, bad


INFEASIBLE = ("InfeasibleOutageError", "OutageCascadeError")


SEEDS = (st.one_of(st.none(), st.integers(0, 2**31 - 1)),
         st.sampled_from(["x", -1, 2**31, 2**40, 1.5, True, [1]]))


@examples(ci=40)
@given(st.data(), st.sampled_from(GRIDS), st.sampled_from(MODES), st.sampled_from(SHIELD_NAMES))
def test_fuzz_reset_options(data, grid, mode, shield):
    env = pooled_env(grid, mode, shield)
    opts, bad = data.draw(reset_options(env.unwrapped.grid_env), label="options")
    bad_seed = data.draw(st.integers(0, 5), label="seed kind") == 0  # one in six
    seed = data.draw(SEEDS[bad_seed], label="seed")
    _reset_case(env, opts, bad + ["seed"] * bad_seed, seed)


def _reset_case(env, opts: dict, bad: list[str], seed=0) -> None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env.reset(seed=seed, options=opts)
    except Exception as exc:  # noqa: BLE001 - judged below
        infeasible = type(exc).__name__ in INFEASIBLE  # a valid outage can island the grid
        assert bad or infeasible, f"valid options {opts} refused: {exc!r}"
        assert_documented(exc, tuple(bad) or ("outage",))
        count("reset options", "infeasible outage" if infeasible and not bad else "refused")
    else:
        assert not bad, f"invalid options {bad} accepted: {opts}"
        assert_valid_observations(env)
        count("reset options", "reset")
    runs_after_reset(env)


@pytest.mark.parametrize("seed", ["x", 2**31, 2**32 - 1, 1.5])
def test_reset_seed_regressions(seed):
    """Found by the fuzzer: "x" said only "invalid literal for int()", 2**31 and above
    raised grid2op's "Seed is too big", 1.5 was truncated to 1 (in the constructor too)."""
    env = pooled_env(CASE14, "hierarchical", "simulate")
    with pytest.raises(ResetOptionError) as err:
        env.reset(seed=seed)
    assert_documented(err.value, ("seed",))
    with pytest.raises(ValueError) as err:
        hierzoo.env(seed=seed)
    assert_documented(err.value, ("seed",))
    runs_after_reset(env)


@pytest.mark.parametrize(("opts", "bad"), [
    ({"init ts": 10**6}, ["init ts"]),  # was: a bare StopIteration
    ({"init ts": 575}, ["init ts"]),  # was: grid2op's "not initialized" error, env broken
    ({"time serie id": -5}, ["time serie id"]),  # was: chronic 1, silently
    ({"time serie id": 99}, ["time serie id"]),  # was: chronic 0, silently
    ({"max step": -1}, ["max step"]),  # was: no cap, silently
    ({"outage_lines": [3, 3]}, ["outage_lines"]),  # was: deduplicated, silently
    ({"outage_lines": "3"}, ["outage_lines"]),  # was: line 3
    ({"outage_lines": 3}, ["outage_lines"]),  # was: 'int' object is not iterable
    ({"outage_lines": [18]}, []),  # islands case14: InfeasibleOutageError, one line now
    ({"init state": {"set_line_status": [(18, -1)]}}, ["init state"]),  # was: grid2op's, multi-line
])
def test_reset_regressions(opts, bad):
    env = pooled_env(CASE14, "hierarchical", "simulate")
    with pytest.raises((ResetOptionError, ValueError)) as err:
        env.reset(seed=0, options=opts)
    assert_documented(err.value, tuple(bad) or ("outage",))
    runs_after_reset(env)


def test_every_evaluation_seed_is_one_grid2op_takes():
    """Found with the seed check: ``eval/evaluate.py --seed 3000000`` was accepted (bound
    4,000,000, "below 2**32") and crashed in grid2op's "Seed is too big" (its bound is 2**31 - 1)."""
    from hierzoo.checks import MAX_SEED
    from hierzoo.evaluation.scenarios import MAX_BASE_SEED, SEED_STRIDE, episode_seed

    assert episode_seed(MAX_BASE_SEED - 1, SEED_STRIDE - 1) <= MAX_SEED
    with pytest.raises(ValueError, match="seed must be in"):
        episode_seed(MAX_BASE_SEED, 0)
