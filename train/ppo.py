"""PPO for hierzoo's planner, in one readable file (after CleanRL's ``ppo.py``).

    python train/ppo.py --mode hierarchical --total-steps 90000 --action-cost 0.005 --out runs/hier
    python train/ppo.py --resume runs/hier            # continue a killed run, bit for bit
    python train/ppo.py --init-from runs/imitate --out runs/ft   # fine-tune imitated weights
    python train/ppo.py --planners 4 --out runs/zones4   # 4 zonal planners, shared weights
    tensorboard --logdir runs                         # charts/* and losses/*

PPO (clipped surrogate, GAE, entropy bonus) on :class:`hierzoo.planners.policy.RowPolicy`, with
rollouts from ``--num-envs`` AEC environments in worker processes. The choices (shield,
reward, action cost, episodes, several planners, resuming) are in docs/TRAINING.md.
"""

from __future__ import annotations

import warnings

warnings.filterwarnings("ignore", message="Numba cannot be loaded")

import random  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from contextlib import closing  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from grid2op.Reward import BaseReward, L2RPNReward  # noqa: E402
from torch import nn, optim  # noqa: E402
from tqdm import tqdm  # noqa: E402

from hierzoo.evaluation.training_episodes import (  # noqa: E402
    SPLIT,
    training_pool,
)
from hierzoo.grid.grids import available_grids  # noqa: E402
from hierzoo.grid.rewards import MarginReward  # noqa: E402
from hierzoo.planners.policy import (  # noqa: E402
    DEPLOYMENT_KEYS,
    RUN_CHECKPOINT,
    CheckpointError,
    RowPolicy,
    checkpoint_file,
    save_checkpoint,
)
from hierzoo.shields import SHIELDS  # noqa: E402
from hierzoo.training import cli  # noqa: E402
from hierzoo.training.checkpoints import (  # noqa: E402
    check_replay,
    code_version,
    load_initial_weights,
    load_training_checkpoint,
    new_run_dir,
    rng_states,
    sampling_generators,
    set_rng_states,
)
from hierzoo.training.collector import RolloutActor, Rollouts, sample_action  # noqa: E402
from hierzoo.training.logging import Logger  # noqa: E402
from hierzoo.training.validation import Validator  # noqa: E402
from hierzoo.workers import RayError, connect  # noqa: E402

CHECKPOINT = RUN_CHECKPOINT
#: Flags that may differ between a run and its resumption; every other one must match.
RESUMABLE = frozenset({"total_steps", "save_every", "out", "resume", "progress", "stop_after",
                       "ray", "eval_every", "eval_episodes", "task_timeout"})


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
    """seconds a rollout worker may take per command before it is replaced (0: no limit)"""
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
    """torch CPU threads of the PPO epochs (rollouts use 1); reproducible for a fixed value"""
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
    if args.task_timeout < 0:
        return f"--task-timeout must be >= 0 seconds (0: no limit), not {args.task_timeout}"
    if args.grid not in available_grids():
        return f"--grid {args.grid!r} is not bundled: use one of {', '.join(available_grids())}"
    if args.shield != "auto" and args.shield not in SHIELDS:
        return f"--shield must be auto or one of {', '.join(SHIELDS)}, not {args.shield!r}"
    for name in ("num_envs", "num_steps", "total_steps", "planners", "num_minibatches",
                 "save_every", "budget", "hidden", "max_steps", "update_epochs", "eval_episodes"):
        if getattr(args, name) < 1:
            return f"--{name.replace('_', '-')} must be >= 1, not {getattr(args, name)}"
    if args.eval_every < 0:
        return f"--eval-every must be >= 0 (0: never), not {args.eval_every}"
    if not 0 <= args.outage_frac <= 1:
        return f"--outage-frac must be in [0, 1], not {args.outage_frac}"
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


def stack(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[torch.Tensor, torch.Tensor]:
    """The workers' (rows [N, A, D], mask [N, A]) as [envs * N, A, D] and [envs * N, A]."""
    rows = torch.as_tensor(np.concatenate([p[0] for p in pairs]))
    masks = torch.as_tensor(np.concatenate([p[1] for p in pairs]))
    return rows, masks


#: The logged scalars, in progress.csv's column order.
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
    if args.ray:  # a cluster that is not there: one line, and no --out left behind
        connect(args.ray, args.num_envs)
    # a resume writes into its own run's directory, or into one holding no run (--out)
    own = resumed is not None and Path(args.out).resolve() == checkpoint_file(Path(args.resume)).parent.resolve()
    out = new_run_dir(Path(args.out), own, (CHECKPOINT,))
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

    # Environments: num_envs EpisodeRunners in supervised workers (processes or Ray actors).
    pool, held_out = training_pool(args.grid)
    env_kwargs = {"grid": args.grid, "mode": args.mode, "shield": shield,
                  "max_steps": args.max_steps, "budget": args.budget, "locked_outages": True}
    if args.planners > 1:
        env_kwargs.update(planners=args.planners, zones="auto")
    if REWARDS[args.reward] is not None:
        env_kwargs["reward_class"] = REWARDS[args.reward]
    workers = Rollouts(env_kwargs, [
        {"seed": args.seed, "index": i, "grid": args.grid, "max_steps": args.max_steps,
         "outage_frac": args.outage_frac, "pool": pool, "held_out": held_out}
        for i in range(args.num_envs)
    ], action_cost=args.action_cost, ray=args.ray or None, task_timeout=args.task_timeout or None)
    with closing(workers) as envs:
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
        inherited = {k: resumed[k] for k in DEPLOYMENT_KEYS if k in resumed} if resumed else {}
        if resumed is None and args.init_from:
            inherited = load_initial_weights(net, Path(args.init_from), args.mode, args.hidden,
                                             n_pl)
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
            check_replay(resumed, next_obs, next_mask, args.resume, version)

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
        bar = tqdm(total=num_updates * env_batch, initial=global_step, unit="step",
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
                **inherited,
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
            frac = (1.0 - (update - 1) / num_updates) if args.anneal_lr else 1.0
            lr = args.learning_rate * frac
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
                        next_obs[c] = torch.from_numpy(rows[j])
                        next_mask[c] = torch.from_numpy(mask[j])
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
            b_obs = obs.reshape(batch_size, n_act, row_dim)
            b_masks = masks.reshape(batch_size, n_act)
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
                        clipped = (ratio - 1.0).abs() > args.clip_coef
                        clipfracs.append(clipped.float().mean().item())
                    mb_adv = b_advantages[mb]
                    if args.norm_adv:
                        mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                    pg_loss1 = -mb_adv * ratio
                    pg_loss2 = -mb_adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
                    pg_loss = torch.max(pg_loss1, pg_loss2).mean()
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

            lengths = sum(e["length"] for e in finished)
            sims = (sum(e["simulations"] for e in finished) / max(lengths, 1)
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
        validate.close()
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
    except (CheckpointError, RayError) as exc:
        print(f"ppo.py: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
