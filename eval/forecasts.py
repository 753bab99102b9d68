"""How good the bundled grids' own forecasts are: forecast against the realised next steps.

    python eval/forecasts.py [--steps 200] [--grids l2rpn_case14_sandbox l2rpn_icaps_2021]

Over a do-nothing run from reset, for each step: how many steps ahead the observation
forecasts; the t+1 forecast's error on total load (relative) and on each load and
generator (MW); the error of one-step ``simulate``'s max ρ against the realised one; and
the error of *holding* the t+1 forecast for t+2 and t+3 (what the ``lookahead`` shield does
past a one-step horizon) and of extrapolating its change from t instead. Prints one JSON document; the ``lookahead`` docstring quotes it.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

import numpy as np

from hierzoo._grid2op import forecasts
from hierzoo.grid.grids import make_grid_env


def measure(grid: str, steps: int) -> dict[str, float]:
    """Forecast errors over ``steps`` do-nothing steps of ``grid`` (chronic 0, seed 0)."""
    env = make_grid_env(grid, seed=0)
    obs, noop = env.reset(), env.action_space({})
    horizons, load_rel, load_mw, gen_mw, rho_err = [], [], [], [], []
    held: dict[int, list[float]] = {2: [], 3: []}
    trend: dict[int, list[float]] = {2: [], 3: []}
    past: list[tuple[np.ndarray, np.ndarray]] = []  # (load then, its t+1 forecast), 1-2 steps ago
    for _ in range(steps):
        horizons.append(len(forecasts(obs)) - 1)
        inj = forecasts(obs)[1][1]["injection"]
        sim, *_ = obs.simulate(noop)
        nxt, _, done, _ = env.step(noop)
        if done:
            break
        f_load = np.asarray(inj["load_p"], dtype=float)
        load_rel.append(abs(f_load.sum() - nxt.load_p.sum()) / nxt.load_p.sum())
        load_mw.append(float(np.abs(f_load - nxt.load_p).mean()))
        if "prod_p" in inj:
            gen_mw.append(float(np.abs(np.asarray(inj["prod_p"]) - nxt.gen_p).mean()))
        rho_err.append(abs(float(sim.rho.max()) - float(nxt.rho.max())))
        total = nxt.load_p.sum()
        for k, (then, f) in zip((2, 3), past[::-1], strict=False):  # forecast made k steps ago
            held[k].append(abs(f.sum() - total) / total)
            trend[k].append(abs((f + (k - 1) * (f - then)).sum() - total) / total)
        past = (past + [(obs.load_p.astype(float), f_load)])[-2:]
        obs = nxt
    out = {"steps": len(load_rel), "forecast_horizon_steps": int(min(horizons)),
           "load_total_rel_err_t1": float(np.mean(load_rel)),
           "load_mw_err_t1": float(np.mean(load_mw)),
           "gen_mw_err_t1": float(np.mean(gen_mw)) if gen_mw else None,
           "simulate_max_rho_err_mean": float(np.mean(rho_err)),
           "simulate_max_rho_err_max": float(np.max(rho_err))}
    for k in held:
        out[f"load_total_rel_err_held_t{k}"] = float(np.mean(held[k]))
        out[f"load_total_rel_err_trend_t{k}"] = float(np.mean(trend[k]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--grids", nargs="+", default=["l2rpn_case14_sandbox", "l2rpn_icaps_2021"])
    args = p.parse_args(argv)
    if args.steps < 4:
        print("forecasts.py: error: --steps must be >= 4", file=sys.stderr)
        return 2
    warnings.filterwarnings("ignore")
    print(json.dumps({g: measure(g, args.steps) for g in args.grids}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
