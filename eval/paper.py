"""Reproduce the paper's section VI (Tables I-VI) and its missing figures in one command, and the tables beyond it.

    python eval/paper.py [--quick] [--workers 2] --out DIR [--results-md docs/RESULTS.md]

Table VII goes beyond the paper: the stronger shields (``safer``, ``projection``) under the
same locked outages; Tables VIII and IX the shields beyond one step (``lookahead``, ``n1``)
beside ``simulate`` and ``projection`` for do-nothing, the expert and the hierarchical
planner, on ``stress`` and ``icaps``, and Table XI the same on ``stress_wide`` (100 locked
single and double outages; the plain shields only, no baselines), with power flows per step
(wall time per step and each shield paired with ``simulate`` in the reading of
``docs/RESULTS.md``). Table X is the paper's multi-agent future work: 1, 2 and 4
zonal planners (the expert per zone, and the shipped hierarchical planner with its weights
shared over the zones) on the 118-substation ``l2rpn_idf_2023`` with its multi-area
opponent (scenario ``idf``, zero-shot; ``--grid NAME`` plays it on another bundled grid),
with the proposals the merge skipped, power flows and wall time per step. Every (controller,
scenario) run the tables need, plus the baselines
the paper left out
(``donothing``, ``reconnect``, ``expert``) on every scenario, goes into one pool of worker
processes, one episode per task (longest first, so two cores stay busy). Writes
``DIR/paper.json`` (every record and summary, seeds, versions, wall time),
``DIR/tables.md`` and ``DIR/*.png`` (survival curves and max ρ per scenario); with
``--results-md`` also the generated ``docs/RESULTS.md``. ``--quick`` plays one short
episode per run, for the test suite: its numbers mean nothing.

Every finished episode is appended to ``DIR/paper.journal.jsonl``; after a kill the same
command with ``--resume`` plays only what is missing and writes the same tables and JSON
(``wall_s`` aside). Past one machine: ``--ray auto`` plays the episodes on a running Ray
cluster's actors (``--ray local`` starts one here), with the same records.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from hierzoo.atomic import atomic_write
from hierzoo.controllers import (
    REGISTRY,
    ControllerSpec,
    canonical_name,
    resolve_controller,
    split_planners,
)
from hierzoo.evaluation import report
from hierzoo.evaluation.episodes import RECORD_FIELDS, Task
from hierzoo.evaluation.outputs import check_writable, git_version, versions
from hierzoo.evaluation.runner import Played, check_journal, play, run_identity
from hierzoo.evaluation.scenarios import GRID_PREFIX, episode_seed, get_scenario
from hierzoo.evaluation.trace import TraceMismatchError, trace_reference, trace_tasks
from hierzoo.grid.grids import available_grids, make_grid_env
from hierzoo.planners.policy import CheckpointError
from hierzoo.workers import RayError, connect

#: Run on every scenario beside the tables' rows (the paper had none of them but random).
BASELINES = ("donothing", "reconnect", "expert", "random+simulate")
COLUMNS = {"steps": ("Avg. Steps", 1), "max_rho": ("Avg. Max ρ", 2), "reward": ("Avg. Reward", 1),
           "vetoes": ("Avg. Vetoes", 2)}


@dataclass(frozen=True)
class Table:
    """One table of the paper: its rows (paper label → our controller) and the paper's cells."""

    number: str
    caption: str
    scenario: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, str, tuple[float, ...]], ...]
    """(paper's row label, hierzoo controller, the paper's values in ``columns`` order)."""
    per_step: bool = False
    """Also show power flows per step (what a shield costs; its wall time per step is in
    RESULTS.md's reading, since tables must not change with the machine)."""
    against: str = ""
    """For a planner x shield table: the shield every other is paired with in the reading."""
    baselines: bool = True
    """Run and show :data:`BASELINES` beside the rows (a 100-episode table does without)."""
    versus: tuple[str, ...] = ()
    """Controllers the first row is paired with in the reading (the operators to beat)."""

    def __post_init__(self) -> None:  # an alias would play one controller twice
        aliased = [c for _l, c, _p in self.rows if canonical_name(c) != c]
        if aliased:
            raise ValueError(f"Table {self.number}: name {aliased} by canonical names")


#: The shields of the tables beyond one step, with their row labels.
BEYOND_SHIELDS = (("simulate", "one-step veto"), ("projection", "nearest safe action"),
                  ("lookahead", "3 forecast steps"), ("lookahead_projection", "3 steps, searched"),
                  ("n1", "N-1 secure"), ("n1_projection", "N-1, searched"))


def beyond_one_step(number: str, scenario: str, caption: str,
                    shields: tuple[tuple[str, str], ...] = BEYOND_SHIELDS,
                    baselines: bool = True) -> Table:
    """Do-nothing, the expert and the hierarchical planner under each of ``shields`` on one
    scenario, each paired with the one-step ``simulate`` in the reading."""
    rows = tuple((f"{label} + {shield} ({what})", f"{planner}+{shield}", ())
                 for planner, label in (("donothing", "Do-nothing"), ("expert", "Expert"),
                                        ("hier", "Hierarchical"))
                 for shield, what in shields)
    return Table(number, caption, scenario, ("steps", "max_rho", "vetoes"), rows, per_step=True,
                 against="simulate", baselines=baselines)


#: Table X: zonal planners on the 118-substation grid (scenario, zones, rows).
ZONES_SCENARIO = "idf"
#: How each controller runs: one planner, 2 graph zones, the grid's own areas, 4 graph zones.
ZONE_SPLITS = ("", "@2", "@areas", "@4")
ZONE_CONTROLLERS = (("expert", "Expert per zone"),
                    ("hier+simulate", "Hierarchical + shield, shared weights"),
                    ("hier+safer", "Hierarchical + safer (the shipped pairing), shared weights"))
#: The coordination of the areas for the shipped pairing, beside the default (``judge`` and
#: ``idle``: ``hier+safer@areas``): none, each alone, and both with ``seq``: what each buys.
AREA_COORDINATION = (("nojudge,noidle", "no coordination"), ("nojudge", "idle zones only"),
                     ("noidle", "judged merge only"), ("seq", "judged, idle and sequential"))
ZONES_CAPTION = ("Beyond the paper: several zonal planners on l2rpn_idf_2023 (118 substations, "
                 "its multi-area opponent, 20 episodes, zero-shot)")

#: The operator users would pick instead (issue 23), beside the expert on these scenarios.
OPTIM_ROW = ("Optimised dispatch, after OptimCVXPY (optim)", "optim", ())
OPTIM_SCENARIOS = ("stress", "stress_wide", "icaps", ZONES_SCENARIO)


def _split_label(split: str) -> str:
    return {"": "1 planner", "@areas": "a planner per area"}.get(split, f"{split[1:]} planners")


def zone_rows() -> tuple[tuple[str, str, tuple[float, ...]], ...]:
    """Do-nothing as the reference, then each zonal controller as 1 planner, 2 zones, the
    grid's areas and 4 zones, the areas' coordination words one by one for the shipped
    pairing, then the whole-grid operator and the shield alone."""
    rows = [("Do-nothing (reference)", "donothing", ())]
    for ctrl, label in ZONE_CONTROLLERS:
        rows += [(f"{label}, {_split_label(split)}", canonical_name(ctrl + split), ())
                 for split in ZONE_SPLITS]
    rows += [(f"Hierarchical + safer, a planner per area, {label}",
              canonical_name(f"hier+safer@areas,{words}"), ())
             for words, label in AREA_COORDINATION
             if canonical_name(f"hier+safer@areas,{words}") != "hier+safer@areas"]
    return (*rows, OPTIM_ROW, ("Do-nothing + projection (no planner)", "donothing+projection", ()))


ZONES_TABLE = Table("X", ZONES_CAPTION, ZONES_SCENARIO, ("steps", "max_rho", "vetoes"),
                    zone_rows(), per_step=True, baselines=False)
#: Table X's rows on the harder 118-substation set: locked outages where one planner
#: struggles, overloads in two areas at once in most cases (options chosen on idf_val).
ZONES_STRESS_TABLE = dataclasses.replace(
    ZONES_TABLE, number="XVII", scenario="idf_stress", caption=(
        "Beyond the paper: several zonal planners under locked outages on l2rpn_idf_2023 "
        "(idf_stress: 60 single and double outages, no opponent, zero-shot)"))
#: The tables drawn as Table X is (planners, merge skips, flows and wall time per step).
ZONAL_TABLES = ("X", "XVII")

#: The operators the shipped planner must beat (issue 13), paired with it in the reading.
OPERATORS = ("expert", "donothing+projection")


def versus_operators(number: str, scenario: str, episodes: str, stress: bool) -> Table:
    """The shipped learned planner (``hier.pt``: the imitated policy ranking, a bounded search
    deciding, behind ``safer``) beside the paper's shield, the operators it must beat and,
    under stress, the search teacher it imitates (the bound of imitation) and the expert
    behind the paper's shield (what that veto costs a controller that is not learned)."""
    rows = (("Hierarchical, guided search + safer (shipped)", "hier+safer", ()),
            ("Hierarchical + shield (the paper's veto)", "hier+simulate", ()),
            *((("Search teacher it imitates (teacher)", "teacher", ()),
               ("Expert + shield (the paper's veto)", "expert+simulate", ())) if stress else ()),
            ("Expert operator", "expert", ()),
            *((OPTIM_ROW,) if scenario in OPTIM_SCENARIOS else ()),
            ("Do-nothing + projection (no planner)", "donothing+projection", ()))
    return Table(number, f"The learned planner against the operators ({scenario}, {episodes})",
                 scenario, ("steps", "max_rho", "vetoes"), rows, per_step=True,
                 baselines=False, versus=OPERATORS)


TABLES: tuple[Table, ...] = (
    Table("I", "Nominal performance on Case14 (30 episodes)", "nominal",
          ("steps", "max_rho", "reward"),
          (("Flat RL", "flat", (164.3, 0.92, 1820.4)),
           ("Shielded RL", "flat+simulate", (187.6, 0.89, 2411.7)),
           ("Random Safe", "random+simulate", (102.1, 0.96, 611.2)))),
    Table("II", "Stress test under locked forced line outages (Case14, 20 episodes)", "stress",
          ("steps", "max_rho", "vetoes"),
          (("Flat RL", "flat", (50.35, 1.21, 0.0)),
           ("Shielded RL", "flat+simulate", (158.0, 1.14, 23.6)),
           ("Hierarchical + Shield (Proposed)", "hier+simulate", (200.0, 0.85, 0.25)))),
    Table("III", "Hierarchical shield vs CBF filter (stress, 20 episodes)", "stress",
          ("steps", "max_rho", "vetoes"),
          (("Hierarchical + Shield", "hier+simulate", (200.0, 0.85, 0.25)),
           ("Hierarchical + CBF", "hier+cbf", (200.0, 0.83, 0.0)))),
    Table("IV", "Zero-shot on the unseen Case14 variant (20 episodes)", "unseen",
          ("reward", "steps", "max_rho", "vetoes"),
          (("Hierarchical + Shield", "hier+simulate", (3166.7, 190.2, 0.84, 0.1)),)),
    Table("V", "Zero-shot on the ICAPS 2021 grid, opponent active (20 episodes)", "icaps",
          ("reward", "steps", "max_rho", "vetoes"),
          (("Hierarchical + Shield", "hier+simulate", (10618.8, 200.0, 0.87, 10.0)),)),
    Table("VI", "Ablation on the ICAPS 2021 grid (20 episodes)", "icaps",
          ("steps", "max_rho", "vetoes"),
          (("Flat", "flat", (200.0, 0.88, 0.0)),
           ("CBF Only (random + shield)", "random+simulate", (200.0, 0.91, 18.8)),
           ("Hierarchy Only", "hier", (200.0, 0.98, 0.0)),
           ("Hierarchy + CBF", "hier+cbf", (200.0, 0.87, 12.4)))),
    Table("VII", "Beyond the paper: stronger shields under locked outages (stress, 20 episodes)",
          "stress", ("steps", "max_rho", "vetoes"),
          (("Random + simulate (the paper's veto)", "random+simulate", ()),
           ("Random + safer (keeps improvements)", "random+safer", ()),
           ("Random + projection (nearest safe action)", "random+projection", ()),
           ("Do-nothing + projection (remedial only)", "donothing+projection", ()),
           ("Hierarchical + safer", "hier+safer", ()),
           ("Hierarchical + projection", "hier+projection", ()))),
    beyond_one_step("VIII", "stress", "Beyond one step: look-ahead and N-1 shields under locked "
                    "outages (stress, 20 episodes)"),
    beyond_one_step("IX", "icaps", "Beyond one step: look-ahead and N-1 shields against the "
                    "ICAPS opponent's line attacks (icaps, 20 episodes)"),
    beyond_one_step("XI", "stress_wide", "Beyond one step on the wide stress set: 100 locked "
                    "single and double outages at starts training never plays (stress_wide)",
                    tuple(s for s in BEYOND_SHIELDS if not s[0].endswith("_projection")),
                    baselines=False),
    versus_operators("XII", "stress", "20 locked outages", stress=True),
    versus_operators("XIII", "stress_wide", "100 locked single and double outages", stress=True),
    versus_operators("XIV", "icaps", "zero-shot, opponent on, 20 episodes", stress=False),
    versus_operators("XV", "nominal", "30 episodes", stress=False),
    versus_operators("XVI", "unseen", "20 episodes", stress=False),
    ZONES_STRESS_TABLE,
)


def zones_table(grid: str | None = None) -> Table:
    """Table X on ``idf``, or on ``grid:NAME`` for ``--grid NAME`` (whose rows ``@areas``
    are left out when the grid's rules define no areas)."""
    if grid is None:
        return ZONES_TABLE
    rows = ZONES_TABLE.rows
    if grid in available_grids() and not _has_areas(grid):
        rows = tuple(r for r in rows if "@areas" not in r[1])
    return dataclasses.replace(ZONES_TABLE, scenario=f"{GRID_PREFIX}{grid}", rows=rows, caption=(
        f"Beyond the paper: several zonal planners on {grid} (its own opponent, zero-shot)"))


def _has_areas(grid: str) -> bool:
    """Do ``grid``'s rules give it areas (``RulesByArea``)? One env built to ask."""
    from hierzoo import _grid2op

    env = make_grid_env(grid)
    try:
        return _grid2op.rule_areas(env) is not None
    finally:
        env.close()


#: ``--tables paper``: the paper's own section VI.
PAPER_TABLES = ("I", "II", "III", "IV", "V", "VI")


def select_tables(spec: str, zones: Table = ZONES_TABLE) -> tuple[Table, ...]:
    """``all``, ``paper`` (Tables I-VI) or numbers separated by commas (``II,VIII,X``)."""
    every = (*TABLES, zones)
    if spec == "all":
        return every
    wanted = PAPER_TABLES if spec == "paper" else tuple(n.strip() for n in spec.split(","))
    known = [t.number for t in every]
    unknown = [n for n in wanted if n not in known]
    if unknown or not wanted:
        raise ValueError(f"--tables {spec!r}: no table {', '.join(unknown) or '(none given)'}; "
                         f"give 'all', 'paper' or numbers among {', '.join(known)}")
    return tuple(t for t in every if t.number in wanted)


def runs(tables: Sequence[Table] = (*TABLES, ZONES_TABLE)) -> dict[str, list[str]]:
    """Controllers to run per scenario: the tables' rows, then the baselines where a table
    on the scenario shows them (Table X's 118-substation scenario has none)."""
    out: dict[str, list[str]] = {}
    for t in tables:
        out.setdefault(t.scenario, [])
        out[t.scenario] += [c for _label, c, _paper in t.rows if c not in out[t.scenario]]
    for scenario in {t.scenario for t in tables if t.baselines}:
        out[scenario].extend(b for b in BASELINES if b not in out[scenario])
    return out


def _cost(task: Task) -> float:
    """Rough relative cost, to start the longest episodes first."""
    spec, scen, *_ = task
    slow = spec.shield in ("lookahead", "lookahead_projection", "n1_projection")  # measured
    grid = {"icaps": 3.0, "nominal": 1.0, "stress": 1.0, "stress_wide": 1.0,
            "unseen": 1.0}.get(scen, 10.0 * spec.planners)  # idf, grid:NAME: 118 subs
    return grid * (4.0 if spec.mode == "hierarchical" else 1.0) * (3.0 if slow else 1.0)


def plan_tasks(specs: dict[str, ControllerSpec], plan: dict[str, list[str]], quick: bool,
               seed: int) -> list[Task]:
    """Every episode the tables need, in a fixed order (the journal is checked against it)."""
    tasks = []
    for scen_name, ctrls in plan.items():
        scenario = get_scenario(scen_name)
        n = 1 if quick else len(scenario.episodes)
        steps = 10 if quick else scenario.max_steps
        for ctrl in ctrls:
            tasks += [Task(specs[ctrl], scen_name, i, episode_seed(seed, i), steps)
                      for i in range(n)]
    return tasks


def traced_tasks(tasks: list[Task], directory: Path | None, rows: str) -> list[Task]:
    """The tasks of the ``--trace-rows`` rows (``CTRL@SCEN,...``); none without ``--trace``."""
    wanted = {tuple(r.strip().rsplit("@", 1)) for r in rows.split(",") if r.strip()}
    if directory is None:
        if wanted:
            raise ValueError("--trace-rows needs --trace DIR")
        return []
    if not wanted:
        raise ValueError("--trace DIR needs --trace-rows CTRL@SCEN,... (the rows to trace)")
    found = {(t.spec.name, t.scenario) for t in tasks}
    if unknown := sorted("@".join(w) for w in wanted - found):
        raise ValueError(f"--trace-rows {', '.join(unknown)}: not a row of the chosen tables "
                         f"(rows look like {'@'.join(sorted(found)[0])})")
    return [t for t in tasks if (t.spec.name, t.scenario) in wanted]


def run_all(tasks: list[Task], workers: int, journal: Path, run: dict[str, Any],
            resume: bool = False, ray: str | None = None,
            task_timeout: float | None = None) -> Played:
    """Play ``tasks``, the longest first so that every worker stays busy to the end."""
    check_journal(journal, run, resume)  # one line before the bar: another run's, or not ours
    with tqdm(total=len(tasks), desc="paper", unit="ep", file=sys.stderr) as bar:
        return play(sorted(tasks, key=_cost, reverse=True), workers, journal, run, resume,
                    ray, bar, task_timeout)


def group(records: list[dict[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """Records by scenario, then controller, in episode order."""
    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in sorted(records, key=lambda r: (r["scenario"], r["controller"], r["episode"])):
        results.setdefault(r["scenario"], {}).setdefault(r["controller"], []).append(r)
    return results


def figure_panels(scenario: str, tables: Sequence[Table] = TABLES) -> dict[str, list[str]]:
    """The figures' panels on one scenario: one per table (a larger table, one per planner),
    then the baselines: one question a panel."""
    panels: dict[str, list[str]] = {}

    def planner(ctrl: str) -> str:  # "hier+shield@4" -> "hier"
        return ctrl.split("@")[0].split("+")[0]

    for t in tables:
        if t.scenario != scenario:
            continue
        ctrls = [ctrl for _label, ctrl, _paper in t.rows]
        planners = list(dict.fromkeys(planner(c) for c in ctrls))
        caption = t.caption.split(" (")[0]
        if len(ctrls) <= report.PANEL_SIZE or len(planners) == 1:
            panels[f"Table {t.number}: {caption}"] = ctrls
            continue
        for name in planners:
            panels[f"Table {t.number}, {name}: {caption}"] = [
                c for c in ctrls if planner(c) == name]
    if any(t.baselines for t in tables if t.scenario == scenario):
        panels["baselines"] = list(BASELINES)
    return panels


# ----- tables -----------------------------------------------------------------------------------
def table_markdown(t: Table, summaries: dict[str, dict[str, Any]]) -> str:
    head = ["row (paper)", "controller"]
    for m in t.columns:
        head += [f"{COLUMNS[m][0]} (hierzoo)", "paper", "in CI"]
    head += ["survival", "failures", "mean margin", "worst margin"]
    head += ["flows/step"] if t.per_step else []  # wall time is in the reading: it varies
    text = f"### Table {t.number}: {t.caption}\n\n| " + " | ".join(head) + " |\n"
    text += "|" + "---|" * len(head) + "\n"
    rows = [(label, ctrl, paper) for label, ctrl, paper in t.rows]
    rows += [(f"*{b}* (baseline)", b, ()) for b in BASELINES
             if t.baselines and b not in {r[1] for r in rows}]
    for label, ctrl, paper in rows:
        s = summaries[ctrl]
        cells = [label, f"`{ctrl}`"]
        for i, m in enumerate(t.columns):
            p = paper[i] if paper else None  # rows beyond the paper have no paper value
            ok = None if p is None else report.agrees(s, m, p)
            cells += [report.mean_ci_text(s[m], COLUMNS[m][1]), "–" if p is None else f"{p:g}",
                      "–" if ok is None else ("yes" if ok else "no")]
        lo, hi = s["survival_ci95"]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failure_modes"].items()))
        worst = s["min_margin"]["min"]
        mean_margin = s["mean_margin"]["mean"]
        cells += [f"{s['survived']}/{s['n']} ({lo:.0%}–{hi:.0%})", fails,
                  "–" if mean_margin is None else f"{mean_margin:.3f}",
                  "–" if worst is None else f"{worst:.3f}"]
        if t.per_step:
            cells += [f"{s['simulations_per_step']:.1f}"]
        text += "| " + " | ".join(cells) + " |\n"
    return text + "\n"


def zones_table_markdown(t: Table, summaries: dict[str, dict[str, Any]],
                         wall: bool = False) -> str:
    """Table X: what several zonal planners buy (survival, loading) and cost (merge
    conflicts, power flows and, with ``wall``, wall time per step: RESULTS.md shows it,
    tables.md does not, so that a replayed run's tables are the same on any machine)."""
    head = ["row", "controller", "planners", "survival", "Avg. Steps", "Avg. Max ρ",
            "Avg. Vetoes", "merge skipped/ep", "flows/step", *(["wall ms/step"] * wall),
            "failures"]
    text = (f"### Table {t.number}: {t.caption}\n\n| " + " | ".join(head) + " |\n"
            + "|" + "---|" * len(head) + "\n")
    for label, ctrl, _paper in t.rows:
        s = summaries[ctrl]
        lo, hi = s["survival_ci95"]
        planners = ctrl.partition("@")[2].split(",")[0] or "1"  # N, or areas
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failure_modes"].items()))
        cells = [label, f"`{ctrl}`", planners, f"{s['survived']}/{s['n']} ({lo:.0%}–{hi:.0%})",
                 report.mean_ci_text(s["steps"], 1), report.mean_ci_text(s["max_rho"], 3),
                 report.mean_ci_text(s["vetoes"], 1),
                 report.mean_ci_text(s.get("merge_skipped", {"mean": None}), 1),
                 f"{s['simulations_per_step']:.1f}",
                 *([f"{s['wall_ms_per_step']:.0f}"] * wall), fails]
        text += "| " + " | ".join(cells) + " |\n"
    return text + "\n"


def tables_markdown(summaries: dict[str, dict[str, dict[str, Any]]],
                    tables: Sequence[Table] = (*TABLES, ZONES_TABLE),
                    wall: bool = False) -> str:
    """The tables; ``wall`` adds Table X's wall time per step (RESULTS.md's version)."""
    return "".join(zones_table_markdown(t, summaries[t.scenario], wall)
                   if t.number in ZONAL_TABLES
                   else table_markdown(t, summaries[t.scenario]) for t in tables)


def _checkpoint(controller: str, folder: Path | None) -> Path | None:
    """``--checkpoints``' file for a learned controller (the shipped file's name there)."""
    entry = REGISTRY.get(split_planners(controller)[0].split("+")[0])
    if folder is None or entry is None or not entry.learned:
        return None
    return folder / entry.checkpoint


def summarize_all(results: dict[str, dict[str, list[dict[str, Any]]]]
                  ) -> dict[str, dict[str, dict[str, Any]]]:
    """Each scenario's summary of each controller's records."""
    return {s: {c: report.summarize(recs) for c, recs in ctrls.items()}
            for s, ctrls in results.items()}


def draw_figures(results: dict[str, dict[str, list[dict[str, Any]]]], out: Path,
                 chosen: Sequence[Table]) -> list[str]:
    """Each scenario's survival and max-ρ figures in ``out``; their file names."""
    figures = []
    for scen, groups in results.items():
        steps = max(r["max_steps"] for recs in groups.values() for r in recs)
        figures += [png.name for png in report.plot_scenario(scen, groups, steps, out,
                                                             figure_panels(scen, chosen))]
    return figures


def write_documents(args: argparse.Namespace, doc: dict[str, Any], chosen: Sequence[Table]) -> None:
    """tables.md, paper.json and, when asked, RESULTS.md and the README headline."""
    tables = tables_markdown(doc["summaries"], chosen)
    atomic_write(args.out / "tables.md", lambda fh: fh.write(tables))
    atomic_write(args.out / "paper.json", lambda fh: json.dump(doc, fh, indent=1,
                                                                 allow_nan=False))
    if args.results_md:
        from hierzoo.evaluation.results_doc import results_markdown

        text = results_markdown(doc, tables_markdown(doc["summaries"], chosen, wall=True),
                                figure_dir=args.out, doc_path=args.results_md)
        args.results_md.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(args.results_md, lambda fh: fh.write(text))
    if args.readme:
        from hierzoo.evaluation.results_doc import update_readme

        update_readme(args.readme, doc)


def rewrite(args: argparse.Namespace) -> int:
    """``--rewrite``: the documents of a finished run, read again from its records."""
    path = args.out / "paper.json"
    try:
        doc = json.loads(path.read_text())
        every = {t.number: t for t in select_tables("all", zones_table(args.grid))}
        chosen = [every[t["number"]] for t in doc["tables"] if t["number"] in every]
        if len(chosen) != len(doc["tables"]) or any(
                [r["controller"] for r in t["rows"]] != [c for _l, c, _p in every[t["number"]].rows]
                for t in doc["tables"]):
            raise ValueError(f"{path} holds other tables than this code's: play them again "
                             "(without --rewrite)")
        doc["summaries"] = summarize_all(doc["records"])
        doc["rewritten_at"] = git_version()
        doc["figures"] = draw_figures(doc["records"], args.out, chosen)
        write_documents(args, doc, chosen)
    except (OSError, ValueError, KeyError, TypeError) as exc:  # JSONDecodeError is a ValueError
        print(f"paper.py: error: --rewrite: {path}: {type(exc).__name__}: {exc}"
              .splitlines()[0], file=sys.stderr)
        return 2
    print(f"paper.py: rewrote {args.out}/tables.md from {path}, playing nothing", file=sys.stderr)
    return 0


# ----- main --------------------------------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="paper.py", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one 10-step episode per run (tests)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the episode seeds")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--results-md", type=Path, help="also write the generated RESULTS.md here")
    p.add_argument("--readme", type=Path, help="also refresh this README's headline block")
    p.add_argument("--checkpoints", type=Path, help="folder with flat.pt and hier.pt "
                   "(default: the shipped checkpoints/)")
    p.add_argument("--grid", help="play Table X (zonal planners) on this bundled grid "
                   "instead of l2rpn_idf_2023 (scenario grid:NAME)")
    p.add_argument("--tables", default="all", help="'all' (default), 'paper' (the paper's "
                   "Tables I-VI, a few minutes) or numbers such as II,VIII,X")
    p.add_argument("--resume", action="store_true",
                   help="keep the episodes in DIR/paper.journal.jsonl, play the rest")
    p.add_argument("--ray", metavar="ADDRESS",
                   help="play on Ray: 'local' (a cluster here) or 'auto' (a running one)")
    p.add_argument("--task-timeout", type=float, metavar="SECONDS",
                   help="kill and replace a worker silent this long on one episode, and "
                        "play the episode again (default or 0: wait forever)")
    p.add_argument("--trace", type=Path, metavar="DIR",
                   help="trace the episodes of the --trace-rows rows into DIR (see evaluate.py)")
    p.add_argument("--trace-rows", default="", metavar="CTRL@SCEN,...",
                   help="the rows to trace, e.g. hier+safer@stress,expert+simulate@stress")
    p.add_argument("--rewrite", action="store_true",
                   help="play nothing: draw the figures and write tables.md, --results-md and "
                        "--readme again from DIR/paper.json's records (after a change to how "
                        "results are read or drawn)")
    args = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    if args.rewrite:
        return rewrite(args)
    try:
        zones = zones_table(args.grid)
        if args.grid is not None:
            try:
                get_scenario(zones.scenario)  # an unknown grid lists the bundled ones
            except ValueError as exc:
                raise ValueError(f"--grid: {exc}") from None
        chosen = select_tables(args.tables, zones)
    except ValueError as exc:
        print(f"paper.py: error: {exc}", file=sys.stderr)
        return 2
    plan = runs(chosen)
    try:
        if args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if args.task_timeout is not None and not args.task_timeout >= 0:
            raise ValueError(f"--task-timeout must be >= 0 seconds (0: no limit), got {args.task_timeout}")
        specs = {c: resolve_controller(c, _checkpoint(c, args.checkpoints))
                 for ctrls in plan.values() for c in ctrls}
        tasks = plan_tasks(specs, plan, args.quick, args.seed)
        if args.ray:  # a cluster that is not there: one line, and no --out left behind
            connect(args.ray, args.workers)
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot write --out {args.out}: {exc.strerror or exc}") from None
        check_writable(args.out / "paper.json")
        if args.readme and not args.readme.is_file():
            raise ValueError(f"--readme {args.readme}: no such file (give the README.md to update)")
        if args.readme and "<!-- headline:start -->" not in args.readme.read_text():
            raise ValueError(f"--readme {args.readme} has no <!-- headline:start --> block")
        run = run_identity({c: spec.describe() for c, spec in sorted(specs.items())},
                           list(plan), args.seed, "quick" if args.quick else "scenario's")
        traced = traced_tasks(tasks, args.trace, args.trace_rows)
        t0 = time.perf_counter()
        played = run_all(tasks, args.workers, args.out / "paper.journal.jsonl", run,
                         args.resume, args.ray, args.task_timeout or None)
    except (ValueError, CheckpointError, OSError, RayError) as exc:  # JournalError is a ValueError
        print(f"paper.py: error: {exc}", file=sys.stderr)
        return 2
    records, wall = played.records, time.perf_counter() - t0
    if traced:
        try:
            trace_tasks(traced, records, args.trace)
        except (TraceMismatchError, OSError) as exc:
            print(f"paper.py: error: --trace: {exc}", file=sys.stderr)
            return 2
    results = group(records)
    summaries = summarize_all(results)
    figures = draw_figures(results, args.out, chosen)
    doc = {
        "quick": args.quick, "wall_s": round(wall, 1), "workers": args.workers,
        "seeds": {"base": args.seed, "rule": "episode seed = base * 1000 + episode index"},
        "versions": versions(),
        "command": ["eval/paper.py", *(a for a in (argv or sys.argv[1:]) if a != "--resume")],
        "engine": played.engine, "retries": played.retries, "timeouts": played.timeouts,
        "resumed": played.resumed,
        "tables": [{"number": t.number, "scenario": t.scenario, "columns": list(t.columns),
                    "against": t.against, "versus": list(t.versus),
                    "rows": [{"label": lbl, "controller": c, "paper": list(pv)}
                             for lbl, c, pv in t.rows]} for t in chosen],
        "summaries": summaries, "figures": figures,
        **({"traces": trace_reference(args.trace, args.out / "paper.json")} if traced else {}),
        "records": {s: {c: [{k: r[k] for k in RECORD_FIELDS} for r in recs]
                        for c, recs in ctrls.items()} for s, ctrls in results.items()},
    }
    write_documents(args, doc, chosen)
    print(f"paper.py: {sum(len(v) for c in results.values() for v in c.values())} episodes in "
          f"{wall:.0f} s; wrote {args.out}/tables.md, paper.json, {len(figures)} figures",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
