"""Episodes on a Ray cluster: one actor per CPU, each keeping its envs warm like a worker.

``--ray local`` starts a cluster on this machine with a fixed CPU count (``--workers``);
``--ray auto`` (or ``ray://…``/``HOST:PORT``) joins a running one. Each actor
plays one episode at a time (:func:`hierzoo.evaluation.episodes.run_task`); episodes are
handed out in the order given (the callers sort them longest first) as actors come free. An
actor that dies (its node lost, the OOM killer) is replaced and its episode played again on
another actor; the record is the same, since every episode is seeded on its own. Every node
needs hierzoo at the driver's commit importable (the same venv, or ``pip install -e .``).
"""

from __future__ import annotations

import os
import sys
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from hierzoo.evaluation.pool import MAX_ATTEMPTS, WorkerDiedError, crash_requested, die_now
from hierzoo.workers import WORKER_NICENESS, connect  # noqa: F401 - this module's API

_ACTORS: list[Any] = []


class EpisodeActor:
    """A Ray actor process that plays episodes; its env cache lives as long as it does."""

    def __init__(self) -> None:
        from hierzoo.evaluation.episodes import _init_worker

        _init_worker()

    def run(self, task: Any, crash: bool) -> dict[str, Any]:
        from hierzoo.evaluation.episodes import run_task

        if crash:
            die_now()
        return run_task(task)

    def pid(self) -> int:
        return os.getpid()

    def niceness(self) -> int:
        return os.nice(0)


def actors(ray: Any, wanted: int) -> list[Any]:
    """``wanted`` actors (started once, reused by later runs of this process)."""
    remote = ray.remote(num_cpus=1, max_restarts=0)(EpisodeActor)
    while len(_ACTORS) < wanted:
        _ACTORS.append(remote.remote())
    return _ACTORS[:wanted]


def release_actors() -> None:
    """Kill the cached actors, so that their CPUs go to others (PPO's rollout actors)."""
    import ray

    for actor in _ACTORS:
        ray.kill(actor)
    _ACTORS.clear()


def shutdown() -> None:
    """Drop the actors and disconnect (a ``local`` cluster stops with it)."""
    import ray

    _ACTORS.clear()
    if ray.is_initialized():
        ray.shutdown()


def ray_tasks(tasks: Sequence[Any], address: str, workers: int, bar: Any = None,
              on_record: Callable[[dict[str, Any]], None] | None = None
              ) -> tuple[list[dict[str, Any]], int]:
    """Records of ``tasks`` (in completion order) and the retries a dead actor cost."""
    if not tasks:  # a resume with nothing left to play starts no cluster
        return [], 0
    ray = connect(address, workers)
    cpus = int(ray.cluster_resources().get("CPU", 1))
    pool = actors(ray, max(1, min(cpus, len(tasks))))
    pending = deque((t, 0) for t in tasks)
    running: dict[Any, tuple[int, Any, int]] = {}  # object ref → (actor slot, task, attempt)
    records, retries = [], 0
    free = list(range(len(pool)))
    while pending or running:
        while free and pending:
            slot = free.pop(0)
            task, attempt = pending.popleft()
            ref = pool[slot].run.remote(task, crash_requested(task, attempt))
            running[ref] = (slot, task, attempt)
        (ref,), _ = ray.wait(list(running), num_returns=1)
        slot, task, attempt = running.pop(ref)
        try:
            rec = ray.get(ref)
        except ray.exceptions.RayActorError as exc:
            if attempt + 1 >= MAX_ATTEMPTS:
                raise WorkerDiedError(f"episode {task[2]} of {task[0].name} on {task[1]} "
                                      f"killed its Ray actor {MAX_ATTEMPTS} times") from exc
            retries += 1
            print(f"hierzoo: a Ray actor died playing episode {task[2]} of {task[0].name} "
                  f"on {task[1]}; playing it again (retry {retries})", file=sys.stderr)
            pool[slot] = _ACTORS[slot] = ray.remote(num_cpus=1, max_restarts=0)(
                EpisodeActor).remote()
            pending.appendleft((task, attempt + 1))
            free.append(slot)
            continue
        free.append(slot)
        records.append(rec)
        if on_record is not None:
            on_record(rec)
        if bar is not None:
            bar.update()
    return records, retries
