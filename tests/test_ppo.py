"""The PPO learner: a tiny run that transfers zero-shot, exact resumption, loud bad checkpoints."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CASE14, ICAPS, load_script, run_cycles

import hierzoo
from hierzoo import _grid2op
from hierzoo.planners.policy import CheckpointError, PolicyPlanner, load_checkpoint
from hierzoo.training.collector import EpisodeRunner, EpisodeSampler
from hierzoo.workers import KILL_ENV

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "train" / "ppo.py"
ppo = load_script("train/ppo.py")

PAYLOAD = ("model", "config", "mode", "grid", "args", "optimizer", "rng", "global_step",
           "update", "code_version")
#: A small flat run: 6 updates of 2 x 16 steps, a checkpoint after every update.
TINY = ["--mode", "flat", "--num-envs", "2", "--num-steps", "16", "--total-steps", "192",
        "--save-every", "1", "--no-progress"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """One unbroken TINY run (6 updates), the run that every resumed, killed or validated
    run of this module must end as: played once, not once per test (conftest.WORKER_GROUPS
    keeps these tests on one test worker)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    assert ppo.main([*TINY, "--out", str(out)]) == 0
    return out


def cli(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model"]


def assert_same_run(a: Path, b: Path) -> None:
    da, db = load_checkpoint(a), load_checkpoint(b)
    assert da["global_step"] == db["global_step"] and da["update"] == db["update"]
    for k, v in da["model"].items():
        assert torch.equal(v, db["model"][k]), k
    sa, sb = da["optimizer"]["state"], db["optimizer"]["state"]
    for k in sa:
        assert all(torch.equal(sa[k][n], sb[k][n]) for n in sa[k]), k


@pytest.mark.slow
def test_tiny_cli_run_then_zero_shot_on_icaps(tmp_path):
    out = tmp_path / "run"
    # 600 s: at a load of 15 on 2 cores, the run (its workers start and build envs) took > 120 s
    res = cli("--total-steps", "256", "--num-steps", "64", "--num-envs", "2", "--out", str(out),
              timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    data = load_checkpoint(out / "checkpoint.pt")
    assert all(k in data for k in PAYLOAD)
    assert data["global_step"] == 256 and data["mode"] == "hierarchical"
    assert data["grid"] == CASE14 and data["code_version"]
    assert (out / "checkpoint.pt").stat().st_size < 2_000_000
    with (out / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["global_step"]) for r in rows] == [128, 256]
    assert {"charts/episodic_return", "charts/max_rho", "charts/vetoes", "losses/entropy",
            "charts/SPS", "charts/rollout_SPS"} <= set(rows[0])
    assert list(out.glob("events.out.tfevents.*"))

    planner = PolicyPlanner.from_checkpoint(out / "checkpoint.pt")
    env = hierzoo.env(grid=ICAPS, mode=planner.mode, shield="simulate", max_steps=40)
    env.reset(seed=0)
    done = run_cycles(env, planner, 40)
    assert done == 40 or any(env.unwrapped.terminations.values())
    env.close()


@pytest.mark.slow
def test_resume_reaches_the_same_weights(tmp_path, reference):
    full, cut = reference, tmp_path / "cut"
    assert ppo.main([*TINY, "--out", str(cut), "--stop-after", "3"]) == 0
    stopped = load_checkpoint(cut / "checkpoint.pt")
    assert stopped["update"] == 3
    # the workers were mid-episode: resuming has to replay their episodes
    assert any(w["actions"] for w in stopped["rng"]["workers"])
    assert ppo.main(["--resume", str(cut), "--no-progress"]) == 0
    assert_same_run(full / "checkpoint.pt", cut / "checkpoint.pt")
    with (cut / "progress.csv").open() as f:  # no duplicated rows after the resume
        assert [int(r["update"]) for r in csv.DictReader(f)] == [1, 2, 3, 4, 5, 6]

    # the flat checkpoint runs on icaps too (257 concrete actions there, 91 on case14)
    planner = PolicyPlanner.from_checkpoint(full / "checkpoint.pt")
    env = hierzoo.env(grid=ICAPS, mode="flat", shield="simulate", max_steps=5)
    env.reset(seed=0)
    assert run_cycles(env, planner, 5) >= 1
    env.close()


@pytest.mark.slow
def test_resume_after_sigkill(tmp_path, reference):
    full, killed = reference, tmp_path / "killed"
    argv = TINY
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *argv, "--out", str(killed)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.time() + 240  # slow on a loaded machine
        while not (killed / "checkpoint.pt").exists() and time.time() < deadline:
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the run and its workers, as a crash would
        proc.wait()
    at_kill = load_checkpoint(killed / "checkpoint.pt")["update"]
    assert 1 <= at_kill < 6
    assert ppo.main(["--resume", str(killed), "--no-progress"]) == 0
    assert_same_run(full / "checkpoint.pt", killed / "checkpoint.pt")


def test_bad_checkpoints_are_one_line_errors(tmp_path, capsys, reference):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    good = (run / "checkpoint.pt").read_bytes()
    capsys.readouterr()

    assert ppo.main(["--resume", str(run), "--mode", "hierarchical"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--mode flat" in err[0]

    data = torch.load(run / "checkpoint.pt", weights_only=True)
    policy_only = tmp_path / "policy.pt"
    torch.save({k: data[k] for k in ("format", "model", "config", "mode")}, policy_only)
    assert ppo.main(["--resume", str(policy_only)]) == 2
    assert "not a training checkpoint" in capsys.readouterr().err

    with pytest.raises(CheckpointError, match="does not exist"):
        ppo.train(ppo.Args(resume=str(tmp_path / "nowhere")))

    (run / "checkpoint.pt").write_bytes(good[: len(good) // 3])
    res = cli("--resume", str(run))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ppo.py: error:") and "corrupt" in lines[0], lines


def test_episodes_avoid_the_evaluation():
    from hierzoo.evaluation.scenarios import (
        get_scenario,
        stress_case_allowed,
        training_start_allowed,
    )

    pool, held = ppo.training_pool(CASE14)
    assert len(held) == 20 and pool and all(not c["eval"] for c in pool)
    sampler = EpisodeSampler(seed=0, index=0, grid=CASE14, n_chronics=3, chronic_len=575,
                             n_line=20, max_steps=200, outage_frac=0.5, pool=pool,
                             held_out=held)
    specs = [sampler.sample()["options"] for _ in range(2000)]
    points = {(s["time serie id"], s["init ts"]) for s in specs}
    assert all(training_start_allowed(c, t) and 1 <= t <= 375 for c, t in points)
    stress_starts = {ep.start for ep in get_scenario("stress").episodes}
    assert stress_starts and not {t for _, t in points} & stress_starts
    outages = [s for s in specs if s["outage_lines"]]
    assert 0.45 < len(outages) / len(specs) < 0.55
    assert all(stress_case_allowed(s["time serie id"], s["init ts"], s["outage_lines"][0])
               for s in outages)


def test_row_policy_and_rollout_actor_compute_the_definition():
    """RowPolicy's forward (the context's share computed once) and the rollout's numpy copy
    both compute the definition: logit = actor([h_row, mean(h_legal), max(h_legal)])."""
    from hierzoo.planners.policy import RowPolicy
    from hierzoo.training.collector import RolloutActor

    torch.manual_seed(0)
    net = RowPolicy(hidden=16)
    rows = torch.randn(5, 9, net.row_dim)
    mask = torch.rand(5, 9) > 0.4
    mask[:, 0], mask[3] = True, False  # a sample with no legal row pools to zeros
    logits, values = net(rows, mask)
    with torch.no_grad():
        for k in range(len(rows)):
            h = net.encoder(rows[k])
            legal = h[mask[k]]
            context = (torch.cat([legal.mean(0), legal.max(0).values]) if len(legal)
                       else torch.zeros(2 * net.hidden))
            want = net.actor(torch.cat([h, context.expand(len(h), -1)], -1)).squeeze(-1)
            want = want.masked_fill(~mask[k], -1e9)
            assert torch.allclose(logits[k], want, atol=1e-5)
            assert abs(float(values[k]) - float(net.critic(context))) < 1e-5
    actor = RolloutActor(net)  # the rollout's numpy copy, one sample at a time
    for k in range(len(rows)):
        got, value = actor(rows[k].numpy(), mask[k].numpy())
        assert np.allclose(got, logits[k].detach().numpy(), atol=1e-5)
        assert abs(value - float(values[k])) < 1e-5


def test_cached_chronics_keep_the_training_episodes():
    """Cached chronics and skip_rows (hierzoo.grid.chronics: cheaper resets) play the same
    training episodes, random starts and forced outages included."""
    pool, held = ppo.training_pool(CASE14)

    def runner(shortcut: bool):
        kw = {"grid": CASE14, "mode": "flat", "shield": "none", "max_steps": 200,
              "locked_outages": True}
        if not shortcut:
            kw["cached_chronics"] = False
        return EpisodeRunner(kw, {"seed": 3, "index": 0, "grid": CASE14, "max_steps": 200,
                                  "outage_frac": 0.5, "pool": pool, "held_out": held})

    plain, fast = runner(False), runner(True)
    assert all("fast_forward" in vars(d) for d in
               _grid2op.cached_chronics(fast.env.unwrapped.grid_env.chronics_handler.real_data))
    rng, ends = np.random.default_rng(0), 0
    a, b = (*plain.new_episode(), 0.0, False, False), (*fast.new_episode(), 0.0, False, False)
    for _ in range(120):
        assert all(np.array_equal(x, y) for x, y in zip(a[:2], b[:2], strict=True))
        assert a[2:5] == b[2:5]
        ends += a[3] or a[4]
        obs_a, obs_b = (r.env.unwrapped.grid_observation for r in (plain, fast))
        assert obs_a.current_step == obs_b.current_step and obs_a.hour_of_day == obs_b.hour_of_day
        action = 0 if rng.random() < 0.5 else int(rng.choice(np.flatnonzero(a[1])))
        a, b = plain.step(action), fast.step(action)
    assert ends >= 5  # several resets at random starts were compared


@pytest.mark.slow
def test_a_dead_rollout_worker_is_replaced_and_the_run_unchanged(tmp_path, monkeypatch, capsys,
                                                                  reference):
    """Worker 1 dies at its 45th command (the 8th step of the third update, mid-episode):
    its replacement replays from the update's anchor, and the run ends with the weights of
    an unbroken one. (The pool's give-up after too many deaths: tests/test_workers.py.)"""
    broken = tmp_path / "broken"
    monkeypatch.setenv(KILL_ENV, "1:45")
    assert ppo.main([*TINY, "--out", str(broken)]) == 0
    err = capsys.readouterr().err
    assert "a worker died (exit code -9) running worker 1's 'step'; replaced" in err
    assert "1 dead or hung rollout workers replaced" in err
    assert_same_run(reference / "checkpoint.pt", broken / "checkpoint.pt")


@pytest.mark.slow
def test_validation_logs_learning_curves_and_leaves_the_run_alone(tmp_path, reference):
    validated = tmp_path / "validated"
    assert ppo.main([*TINY, "--eval-every", "4", "--eval-episodes", "1",
                     "--out", str(validated)]) == 0
    with (validated / "progress.csv").open() as f:
        rows = {int(r["update"]): r for r in csv.DictReader(f)}
    validated_at = [u for u, r in rows.items() if r["charts/val_survival"] != ""]
    assert validated_at == [4, 6]  # every 4th update and the last one
    assert all(rows[u]["charts/val_survival"] in ("0", "1") for u in validated_at)
    assert all(0 < float(rows[u]["charts/val_length"]) <= 200 for u in validated_at)
    with (reference / "progress.csv").open() as f:
        assert all(r["charts/val_survival"] == "" for r in csv.DictReader(f))
    assert_same_run(reference / "checkpoint.pt", validated / "checkpoint.pt")


@pytest.mark.parametrize(("flags", "problem"), [
    (["--num-minibatches", "0"], "--num-minibatches must be >= 1, not 0"),  # was: ZeroDivisionError
    (["--grid", "bogus"], "--grid 'bogus' is not bundled"),  # was: a worker's traceback
    (["--shield", "bogus"], "--shield must be auto or one of none"),  # was: a worker's traceback
    (["--save-every", "0"], "--save-every must be >= 1"),  # was: update % 0 after an update
    (["--outage-frac", "1.5"], "--outage-frac must be in [0, 1], not 1.5"),
    (["--eval-episodes", "-1"], "--eval-episodes must be >= 1, not -1"),  # was: empty val_* columns
])
def test_bad_flags_are_refused_before_any_worker_starts(flags, problem, capsys):
    with pytest.raises(SystemExit) as stop:
        ppo.parse_args(flags)
    assert stop.value.code == 2
    assert problem in capsys.readouterr().err


def test_a_new_run_never_overwrites_another_run(tmp_path, capsys, reference):
    """A new run into a directory of another once replaced its checkpoint.pt silently."""
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    before = (run / "checkpoint.pt").read_bytes()
    capsys.readouterr()
    assert ppo.main([*TINY, "--out", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--out {run} already holds a run" in err[0] and "--resume" in err[0]
    assert (run / "checkpoint.pt").read_bytes() == before
    assert ppo.main([*TINY, "--out", "/proc/no_such_dir/run"]) == 2
    assert "cannot write --out /proc/no_such_dir/run" in capsys.readouterr().err
