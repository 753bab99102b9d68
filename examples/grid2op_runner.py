"""A hierzoo controller in grid2op's own Runner, behind a shield, with the Runner's summary.

    python examples/grid2op_runner.py [--controller expert] [--shield safer] [--steps 50]

L2RPN tooling drives grid2op agents; :class:`hierzoo.HierzooAgent` is one, deciding through
the same cycle as hierzoo's env (planner, grounding, shield), so the Runner executes what
hierzoo's own loop would.
"""

from __future__ import annotations

import argparse

from grid2op.Runner import Runner

import hierzoo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="expert", help="any hierzoo planner")
    parser.add_argument("--shield", default="safer")
    parser.add_argument("--steps", type=int, default=50, help="steps of the one episode")
    args = parser.parse_args()

    env = hierzoo.make_grid_env("l2rpn_case14_sandbox", seed=0)
    agent = hierzoo.HierzooAgent(env, args.controller, shield=args.shield)
    runner = Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent)
    for _path, chronic, reward, played, total in runner.run(nb_episode=1, max_iter=args.steps,
                                                            env_seeds=[0], agent_seeds=[0]):
        print(f"chronic {chronic}: {played}/{total} steps, reward {reward:.1f}, "
              f"{agent.simulations} power flows by the controller and its shield")
    env.close()


if __name__ == "__main__":
    main()
