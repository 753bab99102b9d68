"""The planners' parallel face, as multi-agent trainers (TorchRL, BenchMARL, RLlib) use it.

    python examples/parallel_loop.py [--planners 2] [--steps 20]

``hierzoo.parallel_env`` takes ``hierzoo.env``'s options; its agents are the planners only,
acting at once, and the shield runs inside ``step`` (its verdict and flows in the infos).
Here each planner samples from its action mask, with zone rewards.
"""

from __future__ import annotations

import argparse

import numpy as np

import hierzoo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--planners", type=int, default=2)
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()

    env = hierzoo.parallel_env(grid="l2rpn_case14_sandbox", planners=args.planners,
                               shield="safer", planner_rewards="zone", max_steps=args.steps)
    rng = np.random.default_rng(0)
    observations, _ = env.reset(seed=0)
    vetoes, returns = 0, dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"])))
                   for a, o in observations.items()}
        observations, rewards, _, _, infos = env.step(actions)
        vetoes += int(infos["planner_0"]["vetoed"])
        for a, r in rewards.items():
            returns[a] += r
    print(f"{env.aec.steps} steps, {vetoes} vetoed; zone returns "
          + ", ".join(f"{a} {r:.1f}" for a, r in returns.items()))
    env.close()


if __name__ == "__main__":
    main()
