"""idf's stress and validation sets: their starts, their rule, and their episodes' resets."""

from __future__ import annotations

import numpy as np
import pytest

from hierzoo.evaluation.idf_choice import ELIGIBLE, is_eligible
from hierzoo.evaluation.idf_stress import IDF_STARTS, LAST_START, START_GAP, STARTS
from hierzoo.evaluation.scenarios import IDF, get_scenario, idf_stress_data

SETS = ("idf_stress", "idf_val")


def test_both_sets_have_60_episodes_disjoint_at_starts_of_their_own():
    eps = {name: get_scenario(name).episodes for name in SETS}
    assert [ep.start for ep in get_scenario("idf").episodes] == [s for s in IDF_STARTS
                                                                 for _ in range(2)]
    for name, episodes in eps.items():
        scen = get_scenario(name)
        assert (scen.grid, scen.locked_outages, scen.max_steps) == (IDF, True, 200)
        assert len(episodes) >= 60
        assert {len(ep.outage_lines) for ep in episodes} == {1, 2}
        assert all(ep.outage_line == ep.outage_lines[0] for ep in episodes)
        assert [ep.chronic_index for ep in episodes[:4]] == [0, 1, 0, 1]  # interleaved
        assert {ep.start for ep in episodes} <= set(STARTS)
    assert not {ep.case_id for ep in eps["idf_stress"]} & {ep.case_id for ep in eps["idf_val"]}
    assert all(abs(s - t) >= START_GAP for s in STARTS for t in IDF_STARTS)
    assert max(STARTS) <= LAST_START == 374


def test_the_json_states_its_rule_and_every_chosen_case_follows_it():
    data = idf_stress_data()
    assert data["rule"]["eligible"] == ELIGIBLE
    assert {"two_areas", "choice", "n_episodes"} <= set(data["rule"])
    assert data["rule"]["planners_looked_at"] == ["donothing", "expert"]
    assert data["starts"] == list(STARTS) and data["idf_starts"] == list(IDF_STARTS)
    assert [len(a) for a in data["areas"]] == [56, 60, 70]  # the rules' lines per area
    by_id = {c["id"]: c for c in data["cases"]}
    for key in ("eval_ids", "val_ids"):
        chosen = [by_id[i] for i in data[key]]
        assert all(c["eligible"] and is_eligible(c) for c in chosen)
        survived = {c["expert_survived"] for c in chosen}
        assert survived == {True, False}  # some the expert survives, some it loses
        assert all(len(c["areas"]) == 2 for c in chosen if len(c["lines"]) == 2)
        assert sum(c["do_nothing_two_area_steps"] > 0 for c in chosen) > len(chosen) // 2
    cases = data["summary"]
    assert cases["scanned"] == cases["feasible"] + cases["cascading_at_reset"] + cases["infeasible"]
    assert cases["idf_stress"]["n"] == len(data["eval_ids"])


@pytest.fixture(scope="module")
def idf_env():
    import hierzoo

    env = hierzoo.raw_env(**get_scenario("idf_stress").env_kwargs(), mode="flat", shield="none")
    yield env
    env.close()


@pytest.mark.parametrize("name", SETS)
def test_an_episode_starts_with_exactly_its_lines_out_and_do_nothing_replays_the_scan(
        idf_env, name):
    """The shortest do-nothing case of each set, a double where there is one: its first
    observation has exactly the listed lines out (no maintenance is drawn), locked for the
    episode, and do nothing ends where the scan says."""
    from hierzoo.evaluation.episodes import run_episode, start_episode
    from hierzoo.evaluation.scenarios import episode_seed
    from hierzoo.planners.scripted import DoNothingPlanner

    scen, data = get_scenario(name), idf_stress_data()
    by_id = {c["id"]: c for c in data["cases"]}
    ep = min(scen.episodes, key=lambda e: (-len(e.outage_lines),
                                           by_id[e.case_id]["do_nothing_steps"]))
    case = by_id[ep.case_id]
    start_episode(idf_env, scen, ep, episode_seed(0, ep.index), scen.max_steps)
    obs = idf_env.grid_observation
    assert np.flatnonzero(~obs.line_status).tolist() == list(ep.outage_lines)
    assert (obs.time_next_maintenance == -1).all()
    assert (obs.time_before_cooldown_line[list(ep.outage_lines)] >= scen.max_steps - 1).all()
    rec = run_episode(idf_env, DoNothingPlanner(), scen, ep, episode_seed(0, ep.index),
                      "donothing", scen.max_steps)
    assert (rec["steps"], rec["survived"]) == (case["do_nothing_steps"], False)
    assert rec["initial_rho"] == pytest.approx(case["initial_max_rho"], abs=1e-4)
