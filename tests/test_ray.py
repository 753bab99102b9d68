"""Evaluation on a real local Ray cluster (127.0.0.1, 2 CPUs): the local pool's records,
and a dead actor's episode replayed."""

from __future__ import annotations

import pytest
import torch
from conftest import TINY_RAY_PPO

from hierzoo.controllers import resolve_controller
from hierzoo.evaluation import episodes as ev
from hierzoo.evaluation.scenarios import episode_seed
from hierzoo.workers import KILL_ENV, WORKER_NICENESS, connect, shutdown_ray

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow  # a cluster start costs 15-40 s on the loaded 2 cores


@pytest.fixture(scope="module")
def cluster():
    connect("local", 2)
    assert ray.cluster_resources()["CPU"] == 2
    yield
    ev.close_workers()
    shutdown_ray()
    assert not ray.is_initialized()


@pytest.mark.parametrize(("address", "problem"), [
    ("bogus", "no Ray cluster there"),
    ("127.0.0.1:1", "nothing listens there"),  # was: minutes of Ray's own retries
])
def test_a_bad_ray_address_is_one_line_naming_the_way_out(tmp_path, address, problem):
    """(A subprocess: in a test process Ray may already be initialised by the cluster.)"""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "eval" / "evaluate.py"
    done = subprocess.run([sys.executable, str(script), "--controller", "expert", "--scenario",
                           "stress", "--episodes", "1", "--out", str(tmp_path / "r.json"),
                           "--ray", address], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()  # one line, before any progress bar
    assert len(lines) == 1 and lines[0].startswith(f"evaluate.py: error: --ray {address!r}: {problem}")
    assert "'local'" in lines[0]


def _tasks(n: int):
    spec = resolve_controller("expert")
    return [(spec, "stress", i, episode_seed(3, i), 4) for i in range(n)]


def _strip(records):
    return sorted(({k: v for k, v in r.items() if k not in ("wall_s", "retries", "timeouts")}
                   for r in records),
                  key=lambda r: r["episode"])


def test_local_actors_run_at_the_drivers_niceness(cluster):
    """Ray's default (nice 15) starves its actors on a machine shared with other work."""
    import os

    pool = ev.worker_pool(2, ray="local")
    assert pool.niceness() == [os.nice(0) + WORKER_NICENESS] * 2


def test_ray_gives_the_local_pools_records(cluster):
    tasks = _tasks(3)
    seen = []
    pool = ev.worker_pool(2, ray="local")
    records = ev.run_tasks(tasks, 2, on_record=seen.append, ray="local")
    assert pool.retries == 0 and len(seen) == 3
    assert _strip(records) == _strip(ev.run_tasks(tasks, 1))


def test_a_dead_actor_has_its_episode_replayed(cluster, monkeypatch, capsys):
    tasks = _tasks(3)
    pool = ev.worker_pool(2, ray="local")
    pids, retries = set(pool.pids()), pool.retries
    monkeypatch.setenv(KILL_ENV, "2")
    records = ev.run_tasks(tasks, 2, ray="local")
    assert pool.retries == retries + 1 and [r["retries"] for r in records] == [0, 0, 1]
    assert "a worker died (ActorDiedError) running episode 2" in capsys.readouterr().err
    assert set(pool.pids()) != pids
    monkeypatch.delenv(KILL_ENV)
    assert _strip(records) == _strip(ev.run_tasks(tasks, 1))


def test_the_bench_rows_measure_ray_against_the_pool(cluster):
    from eval.bench import ray_vs_pool

    row = ray_vs_pool(quick=True, repeats=1)
    assert row["ratio"] > 0 and row["a_ms"] > 0 and row["b_ms"] > 0
    assert row["ray_call_ms"] > 0 and row["pool_call_ms"] > 0
    assert row["overhead_ms"] == row["ray_call_ms"] - row["pool_call_ms"]
    ev.close_workers()


def test_ppo_with_ray_actors_is_the_local_workers_run(cluster, tmp_path, monkeypatch, capsys,
                                                      tiny_local_ppo_run):
    """The run through Ray actors, one of which dies mid-episode (killed at its 16th command,
    the 4th step of the second update) and is replaced, ends on the local workers' weights.
    No unbroken Ray run is played: its first update is this run's, and the second, replayed
    after the loss, must end where the local run ends."""
    from hierzoo.planners.policy import load_checkpoint
    from train import ppo  # by name: Ray actors import the runner from train.ppo

    ev.release_actors()  # their two CPUs are the rollout actors'
    monkeypatch.setenv(KILL_ENV, "0:16")
    assert ppo.main([*TINY_RAY_PPO, "--ray", "local", "--out", str(tmp_path / "killed")]) == 0
    assert "a worker died (ActorDiedError) running worker 0's 'step'; replaced" in \
        capsys.readouterr().err
    a = load_checkpoint(tiny_local_ppo_run / "checkpoint.pt")
    c = load_checkpoint(tmp_path / "killed" / "checkpoint.pt")
    assert a["global_step"] == c["global_step"] == 32
    assert all(torch.equal(v, c["model"][k]) for k, v in a["model"].items())
    assert a["rng"]["workers"] == c["rng"]["workers"]  # the same episodes, where they stand
