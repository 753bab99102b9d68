"""docs/RESULTS.md from a paper.py run: generated, never hand-edited.

Every sentence of the reading is computed from the measured summaries: a claim of the
paper is stated, then what hierzoo measured, then whether the two agree, so rerunning
``eval/paper.py --results-md docs/RESULTS.md`` keeps the document honest.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from hierzoo.evaluation.report import agrees, excludes_zero, paired_metric, paired_survival
from hierzoo.evaluation.scenarios import get_scenario


def _steps(s: dict[str, Any]) -> str:
    st = s["steps"]
    ci = f" ± {st['ci95']:.1f}" if st["ci95"] is not None else ""
    return f"{st['mean']:.1f}{ci} steps, survival {s['survived']}/{s['n']}"


def _surv_gap(a: dict[str, Any], b: dict[str, Any]) -> str:
    """How two survival rates compare, with their Wilson intervals."""
    (alo, ahi), (blo, bhi) = a["survival_ci95"], b["survival_ci95"]
    rate = f"{a['survival_rate']:.0%} ({alo:.0%}–{ahi:.0%}) vs {b['survival_rate']:.0%} ({blo:.0%}–{bhi:.0%})"
    if alo > bhi:
        return rate + ": higher, intervals disjoint"
    if ahi < blo:
        return rate + ": lower, intervals disjoint"
    return rate + ": intervals overlap"


def shield_grid_reading(t: dict, summaries: dict[str, dict[str, Any]],
                        records: dict[str, list[dict[str, Any]]]) -> list[str]:
    """One line per planner of a planner x shield table: each shield against the table's
    reference shield on the same episodes (saved, lost, paired difference), its vetoes and
    its wall time per step, so the reading says where a shield saves episodes and where it
    only adds vetoes."""
    ref = t["against"]
    by: dict[str, list[str]] = {}
    separated = []
    for row in t["rows"]:
        planner, shield = row["controller"].split("+")
        s = summaries[row["controller"]]
        text = (f"`{shield}` {s['survived']}/{s['n']}, {s['vetoes']['mean']:.1f} vetoes, "
                f"{s['wall_ms_per_step']:.0f} ms/step")
        if shield != ref and f"{planner}+{ref}" in records:
            p = paired_survival(records[row["controller"]], records[f"{planner}+{ref}"])
            text += (f" (vs `{ref}`: +{p['gained']} −{p['lost']} episodes, "
                     f"{100 * p['diff']:+.0f} ± {100 * p['ci95']:.0f} points)")
            if excludes_zero(p):
                separated.append(f"`{row['controller']}` ({100 * p['diff']:+.0f} points)")
        by.setdefault(planner, []).append(text)
    verdict = (f"- Table {t['number']}, paired intervals that exclude zero: "
               f"{', '.join(separated)}; every other "
               f"shield's difference from `{ref}` here is within the noise of "
               f"{summaries[t['rows'][0]['controller']]['n']} episodes."
               if separated else f"- Table {t['number']}: no shield's paired difference from "
               f"`{ref}` excludes zero.")
    return [f"- Table {t['number']} ({t['scenario']}), `{planner}` under each shield, paired "
            f"with `{ref}` on the same episodes: " + "; ".join(items) + "."
            for planner, items in by.items()] + [verdict]


def reading(summaries: dict[str, dict[str, dict[str, Any]]], tables: list[dict],
            records: dict[str, dict[str, list[dict[str, Any]]]]) -> str:
    lines = []
    inside = total = 0
    for t in tables:
        scen = summaries[t["scenario"]]
        for row in t["rows"]:
            s = scen[row["controller"]]
            for metric, paper in zip(t["columns"], row["paper"], strict=False):
                ok = agrees(s, metric, paper)
                if ok is not None:
                    total += 1
                    inside += ok
    beyond = {row["controller"]: summaries[t["scenario"]][row["controller"]]
              for t in tables if t["number"] == "VII" for row in t["rows"]}
    if beyond:
        best = max(beyond, key=lambda c: (beyond[c]["survival_rate"], beyond[c]["steps"]["mean"]))
        lines.append(f"- Beyond the paper (Table VII): among the stronger shields under stress, "
                     f"`{best}` survives best: {_steps(beyond[best])}.")
    for t in tables:
        if t.get("against"):
            lines += shield_grid_reading(t, summaries[t["scenario"]], records[t["scenario"]])
    lines += versus_reading(summaries, tables, records)
    lines += zones_reading(summaries, tables)
    lines.append(f"- Of the paper's {total} numbers in Tables I–VI, {inside} lie inside "
                 "hierzoo's 95% interval for the same row (max ρ within 0.005).")
    full = [(t, row) for t in tables for row in t["rows"] if row["paper"]
            and "steps" in t["columns"] and row["paper"][t["columns"].index("steps")] == 200.0]
    held = [f"`{row['controller']}` on {t['scenario']} (Table {t['number']})" for t, row in full
            if summaries[t["scenario"]][row["controller"]]["survival_rate"] == 1.0]
    lines.append(f"- The paper reports a full 200.0-step survival in {len(full)} rows; "
                 f"{len(held)} hold here" + (f": {', '.join(held)}." if held else "."))
    st = summaries.get("stress", {})
    if {"hier+shield", "random+shield", "donothing", "expert"} <= set(st):
        lines.append("- Stress (locked outages), hierarchical + shield against random + shield: "
                     f"{_surv_gap(st['hier+shield'], st['random+shield'])}; "
                     f"{_steps(st['hier+shield'])} vs {_steps(st['random+shield'])}.")
        lines.append(f"- Stress, against the baselines: do-nothing {_steps(st['donothing'])}, "
                     f"expert {_steps(st['expert'])}, reconnect {_steps(st['reconnect'])}.")
    if {"flat", "flat+shield"} <= set(st):
        lines.append(f"- The paper's flat RL dies within ~50 steps under stress; here "
                     f"{_steps(st['flat'])}, and with the shield {_steps(st['flat+shield'])}.")
    nom = summaries.get("nominal", {})
    if {"flat", "flat+shield"} <= set(nom):
        a, b = nom["flat"]["max_rho"]["mean"], nom["flat+shield"]["max_rho"]["mean"]
        lines.append(f"- Nominal: the paper finds the shield lowers peak loading (0.92 → 0.89); "
                     f"here flat {a:.3f} → shielded {b:.3f}.")
    ic = summaries.get("icaps", {})
    if {"hier+shield", "donothing"} <= set(ic):
        lines.append(f"- Zero-shot on ICAPS 2021 with its opponent: hierarchical + shield "
                     f"{_steps(ic['hier+shield'])}; do-nothing {_steps(ic['donothing'])}. "
                     "Rewards are hierzoo's MarginReward on every grid (L2RPN's sum over lines of "
                     "the squared margin, open lines scoring 0), so they scale with the number "
                     "of lines.")
    lines.append("- Every stress outage stays out for the whole episode (an opponent attack "
                 "locks it), so reconnecting is no way out: a 200.0 row under stress is a claim "
                 "about controlling a weakened grid, not about undoing the outage.")
    return "\n".join(lines) + "\n"


def versus_reading(summaries: dict[str, dict[str, dict[str, Any]]], tables: list[dict],
                   records: dict[str, dict[str, list[dict[str, Any]]]]) -> list[str]:
    """For each table with ``versus``: its first row paired with each operator on the same
    episodes (survival gained, lost, difference with its 95% interval; the episode max ρ
    likewise), and power flows per step."""
    lines = []
    for t in (t for t in tables if t.get("versus")):
        scen, recs = summaries[t["scenario"]], records[t["scenario"]]
        first = t["rows"][0]["controller"]
        s = scen[first]
        parts = []
        for other in t["versus"]:
            o = scen[other]
            p = paired_survival(recs[first], recs[other])
            rho = paired_metric(recs[first], recs[other], lambda r: r["max_rho"])
            parts.append(f"against `{other}` ({o['survived']}/{o['n']}, max ρ "
                         f"{o['max_rho']['mean']:.3f}, {o['simulations_per_step']:.2f} flows/step): "
                         f"+{p['gained']} −{p['lost']} episodes, {100 * p['diff']:+.0f} ± "
                         f"{100 * p['ci95']:.0f} points{_excludes_zero(p)}; max ρ "
                         f"{rho['diff']:+.3f} ± {rho['ci95']:.3f}{_excludes_zero(rho)} "
                         f"(lower in {rho['lower']}, higher in {rho['higher']} episodes)")
        lines.append(f"- Table {t['number']} ({t['scenario']}), `{first}` survives "
                     f"{s['survived']}/{s['n']}, max ρ {s['max_rho']['mean']:.3f}, "
                     f"{s['simulations_per_step']:.2f} flows/step; paired on the same episodes "
                     + "; ".join(parts) + ".")
    return lines


def _excludes_zero(paired: dict[str, Any]) -> str:
    return " (excludes zero)" if excludes_zero(paired) else ""


def zones_reading(summaries: dict[str, dict[str, dict[str, Any]]], tables: list[dict]) -> list[str]:
    """Table X's reading: for each zonal controller, what 2 and 4 planners change against 1
    (survival with intervals, max ρ, merge conflicts, power flows and wall time per step)."""
    lines = []
    for t in (t for t in tables if t["number"] == "X"):
        scen = summaries[t["scenario"]]
        by: dict[str, dict[int, str]] = {}
        for row in t["rows"]:
            base, _, n = row["controller"].partition("@")
            by.setdefault(base, {})[int(n or 1)] = row["controller"]
        for base, counts in by.items():
            if 1 not in counts or len(counts) < 2:
                continue
            one = scen[counts[1]]
            parts = []
            for n in sorted(k for k in counts if k > 1):
                s = scen[counts[n]]
                ratio = (s["wall_ms_per_step"] / one["wall_ms_per_step"]
                         if one["wall_ms_per_step"] else float("nan"))
                skipped = (s.get("merge_skipped") or {}).get("mean")
                parts.append(
                    f"{n} planners: survival {_surv_gap(s, one)}; max ρ {s['max_rho']['mean']:.3f} "
                    f"vs {one['max_rho']['mean']:.3f}; {0.0 if skipped is None else skipped:.1f} "
                    f"proposals skipped by the merge per episode; "
                    f"{s['simulations_per_step']:.1f} vs {one['simulations_per_step']:.1f} power "
                    f"flows and {ratio:.2f}× the wall time per step")
            lines.append(f"- Zonal planners (Table {t['number']}, {t['scenario']}), `{base}` "
                         f"against one planner: " + "; ".join(parts) + ".")
        if "donothing" in scen:
            lines.append(f"- On {t['scenario']}, do-nothing: {_steps(scen['donothing'])} (the "
                         "reference any zonal split must beat).")
    return lines


HEADLINE = ("hier+safer", "hier+shield", "hier+projection", "flat", "flat+shield", "random+shield",
            "donothing", "reconnect", "expert")
START, END = "<!-- headline:start -->", "<!-- headline:end -->"


def headline_markdown(doc: dict[str, Any]) -> str:
    """Stress survival of the proposed system beside the baselines (for the README)."""
    st = doc["summaries"].get("stress", {})
    if not any(c in st for c in HEADLINE):
        return "_This run played no stress table (see its `--tables`)._\n"
    text = ("| stress, locked outage (20 episodes) | survival (95% CI) | steps | max ρ | vetoes |\n"
            "|---|---|---|---|---|\n")
    for c in (c for c in HEADLINE if c in st):
        s = st[c]
        lo, hi = s["survival_ci95"]
        text += (f"| `{c}` | {s['survived']}/{s['n']} ({lo:.0%}–{hi:.0%}) | "
                 f"{s['steps']['mean']:.1f} ± {s['steps']['ci95'] or 0:.1f} | "
                 f"{s['max_rho']['mean']:.3f} | {s['vetoes']['mean']:.1f} |\n")
    commit = doc["versions"].get("git", "?")
    return text + f"\n_Generated by eval/paper.py at commit `{commit}`; all tables in docs/RESULTS.md._\n"


def update_readme(readme: Path, doc: dict[str, Any]) -> None:
    """Replace the README's headline block (between its markers) with the measured one."""
    text = readme.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{readme} has no {START} … {END} block to update")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(head + START + "\n" + headline_markdown(doc) + END + tail)


def _run_text(doc: dict[str, Any]) -> str:
    engine = doc.get("engine", f"local pool of {doc['workers']} workers")
    return f"{doc['wall_s']:.0f} s wall time on the {engine}, {os.cpu_count()} cores here"


def results_markdown(doc: dict[str, Any], tables_md: str, figure_dir: Path,
                     doc_path: Path) -> str:
    """The whole document; copies the figures into ``figures/`` beside it."""
    fig_out = doc_path.parent / "figures"
    fig_out.mkdir(parents=True, exist_ok=True)
    for name in doc["figures"]:
        shutil.copyfile(figure_dir / name, fig_out / name)
    v = doc["versions"]
    scen_rows = "".join(
        f"| `{name}` | `{get_scenario(name).grid}` | {get_scenario(name).description} |\n"
        for name in doc["summaries"])
    head = (
        "# Results: the paper's section VI, measured by hierzoo\n\n"
        "_Generated by `python eval/paper.py"
        f"{' --quick' if doc['quick'] else ''} --results-md {doc_path}` at commit "
        f"`{v.get('git', '?')}`"
        + (f" (read again from its records at `{doc['rewritten_at']}` by `--rewrite`)"
           if doc.get("rewritten_at") else "")
        + "; do not edit by hand._\n\n"
        f"Run: {_run_text(doc)}; grid2op {v['grid2op']}, lightsim2grid {v['lightsim2grid']}, "
        f"pettingzoo {v['pettingzoo']}, torch {v['torch']}, Python {v['python']}. Seeds: base "
        f"{doc['seeds']['base']}, {doc['seeds']['rule']}. Each cell is the mean ± the 95% "
        "Student-t half-width over the scenario's episodes; survival carries a 95% Wilson "
        "interval; 'in CI' says whether the paper's number lies inside ours.\n\n"
        "| scenario | grid | episodes |\n|---|---|---|\n" + scen_rows + "\n"
    )
    if doc["quick"]:
        head += "**This is a `--quick` run (one 10-step episode per row): its numbers mean nothing.**\n\n"
    figs = "".join(f"![{n}](figures/{n})\n" for n in doc["figures"])
    return (head + "## Headline\n\n" + headline_markdown(doc) +
            "\n## Reading\n\n" + reading(doc["summaries"], doc["tables"], doc["records"]) +
            "\n## Tables\n\n" + tables_md + "## Figures\n\n" + figs + INTERACTIVE)


#: How to see these results, and chosen rows' episodes step by step, in one HTML page.
INTERACTIVE = (
    "\n## Interactive report\n\n"
    "One self-contained HTML page of this run (summaries, paired comparisons, survival and "
    "max-ρ plots; the traced rows' episodes step by step, grid drawn, controllers side by "
    "side). It is not committed: plotly.js inlined makes any such page about 5 MB. Make it "
    "with:\n\n```bash\n"
    "python eval/paper.py --out paper --trace paper/traces --trace-rows "
    "hier+safer@stress,expert+shield@stress\n"
    "python eval/report.py paper/paper.json --html paper/report.html\n```\n")
