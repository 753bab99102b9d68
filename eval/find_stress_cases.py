"""Find case14's stress cases: locked single-line outages that endanger the grid.

Scans every (chronic, start offset, line) of ``l2rpn_case14_sandbox`` with the line locked
out for a 200-step episode (:func:`hierzoo.grid.outages.reset_with_outage`) and runs do-nothing.
A case is kept ("endangering") if, under do-nothing, the episode ends in game over or max ρ
reaches 1 at some step (the first observation included). Outages that make reset itself
fail (islanding) are infeasible and listed apart: they say nothing about a controller.
Outages that trip other lines already at reset (overflow protection, so the first
observation has more than the one line out) are listed apart too, with do-nothing's result
on them: they are not single-line cases.

From the endangering cases a fixed set of evaluation cases is chosen deterministically
(see :func:`hierzoo.evaluation.stress_selection.choose_eval_cases`); the rest stay as a candidate pool for training.
The result is written atomically over the shipped ``hierzoo/data/stress_cases.json`` (the
package's data, :mod:`hierzoo.data`), which the ``stress`` scenario and training read.

    python eval/find_stress_cases.py            # full scan, about a minute on one core
    python eval/find_stress_cases.py --wide     # the wide set instead (hierzoo/evaluation/stress_wide.py)
    python eval/find_stress_cases.py --idf      # idf's stress and validation sets (hierzoo/evaluation/idf_stress.py)
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import argparse  # noqa: E402
import json  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import grid2op  # noqa: E402
import lightsim2grid  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hierzoo.data import IDF_STRESS, STRESS_CASES, STRESS_WIDE, data_dir  # noqa: E402
from hierzoo.evaluation.stress_selection import (  # noqa: E402
    SELECTION_RULE,
    choose_eval_cases,
    chronic_names,
    endangering_cases,
    is_eligible_for_eval,
    run_do_nothing,
    write_json_atomically,
)
from hierzoo.grid.grids import make_grid_env  # noqa: E402
from hierzoo.grid.outages import (  # noqa: E402
    InfeasibleOutageError,
    OutageCascadeError,
    reset_with_outage,
)

GRID = "l2rpn_case14_sandbox"
STARTS = (48, 144, 240, 336)
EPISODE_STEPS = 200
N_EVAL = 20


def scan(env: Any, starts: tuple[int, ...]) -> dict[str, list[dict]]:
    """Every (chronic, start, line), sorted into feasible / cascading / infeasible cases.

    Also runs do-nothing without any outage on every (chronic, start) ("nominal").
    """
    names = chronic_names(env)
    feasible: list[dict] = []
    cascading: list[dict] = []
    infeasible: list[dict] = []
    nominal: list[dict] = []
    grid = [(c, s, line) for c in range(len(names)) for s in starts for line in range(env.n_line)]
    for c, start in ((c, s) for c in range(len(names)) for s in starts):
        opts = {"time serie id": c, "init ts": start, "max step": EPISODE_STEPS}
        obs = reset_with_outage(env, [], opts)
        nominal.append(
            {"chronic": names[c], "chronic_index": c, "start": start, **run_do_nothing(env, obs)}
        )
    for c, start, line in tqdm(grid, desc="locked outages", unit="case"):
        opts = {"time serie id": c, "init ts": start, "max step": EPISODE_STEPS}
        head = {
            "id": f"{names[c]}@{start}/L{line}",
            "chronic": names[c],
            "chronic_index": c,
            "start": start,
            "line": line,
            "line_name": str(env.name_line[line]),
        }
        try:
            obs = reset_with_outage(env, [line], opts)
        except OutageCascadeError as exc:
            obs = reset_with_outage(env, [line], opts, allow_cascade=True)
            cascading.append({**head, "tripped_at_reset": exc.tripped, **run_do_nothing(env, obs)})
            continue
        except InfeasibleOutageError as exc:
            infeasible.append({**head, "reason": str(exc)[:200]})
            continue
        assert np.flatnonzero(~obs.line_status).tolist() == [line], head["id"]
        feasible.append({**head, **run_do_nothing(env, obs)})
    return {
        "feasible": feasible,
        "cascading": cascading,
        "infeasible": infeasible,
        "nominal": nominal,
    }


def summarize(cases: list[dict], eval_ids: list[str], scanned: dict[str, list[dict]]) -> dict:
    """Counts and do-nothing statistics, overall and on the evaluation set."""
    ev = [k for k in cases if k["id"] in set(eval_ids)]

    def stats(ks: list[dict]) -> dict[str, Any]:
        return {
            "n": len(ks),
            "do_nothing_game_over": sum(k["do_nothing_game_over"] for k in ks),
            "do_nothing_mean_steps": round(float(np.mean([k["do_nothing_steps"] for k in ks])), 2)
            if ks
            else None,
        }

    return {
        "scanned": sum(len(scanned[k]) for k in ("feasible", "cascading", "infeasible")),
        "feasible": len(scanned["feasible"]),
        "cascading_at_reset": stats(scanned["cascading"]),
        "infeasible": len(scanned["infeasible"]),
        "endangering": stats(cases),
        "eligible_for_eval": stats([k for k in cases if is_eligible_for_eval(k)]),
        "eval": {
            **stats(ev),
            "chronics": dict(sorted(Counter(k["chronic"] for k in ev).items())),
            "distinct_lines": len({k["line"] for k in ev}),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="where to write (default: the shipped "
                        f"hierzoo/data/{STRESS_CASES}, {STRESS_WIDE} with --wide, "
                        f"{IDF_STRESS} with --idf)")
    parser.add_argument("--n-eval", type=int, default=N_EVAL)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--wide", action="store_true", help=f"build {STRESS_WIDE}: "
                        "100 single and double outages at starts of no other scenario")
    parser.add_argument("--idf", action="store_true", help=f"build {IDF_STRESS}: locked "
                        "single and double outages on l2rpn_idf_2023 (idf_stress, idf_val)")
    args = parser.parse_args()
    if args.wide and args.idf:
        parser.error("--wide and --idf build different files: give one")
    if args.idf:
        from hierzoo.evaluation.idf_stress import build as build_idf

        build_idf(args.seed, args.out)
        return
    if args.wide:
        from hierzoo.evaluation.stress_wide import build

        build(args.seed, args.out)
        return
    out = args.out or data_dir() / STRESS_CASES

    env = make_grid_env(GRID, seed=args.seed, locked_outages=True)
    names = chronic_names(env)
    scanned = scan(env, STARTS)
    env.close()
    cases = endangering_cases(scanned)
    chosen = set(choose_eval_cases(cases, args.n_eval))
    eval_ids = [k["id"] for k in cases if k["id"] in chosen]  # in scan order
    for k in cases:
        k["eval"] = k["id"] in eval_ids
    summary = summarize(cases, eval_ids, scanned)
    data = {
        "grid": GRID,
        "grid2op": grid2op.__version__,
        "lightsim2grid": lightsim2grid.__version__,
        "seed": args.seed,
        "episode_steps": EPISODE_STEPS,
        "starts": list(STARTS),
        "chronics": names,
        "outage": "single line, locked for the whole episode (hierzoo.grid.outages.reset_with_outage)",
        "endangering": "under do-nothing: game over within episode_steps, or max rho >= 1 at "
        "some step (first observation included)",
        "do_nothing_steps": "env.step calls until done; episode_steps means the whole episode",
        "selection": SELECTION_RULE,
        "summary": summary,
        "eval_ids": eval_ids,
        "pool": "cases with eval=false: endangering too, free for training",
        "cases": cases,
        "cascading": scanned["cascading"],
        "infeasible": scanned["infeasible"],
        "nominal": scanned["nominal"],
    }
    write_json_atomically(data, out)
    print(json.dumps(summary, indent=1))
    print("eval cases:", ", ".join(eval_ids))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
