"""The derated forecast search of docs/FORESIGHT.md ("What the forecast search plays, and
which part of the real future pays"), as it ran: a margin for the forecast's noise, deployable, at no extra flow.

    python docs/foresight/probes/derate_probe.py 0,2,4 out.json 0.98 [SCENARIO]

``foresight_forecast`` whose forecast envs have every thermal limit scaled by DERATE; the
loadings they predict are scaled back, so the real-against-predicted tolerance reads as
before.
"""
import sys

from probe_loop import play

from hierzoo.agents.forecast_foresight import ForecastForesight

DERATE = float(sys.argv[3])


class Derated(ForecastForesight):
    name = "foresight_forecast_derated"

    def _copy(self, env):
        out = super()._copy(env)
        if env is None:
            out.set_thermal_limit(out.get_thermal_limit() * DERATE)
        return out

    def _step(self, r, action):
        n = len(r.rhos)
        super()._step(r, action)
        if len(r.rhos) > n:
            r.rhos[-1] = r.rhos[-1] * DERATE


play(Derated, sys.argv[1], sys.argv[2], sys.argv[4] if len(sys.argv) > 4 else "stress_val",
     ("divergences", "searches"))
