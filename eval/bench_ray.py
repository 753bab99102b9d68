"""The bench's Ray rows: evaluation on a 2-CPU local Ray cluster against the local 2-worker
pool, both warm (actors, workers and their envs up), alternately; and the engine's own cost
per episode (a call that plays nothing, through Ray and through the pool)."""

from __future__ import annotations

import statistics
import time
from typing import Any


def ray_vs_pool(quick: bool, repeats: int) -> dict[str, float]:
    """``ratio`` = pool seconds per episode / Ray's (>= 1: Ray as fast); ``a_ms`` the pool's
    ms per episode, ``b_ms`` Ray's, ``overhead_ms`` Ray's round trip per call that plays
    nothing minus the pool's."""
    from hierzoo.agents.controllers import resolve_controller
    from hierzoo.evaluation import episodes as ev
    from hierzoo.evaluation import ray_engine
    from hierzoo.evaluation.scenarios import episode_seed

    spec = resolve_controller("expert")
    n, steps = (2, 10) if quick else (20, 200)
    tasks = [(spec, "stress", i, episode_seed(0, i), steps) for i in range(n)]
    ray = ray_engine.connect("local", 2)

    def pool() -> float:
        t = time.perf_counter()
        ev.run_tasks(tasks, 2)
        return (time.perf_counter() - t) / n

    def on_ray() -> float:
        t = time.perf_counter()
        ray_engine.ray_tasks(tasks, "local", 2)
        return (time.perf_counter() - t) / n

    pool(), on_ray()  # warm up: processes, actors, envs
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(pool())
        tb.append(on_ray())
    return {"ratio": statistics.median(ta) / statistics.median(tb),
            "a_ms": 1e3 * statistics.median(ta), "b_ms": 1e3 * statistics.median(tb),
            "ray_call_ms": (ray_ms := _round_trip_ms(ray, ray_engine)),
            "pool_call_ms": (pool_ms := _pool_round_trip_ms(ev)),
            "overhead_ms": ray_ms - pool_ms, "repeats": repeats}


def _round_trip_ms(ray: Any, ray_engine: Any, calls: int = 50) -> float:
    actor = ray_engine.actors(ray, 1)[0]
    ray.get(actor.pid.remote())
    t = time.perf_counter()
    for _ in range(calls):
        ray.get(actor.pid.remote())
    return 1e3 * (time.perf_counter() - t) / calls


def _pool_round_trip_ms(ev: Any, calls: int = 50) -> float:
    """A task the workers answer without playing: a pipe round trip per call."""
    pool = ev.worker_pool(2)
    pool.ping()
    t = time.perf_counter()
    for _ in range(calls):
        pool.ping()
    return 1e3 * (time.perf_counter() - t) / calls
