"""The AEC environment's contract: cycle order, infos, termination, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14, ICAPS, run_cycles

import hierzoo
import hierzoo.aec
from hierzoo.actions.intents import INTENTS, Proposal
from hierzoo.aec import INFO_KEYS, MaskedActionError
from hierzoo.cycle import combine
from hierzoo.env_options import EnvOptionError
from hierzoo.grid.grids import UnknownGridError
from hierzoo.grid.reset_options import ResetOptionError
from hierzoo.planners.scripted import DoNothingPlanner, RandomPlanner, ReconnectPlanner


def test_one_cycle_is_one_grid_step_and_infos_are_numeric(case14_env):
    raw = case14_env.unwrapped
    assert run_cycles(case14_env, RandomPlanner(0), 5) == 5
    assert raw.steps == 5
    for agent in case14_env.agents:
        info = case14_env.infos[agent]
        assert tuple(info) == INFO_KEYS
        assert all(isinstance(v, float) for v in info.values())


def test_observations_are_valid_for_every_agent_at_any_time(case14_env):
    for _ in range(3):
        for agent in case14_env.possible_agents:
            obs = case14_env.observe(agent)
            assert case14_env.observation_space(agent).contains(obs)
            assert obs["action_mask"].sum() >= 1
        agent = case14_env.agent_selection
        case14_env.step(int(np.flatnonzero(case14_env.observe(agent)["action_mask"])[0]))


def test_shield_mask_is_the_shield_verdict():
    env = hierzoo.env(grid=CASE14, mode="flat", shield="simulate")
    env.reset(seed=0)
    raw = env.unwrapped
    env.step(1 + int(np.argmax(raw.grid_observation.rho)))  # switch off the hottest line
    mask = env.observe("shield_0")["action_mask"]
    assert mask.tolist() == [0, 1, 0]  # vetoed
    with pytest.raises(MaskedActionError, match="masked out"):
        env.step(0)


def test_same_features_on_every_grid():
    shapes = {}
    for grid in (CASE14, ICAPS, "l2rpn_case14_sandbox_diff_grid"):
        for mode in ("hierarchical", "flat"):
            e = hierzoo.env(grid=grid, mode=mode)
            shapes[grid, mode] = e.observation_space("planner_0")["observation"].shape
    assert {s[1] for s in shapes.values()} == {hierzoo.actions.features.ROW_DIM}
    assert shapes[CASE14, "hierarchical"] == shapes[ICAPS, "hierarchical"] == (len(INTENTS), hierzoo.actions.features.ROW_DIM)
    assert shapes[ICAPS, "flat"][0] > shapes[CASE14, "flat"][0]


def test_step_cap_truncates_and_stepping_after_the_end_is_an_error():
    env = hierzoo.env(grid=CASE14, max_steps=2)
    env.reset(seed=0)
    run_cycles(env, DoNothingPlanner(), 2)
    assert all(env.truncations.values()) and not any(env.terminations.values())
    assert env.unwrapped.failure_mode == "time_limit"
    for _agent in env.agent_iter():
        env.step(None)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(0)


def test_game_over_terminates_every_agent():
    env = hierzoo.env(grid=CASE14, mode="flat", shield="none", max_steps=200)
    env.reset(seed=0)
    run_cycles(env, RandomPlanner(0), 200)
    raw = env.unwrapped
    assert raw.steps < 200 and all(env.terminations.values())
    assert raw.failure_mode in ("overload", "infeasible", "other")
    assert env.infos["planner_0"]["game_over"] == 1.0


def test_reconnect_planner_reconnects_an_unlocked_outage():
    env = hierzoo.env(grid=CASE14, mode="hierarchical", shield="none")
    env.reset(seed=0, options={"init state": {"set_line_status": [(3, -1)]}})
    assert not env.unwrapped.grid_observation.line_status[3]
    run_cycles(env, ReconnectPlanner(), 1)
    assert env.unwrapped.grid_observation.line_status[3]


def test_two_planners_are_combined_as_the_grids_rules_allow():
    env = hierzoo.env(grid=CASE14, mode="flat", planners=2, shield="none")
    env.reset(seed=0)
    raw = env.unwrapped
    g, obs = raw.grounder, raw.grid_observation
    a = Proposal(g.line_action(3, -1), "disconnect_line", 3)
    b = Proposal(g.line_action(5, -1), "disconnect_line", 5)
    merged = combine([a, b], lambda act: raw.cycle.legal(obs, act))  # one line a step here
    assert merged.action == a.action and merged.skipped == 1
    merged = combine([a, b], lambda act: True)  # rules that allow both
    assert (merged.action.line_set_status[[3, 5]] == -1).all() and len(merged.parts) == 2
    assert combine([Proposal(g.do_nothing(), "do_nothing"), b], lambda act: False).action == b.action


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"grid": "no_such_grid"}, UnknownGridError, "bundled grids are .*l2rpn_case14_sandbox"),
        ({"shield": "magic"}, ValueError, "unknown shield 'magic': use one of none, simulate"),
        ({"planners": 0}, ValueError, "planners must be an integer >= 1"),
        ({"mode": "deep"}, ValueError, "unknown mode"),
        ({"max_steps": 0}, ValueError, "max_steps"),
        ({"budget": 0}, ValueError, "budget must be an integer >= 1"),
        ({"zones": "x"}, ValueError, "zones must be one of auto, shared, areas or a JSON file"),
    ],
)
def test_bad_configuration_is_a_clear_error(kwargs, error, match):
    with pytest.raises(error, match=match):
        hierzoo.env(**kwargs)


@pytest.mark.parametrize("kwargs", [{"shield": "magic"}, {"mode": "deep"}, {"zones": "x"},
                                    {"budget": 0}])
def test_bad_configuration_is_refused_before_a_grid_is_built(monkeypatch, kwargs):
    """These four were once checked only after the grid was built, which then stayed open."""
    def no_grid(*args, **options):
        raise AssertionError("a grid was built")

    monkeypatch.setattr(hierzoo.aec, "make_grid_env", no_grid)
    with pytest.raises(EnvOptionError):
        hierzoo.env(**kwargs)


def test_a_grid_built_for_an_env_that_fails_is_closed(monkeypatch):
    closed = []

    class Grid:
        def close(self):
            closed.append(True)

    def refuses(*args, **options):
        raise ValueError("the cycle refuses")

    monkeypatch.setattr(hierzoo.aec, "make_grid_env", lambda *a, **k: Grid())
    monkeypatch.setattr(hierzoo.aec, "DecisionCycle", refuses)
    with pytest.raises(ValueError, match="the cycle refuses"):
        hierzoo.raw_env()
    assert closed == [True]


def test_outage_lines_on_an_env_without_locked_outages_names_the_option():
    env = hierzoo.raw_env(grid=CASE14)
    with pytest.raises(ResetOptionError, match=r"locked_outages=True"):
        env.reset(seed=0, options={"outage_lines": [3]})
    env.close()


@pytest.mark.parametrize("action", [99, -1, 1.5, "x"])
def test_action_outside_the_space_is_refused(case14_env, action):
    with pytest.raises(ValueError, match="planner_0: action"):
        case14_env.step(action)


def test_masked_planner_action_is_refused_then_optionally_noop():
    env = hierzoo.env(grid=CASE14, mode="hierarchical")
    env.reset(seed=0)
    reco = INTENTS.index("reconnect_line")
    assert env.observe("planner_0")["action_mask"][reco] == 0  # nothing is out
    with pytest.raises(MaskedActionError, match="reconnect|masked out"):
        env.step(reco)
    env = hierzoo.env(grid=CASE14, mode="hierarchical", on_masked="noop")
    env.reset(seed=0)
    env.step(reco)
    assert env.unwrapped.proposal.kind == "do_nothing"
