"""Training episodes on the right side of the train/eval split: where each one starts.

Shared by ``train/ppo.py`` and ``train/imitate.py``: a seeded :class:`EpisodeSampler` per
worker draws chronic, start and (for a fraction of episodes) a locked outage from the
training pool of the committed stress cases, never at a point the evaluation reserves
(:func:`hierzoo.evaluation.scenarios.training_start_allowed`).
"""

from __future__ import annotations

import ast
import inspect
from typing import Any

import numpy as np

from hierzoo.evaluation.scenarios import (
    EPISODE_STEPS,
    EpisodeSpec,
    Scenario,
    stress_data,
    training_start_allowed,
)

CASE14 = "l2rpn_case14_sandbox"
#: Where the split comes from (recorded in every checkpoint).
SPLIT = "hierzoo.evaluation.scenarios.training_start_allowed"
#: Pool outage episodes start this many steps (at most, at least 1) off the pool case.
START_JITTER = 24


def start_allowed(grid: str, chronic: int, start: int) -> bool:
    """May a training episode start at (chronic, start)? The evaluation's points are not.

    case14 is split by hierzoo.evaluation.scenarios; other grids have no reserved points here (they are
    the evaluation's zero-shot grids: training on them is the user's own experiment).
    """
    if grid != CASE14:
        return start >= 1
    return start >= 1 and training_start_allowed(chronic, start, grid)


def training_pool(grid: str) -> tuple[list[dict], set[tuple[int, int, int]]]:
    """Locked-outage cases free for training on ``grid``, and the evaluation's cases (none
    for a grid the committed cases are not on; a missing case file is an error)."""
    data = stress_data()
    if data.get("grid") != grid:
        return [], set()
    pool = [c for c in data["cases"] if not c["eval"]]
    held = {(c["chronic_index"], c["start"], c["line"]) for c in data["cases"] if c["eval"]}
    return pool, held


def validation_scenario(grid: str, n: int) -> Scenario | None:
    """A small fixed validation set for learning curves: ``n`` training-pool outages spread
    evenly over the pool, each at its own start (training plays them 1 to START_JITTER steps
    off). It measures how well the planner handles the outages it trains on, not how it
    generalises: that is the evaluation's job. None for a grid without a pool."""
    pool, _ = training_pool(grid)
    if not pool or n < 1:
        return None
    picks = [pool[round(i * (len(pool) - 1) / max(n - 1, 1))] for i in range(min(n, len(pool)))]
    episodes = tuple(EpisodeSpec(i, c["chronic"], c["chronic_index"], c["start"], c["line"],
                                 c["id"]) for i, c in enumerate(picks))
    return Scenario("validation", grid, f"{len(episodes)} training-pool outages at their "
                    "own starts", episodes, EPISODE_STEPS, locked_outages=True)


class EpisodeSampler:
    """Draws each episode's reset (seed and options) from its own seeded generator."""

    def __init__(self, seed: int, index: int, grid: str, n_chronics: int, chronic_len: int,
                 n_line: int, max_steps: int, outage_frac: float, pool: list[dict],
                 held_out: set[tuple[int, int, int]]):
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
        self.grid = grid
        self.n_chronics, self.n_line, self.outage_frac = n_chronics, n_line, outage_frac
        self.last_start = max(chronic_len - max_steps, 1)  # grid2op wants "init ts" >= 1
        self.pool, self.held_out = pool, held_out

    def _start(self, chronic: int, around: int | None = None) -> int:
        while True:
            if around is None:
                start = int(self.rng.integers(1, self.last_start + 1))
            else:
                shift = int(self.rng.integers(1, START_JITTER + 1)) * int(self.rng.choice([-1, 1]))
                start = int(np.clip(around + shift, 1, self.last_start))
            if start_allowed(self.grid, chronic, start):
                return start

    def sample(self) -> dict[str, Any]:
        rng, lines = self.rng, []
        if rng.random() < self.outage_frac:
            if self.pool:
                case = self.pool[int(rng.integers(len(self.pool)))]
                chronic, lines = case["chronic_index"], [case["line"]]
                start = self._start(chronic, around=case["start"])
            else:
                chronic = int(rng.integers(self.n_chronics))
                lines = [int(rng.integers(self.n_line))]
                start = self._start(chronic)
        else:
            chronic = int(rng.integers(self.n_chronics))
            start = self._start(chronic)
        assert not lines or (chronic, start, lines[0]) not in self.held_out
        options = {"time serie id": chronic, "init ts": start, "outage_lines": lines}
        return {"seed": int(rng.integers(2**31 - 1)), "options": options}

    def state(self) -> dict:
        return self.rng.bit_generator.state

    def set_state(self, state: dict) -> None:
        self.rng.bit_generator.state = state



def field_docs(cls: type) -> dict[str, str]:
    """The string literal under each field of a dataclass (what tyro shows CleanRL users)."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr):
            if isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = nxt.value.value
    return docs
