"""Playing evaluation episodes: one episode's record, and many episodes on worker processes.

Episodes run on the supervised pool (:mod:`hierzoo.workers`: processes started once per
process and reused by later runs, each keeping its envs, or Ray actors; :func:`run_tasks`)
and are merged in task order; each is seeded with
:func:`hierzoo.evaluation.scenarios.episode_seed` before its reset, so the same seed gives
the same records (``wall_s`` aside) with any worker count.

Per-episode fields (:data:`RECORD_FIELDS`): max ρ and the margins m = 1 − max ρ include
the state before the first action (``initial_rho``) and exclude the state after a game
over; ``vetoes`` counts steps whose proposal the shield did not execute, ``replaced``
those of them where it executed a corrective action instead of do nothing;
``simulations`` counts power flows computed by grounding, shield and planner (the expert);
``shield_failures`` the steps where the shield broke its contract and do nothing ran
(:mod:`hierzoo.cycle`); ``error`` the planner's error when ``failure_mode`` is ``error``;
``planners`` the zonal planners the controller ran as, ``merge_skipped`` the planners'
proposals the merge dropped over the episode (a conflict with an earlier planner's, or
over the grid's per-step limits on lines and substations changed); ``retries`` and
``timeouts`` the times the episode was played again because its worker died or missed the
``--task-timeout`` deadline (:class:`hierzoo.workers.WorkerPool`; a replay is seeded alike, so
every other field is the first try's).
"""

from __future__ import annotations

import atexit
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

from tqdm import tqdm

import hierzoo
from hierzoo import _grid2op
from hierzoo.controllers import ControllerSpec
from hierzoo.cycle import play_cycle
from hierzoo.evaluation.scenarios import EpisodeSpec, Scenario, episode_seed, get_scenario
from hierzoo.grid.outages import InfeasibleOutageError
from hierzoo.planner import Planner
from hierzoo.workers import WorkerPool, ray_cpus

RECORD_FIELDS: tuple[str, ...] = (
    "controller", "scenario", "grid", "episode", "seed", "chronic", "start", "outage_line",
    "steps", "max_steps", "reward", "max_rho", "mean_margin", "min_margin", "vetoes",
    "failure_mode", "simulations", "wall_s",
    # additions beyond the list
    "case_id", "initial_rho", "replaced", "illegal", "survived", "shield_failures", "error",
    "planners", "merge_skipped", "retries", "timeouts",
)


def _empty(t0: float) -> dict[str, Any]:
    """The fields of an episode that played no step."""
    return dict(steps=0, reward=0.0, initial_rho=None, max_rho=None, mean_margin=None,
                min_margin=None, vetoes=0, replaced=0, illegal=0, simulations=0,
                survived=False, shield_failures=0, error="", merge_skipped=0,
                wall_s=round(time.perf_counter() - t0, 4))


def start_episode(env: Any, scenario: Scenario, ep: EpisodeSpec, seed: int, max_steps: int
                  ) -> Any:
    """Reset the raw AEC env at ``ep``'s start with ``seed``, its opponent made canonical
    for ``seed`` first (what :func:`run_episode` plays from; a script that steps the env
    itself starts here to see the same states)."""
    _grid2op.canonical_opponent(env.grid_env, seed, max_steps)
    return env.reset(seed=seed, options=scenario.reset_options(ep, max_steps))


def run_episode(env: Any, planner: Planner, scenario: Scenario, ep: EpisodeSpec, seed: int,
                controller: str, max_steps: int, tracer: Any = None) -> dict[str, Any]:
    """Play one episode of ``scenario`` in the raw AEC env; the shield follows its mask.
    ``tracer`` (:class:`hierzoo.evaluation.trace.EpisodeTracer`) watches without acting.

    A planner that raises ends its episode with ``failure_mode="error"`` and the error in
    the record, not the run."""
    t0 = time.perf_counter()
    planner.reset(seed)
    record: dict[str, Any] = {
        "controller": controller, "scenario": scenario.name, "grid": scenario.grid,
        "episode": ep.index, "seed": seed, "chronic": ep.chronic, "start": ep.start,
        "outage_line": ep.outage_line, "case_id": ep.case_id, "max_steps": max_steps,
        "planners": len(env.planners),
    }
    try:
        start_episode(env, scenario, ep, seed, max_steps)
    except InfeasibleOutageError:
        record.update(_empty(t0), failure_mode="infeasible")
        return record
    rhos = [float(env.grid_observation.rho.max())]
    if tracer is not None:
        tracer.start(env, planner, record)
    sims0 = planner.simulations
    reward, vetoes, replaced, illegal, sims, failures, skipped = 0.0, 0, 0, 0, 0, 0, 0
    while True:
        try:
            info = play_cycle(env, planner, tracer and tracer.before_grid_step)
        except Exception as exc:  # noqa: BLE001 - a broken planner fails its episode, not the run
            record.update(_empty(t0), steps=env.steps, failure_mode="error",
                          error=f"{type(exc).__name__}: {exc}".splitlines()[0][:200])
            return record
        reward += float(env.rewards["shield_0"])
        vetoes += int(info["vetoed"])
        replaced += int(info["replaced"])
        illegal += int(info["illegal"])
        sims += int(info["simulations"])
        failures += int(info["shield_failures"])
        skipped += int(info["merge_skipped"])
        if tracer is not None:
            tracer.after_step(env, info)
        if not info["game_over"]:
            rhos.append(float(env.grid_observation.rho.max()))
        if env.terminations["shield_0"] or env.truncations["shield_0"]:
            break
    margins = [1.0 - r for r in rhos]
    record.update(
        steps=env.steps, reward=round(reward, 6), initial_rho=round(rhos[0], 6),
        max_rho=round(max(rhos), 6), mean_margin=round(sum(margins) / len(margins), 6),
        min_margin=round(min(margins), 6), vetoes=vetoes, replaced=replaced, illegal=illegal,
        simulations=sims + planner.simulations - sims0,
        failure_mode=env.failure_mode, survived=env.failure_mode == "time_limit",
        shield_failures=failures, error="", merge_skipped=skipped, wall_s=round(time.perf_counter() - t0, 4),
    )
    return record


# ----- workers -------------------------------------------------------------------------------
class Task(NamedTuple):
    """One episode to play: the pool's unit of work (picklable, seeded on its own)."""

    spec: ControllerSpec
    scenario: str
    episode: int
    seed: int
    max_steps: int

    def describe(self) -> str:
        return f"episode {self.episode} of {self.spec.name} on {self.scenario}"


#: Envs kept per process (one per controller, scenario and cap), least recently used dropped.
CACHE_SIZE = 4
_CACHE: dict[tuple[ControllerSpec, str, int], tuple[Any, Planner, Scenario]] = {}
#: Grid2Op envs kept per process, one per grid and outage setting, shared by every
#: controller's env on them: a build costs a second, a controller's env on a built one a
#: tenth, and each episode's seeded reset fixes its state (the paper's quick run built ~100
#: envs for ~100 one-episode runs; now a few).
GRID_CACHE_SIZE = 3
_GRIDS: dict[tuple[str, bool], Any] = {}
_POOLS: dict[tuple[str | None, int, float | None], WorkerPool] = {}


def init_worker() -> None:
    """The pool's initializer: one torch thread per worker, no warnings on stderr."""
    import torch

    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")


def run_task(task: Task) -> dict[str, Any]:
    """Play one episode in this process, on the env and planner of its controller, scenario
    and cap, built on first use (on this process's Grid2Op env of the scenario's grid) and
    kept."""
    spec, scen_name, index, seed, max_steps = task
    key = (spec, scen_name, max_steps)
    if key in _CACHE:
        _CACHE[key] = _CACHE.pop(key)  # most recently used last
    else:
        while len(_CACHE) >= CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))  # its grid env stays in _GRIDS
        scenario = get_scenario(scen_name)
        env = hierzoo.raw_env(**{**scenario.env_kwargs(), **spec.env_kwargs(),
                                 "max_steps": max_steps, "locked_outages": False,
                                 "grid_env": _grid_env(scenario)})
        _CACHE[key] = (env, spec.make_planner(), scenario)
    env, planner, scenario = _CACHE[key]
    return run_episode(env, planner, scenario, scenario.episodes[index], seed, spec.name,
                       max_steps)


def _grid_env(scenario: Scenario) -> Any:
    """This process's Grid2Op env of ``scenario``'s grid and outage setting."""
    key = (scenario.grid, scenario.locked_outages)
    if key in _GRIDS:
        _GRIDS[key] = _GRIDS.pop(key)
    else:
        while len(_GRIDS) >= GRID_CACHE_SIZE:
            old_key = next(iter(_GRIDS))
            for k in [k for k, (env, _, _) in _CACHE.items() if env.grid_env is _GRIDS[old_key]]:
                del _CACHE[k]
            _GRIDS.pop(old_key).close()
        _GRIDS[key] = hierzoo.make_grid_env(scenario.grid, locked_outages=scenario.locked_outages)
    return _GRIDS[key]


def worker_pool(workers: int, ray: str | None = None,
                task_timeout: float | None = None) -> WorkerPool:
    """The episode workers (:class:`hierzoo.workers.WorkerPool`): ``workers`` processes, or
    with ``ray`` one actor per CPU of that cluster. Started on first use and reused by every
    later run of this process: a start costs seconds (imports, envs) that runs of a few
    episodes, or the many (controller, scenario) runs of the paper's tables, would otherwise
    pay each time."""
    key = (ray, workers if ray is None else 0, task_timeout)
    if key not in _POOLS:
        if ray is not None:  # one set of actors per cluster: they hold its CPUs
            release_actors()
            workers = ray_cpus(ray, workers)
        _POOLS[key] = WorkerPool(run_task, workers, initializer=init_worker, ray=ray,
                                 task_timeout=task_timeout)
    return _POOLS[key]


def release_actors() -> None:
    """Stop the Ray actors, so that their CPUs go to others (PPO's rollout actors)."""
    for key in [k for k in _POOLS if k[0] is not None]:
        _POOLS.pop(key).close()


def cached_envs() -> tuple[int, int]:
    """This process's kept envs: (Grid2Op envs, controllers' envs built on them)."""
    return len(_GRIDS), len(_CACHE)


@atexit.register
def close_workers() -> None:
    """Stop the worker pools and drop this process's cached envs (the next run starts cold)."""
    for pool in _POOLS.values():
        pool.close()
    _POOLS.clear()
    _CACHE.clear()
    for grid_env in _GRIDS.values():
        grid_env.close()
    _GRIDS.clear()


def run_tasks(tasks: Sequence[Task], workers: int, bar: Any = None,
              on_record: Callable[[dict[str, Any]], None] | None = None,
              ray: str | None = None, task_timeout: float | None = None
              ) -> list[dict[str, Any]]:
    """Records of ``tasks``, in task order: here (one worker, no deadline), or on the
    pool of ``workers`` processes (or ``ray`` actors); ``on_record`` sees each record as it
    lands (the journal)."""
    tasks = [Task(*t) for t in tasks]
    if not tasks:  # a resume with nothing left to play starts no worker
        return []
    pool = None
    if workers == 1 and ray is None and task_timeout is None:
        init_worker()
        results: Iterable[tuple[int, dict[str, Any]]] = enumerate(map(run_task, tasks))
    else:
        pool = worker_pool(workers, ray, task_timeout)
        results = pool.imap(tasks, label=Task.describe, key=lambda t: t.episode)
    records: list[Any] = [None] * len(tasks)
    for i, rec in results:
        replays = pool.replays.get(i, {}) if pool is not None else {}
        rec.update(retries=replays.get("retries", 0), timeouts=replays.get("timeouts", 0))
        records[i] = rec
        if on_record is not None:
            on_record(rec)
        if bar is not None:
            if hasattr(bar, "set_postfix_str"):  # which row is playing (a run of many rows)
                bar.set_postfix_str(f"{rec.get('controller')} on {rec.get('scenario')}",
                                    refresh=False)
            bar.update()
    return records


def evaluate(spec: ControllerSpec, scenario: Scenario, episodes: int, workers: int = 1,
             seed: int = 0, max_steps: int | None = None, progress: bool = True
             ) -> list[dict[str, Any]]:
    """Records of the first ``episodes`` episodes of ``scenario``, in episode order."""
    steps = max_steps or scenario.max_steps
    tasks = [Task(spec, scenario.name, i, episode_seed(seed, i), steps) for i in range(episodes)]
    with tqdm(total=len(tasks), desc=f"{spec.name} on {scenario.name}", unit="ep",
              disable=not progress, file=sys.stderr) as bar:
        return run_tasks(tasks, workers, bar)


