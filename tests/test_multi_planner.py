"""Several zonal planners on the 118-substation grid: training, evaluation, zones, limits."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CASE14, without_wall
from conftest import connected as _connected

import hierzoo
from hierzoo import _grid2op
from hierzoo.actions.intents import Proposal
from hierzoo.controllers import (
    CHECKPOINT_DIR,
    UnknownControllerError,
    resolve_controller,
)
from hierzoo.cycle import combine, play_cycle
from hierzoo.evaluation.episodes import run_episode, run_task
from hierzoo.evaluation.scenarios import get_scenario, grid_scenario
from hierzoo.grid.zones import split_zones
from hierzoo.planners.policy import CheckpointError, check_planners, load_checkpoint
from hierzoo.planners.scripted import DoNothingPlanner, RandomPlanner

REPO = Path(__file__).resolve().parents[1]
IDF = "l2rpn_idf_2023"
#: The scripts' subprocesses import this checkout's package, not an installed one.
CHECKOUT = {**os.environ, "PYTHONPATH": str(REPO)}


@pytest.fixture(scope="module")
def idf4():
    env = hierzoo.env(grid=IDF, planners=4, mode="flat", shield="none", max_steps=200)
    yield env
    env.close()


def test_idf_zones_are_connected_and_cover_the_grid(idf4):
    cls = type(idf4.unwrapped.grid_env)
    for n in (1, 2, 4, 8):
        zones = split_zones(cls.n_sub, cls.line_or_to_subid, cls.line_ex_to_subid, n)
        assert zones.shape == (118,) and set(zones.tolist()) == set(range(n))  # covers, none empty
        for z in range(n):
            assert _connected(set(np.flatnonzero(zones == z).tolist()), cls.line_or_to_subid,
                              cls.line_ex_to_subid), (n, z)
    assert np.array_equal(idf4.unwrapped.zones, split_zones(
        cls.n_sub, cls.line_or_to_subid, cls.line_ex_to_subid, 4))


def test_merged_proposals_are_what_the_grids_rules_accept(idf4):
    """Four random zonal planners (flat: line switches, splits) on idf, whose rules allow one
    line and one substation changed per area and step: every merge is legal by the env's own
    rules object at that step, some merges act in two areas at once, and some are skipped."""
    raw = idf4.unwrapped
    rules = _grid2op.game_rules(raw.grid_env)
    areas = [set(a) for a in _grid2op.rule_areas(raw.grid_env)]
    seen = {"skipped": 0, "cycles": 0, "two_areas": 0}

    def check(env, decision):
        action = decision.proposal.action
        assert rules(action, env.grid_env)[0]  # the live env's rules, not hierzoo's counts
        _, subs = action.get_topological_impact(env.grid_observation.line_status)
        seen["two_areas"] += sum(bool(set(np.flatnonzero(subs)) & a) for a in areas) > 1
        seen["skipped"] += decision.proposal.skipped
        seen["cycles"] += 1

    for seed in range(12):  # random switching ends most episodes within a few steps
        if seen["cycles"] >= 20:
            break
        idf4.reset(seed=seed)
        planner = RandomPlanner(seed)
        for _ in range(15):
            info = play_cycle(idf4, planner, check)
            assert info["illegal"] == 0 and info["merge_skipped"] >= 0  # grid2op agrees
            if idf4.terminations["shield_0"] or idf4.truncations["shield_0"]:
                break
    assert seen["cycles"] >= 20 and seen["skipped"] > 0 and seen["two_areas"] > 0


def test_two_areas_change_a_substation_each_in_one_step_and_a_refused_merge_is_never_made():
    env = hierzoo.raw_env(grid=IDF, mode="flat", zones="areas", shield="none", max_steps=5)
    env.reset(seed=0)
    grid, cycle = env.grid_env, env.cycle
    obs, *_ = grid.step(grid.action_space({}))  # past the first step, which grid2op waves through
    splits = {}  # the first catalogued split of each area
    for i, t in enumerate(cycle.grounder.catalog.topologies):
        splits.setdefault(int(env.zones[t.sub]), cycle.grounder.topology_action(obs, i))
    first, second = (Proposal(splits[z], "topology") for z in (0, 1))
    merged = combine([first, second], lambda a: cycle.legal(obs, a))
    assert merged.skipped == 0 and len(merged.parts) == 2  # one substation in each area
    assert merged.action.get_topological_impact(obs.line_status)[1].sum() == 2
    lines = _grid2op.game_rules(grid).lines_id_by_area[0][:2]  # two lines of one area
    one, two = (Proposal(cycle.grounder.line_action(li, -1), "disconnect_line") for li in lines)
    refused = combine([one, two], lambda a: cycle.legal(obs, a))
    assert refused.skipped == 1 and refused.action is one.action
    assert not _grid2op.game_rules(grid)(one.action + two.action, grid)[0]  # grid2op agrees
    _, _, _, info = grid.step(merged.action)
    assert not info["is_illegal"]  # grid2op's own step takes the two-area merge
    env.close()


def test_controller_names_carry_the_planners():
    spec = resolve_controller("expert", planners=4)
    assert (spec.name, spec.planners) == ("expert@4", 4)
    assert spec.env_kwargs() == {"mode": "flat", "shield": "none", "planners": 4,
                                 "zones": "auto", "judge_merge": True, "idle_zones": True,
                                 "sequential": False}
    assert resolve_controller("hier+shield@2") == resolve_controller("hier+shield", planners=2)
    assert resolve_controller("expert", planners=1).name == "expert"
    for bad, planners in (("expert@x", None), ("expert@2", 3), ("expert", 0)):
        with pytest.raises(UnknownControllerError):
            resolve_controller(bad, planners=planners)


def test_checkpoint_planners_rules(tmp_path):
    shipped = load_checkpoint(CHECKPOINT_DIR / "hier.pt")  # predates the flag: 1, shared
    for n in (1, 2, 4):
        check_planners(shipped, n)
    check_planners({"planners": 2, "sharing": "independent"}, 2)
    with pytest.raises(CheckpointError, match="independent weights for 2 planners.*--planners 2"):
        check_planners({"planners": 2, "sharing": "independent"}, 4)
    with pytest.raises(CheckpointError, match="planners=0"):
        check_planners({"planners": 0}, 1)


def test_grid_scenarios_interleave_chronics_and_starts():
    s = grid_scenario(IDF)
    assert s.name == f"grid:{IDF}" and len(s.episodes) == 20 and s.max_steps == 200
    assert [e.chronic_index for e in s.episodes[:4]] == [0, 1, 0, 1]
    assert [e.start for e in s.episodes[:4]] == [0, 0, 36, 36]
    idf = get_scenario("idf")  # the named scenario is the grid's own
    assert [(e.chronic, e.start) for e in idf.episodes] == \
        [(e.chronic, e.start) for e in s.episodes]
    with pytest.raises(ValueError, match="bundled grids are .*l2rpn_idf_2023"):
        get_scenario("grid:nowhere")


def test_idf_episodes_with_its_opponent_are_seeded(idf4):
    """Same seed, same record, whatever the env played before: the multi-area opponent's
    per-area schedules too (each area's GeometricOpponent kept the previous episode's
    duration: without resetting them, this episode's attacks changed)."""
    scenario = get_scenario("idf")
    planner = DoNothingPlanner()

    def play(index: int, steps: int) -> dict:
        return run_episode(idf4.unwrapped, planner, scenario, scenario.episodes[index],
                           index, "donothing", steps)

    first = play(1, 200)
    play(0, 60)  # a shorter episode in between
    again = play(1, 200)
    assert first["steps"] == 200 and without_wall(first) == without_wall(again)


def test_evaluate_cli_on_any_grid_with_planners(tmp_path):
    out = tmp_path / "x.json"
    cmd = [sys.executable, "eval/evaluate.py", "--grid", IDF, "--controller", "expert",
           "--planners", "4", "--episodes", "2", "--max-steps", "10", "--quiet",
           "--out", str(out)]
    res = subprocess.run(cmd, cwd=REPO, env=CHECKOUT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert doc["controller"]["name"] == "expert@4" and doc["controller"]["planners"] == 4
    assert doc["scenario"]["name"] == f"grid:{IDF}" and doc["scenario"]["grid"] == IDF
    assert [r["planners"] for r in doc["records"]] == [4, 4]
    assert [(r["chronic"], r["start"]) for r in doc["records"]] == \
        [("2035-01-15_0", 0), ("2035-08-20_0", 0)]
    bad = subprocess.run([*cmd[:3], "nowhere", *cmd[4:]], cwd=REPO, env=CHECKOUT,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "l2rpn_idf_2023" in bad.stderr and "nowhere" in bad.stderr


@pytest.mark.slow
def test_ppo_trains_two_planners_then_runs_as_two_and_four_on_idf(tmp_path):
    out = tmp_path / "zones2"
    res = subprocess.run([sys.executable, "train/ppo.py", "--planners", "2", "--total-steps",
                          "64", "--num-envs", "2", "--num-steps", "16", "--out", str(out),
                          "--no-progress"],
                         cwd=REPO, env=CHECKOUT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ckpt = out / "checkpoint.pt"
    data = load_checkpoint(ckpt)
    assert (data["planners"], data["sharing"], data["global_step"]) == (2, "shared", 64)
    assert data["args"]["planners"] == 2 and data["grid"] == CASE14
    for n in (2, 4):
        spec = resolve_controller("hier+shield", ckpt, planners=n)
        rec = run_task((spec, "idf", 0, 0, 5))
        assert rec["planners"] == n and rec["failure_mode"] != "error", rec["error"]
        assert rec["steps"] == 5 or rec["failure_mode"] != "time_limit"


def test_paper_table_x_rows_and_a_bad_grid(tmp_path, capsys):
    sys.path.insert(0, str(REPO))
    from eval import paper

    plan = paper.runs()
    assert plan["idf"] == ["donothing", "expert", "expert@2", "expert@areas", "expert@4",
                           "hier+simulate", "hier+simulate@2", "hier+simulate@areas",
                           "hier+simulate@4", "hier+safer", "hier+safer@2", "hier+safer@areas",
                           "hier+safer@4", "hier+safer@areas,nojudge,noidle",
                           "hier+safer@areas,nojudge", "hier+safer@areas,noidle",
                           "hier+safer@areas,seq", "optim", "donothing+projection"]
    assert plan["idf_stress"] == plan["idf"]  # Table XVII: Table X's rows under locked outages
    other = paper.select_tables("all", paper.zones_table("rte_case118_example"))
    assert paper.runs(other)["grid:rte_case118_example"] == [  # no areas in its rules
        c for c in plan["idf"] if "@areas" not in c]
    assert paper.main(["--quick", "--grid", "nowhere", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nowhere" in err and "l2rpn_idf_2023" in err


@pytest.mark.slow
def test_ppo_with_three_planners_resumes_to_the_same_weights(tmp_path):
    """A killed 3-planner run replays its workers' episodes (one action per planner per
    step) and ends on the uninterrupted run's weights."""
    sys.path.insert(0, str(REPO / "tests"))
    from test_ppo import assert_same_run, ppo

    tiny = ["--planners", "3", "--mode", "hierarchical", "--num-envs", "2", "--num-steps",
            "8", "--total-steps", "48", "--save-every", "1", "--no-progress"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert ppo.main([*tiny, "--out", str(full)]) == 0
    assert ppo.main([*tiny, "--out", str(cut), "--stop-after", "2"]) == 0
    stopped = load_checkpoint(cut / "checkpoint.pt")
    assert stopped["update"] == 2 and stopped["planners"] == 3
    assert any(isinstance(a, list) and len(a) == 3
               for w in stopped["rng"]["workers"] for a in w["actions"])
    assert ppo.main(["--resume", str(cut), "--no-progress"]) == 0
    assert_same_run(full / "checkpoint.pt", cut / "checkpoint.pt")


@pytest.mark.parametrize("grid", [IDF, CASE14])
def test_the_rules_judge_an_observation_as_they_judge_the_live_env(grid):
    """hierzoo asks the grid's rules object at the observed state (so grid2op's Runner path,
    whose env the agent never holds, judges alike): on random line switches, with cooldowns
    made along the way, it agrees with the rules asked of the live env every time."""
    env = hierzoo.make_grid_env(grid, seed=0)
    env.reset()
    rules, params = _grid2op.game_rules(env), env.parameters
    obs, *_ = env.step(env.action_space({}))
    rng = np.random.default_rng(0)
    legal = 0
    for k in range(120):
        lines = rng.choice(env.n_line, int(rng.integers(1, 4)), replace=False)
        act = env.action_space({"set_line_status": [(int(li), int(rng.choice([-1, 1])))
                                                    for li in lines]})
        ours = _grid2op.legal_by_rules(rules, params, obs, act)[0]
        assert ours == bool(rules(act, env)[0]), (k, lines)
        legal += ours
        if k % 30 == 0 and ours:  # step into cooldowns
            obs, _, done, _ = env.step(act)
            if done:
                obs = env.reset()
    assert 0 < legal < 120
    env.close()
