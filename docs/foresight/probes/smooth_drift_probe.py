"""The smooth-drift oracle of docs/FORESIGHT.md ("What the forecast search plays, and which
part of the real future pays"), as it ran (a probe, not a controller; it reads the chronic
through the teacher's port).

    python docs/foresight/probes/smooth_drift_probe.py 0,2,4 out.json [HALF_WINDOW] [MODE]

``foresight_forecast`` whose forecast envs play O + S(i+k) - S(i+1), where S is a centred
moving average of 2·HALF_WINDOW+1 steps (default 6) of the chronic's real load p, load q and
production p, and O the first row of ``get_forecast_arrays``: the observation's own
injections (the probe took it for the t+1 forecast; it is not). Voltages held. MODE
``smooth`` plays S itself. Its ``next`` mode, also run, is now ``foresight_exact_forecast``'s
option ``exact_rows=1``.
"""
import sys

import numpy as np
from probe_loop import play

from hierzoo.agents.forecast_foresight import ExactForecastForesight

HALF = int(sys.argv[3]) if len(sys.argv) > 3 else 6
MODE = sys.argv[4] if len(sys.argv) > 4 else "drift"


def smooth(a: np.ndarray) -> np.ndarray:
    c = np.cumsum(np.vstack([np.zeros((1, a.shape[1])), a]), axis=0)
    i = np.arange(len(a))
    lo, hi = np.maximum(i - HALF, 0), np.minimum(i + HALF + 1, len(a))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


class SmoothDrift(ExactForecastForesight):
    name = "foresight_smooth_drift"

    def coming_injections(self, steps):
        data = self._port._raw.grid_env.chronics_handler.real_data.data
        held = [np.asarray(a, dtype=np.float64)[0] for a in self._obs.get_forecast_arrays()[:4]]
        out = []
        for j, (real, f) in enumerate(zip((data.load_p, data.load_q, data.prod_p), held, strict=False)):
            s = smooth(np.asarray(real, dtype=np.float64))
            idx = np.minimum(np.arange(data.current_index + 1, data.current_index + 1 + steps),
                             len(s) - 1)
            rows = s[idx] if MODE == "smooth" else f[None, :] + s[idx] - s[idx[0]]
            out.append((rows if j == 1 else np.maximum(rows, 0.0)).astype(np.float32))
        out.append(np.repeat(held[3][None, :], steps, 0).astype(np.float32))
        return tuple(out)


play(SmoothDrift, sys.argv[1], sys.argv[2])
