"""Survival against cost: where each controller sits on one scenario, as a picture.

    python eval/cost_survival.py --scenario stress_wide --out docs/figures/cost_survival.png \
        runs/paper/paper.journal.jsonl docs/foresight/lookahead_stress_wide.json=hier+safer+lookahead

Each RUN is a journal, ``paper.json`` or ``eval/evaluate.py`` JSON (``hierzoo.evaluation.journal.read_records``
reads them all). Every controller that played ``--scenario`` in it is a point: power flows
a step (log scale) against episodes survived, with a 95% Wilson interval. ``RUN=LABEL``
names the points of a run that holds one controller (a checkpoint variant played as
``hier+safer``, say). Dashed lines mark the bars given by ``--max-flows`` and
``--min-survival``. A controller named in two runs keeps the later run's point.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hierzoo.atomic import atomic_write
from hierzoo.evaluation.journal import read_records
from hierzoo.evaluation.report import wilson


def points(runs: list[str], scenario: str) -> dict[str, tuple[float, int, int]]:
    """label -> (power flows a step, survived, episodes) over the scenario's records."""
    out: dict[str, tuple[float, int, int]] = {}
    for run in runs:
        path, _, label = run.partition("=")
        by_controller: dict[str, list[dict]] = {}
        for (controller, scen, _), rec in read_records(Path(path)).items():
            if scen == scenario:
                by_controller.setdefault(controller, []).append(rec)
        if label and len(by_controller) != 1:
            raise ValueError(f"{path}: {len(by_controller)} controllers play {scenario}; "
                             "RUN=LABEL names a run of one")
        for controller, recs in by_controller.items():
            steps = sum(r["steps"] for r in recs)
            flows = sum(r["simulations"] for r in recs) / max(steps, 1)
            out[label or controller] = (flows, sum(bool(r["survived"]) for r in recs), len(recs))
    return out


#: Where a point's label may go (offset in points, alignment), tried in this order.
LABEL_PLACES = [(6, 5, "left"), (6, -11, "left"), (-6, 5, "right"), (-6, -11, "right"),
                (6, 15, "left"), (6, -21, "left"), (-6, 15, "right"), (-6, -21, "right"),
                (6, 25, "left"), (6, -31, "left")]


def untangle(fig: Any, labels: list[Any]) -> None:
    """Move each label to the first of :data:`LABEL_PLACES` where it overlaps no label placed
    before it (else leave it at the first): crowded points stay readable."""
    renderer = fig.canvas.get_renderer()
    placed: list[Any] = []
    for ann in labels:
        for dx, dy, ha in LABEL_PLACES:
            ann.set_position((dx, dy))
            ann.set_ha(ha)
            box = ann.get_window_extent(renderer).expanded(1.05, 1.15)
            if not any(box.overlaps(other) for other in placed):
                break
        else:
            ann.set_position(LABEL_PLACES[0][:2])
            ann.set_ha(LABEL_PLACES[0][2])
        placed.append(ann.get_window_extent(renderer))


def plot(found: dict[str, tuple[float, int, int]], scenario: str, out: Path,
         max_flows: float | None, min_survival: int | None,
         highlight: tuple[str, ...] = ()) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 6.5))
    ordered = sorted(found.items(), key=lambda kv: (kv[1][1], kv[1][0]))
    labels = []
    for label, (flows, survived, n) in ordered:
        lo, hi = wilson(survived, n)
        x = max(flows, 0.01)  # do nothing computes none: drawn at the axis' left edge
        color = "tab:red" if label in highlight else "tab:blue"
        ax.errorbar([x], [survived], yerr=[[survived - lo * n], [hi * n - survived]], fmt="o",
                    capsize=3, color=color, alpha=0.8)
        labels.append(ax.annotate(label, (x, survived), textcoords="offset points",
                                  xytext=LABEL_PLACES[0][:2], ha=LABEL_PLACES[0][2],
                                  fontsize=7.5, color=color))
    if max_flows is not None:
        ax.axvline(max_flows, ls="--", color="grey", lw=1)
    if min_survival is not None:
        ax.axhline(min_survival, ls="--", color="grey", lw=1)
    n = max(v[2] for v in found.values())
    ax.set(xscale="log", xlabel="power flows a step (log)", ylabel=f"episodes survived of {n}",
           title=f"{scenario}: survival against cost (95% Wilson intervals)")
    ax.set_xlim(0.005, 6 * max(max(v[0] for v in found.values()), 1.0))  # room for labels
    ax.grid(alpha=0.3)
    fig.tight_layout()
    untangle(fig, labels)  # once the axes' scales, limits and place are final
    atomic_write(out, lambda fh: fig.savefig(fh, format=out.suffix.lstrip(".") or "png",
                                             dpi=130), binary=True)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="RUN", help="records file, or FILE=LABEL")
    p.add_argument("--scenario", default="stress_wide")
    p.add_argument("--out", type=Path, required=True, help="image file (.png or .svg)")
    p.add_argument("--max-flows", type=float, default=None, help="a cost bar to draw")
    p.add_argument("--min-survival", type=int, default=None, help="a survival bar to draw")
    p.add_argument("--only", nargs="+", default=None, metavar="LABEL",
                   help="draw these points only (controller names or RUN=LABEL labels)")
    p.add_argument("--highlight", nargs="+", default=(), metavar="LABEL",
                   help="draw these points in red")
    args = p.parse_args(argv)
    missing = [r.partition("=")[0] for r in args.runs if not Path(r.partition("=")[0]).is_file()]
    if missing:
        p.error(f"no such records file: {', '.join(missing)}")
    try:
        found = points(args.runs, args.scenario)
    except ValueError as exc:
        p.error(str(exc))
    if args.only:
        unknown = sorted(set(args.only) - set(found))
        if unknown:
            p.error(f"--only: no point is named {', '.join(unknown)}; the points: "
                    f"{', '.join(sorted(found))}")
        found = {k: v for k, v in found.items() if k in args.only}
    if not found:
        p.error(f"no run holds a record of scenario {args.scenario!r}")
    plot(found, args.scenario, args.out, args.max_flows, args.min_survival,
         tuple(args.highlight))
    for label, (flows, survived, n) in sorted(found.items(), key=lambda kv: -kv[1][1]):
        print(f"{label}: {survived}/{n}, {flows:.2f} flows a step")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
