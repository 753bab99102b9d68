"""Do two runs agree? Record for record, or table row for table row, wall times aside.

    python eval/compare_runs.py OLD NEW

OLD and NEW are two runs' records: journals (``paper.journal.jsonl``), ``paper.json`` or
``eval/evaluate.py`` JSON files, in any pairing. The episodes both hold, by (controller,
scenario, episode), must give the same record in every field but the wall-clock ones
(``wall_s``, ``retries``, ``timeouts``). Given two Markdown files (``docs/RESULTS.md`` of two
runs), every table row of OLD must appear in NEW with the same cells, columns of times aside.
This is how a change that must not change results is checked against a run made before it.
Exit 0 when they agree on at least one episode or row, 1 when they differ, 2 on bad input.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

from hierzoo.controllers import canonical_name
from hierzoo.evaluation import journal as jr

#: Fields two plays of one seeded episode may differ in.
CLOCK_FIELDS = ("wall_s", "retries", "timeouts")
#: Table columns that hold times (wall ms a step, seconds), not results.
TIME_COLUMN = re.compile(r"\bms\b|wall|\bs\b|time", re.IGNORECASE)
#: Differences printed (the count says how many there are).
SHOWN = 20


def records(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    """The records of a journal, paper.json or evaluate.py JSON, by episode key, clock
    fields out, controllers by their canonical names (``hier+shield`` of an older run is
    ``hier+simulate``)."""
    out = {}
    for (controller, *rest), r in jr.read_records(path).items():
        name = canonical_name(controller)
        out[(name, *rest)] = {k: (name if k == "controller" else v) for k, v in r.items()
                              if k not in CLOCK_FIELDS}
    return out


def table_rows(path: Path) -> dict[tuple[str, ...], list[tuple[str, ...]]]:
    """Every Markdown table row, keyed by the heading above its table (several tables share
    a header), its header and its first two cells, time columns out."""
    out: dict[tuple[str, ...], list[tuple[str, ...]]] = {}
    header: list[str] | None = None
    heading = ""
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
        if not line.startswith("|"):
            header = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
        elif not set("".join(cells)) <= set("-: "):
            keep = [i for i, h in enumerate(header) if not TIME_COLUMN.search(h)]
            key = (heading, *header, *cells[:2])
            out.setdefault(key, []).append(tuple(cells[i] for i in keep if i < len(cells)))
    return out


def compare(old: Path, new: Path) -> tuple[int, list[str], int]:
    """How many episodes (or rows) both hold, what differs among them, and (tables only)
    how many rows of ``old`` ``new`` lacks (each is a difference too)."""
    if old.suffix == new.suffix == ".md":
        a, b = table_rows(old), table_rows(new)
        both = [k for k in a if k in b]
        missing = sum(len(v) for k, v in a.items() if k not in b)
        return (sum(len(a[k]) for k in both),
                [f"row {k[-2]} | {k[-1]}: {a[k]} in {old}, {b[k]} in {new}"
                 for k in both if b[k] != a[k]], missing)
    a, b = records(old), records(new)
    common = sorted(set(a) & set(b))
    return len(common), [f"{k}: " + ", ".join(f"{f} {a[k].get(f)!r} -> {b[k].get(f)!r}"
                                              for f in sorted({*a[k], *b[k]})
                                              if a[k].get(f) != b[k].get(f))
                         for k in common if a[k] != b[k]], 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path, help="the earlier run's records (or RESULTS.md)")
    p.add_argument("new", type=Path, help="the later run's records (or RESULTS.md)")
    args = p.parse_args(argv)
    try:
        n, diffs, missing = compare(args.old, args.new)
    except (OSError, ValueError, KeyError) as exc:
        print(f"compare_runs.py: error: {exc}", file=sys.stderr)
        return 2
    what = "table rows in both" if args.old.suffix == ".md" else "episodes in both runs"
    print(f"{n} {what}; {len(diffs)} differ"
          + (f"; {missing} rows of {args.old} are not in {args.new} (a run of fewer tables?)"
             if missing else ""))
    for line in diffs[:SHOWN]:
        print("  " + line)
    if len(diffs) > SHOWN:
        print(f"  ... and {len(diffs) - SHOWN} more")
    return 0 if n and not diffs and not missing else 1


if __name__ == "__main__":
    sys.exit(main())
