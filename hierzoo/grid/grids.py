"""Making Grid2Op environments: bundled data only, LightSimBackend always, seeded.

Every grid hierzoo touches is built here, so the rest of the code never worries about
downloads (``test=True`` reads the data shipped inside the grid2op wheel), backends or
the default reward.
"""

from __future__ import annotations

import warnings
from typing import Any

import grid2op
from grid2op.Chronics import MultifolderWithCache
from grid2op.Environment import Environment
from grid2op.Reward import BaseReward
from lightsim2grid import LightSimBackend

from hierzoo import _grid2op
from hierzoo.grid.chronics import cache_chronics, cacheable, without_random_maintenance
from hierzoo.grid.rewards import MarginReward

#: The reward every hierzoo grid uses unless told otherwise. grid2op's own defaults
#: differ per grid (RedispReward on case14, AlarmReward in [-1, 1] on icaps); the margin
#: reward (L2RPN's sum of squared thermal margins, open lines scoring 0) means the same
#: thing on every grid (see :mod:`hierzoo.grid.rewards`).
DEFAULT_REWARD: type[BaseReward] = MarginReward


class UnknownGridError(ValueError):
    """Raised for a grid name that is not bundled with grid2op."""


def available_grids() -> list[str]:
    """Names of the grids shipped inside the grid2op wheel (usable offline)."""
    return sorted(grid2op.list_available_test_env())


def make_grid_env(
    grid: str = "l2rpn_case14_sandbox",
    *,
    seed: int | None = None,
    reward_class: type[BaseReward] | None = None,
    locked_outages: bool = False,
    cached_chronics: bool = True,
    **make_kwargs: Any,
) -> Environment:
    """Build a seeded Grid2Op env for a bundled grid, on LightSimBackend.

    ``locked_outages=True`` installs hierzoo's locked-outage opponent (see
    :mod:`hierzoo.grid.outages`) in place of the grid's own opponent, so that a forced outage
    asked for at reset cannot be undone by a reconnection, and turns off maintenance drawn
    at random (l2rpn_idf_2023's August chronic:
    :func:`~hierzoo.grid.chronics.without_random_maintenance`), so the locked lines are the
    episode's only outages and its seed does not choose others. ``cached_chronics`` (the
    default) keeps every chronic in memory when the grid's are plain files and no
    ``chronics_class`` is given, so resets read no file (:mod:`hierzoo.grid.chronics`; same
    episodes).
    """
    names = available_grids()
    if grid not in names:
        raise UnknownGridError(
            f"unknown grid {grid!r}: the bundled grids are {', '.join(names)}"
        )
    kwargs: dict[str, Any] = {"reward_class": reward_class or DEFAULT_REWARD}
    if locked_outages:
        from hierzoo.grid.outages import locked_outage_make_kwargs

        kwargs.update(locked_outage_make_kwargs())
        kwargs.update(without_random_maintenance(grid))
    if cached_chronics and cacheable(grid, maintenance=not locked_outages):
        kwargs["chronics_class"] = MultifolderWithCache
    kwargs.update(make_kwargs)
    with warnings.catch_warnings(), _grid2op.grid_files_parsed_once():
        warnings.simplefilter("ignore")
        env = grid2op.make(grid, test=True, backend=LightSimBackend(), **kwargs)
    cache_chronics(env)  # before seeding: rebuilding the cache drops the chronics' seeds
    if seed is not None:
        env.seed(int(seed))
    return env

