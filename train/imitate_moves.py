"""A student of concrete moves: score moves as the replanning foresight teacher's futures do.

    python train/label_moves.py --out runs/moves --workers 2          # the labels
    python train/imitate_moves.py --labels runs/moves --out runs/move_student
    python eval/evaluate.py --controller move_student --checkpoint runs/move_student/student.pt \
        --scenario stress_wide

At each state the teacher searched, and (``--label-above``) at each state in danger where
it did not, it rolled out its first moves (splits, line switches, redispatches, their joins)
on copies of the real future (``train/label_moves.py``). The student scores a move from its
flow-free row (:mod:`hierzoo.agents.move_rows`) and learns, listwise, to put first the moves
whose futures survive the horizon (a soft label over them, the lowest worst max ρ most).
Deployed, it chooses among the same first moves, simulated as the teacher's are (pool
``searched``). Held-out episodes measure it against the one-step rule it must beat: how
often the student's first move, the move of lowest max ρ a step on, and a move drawn at
random is one whose future survives. The student is written to ``OUT/student.pt`` (a
ranker file of wider rows, plain tensors, with the pool it deploys on), its curve to
``OUT/progress.csv``.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import NamedTuple  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

import hierzoo  # noqa: E402
from hierzoo.agents.candidate_rows import CandidateRanker, save_ranker  # noqa: E402
from hierzoo.agents.foresight_moves import episode_files, move_json, states_with_moves  # noqa: E402
from hierzoo.agents.move_rows import MOVE_ROW_DIM, move_rows  # noqa: E402
from hierzoo.agents.move_student import listed_moves  # noqa: E402
from hierzoo.agents.policy import CheckpointError  # noqa: E402
from hierzoo.atomic import atomic_write  # noqa: E402
from hierzoo.npz import NpzError, read_npz  # noqa: E402
from hierzoo.training import cli  # noqa: E402
from hierzoo.training.checkpoints import new_run_dir  # noqa: E402
from hierzoo.training.listwise import soft_label, split_by_episode, train_epoch, write_curve  # noqa: E402
from hierzoo.training.rank_data import pool_episodes  # noqa: E402


@dataclass
class Args:
    labels: str = "runs/moves"
    """train/label_moves.py run directories (their episodes/*.npz), comma-separated"""
    out: str = "runs/move_student"
    """run directory: student.pt, progress.csv, metrics.json"""
    seed: int = 0
    """seed of the held-out split and the network"""
    held_out: float = 0.2
    """share of the episodes kept out of training, to measure the student"""
    epochs: int = 200
    """passes over the training states"""
    batch: int = 32
    """searched states per gradient step"""
    learning_rate: float = 3e-3
    """Adam's learning rate"""
    temperature: float = 0.05
    """of the soft label over the surviving moves: a worst max rho this much above the best's
    weighs e times less"""
    hidden: int = 64
    """units of the student's two hidden layers"""
    members: int = 5
    """networks of the ensemble, scores averaged"""
    eval_every: int = 10
    """epochs between two measurements on the held-out episodes"""
    min_lookahead: int = 6
    """keep a branch point's state only if its moves' futures look this many steps ahead"""
    negatives: bool = False
    """add, as moves whose futures are unknown (no mass), every move the flow-free student
    lists that the teacher did not roll out (deployed with pool 'listed'); off: it learns
    among the teacher's own first moves and chooses among them when deployed ('searched')"""


class LabelledState(NamedTuple):
    """One state of the labels: its moves' rows and what their futures did."""

    episode: int
    """run * 10000 + the episode file's number"""
    rows: np.ndarray
    """the moves' flow-free rows (``move_rows``)"""
    survived: np.ndarray
    """per move: its future survived the horizon"""
    first_rho: np.ndarray
    """per move: max ρ one step on (what a one-step rule judges by)"""
    worst_rho: np.ndarray
    """per move: the worst max ρ of its future"""
    searched: bool
    """the teacher searched here (or at a branch point of its search)"""


def read_states(runs: list[Path], negatives: bool = False, min_lookahead: int = 0
                ) -> list[LabelledState]:
    """Every state of the label ``runs`` with rolled-out moves (searched, a branch point, or
    labelled in danger) where one of them survives and looks at least ``min_lookahead``
    steps ahead (files written without branch points look the whole horizon ahead); with
    ``negatives``, the moves the flow-free student lists there that were not rolled out
    follow (not survived, max ρ infinite)."""
    states = []
    for k, run in enumerate(runs):
        files = episode_files(run)
        try:
            shifts = tuple(int(s) for s in json.loads((run / "args.json").read_text())["shifts"].split(","))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            raise NpzError(f"--labels {run}: no readable args.json with shifts: not a run "
                           "directory of train/label_moves.py") from None
        env = hierzoo.raw_env(**pool_episodes(shifts).env_kwargs(), mode="hierarchical", shield="none")
        env.reset(seed=0)
        for path in tqdm(files, desc=f"label files of {run}"):
            d = read_npz(path, "an episode of train/label_moves.py")
            try:
                states += _states_with_moves(env, d, k * 10000 + int(path.stem), negatives, min_lookahead)
            except KeyError as exc:
                raise NpzError(f"{path} is not an episode of train/label_moves.py (no {exc})") from None
        env.close()
    return states


def _states_with_moves(env, d, episode: int, negatives: bool, min_lookahead: int
                       ) -> list[LabelledState]:
    grid = env.grid_env
    out = []
    for state in states_with_moves(d, min_lookahead):
        mine = d["cand_state"] == state
        survived = d["cand_survived"][mine]
        if not survived.any():
            continue  # no move to put first
        obs = grid.observation_space.from_vect(d["obs"][state])
        rolled = [json.dumps(json.loads(str(m)), sort_keys=True) for m in d["cand_move"][mine]]
        moves = [grid.action_space(json.loads(m)) for m in rolled]
        first, worst = d["cand_first_rho"][mine], d["cand_worst_rho"][mine]
        if negatives:
            known = set(rolled)
            unknown = [a for a in listed_moves(env.cycle.context("planner_0", obs))
                       if move_json(a) not in known]
            moves += unknown
            survived, first, worst = (np.concatenate([x, np.full(len(unknown), v, x.dtype)])
                                      for x, v in ((survived, False), (first, np.inf), (worst, np.inf)))
        out.append(LabelledState(episode, move_rows(obs, moves), survived, first, worst,
                                 bool(d["searched"][state])))
    return out


def measure(student: CandidateRanker, states: list[LabelledState]) -> dict[str, float]:
    """How often the student's first move survives, the one-step rule's (lowest max ρ a
    step on), one of the student's first 3, and a move drawn at random, over ``states``."""
    n = max(len(states), 1)
    first = sum(bool(t.survived[int(student.order(t.rows)[0])]) for t in states)
    greedy = sum(bool(t.survived[int(np.argmin(t.first_rho))]) for t in states)
    top3 = sum(bool(t.survived[student.order(t.rows)[:3]].any()) for t in states)
    chance = sum(float(t.survived.mean()) for t in states)
    return {"first_survives": first / n, "one_step_best_survives": greedy / n,
            "survivor_in_first_3": top3 / n, "a_random_move_survives": chance / n}


def main(argv: list[str] | None = None) -> int:
    args, _ = cli.parse_args(Args, argv, __doc__.splitlines()[0])
    out = Path(args.out)
    t0 = time.perf_counter()
    # 1. the labels: rows of the moves rolled out at each searched state, and their futures
    try:
        states = read_states([Path(p) for p in args.labels.split(",")], args.negatives,
                             args.min_lookahead)
        new_run_dir(out, False, ())  # writable (no --resume here: a run again replaces its files)
    except OSError as exc:
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"imitate_moves.py: error: --labels {args.labels}: {exc.strerror or exc}{where}",
              file=sys.stderr)
        return 2
    except (NpzError, CheckpointError) as exc:
        print(f"imitate_moves.py: error: {exc}", file=sys.stderr)
        return 2
    if len(states) < 2:
        print(f"imitate_moves.py: error: {args.labels} holds {len(states)} searched state with a "
              "surviving move: label more episodes", file=sys.stderr)
        return 2
    # 2. split by episode, so that no held-out state shares an episode with a training one
    rng = np.random.default_rng(args.seed)
    train, test = split_by_episode(states, args.held_out, rng)
    labels = [(t.rows, soft_label(np.where(t.survived, t.worst_rho, np.inf), args.temperature))
              for t in train]
    # 3. listwise cross-entropy: the mass on the moves whose futures survive
    torch.manual_seed(args.seed)
    student = CandidateRanker(args.hidden, args.members, row_dim=MOVE_ROW_DIM)
    opts = [torch.optim.Adam(net.parameters(), lr=args.learning_rate) for net in student.nets]
    curve = []
    for epoch in tqdm(range(1, args.epochs + 1), desc="epochs"):
        loss = train_epoch(student, opts, labels, args.batch, rng)
        if epoch % args.eval_every == 0 or epoch == args.epochs:
            student.eval()
            curve.append({"epoch": epoch, "losses/listwise": loss} | {
                f"charts/{k}": round(v, 4) for k, v in measure(student, test).items()})
    # 4. save the student, its measurement and its curve
    student.eval()
    metrics = {"args": asdict(args), "states": len(states), "train_states": len(train),
               "held_out_states": len(test), "episodes": len({s.episode for s in states}),
               "held_out": measure(student, test), "train": measure(student, train),
               "held_out_searched": measure(student, [t for t in test if t.searched]),
               "wall_s": round(time.perf_counter() - t0, 1)}
    # a student taught among the teacher's own first moves chooses among them when deployed
    deploy = {"pool": "listed" if args.negatives else "searched"}
    save_ranker(out / "student.pt", student, metrics=json.dumps(metrics), deploy=deploy)
    atomic_write(out / "metrics.json", lambda fh: json.dump(metrics, fh, indent=1))

    write_curve(out / "progress.csv", curve)
    print(f"student: {len(train)} training states, {len(test)} held out; " + ", ".join(
        f"{k} {v:.3f}" for k, v in metrics["held_out"].items()) + f"; {out / 'student.pt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
