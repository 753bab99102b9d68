"""Which scanned idf cases are eligible, and how ``idf_stress`` and ``idf_val`` are chosen
from them (:mod:`hierzoo.evaluation.idf_stress` scans). Only do nothing's and the expert's
runs are read, never a learned planner's; the rule is deterministic."""

from __future__ import annotations

from collections import Counter
from typing import Any

#: Episodes of each of ``idf_stress`` and ``idf_val``.
N_EPISODES = 60

ELIGIBLE = (
    "Feasible (the reset gives exactly the locked lines out) and do nothing ends in game "
    "over before the same (chronic, start) without outage ends ('nominal_steps'): on the "
    "January chronic that nominal run survives the 200 steps; on the August one it ends in "
    "game over at row 473 whatever the start, so the outage must end it sooner."
)
TWO_AREAS = (
    "A case is 'two-area' if at some step under do nothing (the first observation "
    "included) a line is above rho_hot in two or more areas at once "
    "('do_nothing_two_area_steps' > 0; lines assigned to areas by the rules object's "
    "lines_id_by_area, a line's area being its origin substation's)."
)
CHOICE = (
    "The two sets are built together, pick by pick. Turns go round the chronics in index "
    "order and, within a chronic's turn, to idf_stress then idf_val. A set's k-th pick in a "
    "chronic wants an expert loss if k is even, an expert survival if k is odd. Among the "
    "chronic's eligible cases chosen for neither set, a pick keeps the two-area ones if "
    "any, then those with the wanted expert outcome if any, then takes the case whose "
    "most used line has been chosen least often (over both sets), then whose start has "
    "been chosen least often in that chronic, then the one with fewer lines, then the "
    "lowest (lines, start). A chronic with nothing left is skipped; the picks stop when "
    "both sets hold N_EPISODES cases or nothing is left. Each set lists its cases in pick "
    "order, so its episodes interleave the chronics."
)


def is_eligible(case: dict[str, Any]) -> bool:
    """Do nothing loses the case sooner than the same point without outage (:data:`ELIGIBLE`)."""
    return bool(case["do_nothing_game_over"]) and case["do_nothing_steps"] < case["nominal_steps"]


def two_areas(case: dict[str, Any]) -> bool:
    """Overloads in two areas at once under do nothing (:data:`TWO_AREAS`)."""
    return case["do_nothing_two_area_steps"] > 0


def rule() -> dict[str, Any]:
    """The rule, as the JSON states it."""
    return {"eligible": ELIGIBLE, "two_areas": TWO_AREAS, "choice": CHOICE,
            "n_episodes": N_EPISODES, "planners_looked_at": ["donothing", "expert"]}


def choose(cases: list[dict[str, Any]], n: int = N_EPISODES) -> tuple[list[str], list[str]]:
    """Ids of ``idf_stress`` and of ``idf_val``, by :data:`CHOICE`."""
    left = sorted((k for k in cases if k.get("eligible")),
                  key=lambda k: (k["chronic_index"], k["lines"], k["start"]))
    chronics = sorted({k["chronic_index"] for k in left})
    sets: tuple[list[str], list[str]] = ([], [])
    picks: Counter = Counter()  # (set, chronic) -> picks so far
    line_uses: Counter = Counter()
    start_uses: Counter = Counter()
    while left and any(len(s) < n for s in sets):
        for c in chronics:
            for which, chosen in enumerate(sets):
                mine = [k for k in left if k["chronic_index"] == c]
                if not mine or len(chosen) >= n:
                    continue
                mine = [k for k in mine if two_areas(k)] or mine
                want_survival = picks[which, c] % 2 == 1
                mine = [k for k in mine if k["expert_survived"] == want_survival] or mine
                pick = min(mine, key=lambda k: (max(line_uses[li] for li in k["lines"]),
                                                start_uses[c, k["start"]], len(k["lines"]),
                                                k["lines"], k["start"]))
                picks[which, c] += 1
                line_uses.update(pick["lines"])
                start_uses[c, pick["start"]] += 1
                chosen.append(pick["id"])
                left.remove(pick)
    return sets


def stats(cases: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts over ``cases``: outages, chronics, do nothing's and the expert's outcomes, and
    do nothing's steps with a line above rho_hot in one area / in two at once."""
    def mean(key: str) -> float | None:
        values = [k[key] for k in cases if key in k]
        return round(sum(values) / len(values), 2) if values else None

    played = [k for k in cases if "expert_survived" in k]
    return {
        "n": len(cases), "single": sum(len(k["lines"]) == 1 for k in cases),
        "double": sum(len(k["lines"]) == 2 for k in cases),
        "chronics": dict(sorted(Counter(k["chronic"] for k in cases).items())),
        "distinct_lines": len({li for k in cases for li in k["lines"]}),
        "two_area_cases": sum(two_areas(k) for k in cases),
        "do_nothing_survived": sum(not k["do_nothing_game_over"] for k in cases),
        "do_nothing_mean_steps": mean("do_nothing_steps"),
        "do_nothing_steps_played": sum(k["do_nothing_steps"] for k in cases),
        "do_nothing_hot_steps": sum(k["do_nothing_hot_steps"] for k in cases),
        "do_nothing_two_area_steps": sum(k["do_nothing_two_area_steps"] for k in cases),
        "expert_played": len(played),
        "expert_survived": sum(bool(k["expert_survived"]) for k in played),
        "expert_mean_steps": mean("expert_steps"),
    }


def summary(scanned: dict[str, Any], eval_ids: list[str], val_ids: list[str]) -> dict[str, Any]:
    """The scan's counts and the two chosen sets' statistics."""
    by_id = {k["id"]: k for k in scanned["feasible"]}
    every = [*scanned["feasible"], *scanned["cascading"], *scanned["infeasible"]]
    return {
        "points": len(scanned["nominal"]),
        "scanned": len(every), "scanned_single": sum(len(k["lines"]) == 1 for k in every),
        "scanned_double": sum(len(k["lines"]) == 2 for k in every),
        "feasible": len(scanned["feasible"]), "cascading_at_reset": len(scanned["cascading"]),
        "infeasible": len(scanned["infeasible"]),
        "nominal": stats_nominal(scanned["nominal"]),
        "eligible": stats([k for k in scanned["feasible"] if k.get("eligible")]),
        "idf_stress": stats([by_id[i] for i in eval_ids]),
        "idf_val": stats([by_id[i] for i in val_ids]),
    }


def stats_nominal(nominal: list[dict[str, Any]]) -> dict[str, Any]:
    """Do nothing without outage at the scanned points."""
    return {"n": len(nominal), "survived": sum(not k["do_nothing_game_over"] for k in nominal),
            "steps_played": sum(k["do_nothing_steps"] for k in nominal),
            "hot_steps": sum(k["do_nothing_hot_steps"] for k in nominal),
            "two_area_steps": sum(k["do_nothing_two_area_steps"] for k in nominal)}
