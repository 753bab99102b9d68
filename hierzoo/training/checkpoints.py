"""A training run's checkpoint: resuming it, starting from another's weights, RNG states.

The file itself is written by :func:`hierzoo.planners.policy.save_checkpoint` (atomically: a
temporary file, then a rename) and read back weights-only by
:func:`hierzoo.planners.policy.load_checkpoint`, so everything here is tensors and plain
types: a numpy generator's key, for one, is stored as a tensor.
"""

from __future__ import annotations

import dataclasses
import random
import sys
from collections.abc import Collection
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from torch import nn

from hierzoo.atomic import check_writable_dir
from hierzoo.evaluation.outputs import git_version
from hierzoo.planners.policy import (
    DEPLOYMENT_KEYS,
    CheckpointError,
    check_planners,
    checkpoint_file,
    load_checkpoint,
)

A = TypeVar("A")
#: What a checkpoint must hold to be resumed (a policy checkpoint holds only the weights).
TRAINING_KEYS = ("args", "optimizer", "rng", "update", "global_step")


def code_version() -> str:
    """The git commit of this code (``-dirty`` when tracked files differ from it)."""
    return git_version(short=False) or "unknown"


def new_run_dir(out: Path, resuming: bool, marks: Collection[str] = ("checkpoint.pt",)) -> Path:
    """``out``, created and checked writable, for a run. A new run (not ``resuming``) refuses
    a directory holding another run's ``marks`` (files it would overwrite): one
    :class:`~hierzoo.planners.policy.CheckpointError` naming the way out, before any work."""
    held = [m for m in marks if (out / m).is_file()]
    if held and not resuming:
        raise CheckpointError(f"--out {out} already holds a run ({', '.join(held)}): --resume "
                              f"{out} to continue it, or give another --out")
    try:
        check_writable_dir(out)
    except OSError as exc:
        raise CheckpointError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return out


def check_known_args(saved: dict[str, Any], cls: type, where: str, trainer: str) -> None:
    """A :class:`~hierzoo.planners.policy.CheckpointError` when a run's saved arguments name
    fields the dataclass ``cls`` lacks: ``where`` was made by another script than ``trainer``."""
    unknown = sorted(set(saved) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise CheckpointError(f"{where} was made with arguments {trainer} does not take "
                              f"({', '.join(unknown)}): resume it with the script that wrote it")


def load_training_checkpoint(path: Path, args: A, given: Collection[str],
                             resumable: Collection[str], trainer: str) -> tuple[dict, A]:
    """The checkpoint to resume and the run's arguments, those of the killed run with the
    ``resumable`` flags this run gives; any other flag given must equal the saved one.
    Every mismatch is one :class:`CheckpointError` naming the flag (``trainer`` names the
    script in the message)."""
    path = checkpoint_file(path)
    data = load_checkpoint(path)
    missing = [k for k in TRAINING_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} is a policy, not a training checkpoint "
                              f"(no {', '.join(missing)}): it cannot be resumed")
    saved, cls = data["args"], type(args)
    check_known_args(saved, cls, f"checkpoint {path}", trainer)
    for name in sorted(set(given) - set(resumable)):
        if getattr(args, name) != saved.get(name):
            flag = "--" + name.replace("_", "-")
            raise CheckpointError(f"checkpoint {path} was made with {flag} {saved.get(name)}, "
                                  f"this run asks {getattr(args, name)}: drop the flag or "
                                  "start a new run")
    merged = cls(**{**dataclasses.asdict(cls()), **saved,
                    **{k: getattr(args, k) for k in set(given) & set(resumable)}})
    if "out" not in given:
        merged.out = str(path.parent)
    return data, merged


def load_initial_weights(net: nn.Module, path: Path, mode: str, hidden: int,
                         planners: int) -> dict[str, Any]:
    """``--init-from``: the weights of a policy checkpoint (e.g. ``train/imitate.py``'s), whose
    mode and width must be this run's; the optimiser and everything else start fresh.
    Returns its deployment keys (:data:`hierzoo.planners.policy.DEPLOYMENT_KEYS`), which the
    run's checkpoints keep, so that a fine-tuned student plays as its imitated weights did."""
    path = checkpoint_file(path)
    data = load_checkpoint(path)
    if data.get("mode", "hierarchical") != mode:
        raise CheckpointError(f"--init-from {path} holds a {data.get('mode')} policy, this run "
                              f"trains a {mode} one")
    if data["config"].get("hidden") != hidden:
        raise CheckpointError(f"--init-from {path} has hidden {data['config'].get('hidden')}, "
                              f"this run --hidden {hidden}")
    check_planners(data, planners, path)
    net.load_state_dict(data["model"])
    return {k: data[k] for k in DEPLOYMENT_KEYS if k in data}


def sampling_generators(seed: int, n: int) -> list[np.random.Generator]:
    """One action-sampling generator per env, seeded by (seed, index) like its episodes."""
    return [np.random.default_rng(np.random.SeedSequence([seed, i, 1])) for i in range(n)]


def rng_states(gen: torch.Generator, env_gens: list[np.random.Generator]) -> dict[str, Any]:
    """Every RNG state as tensors and plain types (checkpoints are loaded weights-only)."""
    name, key, pos, has_gauss, gauss = np.random.get_state()
    return {"python": random.getstate(),
            "numpy": (name, torch.from_numpy(key.astype(np.int64)), pos, has_gauss, gauss),
            "torch": torch.get_rng_state(), "sampling": gen.get_state(),
            "env_sampling": [g.bit_generator.state for g in env_gens]}


def set_rng_states(states: dict[str, Any], gen: torch.Generator,
                   env_gens: list[np.random.Generator]) -> None:
    """Restore what :func:`rng_states` saved: the global generators, ``gen`` and ``env_gens``."""
    random.setstate(states["python"])
    name, key, *rest = states["numpy"]
    np.random.set_state((name, np.asarray(key).astype(np.uint32), *rest))
    torch.set_rng_state(states["torch"])
    gen.set_state(states["sampling"])
    for g, state in zip(env_gens, states.get("env_sampling", ()), strict=False):
        g.bit_generator.state = state  # absent in the older synchronised learner's: fresh seeds


def check_replay(resumed: dict, next_obs: torch.Tensor, next_mask: torch.Tensor, where: str,
                 version: str) -> None:
    """A resumed PPO run's workers must stand where the killed run's stood (their first
    observation and mask, saved in the checkpoint; a CheckpointError if not)."""
    saved_obs, saved_mask = resumed["next_obs"], resumed["next_mask"]
    if not (torch.equal(next_obs, saved_obs.reshape(next_obs.shape))
            and torch.equal(next_mask, saved_mask.reshape(next_mask.shape))):
        raise CheckpointError(f"checkpoint in {where} does not replay: the workers' "
                              "episodes end elsewhere (grid data or hierzoo changed)")
    if resumed.get("code_version") != version:
        print(f"note: checkpoint made by code {resumed.get('code_version')}, this is {version}",
              file=sys.stderr)
