"""One set of weights on any grid; checkpoints that fail loudly and never half-written."""

from __future__ import annotations

import pytest
import torch
from conftest import CASE14, ICAPS

import hierzoo
from hierzoo.agents.policy import (
    CheckpointError,
    PolicyPlanner,
    RowPolicy,
    load_policy,
    save_checkpoint,
)


@pytest.mark.parametrize("mode", ["hierarchical", "flat"])
def test_same_weights_score_every_grid(mode):
    torch.manual_seed(0)
    planner = PolicyPlanner(RowPolicy(), mode)
    for grid in (CASE14, ICAPS, "rte_case118_example"):
        env = hierzoo.env(grid=grid, mode=mode)
        env.reset(seed=0)
        obs = env.observe("planner_0")
        action = planner.act(obs)
        assert obs["action_mask"][action] == 1


def test_checkpoint_round_trip_and_errors(tmp_path):
    net = RowPolicy(hidden=16)
    path = tmp_path / "p.pt"
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(), "mode": "flat"})
    loaded, meta = load_policy(path)
    assert meta["mode"] == "flat" and loaded.hidden == 16
    assert [p.name for p in tmp_path.iterdir()] == ["p.pt"]  # no temporary file left behind

    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "missing.pt")
    run = tmp_path / "run"  # a training run directory reads as the checkpoint inside it
    run.mkdir()
    with pytest.raises(CheckpointError, match="run directory .*run holds no checkpoint.pt"):
        load_policy(run)
    (run / "checkpoint.pt").write_bytes(path.read_bytes())
    assert load_policy(run)[1]["mode"] == "flat"
    (run / "checkpoint.pt").unlink()
    (tmp_path / "bad.pt").write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(tmp_path / "bad.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a hierzoo policy"):
        load_policy(tmp_path / "other.pt")
    save_checkpoint(path, {"model": net.state_dict(), "config": {"row_dim": 3, "hidden": 16}})
    with pytest.raises(CheckpointError, match="retrain"):
        load_policy(path)
