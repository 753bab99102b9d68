"""How a stress case is judged and chosen: do-nothing's run on it, and the selection rule
shared by ``stress`` (``eval/find_stress_cases.py``) and ``stress_wide``
(:mod:`hierzoo.evaluation.stress_wide`). Only do-nothing is looked at, never a controller."""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path
from typing import Any

from hierzoo.atomic import atomic_write

SELECTION_RULE = (
    "Eligible: endangering cases where the outage itself does the harm, i.e. do-nothing "
    "ends in game over or its max rho exceeds that of the same (chronic, start) without "
    "outage ('outage_raises_rho': some chronics pass rho 1 with no outage at all). Round "
    "robin over chronics in index order; in its turn a chronic contributes the eligible "
    "case whose line has been chosen least often so far (over all chronics), then whose "
    "start offset has been chosen least often within that chronic, then the "
    "lowest (line, start). Stops at n_eval cases. This spreads the set evenly over chronics "
    "and over as many distinct lines as exist, without looking at any controller's result."
)


def run_do_nothing(env: Any, obs: Any, areas: list[list[int]] | None = None,
                   hot: float = 0.95) -> dict[str, Any]:
    """Do-nothing until done: steps played, game over, initial and episode max rho; with
    ``areas`` (line ids per area), also the steps with a line above ``hot`` in one area or
    more (``do_nothing_hot_steps``) and in two or more at once (``do_nothing_two_area_steps``),
    the first observation included and a game-over observation (no flows) excluded."""
    horizon = int(obs.max_step - obs.current_step)
    initial = float(obs.rho.max())
    max_rho, steps, done, game_over = initial, 0, False, False
    hot_steps = two_area_steps = 0

    def count(o: Any) -> None:
        nonlocal hot_steps, two_area_steps
        if areas is not None:
            n = sum(bool((o.rho[lines] > hot).any()) for lines in areas)
            hot_steps, two_area_steps = hot_steps + (n >= 1), two_area_steps + (n >= 2)

    count(obs)
    while not done:
        obs, _, done, info = env.step(env.action_space())
        steps += 1
        game_over = done and (steps < horizon or bool(info["exception"]))
        if not game_over:  # a game-over observation carries no flows
            max_rho = max(max_rho, float(obs.rho.max()))
            count(obs)
    result = {
        "do_nothing_steps": steps,
        "do_nothing_game_over": game_over,
        "do_nothing_max_rho": round(max_rho, 4),
        "initial_max_rho": round(initial, 4),
    }
    if areas is not None:
        result.update(do_nothing_hot_steps=hot_steps, do_nothing_two_area_steps=two_area_steps)
    return result


def chronic_names(env: Any) -> list[str]:
    """The time-serie ids as grid2op names them (``"0000"``, ...), by index."""
    return [os.path.basename(str(p)) for p in env.chronics_handler.real_data.subpaths]


def is_endangering(case: dict) -> bool:
    """Game over within the episode, or max rho >= 1 at some step, under do-nothing."""
    return case["do_nothing_game_over"] or case["do_nothing_max_rho"] >= 1.0


def is_eligible_for_eval(case: dict) -> bool:
    """The outage, not the chronic alone, endangers the grid (see :data:`SELECTION_RULE`)."""
    return case["do_nothing_game_over"] or case["outage_raises_rho"]


def choose_eval_cases(cases: list[dict], n_eval: int) -> list[str]:
    """Ids of the evaluation cases, by :data:`SELECTION_RULE` (deterministic)."""
    eligible = [k for k in cases if is_eligible_for_eval(k)]
    left = sorted(eligible, key=lambda k: (k["chronic_index"], k["line"], k["start"]))
    chronics = sorted({k["chronic_index"] for k in left})
    line_uses: Counter = Counter()
    start_uses: Counter = Counter()
    chosen: list[str] = []
    while len(chosen) < n_eval and left:
        for c in chronics:
            mine = [k for k in left if k["chronic_index"] == c]
            if not mine or len(chosen) == n_eval:
                continue
            pick = min(
                mine,
                key=lambda k: (
                    line_uses[k["line"]],
                    start_uses[c, k["start"]],
                    k["line"],
                    k["start"],
                ),
            )
            line_uses[pick["line"]] += 1
            start_uses[c, pick["start"]] += 1
            chosen.append(pick["id"])
            left.remove(pick)
    return chosen


def endangering_cases(scanned: dict[str, list[dict]]) -> list[dict]:
    """The scan's feasible endangering cases, each marked with its point's max ρ without
    outage and whether the outage raises it (:func:`is_eligible_for_eval` reads that)."""
    nominal = {(n["chronic_index"], n["start"]): n["do_nothing_max_rho"]
               for n in scanned["nominal"]}
    cases = [k for k in scanned["feasible"] if is_endangering(k)]
    for k in cases:
        k["nominal_max_rho"] = nominal[k["chronic_index"], k["start"]]
        k["outage_raises_rho"] = k["do_nothing_max_rho"] > k["nominal_max_rho"]
    return cases


def write_json_atomically(data: dict, path: Path) -> None:
    """Write to a temp file in the same directory, then rename over ``path``."""
    atomic_write(path, lambda f: (json.dump(data, f, indent=1), f.write("\n")))
