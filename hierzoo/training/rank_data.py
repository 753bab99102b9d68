"""The ranker's labels: the expert's own danger-step simulations on training-pool outages.

:func:`pool_episodes` lists the training pool's locked outages (``--shifts`` steps off their
starts, where training may start); :func:`collect_episode` plays the expert on one of them
and returns, for every step in danger, the rows of the candidates it simulated
(:func:`hierzoo.agents.candidate_rows.candidate_rows`) and their predicted max ρ (inf for
a prediction that fails: unsafe). It lives here so that worker processes can import it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hierzoo.agents.candidate_rows import candidate_rows, substation_hops
from hierzoo.agents.expert import ExpertPlanner
from hierzoo.agents.planners import PlannerContext
from hierzoo.evaluation.scenarios import EPISODE_STEPS, EpisodeSpec, Scenario
from hierzoo.evaluation.training_episodes import CASE14, training_pool
from hierzoo.predict.simulation import Prediction
from hierzoo.training.collector import start_allowed

_ENVS: dict[str, Any] = {}


def pool_episodes(shifts: tuple[int, ...]) -> Scenario:
    """The case14 training pool's outages, each at its start moved by each of ``shifts``
    (those training may start at)."""
    pool, _ = training_pool(CASE14)
    picks = [(c, c["start"] + s) for s in shifts for c in pool
             if start_allowed(CASE14, c["chronic_index"], c["start"] + s)]
    episodes = tuple(EpisodeSpec(i, c["chronic"], c["chronic_index"], start, c["line"],
                                 f"{c['chronic']}@{start}/L{c['line']}")
                     for i, (c, start) in enumerate(picks))
    return Scenario("rank_pool", CASE14, f"{len(episodes)} training-pool outages", episodes,
                    EPISODE_STEPS, locked_outages=True)


def collect_episode(task: tuple[tuple[int, ...], int, int, str]) -> dict[str, Any]:
    """Play the expert on episode ``index`` of ``pool_episodes(shifts)`` (seed ``seed``):
    its record and, per danger step, the candidates' rows and predicted max ρ. With a
    ``ranker`` file, the expert plays the best of that ranker's first 3 (its own states,
    as DAgger labels them), and every candidate is still simulated for the label."""
    import hierzoo
    from hierzoo.agents.candidate_rows import load_ranker
    from hierzoo.evaluation.episodes import run_episode

    shifts, index, seed, ranker = task
    scenario = pool_episodes(shifts)
    if "env" not in _ENVS:
        _ENVS["env"] = hierzoo.raw_env(**scenario.env_kwargs(), mode="flat", shield="none")
    env, states = _ENVS["env"], []
    planner = ExpertPlanner(ranker=load_ranker(ranker), rank_top=3) if ranker else ExpertPlanner()
    planner.observe_all = True

    def observe(context: PlannerContext, noop: Prediction, preds: list[tuple[int, Prediction]]) -> None:
        obs = context.observation
        rows = candidate_rows(obs, context.layout, context.topologies, [i for i, _ in preds],
                              substation_hops(obs))
        rho = np.array([p.max_rho if p.ok else np.inf for _, p in preds])
        states.append((rows.astype(np.float32), rho, noop.max_rho if noop.ok else np.inf))

    planner.observer = observe
    record = run_episode(env, planner, scenario, scenario.episodes[index], seed, "expert",
                         scenario.max_steps)
    return {"record": record, "states": states}
