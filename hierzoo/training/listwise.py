"""Listwise training of a scorer of candidates: soft labels over each state's candidates.

The expert's ranker (``train/rank_expert.py``: mass on the least loaded) and the student of
concrete moves (``train/imitate_moves.py``: mass on the moves whose futures survive) learn
the same way: a cross-entropy between the label and the softmax of the scores over one
state's candidates, states padded into batches, each ensemble member on its own batches.
"""

from __future__ import annotations

import csv
import os

import numpy as np
import torch

from hierzoo.agents.candidate_rows import CandidateRanker
from hierzoo.atomic import atomic_write


def padded(batch: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rows (B, N, width), soft labels (B, N) and a mask of real candidates (B, N)."""
    width = max(len(r) for r, _ in batch)
    rows = np.zeros((len(batch), width, batch[0][0].shape[1]), dtype=np.float32)
    labels = np.zeros((len(batch), width), dtype=np.float32)
    mask = np.zeros((len(batch), width), dtype=bool)
    for i, (r, y) in enumerate(batch):
        rows[i, :len(r)], labels[i, :len(r)], mask[i, :len(r)] = r, y, True
    return torch.as_tensor(rows), torch.as_tensor(labels), torch.as_tensor(mask)


def soft_label(cost: np.ndarray, temperature: float) -> np.ndarray:
    """Mass on the candidates of finite ``cost``, the cheapest most (``softmax(-(cost -
    min) / temperature)``; an infinite cost gets none)."""
    z = np.where(np.isfinite(cost), -(cost - cost[np.isfinite(cost)].min()) / temperature, -np.inf)
    e = np.exp(z - z.max())
    return e / e.sum()


def train_epoch(ranker: CandidateRanker, optimisers: list[torch.optim.Optimizer],
                labels: list[tuple[np.ndarray, np.ndarray]], batch: int,
                rng: np.random.Generator) -> float:
    """One pass of every member over ``labels`` ((rows, soft label) per state), each on its
    own shuffled batches; the mean listwise cross-entropy per state."""
    ranker.train()
    total = 0.0
    for member, opt in enumerate(optimisers):
        order = rng.permutation(len(labels))
        for start in range(0, len(labels), batch):
            rows, target, mask = padded([labels[i] for i in order[start:start + batch]])
            logp = torch.log_softmax(ranker(rows, member).masked_fill(~mask, -torch.inf), dim=1)
            loss = -(target * logp.masked_fill(~mask, 0.0)).sum(dim=1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(rows) / len(optimisers)
    return total / len(labels)


def split_by_episode(states: list[tuple], held_out: float, rng: np.random.Generator
                     ) -> tuple[list[tuple], list[tuple]]:
    """(training, held-out) states, whole episodes apart (a state's first field is its
    episode), ``held_out`` of the episodes (at least one) held out; with a single episode
    both are every state."""
    episodes = sorted({s[0] for s in states})
    held = set(rng.choice(episodes, size=max(1, round(len(episodes) * held_out)),
                          replace=False).tolist())
    train = [s for s in states if s[0] not in held]
    test = [s for s in states if s[0] in held]
    return (train, test) if train else (states, test or states)


def write_curve(path: str | os.PathLike, curve: list[dict[str, float]]) -> None:
    """The learning curve (one row per measurement) to ``path`` as CSV, atomically."""

    def write(fh) -> None:
        writer = csv.DictWriter(fh, fieldnames=list(curve[0]))
        writer.writeheader()
        writer.writerows(curve)

    atomic_write(path, write)
