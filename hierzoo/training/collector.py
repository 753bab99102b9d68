"""The training collector: where episodes start, one env played cycle by cycle, its workers.

- :class:`EpisodeSampler` draws each training episode's reset (chronic, start and, for a
  fraction of episodes, a locked outage from the training pool of the committed stress
  cases), never at a point the evaluation reserves
  (:func:`hierzoo.evaluation.scenarios.training_start_allowed`).
- :class:`EpisodeRunner` is one AEC env in a worker: it plays whole cycles (the planners'
  actions, the shield following its one-hot mask, the grid's step), shapes the reward
  (``action_cost`` reward maxima off every step whose executed action changes the grid),
  starts episodes and replays one on resume.
- :class:`Rollouts` is the learner's side of ``num_envs`` runners on a
  :class:`hierzoo.workers.WorkerPool` (processes or Ray actors), each stepped as soon as it
  answers; a worker that dies or hangs is replaced and replayed to where it stood.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hierzoo.actions.features import KIND_INDEX
from hierzoo.cycle import play_cycle
from hierzoo.evaluation.scenarios import CASE14, training_start_allowed
from hierzoo.workers import WorkerPool

if TYPE_CHECKING:
    from hierzoo.planners.policy import RowPolicy

DO_NOTHING = float(KIND_INDEX["do_nothing"])
#: Pool outage episodes start this many steps (at most, at least 1) off the pool case.
START_JITTER = 24


def start_allowed(grid: str, chronic: int, start: int) -> bool:
    """May a training episode start at (chronic, start)? The evaluation's points are not.

    case14 is split by hierzoo.evaluation.scenarios; other grids have no reserved points here
    (they are the evaluation's zero-shot grids: training on them is the user's own experiment).
    """
    if grid != CASE14:
        return start >= 1
    return start >= 1 and training_start_allowed(chronic, start, grid)


class EpisodeSampler:
    """Draws each episode's reset (seed and options) from its own seeded generator."""

    def __init__(self, seed: int, index: int, grid: str, n_chronics: int, chronic_len: int,
                 n_line: int, max_steps: int, outage_frac: float, pool: list[dict],
                 held_out: set[tuple[int, int, int]]):
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
        self.grid = grid
        self.n_chronics, self.n_line, self.outage_frac = n_chronics, n_line, outage_frac
        self.last_start = max(chronic_len - max_steps, 1)  # grid2op wants "init ts" >= 1
        self.pool, self.held_out = pool, held_out

    def _start(self, chronic: int, around: int | None = None) -> int:
        while True:
            if around is None:
                start = int(self.rng.integers(1, self.last_start + 1))
            else:
                shift = int(self.rng.integers(1, START_JITTER + 1)) * int(self.rng.choice([-1, 1]))
                start = int(np.clip(around + shift, 1, self.last_start))
            if start_allowed(self.grid, chronic, start):
                return start

    def sample(self) -> dict[str, Any]:
        rng, lines = self.rng, []
        if rng.random() < self.outage_frac:
            if self.pool:
                case = self.pool[int(rng.integers(len(self.pool)))]
                chronic, lines = case["chronic_index"], [case["line"]]
                start = self._start(chronic, around=case["start"])
            else:
                chronic = int(rng.integers(self.n_chronics))
                lines = [int(rng.integers(self.n_line))]
                start = self._start(chronic)
        else:
            chronic = int(rng.integers(self.n_chronics))
            start = self._start(chronic)
        assert not lines or (chronic, start, lines[0]) not in self.held_out
        options = {"time serie id": chronic, "init ts": start, "outage_lines": lines}
        return {"seed": int(rng.integers(2**31 - 1)), "options": options}

    def state(self) -> dict:
        return self.rng.bit_generator.state

    def set_state(self, state: dict) -> None:
        self.rng.bit_generator.state = state


class EpisodeRunner:
    """One AEC env in a worker: plays whole cycles, starts episodes, replays one on resume."""

    def __init__(self, env_kwargs: dict[str, Any], sampler_kwargs: dict[str, Any],
                 action_cost: float = 0.0):
        import hierzoo  # workers import grid2op themselves

        self.env = hierzoo.env(**env_kwargs)
        grid_env = self.env.unwrapped.grid_env  # chronics in memory (hierzoo.grid.chronics)
        self.sampler = self.new_sampler(sampler_kwargs)
        self.reward_max = float(grid_env.reward_range[1]) or 1.0
        self.action_cost = action_cost
        self.spec: dict[str, Any] = {}
        self.actions: list[int | list[int]] = []
        self.agents = list(self.env.unwrapped.planners)

    def new_sampler(self, sampler_kwargs: dict[str, Any]) -> EpisodeSampler:
        """A sampler of this env's episodes (PPO keeps one per worker, imitation draws a new
        one per episode)."""
        grid_env = self.env.unwrapped.grid_env
        return EpisodeSampler(n_chronics=len(grid_env.chronics_handler.real_data.subpaths),
                              chronic_len=int(grid_env.chronics_handler.max_timestep()),
                              n_line=int(grid_env.n_line), **sampler_kwargs)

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


# ----- the runner in a worker (the pool's initializer and task) -------------------------------
_RUNNER: EpisodeRunner | None = None


def start_runner(env_kwargs: dict[str, Any], action_cost: float,
                 sampler_kwargs: dict[str, Any]) -> None:
    """The pool's initializer: this worker's runner."""
    global _RUNNER
    import torch

    torch.set_num_threads(1)
    _RUNNER = EpisodeRunner(env_kwargs, sampler_kwargs, action_cost)


def run_command(command: tuple[str, Any]) -> Any:
    """The pool's task: one command of the learner to this worker's runner."""
    cmd, data = command
    runner = _RUNNER
    assert runner is not None, "start_runner runs first"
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


class Rollouts:
    """The learner's side of ``len(sampler_kwargs)`` runners, one per pool worker.

    A worker that dies (the OOM killer, a solver crash, a lost node) or misses the
    ``task_timeout`` is replaced and brought back to where it stood: the new one replays the
    last state fetched or restored, then the commands answered since, then gets the pending
    command again. Runners are deterministic, so the run goes on bit for bit; the learner
    calls :meth:`anchor` once per rollout so that a replay stays short.
    """

    def __init__(self, env_kwargs: dict[str, Any], sampler_kwargs: Sequence[dict[str, Any]],
                 action_cost: float = 0.0, ray: str | None = None,
                 task_timeout: float | None = None) -> None:
        self.pool = WorkerPool(run_command, initializer=start_runner,
                               initargs=(env_kwargs, action_cost),
                               slot_initargs=[(kw,) for kw in sampler_kwargs], ray=ray,
                               task_timeout=task_timeout)
        self.size = len(sampler_kwargs)
        self.pending: dict[int, tuple[str, Any]] = {}

    @property
    def replacements(self) -> int:
        """Workers replaced (dead or hung) over the run."""
        return self.pool.retries + self.pool.timeouts

    def send(self, i: int, cmd: str, data: Any = None) -> None:
        self.pending[i] = (cmd, data)
        self.pool.submit(i, (cmd, data))

    def ready(self, busy: set[int]) -> list[int]:
        """The busy workers whose answer (or death, or missed deadline) has come."""
        return self.pool.ready(sorted(busy))

    def recv(self, i: int) -> Any:
        cmd, data = self.pending.pop(i)
        out = self.pool.result(i, label=lambda c: repr(c[0]))
        if cmd == "get_state":
            self.pool.rebase(i, ("set_state", out))
        elif cmd == "set_state":
            self.pool.rebase(i, ("set_state", data))
        return out

    def call(self, cmd: str, data: list | None = None) -> list:
        for i in range(self.size):
            self.send(i, cmd, None if data is None else data[i])
        return [self.recv(i) for i in range(self.size)]

    def anchor(self) -> None:
        """Fetch every worker's state: a replacement replays from here."""
        self.call("get_state")

    def close(self) -> None:
        self.pool.close()


# ----- the rollout's numpy forward (train/ppo.py) ---------------------------------------------
class RolloutActor:
    """RowPolicy's forward for one env in numpy, for the rollout's batch-of-one inference.

    ``train/ppo.py``'s rollouts use it: on a batch of one, torch's per-op dispatch (about 20
    small ops) costs more than the arithmetic; this is ~4x cheaper per step, which the
    workers sharing the learner's cores get back. The weights are copied from the network
    after every update; the PPO epochs recompute log-probabilities with torch (equal up to
    float rounding).
    """

    def __init__(self, net: RowPolicy) -> None:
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


def sample_action(logits: np.ndarray, rng: np.random.Generator) -> tuple[int, float]:
    """An action drawn from softmax(logits) and its log-probability."""
    z = logits.astype(np.float64) - logits.max()
    logp = z - np.log(np.exp(z).sum())
    p = np.exp(logp)
    action = int(np.searchsorted(np.cumsum(p), rng.random() * p.sum(), side="right"))
    action = min(action, len(logits) - 1)
    return action, float(logp[action])
