"""Speed of hierzoo against bare Grid2Op, as ratios measured side by side in one run.

    python eval/bench.py [--quick] [--repeats 7] [--only screen training] --out bench.json

Each ratio times two things alternately (A, B, A, B, …) in this one process and reports
the median over repeats of A/B, so a machine that slows down mid-run slows both sides.
CPU time of this process (``time.process_time``) is used where only this process works;
wall time where worker processes do the work. ``--quick`` runs tiny sizes (for the test
suite) and judges nothing.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import hierzoo
from hierzoo.atomic import atomic_write
from hierzoo.cycle import play_cycle
from hierzoo.evaluation.outputs import versions
from hierzoo.grid.grids import make_grid_env
from hierzoo.planners.scripted import DoNothingPlanner, RandomPlanner
from hierzoo.predict.screening import LineScreen
from hierzoo.predict.simulation import predict

warnings.filterwarnings("ignore")
CASE14, ICAPS, IDF = "l2rpn_case14_sandbox", "l2rpn_icaps_2021", "l2rpn_idf_2023"
#: The checkout this script runs from (the bench times its train/ scripts).
REPO = Path(__file__).resolve().parents[1]


def alternate(a: Callable[[], float], b: Callable[[], float], repeats: int) -> dict[str, float]:
    """Run ``a`` and ``b`` alternately; each returns seconds per unit of work."""
    a(), b()  # warm up caches and lazy imports on both sides
    ta, tb, ratios = [], [], []
    for _ in range(repeats):
        x, y = a(), b()
        ta.append(x)
        tb.append(y)
        ratios.append(x / y)
    return {"ratio": statistics.median(ratios), "a_ms": 1e3 * statistics.median(ta),
            "b_ms": 1e3 * statistics.median(tb), "repeats": repeats}


def bare_steps(grid: str, n: int) -> Callable[[], float]:
    env = make_grid_env(grid, seed=0)
    env.reset()

    def run() -> float:
        action = env.action_space({})
        t = time.process_time()
        for _ in range(n):
            _, _, done, _ = env.step(action)
            if done:
                env.reset()
        return (time.process_time() - t) / n
    return run


def time_grid2op(grid_env: Any) -> list[float]:
    """Make ``grid_env.step`` and ``reset`` add their CPU time to the returned cell (a
    reset's own steps counted once)."""
    spent, depth = [0.0], [0]

    def timed(inner: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            depth[0] += 1
            t = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    spent[0] += time.process_time() - t
        return call

    grid_env.step, grid_env.reset = timed(grid_env.step), timed(grid_env.reset)
    return spent


def aec_steps(grid: str, n: int, shield: str, mode: str, planner: str, batched: bool = True,
              observe: bool = True, planners: int = 1) -> Callable[[], float]:
    """Seconds per AEC cycle (one grid step, driven by :func:`hierzoo.cycle.play_cycle`), the planners
    playing ``planner``: ``donothing``, ``random`` or a learned one (``flat``, ``hier``).

    The env's own grid2op ``step`` and ``reset`` are timed in place too
    (``run.grid_step_s``, one value per call): the planner's actions change what grid2op
    costs (a bus split refactorises the solver, an active redispatch runs grid2op's
    optimiser on every later step, a game over costs a reset), so the cycle minus it is
    what hierzoo adds.
    """
    env = hierzoo.env(grid=grid, shield=shield, mode=mode, max_steps=None, batched=batched,
                      planners=planners)
    env.reset(seed=0)
    actor = {"random": RandomPlanner(seed=0), "donothing": DoNothingPlanner()}.get(planner) \
        or planner_named(planner)
    spent = time_grid2op(env.unwrapped.grid_env)
    shield, check = env.unwrapped.shield, env.unwrapped.shield.check

    def timed_check(*args: Any) -> Any:
        t = time.process_time()
        try:
            return check(*args)
        finally:
            run.shield_s[0] += time.process_time() - t

    shield.check = timed_check

    raw = env.unwrapped
    # without observing, every planner plays do nothing and nothing builds its view
    chooser = actor if observe else dict.fromkeys(raw.planners, 0)

    def run() -> float:
        spent[0] = 0.0
        t = time.process_time()
        for _ in range(n):
            if raw.terminations["shield_0"] or raw.truncations["shield_0"]:
                env.reset()
            play_cycle(env, chooser)
        elapsed = time.process_time() - t
        run.grid_step_s.append(spent[0] / n)
        run.cycles[0] += n
        return elapsed / n

    run.grid_step_s = []  # type: ignore[attr-defined]
    run.shield_s, run.cycles = [0.0], [0]  # type: ignore[attr-defined]  # the shield's check
    return run


def planner_named(name: str) -> Any:
    """A controller's planner by name (``hier``, ``flat``: the shipped checkpoints)."""
    from hierzoo.controllers import resolve_controller

    return resolve_controller(name).make_planner()


def aec_pair(a: Callable[[], float], bare: Callable[[], float], repeats: int) -> dict[str, float]:
    """:func:`alternate` for an AEC loop ``a`` of :func:`aec_steps`, with the median time
    grid2op spent inside it (the warm-up call left out)."""
    result = alternate(a, bare, repeats)
    result["grid_step_ms"] = 1e3 * statistics.median(a.grid_step_s[1:])  # type: ignore[attr-defined]
    return result


def zonal_pair(zonal: str, single: str, quick: bool, repeats: int) -> dict[str, float]:
    """Wall seconds per AEC step of a zonal controller (A, e.g. ``hier+safer@areas``) and of
    the same controller as one planner (B), each replaying the same ``idf`` episode (with its
    opponent, episode 0: the attacks start at step 43, so a whole episode is timed, not a calm
    start); with each side's power flows per planner and step (its planners' own and their
    groundings', the coordinator's included) and per step in all. Alternated; the first pair
    is the warm-up."""
    from hierzoo import _grid2op
    from hierzoo.controllers import resolve_controller
    from hierzoo.evaluation.scenarios import get_scenario

    scenario = get_scenario("idf")
    steps = 20 if quick else scenario.max_steps

    def side(name: str) -> Callable[[], float]:
        spec = resolve_controller(name)
        planner = spec.make_planner()
        env = hierzoo.env(grid=IDF, max_steps=steps, **spec.env_kwargs())
        raw = env.unwrapped
        spent = time_grid2op(raw.grid_env)

        def count(raw: Any, decision: Any) -> None:
            run.flows[0] += decision.proposal.simulations + decision.verdict.simulations

        def run() -> float:
            _grid2op.canonical_opponent(raw.grid_env, 0, steps)
            env.reset(seed=0, options=scenario.reset_options(scenario.episodes[0], steps))
            planner.reset(0)
            spent[0], done, before, t = 0.0, 0, planner.simulations, time.perf_counter()
            while not (env.terminations["shield_0"] or env.truncations["shield_0"]):
                play_cycle(env, planner, count)
                done += 1
            run.flows[0] += planner.simulations - before
            run.steps[0] += done
            run.grid_step_s.append(spent[0] / done)
            return (time.perf_counter() - t) / done

        run.flows, run.steps, run.planners = [0], [0], len(raw.planners)  # type: ignore[attr-defined]
        run.grid_step_s = []  # type: ignore[attr-defined]
        return run

    a, b = side(zonal), side(single)
    result = alternate(a, b, 1 if quick else max(1, repeats // 3))
    result["grid_step_ms"] = 1e3 * statistics.median(a.grid_step_s[1:])  # type: ignore[attr-defined]
    for key, run in (("a", a), ("b", b)):
        n = max(run.steps[0], 1)  # type: ignore[attr-defined]
        result[f"{key}_flows_per_step"] = run.flows[0] / n  # type: ignore[attr-defined]
        result[f"{key}_flows_per_planner_step"] = result[f"{key}_flows_per_step"] / run.planners  # type: ignore[attr-defined]
    return result


def screening_pair(grid: str, states: int, repeats: int) -> dict[str, float]:
    """Judge every line switch of a state with one simulate each (A) or one batch (B).

    A simulation only works on the env's current observation, so both sides are timed on
    the same live state, in alternating order, over ``states`` steps of a do-nothing run.
    """
    env = make_grid_env(grid, seed=0)
    screen = LineScreen(env, fallback=True)
    space = env.action_space

    def one_by_one(o: Any) -> float:
        t = time.process_time()
        for i in range(o.n_line):
            predict(o, space({"set_line_status": [(i, -1 if o.line_status[i] else 1)]}))
        return time.process_time() - t

    def batched(o: Any) -> float:
        t = time.process_time()
        lines = np.arange(o.n_line)
        screen.screen(o, lines[o.line_status].tolist())
        screen.screen_reconnect(o, lines[~o.line_status].tolist())
        return time.process_time() - t

    ta, tb, ratios = [], [], []
    for _ in range(repeats):
        obs, a, b = env.reset(), 0.0, 0.0
        for k in range(states):
            if k % 2:
                a += one_by_one(obs)
                b += batched(obs)
            else:
                b += batched(obs)
                a += one_by_one(obs)
            obs, _, done, _ = env.step(space({}))
            if done:
                obs = env.reset()
        ta.append(a / states)
        tb.append(b / states)
        ratios.append(a / b)
    return {"ratio": statistics.median(ratios), "a_ms": 1e3 * statistics.median(ta),
            "b_ms": 1e3 * statistics.median(tb), "repeats": repeats}


def eval_throughput(quick: bool, repeats: int, cold: bool) -> dict[str, float]:
    """Episodes per second of eval/evaluate.py with 2 workers over 1 (wall time).

    Warm (``cold=False``): the worker pool and its envs are already up, as in every run of a
    process after its first and in paper.py's single pool: the steady-state throughput.
    Cold: each run starts its processes and envs from nothing (a lone evaluate.py command).
    """
    from hierzoo.controllers import resolve_controller
    from hierzoo.evaluation import episodes as ev
    from hierzoo.evaluation.scenarios import get_scenario

    spec, scenario = resolve_controller("expert"), get_scenario("stress")
    n, steps = (2, 10) if quick else (20, 200)

    def run(workers: int) -> float:
        if cold:
            ev.close_workers()
        t = time.perf_counter()
        ev.evaluate(spec, scenario, n, workers, max_steps=steps, progress=False)
        return (time.perf_counter() - t) / n

    if not cold:
        run(1), run(2)  # warm up: start the pool, build the envs
    ta, tb, ratios = [], [], []
    for _ in range(repeats):
        one, two = run(1), run(2)
        ta.append(one)
        tb.append(two)
        ratios.append(one / two)
    return {"ratio": statistics.median(ratios), "a_ms": 1e3 * statistics.median(ta),
            "b_ms": 1e3 * statistics.median(tb), "repeats": repeats}


def pool_start(repeats: int) -> dict[str, float]:
    """Seconds to start a 2-worker pool and have each worker answer once: fresh interpreters
    that import hierzoo (A: ``spawn``, hierzoo's pools before) against forks of the warm
    forkserver (B: the default; its own start, once per process, is in the warm-up)."""
    from hierzoo.workers import WorkerPool

    def start(method: str) -> Callable[[], float]:
        def run() -> float:
            t = time.perf_counter()
            with WorkerPool(abs, 2, start_method=method) as pool:
                dict(pool.imap([-1, -2]))
            return time.perf_counter() - t
        return run

    return alternate(start("spawn"), start("forkserver"), repeats)


def training_progress(script: str, *args: str) -> list[dict[str, str]]:
    """The ``progress.csv`` rows of one ``train/SCRIPT.py`` run in a temporary directory."""
    with tempfile.TemporaryDirectory() as out:
        subprocess.run([sys.executable, str(REPO / "train" / f"{script}.py"), "--out", out,
                        *args], check=True, stdout=subprocess.DEVNULL, cwd=REPO)
        with open(Path(out) / "progress.csv") as fh:
            return list(csv.DictReader(fh))


def ppo_seconds_per_step(mode: str, steps: int, *extra: str) -> tuple[float, float]:
    """One ``train/ppo.py`` run of ``steps`` steps on 2 workers: seconds per step of rollout
    collection (the updates' charts/rollout_SPS, summed as time) and of the whole run
    (charts/SPS: the workers' start-up excluded)."""
    rows = training_progress("ppo", "--mode", mode, "--total-steps", str(steps), "--num-envs",
                             "2", "--no-progress", "--save-every", "10000", *extra)
    done, rollout = 0, 0.0
    for row in rows:
        n, done = int(row["global_step"]) - done, int(row["global_step"])
        rollout += n / float(row["charts/rollout_SPS"])
    return rollout / done, 1.0 / float(rows[-1]["charts/SPS"])


def training_throughput(mode: str, quick: bool, repeats: int) -> dict[str, float]:
    """PPO's rollout steps per second (2 workers) against the bare grid2op step rate of one
    process, alternately: ``ratio`` counts rollout collection alone (the goal's "training
    rollout steps"), ``overall_ratio`` everything (charts/SPS, learning included)."""
    steps = 512 if quick else 4096
    bare = bare_steps(CASE14, 200 if quick else 1000)
    ta, to, tb, ratios, overall = [], [], [], [], []
    for _ in range(repeats):
        (a, a_all), b = ppo_seconds_per_step(mode, steps), bare()
        ta.append(a)
        to.append(a_all)
        tb.append(b)
        ratios.append(b / a)  # throughput ratios: training steps/s over bare steps/s
        overall.append(b / a_all)
    return {"ratio": statistics.median(ratios), "a_ms": 1e3 * statistics.median(ta),
            "b_ms": 1e3 * statistics.median(tb), "overall_ratio": statistics.median(overall),
            "overall_a_ms": 1e3 * statistics.median(to), "repeats": repeats}


def imitation_seconds_per_state(quick: bool, teacher: str = "teacher",
                                workers: int = 2) -> float:
    """One small ``train/imitate.py`` run of the shipped recipe (``teacher``, act_above 0.95):
    wall seconds per labelled state, teacher episodes, DAgger and fitting included."""
    episodes = ["--teacher-episodes", "2", "--dagger-episodes", "2", "--dagger-rounds", "1",
                "--max-steps", "50", "--epochs", "3"] if quick else \
               ["--teacher-episodes", "8", "--dagger-episodes", "4", "--dagger-rounds", "1"]
    rows = training_progress("imitate", "--teacher", teacher, "--act-above", "0.95",
                             "--workers", str(workers), *episodes)
    return sum(float(r["wall_s"]) for r in rows) / int(rows[-1]["states"])


def imitation_throughput(quick: bool, repeats: int) -> dict[str, float]:
    """Labelled states per second of the imitation phase against bare grid2op steps of one
    process, alternately (the teacher grounds every intent in danger: this is its price)."""
    bare = bare_steps(CASE14, 200 if quick else 1000)
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(imitation_seconds_per_state(quick))
        tb.append(bare())
    a, b = statistics.median(ta), statistics.median(tb)
    return {"ratio": b / a, "a_ms": 1e3 * a, "b_ms": 1e3 * b, "repeats": repeats}


def traced_vs_untraced(quick: bool, repeats: int) -> dict[str, float]:
    """CPU seconds per step of one stress episode of hier+safer traced (A: the trace and
    grid2op's EpisodeData written) against the same episode untraced (B): what
    ``eval/evaluate.py --trace`` adds to a step (its replay plays each episode once more)."""
    from hierzoo.controllers import resolve_controller
    from hierzoo.evaluation.episodes import run_episode
    from hierzoo.evaluation.scenarios import episode_seed, get_scenario
    from hierzoo.evaluation.trace import EpisodeTracer

    steps = 10 if quick else 100
    spec, scenario = resolve_controller("hier+safer"), get_scenario("stress")
    env = hierzoo.raw_env(**{**scenario.env_kwargs(), **spec.env_kwargs(), "max_steps": steps})
    planner, tmp = spec.make_planner(), Path(tempfile.mkdtemp(prefix="hierzoo-bench-trace-"))

    def play(traced: bool) -> Callable[[], float]:
        def run() -> float:
            tracer = EpisodeTracer(tmp / "ep.trace.jsonl", tmp / "grid2op") if traced else None
            t0 = time.process_time()
            record = run_episode(env, planner, scenario, scenario.episodes[0], episode_seed(0, 0),
                                 spec.name, steps, tracer=tracer)
            if tracer is not None:
                tracer.finish(record)
            return (time.process_time() - t0) / record["steps"]
        return run

    try:
        return alternate(play(True), play(False), repeats)
    finally:
        env.close()


def ray_vs_pool(quick: bool, repeats: int) -> dict[str, float]:
    """``ratio`` = pool seconds per episode / Ray's (>= 1: Ray as fast); ``a_ms`` the pool's
    ms per episode, ``b_ms`` Ray's, ``overhead_ms`` Ray's round trip per call that plays
    nothing minus the pool's."""
    from hierzoo.controllers import resolve_controller
    from hierzoo.evaluation import episodes as ev
    from hierzoo.evaluation.scenarios import episode_seed

    spec = resolve_controller("expert")
    n, steps = (2, 10) if quick else (20, 200)
    tasks = [(spec, "stress", i, episode_seed(0, i), steps) for i in range(n)]

    def pool() -> float:
        t = time.perf_counter()
        ev.run_tasks(tasks, 2)
        return (time.perf_counter() - t) / n

    def on_ray() -> float:
        t = time.perf_counter()
        ev.run_tasks(tasks, 2, ray="local")
        return (time.perf_counter() - t) / n

    pool(), on_ray()  # warm up: processes, actors, envs
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(pool())
        tb.append(on_ray())
    return {"ratio": statistics.median(ta) / statistics.median(tb),
            "a_ms": 1e3 * statistics.median(ta), "b_ms": 1e3 * statistics.median(tb),
            "ray_call_ms": (ray_ms := _round_trip_ms(ev.worker_pool(2, ray="local"))),
            "pool_call_ms": (pool_ms := _round_trip_ms(ev.worker_pool(2))),
            "overhead_ms": ray_ms - pool_ms, "repeats": repeats}


def _round_trip_ms(pool: Any, calls: int = 50) -> float:
    """A call the worker answers without playing: the engine's round trip per call."""
    pool.ping()
    t = time.perf_counter()
    for _ in range(calls):
        pool.ping()
    return 1e3 * (time.perf_counter() - t) / calls


def ppo_ray_vs_workers(mode: str, quick: bool, repeats: int) -> dict[str, float]:
    """``ratio`` = the worker processes' rollout seconds per step / the Ray actors' (>= 1: Ray
    as fast); each run is a ``train/ppo.py`` process of its own (``--ray local`` starts its
    own 2-CPU cluster, whose start is outside charts/rollout_SPS)."""
    from hierzoo.evaluation import episodes as ev
    from hierzoo.workers import shutdown_ray

    ev.release_actors()
    shutdown_ray()  # the evaluation row's cluster: the runs start their own
    steps = 64 if quick else 4096
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(ppo_seconds_per_step(mode, steps)[0])
        tb.append(ppo_seconds_per_step(mode, steps, "--ray", "local")[0])
    return {"ratio": statistics.median(ta) / statistics.median(tb),
            "a_ms": 1e3 * statistics.median(ta), "b_ms": 1e3 * statistics.median(tb),
            "repeats": repeats}


class NoSuchRatio(ValueError):
    """``--only`` matched no ratio's name."""


def measure(quick: bool, repeats: int, only: list[str] | None = None) -> dict[str, Any]:
    """Every ratio (or those whose name holds one of ``only``), measured in this order."""
    n = 20 if quick else 300
    states = 2 if quick else 25
    out: dict[str, Any] = {}
    lazy_bare: list[Callable[[], float]] = []

    def bare() -> float:  # one bare env for every AEC row, built on first use
        if not lazy_bare:
            lazy_bare.append(bare_steps(CASE14, n))
        return lazy_bare[0]()

    def record(name: str, goal: str, measure_it: Callable[[], dict[str, float]]) -> None:
        if only and not any(part in name for part in only):
            return
        result = measure_it()
        result["goal"] = goal
        out[name] = result
        overall = (f"; overall {result['overall_ratio']:.2f}, {result['overall_a_ms']:.3f} ms"
                   if "overall_ratio" in result else "")
        if "grid_step_ms" in result:
            overall += f"; grid2op inside {result['grid_step_ms']:.3f} ms"
        if "overhead_ms" in result:
            overall += (f"; a call playing nothing: Ray {result['ray_call_ms']:.2f} ms, pool "
                        f"{result['pool_call_ms']:.2f} ms")
        if "a_shield_ms" in result:
            overall += (f"; shield check {result['a_shield_ms']:.3f} ms vs "
                        f"{result['b_shield_ms']:.3f} ms")
        print(f"{name:48s} {result['ratio']:7.2f}  (goal {goal}; {result['a_ms']:.3f} ms vs "
              f"{result['b_ms']:.3f} ms{overall})", flush=True)

    def aec(shield: str, mode: str, planner: str, **kw: Any) -> Callable[[], dict[str, float]]:
        return lambda: aec_pair(aec_steps(CASE14, n, shield, mode, planner, **kw), bare, repeats)

    record("aec_none_donothing_vs_bare", "<= 1.10", aec("none", "hierarchical", "donothing"))
    record("aec_none_donothing_no_observe_vs_bare", "(env overhead alone)",
           aec("none", "hierarchical", "donothing", observe=False))
    for grid, goal in ((CASE14, ">= 20"), (ICAPS, ">= 50")):
        record(f"screen_simulate_vs_batched_{grid}", goal,
               lambda grid=grid: screening_pair(grid, states, repeats))
    for cold, name, goal in ((False, "", ">= 1.7"), (True, "_cold", "(process start included)")):
        record(f"evaluation_2_workers_vs_1{name}", goal,
               lambda cold=cold: eval_throughput(quick, max(1, repeats // 3), cold=cold))
    record("pool_start_spawn_vs_forkserver", ">= 10",
           lambda: pool_start(max(1, repeats // 3)))
    if not quick:  # a Ray cluster start is 15-40 s: tests/test_ray.py runs the quick form
        record("evaluation_ray_2_cpus_vs_pool_2_workers", ">= 0.9",
               lambda: ray_vs_pool(quick, max(1, repeats // 3)))
        for mode in ("flat", "hierarchical"):
            record(f"training_{mode}_rollout_ray_2_actors_vs_2_workers", ">= 0.9",
                   lambda mode=mode: ppo_ray_vs_workers(mode, quick, 2))
    for mode in ("flat", "hierarchical"):
        record(f"training_{mode}_rollout_steps_per_s_vs_bare", ">= 0.7",
               lambda mode=mode: training_throughput(mode, quick, 1 if quick else 2))
    record("training_imitation_labelled_states_per_s_vs_bare", "(the teacher's search)",
           lambda: imitation_throughput(quick, 1 if quick else 2))
    record("aec_hier_safer_vs_expert_per_step", "(the shipped planner beside the expert)",
           lambda: alternate(aec_steps(CASE14, n, "safer", "hierarchical", "hier"),
                             aec_steps(CASE14, n, "none", "flat", "expert"), repeats))
    record("trace_hier_safer_traced_vs_untraced_per_step", "(what --trace adds to a step)",
           lambda: traced_vs_untraced(quick, repeats))
    for batched in (True, False):
        tag = "batched" if batched else "unbatched"
        for mode in ("flat", "hierarchical"):
            record(f"aec_simulate_random_{mode}_{tag}_vs_bare",
                   "<= 1.5" if batched else "(simulate alone, for comparison)",
                   aec("simulate", mode, "random", batched=batched))
    for mode, planner in (("flat", "flat"), ("hierarchical", "hier")):  # as deployed
        record(f"aec_simulate_{planner}_checkpoint_batched_vs_bare",
               "(the shipped learned planner)", aec("simulate", mode, planner))
    def against_simulate(shield: str, grid: str) -> Callable[[], dict[str, float]]:
        def run() -> dict[str, float]:  # the same random hierarchical planner on both sides
            a = aec_steps(grid, n, shield, "hierarchical", "random")
            b = aec_steps(grid, n, "simulate", "hierarchical", "random")
            result = alternate(a, b, repeats)
            result["grid_step_ms"] = 1e3 * statistics.median(a.grid_step_s[1:])  # type: ignore[attr-defined]
            # the shields' own check, per step (the warm-up call included: a mean over all)
            result["a_shield_ms"] = 1e3 * a.shield_s[0] / a.cycles[0]  # type: ignore[attr-defined]
            result["b_shield_ms"] = 1e3 * b.shield_s[0] / b.cycles[0]  # type: ignore[attr-defined]
            return result
        return run

    for grid in (CASE14, ICAPS):  # shields beyond one step: their cost per AEC step
        record(f"aec_n1_vs_simulate_random_hierarchical_{grid}", "<= 3", against_simulate("n1", grid))
        record(f"aec_lookahead_vs_simulate_random_hierarchical_{grid}",
               "(3 chained simulates per action judged)", against_simulate("lookahead", grid))
        for shield in ("n1_projection", "lookahead_projection"):
            record(f"aec_{shield}_vs_simulate_random_hierarchical_{grid}",
                   "(searches 16 neighbours when the proposal fails)",
                   against_simulate(shield, grid))
    for zonal, single in (("hier+safer@areas", "hier+safer"), ("expert@areas", "expert")):
        record(f"aec_{zonal.replace('+', '_').replace('@', '_')}_vs_1_planner_wall_{IDF}",
               "<= 1" if single == "hier+safer" else "(the expert per area)",
               lambda zonal=zonal, single=single: zonal_pair(zonal, single, quick, repeats))
    if only and not out:
        raise NoSuchRatio(f"--only {' '.join(only)} names no ratio: see the names in docs/BENCH.md")
    return out


def goal_met(goal: str, ratio: float) -> bool | None:
    """Whether ``ratio`` meets a goal written ``"<= 1.5"`` or ``">= 20"`` (None: no goal)."""
    parts = goal.split()
    if len(parts) < 2 or parts[0] not in ("<=", ">="):
        return None
    bound = float(parts[1])
    return ratio <= bound if parts[0] == "<=" else ratio >= bound


def markdown(results: dict[str, Any]) -> str:
    """The ratios as a Markdown table, with the conditions they were measured in."""
    lines = [
        f"Measured by `python eval/bench.py` at {results['git'] or 'an unknown commit'} on "
        f"{results['cpu_count']} cores (load average {results['load_before']:.2f} before, "
        f"{results['load_after']:.2f} after); each ratio is the median of alternated repeats"
        + (f" (only those matching {' '.join(results['only'])})." if results.get("only") else "."),
        "",
        "A is hierzoo's side, B the baseline; for the AEC loops, \"grid2op in A\" is the",
        "env's own grid2op step and reset timed inside A; the rest of A is the AEC turns, the",
        "planner and the shield's predictions (through simulate or the batched path).",
        "",
        "| ratio | measured | goal | met | A (ms) | B (ms) | grid2op in A (ms) | rest of A (ms) |",
        "|---|---:|---|---|---:|---:|---:|---:|",
    ]
    for name, r in results["ratios"].items():
        met = {True: "yes", False: "no", None: ""}[goal_met(r["goal"], r["ratio"])]
        measured = f"{r['ratio']:.2f}" + (f" (overall {r['overall_ratio']:.2f})"
                                          if "overall_ratio" in r else "")
        measured += (f" (engine +{r['overhead_ms']:.2f} ms per call)" if "overhead_ms" in r
                     else "")
        measured += (f" (power flows a step A {r['a_flows_per_step']:.1f}, B "
                     f"{r['b_flows_per_step']:.1f}; a planner's A {r['a_flows_per_planner_step']:.1f}, "
                     f"B {r['b_flows_per_planner_step']:.1f})" if "a_flows_per_step" in r else "")
        inside = (f"{r['grid_step_ms']:.3f} | {r['a_ms'] - r['grid_step_ms']:.3f}"
                  if "grid_step_ms" in r else " |")
        lines.append(f"| `{name}` | {measured} | {r['goal']} | {met} | {r['a_ms']:.3f} | "
                     f"{r['b_ms']:.3f} | {inside} |")
    return "\n".join(lines) + "\n"


def with_section(text: str, key: str, table: str) -> str:
    """``text`` with the section of the ``--only KEY`` rows replaced by ``table`` (or
    appended): a partial run updates its rows and leaves the full run's table alone."""
    start, end = f"<!-- bench --only {key} -->", f"<!-- /bench --only {key} -->"
    section = f"{start}\n## `--only {key}`\n\n{table}{end}\n"
    if start in text and end in text:
        head, rest = text.split(start, 1)
        return head + section + rest.split(end, 1)[1].lstrip("\n")
    return text.rstrip("\n") + "\n\n" + section


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for the test suite")
    parser.add_argument("--repeats", type=int, default=None, help="alternations per ratio")
    parser.add_argument("--out", type=Path, default=Path("bench.json"))
    parser.add_argument("--md", type=Path, default=None, help="also write the table here "
                        "(with --only: as that section of an existing file)")
    parser.add_argument("--only", nargs="+", default=None, metavar="PART",
                        help="measure only the ratios whose name holds one of these")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as evaluation workers: idle pool threads spin on CPU time
    repeats = args.repeats or (2 if args.quick else 7)
    if repeats < 1:
        print("bench: --repeats must be >= 1", file=sys.stderr)
        return 2
    results: dict[str, Any] = {"quick": args.quick, "cpu_count": os.cpu_count(),
                               "git": versions()["git"], "load_before": os.getloadavg()[0],
                               "only": args.only}
    try:
        results["ratios"] = measure(args.quick, repeats, args.only)
    except NoSuchRatio as exc:
        print(f"bench: {exc}", file=sys.stderr)
        return 2
    results["load_after"] = os.getloadavg()[0]
    atomic_write(args.out, lambda fh: json.dump(results, fh, indent=2))
    print(f"wrote {args.out}")
    if args.md is not None:
        table = markdown(results)
        if args.only and args.md.exists():  # a section of its own beside the full run's
            table = with_section(args.md.read_text(), " ".join(args.only), table)
        atomic_write(args.md, lambda fh: fh.write(table))
        print(f"wrote {args.md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
