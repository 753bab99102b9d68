"""Markdown tables and PNG plots from evaluation results (:mod:`hierzoo.evaluation.report`).

    python eval/report.py results/*.json --out report/
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hierzoo.evaluation.report import build_report


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="report.py", description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="+", type=Path, help="results JSON files of evaluate.py")
    p.add_argument("--out", type=Path, default=Path("report"), help="output directory")
    args = p.parse_args(argv)
    try:
        md = build_report(args.results, args.out)
    except (OSError, ValueError, KeyError) as exc:
        print(f"report.py: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {md}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
