"""PPO for hierzoo's planner, in one readable file (after CleanRL's ``ppo.py``).

    python train/ppo.py --mode hierarchical --total-steps 90000 --action-cost 0.005 --out runs/hier
    python train/ppo.py --resume runs/hier            # continue a killed run, bit for bit
    python train/ppo.py --init-from runs/imitate --out runs/ft   # fine-tune imitated weights
    python train/ppo.py --planners 4 --out runs/zones4   # 4 zonal planners, shared weights
    tensorboard --logdir runs                         # charts/* and losses/*

PPO (clipped surrogate, GAE, entropy bonus) on :class:`hierzoo.agents.policy.RowPolicy`, with
rollouts from ``--num-envs`` AEC environments in worker processes. The choices (shield,
reward, action cost, episodes, several planners, resuming) are in docs/TRAINING.md.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import math  # noqa: E402
import multiprocessing as mp  # noqa: E402
import multiprocessing.connection  # noqa: E402,F401 - mp.connection.wait
import os  # noqa: E402
import random  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from grid2op.Reward import BaseReward, L2RPNReward  # noqa: E402
from torch import nn, optim  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hierzoo.actions.features import KIND_INDEX  # noqa: E402
from hierzoo.agents.policy import (  # noqa: E402
    RUN_CHECKPOINT,
    CheckpointError,
    RolloutActor,
    RowPolicy,
    sample_action,
    save_checkpoint,
)
from hierzoo.cycle import play_cycle  # noqa: E402
from hierzoo.evaluation.pool import die_now  # noqa: E402
from hierzoo.evaluation.training_episodes import (  # noqa: E402
    SPLIT,
    EpisodeSampler,
    training_pool,
)
from hierzoo.grid.rewards import MarginReward  # noqa: E402
from hierzoo.training import cli  # noqa: E402
from hierzoo.training.checkpoints import (  # noqa: E402
    code_version,
    load_initial_weights,
    load_training_checkpoint,
    rng_states,
    sampling_generators,
    set_rng_states,
)
from hierzoo.training.logging import Logger  # noqa: E402
from hierzoo.training.validation import Validator  # noqa: E402

CHECKPOINT = RUN_CHECKPOINT
DO_NOTHING = float(KIND_INDEX["do_nothing"])
#: Flags that may differ between a run and its resumption; every other one must match.
RESUMABLE = frozenset({"total_steps", "save_every", "out", "resume", "progress", "stop_after",
                       "ray", "eval_every", "eval_episodes"})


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


# ----- command line: one flag per Args field, help from the field's docstring ------------------
def problem(args: Args) -> str:
    """What is wrong with a combination of flags ("" when nothing is)."""
    if args.mode not in ("flat", "hierarchical"):
        return f"--mode must be flat or hierarchical, not {args.mode!r}"
    if args.reward not in REWARDS:
        return f"--reward must be one of {', '.join(REWARDS)}, not {args.reward!r}"
    if args.num_envs < 1 or args.num_steps < 1 or args.total_steps < 1:
        return "--num-envs, --num-steps and --total-steps must be >= 1"
    if args.planners < 1:
        return f"--planners must be >= 1, not {args.planners}"
    if (args.num_envs * args.num_steps * args.planners) % args.num_minibatches:
        return "--num-minibatches must divide num_envs * num_steps * planners"
    return ""


def parse_args(argv: list[str] | None = None) -> tuple[Args, set[str]]:
    """Args from the command line, and the names of the flags given explicitly."""
    return cli.parse_args(Args, argv, __doc__.splitlines()[0], problem)


def shield_of(args: Args) -> str:
    if args.shield != "auto":
        return args.shield
    return "none" if args.mode == "flat" else "simulate"


class EpisodeRunner:
    """One AEC env in a worker: plays whole cycles, starts episodes, replays one on resume."""

    def __init__(self, env_kwargs: dict[str, Any], sampler_kwargs: dict[str, Any],
                 action_cost: float = 0.0):
        import hierzoo  # workers import grid2op themselves

        self.env = hierzoo.env(**env_kwargs)
        grid_env = self.env.unwrapped.grid_env  # chronics in memory (hierzoo.grid.chronics)
        self.sampler = EpisodeSampler(
            n_chronics=len(grid_env.chronics_handler.real_data.subpaths),
            chronic_len=int(grid_env.chronics_handler.max_timestep()),
            n_line=int(grid_env.n_line), **sampler_kwargs,
        )
        self.reward_max = float(grid_env.reward_range[1]) or 1.0
        self.action_cost = action_cost
        self.spec: dict[str, Any] = {}
        self.actions: list[int | list[int]] = []
        self.agents = list(self.env.unwrapped.planners)

    def describe(self) -> dict[str, Any]:
        space = self.env.observation_space("planner_0")["observation"]
        return {"n_actions": int(space.shape[0]), "row_dim": int(space.shape[1]),
                "reward_max": self.reward_max}

    def _observe(self) -> tuple[np.ndarray, np.ndarray]:
        """Every planner's rows [N, A, D] and mask [N, A]."""
        views = [self.env.observe(a) for a in self.agents]
        return (np.stack([v["observation"] for v in views]),
                np.stack([v["action_mask"] for v in views]).astype(bool))

    def _begin(self, spec: dict[str, Any]) -> None:
        self.env.reset(seed=spec["seed"], options=dict(spec["options"]))
        self.spec, self.actions = spec, []
        self.stats = {"return": 0.0, "length": 0, "vetoes": 0.0, "simulations": 0.0,
                      "max_rho": float(self.env.unwrapped.grid_observation.rho.max()),
                      "outage": float(bool(spec["options"]["outage_lines"])), "lines_out": 0.0}

    def new_episode(self) -> tuple[np.ndarray, np.ndarray]:
        from hierzoo.grid.outages import InfeasibleOutageError

        while True:
            spec = self.sampler.sample()
            try:
                self._begin(spec)
                return self._observe()
            except InfeasibleOutageError:  # islanding or cascading outage at this start
                continue

    def cycle(self, action: int | list[int]) -> tuple[float, bool, bool]:
        """One AEC cycle: the planners act (one action, or one each), the shield follows its
        one-hot mask, the grid steps."""
        env = self.env
        acts = [int(a) for a in action] if isinstance(action, (list, tuple)) else [int(action)]
        info = play_cycle(env, dict(zip(self.agents, acts, strict=True)))
        self.actions.append(acts if len(acts) > 1 else acts[0])
        reward = float(env.rewards["planner_0"])
        if info["executed_kind"] != DO_NOTHING and not env.terminations["planner_0"]:
            reward -= self.action_cost * self.reward_max
        s = self.stats
        s["return"] += reward
        s["length"] += 1
        s["vetoes"] += info["vetoed"]
        s["simulations"] += info["simulations"]
        if math.isfinite(info["max_rho"]):
            s["max_rho"] = max(s["max_rho"], info["max_rho"])
        if not env.terminations["planner_0"]:  # lines open after the step, averaged later
            s["lines_out"] += float(np.sum(~env.unwrapped.grid_observation.line_status))
        return reward, bool(env.terminations["planner_0"]), bool(env.truncations["planner_0"])

    def step(self, action: int | list[int]) -> tuple:
        reward, term, trunc = self.cycle(action)
        final = None
        if term or trunc:
            final = {**self.stats, "game_over": float(term)}
            final["lines_out"] /= max(final["length"] - term, 1)
            if trunc:  # the learner bootstraps from the final observation's value
                final["obs"], final["mask"] = self._observe()
            rows, mask = self.new_episode()
        else:
            rows, mask = self._observe()
        return rows, mask, reward, term, trunc, final

    def state(self) -> dict[str, Any]:
        return {"sampler": self.sampler.state(), "spec": self.spec, "actions": list(self.actions)}

    def restore(self, state: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        self.sampler.set_state(state["sampler"])
        self._begin(state["spec"])
        for a in state["actions"]:
            self.cycle(a)
        return self._observe()


def dispatch(runner: EpisodeRunner, cmd: str, data: Any) -> Any:
    """One command of the learner to a worker's runner (a process's or a Ray actor's)."""
    if cmd == "step":
        return runner.step(data)
    if cmd == "reset":
        return runner.new_episode()
    if cmd == "get_state":
        return runner.state()
    if cmd == "set_state":
        return runner.restore(data)
    if cmd == "describe":
        return runner.describe()
    raise ValueError(f"unknown worker command {cmd!r}")


#: Times one worker may die on one command before its deaths end the run.
MAX_REPLACEMENTS = 3
#: Test hook: ``"WORKER:STEP"`` makes that worker's first process (or actor) kill itself when
#: it is sent its STEP-th step command, as the OOM killer or a solver crash would.
KILL_ROLLOUT_ENV = "HIERZOO_TEST_KILL_ROLLOUT"


class WorkerLost(RuntimeError):
    """A rollout worker's process or actor is gone (its answer will never come)."""


def kill_step(index: int, incarnation: int) -> int | None:
    """The step at which the test hook asks worker ``index`` to die (first incarnation only)."""
    target = os.environ.get(KILL_ROLLOUT_ENV, "").strip()
    if not target or incarnation:
        return None
    worker, step = (int(part) for part in target.split(":"))
    return step if worker == index else None


class Serving:
    """A worker's side: its runner, built on the first command, and the test hook's count."""

    def __init__(self, env_kwargs: dict, sampler_kwargs: dict, action_cost: float,
                 kill_at: int | None) -> None:
        self.args = (env_kwargs, sampler_kwargs, action_cost)
        self.runner: EpisodeRunner | None = None
        self.kill_at, self.steps = kill_at, 0

    def do(self, cmd: str, data: Any) -> tuple[str, Any]:
        try:
            if self.runner is None:
                self.runner = EpisodeRunner(*self.args)
            if cmd == "step":
                self.steps += 1
                if self.steps == self.kill_at:
                    die_now()
            return "ok", dispatch(self.runner, cmd, data)
        except Exception:  # noqa: BLE001 - report any worker failure to the learner
            return "error", traceback.format_exc()


def _worker(remote: Any, parent_remote: Any, serving: Serving) -> None:
    parent_remote.close()
    while True:
        try:
            cmd, data = remote.recv()
        except (EOFError, KeyboardInterrupt):
            return
        if cmd == "close":
            remote.send(("ok", None))
            return
        remote.send(serving.do(cmd, data))


class RunnerActor:
    """A Ray actor serving one EpisodeRunner; imports this file as ``train.ppo`` (a script
    run as ``__main__`` is not importable by name in the actor)."""

    def __init__(self, env_kwargs: dict, sampler_kwargs: dict, action_cost: float,
                 kill_at: int | None) -> None:
        import importlib

        mod = importlib.import_module("train.ppo")
        mod.torch.set_num_threads(1)
        self.serving = mod.Serving(env_kwargs, sampler_kwargs, action_cost, kill_at)

    def do(self, cmd: str, data: Any) -> tuple[str, Any]:
        return self.serving.do(cmd, data)


class RolloutWorkers:
    """The learner's side of ``num_envs`` EpisodeRunners, wherever they run (processes or
    Ray actors), each stepped as soon as it answers.

    A worker that dies (the OOM killer, a solver crash, a lost node) is replaced and brought
    back to where it stood: the new one replays the worker's log (the last state fetched
    or restored, then the commands answered since), then gets the pending command again.
    Runners are deterministic, so the run goes on bit for bit; the learner calls
    :meth:`anchor` once per rollout so that a replay stays short.
    """

    def __init__(self, env_kwargs: dict[str, Any], sampler_kwargs: list[dict[str, Any]],
                 action_cost: float = 0.0):
        self.spawn_args = [(env_kwargs, kw, action_cost) for kw in sampler_kwargs]
        self.logs: list[list[tuple[str, Any]]] = [[] for _ in sampler_kwargs]
        self.pending: dict[int, tuple[str, Any]] = {}
        self.incarnations = [0] * len(sampler_kwargs)
        self.replacements = 0
        for i in range(len(sampler_kwargs)):
            self._start(i)

    def _start(self, i: int) -> None:
        """Start worker ``i`` (fresh runner)."""
        raise NotImplementedError

    def _send(self, i: int, cmd: str, data: Any) -> None:
        raise NotImplementedError

    def _recv(self, i: int) -> tuple[str, Any]:
        """Worker ``i``'s answer; :class:`WorkerLost` if it died."""
        raise NotImplementedError

    def _stop(self, i: int) -> None:
        raise NotImplementedError

    def call(self, cmd: str, data: list | None = None) -> list:
        for i in range(len(self.logs)):
            self.send(i, cmd, None if data is None else data[i])
        return [self.recv(i) for i in range(len(self.logs))]

    def anchor(self) -> None:
        """Fetch every worker's state: a replacement replays from here."""
        self.call("get_state")

    def send(self, i: int, cmd: str, data: Any = None) -> None:
        self.pending[i] = (cmd, data)
        self._send(i, cmd, data)

    def recv(self, i: int) -> Any:
        cmd, data = self.pending.pop(i)
        for lost in range(MAX_REPLACEMENTS + 1):
            try:
                status, out = self._recv(i)
                break
            except WorkerLost as exc:
                if lost == MAX_REPLACEMENTS:
                    raise RuntimeError(f"rollout worker {i} died {lost + 1} times on {cmd!r} "
                                       f"({exc}): giving up; resume with --resume") from None
                self._replace(i, exc)
                self._send(i, cmd, data)
        if status == "error":
            raise RuntimeError(f"worker {i} failed on {cmd!r}:\n{out}")
        if cmd == "get_state":
            self.logs[i] = [("set_state", out)]
        elif cmd == "set_state":
            self.logs[i] = [("set_state", data)]
        elif cmd in ("step", "reset"):
            self.logs[i].append((cmd, data))
        return out

    def _replace(self, i: int, why: WorkerLost) -> None:
        """A new worker ``i``, replayed to where the dead one stood."""
        self._stop(i)
        self.incarnations[i] += 1
        self.replacements += 1
        self._start(i)
        for cmd, data in self.logs[i]:
            self._send(i, cmd, data)
            status, out = self._recv(i)
            if status == "error":
                raise RuntimeError(f"worker {i}'s replacement failed replaying {cmd!r}:\n{out}")
        print(f"rollout worker {i} died ({why}); replaced, {len(self.logs[i])} commands "
              "replayed", file=sys.stderr)


class ProcessWorkers(RolloutWorkers):
    """Worker processes talking over pipes, like gymnasium's ``AsyncVectorEnv``."""

    def __init__(self, env_kwargs: dict[str, Any], sampler_kwargs: list[dict[str, Any]],
                 action_cost: float = 0.0):
        self.ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        self.remotes: dict[int, Any] = {}
        self.processes: dict[int, Any] = {}
        super().__init__(env_kwargs, sampler_kwargs, action_cost)

    def _start(self, i: int) -> None:
        parent, child = self.ctx.Pipe()
        serving = Serving(*self.spawn_args[i], kill_step(i, self.incarnations[i]))
        p = self.ctx.Process(target=_worker, args=(child, parent, serving), daemon=True)
        p.start()
        child.close()
        self.remotes[i], self.processes[i] = parent, p

    def _send(self, i: int, cmd: str, data: Any) -> None:
        try:
            self.remotes[i].send((cmd, data))
        except (BrokenPipeError, ConnectionResetError):
            pass  # a dead worker: _recv says so

    def _recv(self, i: int) -> tuple[str, Any]:
        try:
            return self.remotes[i].recv()
        except (EOFError, OSError):
            self.processes[i].join(timeout=5)  # its pipe can close before the OS reaps it
            raise WorkerLost(f"exit code {self.processes[i].exitcode}") from None

    def _stop(self, i: int) -> None:
        self.remotes[i].close()
        if self.processes[i].is_alive():
            self.processes[i].kill()
        self.processes[i].join(timeout=5)

    def ready(self, busy: set[int]) -> list[int]:
        """The busy workers whose answer (or death) has arrived; blocks until one has."""
        conns = {self.remotes[i]: i for i in busy}
        return sorted(conns[c] for c in mp.connection.wait(list(conns)))

    def close(self) -> None:
        for remote in self.remotes.values():
            try:
                remote.send(("close", None))
                remote.recv()
            except (BrokenPipeError, EOFError, OSError):
                pass
        for p in self.processes.values():
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


class RayWorkers(RolloutWorkers):
    """Ray actors, one per worker, each with one CPU: the learner stays in this process."""

    def __init__(self, address: str, env_kwargs: dict[str, Any],
                 sampler_kwargs: list[dict[str, Any]], action_cost: float = 0.0):
        from hierzoo.evaluation.ray_engine import connect

        self.ray = connect(address, len(sampler_kwargs))
        deadline = time.time() + 30  # a previous run's killed actors free theirs late
        while (free := self.ray.available_resources().get("CPU", 0)) < len(sampler_kwargs) \
                and time.time() < deadline:
            time.sleep(0.2)
        if free < len(sampler_kwargs):  # the actors would wait for CPUs forever
            raise RuntimeError(f"--ray {address}: {len(sampler_kwargs)} rollout actors need as "
                               f"many free CPUs, the cluster has {free:g}")
        self.remote = self.ray.remote(num_cpus=1, max_restarts=0)(RunnerActor)
        self.actors: dict[int, Any] = {}
        self.refs: dict[int, Any] = {}
        super().__init__(env_kwargs, sampler_kwargs, action_cost)

    def _start(self, i: int) -> None:
        self.actors[i] = self.remote.remote(*self.spawn_args[i],
                                            kill_step(i, self.incarnations[i]))

    def _send(self, i: int, cmd: str, data: Any) -> None:
        self.refs[i] = self.actors[i].do.remote(cmd, data)

    def _recv(self, i: int) -> tuple[str, Any]:
        try:
            status, out = self.ray.get(self.refs.pop(i))
        except self.ray.exceptions.RayActorError as exc:
            raise WorkerLost(type(exc).__name__) from None
        if isinstance(out, tuple):  # a step: Ray hands back read-only views of its store
            out = tuple(x.copy() if isinstance(x, np.ndarray) else x for x in out)
        return status, out

    def _stop(self, i: int) -> None:
        self.ray.kill(self.actors[i])

    def ready(self, busy: set[int]) -> list[int]:
        """The busy actors whose answer (or death) has arrived; blocks until one has."""
        refs = {self.refs[i]: i for i in busy}
        self.ray.wait(list(refs), num_returns=1)
        done, _ = self.ray.wait(list(refs), num_returns=len(refs), timeout=0)
        return sorted(refs[r] for r in done)

    def close(self) -> None:
        for actor in self.actors.values():
            self.ray.kill(actor)
        self.actors = {}


def stack(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    """The workers' (rows [N, A, D], mask [N, A]) as [envs * N, A, D] and [envs * N, A]."""
    rows = torch.as_tensor(np.concatenate([p[0] for p in pairs]))
    masks = torch.as_tensor(np.concatenate([p[1] for p in pairs]))
    return rows, masks


SCALARS = (
    "charts/episodic_return", "charts/episodic_length", "charts/survival", "charts/max_rho",
    "charts/vetoes", "charts/simulations_per_step", "charts/lines_out", "charts/do_nothing_frac",
    "charts/episodes", "charts/learning_rate", "charts/SPS", "charts/rollout_SPS",
    "losses/value_loss", "losses/policy_loss", "losses/entropy", "losses/old_approx_kl",
    "losses/approx_kl", "losses/clipfrac", "losses/explained_variance",
    "charts/val_survival", "charts/val_length", "charts/val_return", "charts/val_vetoes",
)


# ----- training -------------------------------------------------------------------------------
def train(args: Args, given: set[str] | None = None) -> Path:
    """Run (or resume) PPO; returns the path of the final checkpoint."""
    given = set(given or ())
    resumed = None
    if args.resume:
        resumed, args = load_training_checkpoint(Path(args.resume), args, given, RESUMABLE,
                                                  "train/ppo.py")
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
    make = ProcessWorkers if not args.ray else lambda *a, **k: RayWorkers(args.ray, *a, **k)
    envs = make(env_kwargs, [
        {"seed": args.seed, "index": i, "grid": args.grid, "max_steps": args.max_steps,
         "outage_frac": args.outage_frac, "pool": pool, "held_out": held_out}
        for i in range(args.num_envs)
    ], action_cost=args.action_cost)
    try:
        return _train(args, resumed, out, shield, envs, gen, batch_size, minibatch_size,
                      num_updates)
    finally:
        envs.close()


def _train(args: Args, resumed: dict | None, out: Path, shield: str, envs: RolloutWorkers,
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
        load_initial_weights(net, Path(args.init_from), args.mode, args.hidden, args.planners)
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

    logger = Logger(out, ["global_step", "update", *SCALARS],
                    global_step if resumed is not None else None)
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
    validate = Validator(args.grid, args.eval_episodes, args.mode, shield, args.budget)

    def act(i: int, t: int) -> None:
        """Store env i's planners' observations as their rollout step t and send the env
        their sampled actions (drawn in planner order from env i's generator)."""
        acts = []
        for c in range(i * n_pl, (i + 1) * n_pl):
            obs[t, c], masks[t, c], dones[t, c] = next_obs[c], next_mask[c], next_done[c]
            logits, values[t, c] = actor(next_obs[c].numpy(), next_mask[c].numpy())
            action, logprobs[t, c] = sample_action(logits, env_gens[i])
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
        logger.log({
            "global_step": global_step, "update": update,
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
          + (f"; {envs.replacements} dead rollout workers replaced" if envs.replacements else ""),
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
