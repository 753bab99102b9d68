"""One set of weights on any grid; checkpoints that fail loudly and never half-written."""

from __future__ import annotations

import pytest
import torch
from conftest import CASE14, ICAPS

import hierzoo
from hierzoo.planners.policy import (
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


@pytest.mark.parametrize("keys, problem", [({"act_above": "0.9"}, "act_above must be a finite number"),
                                           ({"act_above": True}, "act_above must be a finite number")])
def test_a_hand_edited_deployment_key_is_one_clear_error(tmp_path, keys, problem):
    """A word where a flag or a number belongs was once taken: 'false' as true, '0.9' failing
    at every step."""
    net = RowPolicy(hidden=16)
    path = tmp_path / "p.pt"
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(),
                           "mode": "hierarchical", **keys})
    with pytest.raises(CheckpointError, match=problem) as err:
        PolicyPlanner.from_checkpoint(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_act_above_masks_do_nothing_only_in_danger_and_rides_in_the_checkpoint(tmp_path):
    import numpy as np

    from hierzoo.planners.policy import act_mask

    rows = np.zeros((3, 22), np.float32)
    view = {"observation": rows, "action_mask": np.array([1, 1, 0], np.int8)}
    rows[:, 0] = 0.94  # every row's first feature is the grid's max rho
    assert act_mask(view, 0.95).tolist() == [True, True, False]
    rows[:, 0] = 0.96
    assert act_mask(view, 0.95).tolist() == [False, True, False]
    assert act_mask(view, None).tolist() == [True, True, False]  # off: the view's mask
    alone = {"observation": rows, "action_mask": np.array([1, 0, 0], np.int8)}
    assert act_mask(alone, 0.95).tolist() == [True, False, False]  # nothing else legal

    torch.manual_seed(0)
    net = RowPolicy(hidden=8)
    with torch.no_grad():  # a network that prefers do nothing everywhere
        net.actor[2].bias.zero_()
        net.actor[2].weight.zero_()
    planner = PolicyPlanner(net, "hierarchical", act_above=0.95)
    assert planner.act(view) == 1
    rows[:, 0] = 0.5
    assert planner.act(view) == 0
    path = tmp_path / "p.pt"
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(),
                           "mode": "hierarchical", "act_above": 0.95})
    assert PolicyPlanner.from_checkpoint(path).act_above == 0.95
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(), "mode": "flat"})
    assert PolicyPlanner.from_checkpoint(path).act_above is None  # older checkpoints: off


