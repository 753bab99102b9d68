"""Checking ``reset(options=...)`` before Grid2Op sees it: one clear error per bad option.

Grid2Op takes its reset options on trust: ``"init ts"`` past the chronic ends in a bare
``StopIteration`` (or an env left half reset), ``"time serie id"`` -5 or 99 silently
wraps around to another chronic, and ``"max step": -1`` silently means "no cap". So every
option is checked here first against this grid's chronics and lines, and a bad one is a
:class:`ResetOptionError` whose one-line message names the option, the value and the
valid range. Unknown keys are left to :meth:`hierzoo.raw_env.reset` (a warning).

| option | valid |
|---|---|
| ``"time serie id"`` | an integer in [0, number of chronics) or a chronic's folder name |
| ``"init ts"`` | an integer in [1, rows of the chronic − 2] |
| ``"max step"`` | an integer ≥ 1 (leave it out for the whole chronic) |
| ``"outage_lines"`` | a list of distinct line ids in [0, n_line) (hierzoo's locked outage) |
| ``"init state"`` | a dict Grid2Op turns into an action, or a Grid2Op action |
| ``"init datetime"`` | a string ``"YYYY-MM-DD HH:MM"`` |
| ``"thermal limit"`` | n_line finite positive numbers, or a dict of line name → limit |

The ``seed`` of ``reset`` is checked too (:func:`check_seed`: an integer in [0, 2³¹ − 1]).
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping, Sequence
from datetime import datetime
from typing import Any

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv
from grid2op.Exceptions import Grid2OpException
from grid2op.Observation import BaseObservation

from hierzoo.checks import checked_seed, is_int, short
from hierzoo.grid.chronics import chronic_rows
from hierzoo.grid.outages import has_locked_outages


class ResetOptionError(ValueError):
    """A ``reset`` option of the wrong type or outside its valid range (one-line message)."""


def chronic_names(grid_env: BaseEnv) -> list[str]:
    """Folder names of the grid's chronics in id order (empty when it has no folders)."""
    paths = getattr(grid_env.chronics_handler.real_data, "subpaths", None)
    return [] if paths is None else [os.path.basename(str(p)) for p in paths]


def _reset_chronics(grid_env: BaseEnv) -> Any:
    """The chronics the next reset reads from: a multi-mix grid's reset moves to its next mix."""
    mixes = getattr(grid_env, "mix_envs", None)
    if mixes:
        grid_env = mixes[grid_env.all_names[(grid_env.env_index + 1) % len(mixes)]]
    return grid_env.chronics_handler.real_data


def last_start(grid_env: BaseEnv, chronic: int | None) -> int | None:
    """The largest valid ``"init ts"`` of chronic ``chronic`` (of the shortest chronic when
    ``None``, a start that fits whichever the reset loads): its rows less two, since a start
    on the last row leaves no step to play. The rows are the chronic's own
    (:func:`~hierzoo.grid.chronics.chronic_rows`), whatever episode was played before.
    ``None`` when they cannot be told."""
    paths = getattr(_reset_chronics(grid_env), "subpaths", None)
    paths = [] if paths is None else [str(p) for p in paths]
    rows = [chronic_rows(p) for p in (paths if chronic is None else paths[chronic:chronic + 1])]
    return min(rows) - 2 if rows and None not in rows else None


def _chronic_id(grid_env: BaseEnv, value: Any) -> int | None:
    names = chronic_names(grid_env)
    if isinstance(value, str):
        if value not in names:
            raise ResetOptionError(f'reset option "time serie id" {short(value)} names no '
                                   f"chronic of this grid: use 0..{len(names) - 1} or one of "
                                   f"{', '.join(names[:5])}{'...' if len(names) > 5 else ''}")
        return names.index(value)
    if not is_int(value):
        raise ResetOptionError(f'reset option "time serie id" must be an integer or a chronic '
                               f"name, got {short(value)}")
    if names and not 0 <= int(value) < len(names):
        raise ResetOptionError(f'reset option "time serie id" {int(value)} is out of range: '
                               f"this grid has chronics 0..{len(names) - 1}")
    return int(value)


def _outage_lines(grid_env: BaseEnv, value: Any) -> list[int]:
    if not has_locked_outages(grid_env):
        raise ResetOptionError('reset option "outage_lines" needs an env built with '
                               "hierzoo.env(..., locked_outages=True)")
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ResetOptionError(f'reset option "outage_lines" must be a list of line ids, '
                               f"got {short(value)}")
    lines = list(np.asarray(value).ravel()) if isinstance(value, np.ndarray) else list(value)
    bad = [x for x in lines if not is_int(x) or not 0 <= int(x) < grid_env.n_line]
    if bad:
        raise ResetOptionError(f'reset option "outage_lines" holds {short(bad)}: line ids are '
                               f"integers in 0..{grid_env.n_line - 1}")
    ids = [int(x) for x in lines]
    repeated = sorted({x for x in ids if ids.count(x) > 1})
    if repeated:
        raise ResetOptionError(f'reset option "outage_lines" repeats line(s) {repeated}: '
                               "name each line once")
    return ids


def _thermal_limit(grid_env: BaseEnv, value: Any) -> None:
    if isinstance(value, Mapping):
        names = set(map(str, grid_env.name_line))
        unknown = [k for k in value if k not in names]
        values = list(value.values())
        if unknown:
            raise ResetOptionError(f'reset option "thermal limit" names unknown lines '
                                   f"{short(unknown)}")
    else:
        try:
            values = [float(x) for x in np.asarray(value, dtype=object).ravel()]
        except (TypeError, ValueError):
            values = None
        if values is None or len(values) != grid_env.n_line or np.ndim(value) != 1:
            raise ResetOptionError(f'reset option "thermal limit" must hold {grid_env.n_line} '
                                   f"numbers (one per line), got {short(value)}")
    if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
               and v > 0 for v in values):
        raise ResetOptionError('reset option "thermal limit" needs finite positive limits, '
                               f"got {short(values)}")


def check_seed(seed: Any) -> int | None:
    """``seed`` as a plain int (``None`` stays ``None``); :class:`ResetOptionError` if bad."""
    return checked_seed(seed, ResetOptionError)


def check_reset_options(grid_env: BaseEnv, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """A checked copy of ``options`` (ids as plain ints); :class:`ResetOptionError` if bad."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ResetOptionError(f"reset options must be a dict, got {short(options)}")
    out = dict(options)
    bad_keys = [k for k in out if not isinstance(k, str)]
    if bad_keys:
        raise ResetOptionError(f"reset option names are strings, got {short(bad_keys)}")
    chronic = None
    if "time serie id" in out:
        chronic = _chronic_id(grid_env, out["time serie id"])
        out["time serie id"] = chronic
    if "init ts" in out:
        ts = out["init ts"]
        top = last_start(grid_env, chronic)
        if not is_int(ts) or ts < 1 or (top is not None and ts > top):
            which = "the shortest chronic" if chronic is None else f"chronic {chronic}"
            valid = ">= 1" if top is None else f"in 1..{top} ({which} has {top + 2} rows)"
            raise ResetOptionError(f'reset option "init ts" must be an integer {valid}, '
                                   f"got {short(ts)}")
        out["init ts"] = int(ts)
    if "max step" in out:
        steps = out["max step"]
        if not is_int(steps) or steps < 1:
            raise ResetOptionError(f'reset option "max step" must be an integer >= 1 (leave it '
                                   f"out for the whole chronic), got {short(steps)}")
        out["max step"] = int(steps)
    if out.get("outage_lines") is not None:
        out["outage_lines"] = _outage_lines(grid_env, out["outage_lines"])
    if "init state" in out and not isinstance(out["init state"], (Mapping, BaseAction)):
        raise ResetOptionError('reset option "init state" must be a dict or a grid2op action, '
                               f"got {short(out['init state'])}")
    if "init datetime" in out:
        stamp = out["init datetime"]
        try:
            datetime.strptime(stamp, "%Y-%m-%d %H:%M")
        except (TypeError, ValueError):
            raise ResetOptionError('reset option "init datetime" must be a string '
                                   f'"YYYY-MM-DD HH:MM", got {short(stamp)}') from None
    if "thermal limit" in out:
        _thermal_limit(grid_env, out["thermal limit"])
    return out


def reset_grid(grid_env: BaseEnv, options: dict[str, Any]) -> BaseObservation:
    """``grid_env.reset(options=...)`` with grid2op's failures as one-line errors.

    What no check can tell before the power flow runs (an ``"init state"`` that islands
    the grid, say) still fails in grid2op: it becomes a :class:`ResetOptionError`.
    """
    try:
        return grid_env.reset(options=options or None)
    except (Grid2OpException, StopIteration) as exc:
        detail = " ".join(str(exc).split())[:160] or type(exc).__name__
        raise ResetOptionError(f"grid2op cannot reset with options {short(options)}: "
                               f"{detail}") from exc
