"""PettingZoo's own conformance tests, for every built-in shield, both modes, two grids."""

from __future__ import annotations

import pytest
from conftest import CASE14, ICAPS
from pettingzoo.test import api_test, seed_test

import hierzoo
from hierzoo.shields import SHIELDS


@pytest.mark.parametrize("grid", [CASE14, ICAPS])
@pytest.mark.parametrize("mode", ["hierarchical", "flat"])
@pytest.mark.parametrize("shield", sorted(SHIELDS))
def test_api_and_seed(grid, mode, shield):
    api_test(hierzoo.env(grid=grid, mode=mode, shield=shield, max_steps=20), num_cycles=8)
    seed_test(lambda: hierzoo.env(grid=grid, mode=mode, shield=shield, max_steps=20),
              num_cycles=8)


def test_two_planners_pass_api_test():
    api_test(hierzoo.env(grid=CASE14, planners=2, max_steps=20), num_cycles=8)


def test_metadata_and_agents():
    e = hierzoo.env(grid=CASE14, planners=3)
    e.reset(seed=1)
    assert e.unwrapped.metadata["is_parallelizable"] is False
    assert e.agents == ["planner_0", "planner_1", "planner_2", "shield_0"]
    assert e.observation_space("planner_0") is e.observation_space("planner_0")
