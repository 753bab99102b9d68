"""Evaluate one controller on one scenario: per-episode records, a summary, JSON/CSV/Markdown.

    python eval/evaluate.py --controller expert --scenario stress --workers 2 --out stress.json
    python eval/evaluate.py --controller expert --grid l2rpn_idf_2023 --planners 4 --out idf.json

``--grid NAME`` plays any bundled grid (the ``grid:NAME`` scenario of
:mod:`hierzoo.evaluation.scenarios`: its chronics × starts every 36 steps, interleaved, its
own opponent on); ``--planners N`` runs the controller as N zonal planners (one connected
zone each, proposals merged within the grid's limits; a learned policy shares its weights).

Episodes run in worker processes (``--workers``) and are merged in episode order; each is
seeded from ``--seed`` (:func:`hierzoo.evaluation.scenarios.episode_seed`), so the same
seed gives the same records (``wall_s`` aside) with any worker count. The record fields
are :data:`hierzoo.evaluation.episodes.RECORD_FIELDS`. The three outputs are written
atomically (temporary file, then rename): a failed or interrupted run never leaves an
earlier results file half-written. Bad inputs are one line on stderr and exit code 2.

Each finished episode is appended to ``X.journal.jsonl`` beside ``--out X.json``; after a
kill, the same command with ``--resume`` plays only the missing episodes and writes the
outputs an uninterrupted run would have (``wall_s`` aside). ``--ray local`` plays the
episodes on Ray actors on this machine, ``--ray auto`` on a running cluster: same records.

``--trace DIR`` then writes one trace per episode into DIR (:mod:`hierzoo.evaluation.trace`:
decisions, verdicts, executed actions, every line's ρ) and the same episodes as grid2op
``EpisodeData`` (``DIR/grid2op/``), played again here and checked to give the same records;
``eval/report.py X.json --html report.html`` then draws them.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from hierzoo.controllers import ControllerSpec, UnknownControllerError, listing, resolve_controller
from hierzoo.evaluation import report
from hierzoo.evaluation.episodes import RECORD_FIELDS
from hierzoo.evaluation.journal import JournalError, journal_path
from hierzoo.evaluation.outputs import EvaluationError, check_writable, versions, write_results
from hierzoo.evaluation.runner import check_journal, play, run_identity
from hierzoo.evaluation.scenarios import (
    GRID_PREFIX,
    Scenario,
    UnknownScenarioError,
    episode_seed,
    get_scenario,
    grid_layout,
)
from hierzoo.evaluation.trace import TraceMismatchError, trace_reference, trace_tasks
from hierzoo.planners.policy import CheckpointError
from hierzoo.workers import RayError, connect


# ----- command line -----------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not usage + message
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="evaluate.py", description=__doc__.splitlines()[0])
    p.add_argument("--list", action="store_true",
                   help="print every controller (planners, shields) with what it is, and exit")
    p.add_argument("--controller", help="PLANNER or PLANNER+SHIELD, e.g. expert, hier+safer "
                   "(--list shows them all)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scenario", help="nominal, stress, stress_wide, stress_val (validation), unseen, icaps, idf, "
                       "idf_stress or idf_val (validation)")
    where.add_argument("--grid", help="any bundled grid2op grid (scenario grid:NAME)")
    p.add_argument("--planners", type=int,
                   help="zonal planners the controller runs as (default 1)")
    p.add_argument("--episodes", type=int, help="the first N episodes (default: all)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the episode seeds")
    p.add_argument("--checkpoint", help="policy checkpoint (.pt file or training run "
                   "directory) for the learned controllers")
    p.add_argument("--max-steps", type=int, help="episode cap (default: the scenario's 200)")
    p.add_argument("--out", type=Path, help="results JSON (CSV, MD beside)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--resume", action="store_true",
                   help="keep the episodes in the journal beside --out, play the rest")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="play on Ray: 'local' (a cluster here) or 'auto' (a running one)")
    p.add_argument("--task-timeout", type=float, metavar="SECONDS",
                   help="kill and replace a worker silent this long on one episode, and "
                        "play the episode again (default or 0: wait forever)")
    p.add_argument("--trace", type=Path, metavar="DIR",
                   help="write every episode's trace (and grid2op EpisodeData) into DIR")
    return p


def check_zones(grid: str, zones: str) -> None:
    """An ``@areas`` or ``@FILE`` controller's zones on ``grid``, before any worker starts:
    a grid without areas, or a file that does not partition it, is one line."""
    from hierzoo.grid.grids import make_grid_env
    from hierzoo.grid.zones import ZoneError, zone_partition

    env = make_grid_env(grid)
    try:
        zone_partition(env, zones, 1)
    except ZoneError as exc:
        raise EvaluationError(str(exc)) from None
    finally:
        env.close()


def _checked_inputs(args: argparse.Namespace) -> tuple[ControllerSpec, Scenario, int]:
    try:
        scenario = get_scenario(args.scenario or f"{GRID_PREFIX}{args.grid}")
        spec = resolve_controller(args.controller, args.checkpoint, args.planners)
        episode_seed(args.seed, 0)
    except (UnknownScenarioError, UnknownControllerError, CheckpointError) as exc:
        raise EvaluationError(str(exc)) from None
    except ValueError as exc:
        raise EvaluationError(f"--seed: {exc}") from None
    if spec.planners > 1 and spec.planners > (n_sub := grid_layout(scenario.grid)[2]):
        raise EvaluationError(f"--planners {spec.planners}: {scenario.grid} has only {n_sub} "
                              "substations to split into zones")
    if spec.zonal is not None and spec.zonal.zones != "auto":  # areas or a file: fit this grid?
        check_zones(scenario.grid, spec.zonal.zones)
    n = len(scenario.episodes) if args.episodes is None else args.episodes
    if not 1 <= n <= len(scenario.episodes):
        raise EvaluationError(f"--episodes must be between 1 and {len(scenario.episodes)} "
                              f"(scenario {scenario.name}), got {n}")
    if args.workers < 1:
        raise EvaluationError(f"--workers must be >= 1, got {args.workers}")
    if args.task_timeout is not None and not args.task_timeout >= 0:
        raise EvaluationError(f"--task-timeout must be >= 0 seconds (0: no limit), got {args.task_timeout}")
    if args.max_steps is not None and not 1 <= args.max_steps <= scenario.max_steps:
        raise EvaluationError(f"--max-steps must be between 1 and {scenario.max_steps}")
    check_writable(args.out)
    return spec, scenario, n


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.list:
        print(listing(), end="")
        return 0
    missing = [flag for flag, value in (("--controller", args.controller), ("--out", args.out),
                                        ("--scenario or --grid", args.scenario or args.grid))
               if not value]
    if missing:
        parser.error(f"the following arguments are required: {', '.join(missing)}")
    warnings.filterwarnings("ignore")
    try:
        spec, scenario, n = _checked_inputs(args)
    except EvaluationError as exc:
        print(f"evaluate.py: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    steps = args.max_steps or scenario.max_steps
    tasks = [(spec, scenario.name, i, episode_seed(args.seed, i), steps) for i in range(n)]
    run = run_identity({spec.name: spec.describe()}, [scenario.name], args.seed, steps,
                       episodes=n)
    try:
        # refuse another run's journal, and a Ray cluster that is not there, before any bar
        check_journal(journal_path(args.out), run, args.resume)
        if args.ray:
            connect(args.ray, args.workers)
        with tqdm(total=n, desc=f"{spec.name} on {scenario.name}", unit="ep",
                  disable=args.quiet, file=sys.stderr) as bar:
            played = play(tasks, args.workers, journal_path(args.out), run, args.resume,
                          args.ray, bar, args.task_timeout or None)
    except (JournalError, RayError) as exc:
        print(f"evaluate.py: error: {exc}", file=sys.stderr)
        return 2
    records = sorted(played.records, key=lambda r: r["episode"])
    document = {
        "controller": spec.describe(),
        "planners": records[0]["planners"] if records else spec.planners,
        "scenario": {"name": scenario.name, "grid": scenario.grid,
                     "description": scenario.description,
                     "max_steps": args.max_steps or scenario.max_steps, "episodes": n},
        "seeds": {"base": args.seed, "rule": "episode seed = base * 1000 + episode index",
                  "episodes": [r["seed"] for r in records]},
        "versions": versions(),
        "command": ["eval/evaluate.py", *(a for a in (argv if argv is not None else sys.argv[1:])
                                          if a != "--resume")],
        "workers": args.workers, "engine": played.engine, "retries": played.retries,
        "timeouts": played.timeouts,
        "wall_s": round(time.perf_counter() - t0, 2),
        "summary": report.summarize(records),
        "records": [{k: r[k] for k in RECORD_FIELDS} for r in records],
    }
    if args.trace is not None:
        try:
            trace_tasks(tasks, records, args.trace)
        except (TraceMismatchError, OSError) as exc:
            print(f"evaluate.py: error: --trace: {exc}", file=sys.stderr)
            return 2
        document["traces"] = trace_reference(args.trace, args.out)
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
