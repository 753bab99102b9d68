"""Labels for a student of concrete moves: the replanning foresight teacher's rollouts (issue 23).

    python train/label_moves.py --out runs/moves --workers 2
    python train/label_moves.py --out runs/moves --workers 2      # again: resumes

The foresight teacher, replanning every step (one concrete move at a time; it saves all 14
stress_wide episodes that only the sequence teacher saves, docs/FORESIGHT.md), plays the
training pool's locked outages (never an evaluation case) with the real future as its
privilege. Each episode is written as it ends to ``OUT/episodes/NNNN.npz`` (plain arrays,
read with ``allow_pickle=False``; :mod:`hierzoo.agents.foresight_moves` says what they
hold), so a killed run loses at most the episodes being played and a second run with the
same ``--out`` plays only the missing ones. ``OUT/summary.json`` counts what was labelled.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hierzoo.atomic import atomic_write, atomic_write_text  # noqa: E402
from hierzoo.training import cli  # noqa: E402
from hierzoo.training.move_data import label_episode  # noqa: E402
from hierzoo.training.rank_data import pool_episodes  # noqa: E402
from hierzoo.workers import WorkerPool  # noqa: E402


@dataclass
class Args:
    out: str = "runs/moves"
    """run directory: args.json, episodes/NNNN.npz, summary.json"""
    shifts: str = "-12,12"
    """steps by which each training-pool outage's start is moved (one episode per shift)"""
    episodes: int = 0
    """label only the first N episodes (0: all of them)"""
    workers: int = 2
    """worker processes that play the teacher"""
    seed: int = 0
    """seed of the episodes"""
    record_above: float = 0.9
    """states at or above this max rho are kept even where the teacher does not search"""
    horizon: int = 12
    """the teacher's look-ahead, in steps"""
    max_rollouts: int = 32
    """the teacher's rollouts per search"""
    label_above: float = 0.95
    """at every state above this max rho where the teacher does not search, roll out its
    first moves too (the states a deployed student meets in danger; 0: searched states only)"""
    branches: bool = True
    """keep also the search's branch points (states some steps into a dying sequence, the
    moves rolled out there and their futures): several times the labelled states"""


def episode_path(out: Path, index: int) -> Path:
    return out / "episodes" / f"{index:04d}.npz"


def main(argv: list[str] | None = None) -> int:
    args, _ = cli.parse_args(Args, argv, __doc__.splitlines()[0])
    out = Path(args.out)
    saved = out / "args.json"
    try:
        theirs = json.loads(saved.read_text()) if saved.is_file() else None
    except (OSError, ValueError):
        print(f"label_moves.py: error: {saved} is unreadable: give another --out, or delete it "
              "to start that run again", file=sys.stderr)
        return 2
    if theirs is not None and (not isinstance(theirs, dict)
                               or theirs | {"workers": args.workers} != asdict(args)):
        print(f"label_moves.py: error: {out} holds a run with other arguments ({saved}): "
              "give another --out, or the same arguments to resume it", file=sys.stderr)
        return 2
    try:
        (out / "episodes").mkdir(parents=True, exist_ok=True)
        atomic_write_text(saved, json.dumps(asdict(args), indent=1) + "\n")
    except OSError as exc:
        print(f"label_moves.py: error: cannot write --out {out}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    shifts = tuple(int(s) for s in args.shifts.split(","))
    n = len(pool_episodes(shifts).episodes)
    n = min(n, args.episodes) if args.episodes else n
    options = {"record_above": args.record_above, "horizon": args.horizon,
               "max_rollouts": args.max_rollouts, "branches": args.branches,
               "label_above": args.label_above or None}
    todo = [i for i in range(n) if not episode_path(out, i).is_file()]
    tasks = [(shifts, i, args.seed * 1000 + i, options) for i in todo]
    t0, errors = time.perf_counter(), []
    # 1. play the missing episodes, each written as it ends
    with WorkerPool(label_episode, args.workers) as pool:
        for k, result in tqdm(pool.imap(tasks), total=len(tasks), desc="teacher episodes",
                              initial=n - len(todo)):
            index, record = todo[k], result["record"]
            if record["failure_mode"] == "error":
                errors.append(f"episode {index}: {record['error']}")
                continue
            fields = {k: np.asarray(v) for k, v in result["labels"].items()}
            fields |= {f"record_{k}": np.asarray(record[k])
                       for k in ("steps", "survived", "simulations", "case_id")}
            atomic_write(episode_path(out, index), lambda fh, f=fields: np.savez_compressed(fh, **f),
                         binary=True)
    # 2. count what the run holds
    files = sorted((out / "episodes").glob("*.npz"))
    counts = {"states": 0, "searched": 0, "candidates": 0, "surviving_candidates": 0,
              "survived": 0, "steps": 0, "simulations": 0}
    for path in files:
        with np.load(path, allow_pickle=False) as d:
            counts["states"] += len(d["step"])
            counts["searched"] += int(d["searched"].sum())
            counts["candidates"] += len(d["cand_state"])
            counts["surviving_candidates"] += int(d["cand_survived"].sum())
            counts["survived"] += int(d["record_survived"])
            counts["steps"] += int(d["record_steps"])
            counts["simulations"] += int(d["record_simulations"])
    summary = {"args": asdict(args), "episodes": len(files), "of": n, **counts,
               "wall_s_this_run": round(time.perf_counter() - t0, 1), "errors": errors}
    atomic_write(out / "summary.json", lambda fh: json.dump(summary, fh, indent=1))
    print(f"labels: {len(files)} of {n} episodes, {counts['states']} states "
          f"({counts['searched']} searched), {counts['candidates']} rolled-out moves; "
          f"{out / 'summary.json'}")
    for line in errors:
        print(f"label_moves.py: {line}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
