"""Your own grid2op agent in hierzoo's scenarios, beside hierzoo's controllers, paired.

    python examples/your_grid2op_agent.py [--episodes 3]

``agent:MODULE:CLASS`` names any grid2op ``BaseAgent`` (built as ``CLASS(action_space)``);
the same name works with ``eval/evaluate.py --controller``. Here a 20-line rule, "take the
most loaded line out of service when it is above 100%", plays hierzoo's ``stress`` episodes
(the same starts, locked outages and seeds as every controller) beside ``donothing``.
"""

from __future__ import annotations

import argparse

from grid2op.Agent import BaseAgent

from hierzoo.controllers import resolve_controller
from hierzoo.evaluation.episodes import run_task
from hierzoo.evaluation.scenarios import episode_seed


class CutTheHottestLine(BaseAgent):
    """Disconnects the most loaded line when it is overloaded (a poor rule, on purpose)."""

    def act(self, observation, reward, done=False):
        hottest = int(observation.rho.argmax())
        if observation.rho[hottest] > 1.0 and observation.time_before_cooldown_line[hottest] == 0:
            return self.action_space({"set_line_status": [(hottest, -1)]})
        return self.action_space({})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()

    # this file is the module __main__; as a module it is importable by its own name
    mine = resolve_controller("agent:your_grid2op_agent:CutTheHottestLine+safer")
    plain = resolve_controller("donothing")
    for i in range(args.episodes):
        a, b = (run_task((spec, "stress", i, episode_seed(0, i), 200)) for spec in (mine, plain))
        print(f"episode {i} ({a['case_id']}): your agent + safer {a['steps']} steps "
              f"({a['failure_mode']}), donothing {b['steps']} ({b['failure_mode']})")


if __name__ == "__main__":
    main()
