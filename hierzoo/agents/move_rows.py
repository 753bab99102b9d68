"""Rows of concrete moves that cost no power flow: splits, line switches, redispatches, joins.

A student of concrete moves (:mod:`hierzoo.agents.move_student`) scores every move it could
play from the observation alone and simulates only its first few. A move's row is the
candidate row of its topology or line part (:func:`hierzoo.agents.candidate_rows.candidate_rows`:
the grid's state, the line switched or the split's reach around the hottest line), followed
by its redispatch: how much, against the generator's limits, and how far the generator sits
from the hottest line. A join of a split with a redispatch fills both. One width on every
grid, as the planner's rows.
"""

from __future__ import annotations

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions.catalog import Topology
from hierzoo.actions.layout import FlatLayout
from hierzoo.agents.candidate_rows import HOPS_SCALE, ROW_DIM, candidate_rows, substation_hops

#: The redispatch block: has one, MW / pmax (signed), |MW| / ramp, the generator's output /
#: pmax, hops to the hottest line / HOPS_SCALE, is it at an end of the hottest line.
REDISPATCH_DIM = 6
MOVE_ROW_DIM = ROW_DIM + REDISPATCH_DIM


def _parts(obs: BaseObservation, move: BaseAction) -> tuple[tuple[str, object] | None, int, float]:
    """The topology or line part of ``move`` (("topology", Topology) or ("disconnect_line" /
    "reconnect_line", line), or None), and its largest redispatch (generator, MW)."""
    part: tuple[str, object] | None = None
    buses = np.asarray(move.set_bus)
    if buses.any():
        starts = np.concatenate([[0], np.cumsum(type(obs).sub_info)])
        sub = int(np.searchsorted(starts, int(np.flatnonzero(buses)[0]), side="right") - 1)
        at = buses[starts[sub]:starts[sub + 1]]
        part = ("topology", Topology(sub, tuple(int(b) if b > 0 else 1 for b in at)))
    status = np.asarray(move.line_set_status)
    if part is None and status.any():
        line = int(np.flatnonzero(status)[0])
        part = ("disconnect_line" if status[line] < 0 else "reconnect_line", line)
    shift = np.asarray(move.redispatch, dtype=float)
    gen = int(np.argmax(np.abs(shift))) if shift.any() else -1
    return part, gen, float(shift[gen]) if gen >= 0 else 0.0


def move_rows(obs: BaseObservation, moves: list[BaseAction]) -> np.ndarray:
    """(len(moves), MOVE_ROW_DIM) rows of ``moves`` at ``obs``."""
    n_line = obs.n_line
    hops = substation_hops(obs)
    rho = np.asarray(obs.rho, dtype=float)
    hot = int(np.argmax(rho))
    ends = (int(obs.line_or_to_subid[hot]), int(obs.line_ex_to_subid[hot]))
    cls = type(obs)
    rows = np.zeros((len(moves), MOVE_ROW_DIM), dtype=np.float32)
    for r, move in enumerate(moves):
        part, gen, mw = _parts(obs, move)
        if part is None:
            layout, topologies, index = FlatLayout(n_line, 0), (), 0
        elif part[0] == "topology":
            layout, topologies, index = FlatLayout(n_line, 1), (part[1],), FlatLayout(n_line, 1).topology(0)
        else:
            layout, topologies = FlatLayout(n_line, 0), ()
            index = layout.disconnect(part[1]) if part[0] == "disconnect_line" else layout.reconnect(part[1])
        rows[r, :ROW_DIM] = candidate_rows(obs, layout, topologies, [index], hops)[0]
        if gen >= 0:
            sub = int(cls.gen_to_subid[gen])
            pmax = max(float(cls.gen_pmax[gen]), 1e-6)
            ramp = max(float(cls.gen_max_ramp_up[gen] if mw > 0 else cls.gen_max_ramp_down[gen]), 1e-6)
            rows[r, ROW_DIM:] = (1.0, mw / pmax, min(abs(mw) / ramp, 2.0), float(obs.gen_p[gen]) / pmax,
                                 min(hops[sub, e] for e in ends) / HOPS_SCALE, float(sub in ends))
    return rows
