"""hierzoo.training: the scripts' command line, checkpoints and RNG states, the log."""

from __future__ import annotations

import csv
import random
from dataclasses import asdict, dataclass

import numpy as np
import pytest
import torch

from hierzoo.planners.policy import CheckpointError, RowPolicy, save_checkpoint
from hierzoo.training import cli
from hierzoo.training.checkpoints import (
    load_initial_weights,
    load_training_checkpoint,
    rng_states,
    sampling_generators,
    set_rng_states,
)
from hierzoo.training.logging import Logger


@dataclass
class Args:
    steps: int = 10
    """environment steps"""
    rate: float = 0.5
    """a learning rate"""
    name: str = "run"
    """where the run goes"""
    progress: bool = True
    """show a bar"""
    out: str = "runs/x"
    """run directory"""


def steps_positive(args: Args) -> str:
    return "" if args.steps >= 1 else f"--steps must be >= 1, not {args.steps}"


def test_cli_flags_help_and_given_names(capsys):
    args, given = cli.parse_args(Args, ["--steps", "3", "--no-progress"], "test")
    assert (args.steps, args.rate, args.progress, given) == (3, 0.5, False, {"steps", "progress"})
    with pytest.raises(SystemExit):
        cli.parse_args(Args, ["--help"], "test")
    assert "environment steps (default: 10)" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--steps", "many"], "argument --steps: invalid int value: 'many'"),
    (["--steps", "0"], "--steps must be >= 1, not 0"),
    (["--stpes", "3"], "unrecognized arguments: --stpes 3"),
])
def test_cli_errors_are_one_usage_line_and_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.parse_args(Args, argv, "test", steps_positive)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith(message) and err[0].startswith("usage:")


def test_cli_refuses_a_field_it_cannot_parse():
    @dataclass
    class Listy:
        sizes: list = None
        """sizes"""

    with pytest.raises(TypeError, match="Listy.sizes"):
        cli.parse_args(Listy, [], "test")


def training_payload(args: Args, gen: torch.Generator, env_gens: list) -> dict:
    net = RowPolicy(hidden=8)
    return {"model": net.state_dict(), "config": net.config(), "mode": "flat",
            "args": asdict(args), "optimizer": torch.optim.Adam(net.parameters()).state_dict(),
            "rng": rng_states(gen, env_gens), "update": 2, "global_step": 64}


def test_checkpoint_round_trip_restores_every_generator(tmp_path):
    gen, env_gens = torch.Generator().manual_seed(3), sampling_generators(3, 2)
    random.seed(1), np.random.seed(1), torch.manual_seed(1)
    save_checkpoint(tmp_path / "checkpoint.pt", training_payload(Args(steps=7), gen, env_gens))

    def draws() -> list:
        return [random.random(), float(np.random.rand()), float(torch.rand(1)),
                float(torch.rand(1, generator=gen)), *(float(g.random()) for g in env_gens)]

    first = draws()
    data, args = load_training_checkpoint(tmp_path, Args(steps=99), {"steps"}, {"steps"},
                                          "test.py")
    assert (args.steps, args.out, data["update"]) == (99, str(tmp_path), 2)
    set_rng_states(data["rng"], gen, env_gens)
    assert draws() == first


def test_resume_refuses_bad_checkpoints_in_one_line(tmp_path):
    gen, env_gens = torch.Generator(), sampling_generators(0, 1)
    save_checkpoint(tmp_path / "checkpoint.pt", training_payload(Args(), gen, env_gens))
    with pytest.raises(CheckpointError, match="made with --name run, this run asks other"):
        load_training_checkpoint(tmp_path, Args(name="other"), {"name"}, (), "test.py")

    policy = training_payload(Args(), gen, env_gens)
    save_checkpoint(tmp_path / "policy.pt", {k: policy[k] for k in ("model", "config")})
    with pytest.raises(CheckpointError, match="not a training checkpoint"):
        load_training_checkpoint(tmp_path / "policy.pt", Args(), set(), (), "test.py")

    good = (tmp_path / "checkpoint.pt").read_bytes()
    (tmp_path / "checkpoint.pt").write_bytes(good[: len(good) // 3])
    with pytest.raises(CheckpointError) as exc:
        load_training_checkpoint(tmp_path, Args(), set(), (), "test.py")
    assert "corrupt" in str(exc.value) and "\n" not in str(exc.value)


def test_initial_weights_must_match_the_run(tmp_path):
    net = RowPolicy(hidden=8)
    save_checkpoint(tmp_path / "p.pt", {"model": net.state_dict(), "config": net.config(),
                                        "mode": "hierarchical"})
    fresh = RowPolicy(hidden=8)
    load_initial_weights(fresh, tmp_path / "p.pt", "hierarchical", 8, 1)
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in fresh.state_dict().items())
    with pytest.raises(CheckpointError, match="holds a hierarchical policy"):
        load_initial_weights(fresh, tmp_path / "p.pt", "flat", 8, 1)
    with pytest.raises(CheckpointError, match="hidden 8, this run --hidden 16"):
        load_initial_weights(RowPolicy(hidden=16), tmp_path / "p.pt", "hierarchical", 16, 1)


def test_logger_keeps_the_rows_up_to_a_resumed_step(tmp_path, monkeypatch):
    from tensorboard.summary.writer import event_file_writer

    # the killed run's event file gets TensorBoard's counter 9, the resumed one's 10: in the
    # same second, "...10" would sort (and be read) first, and the purge would drop the wrong
    # events (this failed once in a suite run)
    monkeypatch.setattr(event_file_writer, "_global_uid", event_file_writer.AtomicCounter(9))
    columns = ["global_step", "update", "charts/x", "losses/y"]
    log = Logger(tmp_path, columns)
    for update in (1, 2, 3):
        log.log({"global_step": 1000 * update, "update": update, "charts/x": update / 3,
                 "losses/y": None})
    log.close()
    log = Logger(tmp_path, columns, resume_step=2000)  # the checkpoint of update 2
    log.log({"global_step": 3000, "update": 3, "charts/x": 7.0})
    log.close()
    with (tmp_path / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["global_step"], r["charts/x"], r["losses/y"]) for r in rows] == \
        [("1000", "0.333333", ""), ("2000", "0.666667", ""), ("3000", "7", "")]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path))
    events.Reload()  # the killed run's update 3 is purged, the checkpoint's update 2 kept
    assert [(e.step, e.value) for e in events.Scalars("charts/x")] == \
        [(1000, pytest.approx(1 / 3)), (2000, pytest.approx(2 / 3)), (3000, 7.0)]
    assert "losses/y" not in events.Tags()["scalars"]  # None: no scalar
