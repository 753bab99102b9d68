"""The paper's evaluation scenarios as fixed episode lists, and the train/eval split.

Every episode is 200 steps (as in the paper), starts at a documented (chronic, start)
point through grid2op's reset options ``"time serie id"``, ``"init ts"`` and
``"max step"``, and is seeded with :func:`episode_seed` (base seed × 1000 + episode index;
``--seed`` sets the base, 0 by default). Episodes interleave chronics, so the first N of a
scenario are spread over all of them.

| scenario | grid | episodes | what varies |
|---|---|---|---|
| ``nominal`` | ``l2rpn_case14_sandbox`` | 30 | 3 chronics × starts 0, 36, …, 324 |
| ``stress`` | ``l2rpn_case14_sandbox`` | 20 | the committed cases of ``hierzoo/data/stress_cases.json`` (``eval: true``): one line forced out at the first step and locked all episode |
| ``stress_wide`` | ``l2rpn_case14_sandbox`` | 100 | the committed cases of ``hierzoo/data/stress_wide.json``: 70 single and 30 double locked outages at start points of no other scenario (:mod:`hierzoo.evaluation.stress_wide`) |
| ``unseen`` | ``l2rpn_case14_sandbox_diff_grid`` | 20 | 3 chronics × starts 18, 72, …, 342 (zero-shot: other line parameters) |
| ``icaps`` | ``l2rpn_icaps_2021`` | 20 | 2 chronics × starts 0, 8, …, 72, with the grid's own GeometricOpponent, seeded per episode (zero-shot) |
| ``idf`` | ``l2rpn_idf_2023`` | 20 | 118 substations, storage: 2 chronics × starts 0, 36, …, 324, with the grid's own multi-area opponent, seeded per episode (zero-shot; the multi-planner table) |
| ``idf_stress`` | ``l2rpn_idf_2023`` | 60 | the committed cases of ``hierzoo/data/idf_stress.json`` (``eval_ids``): one or two lines locked out from the first step at starts 348–372 of no other scenario, no opponent and no random maintenance beside them, chosen by do nothing's and the expert's runs (:mod:`hierzoo.evaluation.idf_stress`); the report's set |
| ``idf_val`` | ``l2rpn_idf_2023`` | 60 | the same file's ``val_ids``: other cases at the same starts, chosen by the same rule; choose options here, report on ``idf_stress`` |
| ``grid:NAME`` | any bundled grid | ≤ 20 | the grid's chronics × starts 0, 36, … (as long as a 200-step episode fits), interleaved, the grid's own opponent on (``eval/evaluate.py --grid NAME``) |

**The split.** Training uses ``l2rpn_case14_sandbox`` only (``unseen`` and ``icaps`` are
zero-shot). On case14 the (chronic, start) points of ``nominal``, ``stress`` and
``unseen`` (which replays case14's own time series on other line parameters) are
reserved: :func:`training_start_allowed` says no to them. Stress training draws from the
pool of :func:`stress_training_pool` (cases with ``eval: false``), checked by
:func:`stress_case_allowed`; pool cases share (chronic, start) points with evaluation cases,
never the outage line at that point.

**What overlaps, honestly.** case14 ships 3 chronics × 576 steps, and the evaluation
windows (200 steps, starts every 36 steps) cover every step of every chronic. Any case14
training episode therefore replays load and generation that evaluation also plays, shifted
in time; the split separates start points (initial state, phase of the daily cycle) and
stress cases, not data. Only ``icaps`` (another grid, other time series, an opponent) is
held-out data; ``unseen`` holds out the grid's line parameters, not its time series.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from hierzoo.data import IDF_STRESS, STRESS_CASES, STRESS_WIDE, data_file

EPISODE_STEPS = 200
SEED_STRIDE = 1000
MAX_BASE_SEED = 2_000_000  # keeps every episode seed below 2**31 - 1, grid2op's largest seed

CASE14 = "l2rpn_case14_sandbox"
UNSEEN = "l2rpn_case14_sandbox_diff_grid"
ICAPS = "l2rpn_icaps_2021"
IDF = "l2rpn_idf_2023"
#: Bundled chronics, in grid2op's order (the index is the "time serie id").
CHRONICS: dict[str, tuple[str, ...]] = {
    CASE14: ("0000", "0001", "0002"),
    UNSEEN: ("0000", "0001", "0002"),
    ICAPS: ("Scenario_april_17_wk1", "Scenario_august_21_wk1"),
    IDF: ("2035-01-15_0", "2035-08-20_0"),
}
NOMINAL_STARTS = tuple(range(0, 360, 36))
UNSEEN_STARTS = tuple(range(18, 396, 54))
ICAPS_STARTS = tuple(range(0, 80, 8))
#: Starts of a ``grid:NAME`` scenario: every 36 steps (3 hours), as nominal's.
GRID_START_STRIDE = 36
GRID_EPISODES = 20
GRID_PREFIX = "grid:"
TRAINING_GRIDS = (CASE14,)


class UnknownScenarioError(ValueError):
    """A scenario name that is not defined here."""


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation episode: where it starts and what is forced out."""

    index: int
    chronic: str
    chronic_index: int
    start: int
    outage_line: int | None = None
    case_id: str | None = None
    outage_lines: tuple[int, ...] = ()
    """All the locked lines when there are several (``outage_line`` is then the first)."""


@dataclass(frozen=True)
class Scenario:
    """A named, fixed list of episodes on one grid."""

    name: str
    grid: str
    description: str
    episodes: tuple[EpisodeSpec, ...]
    max_steps: int = EPISODE_STEPS
    locked_outages: bool = False

    def env_kwargs(self) -> dict[str, Any]:
        """Constructor options of :class:`hierzoo.raw_env` for this scenario."""
        return {"grid": self.grid, "max_steps": self.max_steps,
                "locked_outages": self.locked_outages}

    def reset_options(self, ep: EpisodeSpec, max_steps: int | None = None) -> dict[str, Any]:
        """Reset options for one episode (``outage_lines`` is hierzoo's locked outage)."""
        opts: dict[str, Any] = {"time serie id": ep.chronic_index,
                                "max step": max_steps or self.max_steps}
        if ep.start > 0:  # grid2op refuses "init ts": 0 (no fast-forward is the default)
            opts["init ts"] = ep.start
        if ep.outage_lines:
            opts["outage_lines"] = list(ep.outage_lines)
        elif ep.outage_line is not None:
            opts["outage_lines"] = [ep.outage_line]
        return opts


def episode_seed(base_seed: int, index: int) -> int:
    """The seed of episode ``index`` (env, opponent and planner are all seeded with it)."""
    if not 0 <= base_seed < MAX_BASE_SEED:
        raise ValueError(f"seed must be in [0, {MAX_BASE_SEED}), got {base_seed}")
    return base_seed * SEED_STRIDE + index


def _interleaved(grid: str, starts: tuple[int, ...], n: int,
                 chronics: tuple[str, ...] | None = None) -> tuple[EpisodeSpec, ...]:
    chronics = chronics or CHRONICS[grid]
    points = [(c, s) for s in starts for c in range(len(chronics))][:n]
    return tuple(EpisodeSpec(i, chronics[c], c, s) for i, (c, s) in enumerate(points))


@cache
def stress_data() -> dict[str, Any]:
    """The committed stress cases (``hierzoo/data/stress_cases.json``), read once."""
    return json.loads(data_file(STRESS_CASES).read_text())


def _stress_episodes() -> tuple[EpisodeSpec, ...]:
    data = stress_data()
    by_id = {c["id"]: c for c in data["cases"]}
    cases = [by_id[i] for i in data["eval_ids"]]
    return tuple(EpisodeSpec(i, c["chronic"], c["chronic_index"], c["start"], c["line"], c["id"])
                 for i, c in enumerate(cases))


@cache
def _wide_data() -> dict[str, Any]:
    """The committed wide stress scan (``hierzoo/data/stress_wide.json``), read once."""
    return json.loads(data_file(STRESS_WIDE).read_text())


def _wide_specs(cases: list[dict[str, Any]]) -> tuple[EpisodeSpec, ...]:
    return tuple(EpisodeSpec(i, c["chronic"], c["chronic_index"], c["start"], c["lines"][0],
                             c["id"], tuple(c["lines"])) for i, c in enumerate(cases))


@cache
def _wide_episodes() -> tuple[EpisodeSpec, ...]:
    data = _wide_data()
    by_id = {c["id"]: c for c in data["cases"]}
    return _wide_specs([by_id[i] for i in data["eval_ids"]])


@cache
def _validation_episodes() -> tuple[EpisodeSpec, ...]:
    """70 single and 30 double outages of ``stress_wide.json`` outside its evaluation set,
    evenly spaced in the file's order (chronic, start, lines): the same starts, other lines."""
    data = _wide_data()
    held = set(data["eval_ids"])
    free = [c for c in data["cases"] if c["id"] not in held]
    chosen = []
    for size, n in ((1, 70), (2, 30)):
        group = [c for c in free if len(c["lines"]) == size]
        chosen += [group[round(i * (len(group) - 1) / (n - 1))] for i in range(n)]
    return _wide_specs(chosen)


@cache
def idf_stress_data() -> dict[str, Any]:
    """The committed idf stress scan (``hierzoo/data/idf_stress.json``), read once."""
    return json.loads(data_file(IDF_STRESS).read_text())


def _idf_episodes(key: str) -> tuple[EpisodeSpec, ...]:
    """``idf_stress`` (``key="eval_ids"``) or ``idf_val`` (``"val_ids"``), in pick order."""
    data = idf_stress_data()
    by_id = {c["id"]: c for c in data["cases"]}
    return _wide_specs([by_id[i] for i in data[key]])


@cache
def scenarios() -> dict[str, Scenario]:
    """All scenarios by name."""
    return {
        "nominal": Scenario("nominal", CASE14, "case14, no disturbance",
                            _interleaved(CASE14, NOMINAL_STARTS, 30)),
        "stress": Scenario("stress", CASE14, "case14, one endangering line outage locked "
                           "from the first step", _stress_episodes(), locked_outages=True),
        "stress_wide": Scenario("stress_wide", CASE14, "case14, one or two endangering lines "
                                "locked out from the first step, at starts no other scenario "
                                "or training uses", _wide_episodes(), locked_outages=True),
        "stress_val": Scenario("stress_val", CASE14, "stress_wide's starts with other endangering "
                               "outages: a validation set to choose options on, never trained on",
                               _validation_episodes(), locked_outages=True),
        "unseen": Scenario("unseen", UNSEEN, "case14 with other line parameters, zero-shot",
                           _interleaved(UNSEEN, UNSEEN_STARTS, 20)),
        "icaps": Scenario("icaps", ICAPS, "icaps 2021 (36 subs) with its GeometricOpponent, "
                          "zero-shot", _interleaved(ICAPS, ICAPS_STARTS, 20)),
        "idf": Scenario("idf", IDF, "idf 2023 (118 subs, storage) with its multi-area "
                        "opponent, zero-shot", _interleaved(IDF, NOMINAL_STARTS, 20)),
        "idf_stress": Scenario("idf_stress", IDF, "idf 2023, one or two endangering lines "
                               "locked out from the first step (a double in two areas), at "
                               "starts no other scenario uses; the locked outage replaces the "
                               "grid's opponent and its random maintenance, nothing else "
                               "attacks", _idf_episodes("eval_ids"), locked_outages=True),
        "idf_val": Scenario("idf_val", IDF, "idf_stress's starts with other endangering "
                            "outages: a validation set to choose options on",
                            _idf_episodes("val_ids"), locked_outages=True),
    }


@cache
def grid_layout(grid: str) -> tuple[tuple[str, ...], int, int]:
    """(chronic names in grid2op's order, steps per chronic, substations) of a bundled grid; builds the
    grid once per process. Raises :class:`UnknownScenarioError` naming the bundled grids."""
    import warnings

    from hierzoo.grid.grids import UnknownGridError, make_grid_env

    try:
        env = make_grid_env(grid)
    except UnknownGridError as exc:
        raise UnknownScenarioError(str(exc)) from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            paths = getattr(env.chronics_handler.real_data, "subpaths", None)
            if paths is None:
                raise UnknownScenarioError(f"grid {grid!r} does not keep its chronics in one "
                                           "folder (a multi-mix grid): name one of its mixes")
            return (tuple(Path(p).name for p in paths), int(env.chronics_handler.max_timestep()),
                    int(env.n_sub))
    finally:
        env.close()


def grid_scenario(grid: str) -> Scenario:
    """Any bundled grid as a scenario (``grid:NAME``): its chronics × starts every
    :data:`GRID_START_STRIDE` steps where a 200-step episode fits, interleaved, the first
    :data:`GRID_EPISODES`, with the grid's own opponent (if it has one) on."""
    chronics, length, _ = grid_layout(grid)
    starts = tuple(range(0, max(length - EPISODE_STEPS, 0) + 1, GRID_START_STRIDE))
    n = min(GRID_EPISODES, len(starts) * len(chronics))
    return Scenario(GRID_PREFIX + grid, grid, f"{grid}, its own opponent on, {n} episodes "
                    f"over {len(chronics)} chronics", _interleaved(grid, starts, n, chronics),
                    max_steps=min(EPISODE_STEPS, length))


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (``grid:NAME`` for any bundled grid); an unknown name
    lists the known ones."""
    if name.startswith(GRID_PREFIX):
        return grid_scenario(name[len(GRID_PREFIX):])
    known = scenarios()
    if name not in known:
        raise UnknownScenarioError(f"unknown scenario {name!r}: known scenarios are "
                                   f"{', '.join(known)}, or grid:NAME for any bundled grid")
    return known[name]


# ----- the train/eval split (imported by the learner) -----------------------------------
def _chronic_name(grid: str, chronic: str | int) -> str:
    return CHRONICS[grid][chronic] if isinstance(chronic, int) else str(chronic)


@cache
def eval_starts(grid: str = CASE14) -> frozenset[tuple[str, int]]:
    """(chronic name, start) points reserved for evaluation on ``grid``'s time series."""
    same_series = {CASE14: (CASE14, UNSEEN), UNSEEN: (CASE14, UNSEEN)}.get(grid, (grid,))
    return frozenset((ep.chronic, ep.start) for s in scenarios().values()
                     if s.grid in same_series for ep in s.episodes)


def __getattr__(name: str) -> Any:
    """``EVAL_STARTS``, case14's reserved (chronic, start) points (nominal, stress and
    unseen evaluation), built on first use: importing this module reads no data file, so
    the scans that write them (``eval/find_stress_cases.py``) run without them."""
    if name == "EVAL_STARTS":
        return eval_starts(CASE14)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def training_start_allowed(chronic: str | int, start: int, grid: str = CASE14,
                           margin: int = 0) -> bool:
    """May training start an episode at (chronic, start)? ``chronic``: name or index.

    False on zero-shot grids and within ``margin`` steps of a reserved start.
    """
    if grid not in TRAINING_GRIDS:
        return False
    name = _chronic_name(grid, chronic)
    return all(abs(start - s) > margin for c, s in eval_starts(grid) if c == name)


def stress_training_pool() -> list[dict[str, Any]]:
    """The committed stress cases free for training (``eval: false``), as in the JSON."""
    return [c for c in stress_data()["cases"] if not c["eval"]]


def stress_case_allowed(chronic: str | int, start: int, line: int) -> bool:
    """May training use the locked outage of ``line`` at (chronic, start)?"""
    name = _chronic_name(CASE14, chronic)
    return all((ep.chronic, ep.start) != (name, start) or line not in
               (ep.outage_lines or (ep.outage_line,))
               for s in ("stress", "stress_wide", "stress_val") for ep in scenarios()[s].episodes)
