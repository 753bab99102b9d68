"""Chronics in memory (hierzoo.grid.chronics, on by default) play the episodes files would."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14, ICAPS
from grid2op.Chronics import Multifolder, MultifolderWithCache

from hierzoo import _grid2op
from hierzoo.grid.grids import make_grid_env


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
