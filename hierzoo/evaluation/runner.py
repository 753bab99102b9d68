"""One evaluation run as the CLIs play it: a journal, the engine (local pool or Ray), resume.

Both ``eval/evaluate.py`` and ``eval/paper.py`` go through :func:`play`: records already in
the journal (``--resume``) are taken as they are, the others are played (longest first when
the caller sorted them so) and appended to the journal as each finishes. The records do not
depend on the engine, the worker count or the order: every episode is seeded on its own.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hierzoo.evaluation import journal as jr
from hierzoo.evaluation.episodes import Task, run_tasks, worker_pool
from hierzoo.evaluation.outputs import git_version


@dataclass
class Played:
    """A run's records (journal's and new), and what it took to get them."""

    records: list[dict[str, Any]]
    resumed: int
    """Records taken from the journal."""
    retries: int
    """Episodes played again because their worker (process or Ray actor) died."""
    timeouts: int
    """Episodes played again because their worker missed the deadline (killed, replaced)."""
    engine: str


def run_identity(controllers: dict[str, Any], scenarios: list[str], seed: int,
                 max_steps: Any, **extra: Any) -> dict[str, Any]:
    """What a journal's first line names: a resume of anything else is refused."""
    return {"controllers": controllers, "scenarios": scenarios, "seed": seed,
            "max_steps": max_steps, "code": git_version(short=False), **extra}


def check_journal(journal: Path, run: dict[str, Any], resume: bool) -> None:
    """A one-line :class:`~hierzoo.evaluation.journal.JournalError` when the journal at
    ``journal`` is not ``run``'s to resume (``resume``), or is another run's to replace (the
    CLIs call it before drawing a progress bar; :func:`play` again)."""
    if resume:
        jr.read(journal, run)
    elif differs := jr.other_run(journal, run):
        raise jr.JournalError(f"{journal} journals another run (it differs in "
                              f"{', '.join(differs)}): give another --out, or delete that "
                              "run's files to replace them")


def play(tasks: list[Task], workers: int, journal: Path, run: dict[str, Any],
         resume: bool = False, ray: str | None = None, bar: Any = None,
         task_timeout: float | None = None) -> Played:
    """Records of ``tasks``: the journal's (with ``resume``), then the missing ones played
    on ``workers`` local processes or, with ``ray`` (an address, or ``local``), Ray actors;
    a worker that misses ``task_timeout`` seconds on an episode is killed and replaced."""
    tasks = [Task(*t) for t in tasks]
    if not resume:
        check_journal(journal, run, resume)  # another run's journal is not replaced
    done = jr.read(journal, run) if resume else {}  # (checks a resumed one is this run's)
    todo = [t for t in tasks if (t.spec.name, t.scenario, t.episode) not in done]
    have = [done[k] for t in tasks if (k := (t.spec.name, t.scenario, t.episode)) in done]
    if resume:
        print(f"hierzoo: resuming from {journal}: {len(have)} of {len(tasks)} episodes "
              "done", file=sys.stderr)
    if bar is not None:
        bar.update(len(have))
    n = workers if ray is not None else min(workers, max(len(todo), 1))
    pooled = bool(todo) and (ray is not None or n > 1 or task_timeout is not None)
    pool = worker_pool(n, ray, task_timeout) if pooled else None
    before = (pool.retries, pool.timeouts) if pool else (0, 0)
    log = jr.Journal(journal, run, resume)
    try:
        new = run_tasks(todo, n, bar, log.append, ray, task_timeout)
    finally:
        log.close()
    retries, timeouts = ((pool.retries - before[0], pool.timeouts - before[1]) if pool
                         else (0, 0))
    engine = (f"Ray cluster ({ray})" if ray is not None
              else f"local pool of {n} worker{'s' if n > 1 else ''}")
    if retries or timeouts:
        print(f"hierzoo: {retries} episode(s) replayed after their worker died, {timeouts} "
              "after it missed the deadline", file=sys.stderr)
    return Played(have + new, len(have), retries, timeouts, engine)
