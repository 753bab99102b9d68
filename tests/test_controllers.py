"""The registry of controllers: one table, listed by evaluate.py --list, aliases made
canonical before runs are deduplicated, a user's planner added by one call."""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import pytest

from hierzoo.controllers import (
    REGISTRY,
    UnknownControllerError,
    available,
    canonical_name,
    register_planner,
    resolve_controller,
)
from hierzoo.planners.scripted import DoNothingPlanner
from hierzoo.shields import SHIELDS

REPO = Path(__file__).resolve().parents[1]


class Cautious(DoNothingPlanner):
    """A user's planner (module level, so a worker can rebuild it by name)."""

    name = "cautious"


def test_evaluate_list_prints_every_planner_and_shield_with_what_it_is(capsys):
    sys.path.insert(0, str(REPO))
    from eval import evaluate

    assert evaluate.main(["--list"]) == 0
    out = capsys.readouterr().out
    rows = {line.split("|")[1].strip(" `"): line.split("|")[-2].strip()
            for line in out.splitlines() if line.startswith("| `")}
    assert set(REGISTRY) | set(SHIELDS) <= set(rows)
    assert all(len(doc) > 10 for doc in rows.values())  # a description each, not a name


@pytest.mark.parametrize("alias, canonical", [("hier+shield", "hier+simulate"),
                                              ("random+shield@2", "random+simulate@2"),
                                              ("teacher_dp+safer", "teacher+safer"),
                                              ("expert+none", "expert"), ("optim", "optim")])
def test_an_alias_is_one_controller_under_its_canonical_name(alias, canonical):
    assert canonical_name(alias) == canonical
    assert resolve_controller(alias).name == canonical


def test_the_paper_plays_every_controller_once_by_canonical_name():
    sys.path.insert(0, str(REPO))
    from eval import paper

    for scenario, controllers in paper.runs().items():
        names = [canonical_name(c) for c in controllers]
        assert names == controllers and len(set(names)) == len(names), scenario


def test_a_users_planner_registers_once_and_resolves_everywhere():
    try:
        entry = register_planner("cautious", Cautious, doc="never acts, politely")
        assert entry in available() and entry.mode == "flat" and not entry.learned
        spec = resolve_controller("cautious+safer@2")
        assert (spec.name, spec.planners, spec.shield) == ("cautious+safer@2", 2, "safer")
        rebuilt = pickle.loads(pickle.dumps(spec))  # what a worker gets
        assert isinstance(rebuilt.make_planner(), Cautious)
        with pytest.raises(ValueError, match="registered already"):
            register_planner("cautious", Cautious, doc="again")
        with pytest.raises(ValueError, match="mode must be"):
            register_planner("other", Cautious, doc="x", mode="zonal")
        with pytest.raises(UnknownControllerError, match="takes no checkpoint"):
            resolve_controller("cautious", checkpoint="x.pt")
    finally:
        REGISTRY.pop("cautious", None)
    with pytest.raises(UnknownControllerError, match="no planner 'cautious'.*--list"):
        resolve_controller("cautious")
