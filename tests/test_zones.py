"""Several planners, one zone each: connected areas, and actions that stay inside them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import CASE14, ICAPS
from conftest import connected as _connected

import hierzoo
from hierzoo.grid.zones import split_zones


@pytest.mark.parametrize("grid", [CASE14, ICAPS])
@pytest.mark.parametrize("n", [2, 3, 5])
def test_zones_cover_the_grid_with_connected_areas(grid, n):
    env = hierzoo.env(grid=grid, planners=n)
    raw = env.unwrapped
    cls = type(raw.grid_env)
    zones = split_zones(cls.n_sub, cls.line_or_to_subid, cls.line_ex_to_subid, n)
    assert np.array_equal(zones, raw.zones) and set(zones.tolist()) == set(range(n))
    for z in range(n):
        assert _connected(set(np.flatnonzero(zones == z).tolist()), cls.line_or_to_subid,
                          cls.line_ex_to_subid)


def test_each_planner_acts_inside_its_zone():
    env = hierzoo.env(grid=ICAPS, planners=3, mode="hierarchical", shield="none")
    env.reset(seed=0)
    raw = env.unwrapped
    obs = raw.grid_observation
    for i, agent in enumerate(raw.planners):
        g = raw.grounders[agent]
        zone = raw.zones == i
        for kind in ("disconnect_line", "topology"):
            for cand in g.candidates(obs, kind):
                if kind == "topology":
                    assert zone[cand.target]
                else:
                    assert zone[obs.line_or_to_subid[cand.target]] or zone[obs.line_ex_to_subid[cand.target]]
    flat = hierzoo.env(grid=CASE14, planners=2, mode="flat")
    flat.reset(seed=0)
    masks = [flat.observe(a)["action_mask"] for a in flat.unwrapped.planners]
    n_line = flat.unwrapped.grounder.catalog.n_line
    both = masks[0][1 : 1 + n_line] & masks[1][1 : 1 + n_line]
    # only tie lines between the two zones may be switched by both planners
    tie = flat.unwrapped.zones[flat.unwrapped.grid_env.line_or_to_subid] != \
        flat.unwrapped.zones[flat.unwrapped.grid_env.line_ex_to_subid]
    assert not np.any(both & ~tie)


def test_shared_zones_see_the_whole_grid():
    env = hierzoo.env(grid=CASE14, planners=2, zones="shared")
    assert env.unwrapped.grounders["planner_0"] is env.unwrapped.grounders["planner_1"]
    with pytest.raises(ValueError, match="zones must be"):
        hierzoo.env(grid=CASE14, zones="regional")


IDF = "l2rpn_idf_2023"


def test_areas_are_the_grids_own_and_a_grid_without_them_says_so():
    from hierzoo import _grid2op

    raw = hierzoo.raw_env(grid=IDF, zones="areas", shield="none")
    areas = _grid2op.rule_areas(raw.grid_env)
    assert raw.planners == ["planner_0", "planner_1", "planner_2"]
    assert [sorted(np.flatnonzero(raw.zones == z).tolist()) for z in range(3)] == areas
    raw.close()
    with pytest.raises(ValueError, match="rules define no areas .*zones='auto'") as err:
        hierzoo.raw_env(grid=CASE14, zones="areas")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="makes 3 zones: give planners=3"):
        hierzoo.raw_env(grid=IDF, zones="areas", planners=2)


def _partition(tmp_path, doc, name="zones.json"):
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def test_a_partition_file_gives_one_planner_per_zone(tmp_path):
    auto = hierzoo.raw_env(grid=CASE14, planners=2).zones  # two connected zones of case14
    zones = {str(s): ("west" if z == 0 else "east") for s, z in enumerate(auto.tolist())}
    raw = hierzoo.raw_env(grid=CASE14, zones=str(_partition(tmp_path, zones)))
    assert len(raw.planners) == 2 and raw.zones.tolist() == auto.tolist()
    names = list(type(raw.grid_env).name_sub)  # by name too, under "zones"
    doc = {"zones": {n: int(z) for n, z in zip(names, auto.tolist(), strict=True)},
           "connected": True}
    assert hierzoo.raw_env(grid=CASE14, zones=_partition(tmp_path, doc, "n.json")).zones.tolist() \
        == raw.zones.tolist()


@pytest.mark.parametrize("doc, problem", [
    ("{not json", "not JSON"),
    ([1, 2], "expected an object mapping each substation"),
    ({"0": "a"}, "13 substations have no zone"),
    ({**{str(s): "a" for s in range(14)}, "sub_99": "b"}, "'sub_99' names no substation"),
    ({str(s): [s] for s in range(14)}, "zone must be a name or a number"),
    ({str(s): ("a" if s in (0, 13) else "b") for s in range(14)}, "zone 0 .* unconnected pieces"),
])
def test_a_bad_partition_file_is_one_line_naming_it(tmp_path, doc, problem):
    path = _partition(tmp_path, doc)
    with pytest.raises(ValueError, match=problem) as err:
        hierzoo.raw_env(grid=CASE14, zones=str(path))
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_a_partition_in_pieces_is_taken_when_the_file_says_so(tmp_path):
    doc = {"zones": {str(s): ("a" if s in (0, 13) else "b") for s in range(14)}, "connected": False}
    assert len(hierzoo.raw_env(grid=CASE14, zones=_partition(tmp_path, doc)).planners) == 2


def test_an_idle_zone_proposes_nothing_and_its_planner_is_not_asked():
    """idf at chronic 0, step 1: one area has a line at ρ 0.98, the others none above 0.95.
    With idle_zones the quiet areas' masks hold only do nothing, play_cycle asks only the
    hot area's planner, and the step's budget goes to it; without it every planner is asked
    and each area gets its third."""
    from hierzoo.cycle import IDLE_BELOW, play_cycle

    asked = []

    def planner(agent, view, context):
        asked.append(agent)
        return 0

    for idle in (True, False):
        raw = hierzoo.raw_env(grid=IDF, zones="areas", idle_zones=idle, shield="none", mode="flat")
        raw.reset(seed=0, options={"time serie id": 0, "init ts": 1})
        obs = raw.grid_observation
        hot = [a for a in raw.planners if obs.rho[raw.grounders[a].zone_lines].max() > IDLE_BELOW]
        assert obs.line_status.all() and 0 < len(hot) < len(raw.planners)
        masks = {a: raw.observe(a)["action_mask"] for a in raw.planners}
        asked.clear()
        play_cycle(raw, planner)
        budgets = {raw.grounders[a].budget for a in raw.planners}
        if idle:
            assert asked == hot
            assert all((masks[a].sum() == 1) == (a not in hot) for a in raw.planners)
            assert budgets == {-(-16 // len(hot))}
        else:
            assert asked == raw.planners and all(m.sum() > 1 for m in masks.values())
            assert budgets == {-(-16 // len(raw.planners))}
        raw.close()


def test_evaluate_refuses_areas_on_a_grid_without_them_in_one_line(tmp_path, capsys):
    import sys

    from conftest import REPO

    sys.path.insert(0, str(REPO))
    from eval import evaluate

    assert evaluate.main(["--controller", "expert@areas", "--scenario", "stress",
                          "--out", str(tmp_path / "r.json"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "rules define no areas" in err and not (tmp_path / "r.json").exists()
