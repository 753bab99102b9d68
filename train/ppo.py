"""PPO for hierzoo's planner, in one readable file (after CleanRL's ``ppo.py``).

    python train/ppo.py --mode hierarchical --total-steps 90000 --action-cost 0.005 --out runs/hier
    python train/ppo.py --resume runs/hier            # continue a killed run, bit for bit
    python train/ppo.py --init-from runs/imitate --out runs/ft   # fine-tune imitated weights
    python train/ppo.py --planners 4 --out runs/zones4   # 4 zonal planners, shared weights
    tensorboard --logdir runs                         # charts/* and losses/*

The planner is :class:`hierzoo.agents.policy.RowPolicy`: one logit per action row and a value from
the pooled rows, so the same weights run on any grid. Rollouts come from ``--num-envs``
copies of the AEC environment (``hierzoo.env``), each in its own worker process, talking
over pipes like gymnasium's ``AsyncVectorEnv``. A worker plays whole AEC cycles: the
planner's action, then ``shield_0`` follows its mask (which holds exactly the shield's
verdict), then the grid steps; the worker returns the next planner observation, the
reward, termination, truncation and the finished episode's statistics. Workers are not
stepped in lock-step: each gets its next action as soon as it answers (a hierarchical step
costs 0 to 16 simulations, a flat reset several steps' time), and each env samples its
actions from its own generator, so a seed's run does not depend on which worker answered
first. Speed (``charts/SPS`` counts everything, ``charts/rollout_SPS`` rollout collection
alone): workers keep the chronics in memory and jump to an episode's start row, the
learner's per-step inference runs in numpy (:class:`RolloutActor`, RowPolicy's function for
a batch of one, tested equal to it), the PPO epochs run RowPolicy itself.

Choices where the issue is silent (an RL researcher's defaults):

- Shield in training rollouts (``--shield auto``): ``none`` for flat (the paper's "flat"
  ablation has no shield), ``simulate`` for hierarchical (the planner learns in the loop
  it is deployed in, ``hier+shield``). The reward is always the env's, no safety term.
- The reward: ``--reward l2rpn`` is grid2op's L2RPNReward, which scores an open line as a
  line with full margin, so disconnecting lines pays: a planner trained on it on case14
  learned to keep about 7 of 20 lines open (and lost nominal episodes that do-nothing
  survives). The default ``--reward margin`` is the env's own default,
  :class:`hierzoo.grid.rewards.MarginReward`: the same sum of squared margins with open lines
  scoring 0; still no safety term, no veto or overload penalty, only the loophole closed.
- ``--action-cost c`` (default 0) subtracts ``c`` reward maxima from every step whose
  executed action changes the grid (an operator's cost of acting; vetoed proposals execute
  do-nothing and cost nothing). Without it, a hierarchical planner redispatches at almost
  every step for a sliver of margin: harmless on case14, fatal on icaps, where generators
  end up at their limits (grid2op's ImpossibleRedispatching game over). The shipped
  ``checkpoints/hier.pt`` uses 0.005; at 0.02 the planner learned to do nothing at all.
- Rewards are divided by the grid reward's maximum (20 on case14) and multiplied by
  ``--reward-scale`` (0.1): a step is worth at most 0.1 and returns stay below 10, the
  range where PPO's value loss and clipping behave. Constant scaling keeps the optimum.
- Episodes: random chronic, random start offset, ``--max-steps`` (200) cap. A fraction
  ``--outage-frac`` (0.5) of episodes start with a locked single-line outage drawn from the
  training pool of ``eval/stress_cases.json`` (cases with ``eval: false``), its start moved
  by 1 to 24 steps; other grids draw a random line. No case14 episode starts at a point
  the evaluation reserves (``hierzoo.evaluation.scenarios.training_start_allowed``: the nominal, stress
  and unseen starts), so none is an evaluation stress case either.
- A step cap or the chronic's end is a truncation: its reward is bootstrapped with the
  value of the final observation; a game over is a termination (no bootstrap).
- Learning curves: ``--eval-every K`` plays a fixed validation set (``--eval-episodes``
  training-pool outages at their own starts, greedy, behind the rollout shield) every K
  updates and at the end, logged as ``charts/val_survival`` and friends; it touches no
  training generator, so the weights equal a run without it. ``eval/report.py --curves``
  draws them.
- Several planners (``--planners N``): the env is built with ``zones="auto"`` (one
  connected zone per planner, :mod:`hierzoo.grid.zones`) and the N planners share one
  RowPolicy, actor and critic (parameter sharing, the usual start of cooperative MARL,
  MAPPO-style): every planner's rows are a sample of the batch, all with the team's reward
  and the episode's termination, each with its own log-probability and value. The rows are
  already a zonal view (each intent's features are computed on the planner's zone: its
  lines, its substations, its generators) beside the whole grid's global features, so the
  critic sees the grid's state and the actor its zone. No "in my zone" row flag is added:
  it would change the row width, and every existing checkpoint would stop loading. The
  checkpoint records ``planners`` and ``sharing: "shared"``; a shared policy runs as any
  number of planners (:func:`hierzoo.agents.policy.check_planners`). Independent learners
  (weights per planner) are not implemented.
- Resuming: a checkpoint holds, beside weights, optimiser and RNG states, each worker's
  episode sampler state, the current episode's reset (seed, options) and the actions
  played in it. Workers replay the episode (grid2op and lightsim2grid are deterministic),
  so the resumed run continues exactly where the killed one stood. All of it is tensors
  and plain types, read back weights-only (:func:`hierzoo.agents.policy.load_checkpoint`).
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import argparse  # noqa: E402
import csv  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402
import random  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import typing  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from grid2op.Reward import BaseReward, L2RPNReward  # noqa: E402
from torch import nn, optim  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hierzoo.agents.policy import (  # noqa: E402
    RUN_CHECKPOINT,
    CheckpointError,
    PolicyPlanner,
    RowPolicy,
    check_planners,
    checkpoint_file,
    load_checkpoint,
    save_checkpoint,
)
from hierzoo.evaluation.episodes import run_episode  # noqa: E402
from hierzoo.evaluation.outputs import git_version  # noqa: E402
from hierzoo.evaluation.scenarios import episode_seed  # noqa: E402
from hierzoo.evaluation.training_episodes import (  # noqa: E402
    SPLIT,
    field_docs,
    training_pool,
    validation_scenario,
)
from hierzoo.grid.rewards import MarginReward  # noqa: E402
from hierzoo.training.collector import Rollouts  # noqa: E402

CHECKPOINT = RUN_CHECKPOINT
#: Flags that may differ between a run and its resumption; every other one must match.
RESUMABLE = frozenset({"total_steps", "save_every", "out", "resume", "progress", "stop_after",
                       "ray", "eval_every", "eval_episodes",
                       "task_timeout"})


@dataclass
class Args:
    grid: str = "l2rpn_case14_sandbox"
    """the bundled grid2op grid to train on"""
    mode: str = "hierarchical"
    """planner action space: hierarchical (6 intents) or flat (concrete actions)"""
    shield: str = "auto"
    """shield acting in training rollouts; auto = none for flat, simulate for hierarchical"""
    total_steps: int = 60_000
    """total environment steps (AEC cycles = grid2op steps) of the run"""
    num_envs: int = 2
    """environment copies, one worker process each"""
    num_steps: int = 128
    """steps per environment per rollout (batch = num_envs * num_steps)"""
    seed: int = 1
    """seed of the network, the action sampling and every worker's episodes"""
    out: str = "runs/ppo"
    """run directory: checkpoint.pt, progress.csv, TensorBoard events"""
    resume: str = ""
    """run directory (or .pt file) of a killed run to continue exactly"""
    init_from: str = ""
    """policy checkpoint (or run directory) whose weights start the run, with a fresh optimiser"""
    ray: str = ""
    """rollout workers as Ray actors: 'local' (a cluster here) or 'auto' (a running one)"""
    task_timeout: float = 0.0
    """seconds a rollout worker may take per command before it is killed and replaced (0: no limit)"""
    save_every: int = 10
    """write the checkpoint every this many updates (and at the end)"""
    learning_rate: float = 3e-4
    """Adam learning rate"""
    anneal_lr: bool = True
    """anneal the learning rate linearly to 0 over the run"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    num_minibatches: int = 4
    """minibatches per epoch"""
    update_epochs: int = 10
    """PPO epochs per rollout (env steps are expensive here, so reuse each batch more)"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    clip_coef: float = 0.2
    """surrogate clipping coefficient"""
    clip_vloss: bool = True
    """clip the value loss like the surrogate"""
    ent_coef: float = 0.01
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient clipping norm"""
    target_kl: float = 0.0
    """stop the epochs early above this approximate KL (0: never)"""
    hidden: int = 64
    """width of the policy's hidden layers"""
    reward: str = "margin"
    """training reward: margin (the env's L2RPN margin, open lines scoring 0) or env"""
    action_cost: float = 0.0
    """cost of a step whose executed action changes the grid, in reward maxima (0: none)"""
    reward_scale: float = 0.1
    """rewards are divided by the grid reward's maximum, then multiplied by this"""
    max_steps: int = 200
    """episode step cap (truncation)"""
    outage_frac: float = 0.5
    """fraction of episodes that start with a locked single-line outage"""
    budget: int = 16
    """simulations the hierarchical grounding may spend per intent"""
    torch_threads: int = 1
    """torch CPU threads of the PPO epochs (rollout inference uses 1: the workers need the
    cores then); a run is reproducible for a fixed value. 1: with 2 on 2 busy shared cores
    the epochs ran ~10x slower (OpenMP threads waiting for each other)"""
    planners: int = 1
    """zonal planners trained together (zones="auto"): one shared policy and critic"""
    progress: bool = True
    """show a tqdm progress bar"""
    stop_after: int = 0
    """stop after this many updates as if killed (0: run to the end; for tests)"""
    eval_every: int = 0
    """every this many updates, play the validation set greedily and log charts/val_* (0: never)"""
    eval_episodes: int = 8
    """episodes of the validation set: training-pool outages at their own starts"""


#: ``margin`` is hierzoo's MarginReward (the env's default); ``l2rpn`` grid2op's L2RPNReward,
#: which pays for open lines; ``env`` whatever the env is built with.
REWARDS: dict[str, type[BaseReward] | None] = {"margin": MarginReward, "l2rpn": L2RPNReward,
                                               "env": None}


class RolloutActor:
    """RowPolicy's forward for one env in numpy, for the rollout's batch-of-one inference.

    On a batch of one, torch's per-op dispatch (about 20 small ops) costs more than the
    arithmetic: this is ~4x cheaper per step, which the two workers sharing the learner's
    cores get back. The weights are copied from the network after every update; the PPO
    epochs recompute log-probabilities with torch (equal up to float rounding).
    """

    def __init__(self, net: RowPolicy):
        self.hidden = net.hidden
        self.load(net)

    def load(self, net: RowPolicy) -> None:
        w = {k: v.detach().numpy().astype(np.float32) for k, v in net.state_dict().items()}
        first = w["actor.0.weight"]
        self.enc = [(w["encoder.0.weight"].T.copy(), w["encoder.0.bias"]),
                    (w["encoder.2.weight"].T.copy(), w["encoder.2.bias"])]
        self.row_w, self.ctx_w = first[:, :self.hidden].T.copy(), first[:, self.hidden:].T.copy()
        self.actor_b, self.out_w, self.out_b = w["actor.0.bias"], w["actor.2.weight"][0], \
            w["actor.2.bias"][0]
        self.critic = [(w["critic.0.weight"].T.copy(), w["critic.0.bias"]),
                       (w["critic.2.weight"][0], w["critic.2.bias"][0])]

    def __call__(self, rows: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, float]:
        """Masked logits [A] and the value of one observation (``rows`` [A, D], ``mask`` [A])."""
        h = rows
        for weight, bias in self.enc:
            h = np.maximum(h @ weight + bias, 0.0)
        legal = h[mask]
        context = (np.concatenate([legal.mean(0), legal.max(0)]) if len(legal)
                   else np.zeros(2 * self.hidden, np.float32))
        z = np.maximum(h @ self.row_w + (context @ self.ctx_w + self.actor_b), 0.0)
        logits = np.where(mask, z @ self.out_w + self.out_b, np.float32(-1e9))
        v = np.maximum(context @ self.critic[0][0] + self.critic[0][1], 0.0)
        return logits, float(v @ self.critic[1][0] + self.critic[1][1])


def sample(logits: np.ndarray, rng: np.random.Generator) -> tuple[int, float]:
    """An action drawn from softmax(logits) and its log-probability."""
    z = logits.astype(np.float64) - logits.max()
    logp = z - np.log(np.exp(z).sum())
    p = np.exp(logp)
    action = int(np.searchsorted(np.cumsum(p), rng.random() * p.sum(), side="right"))
    action = min(action, len(logits) - 1)
    return action, float(logp[action])


# ----- command line: one flag per Args field, help from the field's docstring ------------------
def parse_args(argv: list[str] | None = None) -> tuple[Args, set[str]]:
    """Args from the command line, and the names of the flags given explicitly."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    docs, hints = field_docs(Args), typing.get_type_hints(Args)
    for f in dataclasses.fields(Args):
        flag, kind = "--" + f.name.replace("_", "-"), hints[f.name]
        helptext = f"{docs.get(f.name, '')} (default: {f.default})"
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction,
                                default=argparse.SUPPRESS, help=helptext)
        else:
            parser.add_argument(flag, type=kind, default=argparse.SUPPRESS, help=helptext)
    given = vars(parser.parse_args(argv))
    args = Args(**given)
    if args.mode not in ("flat", "hierarchical"):
        parser.error(f"--mode must be flat or hierarchical, not {args.mode!r}")
    if args.reward not in REWARDS:
        parser.error(f"--reward must be one of {', '.join(REWARDS)}, not {args.reward!r}")
    if args.num_envs < 1 or args.num_steps < 1 or args.total_steps < 1:
        parser.error("--num-envs, --num-steps and --total-steps must be >= 1")
    if args.planners < 1:
        parser.error(f"--planners must be >= 1, not {args.planners}")
    if (args.num_envs * args.num_steps * args.planners) % args.num_minibatches:
        parser.error("--num-minibatches must divide num_envs * num_steps * planners")
    return args, set(given)


def shield_of(args: Args) -> str:
    if args.shield != "auto":
        return args.shield
    return "none" if args.mode == "flat" else "simulate"


def stack(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    """The workers' (rows [N, A, D], mask [N, A]) as [envs * N, A, D] and [envs * N, A]."""
    rows = torch.as_tensor(np.concatenate([p[0] for p in pairs]))
    masks = torch.as_tensor(np.concatenate([p[1] for p in pairs]))
    return rows, masks


# ----- checkpoints and logs -----------------------------------------------------------------
def code_version() -> str:
    """The git commit of this code (``-dirty`` when tracked files differ from it)."""
    return git_version(short=False) or "unknown"


def load_training_checkpoint(path: Path, args: Args, given: set[str]) -> tuple[dict, Args]:
    """The checkpoint to resume and the run's arguments; any mismatch is a CheckpointError."""
    path = checkpoint_file(path)
    data = load_checkpoint(path)
    missing = [k for k in ("args", "optimizer", "rng", "update", "global_step") if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} is a policy, not a training checkpoint "
                              f"(no {', '.join(missing)}): it cannot be resumed")
    saved = data["args"]
    known = {f.name for f in dataclasses.fields(Args)}
    if set(saved) - known:
        raise CheckpointError(f"checkpoint {path} has unknown arguments "
                              f"{sorted(set(saved) - known)}: made by another train/ppo.py")
    for name in sorted(given - RESUMABLE):
        if getattr(args, name) != saved.get(name):
            flag = "--" + name.replace("_", "-")
            raise CheckpointError(f"checkpoint {path} was made with {flag} {saved.get(name)}, "
                                  f"this run asks {getattr(args, name)}: drop the flag or "
                                  "start a new run")
    merged = Args(**{**asdict(Args()), **saved, **{k: getattr(args, k) for k in given & RESUMABLE}})
    if "out" not in given:
        merged.out = str(path.parent)
    return data, merged


def load_initial_weights(net: nn.Module, path: Path, args: Args) -> None:
    """``--init-from``: the weights of a policy checkpoint (e.g. ``train/imitate.py``'s), whose
    mode and width must be this run's; the optimiser and everything else start fresh."""
    path = checkpoint_file(path)
    data = load_checkpoint(path)
    if data.get("mode", "hierarchical") != args.mode:
        raise CheckpointError(f"--init-from {path} holds a {data.get('mode')} policy, this run "
                              f"trains a {args.mode} one")
    if data["config"].get("hidden") != args.hidden:
        raise CheckpointError(f"--init-from {path} has hidden {data['config'].get('hidden')}, "
                              f"this run --hidden {args.hidden}")
    check_planners(data, args.planners, path)
    net.load_state_dict(data["model"])


SCALARS = (
    "charts/episodic_return", "charts/episodic_length", "charts/survival", "charts/max_rho",
    "charts/vetoes", "charts/simulations_per_step", "charts/lines_out", "charts/do_nothing_frac",
    "charts/episodes", "charts/learning_rate", "charts/SPS", "charts/rollout_SPS",
    "losses/value_loss", "losses/policy_loss", "losses/entropy", "losses/old_approx_kl",
    "losses/approx_kl", "losses/clipfrac", "losses/explained_variance",
    "charts/val_survival", "charts/val_length", "charts/val_return", "charts/val_vetoes",
)


class Validator:
    """Learning curves on a fixed validation set (:func:`validation_scenario`): the current
    policy, greedy, plays it behind the rollout shield in the learner's process. It touches
    no generator of the training, so a run with validation has the weights of one without."""

    def __init__(self, args: Args, shield: str):
        self.scenario = validation_scenario(args.grid, args.eval_episodes)
        self.env_kwargs = {"mode": args.mode, "shield": shield, "budget": args.budget}
        self.env: Any = None

    def __call__(self, net: RowPolicy, mode: str) -> dict[str, float]:
        if self.scenario is None:  # no training pool on this grid
            return {}
        if self.env is None:
            import hierzoo

            self.env = hierzoo.raw_env(**self.scenario.env_kwargs(), **self.env_kwargs)
        planner = PolicyPlanner(net, mode)
        records = [run_episode(self.env, planner, self.scenario, ep, episode_seed(0, ep.index),
                               "validation", self.scenario.max_steps)
                   for ep in self.scenario.episodes]
        return {f"charts/val_{name}": float(np.mean([r[key] for r in records]))
                for name, key in (("survival", "survived"), ("length", "steps"),
                                  ("return", "reward"), ("vetoes", "vetoes"))}


class Logger:
    """The same scalars to TensorBoard and to ``progress.csv`` (one row per update)."""

    def __init__(self, out: Path, resume_step: int | None):
        from torch.utils.tensorboard import SummaryWriter

        self.csv_path = out / "progress.csv"
        rows = []
        if resume_step is not None and self.csv_path.is_file():  # drop rows after the checkpoint
            with self.csv_path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["global_step"]) <= resume_step]
        self.file = self.csv_path.open("w", newline="")
        self.csv = csv.DictWriter(self.file, fieldnames=["global_step", "update", *SCALARS])
        self.csv.writeheader()
        self.csv.writerows(rows)
        self.tb = SummaryWriter(str(out), purge_step=resume_step)

    def log(self, global_step: int, update: int, scalars: dict[str, float]) -> None:
        for k, v in scalars.items():
            if v is not None and math.isfinite(v):
                self.tb.add_scalar(k, v, global_step)
        self.csv.writerow({"global_step": global_step, "update": update,
                           **{k: ("" if scalars.get(k) is None else f"{scalars[k]:.6g}")
                              for k in SCALARS}})
        self.file.flush()

    def close(self) -> None:
        self.tb.close()
        self.file.close()


def sampling_generators(seed: int, n: int) -> list[np.random.Generator]:
    """One action-sampling generator per env, seeded by (seed, index) like its episodes."""
    return [np.random.default_rng(np.random.SeedSequence([seed, i, 1])) for i in range(n)]


def rng_states(gen: torch.Generator, env_gens: list[np.random.Generator]) -> dict[str, Any]:
    """Every RNG state as tensors and plain types (checkpoints are loaded weights-only)."""
    name, key, pos, has_gauss, gauss = np.random.get_state()
    return {"python": random.getstate(),
            "numpy": (name, torch.from_numpy(key.astype(np.int64)), pos, has_gauss, gauss),
            "torch": torch.get_rng_state(), "sampling": gen.get_state(),
            "env_sampling": [g.bit_generator.state for g in env_gens]}


def set_rng_states(states: dict[str, Any], gen: torch.Generator,
                   env_gens: list[np.random.Generator]) -> None:
    random.setstate(states["python"])
    name, key, *rest = states["numpy"]
    np.random.set_state((name, np.asarray(key).astype(np.uint32), *rest))
    torch.set_rng_state(states["torch"])
    gen.set_state(states["sampling"])
    for g, state in zip(env_gens, states.get("env_sampling", ()), strict=False):
        g.bit_generator.state = state  # absent in checkpoints of the older synchronised learner: fresh seeds


# ----- training -------------------------------------------------------------------------------
def train(args: Args, given: set[str] | None = None) -> Path:
    """Run (or resume) PPO; returns the path of the final checkpoint."""
    given = set(given or ())
    resumed = None
    if args.resume:
        resumed, args = load_training_checkpoint(Path(args.resume), args, given)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shield = shield_of(args)
    env_batch = args.num_envs * args.num_steps  # grid steps per update
    batch_size = env_batch * args.planners  # samples per update: one per planner and step
    minibatch_size = batch_size // args.num_minibatches
    num_updates = max(1, args.total_steps // env_batch)

    # Seeding: fixed torch threads and deterministic kernels make the learner reproducible;
    # every worker draws its episodes from its own generator seeded by (seed, index).
    torch.set_num_threads(args.torch_threads)
    torch.use_deterministic_algorithms(True)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)

    pool, held_out = training_pool(args.grid)
    env_kwargs = {"grid": args.grid, "mode": args.mode, "shield": shield,
                  "max_steps": args.max_steps, "budget": args.budget, "locked_outages": True}
    if args.planners > 1:
        env_kwargs.update(planners=args.planners, zones="auto")
    if REWARDS[args.reward] is not None:
        env_kwargs["reward_class"] = REWARDS[args.reward]
    envs = Rollouts(env_kwargs, [
        {"seed": args.seed, "index": i, "grid": args.grid, "max_steps": args.max_steps,
         "outage_frac": args.outage_frac, "pool": pool, "held_out": held_out}
        for i in range(args.num_envs)
    ], action_cost=args.action_cost, ray=args.ray or None, task_timeout=args.task_timeout or None)
    try:
        return _train(args, resumed, out, shield, envs, gen, batch_size, minibatch_size,
                      num_updates)
    finally:
        envs.close()


def _train(args: Args, resumed: dict | None, out: Path, shield: str, envs: Rollouts,
           gen: torch.Generator, batch_size: int, minibatch_size: int, num_updates: int) -> Path:
    info = envs.call("describe")[0]
    n_act, row_dim = info["n_actions"], info["row_dim"]
    n_pl = args.planners
    streams = args.num_envs * n_pl  # column i * n_pl + j: env i's planner j
    reward_unit = args.reward_scale / info["reward_max"]
    net = RowPolicy(row_dim=row_dim, hidden=args.hidden)
    optimizer = optim.Adam(net.parameters(), lr=args.learning_rate, eps=1e-5)
    version = code_version()
    env_gens = sampling_generators(args.seed, args.num_envs)

    # Start: fresh episodes, or the killed run's state (workers replay their episodes).
    if resumed is None and args.init_from:
        load_initial_weights(net, Path(args.init_from), args)
    if resumed is None:
        start_update, global_step, episodes, elapsed = 0, 0, 0, 0.0
        next_obs, next_mask = stack(envs.call("reset"))
        next_done = torch.zeros(streams)
    else:
        net.load_state_dict(resumed["model"])
        optimizer.load_state_dict(resumed["optimizer"])
        set_rng_states(resumed["rng"], gen, env_gens)
        start_update, global_step = resumed["update"], resumed["global_step"]
        episodes, elapsed = resumed.get("episodes", 0), resumed.get("elapsed", 0.0)
        next_obs, next_mask = stack(envs.call("set_state", resumed["rng"]["workers"]))
        next_done = resumed["next_done"]
        saved_obs, saved_mask = resumed["next_obs"], resumed["next_mask"]
        if not (torch.equal(next_obs, saved_obs.reshape(next_obs.shape))
                and torch.equal(next_mask, saved_mask.reshape(next_mask.shape))):
            raise CheckpointError(f"checkpoint in {args.resume} does not replay: the workers' "
                                  "episodes end elsewhere (grid data or hierzoo changed)")
        if resumed.get("code_version") != version:
            print(f"note: checkpoint made by code {resumed.get('code_version')}, "
                  f"this is {version}", file=sys.stderr)

    # Rollout storage.
    obs = torch.zeros((args.num_steps, streams, n_act, row_dim))
    masks = torch.zeros((args.num_steps, streams, n_act), dtype=torch.bool)
    actions = torch.zeros((args.num_steps, streams), dtype=torch.long)
    logprobs = torch.zeros((args.num_steps, streams))
    rewards = torch.zeros((args.num_steps, streams))
    dones = torch.zeros((args.num_steps, streams))
    values = torch.zeros((args.num_steps, streams))

    logger = Logger(out, global_step if resumed is not None else None)
    bar = tqdm(total=num_updates * args.num_envs * args.num_steps, initial=global_step, unit="step",
               disable=not args.progress, dynamic_ncols=True, desc=f"ppo {args.mode}")
    t0, step0 = time.time(), global_step

    def save() -> None:
        save_checkpoint(out / CHECKPOINT, {
            "model": net.state_dict(), "config": net.config(), "mode": args.mode,
            "planners": args.planners, "sharing": "shared",
            "grid": args.grid, "shield": shield, "split": SPLIT, "args": asdict(args),
            "optimizer": optimizer.state_dict(),
            "rng": {**rng_states(gen, env_gens), "workers": envs.call("get_state")},
            "global_step": global_step, "update": update, "episodes": episodes,
            "elapsed": elapsed + time.time() - t0, "code_version": version,
            "next_obs": next_obs, "next_mask": next_mask, "next_done": next_done,
        })

    actor = RolloutActor(net)  # reloaded after every update
    validate = Validator(args, shield)

    def act(i: int, t: int) -> None:
        """Store env i's planners' observations as their rollout step t and send the env
        their sampled actions (drawn in planner order from env i's generator)."""
        acts = []
        for c in range(i * n_pl, (i + 1) * n_pl):
            obs[t, c], masks[t, c], dones[t, c] = next_obs[c], next_mask[c], next_done[c]
            logits, values[t, c] = actor(next_obs[c].numpy(), next_mask[c].numpy())
            action, logprobs[t, c] = sample(logits, env_gens[i])
            actions[t, c] = action
            acts.append(action)
        envs.send(i, "step", acts[0] if n_pl == 1 else acts)

    update = start_update
    for update in range(start_update + 1, num_updates + 1):
        # 1. Anneal the learning rate linearly over the run.
        lr = args.learning_rate * ((1.0 - (update - 1) / num_updates) if args.anneal_lr else 1.0)
        optimizer.param_groups[0]["lr"] = lr

        # 2. Roll out num_steps AEC cycles in every worker with the current policy. Workers
        # run unsynchronised: whichever answers first gets its next action, so no worker
        # idles while another resets. Each env samples from its own generator with a
        # batch-of-one forward (numpy), so its trajectory does not depend on who answered
        # first. A worker that dies is replaced and replayed from the state anchored here.
        torch.set_num_threads(1)
        actor.load(net)
        envs.anchor()
        finished: list[list[dict]] = [[] for _ in range(args.num_envs)]
        cursor, t_rollout = [0] * args.num_envs, time.time()

        for i in range(args.num_envs):
            act(i, 0)
        busy = set(range(args.num_envs))
        while busy:
            for i in envs.ready(busy):
                rows, mask, reward, term, trunc, final = envs.recv(i)
                reward = float(np.float32(reward) * np.float32(reward_unit))
                if final is not None:
                    finished[i].append(final)
                for j, c in enumerate(range(i * n_pl, (i + 1) * n_pl)):  # the team's reward
                    r = reward
                    if final is not None and "obs" in final:  # truncation: bootstrap
                        r += args.gamma * actor(final["obs"][j], final["mask"][j])[1]
                    rewards[cursor[i], c] = r
                    next_obs[c], next_mask[c] = torch.from_numpy(rows[j]), torch.from_numpy(mask[j])
                    next_done[c] = float(term or trunc)
                cursor[i] += 1
                global_step += 1
                if cursor[i] < args.num_steps:
                    act(i, cursor[i])
                else:
                    busy.discard(i)
            bar.update(global_step - bar.n)
        finished = [e for env_eps in finished for e in env_eps]  # in env order: same logs

        rollout_sps = args.num_envs * args.num_steps / max(time.time() - t_rollout, 1e-9)

        # 3. Generalised advantage estimation (lambda-returns as value targets).
        with torch.no_grad():
            _, next_value = net(next_obs, next_mask)
            advantages = torch.zeros_like(rewards)
            lastgaelam = torch.zeros(streams)
            for t in reversed(range(args.num_steps)):
                if t == args.num_steps - 1:
                    nextnonterminal, nextvalues = 1.0 - next_done, next_value
                else:
                    nextnonterminal, nextvalues = 1.0 - dones[t + 1], values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
                advantages[t] = lastgaelam
            returns = advantages + values

        # 4. PPO epochs over shuffled minibatches: clipped surrogate, value loss, entropy.
        torch.set_num_threads(args.torch_threads)  # the workers idle until the next rollout
        b_obs, b_masks = obs.reshape(batch_size, n_act, row_dim), masks.reshape(batch_size, n_act)
        b_actions, b_logprobs = actions.reshape(-1), logprobs.reshape(-1)
        b_advantages, b_returns, b_values = (advantages.reshape(-1), returns.reshape(-1),
                                             values.reshape(-1))
        clipfracs = []
        for _epoch in range(args.update_epochs):
            order = torch.randperm(batch_size, generator=gen)
            for start in range(0, batch_size, minibatch_size):
                mb = order[start:start + minibatch_size]
                logits, newvalue = net(b_obs[mb], b_masks[mb])
                dist = torch.distributions.Categorical(logits=logits)
                newlogprob, entropy = dist.log_prob(b_actions[mb]), dist.entropy()
                logratio = newlogprob - b_logprobs[mb]
                ratio = logratio.exp()
                with torch.no_grad():
                    old_approx_kl = (-logratio).mean()
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > args.clip_coef).float().mean().item())
                mb_adv = b_advantages[mb]
                if args.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio,
                                    -mb_adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                                    ).mean()
                if args.clip_vloss:
                    v_clipped = b_values[mb] + (newvalue - b_values[mb]).clamp(-args.clip_coef,
                                                                               args.clip_coef)
                    v_loss = 0.5 * torch.max((newvalue - b_returns[mb]) ** 2,
                                             (v_clipped - b_returns[mb]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((newvalue - b_returns[mb]) ** 2).mean()
                entropy_loss = entropy.mean()
                loss = pg_loss - args.ent_coef * entropy_loss + args.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), args.max_grad_norm)
                optimizer.step()
            if args.target_kl and approx_kl > args.target_kl:
                break

        # 5. Log the update: episodes finished in this rollout, losses, throughput.
        episodes += len(finished)
        var_y = b_returns.var()
        explained_var = (float("nan") if var_y == 0
                         else float(1 - (b_returns - b_values).var() / var_y))
        sps = (global_step - step0) / max(time.time() - t0, 1e-9)

        def mean(key: str, eps: list[dict] = finished) -> float | None:
            return float(np.mean([e[key] for e in eps])) if eps else None

        sims = (sum(e["simulations"] for e in finished) / max(sum(e["length"] for e in finished), 1)
                if finished else None)
        survival = 1.0 - mean("game_over") if finished else None
        logger.log(global_step, update, {
            "charts/episodic_return": mean("return"), "charts/episodic_length": mean("length"),
            "charts/survival": survival, "charts/max_rho": mean("max_rho"),
            "charts/vetoes": mean("vetoes"), "charts/simulations_per_step": sims,
            "charts/lines_out": mean("lines_out"),
            "charts/do_nothing_frac": float((actions == 0).float().mean()),
            "charts/episodes": float(episodes), "charts/learning_rate": lr, "charts/SPS": sps,
            "charts/rollout_SPS": rollout_sps,
            "losses/value_loss": v_loss.item(), "losses/policy_loss": pg_loss.item(),
            "losses/entropy": entropy_loss.item(), "losses/old_approx_kl": old_approx_kl.item(),
            "losses/approx_kl": approx_kl.item(), "losses/clipfrac": float(np.mean(clipfracs)),
            "losses/explained_variance": explained_var,
            **(validate(net, args.mode) if args.eval_every and (
                update % args.eval_every == 0 or update == num_updates) else {}),
        })
        if finished:
            bar.set_postfix(ret=f"{mean('return'):.0f}", len=f"{mean('length'):.0f}",
                            surv=f"{survival:.2f}", sps=f"{sps:.0f}")

        # 6. Checkpoint atomically every save_every updates and at the end.
        if update % args.save_every == 0 or update == num_updates:
            save()
        if args.stop_after and update - start_update >= args.stop_after:
            break
    bar.close()
    logger.close()
    total = elapsed + time.time() - t0
    print(f"{global_step} steps, {update} updates, {total / 60:.1f} min in total "
          f"({(global_step - step0) / max(time.time() - t0, 1e-9):.0f} steps/s this run); "
          f"checkpoint {out / CHECKPOINT}"
          + (f"; {envs.replacements} dead or hung rollout workers replaced"
             if envs.replacements else ""),
          file=sys.stderr)
    return out / CHECKPOINT


def main(argv: list[str] | None = None) -> int:
    args, given = parse_args(argv)
    try:
        train(args, given)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
