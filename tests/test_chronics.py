"""Chronics in memory (hierzoo.grid.chronics, on by default) play the episodes files would."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14, ICAPS
from grid2op.Chronics import Multifolder, MultifolderWithCache

import hierzoo
from hierzoo import _grid2op
from hierzoo.cycle import play_cycle
from hierzoo.grid.grids import make_grid_env
from hierzoo.grid.reset_options import ResetOptionError, last_start


@pytest.mark.parametrize("grid", [CASE14, ICAPS])
def test_cached_chronics_play_the_same_episodes(grid):
    plain = make_grid_env(grid, seed=5, cached_chronics=False)
    cached = make_grid_env(grid, seed=5)
    assert type(plain.chronics_handler.real_data) is Multifolder
    assert isinstance(cached.chronics_handler.real_data, MultifolderWithCache)
    n = len(plain.chronics_handler.real_data.subpaths)
    assert len(_grid2op.cached_chronics(cached.chronics_handler.real_data)) == n  # every chronic held
    last = int(plain.chronics_handler.max_timestep())
    resets = [None, None, None, {"time serie id": n - 1, "init ts": 7},
              {"time serie id": 0, "init ts": 1}, {"time serie id": 0, "init ts": last - 3}]
    for options in resets:
        a, b = plain.reset(options=options), cached.reset(options=options)
        for _ in range(5):  # the last start runs into the chronic's end on both
            assert np.array_equal(a.to_vect(), b.to_vect(), equal_nan=True)
            assert a.get_time_stamp() == b.get_time_stamp()
            a, _, done_a, _ = plain.step(plain.action_space({}))
            b, _, done_b, _ = cached.step(cached.action_space({}))
            assert done_a == done_b
            if done_a:
                break


def test_past_the_end_start_fails_as_with_files():
    plain = make_grid_env(CASE14, seed=0, cached_chronics=False)
    cached = make_grid_env(CASE14, seed=0)
    start = int(plain.chronics_handler.max_timestep()) + 5
    errors = []
    for env in (plain, cached):
        with pytest.raises(Exception) as info:  # noqa: PT011 - the same grid2op error on both
            env.reset(options={"time serie id": 0, "init ts": start})
        errors.append(type(info.value))
    assert errors[0] is errors[1]


@pytest.mark.parametrize("grid", ["l2rpn_idf_2023", "l2rpn_neurips_2020_track2"])
def test_grids_with_generated_or_mixed_chronics_keep_grid2ops_own(grid):
    """Random maintenance (idf 2023) would be seeded differently by grid2op's cache, and a
    multi-mix grid (track 2) cannot be cached: both are built as grid2op builds them."""
    from hierzoo.grid.chronics import cacheable

    assert not cacheable(grid)
    env = make_grid_env(grid, seed=0)
    assert not isinstance(env.chronics_handler.real_data, MultifolderWithCache)
    env.reset()


IDF = "l2rpn_idf_2023"


def test_a_locked_outage_env_draws_no_maintenance_and_holds_its_chronics():
    """Locked outages are an episode's only outages: idf's August maintenance, drawn from
    the seed at each reset, is off (the same files otherwise), so its chronics are cached."""
    from hierzoo.grid.chronics import cacheable

    assert cacheable(IDF, maintenance=False) and not cacheable(IDF)
    options = {"time serie id": 1, "init ts": 348, "max step": 200}
    drawn = make_grid_env(IDF, seed=0).reset(options=options)  # grid2op's own draw
    env = make_grid_env(IDF, seed=0, locked_outages=True)
    assert isinstance(env.chronics_handler.real_data, MultifolderWithCache)
    locked = env.reset(options=options)
    assert (drawn.time_next_maintenance >= 0).any() and (locked.time_next_maintenance == -1).all()
    assert np.array_equal(drawn.load_p, locked.load_p)
    assert drawn.get_time_stamp() == locked.get_time_stamp()


@pytest.mark.parametrize("grid", [IDF, CASE14])
def test_a_start_is_checked_against_its_chronic_whatever_was_played_before(grid):
    """Issue 43: idf's chronics are read from files, and the check took the handler's
    ``max_timestep()``, after a reset with "max step" the last episode's end (17 + 200):
    "init ts" 353 was refused after an episode at 17, accepted as the env's first. Every
    episode here is one env's; each start's first steps are the same whatever came before."""
    env = hierzoo.raw_env(grid=grid, max_steps=200, locked_outages=True, shield="none")
    handler = env.grid_env.chronics_handler
    early, late, rows = 17, 353, 576  # both grids' chronics are 576 rows long
    plays: dict[tuple[int, int], list] = {}
    for chronic, start in [(0, late), (0, early), (0, late), (0, early), (1, late),
                           (1, early), (0, late), (0, rows - 2)]:
        before = handler.max_timestep()
        assert last_start(env.grid_env, chronic) == rows - 2
        assert handler.max_timestep() == before  # the check leaves the handler alone
        env.reset(seed=1, options={"time serie id": chronic, "init ts": start, "max step": 200,
                                   "outage_lines": [3]})
        steps = [env.observe("shield_0")["observation"]]
        for _ in range(2):
            if not (env.terminations["shield_0"] or env.truncations["shield_0"]):
                play_cycle(env, dict.fromkeys(env.planners, 0))
                steps.append(env.observe("shield_0")["observation"])
        first = plays.setdefault((chronic, start), steps)
        assert all(np.array_equal(a, b) for a, b in zip(first, steps, strict=True))
    for start in (rows - 1, 600):
        with pytest.raises(ResetOptionError) as err:
            env.reset(seed=1, options={"time serie id": 0, "init ts": start, "max step": 200,
                                       "outage_lines": [3]})
        message = str(err.value)
        assert "\n" not in message and f"1..{rows - 2} (chronic 0 has {rows} rows)" in message
    env.close()
