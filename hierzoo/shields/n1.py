"""``n1``: accept an action only if the state it leads to survives the loss of any one line.

Grid operators run an N-1 security check that one-step ``simulate`` does not: after the
action, each single line outage of a bounded contingency list (every line on case14, the
``contingencies`` most loaded ones on larger grids, radial ones left out) must keep max ρ
at or below ``n1_rho_max`` (1.0 by default: the thermal limit, no emergency rating). The
outages are solved in one lightsim2grid contingency analysis on the predicted state
(:mod:`hierzoo.predict.contingency`): for do nothing on the screen's cached base, for another action
on the state its ``simulate`` leaves in the simulation backend.

The bundled grids are not N-1 secure at 1.0: over 150 do-nothing steps from reset, every
case14 state violated 2 to 11 of its 19 contingencies (6.0 on average) and every icaps
state 2 to 7 of its 20 (4.4). The shield then works by its second rule: when nothing
tested is secure it executes the least insecure action predicted safe one step ahead
(fewest violated contingencies; the proposal on a tie, then the first tested), like :class:`~hierzoo.shields.search.SearchShield` says. An action predicted unsafe one
step ahead is vetoed as by ``simulate``. The executed state's count of violated
contingencies is the verdict's ``contingencies_violated`` (the env's info
``n1_violations``). ``simulations`` counts power flows: one ``simulate`` per action analysed
(none for do nothing on a batched base) plus one AC solve per contingency.

What it cannot promise: the outages are of lines, one at a time, at the predicted t+1
state; an opponent that attacks two lines, a generator trip or a bus fault are not in the
list, and post-outage flows are judged before any protection acts.
"""

from __future__ import annotations

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.predict.contingency import contingency_list, n1_rho, post_state
from hierzoo.predict.simulation import RHO_TOL
from hierzoo.shields.search import Judgement, SearchShield


class N1Shield(SearchShield):
    """Keep proposals whose predicted state is N-1 secure; else the least insecure one."""

    name = "n1"
    report_do_nothing = True  # the info n1_violations says how secure every executed state is

    def __init__(self, rho_max: float = 0.98, n1_rho_max: float = 1.0, contingencies: int = 20,
                 search: int = 0, pool: int = 48):
        if n1_rho_max <= 0 or contingencies < 1:
            raise ValueError(f"need n1_rho_max > 0 and contingencies >= 1, got {n1_rho_max}, "
                             f"{contingencies}")
        super().__init__(rho_max, search, pool)
        self.n1_rho_max = n1_rho_max
        self.contingencies = contingencies
        self._lines: tuple[int, bytes, list[int]] | None = None

    def lines(self, obs: BaseObservation) -> list[int]:
        """This step's contingency list (cached per observation: every action shares it)."""
        key = (id(obs), obs.rho.tobytes())
        if self._lines is None or self._lines[:2] != key:
            self._lines = (*key, contingency_list(obs, self.contingencies))
        return self._lines[2]

    def analyse(self, obs: BaseObservation, action: BaseAction) -> tuple[np.ndarray, int] | None:
        """Max ρ after each outage of :meth:`lines` in ``action``'s predicted state, and the
        power flows spent (None: the prediction failed)."""
        state = post_state(obs, action, getattr(self.grounder, "screen", None))
        if state is None:
            return None
        lines = self.lines(obs)
        return n1_rho(obs, state, lines), int(state.simulated) + len(lines)

    def judge(self, obs: BaseObservation, action: BaseAction) -> Judgement:
        result = self.analyse(obs, action)
        if result is None:
            return Judgement(False, (2.0,), 1, reason="simulation failed")
        rho, flows = result
        rho = rho[~np.isnan(rho)]  # lines the action itself takes out
        violated = int((rho > self.n1_rho_max + RHO_TOL).sum())
        worst = float(rho.max()) if rho.size else 0.0
        return Judgement(violated == 0, (0.0, violated), flows, violated,
                         f"{violated} contingencies over {self.n1_rho_max} (worst {worst:.3f})")

    def __repr__(self) -> str:
        return (f"N1Shield(rho_max={self.rho_max}, n1_rho_max={self.n1_rho_max}, "
                f"contingencies={self.contingencies}, search={self.search})")


class N1ProjectionShield(N1Shield):
    """The N-1 test over do nothing and 16 nearest neighbours of the
    proposal (the projection shield's neighbourhood), not do nothing alone."""

    name = "n1_projection"

    def __init__(self, rho_max: float = 0.98, n1_rho_max: float = 1.0, contingencies: int = 20,
                 search: int = 16, pool: int = 48):
        super().__init__(rho_max, n1_rho_max, contingencies, search, pool)
