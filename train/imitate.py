"""Imitation of a search teacher in the intent space, then DAgger rounds (CleanRL style).

    python train/imitate.py --out runs/imitate --seed 1          # teacher episodes + 3 DAgger rounds
    python train/imitate.py --resume runs/imitate                 # continue after the last round saved
    python eval/evaluate.py --controller hier+shield --checkpoint runs/imitate/checkpoint.pt ...
    python train/ppo.py --init-from runs/imitate --out runs/ft    # PPO fine-tuning from these weights

The student is :class:`hierzoo.agents.policy.RowPolicy` in ``mode="hierarchical"``: it scores the six
intent rows, so it stays size-agnostic; the executor grounds its intent as for any planner.
The teacher is a scripted planner that plays intents (``hierzoo.agents.teacher.SearchTeacher`` by
default): it labels every state the student will be trained on.

1. Round 0: the teacher plays ``teacher_episodes`` training episodes (the split of
   ``train/ppo.py``: no start the evaluation reserves, outages from the training pool);
   every state is stored with the teacher's intent.
2. Behaviour cloning: a weighted cross-entropy over the legal intents (states in danger,
   where acting matters, weigh ``danger_weight``), and the critic regressed on the
   episodes' discounted returns (the PPO reward: margin, scaled, minus the action cost), so
   that PPO fine-tuning does not start with a random critic.
3. DAgger round r = 1 … ``dagger_rounds``: the student plays ``dagger_episodes`` new episodes
   behind the deployed shield, the teacher's intent executed instead with probability
   ``beta ** r``; the teacher labels every state visited; training continues on all data.
4. After every round: the checkpoint (``hierzoo.agents.policy.save_checkpoint``, the format
   ``eval/evaluate.py --checkpoint`` and ``train/ppo.py --init-from`` read), the round's data
   (``data_r{r}.npz``) and a line of ``progress.csv`` (the students' own survival).

Episodes are seeded by (seed, round, episode index) and played in ``workers`` processes;
a resumed run reloads the data and weights and plays the next round's episodes as the
killed one would have.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import csv  # noqa: E402
import json  # noqa: E402
import multiprocessing as mp  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from hierzoo.actions.features import KIND_INDEX  # noqa: E402
from hierzoo.agents.policy import (  # noqa: E402
    RUN_CHECKPOINT,
    RowPolicy,
    act_mask,
    load_checkpoint,
    save_checkpoint,
)
from hierzoo.agents.teacher import teacher_target  # noqa: E402
from hierzoo.cycle import play_cycle  # noqa: E402
from hierzoo.evaluation.training_episodes import (  # noqa: E402
    CASE14,
    SPLIT,
    EpisodeSampler,
    training_pool,
)
from hierzoo.training.cli import field_docs  # noqa: E402

CHECKPOINT = RUN_CHECKPOINT
DO_NOTHING = float(KIND_INDEX["do_nothing"])


@dataclass
class Args:
    teacher: str = "teacher"
    """scripted planner that labels the states (a name of hierzoo.agents.controllers.SCRIPTED playing intents)"""
    out: str = "runs/imitate"
    """run directory: checkpoint.pt, data_r*.npz, progress.csv"""
    resume: str = ""
    """run directory of a killed run to continue after its last saved round"""
    seed: int = 1
    """seed of the network, the minibatches and every episode"""
    workers: int = 2
    """episode-playing processes"""
    teacher_episodes: int = 24
    """episodes the teacher plays in round 0"""
    dagger_rounds: int = 3
    """DAgger rounds after round 0"""
    dagger_episodes: int = 16
    """episodes the student plays in each DAgger round"""
    beta: float = 0.5
    """round r executes the teacher's intent with probability beta ** r"""
    shield: str = "safer"
    """shield behind the student in DAgger rounds (the deployed one; simulate vetoes every
    intent predicted above rho 0.98, even one better than doing nothing)"""
    outage_frac: float = 0.8
    """fraction of episodes that start with a locked outage from the training pool"""
    min_initial_rho: float = 0.0
    """curriculum: draw outages only from the pool's cases whose initial max rho (in
    eval/stress_cases.json) is at least this (0: the whole pool)"""
    max_steps: int = 200
    """episode step cap"""
    budget: int = 16
    """simulations the grounding may spend per intent"""
    epochs: int = 30
    """passes over all the data after each round"""
    batch_size: int = 256
    """minibatch size"""
    learning_rate: float = 1e-3
    """Adam learning rate"""
    hidden: int = 64
    """width of the policy's hidden layers (as train/ppo.py)"""
    label_temperature: float = 0.0
    """soft labels: the target puts exp(-(score - best) / T) on each intent the teacher
    scored (near-ties share the mass); 0 = the teacher's choice only"""
    danger_weight: float = 4.0
    """loss weight of states with max rho above danger_rho (the rest weigh 1)"""
    act_weight: float = 1.0
    """extra loss weight (a factor) of states where the teacher acts: missing an action in
    danger costs more than an action the shield can still refuse"""
    danger_rho: float = 0.95
    """max rho above which a state counts as in danger"""
    act_above: float = -1.0
    """deployment rule learned with (hierzoo.agents.policy.PolicyPlanner's act_above, saved in
    the checkpoint): above this max rho the student may not do nothing, so its labels there
    are the teacher's best *acting* intent and the shield judges whether acting pays (the
    teacher itself still plays its own choice in round 0); negative: off"""
    search: str = ""
    """deployment search saved in the checkpoint: a JSON object of
    hierzoo.agents.guided.GuidedPlanner options, e.g. '{"top_k": 3}' (the policy ranks, a
    bounded search decides in danger; training does not use it); empty: the network alone"""
    value_coef: float = 0.5
    """weight of the critic's regression on discounted returns"""
    gamma: float = 0.99
    """discount of the critic's return targets (as train/ppo.py)"""
    reward_scale: float = 0.1
    """rewards divided by the grid reward's maximum, then multiplied by this (as train/ppo.py)"""
    action_cost: float = 0.005
    """reward maxima subtracted per step that changes the grid (as train/ppo.py's shipped run)"""
    torch_threads: int = 1
    """torch threads of the training epochs"""
    stop_after: int = -1
    """stop after this round as if killed (-1: run to the end; for tests)"""


# ----- workers: play one episode, label every state with the teacher --------------------------
_WORKER: dict[str, Any] = {}


def _worker_env(args: dict[str, Any], shield: str) -> tuple[Any, Any]:
    import hierzoo
    from hierzoo.agents.controllers import SCRIPTED

    key = f"env-{shield}"
    if key not in _WORKER:
        torch.set_num_threads(1)
        warnings.filterwarnings("ignore")
        _WORKER[key] = hierzoo.raw_env(grid=CASE14, mode="hierarchical", shield=shield,
                                       max_steps=args["max_steps"], budget=args["budget"],
                                       locked_outages=True)
        _WORKER["teacher"] = SCRIPTED[args["teacher"]]()
    return _WORKER[key], _WORKER["teacher"]


def play_episode(task: tuple[dict[str, Any], int, int, dict | None, float]) -> dict[str, Any]:
    """One episode of round ``rnd``: states, teacher labels, executed intents, rewards."""
    from hierzoo.grid.outages import InfeasibleOutageError

    args, rnd, index, weights, beta = task
    env, teacher = _worker_env(args, "none" if weights is None else args["shield"])
    act_above = args["act_above"] if args["act_above"] >= 0 else None
    grid_env = env.grid_env
    pool, held = training_pool(CASE14)
    pool = hard_cases(pool, args["min_initial_rho"])
    sampler = EpisodeSampler(seed=args["seed"], index=10_000 * (rnd + 1) + index, grid=CASE14,
                             n_chronics=len(grid_env.chronics_handler.real_data.subpaths),
                             chronic_len=int(grid_env.chronics_handler.max_timestep()),
                             n_line=int(grid_env.n_line), max_steps=args["max_steps"],
                             outage_frac=args["outage_frac"], pool=pool, held_out=held)
    rng = np.random.default_rng([args["seed"], rnd, index, 7])
    student = None
    if weights is not None:
        student = RowPolicy(hidden=args["hidden"])
        student.load_state_dict(weights)
        student.eval()
    while True:
        spec = sampler.sample()
        try:
            env.reset(seed=spec["seed"], options=dict(spec["options"]))
            break
        except InfeasibleOutageError:
            continue
    reward_max = float(grid_env.reward_range[1]) or 1.0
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
        info = play_cycle(env, {"planner_0": action})
        reward = float(env.rewards["planner_0"])
        if info["executed_kind"] != DO_NOTHING and not env.terminations["planner_0"]:
            reward -= args["action_cost"] * reward_max
        rewards.append(reward * args["reward_scale"] / reward_max)
        if env.terminations["planner_0"] or env.truncations["planner_0"]:
            break
    return {"rows": np.stack(rows).astype(np.float32), "masks": np.stack(masks),
            "labels": np.array(labels), "targets": np.stack(targets), "acted": np.array(acted),
            "rewards": np.array(rewards, np.float32), "danger": np.array(danger),
            "game_over": bool(env.terminations["planner_0"]), "length": len(rows),
            "options": spec["options"], "teacher_simulations": teacher.simulations - sims0}


def hard_cases(pool: list[dict[str, Any]], min_initial_rho: float) -> list[dict[str, Any]]:
    """The pool's cases whose initial max rho is at least ``min_initial_rho``."""
    if min_initial_rho <= 0:
        return pool
    hard = [c for c in pool if c["initial_max_rho"] >= min_initial_rho]
    if not hard:
        raise ValueError(f"no training case starts at max rho >= {min_initial_rho}")
    return hard


def discounted(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """Monte-Carlo returns to the episode's end (a truncation is treated as an end)."""
    out, acc = np.zeros_like(rewards), 0.0
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        out[t] = acc
    return out


def play_round(args: Args, rnd: int, net: RowPolicy | None, pool: Any) -> list[dict[str, Any]]:
    n = args.teacher_episodes if rnd == 0 else args.dagger_episodes
    weights = None if net is None else {k: v.detach().clone() for k, v in net.state_dict().items()}
    beta = 1.0 if rnd == 0 else args.beta ** rnd
    tasks = [(asdict(args), rnd, i, weights, beta) for i in range(n)]
    runner = map if pool is None else pool.imap
    return list(runner(play_episode, tasks))


# ----- learning ---------------------------------------------------------------------------------
def to_arrays(episodes: list[dict[str, Any]], gamma: float) -> dict[str, np.ndarray]:
    return {
        "rows": np.concatenate([e["rows"] for e in episodes]),
        "masks": np.concatenate([e["masks"] for e in episodes]),
        "labels": np.concatenate([e["labels"] for e in episodes]),
        "targets": np.concatenate([e["targets"] for e in episodes]),
        "danger": np.concatenate([e["danger"] for e in episodes]),
        "returns": np.concatenate([discounted(e["rewards"], gamma) for e in episodes]),
    }


def fit(net: RowPolicy, data: dict[str, np.ndarray], args: Args, gen: torch.Generator,
        optimizer: torch.optim.Optimizer) -> dict[str, float]:
    """``epochs`` passes of weighted cross-entropy on the labels plus the critic's regression."""
    rows, masks = torch.as_tensor(data["rows"]), torch.as_tensor(data["masks"])
    labels, returns = torch.as_tensor(data["labels"]).long(), torch.as_tensor(data["returns"])
    targets = torch.as_tensor(data["targets"])
    weights = torch.where(torch.as_tensor(data["danger"]), args.danger_weight, 1.0)
    weights = weights * torch.where(labels != 0, args.act_weight, 1.0)
    n = len(labels)
    for _ in range(args.epochs):
        order = torch.randperm(n, generator=gen)
        for start in range(0, n, args.batch_size):
            mb = order[start:start + args.batch_size]
            logits, value = net(rows[mb], masks[mb])
            ce = nn.functional.cross_entropy(logits, targets[mb], reduction="none")
            loss = (ce * weights[mb]).sum() / weights[mb].sum()
            loss = loss + args.value_coef * ((value - returns[mb]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 0.5)
            optimizer.step()
    with torch.no_grad():
        logits, value = net(rows, masks)
        pred = logits.argmax(-1)
        d = torch.as_tensor(data["danger"])
        return {"accuracy": float((pred == labels).float().mean()),
                "danger_accuracy": float((pred[d] == labels[d]).float().mean()) if d.any() else 1.0,
                "value_mse": float(((value - returns) ** 2).mean())}


def save(out: Path, net: RowPolicy, optimizer: Any, args: Args, rnd: int,
         gen: torch.Generator) -> None:
    save_checkpoint(out / CHECKPOINT, {
        "model": net.state_dict(), "config": net.config(), "mode": "hierarchical",
        "grid": CASE14, "shield": args.shield, "split": SPLIT, "args": asdict(args),
        "optimizer": optimizer.state_dict(), "round": rnd, "trainer": "train/imitate.py",
        "gen": gen.get_state(), "torch_rng": torch.get_rng_state(),
        **({"act_above": float(args.act_above)} if args.act_above >= 0 else {}),
        **({"search": json.loads(args.search)} if args.search else {}),
    })


# ----- command line -------------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> Args:
    import argparse
    import dataclasses
    import typing

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    docs, hints = field_docs(Args), typing.get_type_hints(Args)
    for f in dataclasses.fields(Args):
        parser.add_argument("--" + f.name.replace("_", "-"), type=hints[f.name], default=f.default,
                            help=f"{docs.get(f.name, '')} (default: {f.default})")
    args = Args(**vars(parser.parse_args(argv)))
    from hierzoo.agents.controllers import SCRIPTED

    if getattr(SCRIPTED.get(args.teacher), "mode", None) != "hierarchical":
        parser.error(f"--teacher must be a scripted planner that plays intents, not {args.teacher!r}")
    if min(args.teacher_episodes, args.epochs, args.batch_size, args.workers) < 1:
        parser.error("--teacher-episodes, --epochs, --batch-size and --workers must be >= 1")
    if args.search:
        problem = search_problem(args.search)
        if problem:
            parser.error(f"--search {args.search!r}: {problem}")
    return args


def search_problem(text: str) -> str:
    """Why ``text`` is no JSON object of GuidedPlanner options ("" when it is one)."""
    from hierzoo.agents.guided import GuidedPlanner, search_options

    try:
        GuidedPlanner(RowPolicy(), **search_options(json.loads(text)))
    except json.JSONDecodeError as exc:
        return f"not JSON ({exc.msg}): give an object such as '{{\"top_k\": 3}}'"
    except (ValueError, TypeError) as exc:
        return str(exc)
    return ""


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start = 0
    out = Path(args.resume or args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.torch_threads)
    gen = torch.Generator().manual_seed(args.seed)
    net = RowPolicy(hidden=args.hidden)
    optimizer = torch.optim.Adam(net.parameters(), lr=args.learning_rate)
    data: list[dict[str, np.ndarray]] = []
    if args.resume:
        saved = load_checkpoint(out / CHECKPOINT)
        args = Args(**{**saved["args"], "resume": args.resume, "stop_after": args.stop_after})
        net.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        start = saved["round"] + 1
        gen.set_state(saved["gen"])
        torch.set_rng_state(saved["torch_rng"])
        data = [dict(np.load(out / f"data_r{r}.npz")) for r in range(start)]
    (out / "args.json").write_text(json.dumps(asdict(args), indent=1) + "\n")
    pool = mp.get_context("spawn").Pool(args.workers) if args.workers > 1 else None
    log = (out / "progress.csv").open("a", newline="")
    writer = csv.writer(log)
    if start == 0:
        writer.writerow(["round", "episodes", "states", "survival", "mean_length", "acted_frac",
                         "teacher_sims_per_step", "accuracy", "danger_accuracy", "value_mse",
                         "wall_s"])
    try:
        for rnd in range(start, args.dagger_rounds + 1):
            t0 = time.time()
            episodes = play_round(args, rnd, None if rnd == 0 else net, pool)
            arrays = to_arrays(episodes, args.gamma)
            np.savez_compressed(out / f"data_r{rnd}.npz", **arrays)
            data.append(arrays)
            merged = {k: np.concatenate([d[k] for d in data]) for k in arrays}
            stats = fit(net, merged, args, gen, optimizer)
            save(out, net, optimizer, args, rnd, gen)
            steps = sum(e["length"] for e in episodes)
            row = [rnd, len(episodes), len(merged["labels"]),
                   round(1 - np.mean([e["game_over"] for e in episodes]), 4),
                   round(steps / len(episodes), 2),
                   round(float(np.mean(np.concatenate([e["acted"] for e in episodes]) != 0)), 4),
                   round(sum(e["teacher_simulations"] for e in episodes) / steps, 2),
                   *(round(stats[k], 4) for k in ("accuracy", "danger_accuracy", "value_mse")),
                   round(time.time() - t0, 1)]
            writer.writerow(row)
            log.flush()
            print("round", dict(zip(["round", "episodes", "states", "survival", "mean_length",
                                     "acted_frac", "teacher_sims_per_step", "accuracy",
                                     "danger_accuracy", "value_mse", "wall_s"], row,
                                    strict=True)), flush=True)
            if rnd == args.stop_after:
                break
    finally:
        log.close()
        if pool is not None:
            pool.terminate()
    print(f"checkpoint {out / CHECKPOINT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
