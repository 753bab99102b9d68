"""One-step prediction with ``obs.simulate``, where every kind of failure counts as unsafe.

Shields and the grounding executor both ask "what would max ρ be after this action?".
The answer lives here once, so that a simulation that raises, diverges, predicts a game
over, refuses the action as illegal or ambiguous, or returns NaN is never mistaken for a
safe one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

#: The predicted max ρ reported for an action whose simulation failed.
UNSAFE_RHO = math.inf


#: Loadings closer than this are a tie (batched screening and simulate differ by ~2e-7).
RHO_TOL = 1e-6


@dataclass(frozen=True)
class Prediction:
    """What one simulated step predicts for an action."""

    max_rho: float
    """Largest predicted line loading; ``inf`` when the simulation failed."""
    ok: bool
    """False when the simulation raised, diverged, ended the game or refused the action."""
    reason: str = ""
    """Why ``ok`` is False (empty when it is True)."""


def predict(obs: BaseObservation, action: BaseAction) -> Prediction:
    """Simulate ``action`` one step ahead from ``obs`` and summarise the outcome."""
    try:
        sim_obs, _reward, done, info = obs.simulate(action)
    except Exception as exc:  # noqa: BLE001 - any failure of the simulator is unsafe
        return Prediction(UNSAFE_RHO, False, f"simulate raised {type(exc).__name__}")
    if info.get("is_illegal") or info.get("is_ambiguous"):
        return Prediction(UNSAFE_RHO, False, "action refused by the rules")
    if info.get("exception"):
        return Prediction(UNSAFE_RHO, False, "power flow failed")
    if done:
        return Prediction(UNSAFE_RHO, False, "predicted game over")
    rho = np.asarray(sim_obs.rho, dtype=float)
    max_rho = float(rho.max()) if rho.size else 0.0
    if not math.isfinite(max_rho):
        return Prediction(UNSAFE_RHO, False, "non-finite loading")
    return Prediction(max_rho, True)


def least_loaded(preds: list[Prediction]) -> int:
    """Index of the lowest predicted max ρ; near-ties (``RHO_TOL``) go to the earliest."""
    low = min(p.max_rho for p in preds)
    return next(i for i, p in enumerate(preds) if p.max_rho <= low + RHO_TOL)
