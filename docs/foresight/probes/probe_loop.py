"""The episode loop the probe scripts here share: play a planner class on stress_val (or
another scenario) episodes, 200 steps each, seed 0, and write one JSON of outcomes."""
import json
import time

import hierzoo
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario


def play(planner_class, episodes: str, out_path: str, scenario_name: str = "stress_val",
         counters: tuple[str, ...] = ()) -> None:
    """``episodes``: comma-separated indices; ``counters``: planner attributes recorded too."""
    scenario = get_scenario(scenario_name)
    env = hierzoo.raw_env(**scenario.env_kwargs() | {"max_steps": 200},
                          mode=planner_class.mode, shield="none")
    out = {}
    for i in (int(x) for x in episodes.split(",")):
        planner, t0 = planner_class(), time.perf_counter()
        r = run_episode(env, planner, scenario, scenario.episodes[i], episode_seed(0, i),
                        planner.name, 200)
        out[i] = {"survived": bool(r["survived"]), "steps": r["steps"],
                  "simulations": r["simulations"], "wall_s": time.perf_counter() - t0}
        out[i] |= {name: getattr(planner, name) for name in counters}
        print(i, out[i], flush=True)
        with open(out_path, "w") as f:
            json.dump(out, f)
    env.close()
