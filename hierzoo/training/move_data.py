"""The concrete-move student's labels: the replanning foresight teacher on training-pool outages.

:func:`label_episode` plays :class:`hierzoo.agents.foresight_moves.MoveLabeller` on one of
:func:`hierzoo.training.rank_data.pool_episodes` (outages of the training pool at starts
moved off the evaluation ones, where training may start) and returns its record and labels.
It lives here so that worker processes can import it.
"""

from __future__ import annotations

from typing import Any

from hierzoo.training.rank_data import pool_episodes

_ENVS: dict[str, Any] = {}


def label_episode(task: tuple[tuple[int, ...], int, int, dict[str, Any]]) -> dict[str, Any]:
    """Play the labeller (options ``options``) on episode ``index`` of
    ``pool_episodes(shifts)`` with seed ``seed``: its record and its labels' arrays."""
    import hierzoo
    from hierzoo.agents.foresight_moves import MoveLabeller
    from hierzoo.evaluation.episodes import run_episode

    shifts, index, seed, options = task
    scenario = pool_episodes(shifts)
    if "env" not in _ENVS:
        _ENVS["env"] = hierzoo.raw_env(**scenario.env_kwargs(), mode="flat", shield="none")
    teacher = MoveLabeller(**options)
    record = run_episode(_ENVS["env"], teacher, scenario, scenario.episodes[index], seed,
                         teacher.name, scenario.max_steps)
    return {"record": record, "labels": teacher.arrays()}
