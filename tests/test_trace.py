"""Episode traces: tracing changes no record, a trace is data, grid2op reads its EpisodeData."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from grid2op.Episode import EpisodeData

import hierzoo
from hierzoo.controllers import resolve_controller
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario
from hierzoo.evaluation.trace import SUFFIX, EpisodeTracer, TraceError, load_trace

STEPS = 12


@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    """One stress episode of the shipped learned controller, played untraced then traced."""
    out = tmp_path_factory.mktemp("traces")
    spec, scenario = resolve_controller("hier+safer"), get_scenario("stress")
    env = hierzoo.raw_env(**{**scenario.env_kwargs(), **spec.env_kwargs(), "max_steps": STEPS})
    planner, ep, seed = spec.make_planner(), scenario.episodes[0], episode_seed(0, 0)
    plain = run_episode(env, planner, scenario, ep, seed, spec.name, STEPS)
    tracer = EpisodeTracer(out / f"ep{SUFFIX}", out / "grid2op" / "agent")
    record = run_episode(env, planner, scenario, ep, seed, spec.name, STEPS, tracer=tracer)
    path = tracer.finish(record)
    env.close()
    return plain, record, path, out


def test_tracing_changes_no_record(traced):
    plain, record, _, _ = traced
    assert {k: v for k, v in plain.items() if k != "wall_s"} == {
        k: v for k, v in record.items() if k != "wall_s"}


def test_a_trace_holds_every_step_and_the_end(traced):
    _, record, path, _ = traced
    trace = load_trace(path)
    header, steps, end = trace["header"], trace["steps"], trace["end"]
    assert header["controller"] == "hier+safer" and header["outage_line"] == record["outage_line"]
    assert len(steps) == record["steps"] and end["failure_mode"] == record["failure_mode"]
    assert header["grid_layout"] and len(header["line_names"]) == len(steps[0]["rho"])
    rhos = [header["initial"]["max_rho"]] + [s["max_rho"] for s in steps if s["max_rho"] is not None]
    assert max(rhos) == pytest.approx(record["max_rho"], abs=1e-4)
    assert sum(s["verdict"]["decision"] != "accept" for s in steps) == record["vetoes"]
    flows = sum(s["proposal"]["flows"] + s["verdict"]["flows"] + s["planner_flows"] for s in steps)
    assert flows == record["simulations"]
    assert sum(s["reward"] for s in steps) == pytest.approx(record["reward"], abs=1e-4)
    top = steps[0]["planners"][0]["top"]  # the learned planner's distribution
    assert len(top) >= 2 and all(0 <= p <= 1 for _, p in top) and top[0][1] >= top[1][1]
    assert "This action will" in steps[0]["action"]["text"]  # grid2op's own description


def test_grid2op_reads_the_episode_back(traced):
    _, record, path, out = traced
    steps = load_trace(path)["steps"]
    episode = EpisodeData.from_disk(str(out / "grid2op" / "agent"), "ep")
    assert int(episode.meta["nb_timestep_played"]) == record["steps"]
    observations = list(episode.observations)
    assert len(observations) == record["steps"] + 1
    for k in (1, len(steps) // 2, len(steps)):
        if steps[k - 1]["rho"] is not None:
            assert np.allclose(observations[k].rho, steps[k - 1]["rho"], atol=1e-4)


def _rows(path):
    return path.read_text().splitlines()


@pytest.mark.parametrize("damage, message", [
    (lambda rows: rows[:-1], "truncated trace"),
    (lambda rows: [*rows[:-1], rows[-1][: len(rows[-1]) // 2]], "is not JSON"),
    (lambda rows: ['{"schema": "other"}', *rows[1:]], "not a hierzoo trace"),
    (lambda rows: [json.dumps({**json.loads(rows[0]), "version": 99}), *rows[1:]], "version 99"),
    (lambda rows: [], "not a hierzoo trace"),
])
def test_a_damaged_or_foreign_trace_is_one_line_error(traced, tmp_path, damage, message):
    bad = tmp_path / f"bad{SUFFIX}"
    bad.write_text("\n".join(damage(_rows(traced[2]))))
    with pytest.raises(TraceError, match=message) as err:
        load_trace(bad)
    assert "\n" not in str(err.value)


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_loading_a_trace_runs_no_code(tmp_path):
    marker = tmp_path / "ran"
    evil = tmp_path / f"evil{SUFFIX}"
    evil.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(TraceError, match="not a hierzoo trace"):
        load_trace(evil)
    assert not marker.exists()


def test_paper_traces_only_the_chosen_rows(tmp_path):
    from types import SimpleNamespace

    from eval.paper import plan_tasks, traced_tasks
    from hierzoo.evaluation.episodes import Task

    a, b = SimpleNamespace(name="hier+safer"), SimpleNamespace(name="expert")
    tasks = [Task(a, "stress", 0, 0, 10), Task(b, "stress", 0, 0, 10),
             Task(a, "icaps", 0, 0, 10)]
    assert traced_tasks(tasks, tmp_path, "hier+safer@stress") == [tasks[0]]
    assert traced_tasks(tasks, None, "") == []
    planned = plan_tasks({"hier+safer": a, "expert": b}, {"stress": ["hier+safer", "expert"]},
                         quick=True, seed=0)  # the tasks paper.py traces: Tasks, not tuples
    assert traced_tasks(planned, tmp_path, "expert@stress") == [Task(b, "stress", 0, 0, 10)]
    for directory, rows, message in ((None, "expert@stress", "needs --trace DIR"),
                                     (tmp_path, "", "needs --trace-rows"),
                                     (tmp_path, "expert@icaps", "not a row")):
        with pytest.raises(ValueError, match=message):
            traced_tasks(tasks, directory, rows)
