"""Evaluate one controller on one scenario: per-episode records, a summary, JSON/CSV/Markdown.

    python eval/evaluate.py --controller expert --scenario stress --workers 2 --out stress.json

Episodes run in worker processes (``--workers``, spawned once per process and reused by
later runs, each keeping its envs: :func:`run_tasks`) and are merged in episode order; each is seeded with :func:`eval.scenarios.episode_seed` before its reset,
so the same ``--seed`` gives the same records (``wall_s`` aside) with any worker count.
The three outputs are written atomically (temporary file, then rename): a failed or
interrupted run never leaves an earlier results file half-written. Bad inputs are one line
on stderr and exit code 2.

Per-episode fields (:data:`RECORD_FIELDS`): max ρ and the margins m = 1 − max ρ include
the state before the first action (``initial_rho``) and exclude the state after a game
over; ``vetoes`` counts steps whose proposal the shield did not execute, ``replaced``
those of them where it executed a corrective action instead of do nothing;
``simulations`` counts power flows computed by grounding, shield and planner (the expert).
"""

from __future__ import annotations

import argparse
import atexit
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from importlib.metadata import version
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `python eval/evaluate.py`
warnings.filterwarnings("ignore", message="Numba cannot be loaded")  # pandapower, unused here

from tqdm import tqdm  # noqa: E402

from eval import report  # noqa: E402
from eval.scenarios import (  # noqa: E402
    EpisodeSpec,
    Scenario,
    UnknownScenarioError,
    episode_seed,
    get_scenario,
)
from hierzoo.atomic import atomic_write  # noqa: E402
from hierzoo.controllers import (  # noqa: E402
    ControllerSpec,
    UnknownControllerError,
    resolve_controller,
)
from hierzoo.outages import InfeasibleOutageError  # noqa: E402
from hierzoo.planners import Planner  # noqa: E402
from hierzoo.policy import CheckpointError  # noqa: E402

RECORD_FIELDS: tuple[str, ...] = (
    "controller", "scenario", "grid", "episode", "seed", "chronic", "start", "outage_line",
    "steps", "max_steps", "reward", "max_rho", "mean_margin", "min_margin", "vetoes",
    "failure_mode", "simulations", "wall_s",
    # additions beyond the list
    "case_id", "initial_rho", "replaced", "illegal", "survived",
)


class EvaluationError(ValueError):
    """A bad input, reported as one line and exit code 2."""


def canonical_opponent(grid_env: Any, seed: int, duration: int) -> None:
    """Make the opponent's state before a reset a function of the seed alone.

    grid2op's reset fast-forwards ``"init ts"`` steps with the opponent of the previous
    episode still active, and ``GeometricOpponent.reset`` samples its attack schedule with
    the *previous* episode's duration (it updates ``_episode_max_time`` only afterwards), so
    an icaps episode otherwise depends on which episode the process ran before (measured:
    another attacked line at step 19, reward 10512 vs 10648). Here the running attack is
    dropped and the schedule used during the fast-forward and after it is drawn from the
    freshly seeded generator with this episode's duration.
    """
    opponent = grid_env._opponent  # grid2op has no public accessor
    grid_env.seed(seed)
    if hasattr(opponent, "_episode_max_time"):
        opponent._episode_max_time = duration
    grid_env._oppSpace.reset()
    if hasattr(opponent, "_episode_max_time"):
        opponent._episode_max_time = duration


def run_episode(env: Any, planner: Planner, scenario: Scenario, ep: EpisodeSpec, seed: int,
                controller: str, max_steps: int) -> dict[str, Any]:
    """Play one episode of ``scenario`` in the raw AEC env; the shield follows its mask."""
    t0 = time.perf_counter()
    canonical_opponent(env.grid_env, seed, max_steps)
    planner.reset(seed)
    record: dict[str, Any] = {
        "controller": controller, "scenario": scenario.name, "grid": scenario.grid,
        "episode": ep.index, "seed": seed, "chronic": ep.chronic, "start": ep.start,
        "outage_line": ep.outage_line, "case_id": ep.case_id, "max_steps": max_steps,
    }
    try:
        env.reset(seed=seed, options=scenario.reset_options(ep, max_steps))
    except InfeasibleOutageError:
        record.update(steps=0, reward=0.0, initial_rho=None, max_rho=None, mean_margin=None,
                      min_margin=None, vetoes=0, replaced=0, illegal=0, simulations=0,
                      failure_mode="infeasible", survived=False,
                      wall_s=round(time.perf_counter() - t0, 4))
        return record
    rhos = [float(env.grid_observation.rho.max())]
    sims0 = getattr(planner, "simulations", 0)
    reward, vetoes, replaced, illegal, sims = 0.0, 0, 0, 0, 0
    while True:
        for agent in env.planners:
            env.step(planner.act(env.observe(agent), env))
        mask = env.observe("shield_0")["action_mask"]
        env.step(int(mask.argmax()))
        info = env.infos["shield_0"]
        reward += float(env.rewards["shield_0"])
        vetoes += int(info["vetoed"])
        replaced += int(info["replaced"])
        illegal += int(info["illegal"])
        sims += int(info["simulations"])
        if not info["game_over"]:
            rhos.append(float(env.grid_observation.rho.max()))
        if env.terminations["shield_0"] or env.truncations["shield_0"]:
            break
    margins = [1.0 - r for r in rhos]
    record.update(
        steps=env.steps, reward=round(reward, 6), initial_rho=round(rhos[0], 6),
        max_rho=round(max(rhos), 6), mean_margin=round(sum(margins) / len(margins), 6),
        min_margin=round(min(margins), 6), vetoes=vetoes, replaced=replaced, illegal=illegal,
        simulations=sims + getattr(planner, "simulations", 0) - sims0,
        failure_mode=env.failure_mode, survived=env.failure_mode == "time_limit",
        wall_s=round(time.perf_counter() - t0, 4),
    )
    return record


# ----- workers -------------------------------------------------------------------------------
#: One task: (controller, scenario name, episode index, episode seed, step cap).
Task = tuple[ControllerSpec, str, int, int, int]
#: Envs kept per process (one per controller, scenario and cap), least recently used dropped.
CACHE_SIZE = 4
_CACHE: dict[tuple[ControllerSpec, str, int], tuple[Any, Planner, Scenario]] = {}
_POOLS: dict[int, Any] = {}


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")


def run_task(task: Task) -> dict[str, Any]:
    """Play one episode in this process, on the env and planner of its controller, scenario
    and cap, built on first use and kept (envs and catalogues cost about a second)."""
    import hierzoo

    spec, scen_name, index, seed, max_steps = task
    key = (spec, scen_name, max_steps)
    if key in _CACHE:
        _CACHE[key] = _CACHE.pop(key)  # most recently used last
    else:
        while len(_CACHE) >= CACHE_SIZE:
            old_env, _, _ = _CACHE.pop(next(iter(_CACHE)))
            old_env.close()
        scenario = get_scenario(scen_name)
        env = hierzoo.raw_env(**{**scenario.env_kwargs(), **spec.env_kwargs(),
                                 "max_steps": max_steps})
        _CACHE[key] = (env, spec.make_planner(), scenario)
    env, planner, scenario = _CACHE[key]
    return run_episode(env, planner, scenario, scenario.episodes[index], seed, spec.name,
                       max_steps)


def worker_pool(workers: int) -> Any:
    """``workers`` spawned processes, started on first use and reused by every later run of
    this process: a start costs seconds (imports, envs) that runs of a few episodes, or the
    many (controller, scenario) runs of the paper's tables, would otherwise pay each time."""
    if workers not in _POOLS:
        _POOLS[workers] = mp.get_context("spawn").Pool(workers, _init_worker)
    return _POOLS[workers]


@atexit.register
def close_workers() -> None:
    """Stop the worker pools and drop this process's cached envs (the next run starts cold)."""
    for pool in _POOLS.values():
        pool.terminate()
    _POOLS.clear()
    for env, _, _ in _CACHE.values():
        env.close()
    _CACHE.clear()


def run_tasks(tasks: Sequence[Task], workers: int, bar: Any = None) -> list[dict[str, Any]]:
    """Records of ``tasks`` (in completion order), here or on ``workers`` processes."""
    records = []
    if workers == 1:
        _init_worker()
        results = map(run_task, tasks)
    else:
        results = worker_pool(workers).imap_unordered(run_task, tasks)
    for rec in results:
        records.append(rec)
        if bar is not None:
            bar.update()
    return records


def evaluate(spec: ControllerSpec, scenario: Scenario, episodes: int, workers: int = 1,
             seed: int = 0, max_steps: int | None = None, progress: bool = True
             ) -> list[dict[str, Any]]:
    """Records of the first ``episodes`` episodes of ``scenario``, in episode order."""
    steps = max_steps or scenario.max_steps
    tasks = [(spec, scenario.name, i, episode_seed(seed, i), steps) for i in range(episodes)]
    with tqdm(total=len(tasks), desc=f"{spec.name} on {scenario.name}", unit="ep",
              disable=not progress, file=sys.stderr) as bar:
        records = run_tasks(tasks, workers, bar)
    return sorted(records, key=lambda r: r["episode"])


# ----- outputs --------------------------------------------------------------------------------
def versions() -> dict[str, str]:
    out = {p: version(p) for p in ("hierzoo", "grid2op", "lightsim2grid", "pettingzoo",
                                   "torch", "numpy")}
    out["python"] = sys.version.split()[0]
    try:
        out["git"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True, cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        out["git"] = ""
    return out


def check_writable(out: Path) -> None:
    """Fail before any episode runs if ``out`` (and its CSV/MD siblings) cannot be written."""
    if out.is_dir():
        raise EvaluationError(f"--out {out} is a directory: give a file name like results.json")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".probe")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise EvaluationError(f"cannot write --out {out}: {exc.strerror or exc}") from None


def write_results(out: Path, document: dict[str, Any]) -> None:
    """JSON at ``out``, CSV and Markdown beside it (same stem), each atomically."""
    records = document["records"]
    atomic_write(out.with_suffix(".csv"), lambda fh: report.write_csv(fh, records))
    atomic_write(out.with_suffix(".md"), lambda fh: fh.write(report.results_markdown(document)))
    atomic_write(out, lambda fh: json.dump(document, fh, indent=1, allow_nan=False))


# ----- command line -----------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not usage + message
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="evaluate.py", description=__doc__.splitlines()[0])
    p.add_argument("--controller", required=True, help="e.g. donothing, expert, random+shield")
    p.add_argument("--scenario", required=True, help="nominal, stress, unseen or icaps")
    p.add_argument("--episodes", type=int, help="the first N episodes (default: all)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the episode seeds")
    p.add_argument("--checkpoint", help="policy checkpoint for flat*/hier* controllers")
    p.add_argument("--max-steps", type=int, help="episode cap (default: the scenario's 200)")
    p.add_argument("--out", required=True, type=Path, help="results JSON (CSV, MD beside)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _checked_inputs(args: argparse.Namespace) -> tuple[ControllerSpec, Scenario, int]:
    try:
        scenario = get_scenario(args.scenario)
        spec = resolve_controller(args.controller, args.checkpoint)
        episode_seed(args.seed, 0)
    except (UnknownScenarioError, UnknownControllerError, CheckpointError) as exc:
        raise EvaluationError(str(exc)) from None
    except ValueError as exc:
        raise EvaluationError(f"--seed: {exc}") from None
    n = len(scenario.episodes) if args.episodes is None else args.episodes
    if not 1 <= n <= len(scenario.episodes):
        raise EvaluationError(f"--episodes must be between 1 and {len(scenario.episodes)} "
                              f"(scenario {scenario.name}), got {n}")
    if args.workers < 1:
        raise EvaluationError(f"--workers must be >= 1, got {args.workers}")
    if args.max_steps is not None and not 1 <= args.max_steps <= scenario.max_steps:
        raise EvaluationError(f"--max-steps must be between 1 and {scenario.max_steps}")
    check_writable(args.out)
    return spec, scenario, n


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    warnings.filterwarnings("ignore")
    try:
        spec, scenario, n = _checked_inputs(args)
    except EvaluationError as exc:
        print(f"evaluate.py: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    records = evaluate(spec, scenario, n, min(args.workers, n), args.seed, args.max_steps,
                       progress=not args.quiet)
    document = {
        "controller": spec.describe(),
        "scenario": {"name": scenario.name, "grid": scenario.grid,
                     "description": scenario.description,
                     "max_steps": args.max_steps or scenario.max_steps, "episodes": n},
        "seeds": {"base": args.seed, "rule": "episode seed = base * 1000 + episode index",
                  "episodes": [r["seed"] for r in records]},
        "versions": versions(),
        "command": ["eval/evaluate.py", *(argv if argv is not None else sys.argv[1:])],
        "workers": args.workers,
        "wall_s": round(time.perf_counter() - t0, 2),
        "summary": report.summarize(records),
        "records": [{k: r[k] for k in RECORD_FIELDS} for r in records],
    }
    try:
        write_results(args.out, document)
    except OSError as exc:
        print(f"evaluate.py: error: cannot write {args.out}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    s = document["summary"]
    print(f"{spec.name} on {scenario.name}: survival {s['survival_rate']:.0%} "
          f"({s['survived']}/{s['n']}), steps {s['steps']['mean']:.1f}, "
          f"max rho {s['max_rho']['mean']:.3f}; wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
