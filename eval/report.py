"""Markdown tables and PNG plots from evaluation results (:mod:`hierzoo.evaluation.report`).

    python eval/report.py results/*.json --out report/
    python eval/report.py --curves runs/hier runs/flat --out report/   # learning curves (PPO or imitation runs)
    python eval/report.py results/*.json --html report.html   # one self-contained page, traces drawn
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hierzoo.evaluation.html_report import build_html
from hierzoo.evaluation.report import build_report, plot_learning_curves
from hierzoo.evaluation.trace import TraceError


def _problem(args: argparse.Namespace) -> str:
    """What is wrong with the paths given ("" when nothing is), before anything is read."""
    if args.html is not None and args.html.is_dir():
        return f"--html {args.html} is a directory: give a file name like report.html"
    missing = [str(d) for d in args.traces if not d.is_dir()]
    if missing:
        return (f"--traces {' '.join(missing)}: no such directory (eval/evaluate.py --trace DIR "
                "writes one)")
    missing = [str(r) for r in args.curves if not (r / "progress.csv" if r.is_dir() else r).is_file()]
    if missing:
        return (f"--curves {' '.join(missing)}: neither a run directory with a progress.csv "
                "nor a progress.csv (train/ppo.py and train/imitate.py write them)")
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="report.py", description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="*", type=Path, help="results JSON files of evaluate.py")
    p.add_argument("--out", type=Path, default=Path("report"), help="output directory")
    p.add_argument("--curves", nargs="+", type=Path, metavar="RUN", default=[],
                   help="training run directories (or their progress.csv): draw "
                   "learning_curves.png (train/ppo.py runs) and imitation_curves.png "
                   "(train/imitate.py runs)")
    p.add_argument("--html", type=Path, metavar="FILE",
                   help="write one self-contained HTML page (summary, plots, traced episodes)")
    p.add_argument("--traces", nargs="+", type=Path, metavar="DIR", default=[],
                   help="more trace directories for --html (those the results name are read)")
    args = p.parse_args(argv)
    if not args.results and not args.curves:
        p.error("give results JSON files, or --curves RUN_DIR ...")
    problem = _problem(args)
    if problem:
        print(f"report.py: error: {problem}", file=sys.stderr)
        return 2
    try:
        if args.curves:
            args.out.mkdir(parents=True, exist_ok=True)
            runs = {(r.name if r.is_dir() else r.stem.removesuffix(".progress")):
                    r / "progress.csv" if r.is_dir() else r for r in args.curves}
            for png in plot_learning_curves(runs, args.out):
                print(f"wrote {png}", file=sys.stderr)
        if not args.results:
            return 0
        if args.html:
            page = build_html(args.results, args.html, args.traces)
            print(f"wrote {page}", file=sys.stderr)
            return 0
        md = build_report(args.results, args.out)
    except TraceError as exc:
        print(f"report.py: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a file that is not a results file names itself
        print(f"report.py: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, KeyError) as exc:
        print(f"report.py: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {md}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
