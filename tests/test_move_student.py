"""The student of concrete moves: rows of one width for every kind of move, the script that
learns from the replanning teacher's labels, the planner that simulates only its first few."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
import torch
from conftest import load_script

import hierzoo
from hierzoo.actions.intents import INTENTS
from hierzoo.agents.candidate_rows import CandidateRanker, save_ranker
from hierzoo.agents.controllers import UnknownControllerError, resolve_controller
from hierzoo.agents.foresight import first_moves
from hierzoo.agents.foresight_moves import MoveLabeller
from hierzoo.agents.move_rows import MOVE_ROW_DIM, ROW_DIM, move_rows
from hierzoo.agents.move_student import MoveStudent
from hierzoo.agents.policy import CheckpointError
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.predict import grid2op_private

imitate_moves = load_script("train/imitate_moves.py")
WIDE = get_scenario("stress_wide")
#: stress_wide episode 18, 0000@204/L15: the teacher searches; 40, 0001@96/L17: max ρ 1.45 at once.
SAVED, HOT = 18, 40


def _env(steps: int, index: int, mode: str = "flat") -> hierzoo.raw_env:
    env = hierzoo.raw_env(**WIDE.env_kwargs() | {"max_steps": steps}, mode=mode, shield="none")
    grid2op_private.canonical_opponent(env.grid_env, 0, steps)
    env.reset(seed=0, options=WIDE.reset_options(WIDE.episodes[index], steps))
    return env


def test_every_kind_of_move_has_a_row_of_one_width():
    env = _env(3, HOT, mode="hierarchical")
    context = env.planner_context("planner_0")
    student = MoveStudent(CandidateRanker(hidden=8, row_dim=MOVE_ROW_DIM))
    moves = student.moves(context)
    rows = move_rows(context.observation, moves)
    env.close()
    assert rows.shape == (len(moves), MOVE_ROW_DIM) and np.isfinite(rows).all()
    assert not rows[0, ROW_DIM:].any() and rows[0, 0] == 1  # do nothing: its own kind, no MW
    redispatched = rows[:, ROW_DIM] == 1
    split = rows[:, 3] == 1
    assert redispatched.any() and split.any() and (redispatched & split).any()  # joins
    assert len(moves) > 50  # every split joined with every redispatch


def test_the_student_simulates_its_first_few_and_plays_a_move_it_may(tmp_path):
    torch.manual_seed(0)
    save_ranker(tmp_path / "student.pt", CandidateRanker(hidden=8, row_dim=MOVE_ROW_DIM))
    spec = resolve_controller("move_student+safer", tmp_path / "student.pt")
    planner = spec.make_planner()
    env = hierzoo.raw_env(**WIDE.env_kwargs() | {"max_steps": 4}, **spec.env_kwargs())
    record = run_episode(env, planner, WIDE, WIDE.episodes[HOT], 0, spec.name, 4)
    env.close()
    assert record["failure_mode"] != "error" and record["steps"] >= 1
    assert planner.simulations <= planner.top_k * record["steps"] + record["steps"]
    with pytest.raises(UnknownControllerError, match="needs --checkpoint"):
        resolve_controller("move_student")
    save_ranker(tmp_path / "narrow.pt", CandidateRanker(hidden=8))  # the expert's rows
    with pytest.raises(CheckpointError, match="another width"):
        resolve_controller("move_student", tmp_path / "narrow.pt")
    save_ranker(tmp_path / "edited.pt", CandidateRanker(hidden=8, row_dim=MOVE_ROW_DIM),
                deploy={"top_k": "3"})  # a hand-edited key: refused by name, not at a step
    with pytest.raises(CheckpointError, match="top_k must be an integer, got '3'"):
        resolve_controller("move_student", tmp_path / "edited.pt")


def test_a_student_of_the_searched_pool_chooses_among_the_teachers_first_moves(tmp_path):
    torch.manual_seed(0)
    save_ranker(tmp_path / "student.pt", CandidateRanker(hidden=8, row_dim=MOVE_ROW_DIM),
                deploy={"pool": "searched", "width": 4})
    planner = MoveStudent.from_checkpoint(tmp_path / "student.pt")
    assert (planner.pool, planner.width) == ("searched", 4)
    env = _env(3, HOT, mode="hierarchical")
    context = env.planner_context("planner_0")
    scored, flows = first_moves(context.grounder, context.observation,
                                [context.grounder.topology_candidate(context.observation, i)
                                 for i in context.grounder.hot_topologies(context.observation)], 3)
    pool = [context.do_nothing(), *(c.action for _, c in scored)][:4]
    choice = planner.act(env.observe("planner_0"), context)
    played = env.grounder.context(context.observation).grounded.get(INTENTS[choice])
    env.close()
    assert planner.simulations == flows > 4  # every candidate simulated once
    assert choice == 0 or any(played.action == move for move in pool[1:])
    assert choice == 0 or played.prediction.ok  # the listing's prediction: no shield re-simulates
    with pytest.raises(ValueError, match="pool must be"):
        MoveStudent(CandidateRanker(hidden=8, row_dim=MOVE_ROW_DIM), pool="all")


def test_the_script_learns_from_the_teachers_labels(tmp_path):
    steps = 24
    env = _env(steps, SAVED)
    teacher = MoveLabeller(width=4, max_rollouts=8)
    run_episode(env, teacher, WIDE, WIDE.episodes[SAVED], 0, teacher.name, steps)
    env.close()
    labels = tmp_path / "labels"
    (labels / "episodes").mkdir(parents=True)
    for k in range(2):  # two episodes' files (the same), so that one can be held out
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **teacher.arrays())
        (labels / "episodes" / f"{k:04d}.npz").write_bytes(buffer.getvalue())
    (labels / "args.json").write_text(json.dumps({"shifts": "12"}))
    # the moves the student lists but the teacher did not roll out join as known to no one
    rolled, listed = (imitate_moves.read_states([labels], negatives=n) for n in (False, True))
    assert [s[0] for s in rolled] == [s[0] for s in listed] and len(rolled) >= 2
    for (_, r, s, *_), (_, r2, s2, _, w2, _) in zip(rolled, listed, strict=True):
        assert len(r2) > len(r) and s2.sum() == s.sum() and np.isinf(w2[len(r):]).all()
    out = tmp_path / "student"
    assert imitate_moves.main(["--labels", str(labels), "--out", str(out), "--epochs", "3",
                               "--eval-every", "1", "--members", "2"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["states"] >= 2 and 0 <= metrics["held_out"]["first_survives"] <= 1
    assert (out / "progress.csv").read_text().count("\n") == 4
    assert MoveStudent.from_checkpoint(out / "student.pt").student.members == 2
    assert MoveStudent.from_checkpoint(out / "student.pt").pool == "searched"  # as it was taught
    assert imitate_moves.main(["--labels", str(tmp_path / "none"), "--out", str(out)]) == 2
    torn = tmp_path / "torn"  # a torn episode file was a zipfile.BadZipFile traceback
    shutil.copytree(labels, torn)
    next((torn / "episodes").glob("*.npz")).write_bytes(b"PK\x03\x04 torn")
    assert imitate_moves.main(["--labels", str(torn), "--out", str(out)]) == 2
