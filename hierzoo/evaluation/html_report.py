"""One self-contained HTML page of evaluation results and episode traces.

``python eval/report.py RESULTS.json... --html report.html`` (:func:`build_html`): the
summary of each controller × scenario with its 95% intervals and the paired comparisons
(:mod:`hierzoo.evaluation.report`'s functions), survival curves and max-ρ distributions
(plotly: hover, click a legend entry to hide a curve), and for every traced episode a view:
max ρ over time with each action, veto and replacement marked, the grid at the step of a
slider (grid2op's own ``grid_layout`` of the substations, lines coloured by ρ, the outage
and the acting substations shown), the step's proposal, verdict and action as text, and
every controller traced on that episode side by side. plotly.js and all data are inlined:
the page opens offline and requests nothing from any server.
"""

from __future__ import annotations

import html
import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import plotly.graph_objects as go
from plotly.offline import get_plotlyjs

from hierzoo.atomic import atomic_write
from hierzoo.evaluation import report
from hierzoo.evaluation.trace import load_traces, traces_of

ASSETS = Path(__file__).with_name("html_report.js")


def _read_results(paths: Sequence[Path]) -> list[tuple[str, str, list[dict[str, Any]], Path | None]]:
    """(scenario, controller, records, trace directory) of every results file
    (:func:`~hierzoo.evaluation.report.read_results`)."""
    return [(scen, ctrl, records, traces_of(p, doc))
            for scen, ctrl, records, doc, p in report.read_results(paths)]


def _summary_table(groups: dict[str, dict[str, list[dict[str, Any]]]]) -> str:
    head = ("scenario", "controller", "n", "survival (95% CI)", "steps", "max ρ", "min margin",
            "vetoes", "replaced", "flows/step", "failures")
    rows = []
    for scen, ctrl in ((s, c) for s in sorted(groups) for c in sorted(groups[s])):
        s = report.summarize(groups[scen][ctrl])
        lo, hi = s["survival_ci95"]
        cells = [scen, ctrl, s["n"], f"{s['survival_rate']:.0%} ({s['survived']}/{s['n']}; "
                 f"{lo:.0%}–{hi:.0%})", report.mean_ci_text(s["steps"], 1),
                 report.mean_ci_text(s["max_rho"], 3), report.mean_ci_text(s["min_margin"], 3),
                 report.mean_ci_text(s["vetoes"], 1), report.mean_ci_text(s["replaced"], 1),
                 f"{s['simulations_per_step']:.2f}",
                 ", ".join(f"{k} {v}" for k, v in sorted(s["failure_modes"].items()))]
        rows.append(cells)
    return _table(head, rows)


def _paired_table(groups: dict[str, dict[str, list[dict[str, Any]]]]) -> str:
    head = ("scenario", "A", "B", "episodes", "survival A − B (95%)", "only A / only B survive",
            "max ρ A − B (95%)", "interval leaves out 0")
    rows = []
    for scen in sorted(groups):
        for a, b in itertools.combinations(sorted(groups[scen]), 2):
            ps = report.paired_survival(groups[scen][a], groups[scen][b])
            pm = report.paired_metric(groups[scen][a], groups[scen][b], lambda r: r["max_rho"])
            rows.append([scen, a, b, ps["n"], f"{ps['diff']:+.2f} ± {ps['ci95']:.2f}",
                         f"{ps['gained']} / {ps['lost']}", f"{pm['diff']:+.3f} ± {pm['ci95']:.3f}",
                         ", ".join(n for n, p in (("survival", ps), ("max ρ", pm))
                                   if report.excludes_zero(p)) or "neither"])
    if not rows:
        return "<p>One controller per scenario: nothing to pair.</p>"
    return _table(head, rows)


def _table(head: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    th = "".join(f"<th>{html.escape(str(h))}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _figures(groups: dict[str, dict[str, list[dict[str, Any]]]],
             max_steps: dict[str, int]) -> list[tuple[str, go.Figure]]:
    """Per scenario: survival curves and max-ρ distributions (initial ρ beside)."""
    out = []
    for scen in sorted(groups):
        surv = go.Figure(layout=dict(title=f"{scen}: episodes alive", height=360,
                                     xaxis_title="step", yaxis_title="fraction alive",
                                     yaxis_range=[0, 1.05]))
        dist = go.Figure(layout=dict(title=f"{scen}: episode max ρ (○ initial ρ)", height=360,
                                     yaxis_title="max ρ", boxmode="group"))
        for ctrl in sorted(groups[scen]):
            recs = groups[scen][ctrl]
            curve = report.survival_curve(recs, max_steps[scen])
            surv.add_trace(go.Scatter(x=list(range(len(curve))), y=curve, name=ctrl,
                                      mode="lines", line_shape="hv"))
            dist.add_trace(go.Box(y=[r["max_rho"] for r in recs], name=ctrl, boxpoints="all",
                                  jitter=0.4, text=[f"episode {r['episode']}: {r['failure_mode']}"
                                                    for r in recs], legendgroup=ctrl))
            dist.add_trace(go.Scatter(x=[ctrl] * len(recs), y=[r["initial_rho"] for r in recs],
                                      mode="markers", marker_symbol="circle-open",
                                      name=f"{ctrl} initial ρ", legendgroup=ctrl))
        out += [(f"survival-{scen}", surv), (f"maxrho-{scen}", dist)]
    return out


def _run_data(trace: dict[str, Any]) -> dict[str, Any]:
    """One traced episode of one controller, compact for the page's script."""
    h, steps, end = trace["header"], trace["steps"], trace["end"]
    init = h.get("initial") or {}
    states = [init] + steps
    return {
        "controller": h["controller"], "failure_mode": end["failure_mode"],
        "first_trip": end["first_trip"], "steps": len(steps),
        "max_rho": [s.get("max_rho") for s in states],
        "rho": [_rounded(s.get("rho")) for s in states],
        "status": [s.get("line_status") for s in states],
        "overflow": [s.get("overflow") for s in states],
        "decision": [None] + [s["verdict"]["decision"] for s in steps],
        "kind": [None] + [s["action"]["kind"] for s in steps],
        "acting": [[]] + [s["action"]["substations"] for s in steps],
        "text": [_start_text(h)] + [_step_text(s) for s in steps],
    }


def _rounded(xs: list[float] | None) -> list[float] | None:
    return None if xs is None else [round(x, 3) for x in xs]


def _start_text(h: dict[str, Any]) -> str:
    return (f"episode {h['episode']} (chronic {h['chronic']}, start {h['start']}, seed "
            f"{h['seed']}); outage line {h['outage_line']}; shield {h['shield']}; "
            f"{h['mode']} planners {', '.join(h['planners'])}.\nThe state before the first action.")


def _step_text(s: dict[str, Any]) -> str:
    lines = []
    for p in s["planners"]:
        top = "; top " + ", ".join(f"{c} {q:.2f}" for c, q in p["top"]) if p.get("top") else ""
        lines.append(f"{p['agent']} chose {p['choice']}{top}")
    pr, v = s["proposal"], s["verdict"]
    rho = "–" if pr["predicted_rho"] is None else f"{pr['predicted_rho']:.3f}"
    lines.append(f"proposal: {pr['kind']} (target {pr['target']}), predicted max ρ {rho}, "
                 f"{pr['flows'] + v['flows'] + s['planner_flows']} power flows")
    lines.append(f"shield: {v['decision']}" + (f" ({v['reason']})" if v["reason"] else "")
                 + (f"; FAILED: {v['failure']}" if v["failure"] else ""))
    lines.append(f"reward {s['reward']:.2f}" + (f"; tripped lines {s['tripped']}" if s["tripped"] else "")
                 + ("; GAME OVER" if s["game_over"] else ""))
    lines.append("executed (grid2op): " + s["action"]["text"])
    return "\n".join(lines)


def _episode_data(traces: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Traced episodes grouped by (scenario, episode): every controller's run side by side."""
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for t in traces:
        h = t["header"]
        if "line_names" in h:  # a trace of an infeasible case holds no step
            groups.setdefault((h["scenario"], h["episode"]), []).append(t)
    out = []
    for (scen, ep), ts in sorted(groups.items()):
        h = ts[0]["header"]
        out.append({
            "id": f"ep-{scen}-{ep}", "scenario": scen, "episode": ep, "grid": h["grid"],
            "outage_line": h["outage_line"], "line_names": h["line_names"],
            "sub_names": h["sub_names"], "line_or": h["line_or_sub"], "line_ex": h["line_ex_sub"],
            "layout": substation_positions(h),
            "runs": [_run_data(t) for t in sorted(ts, key=lambda t: t["header"]["controller"])],
        })
    return out


def substation_positions(header: dict[str, Any]) -> list[list[float]]:
    """grid2op's ``grid_layout`` of each substation; for a grid that ships none (or misses a
    substation), a spring layout of its lines, seeded (the same drawing every time)."""
    layout = header.get("grid_layout") or {}
    names = header["sub_names"]
    if all(n in layout for n in names):
        return [list(layout[n]) for n in names]
    import networkx as nx

    graph = nx.Graph()
    graph.add_nodes_from(range(len(names)))
    graph.add_edges_from(zip(header["line_or_sub"], header["line_ex_sub"], strict=True))
    pos = nx.spring_layout(graph, seed=0)
    return [[round(float(pos[s][0]) * 500, 1), round(float(pos[s][1]) * 500, 1)]
            for s in range(len(names))]


def _script_json(data: Any) -> str:
    """JSON safe inside a <script> element."""
    return json.dumps(data, separators=(",", ":")).replace("</", "<\\/")


STYLE = """body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px}
th{background:#f0f0f0}.episode{border-top:2px solid #888;margin-top:2em}.cols{display:flex;gap:1em}
.col{flex:1;min-width:0}pre{white-space:pre-wrap;font-size:12px;background:#f7f7f7;padding:.5em;
max-height:22em;overflow:auto}.slider{width:60%}"""


def build_html(results: Sequence[Path], out: Path, trace_dirs: Sequence[Path] = ()) -> Path:
    """Write the page to ``out`` (a temporary file renamed); returns ``out``. Traces come
    from the directories the results name (``eval/evaluate.py --trace``) and ``trace_dirs``."""
    runs = _read_results(results)
    groups: dict[str, dict[str, list[dict[str, Any]]]] = {}
    max_steps: dict[str, int] = {}
    wanted: dict[Path, set[tuple[str, str]] | None] = {Path(d): None for d in trace_dirs}
    for scen, ctrl, records, tdir in runs:
        groups.setdefault(scen, {}).setdefault(ctrl, []).extend(records)
        max_steps[scen] = max([max_steps.get(scen, 0), *(r["max_steps"] for r in records)])
        if tdir is not None and wanted.get(tdir, set()) is not None:
            wanted.setdefault(tdir, set()).add((ctrl, scen))  # type: ignore[union-attr]
    traces, seen = [], set()
    for tdir, keep in wanted.items():
        for t in load_traces([tdir]):
            h = t["header"]
            key = (h["controller"], h["scenario"], h["episode"])
            if key not in seen and (keep is None or key[:2] in keep):
                seen.add(key)
                traces.append(t)
    figures = "".join(
        f'<div id="{name}" class="fig" data-figure="{html.escape(fig.to_json())}"></div>'
        for name, fig in _figures(groups, max_steps))
    episodes = _episode_data(traces)
    page = f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>hierzoo report</title>
<style>{STYLE}</style><script>{get_plotlyjs()}</script></head><body>
<h1>hierzoo evaluation report</h1>
<p>{len(results)} results files; {sum(len(e['runs']) for e in episodes)} traced runs of
{len(episodes)} episodes. Intervals are 95%: Wilson for survival, Student t for means, normal
for paired differences. Click a legend entry to hide its curve.</p>
<h2>Summary</h2>{_summary_table(groups)}
<h2>Paired comparisons (same episodes)</h2>{_paired_table(groups)}
<h2>Survival and max ρ</h2>{figures}
<h2>Traced episodes</h2>{'' if episodes else '<p>No traces: run eval/evaluate.py with --trace DIR.</p>'}
<div id="episodes"></div>
<script type="application/json" id="hz-episodes">{_script_json(episodes)}</script>
<script>{ASSETS.read_text(encoding="utf-8")}</script></body></html>"""
    out = Path(out)
    atomic_write(out, lambda fh: fh.write(page.encode("utf-8")), binary=True)
    return out
