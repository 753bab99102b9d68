"""Imitation of a search teacher in the intent space, then DAgger rounds (CleanRL style).

    python train/imitate.py --out runs/imitate --seed 1   # teacher episodes + 3 DAgger rounds
    python train/imitate.py --resume runs/imitate          # continue after the last saved round
    python eval/evaluate.py --controller hier+simulate --checkpoint runs/imitate --scenario stress
    python train/ppo.py --init-from runs/imitate --out runs/ft   # PPO fine-tuning

Round 0: the teacher (``hierzoo.planners.teacher.SearchTeacher`` by default) plays training
episodes and labels every state; behaviour cloning fits the student
(:class:`hierzoo.planners.policy.RowPolicy`, hierarchical) and its critic; DAgger rounds let
the student play behind the deployed shield and the teacher label what it visits. The
steps and choices are in docs/TRAINING.md.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from hierzoo.atomic import atomic_write_text  # noqa: E402
from hierzoo.controllers import PLANNER_ALIASES, REGISTRY  # noqa: E402
from hierzoo.evaluation.training_episodes import CASE14, SPLIT  # noqa: E402
from hierzoo.planners.guided import search_problem  # noqa: E402
from hierzoo.planners.policy import (  # noqa: E402
    RUN_CHECKPOINT,
    CheckpointError,
    RowPolicy,
    load_checkpoint,
    save_checkpoint,
)
from hierzoo.training import cli  # noqa: E402
from hierzoo.training.checkpoints import check_known_args, new_run_dir  # noqa: E402
from hierzoo.training.imitation import (  # noqa: E402
    EpisodeFileError,
    play_episode,
    play_round,
    quiet_worker,
    saved_round,
    to_arrays,
)
from hierzoo.training.logging import Logger  # noqa: E402
from hierzoo.workers import WorkerPool  # noqa: E402

CHECKPOINT = RUN_CHECKPOINT


@dataclass
class Args:
    teacher: str = "teacher"
    """scripted planner that labels the states (a registered one that plays intents)"""
    out: str = "runs/imitate"
    """run directory: checkpoint.pt, roundR/episodeI.npz, progress.csv"""
    resume: str = ""
    """run directory of a killed run to continue after its last saved round"""
    seed: int = 1
    """seed of the network, the minibatches and every episode"""
    workers: int = 2
    """episode-playing processes"""
    task_timeout: float = 0.0
    """seconds an episode may take before its worker is replaced and it replays (0: no limit)"""
    teacher_episodes: int = 24
    """episodes the teacher plays in round 0"""
    dagger_rounds: int = 3
    """DAgger rounds after round 0"""
    dagger_episodes: int = 16
    """episodes the student plays in each DAgger round"""
    beta: float = 0.5
    """round r executes the teacher's intent with probability beta ** r"""
    shield: str = "safer"
    """shield behind the student in DAgger rounds (the deployed one)"""
    outage_frac: float = 0.8
    """fraction of episodes that start with a locked outage from the training pool"""
    min_initial_rho: float = 0.0
    """curriculum: outages only from pool cases starting at least this max rho (0: all)"""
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
    """soft labels: exp(-(score - best) / T) on each intent the teacher scored (0: its choice)"""
    danger_weight: float = 4.0
    """loss weight of states with max rho above danger_rho (the rest weigh 1)"""
    act_weight: float = 1.0
    """extra loss weight (a factor) of states where the teacher acts"""
    danger_rho: float = 0.95
    """max rho above which a state counts as in danger"""
    act_above: float = -1.0
    """above this max rho the student may not do nothing (saved for deployment; < 0: off)"""
    search: str = ""
    """deployment search saved in the checkpoint: GuidedPlanner options as JSON ('': none)"""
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


# ----- learning ---------------------------------------------------------------------------------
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


# ----- command line: one flag per Args field, help from the field's docstring ------------------
def problem(args: Args) -> str:
    """What is wrong with a combination of flags ("" when nothing is)."""
    teachers = [e.name for e in REGISTRY.values() if e.mode == "hierarchical" and not e.learned]
    if PLANNER_ALIASES.get(args.teacher, args.teacher) not in teachers:
        return (f"--teacher must be a scripted planner that plays intents ({', '.join(teachers)}), "
                f"not {args.teacher!r}")
    if min(args.teacher_episodes, args.epochs, args.batch_size, args.workers) < 1:
        return "--teacher-episodes, --epochs, --batch-size and --workers must be >= 1"
    if args.task_timeout < 0:
        return f"--task-timeout must be >= 0 seconds, not {args.task_timeout}"
    if args.search and (why := search_problem(args.search)):
        return f"--search {args.search!r}: {why}"
    return ""


def saved_args(out: Path) -> dict[str, Any]:
    """The arguments of the run in ``out`` that saved no round yet (its args.json)."""
    try:
        return json.loads((out / "args.json").read_text())
    except (OSError, ValueError):
        raise SystemExit(f"imitate.py: {out} holds neither {CHECKPOINT} nor a readable "
                         "args.json: nothing to resume; start it with --out") from None


def resumed(args: Args, out: Path) -> tuple[dict[str, Any] | None, Args]:
    """The checkpoint of the run in ``out`` to resume (None: it saved no round yet) and its
    arguments, with this run's ``--stop-after`` and ``--task-timeout``; ``(None, args)`` for
    a new run. A file of another script is a :class:`CheckpointError` naming it."""
    if not args.resume:
        return None, args
    saved = load_checkpoint(out / CHECKPOINT) if (out / CHECKPOINT).is_file() else None
    if saved is not None and not {"args", "round", "optimizer"} <= set(saved):
        raise CheckpointError(f"{out / CHECKPOINT} is not a checkpoint of imitate.py (no args, "
                              "round or optimizer): resume it with the script that wrote it")
    stored = saved["args"] if saved else saved_args(out)
    check_known_args(stored, Args, str(out), "imitate.py")
    return saved, Args(**{**stored, "resume": args.resume, "stop_after": args.stop_after,
                          "task_timeout": args.task_timeout})


def parse_args(argv: list[str] | None = None) -> Args:
    return cli.parse_args(Args, argv, __doc__.splitlines()[0], problem)[0]


#: progress.csv's columns (one row per round) and the TensorBoard tags of some of them.
COLUMNS = ("round", "episodes", "states", "survival", "mean_length", "acted_frac",
           "teacher_sims_per_step", "accuracy", "danger_accuracy", "value_mse", "wall_s")
TAGS = {"survival": "charts/survival", "mean_length": "charts/episodic_length",
        "acted_frac": "charts/acted_frac", "teacher_sims_per_step": "charts/teacher_sims_per_step",
        "states": "charts/states", "accuracy": "losses/accuracy",
        "danger_accuracy": "losses/danger_accuracy", "value_mse": "losses/value_mse"}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start = 0
    out = Path(args.resume or args.out)
    # Seeding, the student and its optimiser (a resumed run: the killed one's, after its
    # last saved round, with its data; killed in round 0, its arguments and episodes).
    try:
        new_run_dir(out, bool(args.resume), (CHECKPOINT, "args.json"))
        saved, args = resumed(args, out)
    except CheckpointError as exc:
        print(f"imitate.py: error: {exc}", file=sys.stderr)
        return 2
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.torch_threads)
    gen = torch.Generator().manual_seed(args.seed)
    net = RowPolicy(hidden=args.hidden)
    optimizer = torch.optim.Adam(net.parameters(), lr=args.learning_rate)
    data: list[dict[str, np.ndarray]] = []
    if saved:
        net.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        start = saved["round"] + 1
        gen.set_state(saved["gen"])
        torch.set_rng_state(saved["torch_rng"])
    atomic_write_text(out / "args.json", json.dumps(asdict(args), indent=1) + "\n")

    # Episode workers: supervised processes (one that dies or hangs is replaced and its
    # episode played again); one worker without a deadline plays in this process.
    in_process = args.workers == 1 and not args.task_timeout
    pool = None if in_process else WorkerPool(play_episode, args.workers,
                                              initializer=quiet_worker,
                                              task_timeout=args.task_timeout or None)
    logger = Logger(out, COLUMNS, start - 1 if start else None, step="round", tags=TAGS, cell=str)
    try:
        data += [to_arrays(saved_round(args, r, out), args.gamma) for r in range(start)]
        for rnd in range(start, args.dagger_rounds + 1):
            # 1. Play the round's episodes: the teacher (round 0) or the student with the
            # teacher's intent executed with probability beta ** rnd; every state labelled
            # (each episode saved as it ends: a resumed run reads them back).
            t0 = time.time()
            episodes = play_round(args, rnd, None if rnd == 0 else net, pool, out)
            arrays = to_arrays(episodes, args.gamma)
            data.append(arrays)

            # 2. Fit the student on all the data so far: weighted cross-entropy + critic.
            merged = {k: np.concatenate([d[k] for d in data]) for k in arrays}
            stats = fit(net, merged, args, gen, optimizer)

            # 3. Checkpoint atomically, then log the round (the student's own survival).
            save(out, net, optimizer, args, rnd, gen)
            steps = sum(e["length"] for e in episodes)
            row = [rnd, len(episodes), len(merged["labels"]),
                   round(1 - np.mean([e["game_over"] for e in episodes]), 4),
                   round(steps / len(episodes), 2),
                   round(float(np.mean(np.concatenate([e["acted"] for e in episodes]) != 0)), 4),
                   round(sum(e["teacher_simulations"] for e in episodes) / steps, 2),
                   *(round(stats[k], 4) for k in ("accuracy", "danger_accuracy", "value_mse")),
                   round(time.time() - t0, 1)]
            row = [x.item() if isinstance(x, np.generic) else x for x in row]  # plain numbers
            logger.log(dict(zip(COLUMNS, row, strict=True)))
            print("round", dict(zip(COLUMNS, row, strict=True)), flush=True)
            if rnd == args.stop_after:
                break
    except EpisodeFileError as exc:
        print(f"imitate.py: {exc}", file=sys.stderr)
        return 2
    finally:
        logger.close()
        if pool is not None:
            pool.close()
    print(f"checkpoint {out / CHECKPOINT}", file=sys.stderr)
    return 0

if __name__ == "__main__":
    sys.exit(main())
