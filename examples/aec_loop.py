"""One shielded AEC episode on case14, printed step by step.

    python examples/aec_loop.py [--grid l2rpn_case14_sandbox] [--shield simulate] [--steps 30]

The planner is random over its action mask; the shield agent follows its own mask, which
holds exactly the configured shield's verdict (accept, veto or replace).
"""

from __future__ import annotations

import argparse

import numpy as np

import hierzoo
from hierzoo.actions.intents import INTENTS
from hierzoo.planners.scripted import RandomPlanner


def rho(value: float) -> str:
    """A max ρ for the log; hierzoo's NOT_PREDICTED (-1: nothing was simulated) as a dash."""
    return f"{value:6.3f}" if value >= 0 else "     -"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", default="l2rpn_case14_sandbox")
    parser.add_argument("--shield", default="simulate")
    parser.add_argument("--mode", default="hierarchical", choices=["hierarchical", "flat"])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = hierzoo.env(grid=args.grid, shield=args.shield, mode=args.mode, max_steps=args.steps)
    env.reset(seed=args.seed)
    planner = RandomPlanner(seed=args.seed)
    total, intent = 0.0, ""
    for agent in env.agent_iter():
        obs, reward, term, trunc, info = env.last()
        if term or trunc:
            env.step(None)
            continue
        if agent == "shield_0":
            action = int(np.flatnonzero(obs["action_mask"])[0])  # the shield's verdict
            env.step(action)
            total += env.rewards["shield_0"]
            i = env.infos["shield_0"]
            verdict = ("accept", "veto", "replace")[action]
            print(f"step {int(i['step']):3d}  proposed {intent:16s} {verdict:7s}  "
                  f"predicted max rho {rho(i['proposal_rho'])} -> executed {rho(i['executed_rho'])}"
                  f"  now {i['max_rho']:.3f}  sims {int(i['simulations']):2d}")
        else:
            action = planner.act(obs, env.unwrapped.planner_context(agent))
            intent = INTENTS[action] if args.mode == "hierarchical" else f"action {action}"
            env.step(action)
    raw = env.unwrapped
    print(f"episode over after {raw.steps} steps: {raw.failure_mode}, reward {total:.1f}")


if __name__ == "__main__":
    main()
