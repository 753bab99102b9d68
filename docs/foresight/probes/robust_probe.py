"""The forecast search made robust to its forecast's noise, as it ran (docs/FORESIGHT.md,
"Session 38"): deployable, a few more flows a search.

    python docs/foresight/probes/robust_probe.py 0,2,4 out.json K [SCENARIO]

``foresight_forecast`` whose searched sequence is followed only if it also survives the
horizon on K other forecasts: the held forecast with every row perturbed by Gaussian noise
of the size the forecast misses by (docs/FORESIGHT.md, "No observation foretells that row":
a mean absolute error of 0.55-0.59 MW a dispatchable unit, 0.14 wind, under 0.05 solar,
0.17-0.18 MW a load; σ = that error × √(π/2)). A sequence that dies on any of them is not
followed: the default move plays, as when the search finds nothing. The noise is seeded by
the episode's step, so a run replays.
"""
import sys

import numpy as np
from probe_loop import play

from hierzoo.agents.forecast_foresight import (
    PLAN_ROWS,
    ForecastForesight,
    forecast_env,
    held_forecast,
)
from hierzoo.agents.foresight import Rollout

K = int(sys.argv[3])
SIGMA_BY_TYPE = {"nuclear": 0.72, "thermal": 0.72, "hydro": 0.72, "wind": 0.18, "solar": 0.06}
SIGMA_LOAD = 0.22


class Robust(ForecastForesight):
    name = "foresight_forecast_robust"

    def __init__(self, **options):
        super().__init__(**options)
        self.rejected = 0
        self.robust_checks = 0

    def _noisy_rows(self, k: int) -> tuple[np.ndarray, ...]:
        obs = self._obs
        load_p, load_q, gen_p, gen_v = (np.array(a, dtype=float) for a in held_forecast(obs))
        rng = np.random.default_rng([self._step_index, k, int(obs.current_step)])
        sigma_gen = np.array([SIGMA_BY_TYPE.get(str(t), 0.0) for t in obs.gen_type])
        load_p = load_p + rng.normal(0.0, SIGMA_LOAD, load_p.shape)
        gen_p = gen_p + rng.normal(0.0, 1.0, gen_p.shape) * sigma_gen
        gen_p = np.clip(gen_p, 0.0, obs.gen_pmax)
        return load_p, load_q, gen_p, gen_v

    def _robust(self, actions) -> bool:
        """Does the searched prefix ``actions``, then the continuation, survive every noisy
        forecast?"""
        for k in range(K):
            self.robust_checks += 1
            self.copies += 1
            try:
                env = forecast_env(self._obs, PLAN_ROWS * self.horizon, self._noisy_rows(k))
            except Exception:  # a forecast whose first power flow diverges: not survived
                return False
            r = Rollout(env=env, fixed=len(actions))
            for a in actions:
                if r.over:
                    break
                self._step(r, a)
            self._extend(r)
            survived = self._survives(r)
            r.close()
            if not survived:
                return False
        return True

    def _search(self, obs, baseline):
        plan = super()._search(obs, baseline)
        if plan is baseline or plan.fixed == 0 or not self._survives(plan):
            return plan
        if self._robust(plan.actions[: plan.fixed]):
            return plan
        self.rejected += 1
        plan.close()
        baseline.close()
        return baseline  # dies: not followed, the default move plays


play(Robust, sys.argv[1], sys.argv[2], sys.argv[4] if len(sys.argv) > 4 else "stress_val",
     ("divergences", "searches", "rejected", "robust_checks"))
