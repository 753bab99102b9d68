"""Imitation's episodes (``train/imitate.py``): one episode played in a pool worker, every
state labelled by the teacher.

The episode runs on the shared collector (:class:`hierzoo.training.collector.EpisodeRunner`:
the same sampler, reset and reward shaping as PPO's rollouts); the student, when there is
one, plays instead of the teacher except with probability ``beta`` (DAgger). The task and
its initializer live here, not in the script, so that a
:class:`hierzoo.workers.WorkerPool` worker can import them.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from hierzoo.atomic import atomic_write
from hierzoo.evaluation.training_episodes import CASE14, training_pool
from hierzoo.npz import NpzError, read_npz
from hierzoo.planners.policy import RowPolicy, act_mask
from hierzoo.planners.teacher import teacher_target
from hierzoo.training.collector import EpisodeRunner
from hierzoo.workers import WorkerPool


class Task(NamedTuple):
    """One imitation episode to play in a worker."""

    args: dict[str, Any]
    """the script's Args as a dict"""
    round: int
    index: int
    weights: dict | None
    """the student's weights (None: the teacher plays, round 0)"""
    beta: float
    """probability that the teacher's intent is executed"""

    def describe(self) -> str:
        return f"round {self.round} episode {self.index}"

_WORKER: dict[Any, Any] = {}


def quiet_worker() -> None:
    """The pool's initializer: one torch thread (the grid needs the core), no warnings."""
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")


def _runner(args: dict[str, Any], shield: str) -> tuple[EpisodeRunner, Any]:
    """This worker's env behind ``shield`` and its teacher (a new one with each env). Kept
    for the process's next episodes, keyed by everything it is built from (a process that
    runs several trainings, as the tests do, gets each one's own)."""
    from hierzoo.controllers import resolve_controller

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
        _WORKER["teacher"] = resolve_controller(args["teacher"]).make_planner()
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


# ----- episodes kept as they finish (a killed round resumes after its last finished episode) ----
def episode_file(out: Path, rnd: int, index: int) -> Path:
    return out / f"round{rnd}" / f"episode{index}.npz"


def save_episode(path: Path, episode: dict[str, Any]) -> None:
    """One played episode as plain arrays (its options as JSON text), written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in episode.items() if k != "options"}
    arrays["options"] = np.asarray(json.dumps(episode["options"], sort_keys=True))
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays), binary=True)


class EpisodeFileError(ValueError):
    """A saved episode that cannot be read back (the message says which and what to do)."""


def load_episode(path: Path) -> dict[str, Any]:
    """An episode written by :func:`save_episode` (data only: no pickled object is read)."""
    try:
        episode: dict[str, Any] = read_npz(path, "a saved imitation episode",
                                           ("game_over", "length", "teacher_simulations", "options"))
    except (OSError, NpzError) as exc:
        raise EpisodeFileError(f"{path} is no saved imitation episode ({exc}); delete it to play the "
                               "episode again") from None
    for k in ("game_over", "length", "teacher_simulations"):
        episode[k] = episode[k].item()
    episode["options"] = json.loads(str(episode["options"]))
    return episode


# ----- a round's episodes and their arrays ------------------------------------------------------
def discounted(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """Monte-Carlo returns to the episode's end (a truncation is treated as an end)."""
    out, acc = np.zeros_like(rewards), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        out[t] = acc
    return out


def round_size(args: Any, rnd: int) -> int:
    """Episodes in round ``rnd``: the teacher's (round 0) or a DAgger round's."""
    return args.teacher_episodes if rnd == 0 else args.dagger_episodes


def play_round(args: Any, rnd: int, net: RowPolicy | None, pool: WorkerPool | None,
               out: Path) -> list[dict[str, Any]]:
    """Round ``rnd``'s episodes, in episode order (played in this process without a pool).
    Each is saved as it finishes; those a killed run saved are read back, not played."""
    n = round_size(args, rnd)
    weights = None if net is None else {k: v.detach().clone() for k, v in net.state_dict().items()}
    beta = 1.0 if rnd == 0 else args.beta ** rnd
    done = {i: load_episode(episode_file(out, rnd, i)) for i in range(n)
            if episode_file(out, rnd, i).is_file()}
    tasks = [Task(asdict(args), rnd, i, weights, beta) for i in range(n) if i not in done]
    if pool is None:
        finished = ((t, play_episode(t)) for t in tasks)
    else:
        finished = ((tasks[j], e) for j, e in pool.imap(tasks, label=Task.describe))
    for task, episode in finished:
        save_episode(episode_file(out, rnd, task.index), episode)
        done[task.index] = episode
    return [done[i] for i in range(n)]


def saved_round(args: Any, rnd: int, out: Path) -> list[dict[str, Any]]:
    """Every episode of a finished round ``rnd``, read back (a resumed run's data)."""
    n = round_size(args, rnd)
    missing = [i for i in range(n) if not episode_file(out, rnd, i).is_file()]
    if missing:
        raise EpisodeFileError(f"{episode_file(out, rnd, missing[0])} is missing: this run's "
                               "finished rounds cannot be read back; start it again with --out")
    return [load_episode(episode_file(out, rnd, i)) for i in range(n)]


def to_arrays(episodes: list[dict[str, Any]], gamma: float) -> dict[str, np.ndarray]:
    return {
        "rows": np.concatenate([e["rows"] for e in episodes]),
        "masks": np.concatenate([e["masks"] for e in episodes]),
        "labels": np.concatenate([e["labels"] for e in episodes]),
        "targets": np.concatenate([e["targets"] for e in episodes]),
        "danger": np.concatenate([e["danger"] for e in episodes]),
        "returns": np.concatenate([discounted(e["rewards"], gamma) for e in episodes]),
    }
