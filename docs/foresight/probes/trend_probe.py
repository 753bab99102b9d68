"""The linear-trend forecast probe of docs/FORESIGHT.md, as it ran (deployable: it reads only
the observation).

    python docs/foresight/probes/trend_probe.py 0,2,4 out.json

``foresight_forecast`` whose forecast envs play the first row of ``get_forecast_arrays``
extended by its change since the last step, added once a step up to the horizon, then held
(voltages held). That row is the observation's own injections, not the t+1 forecast the
probe took it for: the trend is the observed one.
"""
import sys

import numpy as np
from probe_loop import play

from hierzoo.agents.forecast_foresight import ForecastForesight


class TrendForecastForesight(ForecastForesight):
    name = "foresight_trend_forecast"

    def reset(self, seed=None):
        super().reset(seed)
        self._prev, self._seen = None, None

    def coming_injections(self, steps):
        f = tuple(np.asarray(a, dtype=np.float32)[0] for a in self._obs.get_forecast_arrays()[:4])
        if self._seen is None or self._seen[0] != self._step_index:  # once per real step
            self._prev = self._seen[1] if self._seen else None
            self._seen = (self._step_index, f)
        prev = self._prev
        slope = [np.zeros_like(a) for a in f] if prev is None else [a - b for a, b in zip(f, prev, strict=True)]
        slope[3] = np.zeros_like(f[3])  # voltages held
        h = np.minimum(np.arange(steps), self.horizon - 1)[:, None].astype(np.float32)
        rows = [np.maximum(a[None, :] + h * s[None, :], 0.0) for a, s in zip(f, slope, strict=True)]
        rows[1] = f[1][None, :] + h * slope[1][None, :]  # q may be negative
        rows[3] = np.repeat(f[3][None, :], steps, 0)
        return tuple(rows)


play(TrendForecastForesight, sys.argv[1], sys.argv[2])
