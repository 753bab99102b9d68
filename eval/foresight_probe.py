"""Play the foresight teacher on a few episodes of a scenario and print what its search cost.

    python eval/foresight_probe.py --scenario stress_wide --episodes 18,20 --max-steps 40
    python eval/foresight_probe.py --scenario stress_wide --episodes 14 --option optimised=True
    python eval/foresight_probe.py --teacher foresight_intents --episodes 22,25 --max-steps 40
    python eval/foresight_probe.py --teacher foresight_forecast --episodes 22,25 --max-steps 40
    python eval/foresight_probe.py --episodes 7,45 --option replan=True --moves

One line per episode: steps, failure mode, power flows, wall time, and the teacher's own
counters (searches, rollouts, env copies, divergences between plan and real state), which
the evaluation's records do not hold. ``--option NAME=VALUE`` sets a
:class:`hierzoo.agents.foresight.ForesightPlanner` option (a number, true/false in any case, or a word;
``tolerance=0.05`` for ``foresight_forecast``). ``--moves`` prints, per search, its step,
the max ρ there, whether the sequence found survives and its first move.
"""

from __future__ import annotations

import argparse
import inspect
import warnings
from typing import TYPE_CHECKING

import numpy as np

import hierzoo
from hierzoo.agents.forecast_foresight import ExactForecastForesight, ForecastForesight
from hierzoo.agents.foresight import ForesightPlanner
from hierzoo.agents.foresight_labels import IntentForesight
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario

if TYPE_CHECKING:
    from grid2op.Action import BaseAction

TEACHERS = {"foresight": ForesightPlanner, "foresight_intents": IntentForesight,
            "foresight_forecast": ForecastForesight,
            "foresight_exact_forecast": ExactForecastForesight}
OPTIONS = {name for cls in TEACHERS.values()
           for name in inspect.signature(cls.__init__).parameters} - {"self"}


def option(text: str) -> tuple[str, int | float | bool]:
    name, _, value = text.partition("=")
    if name not in OPTIONS or not value:
        raise argparse.ArgumentTypeError(f"{text!r}: use NAME=VALUE with NAME among "
                                         f"{', '.join(sorted(OPTIONS))}")
    if value.lower() in ("true", "false"):  # optimised=true is a bool, not a truthy word
        return name, value.lower() == "true"
    for kind in (int, float):
        try:
            return name, kind(value)
        except ValueError:
            pass
    return name, value  # a word (first_step=forecast); the planner checks it


def describe(action: BaseAction) -> str:
    """A move in a few words: the substations it splits, the MW it redispatches, the lines it
    switches."""
    parts, changes = [], action.as_dict()
    for key in ("set_bus_vect", "change_bus_vect"):
        if key in changes:
            parts.append("split " + ",".join(f"sub {s}" for s in changes[key]["modif_subs_id"]))
    shifts = np.asarray(action.redispatch)
    if shifts.any():
        parts.append(" ".join(f"gen {g} {shifts[g]:+.0f} MW" for g in np.flatnonzero(shifts)))
    for key, verb in (("set_line_status", "line"), ("change_line_status", "line")):
        if key in changes:
            lines = [*changes[key].get("disconnected_id", []), *changes[key].get("connected_id", [])]
            parts.append(f"{verb} {','.join(str(int(x)) for x in lines)} switched")
    return " + ".join(parts) or "do nothing"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--teacher", choices=sorted(TEACHERS), default="foresight")
    p.add_argument("--scenario", default="stress_wide")
    p.add_argument("--episodes", required=True, help="comma-separated episode indices")
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--option", type=option, action="append", default=[])
    p.add_argument("--moves", action="store_true", help="print each search's step and move")
    args = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    scenario = get_scenario(args.scenario)
    try:
        episodes = [int(x) for x in args.episodes.split(",")]
    except ValueError:
        p.error(f"--episodes {args.episodes!r}: give indices like 3,18")
    if any(not 0 <= i < len(scenario.episodes) for i in episodes):
        p.error(f"--episodes must lie in [0, {len(scenario.episodes)})")
    cls = TEACHERS[args.teacher]
    try:
        cls(**dict(args.option))
    except (TypeError, ValueError) as exc:
        p.error(f"--option: {exc}")
    env = hierzoo.raw_env(**scenario.env_kwargs() | {"max_steps": args.max_steps},
                          mode=cls.mode, shield="none")
    for i in episodes:
        teacher = cls(**dict(args.option))
        r = run_episode(env, teacher, scenario, scenario.episodes[i],
                        episode_seed(args.seed, i), args.teacher, args.max_steps)
        print(f"{i} {r['case_id']}: {r['steps']} steps, {r['failure_mode']}, "
              f"{r['simulations']} flows, {r['wall_s']:.1f} s; searches {teacher.searches}, "
              f"rollouts {teacher.rollouts}, copies {teacher.copies}, "
              f"divergences {teacher.divergences}"
              + (f", labelled {teacher.labelled}" if hasattr(teacher, "labelled") else ""),
              flush=True)
        if args.moves:
            for step, rho, survives, move in teacher.moves:
                print(f"  step {step}, max rho {rho:.3f}: {describe(move)}"
                      + ("" if survives else " (no surviving sequence)"), flush=True)
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
