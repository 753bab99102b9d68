"""Training episodes on the right side of the train/eval split: the training pool.

Shared by ``train/ppo.py`` and ``train/imitate.py``: the locked-outage cases free for
training and a validation set drawn from them. The sampler that starts each training
episode is :class:`hierzoo.training.collector.EpisodeSampler`.
"""

from __future__ import annotations

from hierzoo.evaluation.scenarios import (
    EPISODE_STEPS,
    EpisodeSpec,
    Scenario,
    stress_data,
)

CASE14 = "l2rpn_case14_sandbox"
#: Where the split comes from (recorded in every checkpoint).
SPLIT = "hierzoo.evaluation.scenarios.training_start_allowed"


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
