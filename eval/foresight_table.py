"""The foresight teacher's episodes beside the expert's and hier+safer's, from a journal or results.

    python eval/foresight_table.py docs/foresight/stress_wide.journal.jsonl
    python eval/foresight_table.py RUN.json --reference docs/foresight/reference_stress_wide.csv

Prints survival, the cost (power flows and wall time per step and per episode), and one
row per episode that any of the three loses: its failure step for each, and whether the
teacher saves an episode both references lose. Reads JSON only (a journal's lines or a
results file's ``records``).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "foresight" / "reference_stress_wide.csv"


def teacher_records(path: Path) -> dict[int, dict]:
    """Episode → record of a results JSON (``records``) or a journal (one JSON a line)."""
    text = path.read_text()
    if path.suffix == ".json":
        records = json.loads(text)["records"]
    else:
        records = [r for r in map(json.loads, text.splitlines()) if "episode" in r]
    return {int(r["episode"]): r for r in records}


def reference(path: Path) -> dict[int, dict[str, int]]:
    """Episode → {controller: steps survived (200 = the whole episode)}, plus the case id."""
    with path.open() as f:
        return {int(row["episode"]): row for row in csv.DictReader(f)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("teacher", type=Path, help="foresight journal (.jsonl) or results (.json)")
    p.add_argument("--reference", type=Path, default=REFERENCE)
    args = p.parse_args(argv)
    for path in (args.teacher, args.reference):
        if not path.is_file():
            print(f"foresight_table.py: error: no file {path}", file=sys.stderr)
            return 2
    ours, ref = teacher_records(args.teacher), reference(args.reference)
    done = sorted(ours)
    steps = sum(ours[i]["steps"] for i in done)
    flows = sum(ours[i]["simulations"] for i in done)
    wall = sum(ours[i]["wall_s"] for i in done)
    alive = {i for i in done if ours[i]["survived"]}
    print(f"episodes played: {len(done)}; foresight survives {len(alive)}, "
          f"expert {sum(ref[i]['expert_survived'] == 'True' for i in done)}, "
          f"hier+safer {sum(ref[i]['hier_safer_survived'] == 'True' for i in done)} of them\n")
    if steps:
        print(f"cost: {flows / steps:.1f} power flows and {wall / steps:.3f} s a step; "
              f"{flows / len(done):.0f} flows and {wall / len(done):.1f} s an episode "
              f"(max {max(ours[i]['wall_s'] for i in done):.0f} s)\n")
    print("| ep | case | foresight | expert | hier+safer | |\n|---|---|---|---|---|---|")
    for i in done:
        row = ref[i]
        e, h = row["expert_survived"] == "True", row["hier_safer_survived"] == "True"
        f = i in alive
        if f and e and h:
            continue
        note = "saved (both lose)" if f and not (e or h) else "lost" if not f else ""
        print(f"| {i} | {row['case_id']} | {ours[i]['steps']} | {row['expert_steps']} | "
              f"{row['hier_safer_steps']} | {note} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
