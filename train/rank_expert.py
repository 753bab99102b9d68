"""A ranker of the expert's candidates, learned from its own simulations (issue 23).

    python train/rank_expert.py --out runs/ranker --workers 2
    python eval/evaluate.py --controller expert_ranked --scenario stress_wide --out r.json

In danger the expert simulates its whole candidate list (about 26 on case14) and keeps the
one predicted least loaded. This script plays the expert on the training pool's locked
outages (never an evaluation case), keeps every danger step's candidates with their
predicted max ρ, and trains :class:`hierzoo.agents.candidate_rows.CandidateRanker` on
flow-free rows to put the least loaded first: a listwise cross-entropy against the soft
label ``softmax(-(ρ - min ρ) / temperature)`` (unsafe candidates get no mass). Held-out
episodes measure it as deployed: ``recall@k`` (is the expert's best among the ranker's
first k) and ``near@k`` (is the best of those k within 0.005 of the expert's best, or is
do nothing, always simulated, best). The ranker is written to ``OUT/ranker.pt``, the labels
to ``OUT/states.npz`` (plain arrays), the curve to ``OUT/progress.csv``.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hierzoo.agents.candidate_rows import CandidateRanker, save_ranker  # noqa: E402
from hierzoo.agents.policy import CheckpointError  # noqa: E402
from hierzoo.atomic import atomic_write  # noqa: E402
from hierzoo.npz import NpzError, read_npz  # noqa: E402
from hierzoo.training import cli  # noqa: E402
from hierzoo.training.checkpoints import new_run_dir  # noqa: E402
from hierzoo.training.listwise import soft_label, split_by_episode, train_epoch, write_curve  # noqa: E402
from hierzoo.training.rank_data import collect_episode, pool_episodes  # noqa: E402
from hierzoo.workers import WorkerPool  # noqa: E402

#: A chosen candidate this close to the expert's best counts as the same move.
NEAR = 0.005


@dataclass
class Args:
    out: str = "runs/ranker"
    """run directory: ranker.pt, states.npz, progress.csv, metrics.json"""
    labels: str = ""
    """earlier runs' states.npz files (comma-separated): train on their labels too"""
    play_ranker: str = ""
    """a ranker file: the expert plays the best of its first 3 (DAgger: label its own states)"""
    play: bool = True
    """play episodes for labels (--no-play: train on --labels alone)"""
    shifts: str = "-12,12"
    """steps by which each training-pool outage's start is moved (one episode per shift; its own
    start is an evaluation start, where training may not start)"""
    episodes: int = 0
    """play only the first N episodes (0: all of them)"""
    workers: int = 2
    """worker processes that play the expert"""
    seed: int = 0
    """seed of the episodes, the held-out split and the network"""
    held_out: float = 0.2
    """share of the episodes kept out of training, to measure the ranker"""
    epochs: int = 150
    """passes over the training states"""
    batch: int = 64
    """danger states per gradient step"""
    learning_rate: float = 3e-3
    """Adam's learning rate"""
    temperature: float = 0.02
    """of the soft label: ρ this much above the best weighs e times less"""
    hidden: int = 64
    """units of the ranker's two hidden layers"""
    members: int = 1
    """networks of a deep ensemble, each of its own initialisation and batches (scores averaged)"""
    eval_every: int = 10
    """epochs between two measurements on the held-out episodes"""


def collect(args: Args) -> tuple[list[tuple[int, np.ndarray, np.ndarray]], int]:
    """Every danger state (episode, rows, predicted max ρ) and the episodes played."""
    shifts = tuple(int(s) for s in args.shifts.split(","))
    n = len(pool_episodes(shifts).episodes)
    n = min(n, args.episodes) if args.episodes else n
    tasks = [(shifts, i, args.seed * 1000 + i, args.play_ranker) for i in range(n)]
    states: list[tuple[int, np.ndarray, np.ndarray]] = []
    with WorkerPool(collect_episode, args.workers) as pool:
        for i, result in tqdm(pool.imap(tasks), total=n, desc="expert episodes"):
            states += [(i, rows, rho) for rows, rho, _ in result["states"] if np.isfinite(rho).any()]
    return states, n


def read_labels(path: Path) -> tuple[list[tuple[int, np.ndarray, np.ndarray]], int]:
    """The danger states of a states.npz (plain arrays, read without pickle)."""
    d = read_npz(path, "a states.npz of train/rank_expert.py", ("sizes", "rows", "rho", "episode"))
    ends = np.cumsum(d["sizes"])
    rows, rho = np.split(d["rows"], ends[:-1]), np.split(d["rho"], ends[:-1])
    episodes = d["episode"]
    return [(int(e), r, h) for e, r, h in zip(episodes, rows, rho, strict=True)], len(set(episodes.tolist()))


def measure(ranker: CandidateRanker, states: list, ks: tuple[int, ...] = (1, 2, 3, 5)) -> dict[str, float]:
    """recall@k and near@k of ``ranker`` over ``states``."""
    out: dict[str, float] = {}
    for k in ks:
        recall = near = 0
        for _, rows, rho in states:
            best = int(np.argmin(rho))
            top = ranker.order(rows)[:k]
            recall += best in top
            near += bool(rho[top].min() <= rho[best] + NEAR)
        out[f"recall@{k}"] = recall / max(len(states), 1)
        out[f"near@{k}"] = near / max(len(states), 1)
    return out


def main(argv: list[str] | None = None) -> int:
    args, _ = cli.parse_args(Args, argv, __doc__.splitlines()[0])
    out = Path(args.out)
    t0 = time.perf_counter()
    # 1. label: the expert's own predictions at its danger steps on the training pool
    earlier = []
    for p in (p for p in args.labels.split(",") if p):
        try:
            earlier.append(read_labels(Path(p)))
        except OSError as exc:
            print(f"rank_expert.py: error: --labels {p}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        except NpzError as exc:
            print(f"rank_expert.py: error: --labels {exc}: give that file", file=sys.stderr)
            return 2
    try:
        new_run_dir(out, False, ())  # writable (no --resume here: a run again replaces its files)
    except CheckpointError as exc:
        print(f"rank_expert.py: error: {exc}", file=sys.stderr)
        return 2
    states, n_episodes = collect(args) if args.play else ([], 0)
    # an earlier file's episodes are numbered after this run's (its own split stays whole)
    for k, (old, n_old) in enumerate(earlier, start=1):
        states += [(e + 100_000 * k, r, h) for e, r, h in old]
        n_episodes += n_old
    if not states:
        print("rank_expert.py: error: the expert met no danger in these episodes: play more "
              "(--episodes 0)", file=sys.stderr)
        return 2
    sizes = np.array([len(r) for _, r, _ in states])
    atomic_write(out / "states.npz", lambda fh: np.savez(
        fh, episode=np.array([e for e, _, _ in states]), sizes=sizes,
        rows=np.concatenate([r for _, r, _ in states]), rho=np.concatenate([h for _, _, h in states])),
        binary=True)
    # 2. split by episode, so that no held-out state shares an episode with a training one
    rng = np.random.default_rng(args.seed)
    train, test = split_by_episode(states, args.held_out, rng)
    labels = [(r, soft_label(h, args.temperature)) for _, r, h in train]
    # 3. listwise cross-entropy against the soft labels, each member on its own batches
    torch.manual_seed(args.seed)
    ranker = CandidateRanker(args.hidden, args.members)
    opts = [torch.optim.Adam(net.parameters(), lr=args.learning_rate) for net in ranker.nets]
    curve = []
    for epoch in tqdm(range(1, args.epochs + 1), desc="epochs"):
        loss = train_epoch(ranker, opts, labels, args.batch, rng)
        if epoch % args.eval_every == 0 or epoch == args.epochs:
            ranker.eval()
            curve.append({"epoch": epoch, "losses/listwise": loss} | {
                f"charts/{k}": round(v, 4) for k, v in measure(ranker, test).items()})
    # 4. save the ranker, its labels' summary and its curve
    ranker.eval()
    final = measure(ranker, test)
    metrics = {"args": asdict(args), "episodes": n_episodes, "danger_states": len(states),
               "train_states": len(train), "held_out_states": len(test),
               "mean_candidates": float(sizes.mean()), "held_out": final,
               "wall_s": round(time.perf_counter() - t0, 1)}
    save_ranker(out / "ranker.pt", ranker, metrics=json.dumps(metrics))
    atomic_write(out / "metrics.json", lambda fh: json.dump(metrics, fh, indent=1))

    write_curve(out / "progress.csv", curve)
    print(f"ranker: {len(train)} training states, {len(test)} held out; " +
          ", ".join(f"{k} {v:.3f}" for k, v in final.items()) + f"; {out / 'ranker.pt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
