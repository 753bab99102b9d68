"""The planner's network: one set of weights that scores actions on a grid of any size.

Each action arrives as a row of size-agnostic features (:mod:`hierzoo.actions.features`). A shared
encoder (two hidden ReLU layers, as in the paper's appendix) embeds every row; masked mean
and max pooling over the legal rows give the global context; each row's logit comes from
its embedding beside that context, and the value from the context alone. Nothing depends
on the number of rows, so a planner trained on case14 runs unchanged on icaps or case118.

Checkpoints are written atomically (temporary file, then rename) and checked on load.
They are data, not code: they hold tensors and plain Python types only (RNG states
included) and are read with ``torch.load(weights_only=True)``, so a shared file that holds
anything else is refused with a :class:`CheckpointError` before any of it runs.
"""

from __future__ import annotations

import io
import os
import pickle
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from hierzoo.actions.features import ROW_DIM
from hierzoo.atomic import atomic_write
from hierzoo.checks import checked_numbers
from hierzoo.planner import Planner, PlannerContext

CHECKPOINT_FORMAT = "hierzoo-policy-v1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, or made for something else."""


class RowPolicy(nn.Module):
    """Masked categorical actor and critic over a variable number of action rows."""

    def __init__(self, row_dim: int = ROW_DIM, hidden: int = 64):
        super().__init__()
        self.row_dim, self.hidden = row_dim, hidden
        self.encoder = nn.Sequential(
            nn.Linear(row_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.actor = nn.Sequential(nn.Linear(3 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.critic = nn.Sequential(nn.Linear(2 * hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, rows: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``rows`` [B, A, row_dim], ``mask`` [B, A] (bool) → masked logits [B, A], value [B].

        Every row's logit is ``actor([h_row, context])``; the context's share of the first
        actor layer is computed once per sample, not once per row (91 rows on case14 flat).
        """
        h = self.encoder(rows)  # >= 0 (ReLU last): zeroed illegal rows leave the legal max,
        hm = h * mask.unsqueeze(-1)  # and no legal row pools to 0
        count = mask.sum(dim=1, keepdim=True).clamp(min=1)
        context = torch.cat([hm.sum(dim=1) / count, hm.amax(dim=1)], dim=-1)
        first, weight = self.actor[0], self.actor[0].weight
        shared = nn.functional.linear(context, weight[:, self.hidden:], first.bias)
        z = torch.relu(h @ weight[:, :self.hidden].T + shared.unsqueeze(1))
        logits = self.actor[2](z).squeeze(-1).masked_fill(~mask, -1e9)
        return logits, self.critic(context).squeeze(-1)

    def config(self) -> dict[str, int]:
        return {"row_dim": self.row_dim, "hidden": self.hidden}


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write ``payload`` (must hold ``model`` and ``config``) atomically to ``path``.

    The bytes are read back with the safe loader first, so a payload holding anything
    but tensors and plain types (a numpy array, say) is refused here, not by its readers.
    """
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, **payload}, buffer)
    try:
        torch.load(io.BytesIO(buffer.getvalue()), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        what = _refused_global(exc) or "an object torch's safe loader refuses"
        raise CheckpointError(f"checkpoint {path} not written: its payload holds "
                              f"{what}; store tensors and plain types") from None
    atomic_write(path, lambda fh: fh.write(buffer.getvalue()), binary=True)


#: The checkpoint a training run directory holds (``train/ppo.py``, ``train/imitate.py``).
RUN_CHECKPOINT = "checkpoint.pt"


def checkpoint_file(path: str | os.PathLike) -> Path:
    """``path`` itself, or for a run directory the checkpoint inside it."""
    path = Path(path)
    return path / RUN_CHECKPOINT if path.is_dir() else path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint (a .pt file or a run directory holding one); every
    problem is one clear :class:`CheckpointError`."""
    path = checkpoint_file(path)
    if not path.is_file() and path.name == RUN_CHECKPOINT and path.parent.is_dir():
        raise CheckpointError(f"run directory {path.parent} holds no {RUN_CHECKPOINT}: its "
                              "run saved nothing yet, or pass the path of a .pt file")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist: train one with train/ppo.py "
                              "or pass the path of an existing .pt file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        what = _refused_global(exc)
        if what is None:  # not a global refused: bytes that are no pickle torch writes
            raise CheckpointError(f"checkpoint {path} is corrupt or not a torch file "
                                  "(UnpicklingError): retrain or restore it") from None
        hint = (": a checkpoint from before numpy arrays were dropped (issue 15); retrain it, "
                "or convert a trusted one once with train/convert_checkpoint.py of commit "
                "fec2e0e" if what.startswith("numpy") else "")
        raise CheckpointError(f"checkpoint {path} holds {what}, not only tensors and plain "
                              f"types: refused unread (nothing in it was run){hint}") from None
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a bad file
        raise CheckpointError(f"checkpoint {path} is corrupt or not a torch file "
                              f"({type(exc).__name__}): retrain or restore it") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a hierzoo policy ({CHECKPOINT_FORMAT})")
    if "model" not in data or "config" not in data:
        raise CheckpointError(f"checkpoint {path} lacks its weights or config: it is truncated")
    if not isinstance(data["config"], dict) or data["config"].get("row_dim") != ROW_DIM:
        row_dim = data["config"].get("row_dim") if isinstance(data["config"], dict) else None
        raise CheckpointError(f"checkpoint {path} was made for rows of {row_dim} "
                              f"features, this hierzoo uses {ROW_DIM}: retrain it")
    return data


#: How a checkpoint's planners share weights: ``shared`` (one RowPolicy for every zone, the
#: only kind train/ppo.py writes) or ``independent`` (one set of weights per planner).
SHARING = ("shared", "independent")


def check_planners(data: dict[str, Any], planners: int, path: str | os.PathLike = "") -> None:
    """Refuse to run checkpoint ``data`` as ``planners`` planners when its policy cannot.

    A shared-parameter RowPolicy scores rows of any number and any zone, so it runs as any
    number of planners, whatever it was trained for (``data["planners"]``, 1 in checkpoints
    that predate the flag); weights kept per planner run only as that many."""
    trained = data.get("planners", 1)
    sharing = data.get("sharing", "shared")
    if isinstance(trained, bool) or not isinstance(trained, int) or trained < 1:
        raise CheckpointError(f"checkpoint {path} records planners={trained!r}, not an "
                              "integer >= 1: it is corrupt")
    if sharing not in SHARING:
        raise CheckpointError(f"checkpoint {path} records sharing={sharing!r}: this hierzoo "
                              f"knows {', '.join(SHARING)}")
    if sharing == "independent" and planners != trained:
        raise CheckpointError(f"checkpoint {path} holds independent weights for {trained} "
                              f"planners, asked to run {planners}: use --planners {trained} "
                              "or a shared-parameter checkpoint")


def _refused_global(exc: Exception) -> str | None:
    """The name torch's safe unpickler refused to import (its message spans many lines),
    ``None`` when it refused something else (a corrupt file's bytes)."""
    found = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
    return found.group(1) if found else None


def load_policy(path: str | os.PathLike) -> tuple[RowPolicy, dict[str, Any]]:
    """The network stored in a checkpoint, in eval mode, with the checkpoint's metadata."""
    data = load_checkpoint(path)
    net = RowPolicy(**data["config"])
    try:
        net.load_state_dict(data["model"])
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path} does not match the policy network: {exc}"
                              .splitlines()[0]) from None
    net.eval()
    return net, data


def act_mask(observation: dict[str, np.ndarray], act_above: float | None) -> torch.Tensor:
    """The view's action mask, with do nothing (action 0) masked out when the view's max ρ
    is above ``act_above`` and another action is legal (see :class:`PolicyPlanner`)."""
    mask = torch.as_tensor(np.asarray(observation["action_mask"]), dtype=torch.bool)
    if (act_above is not None and mask[1:].any()
            and float(observation["observation"][0][0]) > act_above):
        mask = mask.clone()
        mask[0] = False
    return mask


#: The optional top-level keys of a checkpoint that say how its weights are deployed
#: (``act_above`` for :class:`PolicyPlanner`, ``search`` for
#: :class:`hierzoo.planners.guided.GuidedPlanner`; the checkpoints README's "Deployment keys"):
#: a run started from a checkpoint (``train/ppo.py --init-from``) keeps them.
DEPLOYMENT_KEYS = ("act_above", "search")


class PolicyPlanner(Planner):
    """A learned planner: the network's most likely legal action (or a sample).

    One observation at a time gains nothing from torch's thread pool, whose idle threads
    spin on the CPU the grid needs: a process that only acts should call
    ``torch.set_num_threads(1)``, as evaluation workers and ``eval/bench.py`` do (the
    README's speed notes give the measured cost of the default pool).
    """

    name = "policy"

    def __init__(self, net: RowPolicy, mode: str, greedy: bool = True, seed: int | None = None,
                 act_above: float | None = None):
        """``act_above``: when the view's max ρ (every row's first feature) is above it and
        some other action is legal, do nothing is masked out: in danger the network chooses
        *what* to do, and the shield (``safer`` keeps an action only if it is predicted safe
        or less loaded than doing nothing) judges *whether* it pays. ``None``: never masked
        (the checkpoint's ``act_above`` key, absent from older checkpoints)."""
        self.net, self.mode, self.greedy, self.act_above = net, mode, greedy, act_above
        self.gen = torch.Generator().manual_seed(seed or 0)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, greedy: bool = True) -> PolicyPlanner:
        """The network alone, with the checkpoint's options (which planner a checkpoint
        deploys is :func:`hierzoo.controllers.load_planner`'s choice)."""
        return cls.from_policy(*load_policy(path), path, greedy)

    @classmethod
    def from_policy(cls, net: RowPolicy, data: dict[str, Any], path: str | os.PathLike,
                    greedy: bool = True) -> PolicyPlanner:
        """The planner of a loaded checkpoint (``data``; ``path`` names it in errors)."""
        act_above = data.get("act_above")
        try:
            checked_numbers(none_ok=True, act_above=act_above)
        except ValueError as exc:
            raise CheckpointError(f"checkpoint {path}: {exc}") from None
        return cls(net, data.get("mode", "hierarchical"), greedy, act_above=act_above)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.gen.manual_seed(seed)

    @torch.no_grad()
    def act(self, observation: dict[str, np.ndarray], context: PlannerContext | None = None) -> int:
        rows = torch.as_tensor(observation["observation"]).unsqueeze(0)
        mask = act_mask(observation, self.act_above).unsqueeze(0)
        logits, _ = self.net(rows, mask)
        if not self.greedy:
            return int(torch.multinomial(torch.softmax(logits, -1), 1, generator=self.gen))
        return int(logits.argmax(dim=-1))
