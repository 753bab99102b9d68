"""How much of the next 20 minutes an observation can predict: the bundled grid's chronics.

    python eval/forecast_gap.py [--grid l2rpn_case14_sandbox] [--horizon 4]

The forecast search (``foresight_forecast``) holds the observation's one-step forecast over
its horizon; fed the chronic's real next row instead it saves more (docs/FORESIGHT.md). This
script asks whether a deployed forecaster could close that gap. For loads and production, at
each step t of every chronic and each horizon h, the summed absolute error (MW) against the
real row t+h of:

- ``held``: the one-step forecast F(t), held (what the search plays);
- ``fitted``: the least-squares best linear predictor from what an observation holds (F(t),
  F(t-1), the injections at t, their means over the last 3 and 12 steps), fitted per horizon
  on the other chronics and scored on each (leave one chronic out);
- ``oracle_drift``: F(t) plus the real series' smooth drift S(t+h) - S(t+1), S a centred
  moving average over 13 steps (an hour): the best any trend forecast could add;
- ``oracle_smooth``: S(t+h) itself, the real series without its step-to-step noise.

``--loading-starts N`` adds what those errors do to the lines: over 20 do-nothing steps from
N of ``stress_val``'s starts, the largest error of any line's loading (ρ) one step ahead,
predicted on a forecast env (:func:`~hierzoo.agents.forecast_foresight.forecast_env`) that
plays the observation's own injections again (what the forecast searches' first step ahead
plays), the t+1 forecast, the real next loads with the forecast production, the forecast
loads with the real next production, or the real next row
(:class:`~hierzoo.agents.privileged.FuturePort`).

Prints tables (``--json``: one JSON document). If ``fitted`` and ``oracle_drift`` stay near
``held`` at h = 1, what separates F from the real next row is noise no observation foretells.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

import hierzoo
from hierzoo.agents.forecast_foresight import forecast_env, held_forecast
from hierzoo.agents.privileged import FuturePort
from hierzoo.evaluation.episodes import start_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario
from hierzoo.grid.grids import UnknownGridError, make_grid_env

PARTS = {"loads": ("load_p", "load_p_forecasted"), "production": ("prod_p", "prod_p_forecasted")}
HISTORY = 12  # the longest mean of the past the fitted predictor reads
HALF_WINDOW = 6  # the oracle's moving average: 13 steps, an hour at 5 minutes


def chronic_dirs(grid: str) -> list[Path]:
    """The folders of ``grid``'s bundled chronics (each with its ``*.csv.bz2`` files)."""
    env = make_grid_env(grid, seed=0)
    root = Path(env.get_path_env()) / "chronics"
    env.close()
    dirs = sorted(p for p in root.iterdir() if (p / "load_p.csv.bz2").exists())
    if not dirs:
        raise SystemExit(f"forecast_gap.py: error: {root} holds no chronic with load_p.csv.bz2")
    return dirs


def smooth(a: np.ndarray, half: int = HALF_WINDOW) -> np.ndarray:
    """A centred moving average of each column (shorter windows at the ends)."""
    c = np.vstack([np.zeros((1, a.shape[1])), np.cumsum(a, axis=0)])
    i = np.arange(len(a))
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, len(a))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def features(real: np.ndarray, fc: np.ndarray, t: int) -> np.ndarray:
    """What an observation at t holds, per column: (columns, 5)."""
    return np.stack([fc[t], fc[t - 1], real[t], real[t - 3:t].mean(0),
                     real[t - HISTORY + 1:t + 1].mean(0)], axis=1)


def chronic_rows(folder: Path, part: str, horizon: int) -> dict[str, np.ndarray]:
    """Per step t: the features, the real rows t+1..t+h and the oracles, of one chronic."""
    real_name, fc_name = PARTS[part]
    real = pd.read_csv(folder / f"{real_name}.csv.bz2", sep=";").to_numpy(float)
    fc = pd.read_csv(folder / f"{fc_name}.csv.bz2", sep=";").to_numpy(float)  # row t: for t+1
    s = smooth(real)
    steps = range(HISTORY, len(real) - horizon)
    hs = np.arange(1, horizon + 1)
    return {"x": np.stack([features(real, fc, t) for t in steps]),
            "y": np.stack([real[t + hs] for t in steps]),
            "held": np.stack([fc[t] for t in steps]),
            "drift": np.stack([fc[t] + s[t + hs] - s[t + 1] for t in steps]),
            "smooth": np.stack([s[t + hs] for t in steps])}


def errors(dirs: list[Path], horizon: int) -> dict[str, dict[str, list[float]]]:
    """Mean summed absolute error (MW) per predictor, part and horizon 1..``horizon``, over
    the chronics in ``dirs`` (at least two: one is left out of each fit)."""
    if len(dirs) < 2:
        raise SystemExit(f"forecast_gap.py: error: {len(dirs)} chronic(s); leaving one out "
                         "needs two")
    out: dict[str, dict[str, list[float]]] = {}
    for part in PARTS:
        rows = [chronic_rows(d, part, horizon) for d in dirs]
        res = {k: np.zeros(horizon) for k in ("held", "fitted", "oracle_drift", "oracle_smooth")}
        n = 0
        for i, test in enumerate(rows):
            train = [r for j, r in enumerate(rows) if j != i]
            x = np.concatenate([r["x"].reshape(-1, 5) for r in train])
            for h in range(horizon):
                y = np.concatenate([r["y"][:, h].reshape(-1) for r in train])
                w, *_ = np.linalg.lstsq(x, y, rcond=None)
                fit = test["x"] @ w
                truth = test["y"][:, h]
                res["held"][h] += np.abs(test["held"] - truth).sum()
                res["fitted"][h] += np.abs(fit - truth).sum()
                res["oracle_drift"][h] += np.abs(test["drift"][:, h] - truth).sum()
                res["oracle_smooth"][h] += np.abs(test["smooth"][:, h] - truth).sum()
            n += len(test["y"])
        out[part] = {k: [round(float(v) / n, 3) for v in vals] for k, vals in res.items()}
    return out


#: What the one-step forecast env plays: loads, then production, each the observation's own
#: injections ("now": what the forecast searches' first step ahead plays), the t+1
#: forecast, or the chronic's real next row.
MIXES = {"now": ("now", "now"), "forecast": ("forecast", "forecast"),
         "real loads": ("real", "forecast"), "real production": ("forecast", "real"),
         "real row": ("real", "real")}


def loading_errors(starts: int, steps: int = 20) -> dict[str, dict[str, float]]:
    """Per mix of :data:`MIXES`: the mean and 90th percentile, over do-nothing steps from
    ``stress_val``'s episodes 0, 5, 10, … (the first ``starts`` of them, 20 at most), of the
    largest |ρ error| of a line one step ahead."""
    scenario = get_scenario("stress_val")
    found: dict[str, list[float]] = {k: [] for k in MIXES}
    for index in range(0, len(scenario.episodes), 5)[:starts]:
        env = hierzoo.raw_env(**scenario.env_kwargs() | {"max_steps": steps + 1}, mode="flat",
                              shield="none")
        start_episode(env, scenario, scenario.episodes[index], episode_seed(0, index), steps + 1)
        grid, port = env.grid_env, FuturePort(env)
        for _ in range(steps):
            obs = grid.current_obs
            sources = {"now": held_forecast(obs, "now"), "real": port.injections(1),
                       "forecast": held_forecast(obs, "forecast")}
            predicted = {}
            for name, (loads, production) in MIXES.items():
                rows = (*sources[loads][:2], *sources[production][2:])
                future = forecast_env(obs, 1, rows)
                predicted[name] = future.step(future.action_space({}))[0].rho.copy()
                future.close()
            after, _, done, _ = grid.step(grid.action_space({}))
            if done:
                break
            for name, rho in predicted.items():
                found[name].append(float(np.abs(rho - after.rho).max()))
        env.close()
    return {k: {"mean": round(float(np.mean(v)), 4), "p90": round(float(np.percentile(v, 90)), 4),
                "steps": len(v)} for k, v in found.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grid", default="l2rpn_case14_sandbox")
    p.add_argument("--horizon", type=int, default=4, help="steps ahead (the search's: 4)")
    p.add_argument("--json", action="store_true", help="one JSON document instead of a table")
    p.add_argument("--loading-starts", type=int, default=0, metavar="N",
                   help="also the one-step loading errors from N stress_val starts (20: ~1 min)")
    args = p.parse_args(argv)
    if args.horizon < 1:
        print("forecast_gap.py: error: --horizon must be >= 1", file=sys.stderr)
        return 2
    warnings.filterwarnings("ignore")
    try:
        result = errors(chronic_dirs(args.grid), args.horizon)
    except UnknownGridError as exc:
        print(f"forecast_gap.py: error: {exc}", file=sys.stderr)
        return 2
    loading = loading_errors(args.loading_starts) if args.loading_starts > 0 else None
    if args.json:
        print(json.dumps({"grid": args.grid, "mw_summed_abs_error_by_horizon": result}
                         | ({"stress_val_one_step_max_rho_error": loading} if loading else {})))
        return 0
    print(f"{args.grid}: summed absolute error (MW) against the real row, h steps ahead")
    print(f"{'':12}{'predictor':15}" + "".join(f"h={h:<6}" for h in range(1, args.horizon + 1)))
    for part, by_predictor in result.items():
        for name, values in by_predictor.items():
            print(f"{part:12}{name:15}" + "".join(f"{v:<8.2f}" for v in values))
    if loading:
        print(f"\nstress_val, {args.loading_starts} starts: a line's largest |rho error| one "
              "step ahead, by what the forecast env plays")
        for name, e in loading.items():
            print(f"{name:18}mean {e['mean']:.4f}  p90 {e['p90']:.4f}  ({e['steps']} steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
