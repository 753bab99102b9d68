"""Soak: long runs in one process keep flat memory, file descriptors and threads.

    python eval/soak.py --out runs/soak.json          # 20,000 AEC steps, 1,000 resets; 500 pool episodes
    python eval/soak.py --quick                       # a few hundred steps (the suite's form)

Two parts, each measured after a warm-up and at the end (resident memory from
``/proc/<pid>/status``, open descriptors from ``/proc/<pid>/fd``, OS threads):

- **env**: one ``hierzoo.env`` (case14, hierarchical, simulate shield, batched) played by a
  seeded random planner over the mask, reset at varied chronics and starts, one reset in
  five with a locked line outage, until the AEC step and reset counts are reached;
- **pool**: ``hierzoo.evaluation.episodes.run_tasks`` on 2 worker processes (``hier+simulate`` on the
  stress scenario, short episodes), the parent and both workers measured.

Growth is end minus warm-up; the run fails (exit 1) if memory grows by more than
``--max-growth-mb`` in any process, or descriptors or threads grow at all.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

warnings.filterwarnings("ignore")

import numpy as np  # noqa: E402

from hierzoo.atomic import atomic_write_text  # noqa: E402


def usage(pid: int | str = "self") -> dict[str, float]:
    """Resident memory (MB), open descriptors and OS threads of process ``pid``."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value.split()
    return {"rss_mb": round(int(fields["VmRSS"][0]) / 1024, 1),
            "fds": len(os.listdir(f"/proc/{pid}/fd")), "threads": int(fields["Threads"][0])}


def _measure(pids: dict[str, int | str]) -> dict[str, dict[str, float]]:
    gc.collect()
    return {name: usage(pid) for name, pid in pids.items()}


def soak_env(aec_steps: int, resets: int, warmup_frac: float = 0.1, seed: int = 0
             ) -> dict[str, Any]:
    """Play ``aec_steps`` AEC steps over ``resets`` episodes on one env; figures inside."""
    import hierzoo

    env = hierzoo.env(grid="l2rpn_case14_sandbox", mode="hierarchical", shield="simulate",
                      batched=True, locked_outages=True, max_steps=None)
    raw = env.unwrapped
    rng = np.random.default_rng(seed)
    n_chronics = len(raw.grid_env.chronics_handler.real_data.subpaths)
    steps = done_resets = infeasible = 0
    warm_at, warm, series = int(resets * warmup_frac), None, []
    t0 = time.perf_counter()
    while done_resets < resets or steps < aec_steps:  # episodes cut short leave steps over
        opts = {"time serie id": int(rng.integers(n_chronics)),
                "init ts": int(rng.integers(1, 300)),
                "outage_lines": [int(rng.integers(raw.grid_env.n_line))] if rng.random() < 0.2
                else []}
        try:
            env.reset(seed=int(rng.integers(2**31)), options=opts)
        except ValueError:  # an outage that islands the grid or cascades: counted, replaced
            infeasible += 1
            env.reset(seed=int(rng.integers(2**31)), options={**opts, "outage_lines": []})
        done_resets += 1
        budget = max(-(-(aec_steps - steps) // max(resets - done_resets + 1, 1)), 2)
        for agent in env.agent_iter(budget):
            obs, _r, term, trunc, _info = env.last()
            if term or trunc:
                action = None
            else:
                action = int(rng.choice(np.flatnonzero(obs["action_mask"])))
            env.step(action)
            steps += 1
            if agent == "shield_0" and not env.agents:
                break
        if done_resets == warm_at:
            warm = _measure({"env": "self"})["env"]
        if done_resets % max(resets // 10, 1) == 0:
            series.append({"resets": done_resets, "aec_steps": steps,
                           **_measure({"env": "self"})["env"]})
    end = _measure({"env": "self"})["env"]
    env.close()
    return {"aec_steps": steps, "resets": done_resets, "infeasible_outages": infeasible,
            "warmup_resets": warm_at, "warm": warm, "end": end,
            "threads_py": threading.active_count(), "wall_s": round(time.perf_counter() - t0, 1),
            "series": series}


def soak_pool(episodes: int, max_steps: int, workers: int = 2, chunk: int = 50,
              controller: str = "hier+simulate", scenario: str = "stress") -> dict[str, Any]:
    """``episodes`` short episodes through ``run_tasks`` on ``workers`` processes."""
    from hierzoo.controllers import resolve_controller
    from hierzoo.evaluation import episodes as ev
    from hierzoo.evaluation.scenarios import episode_seed, get_scenario

    spec, scen = resolve_controller(controller), get_scenario(scenario)
    n = len(scen.episodes)
    tasks = [ev.Task(spec, scen.name, i % n, episode_seed(0, i), max_steps)
             for i in range(episodes)]
    t0 = time.perf_counter()
    warm, series, records = None, [], 0
    pool = ev.worker_pool(workers)
    ev.run_tasks(tasks[:workers], workers)  # the workers are up
    workers_now = pool.pids()  # the workers only (/proc would list the resource tracker too)
    pids = {"parent": "self"} | {f"worker_{i}": pid for i, pid in enumerate(workers_now)}
    for start in range(0, episodes, chunk):
        records += len(ev.run_tasks(tasks[start:start + chunk], workers))
        figures = _measure(pids)
        if warm is None:
            warm = figures
        series.append({"episodes": records, **{k: v["rss_mb"] for k, v in figures.items()}})
    end = _measure(pids)
    respawned = pool.pids() != workers_now or pool.retries > 0 or pool.timeouts > 0
    ev.close_workers()
    return {"episodes": records, "max_steps": max_steps, "workers": workers,
            "controller": controller, "scenario": scenario, "warmup_episodes": chunk,
            "warm": warm, "end": end, "workers_respawned": respawned,
            "wall_s": round(time.perf_counter() - t0, 1), "series": series}


def growth(part: dict[str, Any]) -> dict[str, dict[str, float]]:
    """End minus warm-up, per process (one process for the env part)."""
    warm, end = part["warm"], part["end"]
    if "rss_mb" in warm:
        warm, end = {"env": warm}, {"env": end}
    return {name: {k: round(end[name][k] - warm[name][k], 1) for k in warm[name]}
            for name in warm}


def verdict(results: dict[str, Any], max_growth_mb: float) -> list[str]:
    """What breaks the bounds (empty when everything stayed flat)."""
    problems = []
    for part in ("env", "pool"):
        if part not in results:
            continue
        for proc, delta in growth(results[part]).items():
            if delta["rss_mb"] > max_growth_mb:
                problems.append(f"{part}/{proc}: memory grew {delta['rss_mb']} MB")
            if delta["fds"] > 0 or delta["threads"] > 0:
                problems.append(f"{part}/{proc}: {delta['fds']:+} descriptors, "
                                f"{delta['threads']:+} threads")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a few hundred steps, 40 episodes")
    p.add_argument("--aec-steps", type=int, default=20_000)
    p.add_argument("--resets", type=int, default=1_000)
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--episode-steps", type=int, default=10, help="cap of the pool's episodes")
    p.add_argument("--max-growth-mb", type=float, default=50.0)
    p.add_argument("--skip-pool", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="JSON of the figures")
    args = p.parse_args(argv)
    if args.quick:
        args.aec_steps, args.resets, args.episodes = 400, 40, 40
    results: dict[str, Any] = {"args": {k: (str(v) if isinstance(v, Path) else v)
                                        for k, v in vars(args).items()}}
    results["env"] = soak_env(args.aec_steps, args.resets)
    if not args.skip_pool:
        results["pool"] = soak_pool(args.episodes, args.episode_steps,
                                    chunk=max(args.episodes // 10, 1))
    results["growth"] = {part: growth(results[part]) for part in ("env", "pool")
                         if part in results}
    results["problems"] = verdict(results, args.max_growth_mb)
    env = results["env"]
    print(f"env: {env['aec_steps']} AEC steps, {env['resets']} resets in {env['wall_s']} s; "
          f"after warm-up {env['warm']}, end {env['end']}")
    if "pool" in results:
        pool = results["pool"]
        print(f"pool: {pool['episodes']} episodes of <= {pool['max_steps']} steps on "
              f"{pool['workers']} workers in {pool['wall_s']} s")
        for proc in pool["warm"]:
            print(f"  {proc}: after warm-up {pool['warm'][proc]}, end {pool['end'][proc]}")
    print("growth:", json.dumps(results["growth"]))
    print("ok: flat" if not results["problems"] else "FAIL: " + "; ".join(results["problems"]))
    if args.out:
        atomic_write_text(args.out, json.dumps(results, indent=1))
    return 1 if results["problems"] else 0


if __name__ == "__main__":
    sys.exit(main())
