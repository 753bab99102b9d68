"""Checking ``hierzoo.env(...)``'s options before any grid is built: one clear error each.

Without this, a wrong type reached deep code first: ``max_steps="abc"`` ended in
``'<' not supported between instances of 'str' and 'int'``, ``budget=1.5`` or
``batched="no"`` were taken as they were, ``shield_options={"rho_max": "a"}`` failed inside
the shield, and an unknown option surfaced as grid2op's multi-line error listing its
arguments. :func:`check_env_options` runs first in :class:`hierzoo.raw_env` and raises an
:class:`EnvOptionError` naming the option, the value and what is valid.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from grid2op.MakeEnv.Make import ERR_MSG_KWARGS
from grid2op.Reward import BaseReward

from hierzoo.checks import checked_flags, checked_integers, checked_seed, is_int, is_number, short

#: Options hierzoo sets itself on grid2op.make: passing them would clash.
_RESERVED = ("dataset", "test", "backend")
#: make_grid_env's own keywords (beside grid2op.make's).
_GRID_KEYS = ("reward_class", "cached_chronics")


class EnvOptionError(ValueError):
    """An ``hierzoo.env`` option of the wrong type, outside its range, or unknown."""


def _int(name: str, value: Any, low: int, none_ok: bool = False) -> None:
    checked_integers(low, none_ok, EnvOptionError, **{name: value})


def _flag(name: str, value: Any) -> None:
    checked_flags(EnvOptionError, **{name: value})


def _shield_options(shield: Any, options: Any) -> None:
    """Keys the named shield's constructor takes, numbers of its defaults' kinds."""
    from hierzoo.shields import SHIELDS

    if options is None:
        return
    if not isinstance(options, Mapping):
        raise EnvOptionError(f"shield_options must be a dict, got {short(options)}")
    cls = SHIELDS.get(shield) if isinstance(shield, str) else None
    if cls is None:  # a Shield instance or class: its own constructor is the judge
        return
    own = cls.__init__ is not object.__init__
    params = {n: p for n, p in inspect.signature(cls.__init__).parameters.items()
              if own and n != "self"}
    for key, value in options.items():
        if key not in params:
            raise EnvOptionError(f"shield {shield!r} has no option {short(key)}: it takes "
                                 f"{', '.join(params) or 'none'}")
        default = params[key].default
        if isinstance(default, bool):
            _flag(f"shield_options[{key!r}]", value)
        elif isinstance(default, int) and not is_int(value):
            raise EnvOptionError(f"shield_options[{key!r}] must be an integer, got {short(value)}")
        elif isinstance(default, float) and not is_number(value):
            raise EnvOptionError(f"shield_options[{key!r}] must be a finite number, "
                                 f"got {short(value)}")


def check_env_options(options: Mapping[str, Any]) -> None:
    """Raise :class:`EnvOptionError` for the first bad option of :class:`hierzoo.raw_env`.

    ``options`` is the constructor's ``locals()``: its named options, and in
    ``grid_options`` whatever goes on to :func:`hierzoo.make_grid_env` and ``grid2op.make``.
    """
    from hierzoo.cycle import MODES, ZONES
    from hierzoo.shields import SHIELDS, Shield

    _int("planners", options["planners"], 1)
    _int("max_steps", options["max_steps"], 1, none_ok=True)
    if not is_int(options["budget"]) or options["budget"] < 1:
        raise EnvOptionError(f"budget must be an integer >= 1 (simulations per step), "
                             f"got {short(options['budget'])}")
    if options["mode"] not in MODES:
        raise EnvOptionError(f"unknown mode {short(options['mode'])}: use one of {', '.join(MODES)}")
    zones = options["zones"]
    if not (zones in ZONES or (isinstance(zones, (str, os.PathLike)) and Path(zones).is_file())):
        raise EnvOptionError(f"zones must be one of {', '.join(ZONES)} or a JSON file "
                             f"(substation -> zone), got {short(zones)}")
    _flag("judge_merge", options["judge_merge"])
    _flag("idle_zones", options["idle_zones"])
    _flag("sequential", options["sequential"])
    if options["planner_rewards"] not in ("team", "zone"):
        raise EnvOptionError(f"planner_rewards must be 'team' (every agent the step's reward) "
                             f"or 'zone' (each planner its zone's margin), got "
                             f"{short(options['planner_rewards'])}")
    shield = options["shield"]
    if not (shield is None or isinstance(shield, Shield) or (isinstance(shield, str) and shield in SHIELDS)
            or (isinstance(shield, type) and issubclass(shield, Shield))):
        raise EnvOptionError(f"unknown shield {short(shield)}: use one of {', '.join(SHIELDS)} "
                             "or pass a Shield instance")
    _int("topologies_per_sub", options["topologies_per_sub"], 0)
    checked_seed(options["seed"], EnvOptionError)
    _flag("locked_outages", options["locked_outages"])
    _flag("batched", options["batched"])
    _flag("strict", options["strict"])
    deadline = options["shield_deadline"]
    if deadline is not None and not (is_number(deadline) and deadline > 0):
        raise EnvOptionError(f"shield_deadline must be a positive number of seconds or None, "
                             f"got {short(deadline)}")
    _shield_options(options["shield"], options["shield_options"])
    grid_options = options.get("grid_options") or {}
    for key, value in grid_options.items():
        if key in _RESERVED:
            raise EnvOptionError(f"option {key!r} is hierzoo's to set (bundled data on "
                                 "LightSimBackend): leave it out")
        if key not in ERR_MSG_KWARGS and key not in _GRID_KEYS:
            raise EnvOptionError(f"unknown option {key!r}: see hierzoo.raw_env for hierzoo's, "
                                 "or grid2op.make's keyword arguments")
        if key == "cached_chronics":
            _flag(key, value)
        if key == "reward_class" and value is not None and not (
                isinstance(value, type) and issubclass(value, BaseReward)):
            raise EnvOptionError(f"reward_class must be a grid2op BaseReward subclass, "
                                 f"got {short(value)}")
