"""Where a forecast search's power flows go: default moves, checks, searches, per run.

    python eval/flow_split.py --checkpoint checkpoints/hier_forecast.pt --scenario stress_wide \
        --workers 2 --versus docs/foresight/optimised_stress_wide.json --out split.json

Plays ``--controller`` (``hier+safer`` with a checkpoint whose search key has
``forecast_search``, or ``foresight_forecast``) on the scenario's episodes, seeded as
``eval/evaluate.py`` seeds them (same records), and splits each episode's power flows
(:attr:`hierzoo.agents.forecast_foresight.ForecastForesight.flows_by_part`):

- ``planner``: the guided planner's own moves (its groundings, optim's program checks);
- ``default``: the default move the look-ahead decides itself (the expert's, in danger);
- ``check``: the look-ahead's plans, checked every step it looks ahead;
- ``search_followed`` / ``search_unfollowed``: searches whose sequence was followed or not;
- ``env``: what the env computes around the planner (the shield, groundings it pays).

A trigger that knew when to search, and searched only there, would pay every part but
``check`` and ``search_unfollowed``: the ``perfect trigger`` line. ``--versus RUN`` (any
run file of the same scenario) adds the same lines over the episodes this run survives and
RUN does not (``saved``) and the others. Bad inputs are one line and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from hierzoo.agents.controllers import resolve_controller
from hierzoo.atomic import atomic_write
from hierzoo.evaluation.flows import init_worker, look_ahead_of, play_split, summary, table
from hierzoo.evaluation.journal import read_records
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.workers import WorkerPool


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not usage + message
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv: list[str] | None = None) -> int:
    p = _Parser(prog="flow_split.py", description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="hier+safer", help="hier+safer or foresight_forecast")
    p.add_argument("--checkpoint", help="the checkpoint of hier+safer (its search key)")
    p.add_argument("--scenario", default="stress_wide", help="an evaluation scenario")
    p.add_argument("--episodes", type=int, help="the first N episodes (default: all)")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--versus", type=Path, help="a run of the same scenario: split saved episodes out")
    p.add_argument("--out", type=Path, help="JSON of the per-episode parts and the summaries")
    args = p.parse_args(argv)
    try:  # checked here, before any worker starts: no env is built for it
        scen = get_scenario(args.scenario)
        look_ahead_of(resolve_controller(args.controller, args.checkpoint).make_planner())
        versus = None if args.versus is None else {
            r["episode"]: r for r in read_records(args.versus).values() if r["scenario"] == scen.name}
    except (ValueError, OSError) as exc:
        print(f"flow_split.py: error: {exc}", file=sys.stderr)
        return 2
    indices = list(range(len(scen.episodes)))[: args.episodes]
    rows: list[dict[str, Any]] = [{}] * len(indices)
    with WorkerPool(play_split, workers=args.workers, initializer=init_worker,
                    initargs=(args.controller, args.checkpoint, args.scenario)) as pool:
        for i, row in tqdm(pool.imap(indices), total=len(indices), desc="episodes"):
            rows[i] = row
    groups = {"all": rows}
    if versus is not None:
        saved = {r["episode"] for r in rows if r["survived"] and r["episode"] in versus
                 and not versus[r["episode"]]["survived"]}
        groups |= {"saved": [r for r in rows if r["episode"] in saved],
                   "the others": [r for r in rows if r["episode"] not in saved]}
    print(f"{args.controller} on {scen.name}: {sum(r['survived'] for r in rows)}/{len(rows)} survived")
    print(table(groups))
    if args.out is not None:
        doc = {"command": sys.argv, "summaries": {k: summary(v) for k, v in groups.items() if v},
               "records": rows}
        atomic_write(args.out, lambda fh: json.dump(doc, fh, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
