"""hierzoo's boundary with grid2op's internals: every private name used outside the
prediction engine, every patch and every workaround of a grid2op behaviour, in one file.

The prediction engine (:mod:`hierzoo.predict`: ``simulation``, ``screening``, ``fastbase``,
``dispatch``) re-implements part of ``obs.simulate``'s step and so reads grid2op's private
state itself; nothing else in hierzoo does. Upgrading grid2op means reading this file and
that folder. It sits at the bottom of the package: it imports nothing of hierzoo's.
hierzoo was checked against the versions of :data:`CHECKED`: importing it with others is a
one-line error, unless ``HIERZOO_IGNORE_VERSIONS=1`` is set (at your own risk).
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import os
import types
from collections.abc import Iterator
from typing import Any

import grid2op
import lightsim2grid
from grid2op.Action import BaseAction
from grid2op.Chronics import GridStateFromFile
from grid2op.Environment import BaseEnv
from grid2op.Environment._obsEnv import _ObsEnv

#: The versions whose internals this file and hierzoo/predict/ were written against.
CHECKED = {"grid2op": "1.12.6", "lightsim2grid": "1.2.0"}
OPT_OUT = "HIERZOO_IGNORE_VERSIONS"


class UnsupportedVersionError(ImportError):
    """grid2op or lightsim2grid is not the version hierzoo's internals were checked against."""


def check_versions() -> None:
    """Refuse other grid2op / lightsim2grid versions (opt out with ``HIERZOO_IGNORE_VERSIONS=1``)."""
    if os.environ.get(OPT_OUT) == "1":
        return
    found = {"grid2op": grid2op.__version__, "lightsim2grid": lightsim2grid.__version__}
    for name, want in CHECKED.items():
        if found[name] != want:
            raise UnsupportedVersionError(
                f"hierzoo was checked against {name} {want}, found {name} {found[name]}: "
                f"pip install {name}=={want}, or set {OPT_OUT}=1 to try anyway")


#: Grid files parsed by :func:`grid_files_parsed_once`, by (path, mtime, size).
_PARSED_GRIDS: dict[tuple[str, int, int], Any] = {}


def forget_parsed_grids() -> None:
    """Drop the parses kept by :func:`grid_files_parsed_once` (the next build reads the file)."""
    _PARSED_GRIDS.clear()


@contextlib.contextmanager
def grid_files_parsed_once() -> Iterator[None]:
    """Within it, pandapower's ``from_json`` (the backend's read of a grid's ``grid.json``)
    parses each file once per process and then hands out deep copies: the parse and its
    format conversion are ~80% of building an env (measured 0.8 s of 1.1 s on case14,
    quiet), a copy 0.02-0.06 s; every backend still gets a net of its own to change."""
    import pandapower

    parse = pandapower.from_json

    def parsed_once(filename: Any, *args: Any, **kwargs: Any) -> Any:
        if args or kwargs or not isinstance(filename, (str, os.PathLike)) \
                or not os.path.isfile(filename):
            return parse(filename, *args, **kwargs)
        stat = os.stat(filename)
        key = (os.path.realpath(filename), stat.st_mtime_ns, stat.st_size)
        if key not in _PARSED_GRIDS:
            _PARSED_GRIDS[key] = parse(filename)
        return copy.deepcopy(_PARSED_GRIDS[key])

    pandapower.from_json = parsed_once
    try:
        yield
    finally:
        pandapower.from_json = parse


def close_simulation_env_once() -> None:
    """Works around grid2op 1.12.6 closing a simulation env twice at garbage collection
    (its owner's close, then its own ``__del__``), which prints an ignored ``EnvError``."""
    if getattr(_ObsEnv.close, "hierzoo_once", False):
        return
    close = _ObsEnv.close

    def close_once(self: _ObsEnv) -> None:
        if not getattr(self, "_BaseEnv__closed", False):
            close(self)

    close_once.hierzoo_once = True  # type: ignore[attr-defined]
    _ObsEnv.close = close_once


def forget_ambiguity_check(action: BaseAction) -> BaseAction:
    """Works around grid2op 1.12.6 marking an action "checked, not ambiguous" even when its
    check found it ambiguous: an action simulated once would then run unchecked."""
    action._cached_is_not_ambiguous = False
    return action


def ambiguity_checked(action: BaseAction) -> bool:
    """Whether grid2op has marked ``action`` "checked, not ambiguous" (see above)."""
    return bool(action._cached_is_not_ambiguous)


# ----- forecasts ---------------------------------------------------------------------------------
def forecasts(obs: Any) -> list[tuple[Any, dict]]:
    """The observation's forecast rows ``[(timestamp, {"injection": ...}), ...]`` (row 0 is
    now); grid2op exposes them only through ``simulate``."""
    return obs._forecasted_inj


def set_forecasts(obs: Any, rows: list[tuple[Any, dict]]) -> None:
    """Give ``obs`` other forecast rows (and drop the actions grid2op built from the old)."""
    obs._forecasted_inj = rows
    obs._forecasted_grid_act = {}


def hold_forecast(sim_obs: Any, minutes: float) -> None:
    """Give a chained simulated observation a next forecast if the grid has none: its last
    one held (grid2op's own rule for a missing row, ``_get_array_from_forecast``)."""
    rows = forecasts(sim_obs)
    if rows and len(rows) < 2:
        stamp, injections = rows[-1]
        set_forecasts(sim_obs, [rows[0], (stamp + datetime.timedelta(minutes=minutes),
                                          injections)])


def simulation_parameters(obs: Any) -> Any:
    """The parameters of the env ``obs.simulate`` runs in."""
    return obs._obs_env.parameters


# ----- opponents ---------------------------------------------------------------------------------
def opponent(env: BaseEnv) -> Any:
    """The env's opponent (grid2op has no public accessor)."""
    return env._opponent


def reset_opponent(env: BaseEnv) -> None:
    """Stop any running attack, so that none carries into the next reset."""
    env._oppSpace.reset()


def canonical_opponent(env: BaseEnv, seed: int, duration: int) -> None:
    """Make the opponent's state before a reset a function of the seed alone.

    Works around two grid2op 1.12.6 behaviours: its reset fast-forwards ``"init ts"`` steps
    with the previous episode's opponent still active, and ``GeometricOpponent.reset``
    samples its attack schedule with the *previous* episode's duration (it updates
    ``_episode_max_time`` only afterwards), so an icaps episode otherwise depends on the
    episode the process ran before (measured: another attacked line at step 19).
    """
    adversary = opponent(env)
    # GeometricOpponentMultiArea (l2rpn_idf_2023) holds one GeometricOpponent per area,
    # each with the same stale duration
    parts = [adversary, *(getattr(adversary, "list_opponents", None) or ())]
    env.seed(seed)
    for part in parts:
        if hasattr(part, "_episode_max_time"):
            part._episode_max_time = duration
    reset_opponent(env)
    for part in parts:
        if hasattr(part, "_episode_max_time"):
            part._episode_max_time = duration


def lock_line_cooldowns(env: BaseEnv, lines: list[int], steps: int) -> Any:
    """Put ``lines`` on cooldown for ``steps`` and return the regenerated observation, so the
    first observation of a locked outage shows the lock (grid2op has no public setter)."""
    cooldown = env._times_before_line_status_actionable
    cooldown[lines] = cooldown[lines].clip(min=steps)
    env._last_obs = None
    return env.get_obs()


# ----- chronics ----------------------------------------------------------------------------------
def cached_chronics(data: Any) -> list[Any]:
    """The chronics a ``MultifolderWithCache`` holds (grid2op has no public accessor)."""
    return data._cached_data


def jump_on_fast_forward(chronic: GridStateFromFile) -> None:
    """Replace this chronic's ``fast_forward`` by :func:`skip_rows` (same state, no loop)."""
    chronic.fast_forward = types.MethodType(skip_rows, chronic)


def skip_rows(self: GridStateFromFile, nb_timestep: int) -> None:
    """``GridStateFromFile.fast_forward`` for data held in memory, without the loop.

    grid2op starts an episode at "init ts" by calling ``load_next`` once per skipped step
    and dropping what it builds (~2 ms of a case14 reset at a random start). Moving the
    row index, step counter and date at once gives the same state; where the loop would
    stop (the chronic's or max_iter's end), the loop runs and raises as before.
    """
    last = self.current_index + nb_timestep
    if last >= self.tmp_max_index or (self._max_iter > 0
                                      and self.curr_iter + nb_timestep - 1 > self._max_iter):
        return GridStateFromFile.fast_forward(self, nb_timestep)
    self.current_index = last
    self.curr_iter += nb_timestep
    self.current_datetime += nb_timestep * self.time_interval
    return None


def episode_spaces(env: BaseEnv) -> tuple[Any, Any]:
    """The env's action space of its own modifications and its opponent's action space
    (what grid2op's ``EpisodeData`` stores beside the agent's; the Runner reads them so)."""
    return env._helper_action_env, env._opponent_action_space


def episode_step_parts(env: BaseEnv) -> tuple[Any, Any]:
    """The last step's env modification and opponent attack, as the Runner stores them."""
    return env._env_modification, env._oppSpace.last_attack


# ----- DC model ----------------------------------------------------------------------------------
def dc_susceptances(obs: Any) -> Any:
    """Each grid2op line's DC susceptance (per unit; transformers include their ratio), read
    from the lightsim2grid model of the observation's simulation backend (grid2op and
    lightsim2grid 1.2 put lines first, transformers after, in grid2op's line order).
    Raises ``TypeError`` for a backend that is not lightsim2grid's."""
    import numpy as np

    grid = getattr(getattr(getattr(obs, "_obs_env", None), "backend", None), "_grid", None)
    if grid is None or not hasattr(grid, "get_trafos"):
        raise TypeError("the DC model reads line susceptances from a LightSimBackend: build the "
                        "env with backend=LightSimBackend()")
    branches = [*grid.get_lines(), *grid.get_trafos()]
    return np.array([float(np.real(b.ydc_11)) for b in branches])


def game_rules(env: BaseEnv) -> Any:
    """The env's rules object (``DefaultRules``, ``RulesByArea``, …): what its step judges
    every action by (grid2op keeps it behind the private ``_game_rules`` checker)."""
    return env._game_rules.legal_action


def rule_areas(env: BaseEnv) -> list[list[int]] | None:
    """The substations of each area of a grid played under ``RulesByArea`` (its rules give
    each area its own per-step limits), in the rules' order; None under other rules."""
    return _by_area(env, "substations_id_by_area")


def lines_by_area(env: BaseEnv) -> list[list[int]] | None:
    """Line ids of each area under ``RulesByArea`` (a line's area is its origin
    substation's), in the order of :func:`rule_areas`; None under other rules."""
    return _by_area(env, "lines_id_by_area")


def _by_area(env: BaseEnv, attribute: str) -> list[list[int]] | None:
    areas = getattr(game_rules(env), attribute, None)
    return None if areas is None else [sorted(int(i) for i in ids) for ids in areas.values()]


class _ObservedEnv:
    """What grid2op's rules objects read of an env (line status, cooldowns, parameters, the
    topology), taken from an observation: so the rules judge an action at the observed state,
    in the AEC env as in grid2op's Runner, whose env the agent never holds."""

    def __init__(self, obs: Any, parameters: Any):
        self._parameters = self.parameters = parameters
        self._times_before_line_status_actionable = obs.time_before_cooldown_line
        self._times_before_topology_actionable = obs.time_before_cooldown_sub
        self._line_status = obs.line_status
        self.backend = types.SimpleNamespace(get_topo_vect=lambda: obs.topo_vect)

    def get_current_line_status(self) -> Any:
        return self._line_status


_OBSERVED: dict[type, type] = {}


def legal_by_rules(rules: Any, parameters: Any, obs: Any, action: BaseAction) -> tuple[bool, str]:
    """Would ``rules`` (:func:`game_rules` of the grid) accept ``action`` at ``obs``'s state
    (per-step limits, per area where the grid has areas; cooldowns; storage)? The rules
    object itself judges, not its checker, which waves every action through before the
    first step. (legal, grid2op's reason on one line)."""
    cls = type(obs)
    if cls not in _OBSERVED:  # the rules read the grid's class attributes (storage units)
        _OBSERVED[cls] = type("ObservedEnv", (_ObservedEnv,), {
            "n_storage": cls.n_storage, "storage_pos_topo_vect": cls.storage_pos_topo_vect})
    legal, reason = rules(action, _OBSERVED[cls](obs, parameters))
    return bool(legal), "" if reason is None else str(reason).splitlines()[0]
