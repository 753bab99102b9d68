"""Evaluation: scenarios and split, record fields, determinism, failure modes, bad inputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]

import hierzoo  # noqa: E402
from eval import evaluate  # noqa: E402
from hierzoo.atomic import atomic_write  # noqa: E402
from hierzoo.controllers import resolve_controller  # noqa: E402
from hierzoo.evaluation.episodes import RECORD_FIELDS, run_episode  # noqa: E402
from hierzoo.evaluation.scenarios import (  # noqa: E402
    CHRONICS,
    EVAL_STARTS,
    get_scenario,
    grid_layout,
    scenarios,
    stress_case_allowed,
    stress_training_pool,
    training_start_allowed,
)
from hierzoo.grid.failures import classify  # noqa: E402
from hierzoo.planner import Planner  # noqa: E402
from hierzoo.planners.policy import CheckpointError, RowPolicy, save_checkpoint  # noqa: E402
from hierzoo.planners.scripted import DoNothingPlanner  # noqa: E402

ISSUE_FIELDS = ["controller", "scenario", "grid", "episode", "seed", "chronic", "start",
                "outage_line", "steps", "max_steps", "reward", "max_rho", "mean_margin",
                "min_margin", "vetoes", "failure_mode", "simulations", "wall_s"]


def _run(args: list[str]) -> int:
    return evaluate.main([*args, "--quiet"])


def _records(path: Path) -> list[dict]:
    return json.loads(path.read_text())["records"]


def _no_wall(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in records]


# ----- scenarios and the split ------------------------------------------------------------------
def test_scenarios_are_fixed_and_fit_their_chronics():
    sizes = {name: len(s.episodes) for name, s in scenarios().items()}
    assert sizes == {"nominal": 30, "stress": 20, "stress_wide": 100, "stress_val": 100,
                     "unseen": 20, "icaps": 20, "idf": 20, "idf_stress": 60, "idf_val": 60}
    lengths = {"l2rpn_case14_sandbox": 575, "l2rpn_case14_sandbox_diff_grid": 575,
               "l2rpn_icaps_2021": 287, "l2rpn_idf_2023": 575}
    for s in scenarios().values():
        assert [ep.index for ep in s.episodes] == list(range(len(s.episodes)))
        assert len({(ep.chronic, ep.start, ep.outage_line, ep.outage_lines)
                    for ep in s.episodes}) == len(s.episodes)
        assert {ep.chronic for ep in s.episodes} == set(CHRONICS[s.grid])
        assert all(ep.start + s.max_steps <= lengths[s.grid] for ep in s.episodes)
        assert grid_layout(s.grid)[:2] == (CHRONICS[s.grid], lengths[s.grid])  # grid2op's own
    committed = json.loads((ROOT / "hierzoo" / "data" / "stress_cases.json").read_text())["eval_ids"]
    assert [ep.case_id for ep in get_scenario("stress").episodes] == committed


def test_train_eval_split():
    for s in ("nominal", "stress", "unseen"):
        for ep in get_scenario(s).episodes:
            assert not training_start_allowed(ep.chronic, ep.start)
            assert not training_start_allowed(ep.chronic_index, ep.start)
            assert (ep.chronic, ep.start) in EVAL_STARTS
    assert training_start_allowed("0000", 5) and training_start_allowed(1, 301)
    assert not training_start_allowed("0000", 50, margin=2)  # 48 is a stress start
    assert not training_start_allowed(0, 5, grid="l2rpn_icaps_2021")  # zero-shot grid
    pool = stress_training_pool()
    assert pool and all(stress_case_allowed(c["chronic"], c["start"], c["line"]) for c in pool)
    for ep in get_scenario("stress").episodes:
        assert not stress_case_allowed(ep.chronic_index, ep.start, ep.outage_line)


# ----- records -----------------------------------------------------------------------------------
def test_results_files_fields_and_summary(tmp_path):
    out = tmp_path / "res.json"
    assert _run(["--controller", "reconnect+simulate", "--scenario", "stress", "--episodes", "2",
                 "--max-steps", "30", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert list(RECORD_FIELDS[: len(ISSUE_FIELDS)]) == ISSUE_FIELDS
    for r in doc["records"]:
        assert set(ISSUE_FIELDS) <= set(r)
        assert r["controller"] == "reconnect+simulate" and r["scenario"] == "stress"
        assert r["max_steps"] == 30 and r["outage_line"] is not None
        assert r["max_rho"] >= r["initial_rho"] and r["min_margin"] == pytest.approx(1 - r["max_rho"])
    assert doc["seeds"]["episodes"] == [0, 1]
    assert {"grid2op", "lightsim2grid", "hierzoo", "torch"} <= set(doc["versions"])
    s = doc["summary"]
    assert s["n"] == 2 and {"mean", "ci95"} <= set(s["steps"]) and 0 <= s["survival_rate"] <= 1
    assert out.with_suffix(".csv").read_text().splitlines()[0].startswith("controller,scenario")
    assert "| stress | reconnect+simulate | 2 |" in out.with_suffix(".md").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.csv", "res.journal.jsonl",
                                                          "res.json", "res.md"]


def test_another_runs_results_are_never_overwritten(tmp_path, capsys):
    """Another controller into the same --out once replaced its results silently; the same
    run again (after a commit, say) still replaces its own."""
    out = tmp_path / "res.json"
    run = ["--scenario", "stress", "--episodes", "1", "--max-steps", "5", "--out", str(out)]
    assert _run(["--controller", "expert", *run]) == 0
    kept = out.read_text()
    capsys.readouterr()
    assert evaluate.main(["--controller", "donothing", *run]) == 2  # with its bar: not drawn
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "journals another run (it differs in controllers)" in err[0]
    assert out.read_text() == kept
    assert _run(["--controller", "expert", *run]) == 0
    # the same learned controller after its checkpoint changed (more training): replaced too
    policy, out2 = tmp_path / "p.pt", tmp_path / "learned.json"
    learned = ["--controller", "hier+shield", "--checkpoint", str(policy), *run[:-1], str(out2)]
    for seed in (0, 1):
        torch.manual_seed(seed)
        net = RowPolicy(hidden=8)
        save_checkpoint(policy, {"model": net.state_dict(), "config": net.config(),
                                 "mode": "hierarchical"})
        assert _run(learned) == 0


@pytest.mark.slow
def test_same_seed_same_records_with_one_or_two_workers(tmp_path):
    args = ["--controller", "random+shield", "--scenario", "nominal", "--episodes", "3",
            "--max-steps", "40", "--seed", "7"]
    assert _run([*args, "--workers", "1", "--out", str(tmp_path / "a.json")]) == 0
    assert _run([*args, "--workers", "2", "--out", str(tmp_path / "b.json")]) == 0
    a, b = _records(tmp_path / "a.json"), _records(tmp_path / "b.json")
    assert _no_wall(a) == _no_wall(b)
    assert [r["seed"] for r in a] == [7000, 7001, 7002]
    assert sum(r["vetoes"] for r in a) > 0  # the shield did work: the runs are not trivial


def test_icaps_episode_does_not_depend_on_the_previous_one():
    """grid2op's opponent keeps state across resets; the loop makes each episode canonical."""
    scen = get_scenario("icaps")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 60}, mode="flat", shield="none")
    ep = scen.episodes[2]  # starts at "init ts" 8: the fast-forward runs with the opponent

    def run(e):
        return run_episode(env, DoNothingPlanner(), scen, e, 2, "donothing", 60)

    first = run(ep)
    run(scen.episodes[5])
    assert _no_wall([run(ep)]) == _no_wall([first])
    env.close()


def test_controllers_sharing_a_workers_grid_env_play_the_records_of_fresh_envs():
    """A worker keeps one Grid2Op env per grid for every controller (run_task): an episode
    played after other controllers' episodes on it is the one a fresh env plays."""
    from hierzoo.evaluation import episodes as ev

    def task(name, index):
        return ev.Task(resolve_controller(name), "stress", index, 7000 + index, 8)

    ev.close_workers()
    fresh = ev.run_task(task("expert", 1))
    ev.close_workers()
    ev.run_task(task("random+shield", 0))
    ev.run_task(task("donothing", 3))
    shared = ev.run_task(task("expert", 1))
    assert ev.cached_envs() == (1, 3)  # three controllers, one grid env
    ev.close_workers()
    assert _no_wall([shared]) == _no_wall([fresh]) and fresh["steps"] > 0


def test_an_env_on_a_given_grid_env_leaves_it_open_and_refuses_other_options():
    grid_env = hierzoo.make_grid_env("l2rpn_case14_sandbox")
    env = hierzoo.raw_env(grid="l2rpn_case14_sandbox", grid_env=grid_env, max_steps=3)
    env.reset(seed=1)
    assert env.grid_env is grid_env
    env.close()
    assert grid_env.reset() is not None  # still open: its builder closes it
    for bad in ({"grid": "l2rpn_icaps_2021"}, {"seed": 1}, {"locked_outages": True}):
        with pytest.raises(ValueError, match="grid_env is an env of 'l2rpn_case14_sandbox'"):
            hierzoo.raw_env(**{"grid": "l2rpn_case14_sandbox", "grid_env": grid_env, **bad})
    grid_env.close()


# ----- failure modes, decided from grid2op's info ------------------------------------------------
class _Disconnect(Planner):
    """Switches off one line at the first step (flat layout)."""

    def __init__(self, line: int):
        self.line = line

    def act(self, observation, context=None) -> int:
        return 1 + self.line if observation["action_mask"][1 + self.line] else 0


@pytest.fixture(scope="module")
def stress_env():
    scen = get_scenario("stress")
    env = hierzoo.raw_env(**scen.env_kwargs(), mode="flat", shield="none")
    yield scen, env
    env.close()


def test_failure_modes_of_constructed_episodes(stress_env):
    scen, env = stress_env
    nominal = get_scenario("nominal")
    ep = nominal.episodes[0]
    # time limit: do nothing on a quiet start for 10 steps
    rec = run_episode(env, DoNothingPlanner(), nominal, ep, 0, "donothing", 10)
    assert (rec["failure_mode"], rec["steps"], rec["survived"]) == ("time_limit", 10, True)
    # overload: line 17 locked out at 0001@48, do nothing: protections trip lines in 3 steps
    case = next(e for e in scen.episodes if e.case_id == "0001@48/L17")
    rec = run_episode(env, DoNothingPlanner(), scen, case, 0, "donothing", 200)
    assert (rec["failure_mode"], rec["steps"]) == ("overload", 3)
    assert rec["max_rho"] > 1.0
    # infeasible: switching off line 18 islands the grid, the power flow fails
    rec = run_episode(env, _Disconnect(18), nominal, ep, 0, "cut18", 200)
    assert (rec["failure_mode"], rec["steps"]) == ("infeasible", 1)
    assert "disc_lines" in env.last_grid_info and env.last_grid_info["exception"]


def test_classify_other_and_time_limit():
    assert classify(False, {}) == "time_limit"
    assert classify(True, {"disc_lines": np.full(3, -1), "exception": [ValueError("x")]}) == "other"
    # an accumulated redispatch that the dispatch can no longer meet (seen on icaps)
    from grid2op.Exceptions import ImpossibleRedispatching

    stuck = {"disc_lines": np.full(3, -1), "exception": [ImpossibleRedispatching("x")]}
    assert classify(True, stuck) == "infeasible"


# ----- controllers, learned checkpoints ---------------------------------------------------------
def _checkpoint(path: Path, mode: str) -> Path:
    torch.manual_seed(0)
    net = RowPolicy(hidden=16)
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(), "mode": mode})
    return path


def test_learned_controllers_run_from_a_checkpoint(tmp_path):
    hier = _checkpoint(tmp_path / "hier.pt", "hierarchical")
    flat = _checkpoint(tmp_path / "flat.pt", "flat")
    for ctrl, ckpt, scen in (("hier+cbf", hier, "stress"), ("hier", hier, "icaps"),
                             ("flat+shield", flat, "nominal")):
        out = tmp_path / f"{ctrl}-{scen}.json"
        assert _run(["--controller", ctrl, "--scenario", scen, "--episodes", "1",
                     "--max-steps", "15", "--checkpoint", str(ckpt), "--out", str(out)]) == 0
        doc = json.loads(out.read_text())
        assert doc["controller"]["checkpoint_sha256"] and doc["records"][0]["steps"] >= 1
    spec = resolve_controller("hier+shield", hier)
    assert (spec.mode, spec.shield) == ("hierarchical", "simulate")
    (tmp_path / "run").mkdir()  # a training run directory, as train/ppo.py --resume takes
    run_ckpt = _checkpoint(tmp_path / "run" / "checkpoint.pt", "hierarchical")
    assert resolve_controller("hier+shield", tmp_path / "run").checkpoint == str(run_ckpt)
    with pytest.raises(CheckpointError, match="holds a flat policy"):
        resolve_controller("hier", flat)


# ----- bad inputs: one line, exit code 2, earlier results untouched ------------------------------
@pytest.mark.parametrize("args,message", [
    (["--controller", "nope"], "unknown controller 'nope'"),
    (["--controller", "random+wall"], "no shield 'wall'"),
    (["--scenario", "mars"], "known scenarios are nominal, stress, stress_wide, stress_val, unseen, icaps"),
    (["--controller", "hier", "--checkpoint", "/nonexistent/hier.pt"], "does not exist"),
    (["--controller", "flat", "--checkpoint", "CORRUPT"], "corrupt"),
    (["--episodes", "0"], "--episodes must be between 1 and 20"),
    (["--episodes", "21"], "--episodes must be between 1 and 20"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--task-timeout", "-1"], "--task-timeout must be >= 0 seconds (0: no limit)"),
    (["--out", "FILE/res.json"], "cannot write --out"),
    (["--out", "DIR"], "is a directory"),
    (["--episodes", "two"], "invalid int value"),
])
def test_bad_inputs_are_one_line_errors(tmp_path, capsys, args, message):
    out = tmp_path / "res.json"
    out.write_text("EARLIER RESULTS")
    (tmp_path / "bad.pt").write_bytes(b"\x80not a torch file")
    (tmp_path / "file").write_text("x")
    (tmp_path / "dir").mkdir()
    subst = {"CORRUPT": str(tmp_path / "bad.pt"), "FILE/res.json": str(tmp_path / "file" / "r.json"),
             "DIR": str(tmp_path / "dir")}
    base = {"--controller": "donothing", "--scenario": "stress", "--out": str(out)}
    given = dict(zip(args[::2], [subst.get(a, a) for a in args[1::2]], strict=True))
    argv = [x for k, v in {**base, **given}.items() for x in (k, v)]
    try:
        code = evaluate.main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err and "Traceback" not in err
    assert out.read_text() == "EARLIER RESULTS"


def test_cli_error_from_a_real_process(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "eval" / "evaluate.py"), "--controller",
                           "nope", "--scenario", "stress", "--out", str(tmp_path / "r.json")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert "unknown controller" in proc.stderr and not list(tmp_path.iterdir())


def test_a_failed_write_leaves_the_earlier_file_whole(tmp_path):
    out = tmp_path / "res.json"
    out.write_text("EARLIER RESULTS")

    def explode(fh):
        fh.write("half of it")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(out, explode)
    assert out.read_text() == "EARLIER RESULTS" and [p.name for p in tmp_path.iterdir()] == ["res.json"]


def test_expert_is_bounded_and_quiet_out_of_danger(stress_env):
    scen, _ = stress_env
    spec = resolve_controller("expert")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 40}, **spec.env_kwargs())
    expert = spec.make_planner()
    env.reset(seed=0, options=scen.reset_options(scen.episodes[4], 40))  # 0000@240/L1: rho 1.26
    acted_in_danger = quiet = 0
    while not (env.terminations["shield_0"] or env.truncations["shield_0"]):
        obs = env.grid_observation
        before = expert.simulations
        action = expert.act(env.observe("planner_0"), env.planner_context("planner_0"))
        spent = expert.simulations - before
        assert spent <= expert.max_simulations
        reconnectable = np.any(~obs.line_status & (obs.time_before_cooldown_line == 0))
        if obs.rho.max() <= expert.rho_danger and not reconnectable:
            assert (spent, action) == (0, 0)
            quiet += 1
        elif action != 0:
            acted_in_danger += 1
        env.step(action)
        env.step(int(env.observe("shield_0")["action_mask"].argmax()))
    assert acted_in_danger > 0 and quiet > 0
    env.close()


def test_a_written_file_is_readable_as_open_would_leave_it(tmp_path):
    """Not the temporary file's owner-only 0o600: a new file gets 0o666 less the umask (a
    results file, a checkpoint others load), an existing one keeps its own mode."""
    import os

    umask = os.umask(0)  # read it (set, then set back)
    os.umask(umask)
    atomic_write(tmp_path / "new.json", lambda fh: fh.write("{}"))
    kept = tmp_path / "kept.json"
    kept.write_text("old")
    kept.chmod(0o640)
    atomic_write(kept, lambda fh: fh.write("new"))
    assert (tmp_path / "new.json").stat().st_mode & 0o777 == 0o666 & ~umask
    assert kept.stat().st_mode & 0o777 == 0o640 and kept.read_text() == "new"
