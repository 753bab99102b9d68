"""The wide stress scenario: its split from training and do-nothing's committed results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hierzoo.evaluation.scenarios import (
    get_scenario,
    scenarios,
    stress_case_allowed,
    training_start_allowed,
)
from hierzoo.evaluation.stress_wide import START_GAP, WIDE_STARTS

ROOT = Path(__file__).resolve().parents[1]
WIDE = json.loads((ROOT / "hierzoo" / "data" / "stress_wide.json").read_text())


def test_wide_has_100_single_and_double_cases_at_starts_of_its_own():
    eps = get_scenario("stress_wide").episodes
    sizes = [len(ep.outage_lines) for ep in eps]
    assert len(eps) == 100 and sizes.count(1) == 70 and sizes.count(2) == 30
    assert all(ep.outage_line == ep.outage_lines[0] for ep in eps)
    others = {ep.start for name, s in scenarios().items()
              if name not in ("stress_wide", "stress_val") for ep in s.episodes}
    stress = {ep.start for ep in get_scenario("stress").episodes}
    assert {ep.start for ep in eps} <= set(WIDE_STARTS)
    assert not set(WIDE_STARTS) & others
    assert all(abs(w - s) > START_GAP for w in WIDE_STARTS for s in stress)
    for ep in eps:  # no training episode starts there; no training outage uses these lines
        assert not training_start_allowed(ep.chronic, ep.start)
        assert not any(stress_case_allowed(ep.chronic_index, ep.start, li)
                       for li in ep.outage_lines)


def test_the_validation_set_shares_the_starts_and_none_of_the_cases():
    """stress_val: 70 single and 30 double endangering outages of the same scan at
    stress_wide's starts, none of its evaluation cases, none free for training."""
    val, wide = get_scenario("stress_val").episodes, get_scenario("stress_wide").episodes
    sizes = [len(ep.outage_lines) for ep in val]
    assert len(val) == 100 and sizes.count(1) == 70 and sizes.count(2) == 30
    assert not {ep.case_id for ep in val} & {ep.case_id for ep in wide}
    assert {ep.case_id for ep in val} <= {c["id"] for c in WIDE["cases"]}
    assert {ep.start for ep in val} <= set(WIDE_STARTS)
    assert len({ep.chronic for ep in val}) == 3
    for ep in val:
        assert not training_start_allowed(ep.chronic, ep.start)
        assert not any(stress_case_allowed(ep.chronic_index, ep.start, li) for li in ep.outage_lines)


def test_wide_cases_are_endangering_under_do_nothing():
    by_id = {c["id"]: c for c in WIDE["cases"]}
    for case_id in WIDE["eval_ids"]:
        c = by_id[case_id]
        assert c["do_nothing_game_over"] or c["outage_raises_rho"]


@pytest.mark.parametrize("index", [0, 69, 70, 99])  # first and last single, first and last double
def test_do_nothing_reproduces_the_committed_scan(index):
    import hierzoo
    from hierzoo.evaluation.episodes import run_episode
    from hierzoo.evaluation.scenarios import episode_seed
    from hierzoo.planners.scripted import DoNothingPlanner

    scen = get_scenario("stress_wide")
    ep = scen.episodes[index]
    env = hierzoo.raw_env(**scen.env_kwargs(), mode="flat", shield="none")
    try:
        rec = run_episode(env, DoNothingPlanner(), scen, ep, episode_seed(0, index),
                          "donothing", scen.max_steps)
    finally:
        env.close()
    case = {c["id"]: c for c in WIDE["cases"]}[ep.case_id]
    assert rec["steps"] == case["do_nothing_steps"]
    assert rec["survived"] == (not case["do_nothing_game_over"])
