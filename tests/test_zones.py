"""Several planners, one zone each: connected areas, and actions that stay inside them."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14, ICAPS
from conftest import connected as _connected

import hierzoo
from hierzoo.grid.zones import split_zones


@pytest.mark.parametrize("grid", [CASE14, ICAPS])
@pytest.mark.parametrize("n", [2, 3, 5])
def test_zones_cover_the_grid_with_connected_areas(grid, n):
    env = hierzoo.env(grid=grid, planners=n)
    raw = env.unwrapped
    cls = type(raw.grid_env)
    zones = split_zones(cls.n_sub, cls.line_or_to_subid, cls.line_ex_to_subid, n)
    assert np.array_equal(zones, raw.zones) and set(zones.tolist()) == set(range(n))
    for z in range(n):
        assert _connected(set(np.flatnonzero(zones == z).tolist()), cls.line_or_to_subid,
                          cls.line_ex_to_subid)


def test_each_planner_acts_inside_its_zone():
    env = hierzoo.env(grid=ICAPS, planners=3, mode="hierarchical", shield="none")
    env.reset(seed=0)
    raw = env.unwrapped
    obs = raw.grid_observation
    for i, agent in enumerate(raw.planners):
        g = raw.grounders[agent]
        zone = raw.zones == i
        for kind in ("disconnect_line", "topology"):
            for cand in g.candidates(obs, kind):
                if kind == "topology":
                    assert zone[cand.target]
                else:
                    assert zone[obs.line_or_to_subid[cand.target]] or zone[obs.line_ex_to_subid[cand.target]]
    flat = hierzoo.env(grid=CASE14, planners=2, mode="flat")
    flat.reset(seed=0)
    masks = [flat.observe(a)["action_mask"] for a in flat.unwrapped.planners]
    n_line = flat.unwrapped.grounder.catalog.n_line
    both = masks[0][1 : 1 + n_line] & masks[1][1 : 1 + n_line]
    # only tie lines between the two zones may be switched by both planners
    tie = flat.unwrapped.zones[flat.unwrapped.grid_env.line_or_to_subid] != \
        flat.unwrapped.zones[flat.unwrapped.grid_env.line_ex_to_subid]
    assert not np.any(both & ~tie)


def test_shared_zones_see_the_whole_grid():
    env = hierzoo.env(grid=CASE14, planners=2, zones="shared")
    assert env.unwrapped.grounders["planner_0"] is env.unwrapped.grounders["planner_1"]
    with pytest.raises(ValueError, match="zones must be"):
        hierzoo.env(grid=CASE14, zones="regional")
