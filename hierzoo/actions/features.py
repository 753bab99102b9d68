"""Observation → features that mean the same on every grid.

A planner sees one *row* per action it can take. Each row is

    [ global context (GLOBAL_DIM) | action kind one-hot (len(KINDS)) | element (ELEMENT_DIM) ]

so the same network scores the 6 intents of the hierarchical mode, or the hundreds of
concrete actions of the flat mode, on a grid of any size: nothing in a row depends on how
many lines or substations the grid has. Loadings, margins and cooldowns are used as they
are (ρ is already relative to the thermal limit); counts are turned into fractions.
"""

from __future__ import annotations

import math

import numpy as np
from grid2op.Observation import BaseObservation

#: Action kinds shared by both modes (the flat mode uses the first four).
KINDS: tuple[str, ...] = (
    "do_nothing",
    "disconnect_line",
    "reconnect_line",
    "topology",
    "redispatch",
    "revert_topology",
)
KIND_INDEX = {k: i for i, k in enumerate(KINDS)}

GLOBAL_DIM = 8
ELEMENT_DIM = 8
ROW_DIM = GLOBAL_DIM + len(KINDS) + ELEMENT_DIM

#: Cooldowns and overflow timers are divided by this many steps (a few hours at 5 min).
TIME_SCALE = 12.0


def global_features(obs: BaseObservation) -> np.ndarray:
    """Grid-wide context: loading statistics, outages, cooldowns and time of day."""
    rho = obs.rho
    n = max(rho.size, 1)
    angle = 2 * math.pi * (obs.hour_of_day + obs.minute_of_hour / 60.0) / 24.0
    return np.array(
        [
            rho.max(initial=0.0),
            rho.sum() / n,
            np.count_nonzero(rho > 0.9) / n,
            np.count_nonzero(rho >= 1.0) / n,
            1.0 - np.count_nonzero(obs.line_status) / n,
            np.count_nonzero(obs.time_before_cooldown_line) / n,
            math.sin(angle),
            math.cos(angle),
        ],
        dtype=np.float32,
    )


def line_features(obs: BaseObservation) -> np.ndarray:
    """One row of ELEMENT_DIM per line: loading, margin, status, timers, rank."""
    n = obs.n_line
    rho = obs.rho.astype(np.float32)
    rank = np.empty(n, dtype=np.float32)
    rank[np.argsort(-rho, kind="stable")] = np.arange(n, dtype=np.float32) / max(n - 1, 1)
    maint = obs.time_next_maintenance
    out = np.zeros((n, ELEMENT_DIM), dtype=np.float32)
    out[:, 0] = rho
    out[:, 1] = 1.0 - rho
    out[:, 2] = obs.line_status
    out[:, 3] = np.minimum(obs.time_before_cooldown_line / TIME_SCALE, 1.0)
    out[:, 4] = np.minimum(obs.timestep_overflow / TIME_SCALE, 1.0)
    out[:, 5] = (maint >= 0) & (maint <= TIME_SCALE)
    out[:, 6] = rank
    out[:, 7] = rho >= 1.0
    return out


def line_row(obs: BaseObservation, line: int) -> np.ndarray:
    """``line_features(obs)[line]``, without building the other rows."""
    rho = obs.rho.astype(np.float32, copy=False)
    r = rho[line]
    # rank of a stable sort by decreasing loading: hotter lines, then equal ones before it
    rank = np.count_nonzero(rho > r) + np.count_nonzero(rho[:line] == r)
    maint = obs.time_next_maintenance[line]
    return np.array(
        [r, 1.0 - r, obs.line_status[line],
         min(obs.time_before_cooldown_line[line] / TIME_SCALE, 1.0),
         min(obs.timestep_overflow[line] / TIME_SCALE, 1.0),
         0 <= maint <= TIME_SCALE, np.float32(rank) / max(obs.n_line - 1, 1), r >= 1.0],
        dtype=np.float32,
    )


def substation_loading(obs: BaseObservation) -> tuple[np.ndarray, np.ndarray]:
    """Max and mean ρ of the lines touching each substation."""
    order, starts, ends = _incidence(type(obs))
    both = np.concatenate([obs.rho, obs.rho])[order]
    max_rho = np.zeros(obs.n_sub, dtype=np.float32)
    max_rho[ends[starts]] = np.maximum.reduceat(both, starts)
    total = np.bincount(ends, weights=both, minlength=obs.n_sub)
    count = np.maximum(np.bincount(ends, minlength=obs.n_sub), 1)
    return max_rho, (total / count).astype(np.float32)


_INCIDENCE: dict[type, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _incidence(cls: type) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Line ends sorted by substation (order, first index of each run, sorted subs)."""
    if cls not in _INCIDENCE:
        ends = np.concatenate([cls.line_or_to_subid, cls.line_ex_to_subid])
        order = np.argsort(ends, kind="stable")
        sorted_ends = ends[order]
        starts = np.flatnonzero(np.r_[True, sorted_ends[1:] != sorted_ends[:-1]])
        _INCIDENCE[cls] = (order, starts, sorted_ends)
    return _INCIDENCE[cls]


def rows(global_feats: np.ndarray, kinds: np.ndarray, elements: np.ndarray) -> np.ndarray:
    """Stack ``[global | one-hot(kind) | element]`` rows, one per action."""
    n = len(kinds)
    out = np.zeros((n, ROW_DIM), dtype=np.float32)
    out[:, :GLOBAL_DIM] = global_feats
    out[np.arange(n), GLOBAL_DIM + kinds] = 1.0
    out[:, GLOBAL_DIM + len(KINDS) :] = elements
    return out
