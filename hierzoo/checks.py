"""One-line checks of option values, shared by the env, its reset and the planners.

A word read from a command line or a hand-edited checkpoint (``"false"``, ``"0.9"``,
``"3"``) would otherwise be truthy, or fail deep inside a step. Each check raises ``error``
(a ``ValueError`` subclass of the caller's: :class:`~hierzoo.env_options.EnvOptionError`,
:class:`~hierzoo.grid.reset_options.ResetOptionError`) with a message naming the option,
its value and what is valid. It sits at the bottom of the package: it imports nothing of
hierzoo's.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

#: grid2op refuses larger seeds ("Seed is too big"), numpy negative ones.
MAX_SEED = 2**31 - 1


def short(value: Any) -> str:
    """``repr(value)`` on one line, at most 60 characters (what an error message quotes)."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."


def is_int(value: Any) -> bool:
    """An integer, numpy's included, that is not a boolean."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """A finite real number that is not a boolean."""
    return (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
            and math.isfinite(value))


def checked_flags(error: type[ValueError] = ValueError, **flags: Any) -> None:
    """Every one of ``flags`` is True or False (numpy's booleans included)."""
    for name, value in flags.items():
        if not isinstance(value, (bool, np.bool_)):
            raise error(f"{name} must be True or False, got {short(value)}")


def checked_numbers(none_ok: bool = False, error: type[ValueError] = ValueError,
                    **values: Any) -> None:
    """Every one of ``values`` is a finite number (or None, when ``none_ok``)."""
    for name, value in values.items():
        if not (is_number(value) or (value is None and none_ok)):
            also = " or None" if none_ok else ""
            raise error(f"{name} must be a finite number{also}, got {short(value)}")


def checked_integers(minimum: int | None = None, none_ok: bool = False,
                     error: type[ValueError] = ValueError, **values: Any) -> None:
    """Every one of ``values`` is an integer, at least ``minimum`` when given (or None,
    when ``none_ok``)."""
    for name, value in values.items():
        if value is None and none_ok:
            continue
        if not is_int(value) or (minimum is not None and value < minimum):
            also = ("" if minimum is None else f" >= {minimum}") + (" or None" if none_ok else "")
            raise error(f"{name} must be an integer{also}, got {short(value)}")


def checked_seed(seed: Any, error: type[ValueError] = ValueError) -> int | None:
    """``seed`` as a plain int (``None`` stays ``None``): an integer in [0, 2³¹ − 1]."""
    if seed is None:
        return None
    if not is_int(seed) or not 0 <= seed <= MAX_SEED:
        raise error(f"seed must be an integer in [0, 2**31 - 1] or None, got {short(seed)}")
    return int(seed)
