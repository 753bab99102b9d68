"""Where a forecast search's power flows go, per episode (``eval/flow_split.py`` prints it).

Each episode's power flows are split into :data:`PARTS`
(:attr:`hierzoo.agents.forecast_foresight.ForecastForesight.flows_by_part` and what the
planner and the env spend around the look-ahead). The worker functions live here so that
:class:`hierzoo.workers.WorkerPool` processes can import them.
"""

from __future__ import annotations

from typing import Any

from hierzoo.agents.controllers import resolve_controller
from hierzoo.agents.forecast_foresight import FLOW_PARTS, ForecastForesight
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario

PARTS = ("planner", *FLOW_PARTS, "env")
WORKER: dict[str, Any] = {}


def init_worker(controller: str, checkpoint: str | None, scenario: str) -> None:
    """Resolve the controller and build the worker's env (a ValueError names a bad input)."""
    import hierzoo

    spec = resolve_controller(controller, checkpoint)
    scen = get_scenario(scenario)
    WORKER.update(spec=spec, scenario=scen,
                  env=hierzoo.raw_env(**scen.env_kwargs(), **spec.env_kwargs()))


def look_ahead_of(planner: Any) -> ForecastForesight:
    """The forecast search a planner runs: itself, or a guided planner's ``forecast_search``."""
    found = planner if isinstance(planner, ForecastForesight) else getattr(planner, "forecast_search", None)
    if found is None:
        raise ValueError("the controller runs no forecast search: give foresight_forecast, or "
                         "hier+safer with a checkpoint whose search key has forecast_search")
    return found


def play_split(index: int) -> dict[str, Any]:
    """Episode ``index``'s record (seeded as eval/evaluate.py seeds it) and its ``parts``."""
    spec, scen, env = WORKER["spec"], WORKER["scenario"], WORKER["env"]
    planner = spec.make_planner()
    search = look_ahead_of(planner)
    record = run_episode(env, planner, scen, scen.episodes[index], episode_seed(0, index),
                         spec.name, scen.max_steps)
    parts = search.flows_by_part
    own = planner.simulations - search.simulations if planner is not search else 0
    return record | {"parts": parts | {"planner": own, "env": record["simulations"] - planner.simulations}}


def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Power flows a step of each part over ``rows``, the perfect trigger's and the total."""
    steps = max(sum(r["steps"] for r in rows), 1)
    out = {p: sum(r["parts"][p] for r in rows) / steps for p in PARTS}
    out["perfect trigger"] = sum(v for p, v in out.items() if p not in ("check", "search_unfollowed"))
    out["total"] = sum(r["simulations"] for r in rows) / steps
    return out


def table(groups: dict[str, list[dict[str, Any]]]) -> str:
    """A Markdown table: one column per group, one row per part (flows a step)."""
    sums = {name: summary(rows) for name, rows in groups.items() if rows}
    head = [f"{name} ({len(groups[name])} episodes, {sum(r['steps'] for r in groups[name])} steps)"
            for name in sums]
    lines = ["| power flows a step | " + " | ".join(head) + " |", "|---" * (len(sums) + 1) + "|"]
    for part in (*PARTS, "perfect trigger", "total"):
        lines.append(f"| {part} | " + " | ".join(f"{s[part]:.2f}" for s in sums.values()) + " |")
    return "\n".join(lines)
