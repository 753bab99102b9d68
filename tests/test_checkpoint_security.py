"""Checkpoints are data, not code: a file that would run something is refused unread."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hierzoo.planners.policy import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    RowPolicy,
    load_checkpoint,
    load_policy,
    save_checkpoint,
)

REPO = Path(__file__).resolve().parents[1]


class _CreatesFile:
    """Unpickling this opens its target for writing: code run by merely loading a file."""

    def __init__(self, target: Path):
        self.target = target

    def __reduce__(self):
        return (open, (str(self.target), "w"))


def _crafted(tmp_path: Path) -> tuple[Path, Path]:
    """A checkpoint-shaped file whose unpickling would create ``marker``."""
    marker = tmp_path / "pwned"
    net = RowPolicy(hidden=8)
    payload = {"format": CHECKPOINT_FORMAT, "model": net.state_dict(), "config": net.config(),
               "mode": "hierarchical", "payload": _CreatesFile(marker)}
    path = tmp_path / "shared.pt"
    torch.save(payload, path)
    # the exploit is real: the unsafe loader runs it
    torch.load(path, weights_only=False)
    assert marker.exists()
    marker.unlink()
    return path, marker


def test_crafted_checkpoint_runs_nothing_and_is_one_line(tmp_path):
    path, marker = _crafted(tmp_path)
    for load in (load_checkpoint, load_policy):
        with pytest.raises(CheckpointError) as err:
            load(path)
        assert not marker.exists()
        message = str(err.value)
        assert "\n" not in message and "nothing in it was run" in message
        assert "io.open" in message  # names what it refused


def test_crafted_checkpoint_through_the_evaluation_cli(tmp_path):
    path, marker = _crafted(tmp_path)
    res = subprocess.run([sys.executable, str(REPO / "eval" / "evaluate.py"), "--controller",
                          "hier+shield", "--scenario", "stress", "--checkpoint", str(path),
                          "--episodes", "1",
                          "--out", str(tmp_path / "out.json")],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert res.returncode != 0 and not marker.exists()
    assert "refused unread" in res.stderr
    assert not (tmp_path / "out.json").exists()


def test_numpy_payload_is_refused_at_save_and_at_load(tmp_path):
    net = RowPolicy(hidden=8)
    with pytest.raises(CheckpointError, match="not written.*numpy"):
        save_checkpoint(tmp_path / "a.pt", {"model": net.state_dict(), "config": net.config(),
                                            "rng": np.zeros(3)})
    assert not (tmp_path / "a.pt").exists()
    torch.save({"format": CHECKPOINT_FORMAT, "model": net.state_dict(),
                "config": net.config(), "rng": np.zeros(3)}, tmp_path / "b.pt")
    with pytest.raises(CheckpointError, match="holds numpy.*retrain it.*of commit fec2e0e"):
        load_checkpoint(tmp_path / "b.pt")


@pytest.mark.parametrize("name", ["hier", "hier_ppo", "flat"])
def test_shipped_checkpoints_load_weights_only(name):
    path = REPO / "checkpoints" / f"{name}.pt"
    data = torch.load(path, map_location="cpu", weights_only=True)
    assert data["format"] == CHECKPOINT_FORMAT
    net, meta = load_policy(path)
    assert meta["mode"] == ("hierarchical" if name.startswith("hier") else "flat")
    if meta.get("trainer") == "train/imitate.py":  # its generators' states are tensors
        assert isinstance(meta["gen"], torch.Tensor) and isinstance(meta["search"], dict)
    else:  # train/ppo.py's numpy RNG state, converted once to a tensor (see checkpoints/README.md)
        assert isinstance(meta["rng"]["numpy"][1], torch.Tensor)
