"""Results into numbers readers trust: summaries with 95% intervals, tables, plots.

``python eval/report.py results/*.json --out report/`` (:func:`build_report`) writes ``report.md`` (one summary row per scenario and controller) and, per scenario,
``survival_<scenario>.png`` (fraction of episodes alive vs step) and
``max_rho_<scenario>.png`` (distribution of episode max ρ, initial ρ marked).

Means carry a two-sided 95% Student-t interval (half-width t₀.₉₇₅,ₙ₋₁ · s / √n);
survival rates a 95% Wilson score interval, which stays inside [0, 1] for small n.
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from scipy import stats

from hierzoo.atomic import atomic_write_text

METRICS = ("steps", "reward", "initial_rho", "max_rho", "mean_margin", "min_margin", "vetoes",
           "replaced", "illegal", "simulations", "wall_s", "merge_skipped")


def mean_ci(values: Sequence[float]) -> dict[str, float | None]:
    """Mean, 95% t-interval half-width, std, min and max (None where undefined)."""
    xs = [float(v) for v in values if v is not None]
    if not xs:
        return {"mean": None, "ci95": None, "std": None, "min": None, "max": None}
    n = len(xs)
    mean = sum(xs) / n
    std = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1)) if n > 1 else None
    ci = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n) if std is not None else None
    return {"mean": mean, "ci95": ci, "std": std, "min": min(xs), "max": max(xs)}


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def paired_survival(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]]
                    ) -> dict[str, Any]:
    """Survival of ``a`` against ``b`` on the same episodes (matched by index): episodes
    only ``a`` survives (``gained``), only ``b`` (``lost``), and the mean per-episode
    difference with its 95% normal half-width (points of survival rate)."""
    p = paired_metric(a, b, lambda r: int(bool(r["survived"])))
    return {"n": p["n"], "gained": p["higher"], "lost": p["lower"], "diff": p["diff"],
            "ci95": p["ci95"]}


def paired_metric(a: Sequence[dict[str, Any]], b: Sequence[dict[str, Any]],
                  value: Callable[[dict[str, Any]], float | None]) -> dict[str, Any]:
    """``value`` of ``a`` minus that of ``b`` on the same episodes (matched by index, those
    where both have one): how many are higher and lower, and the mean difference with its
    95% normal half-width."""
    by_b = {r["episode"]: value(r) for r in b}
    diffs = [va - by_b[r["episode"]] for r in a
             if (va := value(r)) is not None and by_b.get(r["episode"]) is not None]
    n = len(diffs)
    mean = sum(diffs) / n if n else 0.0
    var = sum((d - mean) ** 2 for d in diffs) / (n - 1) if n > 1 else 0.0
    return {"n": n, "higher": sum(d > 0 for d in diffs), "lower": sum(d < 0 for d in diffs),
            "diff": mean, "ci95": 1.959964 * math.sqrt(var / n) if n else 0.0}


def excludes_zero(paired: dict[str, Any]) -> bool:
    """Whether a paired difference's 95% interval leaves out zero."""
    return abs(paired["diff"]) > paired["ci95"]


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Survival and per-metric statistics of one controller on one scenario."""
    n = len(records)
    survived = sum(bool(r["survived"]) for r in records)
    modes: dict[str, int] = {}
    for r in records:
        modes[r["failure_mode"]] = modes.get(r["failure_mode"], 0) + 1
    steps = sum(r["steps"] for r in records)
    out: dict[str, Any] = {
        "n": n, "survived": survived, "survival_rate": survived / n if n else 0.0,
        "survival_ci95": list(wilson(survived, n)), "failure_modes": modes,
        "simulations_per_step": sum(r["simulations"] for r in records) / steps if steps else 0.0,
        "wall_ms_per_step": 1e3 * sum(r["wall_s"] for r in records) / steps if steps else 0.0,
    }
    out.update({m: mean_ci([r.get(m) for r in records]) for m in METRICS})
    return out


def inside_ci(stat: dict[str, float | None], value: float, tol: float = 1e-9) -> bool | None:
    """Whether ``value`` lies within the 95% interval of ``stat`` widened by ``tol``
    (None when ``stat`` has no mean)."""
    if stat["mean"] is None:
        return None
    return abs(stat["mean"] - value) <= (stat["ci95"] or 0.0) + tol


def write_csv(fh: IO[str], records: Sequence[dict[str, Any]]) -> None:
    # every record's fields, in order of first appearance (optional ones may be absent)
    writer = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in records for k in r)))
    writer.writeheader()
    writer.writerows(records)


def mean_ci_text(stat: dict[str, float | None], digits: int) -> str:
    """'mean ± half-width' of a :func:`mean_ci` result ('–' when there is no value)."""
    if stat["mean"] is None:
        return "–"
    ci = f" ± {stat['ci95']:.{digits}f}" if stat["ci95"] is not None else ""
    return f"{stat['mean']:.{digits}f}{ci}"


SUMMARY_HEADER = ("| scenario | controller | n | survival (95% CI) | steps | reward | initial ρ "
                  "| max ρ | min margin | vetoes | replaced | sims/step | wall s/ep | failures |\n"
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")


def summary_row(scenario: str, controller: str, s: dict[str, Any]) -> str:
    lo, hi = s["survival_ci95"]
    fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failure_modes"].items()))
    stats = [mean_ci_text(s[key], digits) for key, digits in (
        ("steps", 1), ("reward", 1), ("initial_rho", 3), ("max_rho", 3), ("min_margin", 3),
        ("vetoes", 1), ("replaced", 1))]
    cells = [scenario, controller, str(s["n"]),
             f"{s['survival_rate']:.0%} ({s['survived']}/{s['n']}; {lo:.0%}–{hi:.0%})",
             *stats, f"{s['simulations_per_step']:.2f}", mean_ci_text(s["wall_s"], 2), fails]
    return "| " + " | ".join(cells) + " |\n"


def results_markdown(document: dict[str, Any]) -> str:
    """The Markdown beside one results JSON: its summary row, then every episode."""
    ctrl, scen = document["controller"], document["scenario"]
    text = (f"# {ctrl['name']} on {scen['name']} ({scen['grid']})\n\n"
            f"{scen['description']}; {scen['episodes']} episodes of at most {scen['max_steps']} "
            f"steps, base seed {document['seeds']['base']}; grid2op "
            f"{document['versions']['grid2op']}, hierzoo {document['versions']['hierzoo']}.\n\n")
    text += SUMMARY_HEADER + summary_row(scen["name"], ctrl["name"], document["summary"])
    cols = ("episode", "chronic", "start", "outage_line", "seed", "steps", "failure_mode",
            "reward", "initial_rho", "max_rho", "min_margin", "vetoes", "replaced",
            "simulations", "wall_s")
    text += "\n| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n"
    for r in document["records"]:
        text += "| " + " | ".join("–" if r[c] is None else str(r[c]) for c in cols) + " |\n"
    return text


# ----- plots ------------------------------------------------------------------------------------
def survival_curve(records: Sequence[dict[str, Any]], max_steps: int) -> list[float]:
    """Fraction of episodes still alive after each step 0..max_steps."""
    n = len(records)
    return [sum(bool(r["survived"]) or r["steps"] > t for r in records) / n
            for t in range(max_steps + 1)]


#: Curves per survival panel: more and the colours and dashes stop telling them apart.
PANEL_SIZE = 6


def default_panels(names: Sequence[str]) -> dict[str, list[str]]:
    """Controllers in sorted order, :data:`PANEL_SIZE` a panel (a caller with questions to
    ask, as ``eval/paper.py`` with its tables, gives its own panels)."""
    names = sorted(names)
    chunks = [names[i:i + PANEL_SIZE] for i in range(0, len(names), PANEL_SIZE)]
    return {f"controllers {i + 1}/{len(chunks)}" if len(chunks) > 1 else "controllers": c
            for i, c in enumerate(chunks)}


def _figure(plt: Any, panels: dict[str, list[str]], width: float) -> tuple[Any, list[Any]]:
    fig, axes = plt.subplots(len(panels), 1, figsize=(width, 2.9 * len(panels) + 0.4),
                             squeeze=False)
    return fig, [row[0] for row in axes]


def plot_scenario(scenario: str, groups: dict[str, list[dict[str, Any]]], max_steps: int,
                  out: Path, panels: dict[str, list[str]] | None = None) -> list[Path]:
    """Survival curves and the max-ρ distribution on one scenario, one panel per question
    (``panels``: title -> controllers; by default :func:`default_panels`). Within a panel
    every curve has its own colour and dash, and the legend sits outside the data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = {title: [c for c in ctrls if c in groups]
              for title, ctrls in (panels or default_panels(list(groups))).items()}
    panels = {textwrap.fill(title, 75): ctrls for title, ctrls in panels.items() if ctrls}
    styles = ("-", "--", "-.", ":")
    fig, axes = _figure(plt, panels, 10.5)
    for ax, (title, names) in zip(axes, panels.items(), strict=True):
        for i, name in enumerate(names):
            ax.step(range(max_steps + 1), survival_curve(groups[name], max_steps), where="post",
                    color=f"C{i % 10}", ls=styles[i % len(styles)], lw=2.0,
                    label=f"{name} (n={len(groups[name])})")
        ax.set(ylabel="alive", ylim=(-0.03, 1.03), xlim=(0, max_steps), title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[-1].set_xlabel("step")
    fig.suptitle(f"survival on {scenario}: fraction of episodes alive after each step")
    survival = out / f"survival_{scenario}.png"
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    fig.savefig(survival, dpi=110)
    plt.close(fig)

    fig, axes = _figure(plt, panels, 10.5)
    for ax, (title, names) in zip(axes, panels.items(), strict=True):
        data = [[r["max_rho"] for r in groups[n] if r["max_rho"] is not None] for n in names]
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, fontsize=8)
        for i, (name, values) in enumerate(zip(names, data, strict=True), start=1):
            ax.plot([i] * len(values), values, "o", alpha=0.5, ms=4, color="C0")
            init = [r["initial_rho"] for r in groups[name] if r["initial_rho"] is not None]
            ax.plot([i + 0.25] * len(init), init, "x", alpha=0.5, ms=4, color="C3")
        ax.axhline(1.0, ls="--", color="grey", lw=1)
        ax.set(ylabel="max ρ (o), initial ρ (x)", title=title)
    fig.suptitle(f"max ρ on {scenario}: each episode's maximum (o) and its first step's (x)")
    max_rho = out / f"max_rho_{scenario}.png"
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    fig.savefig(max_rho, dpi=110)
    plt.close(fig)
    return [survival, max_rho]


#: Learning-curve panels: (progress.csv column, y label); a run that lacks one skips it.
CURVES = (("charts/episodic_return", "episode return"), ("charts/survival", "survival (rollouts)"),
          ("charts/val_survival", "survival (validation set)"), ("charts/vetoes", "vetoes / episode"))
#: The same for train/imitate.py's progress.csv: one point per round (0: the teacher plays).
IMITATION_CURVES = (("survival", "survival of the round's episodes"),
                    ("danger_accuracy", "student = teacher, in danger"),
                    ("accuracy", "student = teacher, all states"),
                    ("acted_frac", "share of steps that act"))
#: kind -> (x column, x label, panels, figure name, title)
CURVE_KINDS = {
    "ppo": ("global_step", "environment steps", CURVES, "learning_curves.png",
            "learning curves (progress.csv of each PPO run)"),
    "imitation": ("states", "labelled states (round 0: the teacher's episodes, then DAgger)",
                  IMITATION_CURVES, "imitation_curves.png",
                  "imitation rounds (progress.csv of each train/imitate.py run)"),
}


def plot_learning_curves(runs: dict[str, Path], out: Path) -> list[Path]:
    """One figure per kind of run among ``runs`` (label -> progress.csv): PPO runs' return,
    survival (rollouts and the validation set) and vetoes against environment steps
    (``learning_curves.png``); imitation runs' survival, agreement with the teacher and
    acting share per round against labelled states (``imitation_curves.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables: dict[str, dict[str, list[dict[str, str]]]] = {}
    for label, path in runs.items():
        with Path(path).open() as fh:
            rows = list(csv.DictReader(fh))
        if not rows:
            raise ValueError(f"{path} has no rows: its run logged no update yet")
        kind = next((k for k, spec in CURVE_KINDS.items() if spec[0] in rows[0]), None)
        if kind is None:
            raise ValueError(f"{path} is no progress.csv of train/ppo.py or train/imitate.py")
        tables.setdefault(kind, {})[label] = rows
    pngs = []
    for kind, by_label in tables.items():
        x, xlabel, panels, name, title = CURVE_KINDS[kind]
        fig, axes = plt.subplots(len(panels), 1, figsize=(10.5, 2.6 * len(panels) + 0.4),
                                 sharex=True, squeeze=False)
        for ax, (column, ylabel) in zip((row[0] for row in axes), panels, strict=True):
            for i, (label, rows) in enumerate(by_label.items()):
                points = [(int(r[x]), float(r[column])) for r in rows
                          if r.get(column) not in (None, "")]
                if points:
                    ax.plot(*zip(*points, strict=True), color=f"C{i % 10}",
                            ls=("-", "--", "-.", ":")[i % 4], lw=1.6, label=label,
                            marker="o" if kind == "imitation" or column == "charts/val_survival"
                            else None, ms=3)
            ax.set(ylabel=ylabel)
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        axes[-1][0].set_xlabel(xlabel)
        fig.suptitle(title)
        png = out / name
        fig.tight_layout(rect=(0, 0, 1, 0.985))
        fig.savefig(png, dpi=110)
        plt.close(fig)
        pngs.append(png)
    return pngs


Run = tuple[str, str, list[dict[str, Any]], dict[str, Any], Path]
"""One controller's records on one scenario: (scenario, controller, records, document, file)."""


def read_results(paths: Sequence[Path]) -> list[Run]:
    """Every run in the results files of ``eval/evaluate.py`` (one controller on one
    scenario) and ``eval/paper.py`` (its paper.json); any other file is a one-line
    ``ValueError`` naming it."""
    runs: list[Run] = []
    for p in map(Path, paths):
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a results JSON of eval/evaluate.py ({exc})") from None
        records = doc.get("records") if isinstance(doc, dict) else None
        if (isinstance(records, list) and isinstance(doc.get("scenario"), dict)
                and isinstance(doc.get("controller"), dict) and "name" in doc["scenario"]
                and "name" in doc["controller"]):
            found = [(doc["scenario"]["name"], doc["controller"]["name"], records, doc, p)]
        elif isinstance(records, dict) and all(isinstance(c, dict) for c in records.values()):
            found = [(scen, ctrl, recs, doc, p)  # paper.json: scenario -> controller -> records
                     for scen, ctrls in records.items() for ctrl, recs in ctrls.items()]
        else:
            found = []
        if not found or not all(_are_records(r[2]) for r in found):
            raise ValueError(f"{p}: not a results JSON of eval/evaluate.py or eval/paper.py "
                             "(no scenario, controller and records of episodes): give the "
                             "--out file of one of them")
        runs += found
    return runs


def _are_records(records: Any) -> bool:
    """A list of episode records (each with its episode, survival and steps)?"""
    return isinstance(records, list) and all(
        isinstance(r, dict) and {"episode", "survived", "steps"} <= set(r) for r in records)


def build_report(paths: Sequence[Path], out: Path) -> Path:
    """Read result files, write ``report.md`` and the plots into ``out``; returns the MD."""
    runs = read_results(paths)
    out.mkdir(parents=True, exist_ok=True)
    by_scenario: dict[str, dict[str, list[dict[str, Any]]]] = {}
    max_steps: dict[str, int] = {}
    for scen, ctrl, records, doc, _ in runs:
        by_scenario.setdefault(scen, {}).setdefault(ctrl, []).extend(records)
        declared = doc["scenario"].get("max_steps") if isinstance(doc.get("scenario"), dict) else None
        longest = max((r.get("steps", 0) for r in records), default=0)
        max_steps[scen] = max(max_steps.get(scen, 0), declared or longest)
    text = "# Evaluation report\n\n" + SUMMARY_HEADER
    for scen in sorted(by_scenario):
        for ctrl in sorted(by_scenario[scen]):
            text += summary_row(scen, ctrl, summarize(by_scenario[scen][ctrl]))
    text += "\n"
    for scen in sorted(by_scenario):
        for png in plot_scenario(scen, by_scenario[scen], max_steps[scen], out):
            text += f"![{png.stem}]({png.name})\n"
    md = out / "report.md"
    atomic_write_text(md, text)
    return md


#: A paper's max ρ is printed with two decimals: agreement within half a unit of its last digit.
PRINTED_RHO_TOL = 0.005


def agrees(summary: dict[str, Any], metric: str, paper: float) -> bool | None:
    """Whether the paper's value lies in our 95% interval (None: nothing measured)."""
    return inside_ci(summary[metric], paper, PRINTED_RHO_TOL if metric == "max_rho" else 1e-9)
