"""Imitation's episodes (``train/imitate.py``): one episode played in a pool worker, every
state labelled by the teacher.

The episode runs on the shared collector (:class:`hierzoo.training.collector.EpisodeRunner`:
the same sampler, reset and reward shaping as PPO's rollouts); the student, when there is
one, plays instead of the teacher except with probability ``beta`` (DAgger). The task and
its initializer live here, not in the script, so that a spawned
:class:`hierzoo.workers.WorkerPool` worker can import them.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from hierzoo.agents.policy import RowPolicy, act_mask
from hierzoo.agents.privileged import bind_privileged
from hierzoo.agents.teacher import teacher_target
from hierzoo.evaluation.training_episodes import CASE14, training_pool
from hierzoo.training.collector import EpisodeRunner

#: A task: (the script's Args as a dict, round, episode index, student weights or None, beta).
Task = tuple[dict[str, Any], int, int, dict | None, float]
_WORKER: dict[Any, Any] = {}


def quiet_worker() -> None:
    """The pool's initializer: one torch thread (the grid needs the core), no warnings."""
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")


def _runner(args: dict[str, Any], shield: str) -> tuple[EpisodeRunner, Any]:
    """This worker's env behind ``shield`` and its teacher (a new one with each env). Kept
    for the process's next episodes, keyed by everything it is built from (a process that
    runs several trainings, as the tests do, gets each one's own)."""
    from hierzoo.agents.controllers import SCRIPTED

    key = (shield, *(args[k] for k in ("max_steps", "budget", "action_cost", "teacher")))
    if key not in _WORKER:
        quiet_worker()
        pool, held = training_pool(CASE14)
        _WORKER[key] = EpisodeRunner(
            {"grid": CASE14, "mode": "hierarchical", "shield": shield,
             "max_steps": args["max_steps"], "budget": args["budget"], "locked_outages": True},
            {"seed": args["seed"], "index": 0, "grid": CASE14, "max_steps": args["max_steps"],
             "outage_frac": args["outage_frac"], "pool": pool, "held_out": held},
            action_cost=args["action_cost"])
        _WORKER["teacher"] = SCRIPTED[args["teacher"]]()
    return _WORKER[key], _WORKER["teacher"]


def hard_cases(pool: list[dict[str, Any]], min_initial_rho: float) -> list[dict[str, Any]]:
    """The pool's cases whose initial max rho is at least ``min_initial_rho``."""
    if min_initial_rho <= 0:
        return pool
    hard = [c for c in pool if c["initial_max_rho"] >= min_initial_rho]
    if not hard:
        raise ValueError(f"no training case starts at max rho >= {min_initial_rho}")
    return hard


def play_episode(task: Task) -> dict[str, Any]:
    """One episode of round ``rnd``: states, teacher labels, executed intents, rewards (shaped
    by the collector, scaled here by ``reward_scale / reward_max``)."""
    args, rnd, index, weights, beta = task
    runner, teacher = _runner(args, "none" if weights is None else args["shield"])
    env = runner.env.unwrapped
    act_above = args["act_above"] if args["act_above"] >= 0 else None
    pool, held = training_pool(CASE14)
    runner.sampler = runner.new_sampler({
        "seed": args["seed"], "index": 10_000 * (rnd + 1) + index, "grid": CASE14,
        "max_steps": args["max_steps"], "outage_frac": args["outage_frac"],
        "pool": hard_cases(pool, args["min_initial_rho"]), "held_out": held})
    rng = np.random.default_rng([args["seed"], rnd, index, 7])
    student = None
    if weights is not None:
        student = RowPolicy(hidden=args["hidden"])
        student.load_state_dict(weights)
        student.eval()
    runner.new_episode()
    teacher.reset()
    bind_privileged(teacher, env)  # the real future, for a teacher that declares it only
    rows, masks, labels, targets, acted, rewards, danger = [], [], [], [], [], [], []
    sims0 = teacher.simulations
    while True:
        ob = env.observe("planner_0")
        full = ob["action_mask"].astype(bool)
        masks.append(act_mask(ob, act_above).numpy())
        label, target, own = teacher_target(teacher, env, full, args["label_temperature"],
                                            masks[-1])
        rows.append(ob["observation"])
        labels.append(label)
        targets.append(target)
        danger.append(float(env.grid_observation.rho.max()) > args["danger_rho"])
        action = own if weights is None else label
        if student is not None and rng.random() >= beta:
            with torch.no_grad():
                logits, _ = student(torch.as_tensor(ob["observation"])[None],
                                    torch.as_tensor(masks[-1])[None])
            action = int(logits.argmax())
        acted.append(action)
        reward, terminated, truncated = runner.cycle(action)
        rewards.append(reward * args["reward_scale"] / runner.reward_max)
        if terminated or truncated:
            break
    return {"rows": np.stack(rows).astype(np.float32), "masks": np.stack(masks),
            "labels": np.array(labels), "targets": np.stack(targets), "acted": np.array(acted),
            "rewards": np.array(rewards, np.float32), "danger": np.array(danger),
            "game_over": terminated, "length": len(rows),
            "options": runner.spec["options"], "teacher_simulations": teacher.simulations - sims0}
