"""Building grid envs: a grid file is parsed once per process, and a copy plays the same."""

from __future__ import annotations

import os

import grid2op
import numpy as np
import pandapower
from conftest import ICAPS

from hierzoo import _grid2op
from hierzoo.grid.grids import make_grid_env


def test_a_grid_file_parsed_once_hands_out_copies_of_one_parse():
    path = os.path.join(os.path.dirname(grid2op.__file__), "data", ICAPS, "grid.json")
    parse = pandapower.from_json
    with _grid2op.grid_files_parsed_once():
        assert pandapower.from_json is not parse
        first = pandapower.from_json(path)
        first.line.loc[0, "r_ohm_per_km"] = -1.0  # a backend changes its own net
        second = pandapower.from_json(path)
    assert pandapower.from_json is parse  # the patch is gone outside the block
    assert second is not first and second.line.loc[0, "r_ohm_per_km"] > 0
    assert second.line.equals(pandapower.from_json(path).line)  # what a fresh parse gives


def test_an_env_built_from_the_parsed_grid_plays_as_one_built_from_the_file():
    _grid2op.forget_parsed_grids()
    fresh = make_grid_env(ICAPS, seed=3)  # parses the file
    copied = make_grid_env(ICAPS, seed=3)  # a copy of that parse
    a, b = fresh.reset(seed=3), copied.reset(seed=3)
    for _ in range(4):
        assert np.array_equal(a.to_vect(), b.to_vect(), equal_nan=True)
        act = fresh.action_space.sample()
        a, *_ = fresh.step(act)
        b, *_ = copied.step(copied.action_space.from_vect(act.to_vect()))
    fresh.close()
    copied.close()
