"""PettingZoo's own conformance tests: every built-in shield, and both modes on two grids.

The API (spaces, masks, the agent order, seeding) is the env's, not the shield's; what a
shield adds is its own agent's turn. So each shield is tested once, in one (mode, grid) of
a rotation, and the simulate shield in all four: every shield, mode and grid is covered in
12 cases instead of the 36 of the full product."""

from __future__ import annotations

import pytest
from conftest import CASE14, ICAPS
from pettingzoo.test import api_test, seed_test

import hierzoo
from hierzoo.shields import SHIELDS

COMBOS = [("hierarchical", CASE14), ("flat", ICAPS), ("flat", CASE14), ("hierarchical", ICAPS)]
CASES = sorted({(shield, *COMBOS[i % len(COMBOS)]) for i, shield in enumerate(sorted(SHIELDS))}
               | {("simulate", mode, grid) for mode, grid in COMBOS})


def test_the_cases_cover_every_shield_mode_and_grid():
    assert {c[0] for c in CASES} == set(SHIELDS)
    assert {c[1:] for c in CASES} == set(COMBOS)


@pytest.mark.parametrize(("shield", "mode", "grid"), CASES)
def test_api_and_seed(shield, mode, grid):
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
