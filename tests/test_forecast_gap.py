"""eval/forecast_gap.py: how much of the coming rows the observation's features predict."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from conftest import load_script

forecast_gap = load_script("eval/forecast_gap.py")


def _chronic(folder, load, load_fc, prod, prod_fc):
    folder.mkdir()
    for name, rows in (("load_p", load), ("load_p_forecasted", load_fc), ("prod_p", prod),
                       ("prod_p_forecasted", prod_fc)):
        pd.DataFrame(rows, columns=["a", "b"]).to_csv(folder / f"{name}.csv.bz2", sep=";",
                                                      index=False)


def test_a_ramp_is_foretold_and_noise_is_not(tmp_path):
    """Loads on a ramp with a perfect one-step forecast: held misses by the ramp, the fitted
    predictor and the drift oracle do not. Production is a ramp plus noise the forecast does
    not know: nothing predicts it better than the forecast at h = 1."""
    rng = np.random.default_rng(0)
    t = np.arange(80, dtype=float)[:, None]
    dirs = []
    for i in range(3):
        load = 50 + (i + 1) * 0.5 * t + np.zeros((1, 2))
        prod = 40 + 0.2 * t + rng.normal(0, 1.0, (80, 2))
        fc_load = np.vstack([load[1:], load[-1:]])  # row t: the real t+1
        fc_prod = 40 + 0.2 * (t + 1) + np.zeros((1, 2))  # the ramp's t+1, without the noise
        _chronic(tmp_path / f"{i:04d}", load, fc_load, prod, fc_prod)
        dirs.append(tmp_path / f"{i:04d}")
    err = forecast_gap.errors(dirs, 4)
    loads, prod = err["loads"], err["production"]
    assert loads["held"][0] < 1e-6 and loads["held"][3] > 2.0  # off by 3 steps of the ramp
    assert max(loads["fitted"]) < 0.01  # F(t) + (h - 1)(F(t) - F(t-1)) is the ramp
    assert max(loads["oracle_drift"]) < 0.1 * loads["held"][3]  # (the average's ends bend)
    assert prod["fitted"][0] > 0.9 * prod["held"][0] > 1.0  # the noise stays


def test_the_script_prints_the_bundled_grid_s_tables(capsys):
    assert forecast_gap.main(["--horizon", "2", "--json", "--loading-starts", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    loading = out["stress_val_one_step_max_rho_error"]
    assert loading["real row"]["mean"] < 1e-4 < loading["forecast"]["mean"]  # the env's own next step
    assert loading["forecast"]["steps"] == 20
    table = out["mw_summed_abs_error_by_horizon"]
    assert set(table) == {"loads", "production"}
    assert all(len(v) == 2 and all(x > 0 for x in v) for part in table.values()
               for v in part.values())
    assert forecast_gap.main(["--horizon", "0"]) == 2
    assert forecast_gap.main(["--grid", "nope"]) == 2
    assert "unknown grid 'nope'" in capsys.readouterr().err
