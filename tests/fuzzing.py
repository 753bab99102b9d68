"""What the fuzz tests share: envs kept between examples, the invariants, the statistics.

Settings: the ``ci`` profile (default) is derandomised with a bounded number of examples,
so the suite is reproducible; ``HIERZOO_FUZZ_PROFILE=long`` with
``HIERZOO_FUZZ_EXAMPLES=N`` runs N examples per test, and ``HIERZOO_FUZZ_STATS=path``
writes how many cases each surface tried and what came of them (docs/RELIABILITY.md).
"""

from __future__ import annotations

import atexit
import json
import math
import os
from collections import Counter, defaultdict
from typing import Any

import numpy as np
from hypothesis import HealthCheck, settings

import hierzoo
from hierzoo import _grid2op
from hierzoo.aec import INFO_KEYS
from hierzoo.cycle import play_cycle

CASE14 = "l2rpn_case14_sandbox"
ICAPS = "l2rpn_icaps_2021"
GRIDS = (CASE14, ICAPS)
MODES = ("hierarchical", "flat")
SHIELD_NAMES = tuple(hierzoo.SHIELDS)

_COMMON = dict(deadline=None, database=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.filter_too_much])
settings.register_profile("ci", derandomize=True, max_examples=30, **_COMMON)
settings.register_profile("long", derandomize=False,
                          max_examples=int(os.environ.get("HIERZOO_FUZZ_EXAMPLES", "1000")),
                          **_COMMON)


def examples(ci: int) -> settings:
    """Settings of one test: ``ci`` examples in the suite, the profile's count when long."""
    if os.environ.get("HIERZOO_FUZZ_PROFILE") == "long":
        return settings(settings.get_profile("long"))
    return settings(settings.get_profile("ci"), max_examples=ci)


# ----- statistics ---------------------------------------------------------------------------
STATS: dict[str, Counter] = defaultdict(Counter)


def count(surface: str, outcome: str) -> None:
    STATS[surface][outcome] += 1


def _write_stats() -> None:
    path = os.environ.get("HIERZOO_FUZZ_STATS")
    if path and STATS:
        old = json.loads(open(path).read()) if os.path.exists(path) else {}
        for surface, counts in STATS.items():
            merged = Counter(old.get(surface, {}))
            merged.update(counts)
            old[surface] = dict(sorted(merged.items()))
        with open(path, "w") as fh:
            json.dump(old, fh, indent=1, sort_keys=True)


atexit.register(_write_stats)


# ----- envs kept between examples -----------------------------------------------------------
_ENVS: dict[tuple[str, str], Any] = {}


def pooled_env(grid: str, mode: str, shield: str) -> Any:
    """One wrapped env per (grid, mode), locked outages on, 8-step episodes; the shield is
    swapped in place (:meth:`hierzoo.cycle.DecisionCycle.use_shield`) to spare a rebuild."""
    key = (grid, mode)
    if key not in _ENVS:
        _ENVS[key] = hierzoo.env(grid=grid, mode=mode, max_steps=8, locked_outages=True)
    env = _ENVS[key]
    raw = env.unwrapped
    if raw.shield.name != shield:
        raw.cycle.use_shield(shield)
    return env


# ----- invariants ---------------------------------------------------------------------------
#: PettingZoo's own order errors (its wrapper raises them before hierzoo sees the call).
PETTINGZOO_MESSAGES = ("reset() needs to be called before",)


def assert_documented(exc: BaseException, names: tuple[str, ...] = ()) -> None:
    """``exc`` is one of hierzoo's documented errors with a one-line message (naming one of
    ``names`` when given): a ValueError, TypeError or RuntimeError raised by hierzoo itself
    (not a grid2op error, which subclasses RuntimeError), or PettingZoo's order error."""
    message = str(exc)
    kind = type(exc)
    if kind is AssertionError:
        assert message.startswith(PETTINGZOO_MESSAGES), f"bare assertion: {message!r}"
        return
    ours = kind.__module__.startswith("hierzoo") or kind in (ValueError, TypeError, RuntimeError)
    assert ours and issubclass(kind, (ValueError, TypeError, RuntimeError)), \
        f"undocumented {kind.__module__}.{kind.__name__}: {message[:300]!r}"
    assert message and "\n" not in message, f"{kind.__name__} message not one line: {message!r}"
    assert not names or any(n in message for n in names), \
        f"{kind.__name__} message names none of {names}: {message!r}"


def assert_valid_observations(env: Any) -> None:
    """Every agent's observation lies in its space; infos hold the fixed numeric keys."""
    for agent in env.possible_agents:
        obs = env.observe(agent)
        space = env.observation_space(agent)
        assert obs["observation"].shape == space["observation"].shape
        assert obs["observation"].dtype == space["observation"].dtype
        assert not np.isnan(obs["observation"]).any(), agent
        assert space["action_mask"].contains(obs["action_mask"]), agent
    for agent in env.agents:
        info = env.infos[agent]
        assert tuple(info) == INFO_KEYS, agent
        assert all(isinstance(v, float) for v in info.values()), info
        assert math.isfinite(env.rewards[agent])


def runs_after_reset(env: Any, seed: int = 0) -> None:
    """After any error the env still resets and plays a cycle (do nothing, mask's verdict)."""
    env.reset(seed=seed)
    play_cycle(env, dict.fromkeys(env.unwrapped.planners, 0))
    assert env.unwrapped.steps == 1
    assert_valid_observations(env)


# ----- the shield invariant -------------------------------------------------------------------
def resimulate(obs: Any, action: Any) -> float:
    """Max ρ of ``action`` by grid2op's own ``obs.simulate``; inf when it fails in any way."""
    action = _grid2op.forget_ambiguity_check(action.copy())
    try:
        sim, _r, done, info = obs.simulate(action)
    except Exception:  # noqa: BLE001 - a failed simulation is unsafe
        return math.inf
    if done or info.get("is_illegal") or info.get("is_ambiguous") or info.get("exception"):
        return math.inf
    if np.any(np.asarray(info.get("disc_lines", ())) >= 0):
        return math.inf
    rho = float(np.max(sim.rho))
    return rho if math.isfinite(rho) else math.inf


#: Verdict reasons that document a fallback other than do-nothing.
FALLBACKS = ("unsafe, but safer than doing nothing", "no safe action found: least loaded",
             "no safer action found")
TOL = 1e-5


def check_shield_invariant(raw: Any, decision: int) -> str:
    """On the shield's turn, before the grid steps: what will execute is, re-simulated
    independently, under the shield's threshold, or do nothing, or a documented fallback
    (checked as documented). Returns the case's label for the statistics."""
    shield, proposal, verdict = raw.shield, raw.proposal, raw.shield_verdict
    if shield.name == "none":
        return "unshielded"
    obs = raw.grid_observation
    executed = proposal.action if decision == 0 else verdict.action
    if not executed.can_affect_something():
        return "do_nothing"
    rho = resimulate(obs, executed)
    if shield.name == "cbf":
        h_now = shield.rho_max - float(obs.rho.max())
        safe = math.isfinite(rho) and shield.rho_max - rho >= (1 - shield.alpha) * h_now - TOL
    else:
        safe = rho <= shield.rho_max + TOL
    if safe:
        return "safe"
    reason = verdict.reason
    assert reason.startswith(FALLBACKS), (
        f"{shield.name} executes an action re-simulated at max rho {rho:.4f} "
        f"(threshold {shield.rho_max}) without a documented fallback: {reason!r}")
    floor = resimulate(obs, raw.grounder.do_nothing())
    if reason.startswith(FALLBACKS[0]):  # safer: strictly less loaded than doing nothing
        assert rho < floor + TOL, (rho, floor)
    else:  # projection/cbf: never predicted less safe than the proposal itself
        assert rho <= resimulate(obs, proposal.action) + TOL, rho
    return "fallback"
