"""N-1 analysis of the state an action leads to: every listed single-line outage, one batch.

The predicted state is the one one-step ``obs.simulate`` solves: with a screen, the grid
of the screen's cached base changed as the action changes it (do nothing, one line switch,
one bus split, one generator's redispatch: :meth:`hierzoo.predict.screening.LineScreen.post_grid`,
no extra power flow), else the simulation env's backend right after ``simulate`` of the
action. On it, lightsim2grid's contingency analysis solves every outage of the list in one
call, each from the base's voltages (about 40 µs an outage on case14 and icaps). Flows are taken before any protection acts: an
outage's ``max ρ`` is the loading the grid would see the moment the line is lost (grid2op's
simulate would trip lines above the hard threshold and report the post-cascade state,
which can look lower: on case14 outage of line 9 loads line 13 to ρ 3.1, and simulate
shows 1.7). An outage that diverges or cuts a load or a generator off the grid counts as
``inf``. Lines whose loss islands an injection whatever the operator does (a bus served by
one line: case14 line 18, icaps line 2) are left out of the list.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation
from lightsim2grid.lightsim2grid_cpp import ContingencyAnalysisCPP

from hierzoo.predict.screening import LineScreen
from hierzoo.predict.simulation import simulate_step, summarise


@dataclass
class PostState:
    """A solved predicted state: lightsim's grid (not modified here) and what reads it."""

    grid: object
    V: np.ndarray
    topo: np.ndarray
    limit: np.ndarray
    max_it: int
    tol: float
    simulated: bool
    """True when it cost a ``simulate`` (False: the screen's cached do-nothing base)."""


def post_state(obs: BaseObservation, action: BaseAction, screen: LineScreen | None
               ) -> PostState | None:
    """The state one-step simulate predicts for ``action`` (None: simulate finds it unsafe)."""
    be = obs._obs_env.backend
    built = screen.post_grid(obs, action) if screen is not None else None
    if built is not None:
        grid, topo, ctx = built
        return PostState(grid, ctx.V, topo, ctx.limit, ctx.max_it, ctx.tol, False)
    try:
        sim_obs, _, done, info = simulate_step(obs, action)
    except Exception:  # noqa: BLE001 - a failing simulation is no state to analyse
        return None
    if not summarise(sim_obs, done, info).ok:
        return None
    return PostState(be._grid.copy(), np.array(be.V, dtype=complex),
                     np.array(sim_obs.topo_vect, dtype=int),
                     np.asarray(be.get_thermal_limit(), dtype=float), be.max_it, be.tol, True)


def contingency_list(obs: BaseObservation, k: int) -> list[int]:
    """The ``k`` most loaded connected lines of ``obs``, but for radial ones, sorted by id."""
    cls = type(obs)
    bus = _global_bus(cls, np.asarray(obs.topo_vect))
    on = np.asarray(obs.line_status, dtype=bool)
    ends = np.stack([bus[cls.line_or_pos_topo_vect], bus[cls.line_ex_pos_topo_vect]])
    degree = np.bincount(ends[:, on].ravel(), minlength=2 * cls.n_sub)
    inj = np.zeros(2 * cls.n_sub, dtype=bool)
    inj[_injection_bus(cls, bus)] = True
    radial = ((degree[ends] == 1) & inj[ends]).any(axis=0)
    cand = np.flatnonzero(on & ~radial)
    return sorted(cand[np.argsort(-obs.rho[cand], kind="stable")[:k]].tolist())


def n1_rho(obs: BaseObservation, state: PostState, lines: list[int]) -> np.ndarray:
    """Max ρ after each outage of ``lines`` in ``state`` (inf: diverged or islands an
    injection; NaN: the line is already out there)."""
    cls = type(obs)
    out = np.full(len(lines), np.nan)
    live_lines = [x for x in lines if state.topo[cls.line_or_pos_topo_vect[x]] > 0]
    if not live_lines:
        return out
    ca = ContingencyAnalysisCPP(state.grid)
    ca.change_algorithm(state.grid.get_algo_type())
    ca.handle_disconnected_grid = True  # solve the main component, as lightsim in simulate
    ca.add_multiple_n1(live_lines)
    ca.compute(state.V.copy(), state.max_it, state.tol)
    ca.compute_flows()
    row = {tuple(c)[0]: r for r, c in enumerate(ca.my_defaults())}
    ratio = np.nan_to_num(1e3 * np.asarray(ca.get_flows()), nan=0.0) / state.limit
    live = np.abs(np.asarray(ca.get_voltages())) > 0.0
    conv = np.asarray(ca.converged_mask(), dtype=bool)
    inj = _injection_bus(cls, _global_bus(cls, state.topo))
    for i, line in enumerate(lines):
        r = row.get(line)
        if r is not None:
            out[i] = ratio[r].max() if conv[r] and live[r, inj].all() else np.inf
    return out


def _global_bus(cls: type, topo: np.ndarray) -> np.ndarray:
    """lightsim's bus of every element (sub + (bus - 1) * n_sub), -1 when disconnected."""
    sub = np.empty(cls.dim_topo, dtype=int)
    for pos, ids in ((cls.load_pos_topo_vect, cls.load_to_subid),
                     (cls.gen_pos_topo_vect, cls.gen_to_subid),
                     (cls.line_or_pos_topo_vect, cls.line_or_to_subid),
                     (cls.line_ex_pos_topo_vect, cls.line_ex_to_subid),
                     (cls.storage_pos_topo_vect, cls.storage_to_subid)):
        sub[pos] = ids
    return np.where(topo > 0, sub + (topo - 1) * cls.n_sub, -1)


def _injection_bus(cls: type, bus: np.ndarray) -> np.ndarray:
    """Buses holding a connected load or generator."""
    held = bus[np.concatenate([cls.load_pos_topo_vect, cls.gen_pos_topo_vect])]
    return np.unique(held[held >= 0])
