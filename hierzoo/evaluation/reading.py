"""RESULTS.md's reading, for a person: the paper's claims first, then one sentence per table.

Every sentence is computed from a run's summaries and records. A claim is the paper's own
sentence about its Tables I–VI, checked against what hierzoo measured on the same episodes
(paired where two controllers are compared); it holds or it does not. Each table then gets
one sentence in table order, with ties collapsed ("no shield differs from `simulate`").
"""

from __future__ import annotations

from typing import Any

from hierzoo.evaluation.report import (
    PRINTED_RHO_TOL,
    agrees,
    excludes_zero,
    paired_metric,
    paired_survival,
)

Summaries = dict[str, dict[str, dict[str, Any]]]
Records = dict[str, dict[str, list[dict[str, Any]]]]
Claim = tuple[bool, str]
ROMAN = {"I": 1, "V": 5, "X": 10, "L": 50}


def table_order(number: str) -> int:
    """The value of a Roman table number (``XIV`` → 14)."""
    values = [ROMAN[c] for c in number]
    return sum(-v if i + 1 < len(values) and v < values[i + 1] else v
               for i, v in enumerate(values))


def _survived(s: dict[str, Any]) -> str:
    return f"{s['survived']}/{s['n']}"


def _mean(stat: dict[str, Any], digits: int) -> str:
    return "–" if stat["mean"] is None else f"{stat['mean']:.{digits}f}"


def _paired(p: dict[str, Any], digits: int, unit: str = "") -> str:
    return f"{p['diff']:+.{digits}f} ± {p['ci95']:.{digits}f}{unit}"


def _points(p: dict[str, Any]) -> str:
    """A paired survival difference in points of survival rate."""
    return f"{100 * p['diff']:+.0f} ± {100 * p['ci95']:.0f} points"


def _grouped(scen: dict[str, dict[str, Any]], controllers: list[str]) -> str:
    """Survival of ``controllers``, best first, those with the same count named together."""
    by: dict[tuple[int, int], list[str]] = {}
    for c in controllers:
        by.setdefault((scen[c]["survived"], scen[c]["n"]), []).append(f"`{c}`")
    if len(by) == 1:
        return f"every row survives {_survived(scen[controllers[0]])}"
    return "; ".join(f"{', '.join(names)} {k}/{n}" for (k, n), names
                     in sorted(by.items(), key=lambda kv: -kv[0][0] / max(kv[0][1], 1)))


# ----- the paper's claims ----------------------------------------------------------------------
def _paper_value(tables: list[dict], number: str, controller: str, metric: str) -> float | None:
    for t in (t for t in tables if t["number"] == number and metric in t["columns"]):
        for row in (r for r in t["rows"] if r["controller"] == controller and r["paper"]):
            return row["paper"][t["columns"].index(metric)]
    return None


def paper_claims(summaries: Summaries, tables: list[dict], records: Records) -> list[Claim]:
    """The paper's sentences about its Tables I–VI that this run can check, in table order,
    each with whether it holds here (a comparison holds when its paired interval on the same
    episodes excludes zero in the paper's direction)."""
    found: list[tuple[int, Claim]] = []
    numbers = {t["number"] for t in tables}

    def have(number: str, scenario: str, *controllers: str) -> bool:
        """Whether the run played the paper's table and these controllers on its scenario."""
        return number in numbers and set(controllers) <= set(records.get(scenario, {}))

    def claim(number: str | None, holds: bool, text: str) -> None:
        where = f"Table {number}" if number else "Key insights"
        found.append((table_order(number) if number else 99, (holds, f"{where}: {text}")))

    def paper(number: str, controller: str, metric: str) -> str:
        value = _paper_value(tables, number, controller, metric)
        return "–" if value is None else f"{value:g}"

    def compare(number: str, scenario: str, a: str, b: str, metric: str, sign: int,
                what: str, digits: int, unit: str = "") -> None:
        """``a`` against ``b`` on the same episodes: holds when the paired difference
        excludes zero with ``sign`` (-1: ``a`` is lower)."""
        if have(number, scenario, a, b):
            p = paired_metric(records[scenario][a], records[scenario][b], lambda r: r[metric])
            sa, sb = summaries[scenario][a][metric], summaries[scenario][b][metric]
            claim(number, excludes_zero(p) and sign * p["diff"] > 0, (
                f"{what} (paper {paper(number, b, metric)} → {paper(number, a, metric)}{unit});"
                f" here {_mean(sb, digits)} → {_mean(sa, digits)}, a paired difference of "
                f"{_paired(p, digits, unit)}."))

    def full(number: str, scenario: str, ctrl: str, what: str) -> None:
        if have(number, scenario, ctrl):
            s = summaries[scenario][ctrl]
            claim(number, s["survived"] == s["n"], f"{what} (paper {paper(number, ctrl, 'steps')}"
                  f" steps); here {_survived(s)}, {_mean(s['steps'], 1)} steps.")

    st, ic = summaries.get("stress", {}), summaries.get("icaps", {})
    compare("I", "nominal", "flat+simulate", "flat", "max_rho", -1,
            "the shield lowers flat RL's peak loading on nominal", 3)
    if have("II", "stress", "flat"):
        s, value = st["flat"], _paper_value(tables, "II", "flat", "steps") or 0.0
        early = s["steps"]["mean"] is not None and (
            s["steps"]["mean"] - (s["steps"]["ci95"] or 0.0) <= value)
        claim("II", early, f"flat RL fails early under stress (paper {value:g} steps); here "
              f"{_mean(s['steps'], 1)} steps, {_survived(s)} survive.")
    compare("II", "stress", "flat+simulate", "flat", "steps", 1,
            "the shield lengthens flat RL's episodes under stress", 1, " steps")
    full("II", "stress", "hier+simulate", "hierarchical + shield survives every stress episode, "
         "its outage locked throughout")
    compare("II", "stress", "hier+simulate", "flat+simulate", "max_rho", -1,
            "hierarchical + shield keeps a lower peak loading than shielded flat RL under "
            "stress", 3)
    full("III", "stress", "hier+cbf", "hierarchical + CBF survives every stress episode")
    if have("III", "stress", "hier+cbf"):
        v = st["hier+cbf"]["vetoes"]
        claim("III", v["mean"] == 0, "the CBF filter needs no veto under stress (paper "
              f"{paper('III', 'hier+cbf', 'vetoes')}); here {_mean(v, 2)} vetoes an episode.")
    if have("IV", "unseen", "hier+simulate"):
        s = summaries["unseen"]["hier+simulate"]
        value = _paper_value(tables, "IV", "hier+simulate", "steps") or 0.0
        near = s["steps"]["mean"] is not None and (
            s["steps"]["mean"] + (s["steps"]["ci95"] or 0.0) >= value)
        claim("IV", near, "hierarchical + shield keeps near-full episodes zero-shot on the "
              f"unseen variant (paper {value:g} steps); here {_mean(s['steps'], 1)} steps, "
              f"{_survived(s)} survive.")
    full("V", "icaps", "hier+simulate", "hierarchical + shield survives every ICAPS episode "
         "zero-shot, opponent on")
    ablation = [r["controller"] for t in tables if t["number"] == "VI" for r in t["rows"]]
    if "hier+cbf" in ablation and have("VI", "icaps", *ablation):
        rho = {c: ic[c]["max_rho"]["mean"] for c in ablation}
        lowest = min(rho, key=lambda c: (rho[c] is None, rho[c]))
        claim("VI", rho["hier+cbf"] is not None
              and rho["hier+cbf"] <= rho[lowest] + PRINTED_RHO_TOL, (
                  "hierarchy + CBF has the lowest peak loading of the ICAPS ablation (paper "
                  f"{paper('VI', 'hier+cbf', 'max_rho')}); here "
                  + ", ".join(f"`{c}` {_mean(ic[c]['max_rho'], 3)}" for c in ablation) + "."))
    if have("II", "stress", "hier+simulate", "random+simulate"):
        p = paired_survival(records["stress"]["hier+simulate"], records["stress"]["random+simulate"])
        claim(None, excludes_zero(p) and p["diff"] > 0, (
            "hierarchy with the shield beats safety alone (random + shield) under stress; here "
            f"{_survived(st['hier+simulate'])} against {_survived(st['random+simulate'])}, "
            + ("the same episodes." if p["gained"] == p["lost"] == 0
               else f"{_points(p)} on the same episodes.")))
    return [c for _order, c in sorted(found, key=lambda f: f[0])]


def numbers_in_ci(summaries: Summaries, tables: list[dict]) -> tuple[int, int]:
    """(paper numbers inside hierzoo's 95% interval, paper numbers measured)."""
    inside = total = 0
    for t in tables:
        for row in t["rows"]:
            for metric, value in zip(t["columns"], row["paper"], strict=False):
                ok = agrees(summaries[t["scenario"]][row["controller"]], metric, value)
                if ok is not None:
                    total, inside = total + 1, inside + ok
    return inside, total


# ----- one sentence per table ------------------------------------------------------------------
def paper_table_sentence(t: dict, summaries: Summaries) -> str:
    scen = summaries[t["scenario"]]
    inside, total = numbers_in_ci(summaries, [t])
    return (f"Table {t['number']} ({t['scenario']}): {inside} of the paper's {total} numbers "
            f"inside hierzoo's interval; {_grouped(scen, [r['controller'] for r in t['rows']])}.")


def rows_sentence(t: dict, summaries: Summaries) -> str:
    scen = summaries[t["scenario"]]
    return (f"Table {t['number']} ({t['scenario']}), beyond the paper: "
            f"{_grouped(scen, [r['controller'] for r in t['rows']])}.")


def shield_grid_sentence(t: dict, summaries: Summaries, records: Records) -> str:
    """Each shield against the table's reference shield on the same episodes: those whose
    paired survival interval excludes zero by name, the rest collapsed; the slowest shield's
    wall time per step (the tables show power flows only)."""
    ref, scen, recs = t["against"], summaries[t["scenario"]], records[t["scenario"]]
    separated, ties, noise = [], 0, 0
    for ctrl in (r["controller"] for r in t["rows"]):
        planner, shield = ctrl.split("+")
        if shield == ref or f"{planner}+{ref}" not in recs:
            continue
        p = paired_survival(recs[ctrl], recs[f"{planner}+{ref}"])
        if excludes_zero(p):
            separated.append(f"`{ctrl}` {_points(p)}")
        elif p["gained"] == p["lost"] == 0:
            ties += 1
        else:
            noise += 1
    n = scen[t["rows"][0]["controller"]]["n"]
    if not separated:
        verdict = f"no shield differs from `{ref}` on {t['scenario']}" + (
            f" beyond the noise of {n} paired episodes" if noise else " in a single episode")
    else:
        verdict = (f"against `{ref}` on the same episodes, {', '.join(separated)}; no other "
                   f"shield differs" + (f" beyond the noise of {n} episodes" if noise else ""))
    slow = max((r["controller"] for r in t["rows"]), key=lambda c: scen[c]["wall_ms_per_step"])
    base = f"{slow.split('+')[0]}+{ref}"
    cost = (f"; the slowest, `{slow}`, takes {scen[slow]['wall_ms_per_step']:.0f} ms a step "
            f"against `{base}`'s {scen[base]['wall_ms_per_step']:.0f}"
            if base in scen and slow != base else "")
    return f"Table {t['number']} ({t['scenario']}): {verdict}{cost}."


def versus_sentence(t: dict, summaries: Summaries, records: Records) -> str:
    """The table's first row against each operator on the same episodes: survival (ties
    collapsed) and peak loading (only differences whose interval excludes zero)."""
    scen, recs = summaries[t["scenario"]], records[t["scenario"]]
    first = t["rows"][0]["controller"]
    tied, apart, rho_apart = [], [], []
    for other in t["versus"]:
        p = paired_survival(recs[first], recs[other])
        if p["gained"] == p["lost"] == 0:
            tied.append(f"`{other}`")
        else:
            apart.append(f"{_points(p)} against `{other}` ({_survived(scen[other])}"
                         f"{', beyond the noise' if excludes_zero(p) else ', within the noise'})")
        rho = paired_metric(recs[first], recs[other], lambda r: r["max_rho"])
        if excludes_zero(rho):
            rho_apart.append(f"`{other}`'s by {_paired(rho, 3)}")
    parts = ([f"ties {' and '.join(tied)} on every episode"] if tied else []) + apart
    peak = (f"; its peak loading differs from {', '.join(rho_apart)}" if rho_apart
            else "; its peak loading is within the noise of each")
    return (f"Table {t['number']} ({t['scenario']}): `{first}` survives {_survived(scen[first])} "
            f"at {scen[first]['simulations_per_step']:.2f} flows a step and "
            + "; ".join(parts) + peak + ".")


def zones_sentence(t: dict, summaries: Summaries, records: Records) -> str:
    """Each zonal form of a controller (``@2``, ``@areas``, ``@areas,judge`` …) against the
    same controller as one planner, paired on the same episodes."""
    scen, recs = summaries[t["scenario"]], records[t["scenario"]]
    by: dict[str, dict[str, str]] = {}
    for ctrl in (r["controller"] for r in t["rows"]):
        base, _, zonal = ctrl.partition("@")
        by.setdefault(base, {})[zonal] = ctrl
    changes, same = [], []
    for base, forms in by.items():
        if "" not in forms or len(forms) < 2:
            continue
        more = [k for k in forms if k]
        paired = {k: paired_survival(recs[forms[k]], recs[forms[""]]) for k in more}
        text = f"`{base}` {_survived(scen[forms['']])} → " + ", ".join(
            f"{_survived(scen[forms[k]])} (@{k}, {100 * paired[k]['diff']:+.0f} ± "
            f"{100 * paired[k]['ci95']:.0f} points)" for k in more)
        (changes if any(excludes_zero(p) for p in paired.values()) else same).append(text)
    verdict = (f"zonal planners change the survival of {'; '.join(changes)} beyond the "
               "noise" if changes else "zonal planners change no controller's survival "
               "beyond the noise")
    listed = f" ({'; '.join(same)})" if same else ""
    ref = f"; do-nothing survives {_survived(scen['donothing'])}" if "donothing" in scen else ""
    return f"Table {t['number']} ({t['scenario']}): {verdict}{listed}{ref}."


def table_sentence(t: dict, summaries: Summaries, records: Records) -> str:
    if t.get("against"):
        return shield_grid_sentence(t, summaries, records)
    if t.get("versus"):
        return versus_sentence(t, summaries, records)
    if any("@" in r["controller"] for r in t["rows"]):
        return zones_sentence(t, summaries, records)
    if any(r["paper"] for r in t["rows"]):
        return paper_table_sentence(t, summaries)
    return rows_sentence(t, summaries)


def reading(summaries: Summaries, tables: list[dict], records: Records) -> str:
    """The paper's claims (which hold, which do not), then one sentence per table."""
    claims = paper_claims(summaries, tables, records)
    inside, total = numbers_in_ci(summaries, tables)
    held = [text for ok, text in claims if ok]
    text = (f"**The paper's claims.** {len(held)} of the {len(claims)} checked here hold; of "
            f"its {total} numbers in Tables I–VI, {inside} lie inside hierzoo's 95% interval "
            "(max ρ within 0.005; rewards are hierzoo's MarginReward, which grows with the "
            "number of lines).\n\n")
    text += "".join(f"- {'Holds' if ok else 'Does not hold'}. {claim}\n" for ok, claim in
                    sorted(claims, key=lambda c: not c[0]))
    text += "\n**Table by table.**\n\n"
    text += "".join(f"- {table_sentence(t, summaries, records)}\n"
                    for t in sorted(tables, key=lambda t: table_order(t["number"])))
    return text
