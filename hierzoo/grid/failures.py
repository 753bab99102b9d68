"""Why an episode ended, decided from Grid2Op's own step info, never guessed.

| mode | when |
|---|---|
| ``time_limit`` | the step cap or the end of the chronic was reached without a game over |
| ``overload`` | game over in a step where protections tripped overloaded lines (a thermal cascade) |
| ``infeasible`` | game over from the power flow (``BackendError``: divergence, islanding, a lost load or generator) or an infeasible dispatch (``ImpossibleRedispatching``), no line tripped |
| ``other`` | any other game over |
"""

from __future__ import annotations

from typing import Any

import numpy as np
from grid2op.Exceptions import BackendError, ImpossibleRedispatching

FAILURE_MODES: tuple[str, ...] = ("time_limit", "overload", "infeasible", "other")


def classify(game_over: bool, info: dict[str, Any]) -> str:
    """The failure mode of an episode whose last grid step returned ``info``."""
    if not game_over:
        return "time_limit"
    disc = info.get("disc_lines")
    if disc is not None and np.any(np.asarray(disc) >= 0):
        return "overload"
    if any(isinstance(e, (BackendError, ImpossibleRedispatching)) for e in info.get("exception") or []):
        return "infeasible"
    return "other"
