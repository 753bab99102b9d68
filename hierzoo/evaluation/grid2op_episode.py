"""The same episodes in grid2op's own format: ``EpisodeData`` in the Runner's layout.

``DIR/<agent>/`` holds the spaces (``dict_action_space.json``, ...) and one folder per
episode (``actions.npz``, ``observations.npz``, ``episode_meta.json``, ...), exactly as
``grid2op.Runner.run(path_save=DIR/<agent>)`` writes them, so that
``grid2op.Episode.EpisodeData.from_disk(DIR/<agent>, name)`` and grid2op's replay tools
read them. :class:`EpisodeWriter` fills one ``EpisodeData`` the way grid2op's Runner does
(``grid2op/Runner/aux_fun.py``), from the steps hierzoo played.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from grid2op.dtypes import dt_bool, dt_float
from grid2op.Episode import EpisodeData

from hierzoo import _grid2op


class EpisodeWriter:
    """One episode's ``EpisodeData``, stored step by step and written by :meth:`finish`."""

    def __init__(self, env: Any, obs: Any, agent_dir: Path, name: str):
        helper, attack_space = _grid2op.episode_spaces(env)
        Path(agent_dir).mkdir(parents=True, exist_ok=True)
        steps = int(env.chronics_handler.max_timestep())
        steps = steps if steps > 0 else int(env.max_episode_duration())
        n_line = type(env).n_line
        observations = np.full((steps + 1, env.observation_space.n), np.nan, dtype=dt_float)
        observations[0, :] = obs.to_vect()
        self.episode = EpisodeData(
            actions=np.full((steps, env.action_space.n), np.nan, dtype=dt_float),
            env_actions=np.full((steps, helper.n), np.nan, dtype=dt_float),
            observations=observations,
            rewards=np.full(steps, np.nan, dtype=dt_float),
            disc_lines=np.full((steps, n_line), np.nan, dtype=dt_bool),
            times=np.full(steps, np.nan, dtype=dt_float),
            observation_space=env.observation_space, action_space=env.action_space,
            helper_action_env=helper, path_save=str(agent_dir),
            disc_lines_templ=np.full((1, n_line), False, dtype=dt_bool),
            attack_templ=np.full((1, attack_space.size()), 0.0, dtype=dt_float),
            attack=np.full((steps, attack_space.n), 0.0, dtype=dt_float),
            attack_space=attack_space, name=name, logger=logging.getLogger(__name__), force_detail=False, other_rewards=[],
            legal=np.full(steps, True, dtype=dt_bool),
            ambiguous=np.full(steps, False, dtype=dt_bool), has_legal_ambiguous=True,
        )
        self.episode.observations.objects[0] = self.episode.observations.helper.from_vect(
            observations[0, :])
        self.episode.set_parameters(env)
        self.env, self.steps, self.reward = env, 0, 0.0
        self.t0 = self.t_step = time.perf_counter()

    def step(self, action: Any, obs: Any, reward: float, info: dict[str, Any]) -> None:
        """Store one grid step (the executed action, the observation it led to)."""
        self.steps += 1
        self.reward += float(reward)
        now = time.perf_counter()
        env_modification, attack = _grid2op.episode_step_parts(self.env)
        self.episode.incr_store(True, self.steps, now - self.t_step, float(reward),
                                env_modification, action, obs, attack, info)
        self.t_step = now

    def finish(self, env: Any, record: dict[str, Any]) -> None:
        """Game over marker, meta data and times, then the files."""
        self.episode.set_game_over(self.steps)
        self.episode.set_meta(env, self.steps, self.reward, record["seed"], record["seed"])
        self.episode.set_episode_times(env, 0.0, self.t0, time.perf_counter())
        self.episode.to_disk()
