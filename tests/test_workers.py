"""The supervised pool (hierzoo.workers): a dead worker's task replayed, a hung one killed and
replaced, a task that keeps failing a one-line error; both modes (independent tasks, one
stateful worker per slot), and the evaluation CLI with a hung worker."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hierzoo.workers import HANG_ENV, KILL_ENV, TaskError, WorkerFailedError, WorkerPool

REPO = Path(__file__).resolve().parents[1]
_TOTAL = [0]


# The workers' functions: top-level, so that a worker process imports them by name.
def square(x: int) -> int:
    if x == -1:
        os.kill(os.getpid(), signal.SIGKILL)  # every attempt dies
    if x == -2:
        raise ValueError("bad task")
    return x * x


def start_total(base: int) -> None:
    _TOTAL[0] = base


def add(x: int) -> int:
    """A stateful task: the running total of this worker (what a replay must rebuild)."""
    _TOTAL[0] += x
    return _TOTAL[0]


def environment(name: str) -> tuple[str | None, str, bool]:
    """What a worker sees: an environment variable, its working directory, whether the
    forkserver's preloaded modules are already imported."""
    return os.environ.get(name), os.getcwd(), "hierzoo.evaluation.episodes" in sys.modules


def _results(pool: WorkerPool, tasks: list) -> list:
    out = [None] * len(tasks)
    for i, result in pool.imap(tasks):
        out[i] = result
    return out


def test_workers_see_the_parent_as_it_is_now(monkeypatch, tmp_path):
    """Workers are forks of a forkserver started with the first pool: each still gets the
    environment and working directory of its parent at its own start, not the server's,
    and finds the preloaded modules imported."""
    with WorkerPool(environment, 1) as pool:  # the server runs from here on
        assert _results(pool, ["HIERZOO_PROBE"])[0][0] is None
    monkeypatch.setenv("HIERZOO_PROBE", "after the server started")
    monkeypatch.chdir(tmp_path)
    with WorkerPool(environment, 2) as pool:
        assert _results(pool, ["HIERZOO_PROBE"] * 2) == [
            ("after the server started", str(tmp_path), True)] * 2


def test_spawned_workers_answer_the_same():
    """``start_method="spawn"`` (fresh interpreters, what eval/bench.py's pool_start row
    compares the forkserver with) runs the same tasks."""
    with WorkerPool(square, 1, start_method="spawn") as pool:
        assert _results(pool, [2, 3]) == [4, 9]


def test_a_dead_and_a_hung_worker_are_replaced_and_their_tasks_replayed(monkeypatch, capsys):
    monkeypatch.setenv(KILL_ENV, "1")
    monkeypatch.setenv(HANG_ENV, "3")
    with WorkerPool(square, 2, task_timeout=3) as pool:
        pids = set(pool.pids())
        assert _results(pool, list(range(6))) == [i * i for i in range(6)]
        assert (pool.retries, pool.timeouts) == (1, 1)
        assert len(set(pool.pids()) - pids) == 2
        err = capsys.readouterr().err
        assert "a worker died (exit code -9) running task 1; replaced" in err
        assert "a worker missed its deadline (no answer in 3 s) running task 3" in err
        monkeypatch.delenv(KILL_ENV)
        monkeypatch.delenv(HANG_ENV)
        assert _results(pool, [2, 3]) == [4, 9]  # the replacements serve later runs

        with pytest.raises(WorkerFailedError) as failed:
            _results(pool, [5, -1])
        assert len(str(failed.value).splitlines()) == 1
        assert "task 1 killed or hung its worker 3 times (last: died, exit code -9)" in \
            str(failed.value)
        with pytest.raises(TaskError, match="ValueError: bad task"):
            _results(pool, [-2])
        assert _results(pool, [4]) == [16]


def test_stateful_workers_are_replayed_to_where_they_stood(monkeypatch, capsys):
    """Slot mode (PPO's rollout envs): worker 0 dies at its 3rd command, worker 1 hangs at
    its 2nd; their replacements replay the log and answer as the first ones would have."""
    monkeypatch.setenv(KILL_ENV, "0:3")
    monkeypatch.setenv(HANG_ENV, "1:2")
    with WorkerPool(add, initializer=start_total, slot_initargs=[(100,), (200,)],
                    task_timeout=3) as pool:
        answers = {0: [], 1: []}
        for x in (1, 2, 3, 4):
            for s in (0, 1):
                pool.submit(s, x)
            busy = {0, 1}
            while busy:
                for s in pool.ready(sorted(busy)):
                    answers[s].append(pool.result(s))
                    busy.discard(s)
            if x == 2:
                pool.rebase(0, 3)  # "worker 0 stands at 103": its replay starts there
        assert answers == {0: [101, 103, 106, 110], 1: [201, 203, 206, 210]}
        assert (pool.retries, pool.timeouts) == (1, 1)
        err = capsys.readouterr().err
        assert "running worker 0's 3; replaced" in err and "running worker 1's 2" in err


@pytest.mark.slow
def test_evaluate_cli_with_a_hung_worker_gives_the_unhung_records(tmp_path):
    """``HIERZOO_TEST_HANG=2 eval/evaluate.py ... --task-timeout``: episode 2's first worker
    hangs, is killed at the deadline, the episode is played again; the records are those of
    a run with no hang (wall_s aside)."""
    from hierzoo.controllers import resolve_controller
    from hierzoo.evaluation import episodes as ev
    from hierzoo.evaluation.scenarios import episode_seed

    out = tmp_path / "hung.json"
    env = {**os.environ, HANG_ENV: "2", "PYTHONPATH": str(REPO)}
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "eval/evaluate.py", "--controller", "expert",
                          "--scenario", "stress", "--episodes", "3", "--workers", "2",
                          "--max-steps", "5", "--task-timeout", "10", "--quiet",
                          "--out", str(out)], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert time.perf_counter() - t0 > 10  # the deadline was waited for
    doc = json.loads(out.read_text())
    assert doc["timeouts"] >= 1 and doc["retries"] == 0
    assert "missed its deadline (no answer in 10 s) running episode 2 of expert" in res.stderr
    spec = resolve_controller("expert")
    alone = ev.run_tasks([ev.Task(spec, "stress", i, episode_seed(0, i), 5) for i in range(3)],
                         1)
    ev.close_workers()
    assert doc["records"][2]["timeouts"] >= 1 and doc["records"][2]["retries"] == 0
    replay = ("wall_s", "retries", "timeouts")
    strip = [{k: v for k, v in r.items() if k not in replay} for r in doc["records"]]
    assert strip == [{k: v for k, v in json.loads(json.dumps(r)).items() if k not in replay}
                     for r in alone]
