"""The idf stress scan: locked single and double outages on l2rpn_idf_2023 (118 substations,
3 areas), judged by do nothing and the expert only; the choice is
:mod:`hierzoo.evaluation.idf_choice`'s.

``idf`` (the zero-shot scenario) starts at 0, 36, ..., 324 on both chronics, and 200-step
episodes must end by row 574 of the chronics' 576: the starts here are the
:data:`STARTS` at least :data:`START_GAP` steps from every ``idf`` start and at most
:data:`LAST_START`. At each (chronic, start) point:

1. Nominal: do nothing without outage (its steps are the point's reference).
2. Singles: the :data:`TOP_LINES` most loaded lines of that point's first observation,
   each locked out for the episode (:func:`hierzoo.grid.outages.reset_with_outage`). An
   outage that makes the reset fail (islanding) is infeasible and one that trips other lines
   at reset is cascading: both are listed apart, never chosen.
3. Doubles: :data:`PAIRS_PER_POINT` pairs drawn by the seeded generator among the feasible
   singles of the point whose lines lie in two different areas (a line's area is its origin
   substation's, as grid2op's ``RulesByArea`` counts it), so that two areas are hit at once.

Every feasible case records do nothing's run, with the steps where a line is above
:data:`RHO_HOT` in one area and in two or more at once. Locked-outage envs draw no random
maintenance (:func:`hierzoo.grid.grids.make_grid_env`), so a case's runs do not depend on
the episode's seed. Then:

4. Eligible: do nothing ends in game over sooner than at the same point without outage.
   Only these are played by the expert (``resolve_controller("expert")``, through
   :func:`hierzoo.evaluation.episodes.run_episode`).
5. Chosen: ``idf_stress`` and ``idf_val``, 60 cases each, picked together round robin over
   the chronics (stress, then val): cases with a line above :data:`RHO_HOT` in two areas at
   once under do nothing first, alternately an expert loss and an expert survival, least
   used lines and starts first. The exact words are :mod:`~hierzoo.evaluation.idf_choice`'s
   ``ELIGIBLE``, ``TWO_AREAS`` and ``CHOICE``, also the JSON's ``rule``.

    python eval/find_stress_cases.py --idf     # writes hierzoo/data/idf_stress.json
"""

from __future__ import annotations

import json
import time
from itertools import combinations
from pathlib import Path
from typing import Any

import grid2op
import lightsim2grid
import numpy as np
from tqdm import tqdm

from hierzoo import _grid2op
from hierzoo.data import IDF_STRESS, data_dir
from hierzoo.evaluation import idf_choice
from hierzoo.evaluation.stress_selection import chronic_names, run_do_nothing, write_json_atomically
from hierzoo.grid.grids import make_grid_env
from hierzoo.grid.outages import InfeasibleOutageError, OutageCascadeError, reset_with_outage

GRID = "l2rpn_idf_2023"
EPISODE_STEPS = 200
#: The ``idf`` scenario's starts, and how far from them a stress start must be.
IDF_STARTS = tuple(range(0, 360, 36))
START_GAP = 24
#: The last start whose 200-step episode fits in a 576-row chronic ("init ts" <= 574).
LAST_START = 574 - EPISODE_STEPS
#: Every 4 steps (20 min) of the only window the two rules above leave, 348..374: the
#: ``idf`` starts are 36 apart, so no start between two of them is 24 from both.
STARTS = tuple(range(348, LAST_START + 1, 4))
TOP_LINES = 25
PAIRS_PER_POINT = 30
RHO_HOT = 0.95
EXPERT = "expert"


def case_id(chronic: str, start: int, lines: list[int]) -> str:
    """``2035-01-15_0@348/L147`` for a single outage, ``...@348/L12+L147`` for a double."""
    return f"{chronic}@{start}/" + "+".join(f"L{line}" for line in lines)


def area_of_lines(areas: list[list[int]], n_line: int) -> list[int]:
    """Each line's area index, from the rules' line ids per area."""
    out = [-1] * n_line
    for a, lines in enumerate(areas):
        for line in lines:
            out[line] = a
    return out


class Scan:
    """One grid env, its areas, and do nothing's and the expert's runs on it."""

    def __init__(self, seed: int) -> None:
        import hierzoo
        from hierzoo.controllers import resolve_controller

        self.seed = seed
        self.env = make_grid_env(GRID, seed=seed, locked_outages=True)
        self.names = chronic_names(self.env)
        self.areas = _grid2op.lines_by_area(self.env)
        assert self.areas is not None, f"{GRID} plays under RulesByArea"
        self.area = area_of_lines(self.areas, self.env.n_line)
        self.expert = resolve_controller(EXPERT)
        self.expert_env = hierzoo.raw_env(grid=GRID, max_steps=EPISODE_STEPS,
                                          grid_env=self.env, **self.expert.env_kwargs())
        self.planner = self.expert.make_planner()

    def head(self, c: int, start: int, lines: list[int]) -> dict[str, Any]:
        return {"id": case_id(self.names[c], start, lines), "chronic": self.names[c],
                "chronic_index": c, "start": start, "line": lines[0], "lines": lines,
                "areas": sorted({self.area[li] for li in lines})}

    def do_nothing(self, lines: list[int], opts: dict, head: dict) -> tuple[str, dict]:
        """('feasible' | 'cascading' | 'infeasible', the case with do nothing's run)."""
        try:
            obs = reset_with_outage(self.env, lines, opts)
        except OutageCascadeError as exc:
            return "cascading", {**head, "tripped_at_reset": exc.tripped}
        except InfeasibleOutageError as exc:
            return "infeasible", {**head, "reason": str(exc)[:200]}
        assert np.flatnonzero(~obs.line_status).tolist() == lines, head["id"]
        return "feasible", {**head, **run_do_nothing(self.env, obs, self.areas, RHO_HOT)}

    def run_expert(self, case: dict) -> dict[str, Any]:
        """The expert's record on ``case`` (hierzoo's own episode loop), in short."""
        from hierzoo.evaluation.episodes import run_episode
        from hierzoo.evaluation.scenarios import EpisodeSpec, Scenario

        ep = EpisodeSpec(0, case["chronic"], case["chronic_index"], case["start"],
                         case["line"], case["id"], tuple(case["lines"]))
        scen = Scenario("idf_scan", GRID, "one scanned case", (ep,), locked_outages=True)
        rec = run_episode(self.expert_env, self.planner, scen, ep, self.seed, EXPERT,
                          EPISODE_STEPS)
        return {"expert_steps": rec["steps"], "expert_survived": rec["survived"],
                "expert_max_rho": rec["max_rho"]}

    def point(self, c: int, start: int, rng: np.random.Generator, out: dict) -> None:
        """Nominal, singles and doubles of one (chronic, start), sorted into ``out``; the
        eligible ones played by the expert too."""
        opts = {"time serie id": c, "init ts": start, "max step": EPISODE_STEPS}
        obs = reset_with_outage(self.env, [], opts)
        top = sorted(int(li) for li in np.argsort(-obs.rho, kind="stable")[:TOP_LINES])
        nominal = {"chronic": self.names[c], "chronic_index": c, "start": start,
                   "top_lines": top, **run_do_nothing(self.env, obs, self.areas, RHO_HOT)}
        out["nominal"].append(nominal)
        runs = [self.do_nothing([line], opts, self.head(c, start, [line])) for line in top]
        clean = [case["line"] for kind, case in runs if kind == "feasible"]
        pairs = [p for p in combinations(clean, 2) if self.area[p[0]] != self.area[p[1]]]
        for i in sorted(rng.choice(len(pairs), min(PAIRS_PER_POINT, len(pairs)), replace=False)):
            runs.append(self.do_nothing(list(pairs[i]), opts, self.head(c, start, list(pairs[i]))))
        for kind, case in runs:
            if kind == "feasible":
                case["nominal_steps"] = nominal["do_nothing_steps"]
                case["eligible"] = idf_choice.is_eligible(case)
                if case["eligible"]:
                    case.update(self.run_expert(case))
            out[kind].append(case)

    def close(self) -> None:
        self.expert_env.close()
        self.env.close()


def scan(seed: int = 0, starts: tuple[int, ...] | None = None) -> dict[str, Any]:
    """Every point's nominal run and cases, sorted by outcome; eligible ones with the expert's
    (``starts``: :data:`STARTS` unless told)."""
    starts = STARTS if starts is None else starts
    runner = Scan(seed)
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"feasible": [], "cascading": [], "infeasible": [], "nominal": []}
    try:
        points = [(c, s) for c in range(len(runner.names)) for s in starts]
        for c, start in tqdm(points, desc="idf stress points", unit="point"):
            runner.point(c, start, rng, out)
        out.update(chronics=runner.names, areas=runner.areas, starts=list(starts))
    finally:
        runner.close()
    return out


def build(seed: int = 0, out: Path | None = None) -> dict[str, Any]:
    """Scan, choose and write ``idf_stress.json`` (by default the shipped one, which the
    ``idf_stress`` and ``idf_val`` scenarios read); returns the summary."""
    out = out or data_dir() / IDF_STRESS
    t0 = time.perf_counter()
    scanned = scan(seed)
    eval_ids, val_ids = idf_choice.choose(scanned["feasible"], idf_choice.N_EPISODES)
    data = {
        "grid": GRID, "grid2op": grid2op.__version__, "lightsim2grid": lightsim2grid.__version__,
        "seed": seed, "episode_steps": EPISODE_STEPS, "starts": scanned["starts"],
        "idf_starts": list(IDF_STARTS), "start_gap": START_GAP, "top_lines": TOP_LINES,
        "pairs_per_point": PAIRS_PER_POINT, "rho_hot": RHO_HOT, "chronics": scanned["chronics"],
        "areas": scanned["areas"],
        "outage": "one or two lines, locked for the whole episode (hierzoo.grid.outages."
                  "reset_with_outage); no opponent and no random maintenance beside it",
        "rule": idf_choice.rule(),
        "summary": idf_choice.summary(scanned, eval_ids, val_ids),
        "eval_ids": eval_ids, "val_ids": val_ids, "cases": scanned["feasible"],
        "cascading": scanned["cascading"], "infeasible": scanned["infeasible"],
        "nominal": scanned["nominal"],
    }
    write_json_atomically(data, out)
    print(json.dumps(data["summary"], indent=1))
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s")
    return data["summary"]
