"""Episode traces: what every planner chose, what the shield decided and what the grid did.

A trace is one JSON-lines file per episode (data only: loading it parses JSON, runs no
code). Line 1 is the header (``{"schema": "hierzoo-trace", "version": 1, ...}``: the
episode's identity, the grid's line names, substations and grid2op's own ``grid_layout``),
then one ``"step"`` line per grid step, then an ``"end"`` line (failure mode, the line that
tripped first, the episode's record). A file without its end line is truncated.

Each step line holds, per planner, its choice (an intent name or a flat index; for a
learned planner its top choices with their probabilities), the grounded proposal (kind,
target, predicted max ρ, power flows spent), the shield's verdict (accept / veto /
replace, its reason), the executed action in grid2op's own words, and after the step
ρ, status and overflow timers of every line and the reward. :class:`EpisodeTracer` only
reads: a traced episode gives the same record as an untraced one (``wall_s`` aside).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hierzoo.actions.intents import INTENTS, kind_of
from hierzoo.atomic import atomic_write_text
from hierzoo.cycle import SHIELD_ACTIONS, Decision

SCHEMA = "hierzoo-trace"
VERSION = 1
#: Learned planners' choices kept per step, most likely first.
TOP_CHOICES = 3
SUFFIX = ".trace.jsonl"


class TraceError(ValueError):
    """A file that is not a complete hierzoo trace of this schema version."""


def trace_name(controller: str, scenario: str, episode: int) -> str:
    """The trace file's name of one episode (one directory holds many controllers)."""
    return f"{controller}__{scenario}__ep{episode:04d}{SUFFIX}"


def _rho(value: float | None) -> float | None:
    """A JSON-safe ρ (None for a failed or missing prediction: inf, NOT_PREDICTED)."""
    ok = value is not None and math.isfinite(value) and value >= 0
    return round(float(value), 5) if ok else None


def policy_choices(planner: Any, view: dict[str, np.ndarray], mode: str) -> list[list[Any]]:
    """A learned planner's :data:`TOP_CHOICES` most likely legal choices and their
    probabilities under its network (``[]`` for a scripted planner)."""
    net = getattr(planner, "net", None)
    if net is None:
        return []
    import torch

    from hierzoo.planners.policy import act_mask

    with torch.no_grad():
        mask = act_mask(view, getattr(planner, "act_above", None)).unsqueeze(0)
        logits = net(torch.as_tensor(view["observation"]).unsqueeze(0), mask)[0][0]
        probs = torch.softmax(logits, -1).numpy()
    legal = [int(k) for k in np.argsort(-probs, kind="stable") if mask[0, k]][:TOP_CHOICES]
    return [[INTENTS[k] if mode == "hierarchical" else k, round(float(probs[k]), 4)]
            for k in legal]


def acting_substations(grid_env: Any, action: Any) -> list[int]:
    """Substations the action touches: its switched lines' ends, its buses, its generators."""
    cls = type(grid_env)
    lines, subs = action.get_topological_impact()
    touched = set(np.flatnonzero(subs).tolist())
    for line in np.flatnonzero(lines):
        touched |= {int(cls.line_or_to_subid[line]), int(cls.line_ex_to_subid[line])}
    touched |= {int(cls.gen_to_subid[g]) for g in np.flatnonzero(action.redispatch)}
    return sorted(int(s) for s in touched)


class EpisodeTracer:
    """Writes one episode's trace (and, with ``grid2op_dir``, grid2op's EpisodeData of it).

    :func:`hierzoo.evaluation.episodes.run_episode` calls :meth:`start` after the reset,
    :meth:`before_grid_step` from the decision cycle, :meth:`after_step` after each grid
    step; :meth:`finish` writes the file (a temporary file renamed: never half a trace)."""

    def __init__(self, path: Path, grid2op_dir: Path | None = None):
        self.path, self.grid2op_dir = Path(path), grid2op_dir
        self.lines: list[str] = []
        self._pending: dict[str, Any] = {}
        self._first_trip: dict[str, Any] | None = None
        self._episode: Any = None

    def start(self, env: Any, planner: Any, record: dict[str, Any]) -> None:
        grid, obs = env.grid_env, env.grid_observation
        cls = type(grid)
        self.env, self.planner = env, planner
        self._flows = planner.simulations
        layout = grid.grid_layout or {}
        header = {
            "schema": SCHEMA, "version": VERSION,
            **{k: record[k] for k in ("controller", "scenario", "grid", "episode", "seed",
                                      "chronic", "start", "outage_line", "max_steps")},
            "mode": env.cycle.mode, "shield": env.shield.name, "planners": env.planners,
            "zones": [int(z) for z in env.zones],
            "line_names": [str(n) for n in cls.name_line],
            "sub_names": [str(n) for n in cls.name_sub],
            "line_or_sub": [int(s) for s in cls.line_or_to_subid],
            "line_ex_sub": [int(s) for s in cls.line_ex_to_subid],
            "grid_layout": {str(k): [float(x), float(y)] for k, (x, y) in layout.items()},
            "initial": self._state(obs),
        }
        self.lines.append(json.dumps(header))
        if self.grid2op_dir is not None:
            from hierzoo.evaluation.grid2op_episode import EpisodeWriter

            self._episode = EpisodeWriter(grid, obs, self.grid2op_dir, self.path.name.removesuffix(SUFFIX))

    def before_grid_step(self, raw: Any, decision: Decision) -> None:
        """The cycle's decision, read while the observation it was made on is live."""
        mode = raw.cycle.mode
        planners = []
        for agent, choice in decision.choices.items():
            entry: dict[str, Any] = {"agent": agent,
                                     "choice": INTENTS[choice] if mode == "hierarchical" else choice}
            top = policy_choices(self.planner, raw.observe(agent), mode)
            if top:
                entry["top"] = top
            planners.append(entry)
        p, v = decision.proposal, decision.verdict
        predicted = p.prediction.max_rho if p.prediction is not None else v.proposal_rho
        action = decision.action
        self._action = action
        self._pending = {
            "planners": planners,
            "proposal": {"kind": p.kind, "target": int(p.target), "predicted_rho": _rho(predicted),
                         "flows": int(p.simulations), "merge_skipped": int(p.skipped)},
            "verdict": {"decision": SHIELD_ACTIONS[decision.code], "reason": v.reason,
                        "failure": decision.failure, "executed_rho": _rho(v.executed_rho),
                        "flows": int(v.simulations),
                        "n1_violations": int(v.contingencies_violated)},
            "action": {"kind": kind_of(action), "substations": acting_substations(raw.grid_env, action),
                       "text": str(action).strip()},
        }

    def after_step(self, env: Any, info: dict[str, float]) -> None:
        flows = self.planner.simulations
        game_over = bool(info["game_over"])
        disc = env.last_grid_info.get("disc_lines")
        tripped = [int(i) for i in np.flatnonzero(np.asarray(disc) >= 0)] if disc is not None else []
        if tripped and self._first_trip is None:
            first = min(tripped, key=lambda i: (int(disc[i]), i))
            self._first_trip = {"line": first, "name": str(type(env.grid_env).name_line[first]),
                                "step": env.steps}
        step = {"type": "step", "step": env.steps, **self._pending,
                "planner_flows": int(flows - self._flows),
                "reward": round(float(env.rewards["shield_0"]), 6), "game_over": game_over,
                "tripped": tripped, **self._state(env.grid_observation, game_over)}
        self._flows = flows
        self.lines.append(json.dumps(step))
        if self._episode is not None:
            self._episode.step(self._action, env.grid_observation, env.rewards["shield_0"],
                               env.last_grid_info)

    @staticmethod
    def _state(obs: Any, game_over: bool = False) -> dict[str, Any]:
        if game_over:  # grid2op's observation after a game over holds no flows
            return {"max_rho": None, "rho": None, "line_status": None, "overflow": None}
        rho = np.round(obs.rho.astype(float), 4)
        return {"max_rho": float(rho.max()), "rho": rho.tolist(),
                "line_status": obs.line_status.astype(int).tolist(),
                "overflow": obs.timestep_overflow.astype(int).tolist()}

    def finish(self, record: dict[str, Any]) -> Path:
        """Write the end line and the file; returns its path."""
        if not self.lines:  # the reset failed (an infeasible case): nothing was played
            self.lines.append(json.dumps({"schema": SCHEMA, "version": VERSION,
                                          **{k: record[k] for k in ("controller", "scenario",
                                                                    "grid", "episode", "seed")}}))
        end = {"type": "end", "failure_mode": record["failure_mode"],
               "first_trip": self._first_trip, "steps": record["steps"],
               "record": {k: v for k, v in record.items() if k != "wall_s"}}
        self.lines.append(json.dumps(end))
        text = "\n".join(self.lines) + "\n"
        atomic_write_text(self.path, text)
        if self._episode is not None:
            self._episode.finish(self.env.grid_env, record)
        return self.path


# ----- reading ---------------------------------------------------------------------------------
def load_trace(path: str | os.PathLike) -> dict[str, Any]:
    """``{"header", "steps", "end"}`` of a trace file; a file that is not a complete trace of
    this version is one :class:`TraceError` line naming the problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TraceError(f"{path}: not a hierzoo trace (not UTF-8 JSON lines)") from None
    except OSError as exc:
        raise TraceError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    rows = text.splitlines()
    try:
        header = json.loads(rows[0]) if rows else None
    except json.JSONDecodeError:
        header = None
    if not isinstance(header, dict) or header.get("schema") != SCHEMA:
        raise TraceError(f"{path}: not a hierzoo trace (its first line is no {SCHEMA!r} "
                         "header); traces are written by eval/evaluate.py --trace DIR")
    if header.get("version") != VERSION:
        raise TraceError(f"{path}: trace schema version {header.get('version')!r}, this "
                         f"hierzoo reads version {VERSION}: trace the episodes again")
    steps: list[dict[str, Any]] = []
    for number, row in enumerate(rows[1:], start=2):
        try:
            item = json.loads(row)
        except json.JSONDecodeError:
            raise TraceError(f"{path}: line {number} is not JSON (a truncated trace?): "
                             "trace the episode again") from None
        if not isinstance(item, dict) or item.get("type") not in ("step", "end"):
            raise TraceError(f"{path}: line {number} is neither a step nor the end line")
        if item["type"] == "end":
            if number != len(rows):
                raise TraceError(f"{path}: lines after the end line (line {number})")
            return {"header": header, "steps": steps, "end": item}
        steps.append(item)
    raise TraceError(f"{path}: truncated trace (no end line after {len(steps)} steps): "
                     "trace the episode again")


def load_traces(paths: Sequence[str | os.PathLike]) -> list[dict[str, Any]]:
    """Every trace in ``paths`` (files, or directories searched for ``*.trace.jsonl``)."""
    files: list[Path] = []
    for p in map(Path, paths):
        files.extend(sorted(p.glob(f"*{SUFFIX}")) if p.is_dir() else [p])
    return [load_trace(f) for f in files]


# ----- tracing a run --------------------------------------------------------------------------
class TraceMismatchError(RuntimeError):
    """A traced replay gave another record than the run: the controller is not reproducible."""


def trace_tasks(tasks: Sequence[Any], records: Sequence[dict[str, Any]], directory: Path,
                grid2op: bool = True) -> list[Path]:
    """Trace the episodes of ``tasks`` (the run's, ``(spec, scenario, index, seed, steps)``)
    by playing each again here, seeded as in the run, and check each replay's record equals
    the run's (``wall_s`` aside): runs on any worker count or on Ray are traced alike, and a
    trace always shows the episode its record describes. Writes ``DIR/*.trace.jsonl`` and,
    with ``grid2op``, ``DIR/grid2op/<controller>__<scenario>/<episode>/`` (EpisodeData)."""
    import hierzoo
    from hierzoo.evaluation.episodes import init_worker, run_episode
    from hierzoo.evaluation.scenarios import get_scenario

    init_worker()
    by_episode = {(r["controller"], r["scenario"], r["episode"]): r for r in records}
    envs: dict[tuple[Any, str, int], tuple[Any, Any, Any]] = {}
    paths = []
    try:
        for task in tasks:
            spec, scen_name, index, seed, steps = tuple(task)[:5]
            if (spec, scen_name, steps) not in envs:
                scenario = get_scenario(scen_name)
                env = hierzoo.raw_env(**{**scenario.env_kwargs(), **spec.env_kwargs(),
                                         "max_steps": steps})
                envs[spec, scen_name, steps] = (env, spec.make_planner(), scenario)
            env, planner, scenario = envs[spec, scen_name, steps]
            name = trace_name(spec.name, scen_name, index)
            g2op = directory / "grid2op" / f"{spec.name}__{scen_name}" if grid2op else None
            tracer = EpisodeTracer(directory / name, g2op)
            record = run_episode(env, planner, scenario, scenario.episodes[index], seed,
                                 spec.name, steps, tracer=tracer)
            played = by_episode[spec.name, scen_name, index]
            differ = sorted(k for k in record if k != "wall_s" and record[k] != played.get(k))
            if differ:
                raise TraceMismatchError(
                    f"{spec.name} on {scen_name} episode {index}: the traced replay differs "
                    f"from the run in {', '.join(differ)}; the controller is not reproducible")
            paths.append(tracer.finish(record))
    finally:
        for env, _, _ in envs.values():
            env.close()
    return paths


def trace_reference(directory: Path, results: Path) -> str:
    """How a results file names its trace directory: relative to the file when it can."""
    directory, base = Path(directory).resolve(), Path(results).resolve().parent
    try:
        return str(directory.relative_to(base))
    except ValueError:
        return str(directory)


def traces_of(results: Path, document: dict[str, Any]) -> Path | None:
    """The trace directory a results document names (None: the run was not traced)."""
    ref = document.get("traces")
    return None if ref is None else (Path(results).parent / ref)
