"""One-step prediction with ``obs.simulate``, where every kind of failure counts as unsafe.

Shields and the grounding executor both ask "what would max ρ be after this action?".
The answer lives here once, so that a simulation that raises, diverges, predicts a game
over, refuses the action as illegal or ambiguous, returns NaN, or shows protections
tripping lines (a cascade: simulate reports the loadings *after* the trip, which can look
low) is never mistaken for a safe one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

#: The predicted max ρ reported for an action whose simulation failed.
UNSAFE_RHO = math.inf


#: Loadings closer than this are a tie (batched screening and simulate differ by ~2e-7).
RHO_TOL = 1e-6
#: Dispatch, curtailment or storage amounts below this are none (grid2op's own 1e-7 tests).
ZERO_TOL = 1e-7


@dataclass(frozen=True)
class Prediction:
    """What one simulated step predicts for an action."""

    max_rho: float
    """Largest predicted line loading; ``inf`` when the simulation failed."""
    ok: bool
    """False when the simulation raised, diverged, ended the game or refused the action."""
    reason: str = ""
    """Why ``ok`` is False (empty when it is True)."""


def simulate_step(obs: BaseObservation, action: BaseAction) -> tuple[Any, float, bool, dict]:
    """``obs.simulate(action)`` (one step ahead), without copying the simulated observation.

    grid2op's ``simulate`` ends with a deep copy of the resulting observation, about a third
    of its cost; shields only read loadings from it, straight away. This runs the same steps
    (forecast injections of t+1 into the observation's own simulation env, then its
    ``simulate``) and returns that env's observation, valid until the next simulation.
    Observations without a simulation env go through ``obs.simulate`` (and its errors). An
    observation that forecasts nothing beyond now (one of ``obs.get_forecast_env()``'s
    envs) is simulated on its own injections
    (``time_step=0``): the forecast it was built from holds them.
    """
    sim_env = getattr(obs, "_obs_env", None)
    forecasts = getattr(obs, "_forecasted_inj", None)
    if forecasts is not None and len(forecasts) == 1:
        return obs.simulate(action, time_step=0)
    if sim_env is None or not forecasts or len(forecasts) < 2 or obs.action_helper is None:
        return obs.simulate(action)
    cache = obs._forecasted_grid_act
    if 1 not in cache:
        timestamp, injections = forecasts[1]
        cache[1] = {"timestamp": timestamp, "inj_action": obs.action_helper(injections)}
    sim_env.init(cache[1]["inj_action"], time_stamp=cache[1]["timestamp"], obs=obs, time_step=1)
    return sim_env.simulate(action)


def predict(obs: BaseObservation, action: BaseAction) -> Prediction:
    """Simulate ``action`` one step ahead from ``obs`` and summarise the outcome."""
    try:
        sim_obs, _reward, done, info = simulate_step(obs, action)
    except Exception as exc:  # noqa: BLE001 - any failure of the simulator is unsafe
        return Prediction(UNSAFE_RHO, False, f"simulate raised {type(exc).__name__}")
    return summarise(sim_obs, done, info)


def summarise(sim_obs: BaseObservation, done: bool, info: dict) -> Prediction:
    """The :class:`Prediction` of one simulated step's outcome (``simulate``'s returns)."""
    if info.get("is_illegal") or info.get("is_ambiguous"):
        return Prediction(UNSAFE_RHO, False, "action refused by the rules")
    if info.get("exception"):
        return Prediction(UNSAFE_RHO, False, "power flow failed")
    if done:
        return Prediction(UNSAFE_RHO, False, "predicted game over")
    tripped = np.flatnonzero(np.asarray(info.get("disc_lines", ())) >= 0)
    if tripped.size:
        return Prediction(UNSAFE_RHO, False, f"protections trip lines {tripped.tolist()}")
    rho = np.asarray(sim_obs.rho, dtype=float)
    max_rho = float(rho.max()) if rho.size else 0.0
    if not math.isfinite(max_rho):
        return Prediction(UNSAFE_RHO, False, "non-finite loading")
    return Prediction(max_rho, True)


def least_loaded(preds: list[Prediction]) -> int:
    """Index of the lowest predicted max ρ; near-ties (``RHO_TOL``) go to the earliest."""
    low = min(p.max_rho for p in preds)
    return next(i for i, p in enumerate(preds) if p.max_rho <= low + RHO_TOL)
