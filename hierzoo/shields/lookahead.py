"""``lookahead``: accept an action only if K forecast steps of it, then doing nothing, stay safe.

The rollout is grid2op's own chained ``simulate`` (grid2op ≥ 1.9): ``obs.simulate(action)``,
then ``sim_obs.simulate(do_nothing)`` on the next forecast, ``horizon`` steps in all; each
step must keep max ρ ≤ ``rho_max`` with no game over, no protection trip, no refused action
and no failed power flow (:func:`hierzoo.predict.simulation.summarise`, as the one-step shields).
Cooldowns, maintenance (from the observation's schedule) and soft-overflow counters carry
from one simulated step to the next, as in ``env.step``; an opponent's attacks do not.

**What the forecasts are on the bundled grids** (``python eval/forecasts.py``, 200
do-nothing steps from reset): case14 and icaps ship forecasts one step (5 min) ahead only,
so ``simulate(time_step=2)`` raises ``NoForecastAvailable`` and a plain chain stops after
one step. They are noisy, not perfect: the t+1 forecast misses the realised total load by
0.37% (case14) and 0.20% (icaps), each generator by 0.48 and 1.2 MW on average, and
one-step simulate's max ρ misses the realised one by 0.003 on average (at most 0.012) on
case14, 0.008 (at most 0.069) on icaps. Beyond the grid's horizon this shield holds the last
forecast (grid2op's own rule for a forecast row it lacks,
``BaseObservation._get_array_from_forecast``): held, the t+1 forecast misses the total load
of t+2 and t+3 by 0.40% and 0.50% on case14, by 1.8% and 3.3% on icaps (extrapolating the
forecast's change from t does no better: 0.55% and 0.81%, 1.4% and 3.3%). So on these grids
the shield promises only this: the proposal, then K - 1 steps of doing nothing, stays
safe if the injections stay at their t+1 forecast. It catches what grid2op's own dynamics
add after the first step (a scheduled maintenance starting within K steps, a redispatch
still ramping towards its target), not a load that keeps rising; on a grid whose chronics
carry K-step forecasts the rollout uses them as they are.

When the proposal fails, do nothing and up to ``search`` neighbours are rolled out
(:class:`~hierzoo.shields.search.SearchShield`); when none passes, the action whose rollout
stays safe longest is executed, the proposal on a tie. A do-nothing proposal is executed
without a rollout when there is nothing to search (``search=0``). ``simulations`` counts
simulated steps: up to ``horizon`` per action rolled out.
"""

from __future__ import annotations

from grid2op.Action import BaseAction
from grid2op.Observation import BaseObservation

from hierzoo._grid2op import hold_forecast
from hierzoo.predict.simulation import summarise
from hierzoo.shields.search import Judgement, SearchShield


class LookaheadShield(SearchShield):
    """Veto proposals whose K-step forecast rollout (then do nothing) is unsafe."""

    name = "lookahead"

    def __init__(self, rho_max: float = 0.98, horizon: int = 3, search: int = 0, pool: int = 48):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1 step, got {horizon}")
        super().__init__(rho_max, search, pool)
        self.horizon = horizon

    def rollout(self, obs: BaseObservation, action: BaseAction) -> tuple[int, float, str]:
        """(steps that stayed safe, the largest max ρ seen on them, why the rollout stopped
        early or "")."""
        cur, peak = obs, 0.0
        minutes = float(obs.delta_time)
        for k in range(self.horizon):
            try:
                sim, _, done, info = cur.simulate(action if k == 0 else self.fallback())
            except Exception as exc:  # noqa: BLE001 - any failure of the simulator is unsafe
                return k, peak, f"step {k + 1}: simulate raised {type(exc).__name__}"
            pred = summarise(sim, done, info)
            if not pred.ok:
                return k, peak, f"step {k + 1}: {pred.reason}"
            if pred.max_rho > self.rho_max:
                return k, max(peak, pred.max_rho), (f"step {k + 1}: max rho {pred.max_rho:.3f}"
                                                    f" > {self.rho_max}")
            peak = max(peak, pred.max_rho)
            hold_forecast(sim, minutes)
            cur = sim
        return self.horizon, peak, ""

    def judge(self, obs: BaseObservation, action: BaseAction) -> Judgement:
        steps, peak, why = self.rollout(obs, action)
        sims = min(steps + 1, self.horizon)
        return Judgement(steps == self.horizon, (0.0, -steps), sims, reason=why)

    def __repr__(self) -> str:
        return (f"LookaheadShield(rho_max={self.rho_max}, horizon={self.horizon}, "
                f"search={self.search})")


class LookaheadProjectionShield(LookaheadShield):
    """The rollout test over do nothing and 16 nearest neighbours of
    the proposal (the projection shield's neighbourhood), not do nothing alone."""

    name = "lookahead_projection"

    def __init__(self, rho_max: float = 0.98, horizon: int = 3, search: int = 16, pool: int = 48):
        super().__init__(rho_max, horizon, search, pool)
