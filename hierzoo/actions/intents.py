"""Grid-agnostic intents, the flat action set, and grounding both into Grid2Op actions.

The hierarchical planner speaks a fixed vocabulary (:data:`INTENTS`) that means the same on
every grid; the deterministic executor turns an intent into a concrete action of *this*
grid by simulating a **bounded** list of candidates (``budget``, 16 by default) and taking
the lowest predicted max ρ. The flat planner picks concrete actions directly: do nothing,
each line switch, each catalogued substation split.

| intent | grounded by trying |
|---|---|
| ``do_nothing`` | nothing (no simulation) |
| ``disconnect_line`` | switching off connected lines, most loaded first (the paper's primitive) |
| ``reconnect_line`` | switching back lines that are out and off cooldown |
| ``topology`` | catalogued splits of the substations at the ends of the most loaded lines |
| ``redispatch`` | ramping each redispatchable generator up or down by what it can do now |
| ``revert_topology`` | putting split substations back on one bus, most loaded first |
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cached_property
from itertools import islice

import numpy as np
from grid2op.Action import ActionSpace, BaseAction
from grid2op.Observation import BaseObservation

from hierzoo.actions import features as F
from hierzoo.actions.catalog import Catalog
from hierzoo.actions.layout import FlatLayout
from hierzoo.predict.screening import LineScreen, ScreenUnavailable
from hierzoo.predict.simulation import UNSAFE_RHO, Prediction, least_loaded, predict

INTENTS: tuple[str, ...] = F.KINDS

#: How many of the most loaded lines the topology intent looks around.
OVERLOADED_LINES = 3
#: A redispatch move smaller than this (MW) is no move.
MIN_MW = 1e-3


@dataclass
class Proposal:
    """A concrete action on the way to the shield, with what is known of it."""

    action: BaseAction
    kind: str
    target: int = -1
    """Line, substation or generator the action acts on (-1: none)."""
    prediction: Prediction | None = None
    """One-step prediction made while grounding (reused by shields: same obs, same action)."""
    simulations: int = 0
    """Simulations spent while grounding."""
    skipped: int = 0
    """Planners' proposals the merge dropped (a conflict, the grid's rules, or the
    coordinator's judgement of the whole)."""
    parts: tuple[Proposal, ...] = ()
    """The planners' proposals merged into this one (:func:`hierzoo.cycle.combine`)."""


def kind_of(action: BaseAction) -> str:
    """The kind (:data:`INTENTS`) of a concrete action, from what it sets."""
    if not action.can_affect_something():
        return "do_nothing"
    if np.any(action.redispatch) or np.any(action.curtail >= 0) or np.any(action.storage_p):
        return "redispatch"  # a move of injections: optim's curtailment and storage are one
    status = action.line_set_status
    if np.any(status < 0):
        return "disconnect_line"
    if np.any(status > 0):
        return "reconnect_line"
    return "topology"


def footprint(action: BaseAction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What ``action`` acts on: masks of its lines, substations and redispatched units (two
    proposals that share any of them conflict and are never merged)."""
    lines, subs = action.get_topological_impact()  # read only: never changed in place
    return lines, subs, action.redispatch != 0


def overlaps(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    """Do two footprints (:func:`footprint`) share a line, a substation or a unit?"""
    return any(np.any(x & y) for x, y in zip(a, b, strict=True))


class Context:
    """What masks and feature rows of one observation share, each computed on first use."""

    def __init__(self, grounder: Grounder, obs: BaseObservation):
        self.grounder, self.obs = grounder, obs
        self.grounded: dict[str, Proposal] = {}
        """Intents grounded on this observation (a planner that searched one paid for it)."""
        self.noop_prediction: Prediction | None = None
        """Do nothing's prediction on this observation, once someone paid for it."""
        self.played: Proposal | None = None
        """A concrete action a planner plays this step, whatever its index says
        (:meth:`hierzoo.planner.PlannerContext.play`)."""

    @cached_property
    def globals(self) -> np.ndarray:
        return F.global_features(self.obs)

    @cached_property
    def lines(self) -> np.ndarray:
        return F.line_features(self.obs)

    @cached_property
    def free(self) -> np.ndarray:
        return self.obs.time_before_cooldown_line == 0

    @cached_property
    def hot(self) -> list[int]:
        return self.grounder.hot_subs(self.obs)

    @cached_property
    def split(self) -> np.ndarray:
        return self.grounder.split_subs(self.obs)

    @cached_property
    def can_redispatch(self) -> bool:
        _, up, down = self.grounder.redispatch_room(self.obs)
        return bool(((up > MIN_MW) | (down > MIN_MW)).any())

    @cached_property
    def sub_loading(self) -> tuple[np.ndarray, np.ndarray]:
        return F.substation_loading(self.obs)


@dataclass(frozen=True)
class Candidate:
    kind: str
    target: int
    action: BaseAction


class Grounder:
    """Builds concrete actions and candidate lists for one grid."""

    def __init__(self, action_space: ActionSpace, catalog: Catalog, budget: int = 16,
                 screen: LineScreen | None = None, zone: np.ndarray | None = None):
        """``zone`` (a mask over substations) confines the candidates and the views to the
        lines touching it, its substations and its generators (one planner's area)."""
        if budget < 1:
            raise ValueError(f"budget must be >= 1 simulation per step, got {budget}")
        self.space = action_space
        self.screen = screen
        self._noop = action_space({})
        self.catalog = catalog
        self.budget = budget
        self._sub_start = np.concatenate([[0], np.cumsum(action_space.sub_info)[:-1]])
        self._topo_sub = np.array([t.sub for t in catalog.topologies], dtype=int)
        width = max((len(t.buses) for t in catalog.topologies), default=0)
        self._topo_idx = np.zeros((len(catalog.topologies), width), dtype=int)
        self._topo_bus = np.zeros((len(catalog.topologies), width), dtype=int)
        for i, t in enumerate(catalog.topologies):
            n = len(t.buses)
            self._topo_idx[i, :n] = self._sub_start[t.sub] + np.arange(n)
            self._topo_bus[i, :n] = t.buses
        self._sub_of = np.repeat(np.arange(len(action_space.sub_info)), action_space.sub_info)
        self.zone = np.ones(catalog.n_sub, dtype=bool) if zone is None else np.asarray(zone, bool)
        self._topo_count = np.bincount(self._topo_sub, minlength=len(action_space.sub_info))
        self._topo_count[~self.zone] = 0
        ends = (action_space.line_or_to_subid, action_space.line_ex_to_subid)
        self._zone_line = self.zone[ends[0]] | self.zone[ends[1]]
        self._zone_lines = np.flatnonzero(self._zone_line)
        self._zone_list = self.zone.tolist()
        self._line_ends = (ends[0].tolist(), ends[1].tolist())  # plain ints: read one by one
        self._zone_size = max(int(self.zone.sum()), 1)
        self._intent_rows = F.rows(np.zeros(F.GLOBAL_DIM, np.float32), np.arange(len(INTENTS)),
                                   np.zeros((len(INTENTS), F.ELEMENT_DIM), np.float32))
        self._zone_topo = self.zone[self._topo_sub]
        redisp = np.array(catalog.redispatchable, dtype=int)
        self._redisp = redisp[self.zone[action_space.gen_to_subid[redisp]]] if redisp.size else redisp
        self._redisp_pmax = float(np.sum(action_space.gen_pmax[self._redisp])) or 1.0
        self._ctx: Context | None = None
        self.layout = FlatLayout(catalog.n_line, len(catalog.topologies))
        n_line = catalog.n_line
        self._flat_kinds = np.concatenate([
            [F.KIND_INDEX["do_nothing"]],
            np.full(n_line, F.KIND_INDEX["disconnect_line"]),
            np.full(n_line, F.KIND_INDEX["reconnect_line"]),
            np.full(len(catalog.topologies), F.KIND_INDEX["topology"]),
        ]).astype(int)
        self._topo_moved = np.array([t.moved / len(t.buses) for t in catalog.topologies])
        self._topo_size = np.array([len(t.buses) / 20.0 for t in catalog.topologies])

    @property
    def zone_lines(self) -> np.ndarray:
        """Indices of the lines touching this grounder's zone (all lines without a zone)."""
        return self._zone_lines

    # ----- concrete actions -------------------------------------------------------------
    def do_nothing(self) -> BaseAction:
        """The empty action (one shared instance: grid2op never modifies actions it runs)."""
        return self._noop

    def line_action(self, line: int, status: int) -> BaseAction:
        return self.space({"set_line_status": [(int(line), int(status))]})

    def topology_action(self, obs: BaseObservation, index: int) -> BaseAction:
        """Split ``catalog.topologies[index]``, leaving disconnected line ends alone."""
        t = self.catalog.topologies[index]
        start = self._sub_start[t.sub]
        buses = np.array(t.buses)
        buses[obs.topo_vect[start : start + len(buses)] < 0] = 0
        return self.space({"set_bus": {"substations_id": [(t.sub, buses)]}})

    def revert_action(self, obs: BaseObservation, sub: int) -> BaseAction:
        start = self._sub_start[sub]
        cur = obs.topo_vect[start : start + self.space.sub_info[sub]]
        return self.space({"set_bus": {"substations_id": [(sub, np.where(cur == 2, 1, 0))]}})

    def redispatch_action(self, gen: int, amount: float) -> BaseAction:
        return self.space({"redispatch": [(int(gen), float(amount))]})

    # ----- what is possible now -----------------------------------------------------------
    def context(self, obs: BaseObservation) -> Context:
        """Shared per-step quantities, cached for the last observation seen."""
        if self._ctx is None or self._ctx.obs is not obs:
            self._ctx = Context(self, obs)
        return self._ctx

    def split_subs(self, obs: BaseObservation) -> np.ndarray:
        on_two = np.zeros(obs.n_sub, dtype=bool)
        on_two[self._sub_of[obs.topo_vect == 2]] = True
        return np.flatnonzero(on_two & (obs.time_before_cooldown_sub == 0) & self.zone)

    def hot_subs(self, obs: BaseObservation) -> list[int]:
        """Substations at the ends of the most loaded lines, off cooldown, hottest first."""
        lines = self._zone_lines
        top = lines[np.argsort(-obs.rho[lines], kind="stable")[:OVERLOADED_LINES]].tolist()
        cooldown = obs.time_before_cooldown_sub
        subs: list[int] = []
        for line in top:
            for s in (self._line_ends[0][line], self._line_ends[1][line]):
                if s not in subs and self._zone_list[s] and cooldown[s] == 0:
                    subs.append(s)
        return subs

    def redispatch_room(self, obs: BaseObservation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(units, MW up, MW down): how far each redispatchable unit of the zone can move now."""
        units = self._redisp
        up = np.minimum(obs.gen_margin_up[units], self.space.gen_max_ramp_up[units])
        down = np.minimum(obs.gen_margin_down[units], self.space.gen_max_ramp_down[units])
        return units, up, down

    def redispatch_moves(self, obs: BaseObservation) -> list[tuple[int, float]]:
        """(generator, MW) moves: each redispatchable unit up or down as far as it can now."""
        units, up, down = self.redispatch_room(obs)
        moves = []
        for i in np.flatnonzero((up > MIN_MW) | (down > MIN_MW)):
            if up[i] > MIN_MW:
                moves.append((int(units[i]), float(up[i])))
            if down[i] > MIN_MW:
                moves.append((int(units[i]), -float(down[i])))
        return moves

    def hot_topologies(self, obs: BaseObservation) -> list[int]:
        """Catalogue indices of the splits of :meth:`hot_subs`, hottest substation first (the
        order of the topology candidates)."""
        return [int(i) for sub in self.hot_subs(obs) for i in np.flatnonzero(self._topo_sub == sub)]

    def topology_candidate(self, obs: BaseObservation, index: int) -> Candidate:
        """The topology candidate of the catalogue's split ``index`` (its target: the substation)."""
        return Candidate("topology", int(self._topo_sub[index]), self.topology_action(obs, index))

    def candidates(self, obs: BaseObservation, kind: str) -> Iterator[Candidate]:
        """The bounded, ordered candidates that ground ``kind`` (lazy: built on demand)."""
        free = obs.time_before_cooldown_line == 0
        if kind == "disconnect_line":
            for line in np.argsort(-obs.rho, kind="stable"):
                if obs.line_status[line] and free[line] and self._zone_line[line]:
                    yield Candidate(kind, int(line), self.line_action(line, -1))
        elif kind == "reconnect_line":
            for line in np.flatnonzero(~obs.line_status & free & self._zone_line):
                yield Candidate(kind, int(line), self.line_action(line, +1))
        elif kind == "topology":
            for i in self.hot_topologies(obs):
                yield self.topology_candidate(obs, i)
        elif kind == "redispatch":
            for gen, amount in self.redispatch_moves(obs):
                yield Candidate(kind, gen, self.redispatch_action(gen, amount))
        elif kind == "revert_topology":
            max_rho, _ = F.substation_loading(obs)
            for sub in sorted(self.split_subs(obs), key=lambda s: -max_rho[s]):
                yield Candidate(kind, int(sub), self.revert_action(obs, int(sub)))
        elif kind != "do_nothing":
            raise ValueError(f"unknown intent {kind!r}: choose one of {', '.join(INTENTS)}")

    # ----- grounding ------------------------------------------------------------------------
    def predict(self, obs: BaseObservation, action: BaseAction) -> Prediction:
        """One-step prediction of ``action``, for the grounding, the shields and the expert:
        on the step's shared base when batched (``obs.simulate``'s verdict, tested), else by
        ``obs.simulate``."""
        return predict(obs, action) if self.screen is None else self.screen.predict(obs, action)

    def predict_do_nothing(self, obs: BaseObservation) -> tuple[Prediction, int]:
        """Do nothing's one-step prediction, simulated once per observation, and the power
        flows this call spent (0 when a planner or the shield paid for it already)."""
        context = self.context(obs)
        if context.noop_prediction is not None:
            return context.noop_prediction, 0
        context.noop_prediction = self.predict(obs, self._noop)
        return context.noop_prediction, 1

    def predict_many(self, obs: BaseObservation, cands: list[Candidate]) -> tuple[list[Prediction], int]:
        """One-step predictions of ``cands`` and the power flows they cost.

        With a :class:`~hierzoo.predict.screening.LineScreen`, line switches are screened in one
        batch and the other candidates go through its ``predict`` (one AC solve on the
        shared do-nothing base for pure topology actions; same verdicts as ``obs.simulate``,
        tested); without one, everything goes through :func:`predict`.
        """
        preds: list[Prediction | None] = [None] * len(cands)
        flows = 0
        if self.screen is not None:
            for kind, batch in (("disconnect_line", self.screen.screen),
                                ("reconnect_line", self.screen.screen_reconnect)):
                idx = [i for i, c in enumerate(cands) if c.kind == kind]
                if len(idx) < 2:  # batching a single candidate saves nothing
                    continue
                lines = [cands[i].target for i in idx]
                try:
                    rho, refused = batch(obs, lines), set()
                except ScreenUnavailable as exc:
                    rho, refused = exc.partial, set(exc.lines)
                except Exception:  # noqa: BLE001 - a failing batch falls back to simulate
                    rho, refused = np.full(len(lines), np.nan), set(lines)
                flows += 1 + len(lines) - len(refused)  # the base simulate + one AC solve each
                for i, r in zip(idx, rho, strict=True):
                    if cands[i].target not in refused:
                        preds[i] = (Prediction(float(r), True) if np.isfinite(r) else
                                    Prediction(UNSAFE_RHO, False, "screened: split, diverged or illegal"))
        for i, cand in enumerate(cands):
            if preds[i] is None:
                preds[i] = self.predict(obs, cand.action)
                flows += 1
        return preds, flows  # type: ignore[return-value]

    def ground(self, obs: BaseObservation, kind: str) -> Proposal:
        """Predict up to ``budget`` candidates of ``kind``; keep the lowest predicted max ρ.

        When no candidate is predicted safe to run, the intent grounds to do nothing. The
        cost reported counts power flows: with batched screening, one AC solve per screened
        line plus the screen's do-nothing base (so up to ``budget + 1``).
        """
        if kind == "do_nothing":  # with its prediction when a planner made one (free here)
            return Proposal(self.do_nothing(), kind, prediction=self.context(obs).noop_prediction)
        grounded = self.context(obs).grounded
        if kind in grounded:  # a planner searched it already this step: same answer, paid once
            done = grounded[kind]
            return Proposal(done.action, done.kind, done.target, done.prediction, 0)
        grounded[kind] = proposal = self._ground(obs, kind)
        return proposal

    def ground_after(self, obs: BaseObservation, kind: str, base: BaseAction,
                     legal: Callable[[BaseAction], bool]) -> Proposal:
        """Ground ``kind`` beside ``base`` (the earlier planners' merged proposal): up to
        ``budget`` candidates that touch nothing ``base`` acts on and that ``legal`` allows
        with it (in the candidates' order), each predicted *with* ``base``; keep the one whose whole is least loaded.

        The proposal holds the candidate alone, with no prediction (its own effect is not
        what was predicted). Nothing is cached: the answer depends on ``base``."""
        if kind == "do_nothing" or not base.can_affect_something():
            return self.ground(obs, kind)
        taken = footprint(base)
        cands, wholes = [], []
        for cand in self.candidates(obs, kind):
            if overlaps(taken, footprint(cand.action)):
                continue
            whole = base + cand.action
            if legal(whole):
                cands.append(cand)
                wholes.append(whole)
            if len(cands) == self.budget:
                break
        preds = [self.predict(obs, whole) for whole in wholes]
        ok = [i for i, p in enumerate(preds) if p.ok]
        if not ok:
            return Proposal(self.do_nothing(), "do_nothing", simulations=len(preds))
        best = ok[least_loaded([preds[i] for i in ok])]
        return Proposal(cands[best].action, kind, cands[best].target, None, len(preds))

    def _ground(self, obs: BaseObservation, kind: str) -> Proposal:
        cands = list(islice(self.candidates(obs, kind), self.budget))
        preds, sims = self.predict_many(obs, cands)
        ok = [i for i, p in enumerate(preds) if p.ok]
        if not ok:
            return Proposal(self.do_nothing(), "do_nothing", simulations=sims)
        best = ok[least_loaded([preds[i] for i in ok])]
        return Proposal(cands[best].action, kind, cands[best].target, preds[best], sims)

    # ----- the hierarchical mode's view -----------------------------------------------------
    def intent_mask(self, obs: BaseObservation) -> np.ndarray:
        c = self.context(obs)
        on, free = obs.line_status, c.free
        return np.array(
            [
                True,
                (on & free & self._zone_line).any(),
                (~on & free & self._zone_line).any(),
                self._topo_count[c.hot].any() if c.hot else False,
                c.can_redispatch,
                len(c.split) > 0,
            ],
            dtype=np.int8,
        )

    def intent_rows(self, obs: BaseObservation) -> np.ndarray:
        """One row per intent; built on every step of training, so kept to a few array ops."""
        c = self.context(obs)
        glob, hot, split = c.globals, c.hot, c.split
        max_rho = glob[0]
        rho, status = obs.rho, obs.line_status[self._zone_line]
        n_line = max(status.size, 1)
        rows = self._intent_rows.copy()
        rows[:, : F.GLOBAL_DIM] = glob
        el = rows[:, F.GLOBAL_DIM + len(F.KINDS) :]
        el[0, :2] = max_rho, 1.0 - max_rho
        el[1] = F.line_row(obs, self._zone_lines[int(np.argmax(rho[self._zone_lines]))])
        el[2, :3] = (np.count_nonzero(~status) / n_line,
                     np.count_nonzero(~status & c.free[self._zone_line]) / n_line, max_rho)
        if hot:
            sub_max, sub_mean = c.sub_loading
            mean = sub_mean[hot]
            el[3, :4] = (sub_max[hot].max(), mean.sum() / mean.size,
                         min(int(self._topo_count[hot].sum()) / self.budget, 1.0), max_rho)
        r = self._redisp
        el[4, :4] = (obs.gen_margin_up[r].sum() / self._redisp_pmax,
                     obs.gen_margin_down[r].sum() / self._redisp_pmax, max_rho, len(r) / max(obs.n_gen, 1))
        el[5, :3] = (len(split) / self._zone_size,
                     c.sub_loading[0][split].max() if len(split) else 0.0, max_rho)
        return rows

    # ----- the flat mode's view --------------------------------------------------------------
    @property
    def n_flat(self) -> int:
        return self.layout.size

    def flat_proposal(self, obs: BaseObservation, index: int) -> Proposal:
        kind, target = self.layout.decode(index)
        if kind == "do_nothing":
            return Proposal(self.do_nothing(), kind)
        if kind == "disconnect_line":
            return Proposal(self.line_action(target, -1), kind, target)
        if kind == "reconnect_line":
            return Proposal(self.line_action(target, +1), kind, target)
        return Proposal(self.topology_action(obs, target), kind, self.catalog.topologies[target].sub)

    def flat_mask(self, obs: BaseObservation) -> np.ndarray:
        free = self.context(obs).free & self._zone_line
        sub_free = (obs.time_before_cooldown_sub[self._topo_sub] == 0) & self._zone_topo
        return np.concatenate(
            [[True], obs.line_status & free, ~obs.line_status & free, sub_free]
        ).astype(np.int8)

    def flat_rows(self, obs: BaseObservation) -> np.ndarray:
        c = self.context(obs)
        glob, lines = c.globals, c.lines
        layout = self.layout
        el = np.zeros((layout.size, F.ELEMENT_DIM), dtype=np.float32)
        el[0, :2] = glob[0], 1.0 - glob[0]
        layout.disconnections(el)[:] = lines
        layout.reconnections(el)[:] = lines
        if layout.n_topologies:
            max_sub, mean_sub = c.sub_loading
            current = obs.topo_vect[self._topo_idx]
            same = np.all((current == self._topo_bus) | (self._topo_bus == 0), axis=1)
            t = layout.topologies(el)
            t[:, 0] = max_sub[self._topo_sub]
            t[:, 1] = mean_sub[self._topo_sub]
            t[:, 2] = self._topo_moved
            t[:, 3] = self._topo_size
            t[:, 4] = np.minimum(obs.time_before_cooldown_sub[self._topo_sub] / F.TIME_SCALE, 1.0)
            t[:, 5] = same
        return F.rows(glob, self._flat_kinds, el)
