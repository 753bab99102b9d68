"""The ranker of the expert's candidates: flow-free rows of one width on every grid, the
expert that simulates only the ranked first few, the training script, bad files refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import load_script

import hierzoo
from hierzoo.agents.candidate_rows import (
    KINDS,
    RANKER_FILE,
    ROW_DIM,
    CandidateRanker,
    candidate_rows,
    load_ranker,
    save_ranker,
    substation_hops,
)
from hierzoo.agents.controllers import CHECKPOINT_DIR, resolve_controller
from hierzoo.agents.expert import ExpertPlanner
from hierzoo.agents.policy import CheckpointError
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario

rank_expert = load_script("train/rank_expert.py")
STRESS = get_scenario("stress")
#: stress 4 (0000@240, line 1 out): max ρ 1.26 at the first step, the expert acts.
CONGESTED = 4


def _play(planner: ExpertPlanner, steps: int = 12) -> tuple[dict, list]:
    """The record of ``planner`` on the congested stress case and, per danger step, its
    power flows so far and the candidates it simulated."""
    env = hierzoo.raw_env(**STRESS.env_kwargs() | {"max_steps": steps}, mode="flat", shield="none")
    seen = []
    planner.observer = lambda context, noop, preds: seen.append(
        (planner.simulations, [i for i, _ in preds]))
    record = run_episode(env, planner, STRESS, STRESS.episodes[CONGESTED],
                         episode_seed(0, CONGESTED), "expert", steps)
    env.close()
    return record, seen


@pytest.mark.parametrize("grid", ["l2rpn_case14_sandbox", "l2rpn_icaps_2021"])
def test_rows_have_one_width_on_every_grid_and_name_their_candidate(grid):
    env = hierzoo.raw_env(grid=grid, mode="flat", shield="none", max_steps=3)
    env.reset(seed=0)
    context = env.planner_context("planner_0")
    obs, layout = context.observation, context.layout
    indices = [0, layout.disconnect(0), layout.reconnect(1), layout.topology(0)]
    rows = candidate_rows(obs, layout, context.topologies, indices, substation_hops(obs))
    env.close()
    assert rows.shape == (4, ROW_DIM) and np.isfinite(rows).all()
    assert [KINDS[int(np.argmax(r[:4]))] for r in rows] == list(KINDS)
    assert np.allclose(rows[:, 4], obs.rho.max())  # the grid's max ρ on every row
    assert not rows[0, 8:].any()  # do nothing: nothing of its own
    assert rows[1, 8] == pytest.approx(obs.rho[0]) and rows[3, 12] > 0  # a split moves elements


def test_the_ranked_expert_simulates_only_its_first_few_and_equals_the_expert_unranked():
    """With ``rank_top`` 3 a danger step simulates do nothing and 3 candidates (the expert:
    about 26); with ``rank_top`` above the list it is the expert, move for move."""
    full, full_seen = _play(ExpertPlanner())
    torch.manual_seed(0)  # an untrained ranker, the same in any test order
    ranker = CandidateRanker()
    wide, wide_seen = _play(ExpertPlanner(ranker=ranker, rank_top=99))
    assert [s[1] for s in wide_seen] == [s[1] for s in full_seen]
    assert wide["simulations"] == full["simulations"] and wide["steps"] == full["steps"]
    ranked, ranked_seen = _play(ExpertPlanner(ranker=ranker, rank_top=3))
    assert ranked_seen and all(len(s[1]) <= 3 for s in ranked_seen)
    assert len(full_seen[0][1]) > 10
    # the first step, in danger, is the same state in both: it pays do nothing and 3
    # candidates, where the expert pays do nothing and its whole list
    assert ranked_seen[0][0] == 4 and full_seen[0][0] == 1 + len(full_seen[0][1])
    labelled = ExpertPlanner(ranker=ranker, rank_top=3)
    labelled.observe_all = True  # the observer sees the whole list, as the labels need
    assert _play(labelled)[1][0][1] == full_seen[0][1]
    with pytest.raises(ValueError, match="rank_top"):
        ExpertPlanner(rank_top=0)


def test_the_script_labels_the_pool_trains_and_saves_a_ranker_that_loads(tmp_path, capsys):
    out = tmp_path / "run"
    assert rank_expert.main(["--out", str(out), "--episodes", "4", "--epochs", "3",
                             "--eval-every", "1", "--workers", "1", "--shifts", "12"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["danger_states"] > 0 and metrics["episodes"] == 4
    assert 0.0 <= metrics["held_out"]["recall@3"] <= metrics["held_out"]["recall@5"] <= 1.0
    assert (out / "progress.csv").read_text().count("\n") == 4  # a header and 3 epochs
    labels = np.load(out / "states.npz", allow_pickle=False)
    assert labels["rows"].shape == (labels["sizes"].sum(), ROW_DIM)
    ranker = load_ranker(out / "ranker.pt")
    assert ranker.order(labels["rows"][:5]).shape == (5,)
    again = tmp_path / "again"  # the same labels, read back: the same ranker, no episode played
    assert rank_expert.main(["--out", str(again), "--labels", str(out / "states.npz"), "--no-play",
                             "--epochs", "3", "--eval-every", "1"]) == 0
    assert json.loads((again / "metrics.json").read_text())["held_out"] == metrics["held_out"]
    assert rank_expert.main(["--out", str(again), "--labels", str(tmp_path / "none.npz"),
                             "--no-play"]) == 2
    capsys.readouterr()
    text = tmp_path / "text.npz"  # numpy's own message invited allow_pickle=True
    text.write_text("not an archive")
    assert rank_expert.main(["--out", str(again), "--labels", f"{out / 'states.npz'},{text}",
                             "--no-play"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rank_expert.py: error: --labels {text} is not a states.npz of "
                   "train/rank_expert.py (not a numpy archive of plain arrays): give that file"]


def test_a_bad_ranker_file_is_one_clear_error(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file")
    save_ranker(tmp_path / "ok.pt", CandidateRanker(hidden=8))
    for path, problem in ((tmp_path / "missing.pt", "does not exist"),
                          (corrupt, "corrupt"),
                          (CHECKPOINT_DIR / "hier.pt", "not a hierzoo candidate ranker")):
        with pytest.raises(CheckpointError, match=problem) as err:
            load_ranker(path)
        assert "\n" not in str(err.value)
    assert load_ranker(tmp_path / "ok.pt").hidden == 8


def test_the_shipped_ranked_expert_plays_behind_any_shield():
    spec = resolve_controller("expert_ranked+safer")
    assert (CHECKPOINT_DIR / RANKER_FILE).is_file()
    env = hierzoo.raw_env(**STRESS.env_kwargs() | {"max_steps": 6}, **spec.env_kwargs())
    record = run_episode(env, spec.make_planner(), STRESS, STRESS.episodes[CONGESTED],
                         episode_seed(0, CONGESTED), spec.name, 6)
    env.close()
    assert record["steps"] >= 1 and record["failure_mode"] != "error"


def test_expert_ranked_takes_a_ranker_as_its_checkpoint_and_refuses_anything_else(tmp_path):
    save_ranker(tmp_path / "seed1.pt", CandidateRanker(hidden=8))
    spec = resolve_controller("expert_ranked", tmp_path / "seed1.pt")
    assert spec.make_planner().ranker.hidden == 8
    with pytest.raises(CheckpointError, match="not a hierzoo candidate ranker"):
        resolve_controller("expert_ranked", CHECKPOINT_DIR / "hier.pt")
    with pytest.raises(ValueError, match="takes no checkpoint"):
        resolve_controller("expert", tmp_path / "seed1.pt")


def test_escalation_simulates_the_whole_list_only_when_the_rankers_first_fall_short():
    """``escalate_above`` 0 escalates every danger step: the flows of the whole list, as the
    expert pays; above any loading it never does: the ranked expert's own flows."""
    full, full_seen = _play(ExpertPlanner(), steps=1)
    torch.manual_seed(0)
    ranker = CandidateRanker()
    always = ExpertPlanner(ranker=ranker, rank_top=3, escalate_above=0.0)
    never = ExpertPlanner(ranker=ranker, rank_top=3, escalate_above=10.0)
    ranked = ExpertPlanner(ranker=ranker, rank_top=3)
    flows = [_play(p, steps=1)[0]["simulations"] for p in (always, never, ranked)]
    assert flows[0] == full["simulations"] == 1 + len(full_seen[0][1]) and always.escalations == 1
    assert flows[1] == flows[2] == 4 and never.escalations == 0
    first5 = ExpertPlanner(ranker=ranker, rank_top=3, escalate_above=0.0, escalate_top=5)
    assert _play(first5, steps=1)[0]["simulations"] == 6  # do nothing and the ranker's first 5
    with pytest.raises(ValueError, match="escalate_top"):
        ExpertPlanner(escalate_top=0)


def test_an_ensemble_averages_its_members_and_a_file_of_one_network_still_loads(tmp_path):
    """``members`` networks, saved and read back, score the mean of their scores; a file
    written before ensembles (``expert_ranker_v1.pt``, keys ``net.*``) loads as one member."""
    torch.manual_seed(0)
    ensemble = CandidateRanker(hidden=8, members=3)
    rows = torch.rand(7, ROW_DIM)
    mean = torch.stack([ensemble(rows, m) for m in range(3)]).mean(dim=0)
    assert torch.allclose(ensemble(rows), mean)
    assert not torch.allclose(ensemble(rows, 0), ensemble(rows, 1))  # initialised apart
    save_ranker(tmp_path / "ens.pt", ensemble)
    loaded = load_ranker(tmp_path / "ens.pt")
    assert loaded.members == 3 and torch.allclose(loaded(rows), mean)
    assert load_ranker(CHECKPOINT_DIR / RANKER_FILE).members == 5  # the shipped ensemble
    v1 = torch.load(CHECKPOINT_DIR / "expert_ranker_v1.pt", weights_only=True)
    assert "members" not in v1["config"]  # written before ensembles
    first = load_ranker(CHECKPOINT_DIR / "expert_ranker_v1.pt")
    assert first.members == 1 and torch.equal(first.nets[0][0].weight, v1["model"]["net.0.weight"])
    with pytest.raises(ValueError, match="members"):
        CandidateRanker(members=0)


def test_the_script_trains_every_member_of_an_ensemble(tmp_path):
    out = tmp_path / "ens"
    assert rank_expert.main(["--out", str(out), "--episodes", "3", "--epochs", "2",
                             "--eval-every", "1", "--workers", "1", "--shifts", "12",
                             "--members", "2"]) == 0
    ranker = load_ranker(out / "ranker.pt")
    torch.manual_seed(0)
    untrained = CandidateRanker(hidden=64, members=2)  # the script's seed-0 initialisation
    for m in range(2):
        assert not torch.equal(ranker.nets[m][0].weight, untrained.nets[m][0].weight)
