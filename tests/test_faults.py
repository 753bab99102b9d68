"""Long runs that survive faults: a killed run resumed from its journal, a worker killed
mid-episode, journals of another run refused."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import without_wall

from eval import evaluate as cli
from hierzoo.controllers import resolve_controller
from hierzoo.evaluation import episodes as ev
from hierzoo.evaluation import journal as jr
from hierzoo.evaluation.scenarios import episode_seed
from hierzoo.workers import KILL_ENV

REPO = Path(__file__).resolve().parents[1]
ARGS = ["--controller", "expert", "--scenario", "stress", "--episodes", "4", "--max-steps", "60",
        "--quiet"]


def _records(journal: Path) -> int:
    return max(0, len(journal.read_text().splitlines()) - 1) if journal.exists() else 0


def test_a_killed_evaluation_resumes_to_the_uninterrupted_outputs(tmp_path):
    cut, whole = tmp_path / "out.json", tmp_path / "whole.json"
    assert cli.main([*ARGS, "--out", str(cut)]) == 0  # uninterrupted, then moved aside:
    cut.rename(whole)  # the killed run writes the same path, so even "command" must agree
    jr.journal_path(cut).unlink()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "eval/evaluate.py", *ARGS, "--out", str(cut)],
                            cwd=REPO, env=env, stderr=subprocess.DEVNULL)
    journal = jr.journal_path(cut)
    deadline = time.monotonic() + 120
    while _records(journal) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = _records(journal)
    assert 2 <= kept < 4 and not cut.exists(), f"killed too late: {kept} records, outputs"
    assert cli.main([*ARGS, "--out", str(cut), "--resume"]) == 0
    a, b = json.loads(whole.read_text()), json.loads(cut.read_text())
    assert without_wall(a) == without_wall(b)
    assert cut.with_suffix(".csv").read_text().count("\n") == 5


def test_a_resume_of_another_run_is_a_one_line_error(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert cli.main([*ARGS[:-5], "--quiet", "--episodes", "1", "--max-steps", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    assert cli.main([*ARGS[:-5], "--quiet", "--episodes", "1", "--max-steps", "3", "--out", str(out),
                     "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "another run" in err and "max_steps" in err
    jr.journal_path(out).write_text('{"not": "a journal"}\n')
    assert cli.main([*ARGS[:-5], "--quiet", "--episodes", "1", "--max-steps", "2", "--out", str(out),
                     "--resume"]) == 2
    assert "not a hierzoo journal" in capsys.readouterr().err


def test_a_journal_line_cut_by_a_kill_is_played_again(tmp_path):
    run = {"x": 1}
    path = tmp_path / "j.jsonl"
    log = jr.Journal(path, run, resume=False)
    rec = {"controller": "c", "scenario": "s", "episode": 0, "steps": 3}
    log.append(rec)
    log.close()
    with path.open("a") as fh:
        fh.write('{"controller": "c", "scenario": "s", "epi')  # the kill came mid-write
    assert jr.read(path, run) == {("c", "s", 0): rec}
    jr.Journal(path, run, resume=True).append({**rec, "episode": 1})
    assert sorted(jr.read(path, run)) == [("c", "s", 0), ("c", "s", 1)]


def test_a_worker_killed_mid_episode_is_replaced_and_its_episode_replayed(monkeypatch, capsys):
    spec = resolve_controller("expert")
    tasks = [(spec, "stress", i, episode_seed(0, i), 3) for i in range(4)]
    alone = sorted(ev.run_tasks(tasks, 1), key=lambda r: r["episode"])
    ev.close_workers()
    monkeypatch.setenv(KILL_ENV, "1")
    pool = ev.worker_pool(2)
    pids = set(pool.pids())
    records = sorted(ev.run_tasks(tasks, 2), key=lambda r: r["episode"])
    assert pool.retries == 1 and len(set(pool.pids()) - pids) == 1
    assert "a worker died (exit code -9) running episode 1 of expert" in capsys.readouterr().err
    assert [r["retries"] for r in records] == [0, 1, 0, 0]
    assert ([{k: v for k, v in r.items() if k != "retries"} for r in without_wall(records)]
            == [{k: v for k, v in r.items() if k != "retries"} for r in without_wall(alone)])
    ev.close_workers()
