"""Several planners on the 118-substation grid: one per area of its rules, judged together.

    python examples/zonal_idf.py [--controller hier+safer@areas] [--steps 10]

``l2rpn_idf_2023`` is played under grid2op's ``RulesByArea`` (three areas, each allowed a
substation and a line change a step). ``@areas`` runs a planner per area; by default a quiet
area proposes nothing and the merge is predicted as a whole (docs/ZONES.md).
"""

from __future__ import annotations

import argparse

import hierzoo
from hierzoo.controllers import resolve_controller
from hierzoo.cycle import play_cycle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="hier+safer@areas")
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()

    spec = resolve_controller(args.controller)
    env = hierzoo.env(grid="l2rpn_idf_2023", max_steps=args.steps, **spec.env_kwargs())
    planner = spec.make_planner()
    env.reset(seed=0)
    planner.reset(0)
    raw = env.unwrapped
    print(f"{len(raw.planners)} planners; substations per zone: "
          f"{[int((raw.zones == i).sum()) for i in range(len(raw.planners))]}")
    while not (env.terminations["shield_0"] or env.truncations["shield_0"]):
        quiet = [a for a in raw.planners if raw.cycle.idle(a, raw.grid_observation)]
        info = play_cycle(env, planner)
        print(f"step {int(info['step']):3d}  max rho {info['max_rho']:.3f}  quiet zones "
              f"{len(quiet)}  flows {int(info['simulations'])}  merge skipped "
              f"{int(info['merge_skipped'])}")
    env.close()


if __name__ == "__main__":
    main()
