"""Where a forecast search's power flows go: default moves, checks, searches, per run.

    python eval/evaluate.py --controller hier+safer --checkpoint checkpoints/hier_forecast.pt \
        --scenario stress_wide --workers 2 --out run.json
    python eval/flow_split.py run.json --versus docs/foresight/optimised_stress_wide.json

Reads a run (an ``eval/evaluate.py`` JSON file or its journal) of a planner that runs a
forecast search: ``hier+safer`` with a checkpoint whose search key has ``forecast_search``,
or ``foresight_forecast``. Each of its records splits ``simulations`` into ``flows_<part>``
fields (:func:`hierzoo.evaluation.episodes.flow_fields`,
:attr:`hierzoo.agents.forecast_foresight.ForecastForesight.flows_by_part`):

- ``planner``: the guided planner's own moves (its groundings, optim's program checks);
- ``default``: the default move the look-ahead decides itself (the expert's, in danger);
- ``check``: the look-ahead's plans, checked every step it looks ahead;
- ``fallback``: the plans of a fallback move (optim's, behind the expert's) that were followed;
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

from hierzoo.agents.forecast_foresight import FLOW_PARTS
from hierzoo.atomic import atomic_write
from hierzoo.evaluation.episodes import FLOWS_PREFIX, flow_fields
from hierzoo.evaluation.journal import read_records

PARTS = ("planner", *FLOW_PARTS, "env")


def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Power flows a step of each part over ``rows``, the perfect trigger's and the total."""
    steps = max(sum(r["steps"] for r in rows), 1)
    out = {p: sum(r.get(FLOWS_PREFIX + p, 0) for r in rows) / steps for p in PARTS}
    out["perfect trigger"] = sum(v for p, v in out.items() if p not in ("check", "search_unfollowed"))
    out["total"] = sum(r["simulations"] for r in rows) / steps
    return out


def table(groups: dict[str, list[dict[str, Any]]]) -> str:
    """A Markdown table: one column per group, one row per part (flows a step)."""
    sums = {name: summary(rows) for name, rows in groups.items() if rows}
    head = [f"{name} ({len(groups[name])} episodes, {sum(r['steps'] for r in groups[name])} steps)"
            for name in sums]
    lines = ["| power flows a step | " + " | ".join(head) + " |", "|---" * (len(sums) + 1) + "|"]
    for part in (*PARTS, "perfect trigger", "total"):
        lines.append(f"| {part} | " + " | ".join(f"{s[part]:.2f}" for s in sums.values()) + " |")
    return "\n".join(lines)


def split_records(path: Path) -> list[dict[str, Any]]:
    """The records of the run in ``path`` whose planner split its flows, in episode order
    (its episodes that played no step too): one controller on one scenario, else a
    ValueError naming the problem."""
    records = read_records(path).values()
    runs = sorted({(r["controller"], r["scenario"]) for r in records if flow_fields(r)})
    if not runs:
        raise ValueError(f"{path} holds no record that splits its flows: give a run of a "
                         "controller that runs a forecast search (eval/evaluate.py writes it)")
    if len(runs) > 1:
        raise ValueError(f"{path} holds several runs that split their flows: {runs}")
    return sorted((r for r in records if (r["controller"], r["scenario"]) == runs[0]),
                  key=lambda r: r["episode"])


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not usage + message
        self.exit(2, f"{self.prog}: error: {message}\n")


def main(argv: list[str] | None = None) -> int:
    p = _Parser(prog="flow_split.py", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a run's JSON or journal with flows_<part> fields")
    p.add_argument("--versus", type=Path, help="a run of the same scenario: split saved episodes out")
    p.add_argument("--out", type=Path, help="JSON of the summaries")
    args = p.parse_args(argv)
    try:
        rows = split_records(args.run)
        scenario = rows[0]["scenario"]
        versus = None if args.versus is None else {
            r["episode"]: r for r in read_records(args.versus).values() if r["scenario"] == scenario}
    except (ValueError, OSError) as exc:
        print(f"flow_split.py: error: {exc}", file=sys.stderr)
        return 2
    groups = {"all": rows}
    if versus is not None:
        saved = {r["episode"] for r in rows if r["survived"] and r["episode"] in versus
                 and not versus[r["episode"]]["survived"]}
        groups |= {"saved": [r for r in rows if r["episode"] in saved],
                   "the others": [r for r in rows if r["episode"] not in saved]}
    print(f"{rows[0]['controller']} on {scenario}: "
          f"{sum(r['survived'] for r in rows)}/{len(rows)} survived")
    print(table(groups))
    if args.out is not None:
        doc = {"command": ["eval/flow_split.py", *(argv if argv is not None else sys.argv[1:])],
               "summaries": {k: summary(v) for k, v in groups.items() if v},
               "episodes": {k: [r["episode"] for r in v] for k, v in groups.items()}}
        atomic_write(args.out, lambda fh: json.dump(doc, fh, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
