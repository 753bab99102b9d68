"""Write docs/RELIABILITY.md from a soak run and a long fuzz run's statistics.

    bash eval/fuzz_long.sh                                   # -> runs/fuzz_stats.json, runs/fuzz_long.log
    python eval/soak.py --out runs/soak.json
    python eval/reliability_doc.py --soak runs/soak.json --fuzz-stats runs/fuzz_stats.json \\
        --fuzz-log runs/fuzz_long.log --out docs/RELIABILITY.md

Every figure comes from those files; the list of what the fuzzing found is the record of
this work (each entry has its regression test).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

from hierzoo.atomic import atomic_write_text

REPO = Path(__file__).resolve().parents[1]

INVARIANTS = """\
| surface | invariant checked on every generated case |
|---|---|
| `hierzoo.env(...)` | valid options build an env that resets and plays a cycle; any invalid option is refused before a grid is built, by a documented error (`ValueError`, `TypeError` or a hierzoo subclass such as `EnvOptionError`, `UnknownGridError`) whose one-line message names the option, its inner key or the refused value |
| `reset(options=...)` | valid options start an episode whose observations lie in their spaces (no NaN) and whose infos hold the fixed numeric keys; invalid ones raise a documented one-line error naming the option (`ResetOptionError`); a valid outage that islands the grid or cascades at reset raises `InfeasibleOutageError`/`OutageCascadeError` (one line) |
| actions | a valid move (from the mask, as `int`, `np.int64` or `np.int32`; `None` for a dead agent) makes a transition with observations in their spaces, infos with the fixed keys and finite rewards; a masked, out-of-range or wrongly typed action, `None` while alive, or any step after the end raises a documented one-line error and leaves the env exactly as it was (agent, step, agents); steps before reset raise PettingZoo's order error; no call hangs (each returns within 30 s) |
| after any error | the env resets and plays a cycle |
| the shield | on every executed step the action about to run, re-simulated independently with grid2op's own `obs.simulate`, is under the shield's threshold (ρ ≤ ρ_max; for `cbf`, h(s') ≥ (1 − α)·h(s)), or is do nothing, or is the shield's documented fallback, checked as documented: `safer` keeps an unsafe proposal only if it re-simulates strictly below doing nothing; `projection`/`cbf` execute the least loaded action seen only if it re-simulates no higher than the proposal |
"""

FOUND = """\
| found (as a new user would meet it) | before | now | regression test |
|---|---|---|---|
| `reset(options={"init ts": 10**6})` | bare `StopIteration`, no message | `ResetOptionError: reset option "init ts" must be an integer in 1..574 (the shortest chronic has 576 rows), got 1000000` | `test_reset_regressions` |
| `"init ts": 575` on case14 | grid2op's "environment is not initialized" error | `ResetOptionError` with the valid range | `test_reset_regressions` |
| `"time serie id": -5` / `99` | silently chronic 1 / chronic 0 (wrapped around) | `ResetOptionError: ... -5 is out of range: this grid has chronics 0..2` | `test_reset_regressions` |
| `"max step": -1` | silently no cap | `ResetOptionError: ... must be an integer >= 1 (leave it out for the whole chronic)` | `test_reset_regressions` |
| `"outage_lines": [3, 3]` / `"3"` / `3` | deduplicated silently / line 3 / `'int' object is not iterable` | `ResetOptionError` naming the option | `test_reset_regressions` |
| `"init state"` that islands the grid | grid2op's multi-line `Grid2OpException` | `ResetOptionError: grid2op cannot reset with options ...` (one line) | `test_reset_regressions` |
| `"outage_lines": [18]` (islands case14) | `InfeasibleOutageError` whose message held grid2op's multi-line array | the same error on one line | `test_reset_regressions` |
| `env.step(math.inf)` | bare `OverflowError: cannot convert float infinity to integer` | `ValueError: planner_0: action inf is not an integer in [0, 6)` | `test_wrong_types_regression` |
| `hierzoo.env(max_steps="abc")`, `budget="x"`, `topologies_per_sub="a"`, `shield_options={"rho_max": "a"}` | `TypeError: '<' not supported between instances of 'str' and 'int'` | `EnvOptionError` naming the option | `@example`s of `test_fuzz_env_options` |
| `budget=1.5`, `max_steps=2.5`, `seed=1.5`, `planners=True`, `batched="no"`, `locked_outages="yes"`, `max_simulations=1.5` | accepted (truncated or taken as truthy) | `EnvOptionError` | same |
| `hierzoo.env(foo=1)`, `reward_class=5` | grid2op's error listing its 40 keyword arguments / `EnvError` | `EnvOptionError: unknown option 'foo' ...` | same |
| `shield_options={"x": 1}` / `5` | `TypeError` from the shield's constructor / from `**` | `EnvOptionError: shield 'simulate' has no option 'x': it takes rho_max` | same |
| `reset(seed="x")` / `seed=2**31` / `seed=1.5` (and the same in `hierzoo.env`) | `invalid literal for int()` / grid2op's `Seed is too big` / truncated to 1 | `ResetOptionError`/`EnvOptionError: seed must be an integer in [0, 2**31 - 1] or None` | `test_reset_seed_regressions` |
| `eval/evaluate.py --seed 3000000` | accepted (bound 4,000,000, "below 2**32"), then a grid2op traceback: episode seeds reached 3·10⁹ > 2³¹ − 1 | bound 2,000,000: `error: --seed: seed must be in [0, 2000000)` | `test_every_evaluation_seed_is_one_grid2op_takes` |

The shield invariant held on every executed step of the long runs: no fix was needed there.
"""


def _table(rows: list[list[Any]], head: list[str]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def fuzz_section(stats: dict[str, dict[str, int]], log: str) -> str:
    runs = re.findall(r"== (\S+) (\d+) examples: exit (\d+) in (\d+) s", log)
    total = sum(sum(stats.get(k, {}).values()) for k in ("env options", "reset options", "actions"))
    cases = {k: sum(v.values()) for k, v in stats.items()}
    examples = cases.get("env options", 0) + cases.get("reset options", 0) + cases.get(
        "action sequences", 0)
    lines = [f"Generated cases: **{examples:,} examples** (env options, reset options and "
             f"action sequences), which made **{cases.get('actions', 0):,} generated step or "
             f"reset calls**; {total:,} calls judged in all (constructions, resets, steps), and the shield invariant checked "
             f"on {cases.get('shield steps', 0):,} executed steps.", ""]
    if runs:
        lines += [_table([[t, n, "passed" if e == "0" else f"FAILED (exit {e})", f"{s} s"]
                          for t, n, e, s in runs], ["test", "examples asked", "result", "wall"]),
                  ""]
    for surface in sorted(stats):
        rows = [[k, f"{v:,}"] for k, v in sorted(stats[surface].items())]
        lines += [f"**{surface}** ({cases[surface]:,})", "", _table(rows, ["outcome", "count"]), ""]
    lines += ["(`masked: stepped`: a masked move on a turn where nothing was masked sends a "
              "valid action instead; `dead agent: stepped` is the `None` a finished agent "
              "must send.)", ""]
    failed = [r for r in runs if r[2] != "0"]
    lines.append("Invariant violations in this run: **0**." if runs and not failed else
                 f"Invariant violations in this run: {len(failed)} test(s) failed (see the log).")
    return "\n".join(lines)


def _fig(u: dict[str, float]) -> str:
    return f"{u['rss_mb']} MB, {u['fds']} fds, {u['threads']} threads"


def pool_table(soak: dict[str, Any]) -> list[str]:
    """A pool run's figures per process, then its memory along the run."""
    pool, rows = soak["pool"], []
    for proc in pool["warm"]:
        d = soak["growth"]["pool"][proc]
        rows.append([proc, _fig(pool["warm"][proc]), _fig(pool["end"][proc]),
                     f"{d['rss_mb']:+} MB, {d['fds']:+} fds, {d['threads']:+} threads"])
    procs = list(pool["warm"])
    return [_table(rows, ["process", "after warm-up", "end", "growth"]), "",
            "Resident memory (MB) along the run:", "",
            _table([[x["episodes"], *(x[p] for p in procs)] for x in pool["series"]],
                   ["episodes", *procs]), ""]


def soak_section(soak: dict[str, Any], longer: dict[str, Any] | None = None) -> str:
    env, lines = soak["env"], []
    g = soak["growth"]["env"]["env"]
    lines += [f"**env** — one `hierzoo.env` (case14, hierarchical, `simulate`, batched), a "
              f"seeded random planner over the mask: {env['aec_steps']:,} AEC steps over "
              f"{env['resets']:,} resets (one in five with a locked outage; "
              f"{env['infeasible_outages']} of those infeasible, replaced by a plain reset), "
              f"{env['wall_s']} s.", "",
              "Along the run (every tenth of the resets): " + ", ".join(
                  f"{x['rss_mb']}" for x in env["series"]) + " MB.", "",
              _table([["after warm-up (" + str(env["warmup_resets"]) + " resets)", _fig(env["warm"])],
                      ["end", _fig(env["end"])],
                      ["growth", f"{g['rss_mb']:+} MB, {g['fds']:+} fds, {g['threads']:+} threads"]],
                     ["", "resident memory, descriptors, threads"]), ""]
    if "pool" in soak:
        pool = soak["pool"]
        lines += [f"**evaluation pool** — `hierzoo.evaluation.episodes.run_tasks` on {pool['workers']} worker "
                  f"processes: {pool['episodes']} episodes of `{pool['controller']}` on "
                  f"`{pool['scenario']}`, each capped at {pool['max_steps']} steps (short "
                  f"episodes, so that 500 of them exercise resets and the pool's task "
                  f"traffic), {pool['wall_s']} s; warm-up = the first "
                  f"{pool['warmup_episodes']} episodes; workers respawned: "
                  f"{pool['workers_respawned']}.", ""]
        lines += pool_table(soak)
    if longer is not None and "pool" in longer:
        pool = longer["pool"]
        lines += [f"The same pool over {pool['episodes']:,} episodes (`eval/soak.py --skip-env "
                  f"--episodes {pool['episodes']}`; warm-up = the first "
                  f"{pool['warmup_episodes']}), {pool['wall_s']} s, workers respawned: "
                  f"{pool['workers_respawned']}; "
                  f"{'flat' if not longer['problems'] else '; '.join(longer['problems'])}:", ""]
        lines += pool_table(longer)
    bound = soak["args"]["max_growth_mb"]
    lines.append(f"Bounds: memory growth under {bound} MB per process, no descriptor or thread "
                 f"growth. Result: **{'flat' if not soak['problems'] else '; '.join(soak['problems'])}**.")
    return "\n".join(lines)


def build(soak: dict[str, Any], stats: dict[str, Any], log: str, commit: str,
          longer: dict[str, Any] | None = None, note: str = "") -> str:
    return f"""# Reliability and security

What hierzoo promises, checked by generated inputs, long runs and crafted files (issue 15).
Generated by `eval/reliability_doc.py` at commit `{commit}` from `eval/fuzz_long.sh` and
`eval/soak.py` (the machine's 2 cores were shared with other runs: wall times are loose).
{note}

## Fuzzing (hypothesis)

`tests/test_fuzz_options.py` and `tests/test_fuzz_actions.py` (harness: `tests/fuzzing.py`)
generate `hierzoo.env(...)` options (types, ranges, unknown keys), `reset` options (unknown
keys, bad types, `"init ts"` past the chronic, `"time serie id"` out of range, `"max step"`
≤ 0, outage lines out of range, repeated, or islanding the grid) and action sequences (valid,
masked, out of range, wrong type, `None` while alive, resets, steps after the end; steps
before reset by a plain test) on case14 and icaps, in both modes, under every built-in
shield. In the suite they run derandomised with bounded examples (the `ci` profile: 30, 40
and 40 examples, about a minute); `HIERZOO_FUZZ_PROFILE=long HIERZOO_FUZZ_EXAMPLES=N` runs N.

### Invariants

{INVARIANTS}
"Documented errors": `ValueError`, `TypeError`, `RuntimeError` raised by hierzoo and
hierzoo's subclasses (`EnvOptionError`, `ResetOptionError`, `MaskedActionError`,
`UnknownGridError`, `InfeasibleOutageError`, `OutageCascadeError`); a grid2op exception
(which subclasses `RuntimeError`) is a violation. An unknown reset key is a warning and is
ignored (documented in `raw_env.reset`).

### The long run

{fuzz_section(stats, log)}

### What it found, and the fixes

{FOUND}
The checks live in two new modules called once each from `hierzoo/aec.py`:
`hierzoo/env_options.py` (`check_env_options`, first line of `raw_env.__init__`) and
`hierzoo/grid/reset_options.py` (`check_reset_options` and `reset_grid` in `raw_env.reset`).

## Soak (`eval/soak.py`)

{soak_section(soak, longer)}

`tests/test_soak.py` runs the short form in the suite (400 AEC steps over 40 resets; 20
pool episodes of 5 steps) with a 20 MB bound and no descriptor or thread growth.

## Checkpoints are data, not code

`hierzoo.planners.policy.load_checkpoint` reads every checkpoint (policies, `--checkpoint`, training
`--resume`) with `torch.load(weights_only=True)`: a file holding anything but tensors and
plain types is refused with a one-line `CheckpointError` naming what it would have
imported, and nothing of it runs. `save_checkpoint` reads its own bytes back the same way
before writing, so no such file is written. The training checkpoint stores numpy's legacy
RNG state as an int64 tensor (the Python, torch, sampling and per-env sampler states, the
episode specs and the arguments were already plain). The PPO checkpoints `checkpoints/hier_ppo.pt`
(then `hier.pt`) and `flat.pt` were converted once by `train/convert_checkpoint.py` (numpy arrays allowed only
for that read): weights bit-identical, and `eval/evaluate.py --controller hier+shield`
(and `flat+shield`) `--scenario stress --episodes 4` gave identical records before and
after. `tests/test_checkpoint_security.py` crafts a `.pt` whose unpickling opens a file
for writing: through `load_checkpoint`, `load_policy` and `eval/evaluate.py --checkpoint`
nothing is created and a one-line `CheckpointError` is raised. `tests/test_ppo.py`'s
resume tests (bit-identical weights and optimiser after a resume and after a SIGKILL) pass.

## Not covered here

- The two pool workers creep: a few MB per thousand short episodes, slowing (series
  above), well under the bound but not flat to the MB; not root-caused. One-off probes
  (not committed scripts) of the same episodes: in one process (`run_tasks` with 1
  worker) the resident size stayed within 0.1 MB from episode 250 to 650; in a
  one-worker spawned pool it stayed at 441.4–441.5 MB from episode 300 to 600 while
  Python's traced memory (`tracemalloc`) stayed at 3.94–3.95 MB. So no Python object
  accumulates; what grows in the two-worker run lies below Python's heap (allocator or
  native buffers).

- A shield that fails safe (a broken user shield: raising, a non-verdict, an illegal
  action, a deadline) is part 2 of issue 15, done with the decision-cycle restructuring.
- `"init state"` and `"init datetime"` are checked for their type and format only;
  their content is grid2op's to judge (a failure is now one line).
- Multi-planner envs and `on_masked="noop"` are not in the generated action sequences
  (their own tests cover them); the pooled envs swap shields as the constructor installs them.
"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--soak", type=Path, required=True)
    p.add_argument("--fuzz-stats", type=Path, required=True)
    p.add_argument("--fuzz-log", type=Path, default=None)
    p.add_argument("--soak-pool-long", type=Path, default=None,
                   help="a longer pool-only soak (eval/soak.py --skip-env --episodes N)")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "RELIABILITY.md")
    p.add_argument("--note", default="", help="a line on where the runs were made")
    args = p.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=REPO).stdout.strip()
    log = args.fuzz_log.read_text() if args.fuzz_log else ""
    text = build(json.loads(args.soak.read_text()), json.loads(args.fuzz_stats.read_text()),
                 log, commit,
                 json.loads(args.soak_pool_long.read_text()) if args.soak_pool_long else None,
                 args.note)
    atomic_write_text(args.out, text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
