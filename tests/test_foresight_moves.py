"""The concrete-move labels: the replanning teacher's kept states and root rollouts, plain
arrays that load without pickle, moves that turn back into grid2op actions, a run that resumes."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from conftest import load_script

import hierzoo
from hierzoo.agents.foresight_moves import MoveLabeller, move_json
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.predict import grid2op_private

label_moves = load_script("train/label_moves.py")
move_labels = load_script("eval/move_labels.py")
WIDE = get_scenario("stress_wide")
#: stress_wide episode 18, 0000@204/L15: the expert loses it at step 22; the teacher searches.
SAVED = 18


def test_the_labeller_keeps_its_searched_states_and_the_futures_of_their_moves(tmp_path):
    steps = 24
    env = hierzoo.raw_env(**WIDE.env_kwargs() | {"max_steps": steps}, mode="flat", shield="none")
    grid2op_private.canonical_opponent(env.grid_env, 0, steps)
    teacher = MoveLabeller(width=4, max_rollouts=8)
    record = run_episode(env, teacher, WIDE, WIDE.episodes[SAVED], 0, teacher.name, steps)
    space = env.grid_env.action_space
    env.close()
    assert record["survived"] and teacher.replan and teacher.searches >= 1
    labels = teacher.arrays()
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **labels)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as d:  # plain arrays: no pickle needed
        searched = np.flatnonzero(d["searched"])
        assert len(searched) == teacher.searches and d["obs"].shape[0] == len(d["step"])
        # every rolled-out move belongs to a searched state; each search kept the dead plan
        # (survived False) and at least one move whose future survives the horizon
        assert set(d["cand_state"].tolist()) == set(searched.tolist())
        for state in searched:
            mine = d["cand_state"] == state
            assert mine.sum() >= 2 and d["cand_survived"][mine].any()
            assert not d["cand_survived"][np.flatnonzero(mine)[0]]
        assert (d["cand_steps"] <= 12).all()
        lived = d["cand_steps"] > 0
        assert (d["cand_first_rho"][lived] <= d["cand_worst_rho"][lived]).all()
        kept = d["step"][~d["searched"]]
        assert (np.diff(d["step"]) > 0).all() and len(kept) + len(searched) == len(d["step"])
        move = space(json.loads(str(d["cand_move"][0])))  # JSON back to a grid2op action
        assert move_json(move) == str(d["cand_move"][0])
    # eval/move_labels.py reads such files back and counts them
    (tmp_path / "episodes").mkdir()
    (tmp_path / "episodes" / "0000.npz").write_bytes(buffer.getvalue())
    summary = move_labels.summarise(tmp_path)
    assert summary["searched_states"] == teacher.searches
    assert summary["rolled_out"] == len(labels["cand_state"])
    assert summary["one_step_best_survives"] + summary["one_step_best_dies"] == \
        summary["states_with_a_survivor"] >= 1
    assert sum(n for n, _ in summary["kinds"].values()) == summary["rolled_out"]
    assert move_labels.kind(move_json(space({}))) == "do nothing"


def test_the_script_labels_the_pool_and_resumes_without_playing_again(tmp_path):
    out = tmp_path / "moves"
    argv = ["--out", str(out), "--episodes", "2", "--workers", "1", "--shifts", "12"]
    assert label_moves.main(argv) == 0
    files = sorted((out / "episodes").glob("*.npz"))
    assert len(files) == 2
    stamps = [f.stat().st_mtime_ns for f in files]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["steps"] > 0 and not summary["errors"]
    assert label_moves.main(argv) == 0  # everything there: nothing played again
    assert [f.stat().st_mtime_ns for f in files] == stamps
    assert label_moves.main(argv[:-1] + ["-12"]) == 2  # other arguments: refused, not mixed


def test_branch_points_and_labelled_danger_states_are_kept_and_change_nothing_played():
    steps = 24
    env = hierzoo.raw_env(**WIDE.env_kwargs() | {"max_steps": steps}, mode="flat", shield="none")
    arrays = []
    # a narrow search fails at its root, so it branches
    for options in ({}, {"branches": True, "label_above": 0.95}):
        grid2op_private.canonical_opponent(env.grid_env, 0, steps)
        teacher = MoveLabeller(width=2, max_rollouts=8, **options)
        run_episode(env, teacher, WIDE, WIDE.episodes[SAVED], 0, teacher.name, steps)
        arrays.append(teacher.arrays())
    env.close()
    plain, rich = arrays
    assert (plain["lookahead"][plain["searched"]] == 12).all()
    # the states the teacher played, and what it played there, are the same
    real = rich["played"] != ""
    assert rich["step"][real].tolist() == plain["step"].tolist()
    assert rich["played"][real].tolist() == plain["played"].tolist()
    assert rich["searched"][real].tolist() == plain["searched"].tolist()
    # a branch point is searched, looks less far ahead, and holds its own rolled-out moves
    branch = np.flatnonzero(~real)
    assert len(branch) >= 1 and rich["searched"][branch].all()
    assert ((rich["lookahead"][branch] > 0) & (rich["lookahead"][branch] < 12)).all()
    assert set(branch.tolist()) <= set(rich["cand_state"].tolist())
    # a labelled danger state: the plan's move first (its future survives: no search), then
    # its rivals
    extra = np.flatnonzero(real & ~rich["searched"] & (rich["lookahead"] > 0))
    assert len(extra) >= 3 and (rich["lookahead"][extra] == 12).all()
    for state in extra:
        mine = np.flatnonzero(rich["cand_state"] == state)
        assert len(mine) >= 2 and rich["cand_survived"][mine[0]]
        assert str(rich["cand_move"][mine[0]]) == str(rich["played"][state])
    with pytest.raises(ValueError, match="below record_above"):
        MoveLabeller(label_above=0.5)
