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
    engine: str


def run_identity(controllers: dict[str, Any], scenarios: list[str], seed: int,
                 max_steps: Any, **extra: Any) -> dict[str, Any]:
    """What a journal's first line names: a resume of anything else is refused."""
    return {"controllers": controllers, "scenarios": scenarios, "seed": seed,
            "max_steps": max_steps, "code": git_version(short=False), **extra}


def play(tasks: list[Task], workers: int, journal: Path, run: dict[str, Any],
         resume: bool = False, ray: str | None = None, bar: Any = None) -> Played:
    """Records of ``tasks``: the journal's (with ``resume``), then the missing ones played
    on ``workers`` local processes or, with ``ray`` (an address, or ``local``), Ray actors."""
    done = jr.read(journal, run) if resume else {}
    todo = [t for t in tasks if (t[0].name, t[1], t[2]) not in done]
    have = [done[(t[0].name, t[1], t[2])] for t in tasks if (t[0].name, t[1], t[2]) in done]
    if resume:
        print(f"hierzoo: resuming from {journal}: {len(have)} of {len(tasks)} episodes "
              "done", file=sys.stderr)
    if bar is not None:
        bar.update(len(have))
    log = jr.Journal(journal, run, resume)
    try:
        if ray is not None:
            from hierzoo.evaluation.ray_engine import ray_tasks

            new, retries = ray_tasks(todo, ray, workers, bar, log.append)
            engine = f"Ray cluster ({ray})"
        else:
            n = min(workers, max(len(todo), 1))
            before = worker_pool(n).retries if n > 1 else 0
            new = run_tasks(todo, n, bar, log.append)
            retries = worker_pool(n).retries - before if n > 1 else 0
            engine = f"local pool of {n} worker{'s' if n > 1 else ''}"
    finally:
        log.close()
    if retries:
        print(f"hierzoo: {retries} episode(s) replayed after their worker died",
              file=sys.stderr)
    return Played(have + new, len(have), retries, engine)
