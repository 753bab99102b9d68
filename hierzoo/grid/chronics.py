"""Chronics held in memory, so that starting an episode reads no file.

grid2op's ``Multifolder`` reads a chronic's CSV files again at every reset (14 ms of a
case14 reset, 23 ms on icaps); the grids bundled with grid2op hold two or three chronics of
a few hundred steps, so keeping them all in a ``MultifolderWithCache`` costs a few MB. A
reset at ``"init ts"`` then also skips rows by moving an index (:func:`hierzoo._grid2op.skip_rows`) instead
of building and dropping every skipped step. The episodes are the same (tested).

Only grids whose chronics are plain files qualify (:func:`cacheable`): grid2op's cache
seeds generated data (random maintenance, as on l2rpn_idf_2023) differently, and cannot
hold a multi-mix grid's chronics (l2rpn_neurips_2020_track2). A grid whose maintenance is
drawn at random reads plain files once that draw is off (:func:`without_random_maintenance`,
what a locked-outage env does), and then qualifies too.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import pandas as pd
from grid2op.Chronics import (
    GridStateFromFile,
    GridStateFromFileWithForecasts,
    GridStateFromFileWithForecastsWithMaintenance,
    Multifolder,
    MultifolderWithCache,
)
from grid2op.Environment import BaseEnv

from hierzoo import _grid2op

#: Data classes that only read their files (nothing drawn from a seed).
PLAIN_FILES = (GridStateFromFile, GridStateFromFileWithForecasts)
#: Data classes that draw maintenance from the episode's seed, and their plain-file base.
RANDOM_MAINTENANCE = {GridStateFromFileWithForecastsWithMaintenance: GridStateFromFileWithForecasts}
#: The files grid2op counts a chronic's rows in when it has no maintenance or hazards file,
#: in its order (grid2op checks that every file holds as many rows).
ROW_FILES = ("prod_p", "load_p", "prod_v", "load_q")
ROW_EXTENSIONS = (".csv", ".csv.bz2", ".zip", ".csv.xz")


@functools.cache
def chronic_rows(folder: str) -> int | None:
    """Rows of the chronic in ``folder``, counted in its files as grid2op counts them
    (``None`` when it has none of them).

    Not the handler's ``max_timestep()``: that is the loaded episode's end, which after a
    reset with ``"max step"`` is ``"init ts"`` + ``"max step"``, and on a grid whose chronics
    are not in memory only the loaded chronic's. Read once per chronic and process
    (measured 11-21 ms on l2rpn_idf_2023, whose reset takes ~1.3 s, 4-5 ms on case14), and
    from the files alone: the env's handler, hence its next episode, is not touched.
    """
    for name in ROW_FILES:
        for ext in ROW_EXTENSIONS:
            path = Path(folder) / f"{name}{ext}"
            if path.is_file():
                return int(pd.read_csv(path, sep="@", dtype=str).shape[0])
    return None


@functools.cache
def _config(grid: str) -> dict | None:
    """The bundled ``grid``'s ``config.py`` dict (None when it cannot be read)."""
    from grid2op.MakeEnv.Make import TEST_DEV_ENVS  # where make(test=True) finds the grid

    path = Path(TEST_DEV_ENVS.get(grid, "")) / "config.py"
    if not path.is_file():
        return None
    try:
        spec = importlib.util.spec_from_file_location(f"_hierzoo_config_{grid}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.config
    except Exception:  # noqa: BLE001 - an unreadable config: leave the grid as it is
        return None


def _value_class(config: dict) -> type | None:
    """The chronic class grid2op builds from ``config`` (``data_feeding_kwargs`` first)."""
    return (config.get("data_feeding_kwargs") or {}).get("gridvalueClass") \
        or config.get("grid_value_class")


def cacheable(grid: str, maintenance: bool = True) -> bool:
    """Whether the bundled ``grid`` reads plain chronic files through a ``Multifolder``
    (from its ``config.py``; False when that cannot be told); with ``maintenance=False``,
    once its random maintenance is off (:func:`without_random_maintenance`)."""
    config = _config(grid)
    if config is None or config.get("chronics_class") is not Multifolder:
        return False
    value = _value_class(config)
    return value in PLAIN_FILES or (not maintenance and value in RANDOM_MAINTENANCE)


def without_random_maintenance(grid: str) -> dict:
    """``grid2op.make`` kwargs reading ``grid``'s chronics without drawing maintenance
    (the same files, forecasts and horizons), or ``{}`` if it draws none.

    grid2op draws l2rpn_idf_2023's maintenance (August: up to 3 lines a day, 9:00-17:00)
    from the env's seed at each reset, so a case's do-nothing run would depend on the
    episode's index; without the draw a locked outage is an episode's only outage."""
    config = _config(grid)
    value = _value_class(config) if config is not None else None
    if value not in RANDOM_MAINTENANCE:
        return {}
    return {"data_feeding_kwargs": {**(config.get("data_feeding_kwargs") or {}),
                                    "gridvalueClass": RANDOM_MAINTENANCE[value]}}


def cache_chronics(env: BaseEnv) -> bool:
    """Load every chronic of ``env`` in memory (if it uses ``MultifolderWithCache``).

    Call it before seeding ``env``: grid2op drops the chronics' seeds when the cache is
    rebuilt. Returns whether the cache was set up.
    """
    data = env.chronics_handler.real_data
    if not isinstance(data, MultifolderWithCache) or data.gridvalueClass not in PLAIN_FILES:
        return False
    data.set_filter(lambda _path: True)
    env.chronics_handler.reset()
    for chronic in _grid2op.cached_chronics(data):
        if isinstance(chronic, GridStateFromFile) and chronic.chunk_size is None:
            _grid2op.jump_on_fast_forward(chronic)
    return True

