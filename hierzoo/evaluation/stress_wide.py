"""The wide stress set: 100 locked single and double outages at start points training never plays.

``stress`` (20 cases) gives Wilson intervals about 40 points wide: two planners 10 points
apart cannot be told apart on it. This scan builds a larger set on ``l2rpn_case14_sandbox``
with the same rule as ``stress`` (do-nothing is the only controller looked at), at start
offsets that are in no other scenario and outside the window (``START_JITTER``) in which
``train/ppo.py`` moves the training pool's outage starts, so no training episode ever plays
a wide case's (chronic, start) point with an outage:

1. Singles: every (chronic, start, line) of :data:`WIDE_STARTS` with the line locked out.
2. Doubles: at each (chronic, start), :data:`PAIRS_PER_POINT` pairs of lines drawn by a
   seeded generator among the lines whose single outage is feasible and trips nothing.
3. A case is eligible as for ``stress``: do-nothing ends in game over, or its max ρ exceeds
   that of the same point without outage. :data:`N_SINGLE` singles and :data:`N_DOUBLE`
   doubles are chosen by :func:`hierzoo.evaluation.stress_selection.choose_eval_cases`
   (round robin over chronics, least used line or pair first).

    python eval/find_stress_cases.py --wide     # writes hierzoo/data/stress_wide.json (a few minutes)
"""

from __future__ import annotations

import json
from collections import Counter
from itertools import combinations
from pathlib import Path
from typing import Any

import grid2op
import lightsim2grid
import numpy as np
from tqdm import tqdm

from hierzoo.data import STRESS_WIDE, data_dir
from hierzoo.evaluation.stress_selection import (
    choose_eval_cases,
    chronic_names,
    endangering_cases,
    run_do_nothing,
    write_json_atomically,
)
from hierzoo.grid.grids import make_grid_env
from hierzoo.grid.outages import InfeasibleOutageError, OutageCascadeError, reset_with_outage

GRID = "l2rpn_case14_sandbox"
#: Start offsets of no other scenario (nominal 0..324 by 36, unseen 18..342 by 54, stress
#: 48, 144, 240, 336) and more than 24 steps from every stress start (the pool's jitter).
WIDE_STARTS = (9, 96, 114, 192, 204, 276, 300, 370)
#: train/ppo.py moves a pool outage's start by at most this many steps (its START_JITTER).
START_GAP = 24
PAIRS_PER_POINT = 12
N_SINGLE = 70
N_DOUBLE = 30
EPISODE_STEPS = 200
SELECTION = (
    "Eligible as for stress: do-nothing ends in game over, or its max rho exceeds that of "
    "the same (chronic, start) without outage. N_SINGLE singles and N_DOUBLE doubles (pairs "
    "drawn with the seed among the lines whose single outage is feasible and trips nothing, "
    "PAIRS_PER_POINT per point) are chosen by the stress rule: round robin over chronics, "
    "least used line (pair) first, then least used start, then the lowest ids."
)


def case_id(chronic: str, start: int, lines: list[int]) -> str:
    """``0000@96/L3`` for a single outage, ``0000@96/L3+L7`` for a double."""
    return f"{chronic}@{start}/" + "+".join(f"L{line}" for line in lines)


def _run(env: Any, lines: list[int], opts: dict, head: dict) -> tuple[str, dict]:
    """('feasible' | 'cascading' | 'infeasible', the case with do-nothing's result)."""
    try:
        obs = reset_with_outage(env, lines, opts)
    except OutageCascadeError as exc:
        return "cascading", {**head, "tripped_at_reset": exc.tripped}
    except InfeasibleOutageError as exc:
        return "infeasible", {**head, "reason": str(exc)[:200]}
    assert np.flatnonzero(~obs.line_status).tolist() == lines, head["id"]
    return "feasible", {**head, **run_do_nothing(env, obs)}


def scan_wide(seed: int = 0) -> dict[str, Any]:
    """Singles and sampled doubles at every wide (chronic, start), sorted by outcome."""
    env = make_grid_env(GRID, seed=seed, locked_outages=True)
    names = chronic_names(env)
    rng = np.random.default_rng(seed)
    out: dict[str, list[dict]] = {"feasible": [], "cascading": [], "infeasible": [],
                                  "nominal": []}
    points = [(c, s) for c in range(len(names)) for s in WIDE_STARTS]
    for c, start in tqdm(points, desc="wide stress points", unit="point"):
        opts = {"time serie id": c, "init ts": start, "max step": EPISODE_STEPS}
        obs = reset_with_outage(env, [], opts)
        out["nominal"].append({"chronic": names[c], "chronic_index": c, "start": start,
                               **run_do_nothing(env, obs)})
        clean = []
        for line in range(env.n_line):
            head = {"id": case_id(names[c], start, [line]), "chronic": names[c],
                    "chronic_index": c, "start": start, "line": line, "lines": [line]}
            kind, case = _run(env, [line], opts, head)
            out[kind].append(case)
            clean += [line] if kind == "feasible" else []
        pairs = list(combinations(clean, 2))
        for i in sorted(rng.choice(len(pairs), min(PAIRS_PER_POINT, len(pairs)), replace=False)):
            lines = list(pairs[i])
            head = {"id": case_id(names[c], start, lines), "chronic": names[c],
                    "chronic_index": c, "start": start, "line": lines[0], "lines": lines}
            kind, case = _run(env, lines, opts, head)
            out[kind].append(case)
    env.close()
    out["chronics"] = names  # type: ignore[assignment]
    return out


def choose(cases: list[dict], n_single: int, n_double: int) -> list[str]:
    """Ids of the wide set, singles then doubles, each by the stress selection rule."""
    singles = [k for k in cases if len(k["lines"]) == 1]
    # a double's "line" for the least-used-first rule is the pair, encoded as one key
    doubles = [{**k, "line": k["lines"][0] * 100 + k["lines"][1]} for k in cases
               if len(k["lines"]) == 2]
    return choose_eval_cases(singles, n_single) + choose_eval_cases(doubles, n_double)


def build(seed: int = 0, out: Path | None = None) -> dict[str, Any]:
    """Scan, choose and write the wide set (by default over the shipped one, which the
    ``stress_wide`` scenario reads); returns the summary."""
    out = out or data_dir() / STRESS_WIDE
    scanned = scan_wide(seed)
    cases = endangering_cases(scanned)
    chosen = set(choose(cases, N_SINGLE, N_DOUBLE))
    eval_ids = [k["id"] for k in cases if k["id"] in chosen]
    for k in cases:
        k["eval"] = k["id"] in chosen
    ev = [k for k in cases if k["eval"]]

    def stats(ks: list[dict]) -> dict[str, Any]:
        return {"n": len(ks), "do_nothing_game_over": sum(k["do_nothing_game_over"] for k in ks),
                "do_nothing_survived": sum(not k["do_nothing_game_over"] for k in ks),
                "do_nothing_mean_steps": round(float(np.mean([k["do_nothing_steps"] for k in ks])),
                                               2) if ks else None}

    summary = {
        "scanned": sum(len(scanned[k]) for k in ("feasible", "cascading", "infeasible")),
        "feasible": len(scanned["feasible"]), "cascading_at_reset": len(scanned["cascading"]),
        "infeasible": len(scanned["infeasible"]), "endangering": stats(cases),
        "eval": stats(ev), "eval_single": stats([k for k in ev if len(k["lines"]) == 1]),
        "eval_double": stats([k for k in ev if len(k["lines"]) == 2]),
        "eval_chronics": dict(sorted(Counter(k["chronic"] for k in ev).items())),
        "eval_distinct_lines": len({li for k in ev for li in k["lines"]}),
    }
    data = {
        "grid": GRID, "grid2op": grid2op.__version__, "lightsim2grid": lightsim2grid.__version__,
        "seed": seed, "episode_steps": EPISODE_STEPS, "starts": list(WIDE_STARTS),
        "pairs_per_point": PAIRS_PER_POINT, "chronics": scanned["chronics"],
        "outage": "one or two lines, locked for the whole episode "
                  "(hierzoo.grid.outages.reset_with_outage)",
        "selection": SELECTION,
        "summary": summary, "eval_ids": eval_ids, "cases": cases,
        "cascading": scanned["cascading"], "infeasible": scanned["infeasible"],
        "nominal": scanned["nominal"],
    }
    write_json_atomically(data, out)
    print(json.dumps(summary, indent=1))
    print(f"wrote {out}")
    return summary
