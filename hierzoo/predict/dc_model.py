"""The DC (linearised) model of an observed grid: how a MW injected at a bus moves each line.

A bus is a (substation, busbar) pair, numbered ``sub + n_sub * (busbar - 1)``, so the model
follows the observed topology (splits, lines out). The power transfer distribution factors
``ptdf[l, b]`` give the change of line ``l``'s origin-side active flow (MW) per MW injected at
bus ``b`` and withdrawn at the slack; for *balanced* changes (what a redispatch, a
curtailment and a storage move that sum to zero are) the slack does not matter. Only the
largest connected island is modelled: its buses have columns, elements elsewhere none.

The MW limit of a line is its thermal limit turned into active power at the state's voltage
and reactive flow, ``sqrt((√3 V I_max)² − Q²)`` (as l2rpn-baselines' OptimCVXPY does): the
active flow at which ρ would reach 1 if V and Q stayed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from grid2op.Observation import BaseObservation
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

#: A line limit below this (MW) is this: its reactive flow alone nearly fills the line.
MIN_LIMIT_MW = 1.0


@dataclass(frozen=True)
class DcModel:
    """The DC sensitivities of one observed state."""

    ptdf: np.ndarray
    """(n_line, n_bus) MW of origin-side flow per MW injected at a bus (zero rows: lines out)."""
    in_island: np.ndarray
    """(n_bus,) buses of the modelled (largest) island."""
    connected: np.ndarray
    """(n_line,) lines with both ends in the modelled island."""


def element_buses(subs: np.ndarray, busbars: np.ndarray, n_sub: int) -> np.ndarray:
    """Bus numbers of elements (-1 for a disconnected one)."""
    busbars = np.asarray(busbars, dtype=int)
    return np.where(busbars > 0, np.asarray(subs, dtype=int) + n_sub * (busbars - 1), -1)


def dc_model(obs: BaseObservation, susceptance: np.ndarray) -> DcModel:
    """The PTDF of the observed topology, from per-line DC susceptances (per unit)."""
    n_sub, n_line = obs.n_sub, obs.n_line
    n_bus = n_sub * int(getattr(obs, "n_busbar_per_sub", 2))
    fr = element_buses(obs.line_or_to_subid, obs.line_or_bus, n_sub)
    to = element_buses(obs.line_ex_to_subid, obs.line_ex_bus, n_sub)
    on = obs.line_status & (fr >= 0) & (to >= 0) & (np.abs(susceptance) > 0)
    lines = np.flatnonzero(on)
    graph = coo_matrix((np.ones(lines.size), (fr[lines], to[lines])), shape=(n_bus, n_bus))
    _, label = connected_components(graph, directed=False)
    used = np.zeros(n_bus, dtype=bool)
    used[fr[lines]] = used[to[lines]] = True
    ptdf = np.zeros((n_line, n_bus))
    if not used.any():
        return DcModel(ptdf, used, np.zeros(n_line, dtype=bool))
    sizes = np.bincount(label[used], minlength=label.max() + 1)
    island = used & (label == int(np.argmax(sizes)))
    lines = lines[island[fr[lines]]]
    buses = np.flatnonzero(island)
    index = np.full(n_bus, -1)
    index[buses] = np.arange(buses.size)
    incidence = np.zeros((lines.size, buses.size))
    incidence[np.arange(lines.size), index[fr[lines]]] = 1.0
    incidence[np.arange(lines.size), index[to[lines]]] = -1.0
    b = susceptance[lines]
    bbus = incidence.T @ (b[:, None] * incidence)
    # slack: the island's first bus (its column stays zero); the rest is invertible
    theta = np.linalg.solve(bbus[1:, 1:], np.eye(buses.size - 1))
    ptdf[np.ix_(lines, buses[1:])] = (b[:, None] * incidence[:, 1:]) @ theta
    connected = np.zeros(n_line, dtype=bool)
    connected[lines] = True
    return DcModel(ptdf, island, connected)


def line_limits_mw(obs: BaseObservation) -> np.ndarray:
    """Each line's active-power limit (MW) at the observed voltage and reactive flow."""
    apparent = np.sqrt(3.0) * obs.v_or * obs.thermal_limit / 1000.0
    room = apparent.astype(float) ** 2 - obs.q_or.astype(float) ** 2
    return np.sqrt(np.maximum(room, MIN_LIMIT_MW**2))
