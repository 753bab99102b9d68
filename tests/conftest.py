"""Shared fixtures: small, seeded environments and a loop that drives them."""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path
from types import ModuleType

import pytest

import hierzoo
from hierzoo.cycle import play_cycle
from hierzoo.planner import Planner

warnings.filterwarnings("ignore")

CASE14 = "l2rpn_case14_sandbox"
ICAPS = "l2rpn_icaps_2021"
REPO = Path(__file__).resolve().parents[1]
#: Tests kept on one test worker under ``pytest -n 2``, by file or ``file::test``: one Ray
#: cluster at a time, and tests that share one expensive module fixture (built once, not per
#: worker; test_paper's bench and small tests go anywhere).
WORKER_GROUPS = {
    "test_ray.py": "ray", "test_ray_cluster.py": "ray", "test_trace.py": "trace",
    "test_html_report.py": "html_report",
    "test_cycle.py::test_runner_and_aec_execute_the_same_action_at_every_step": "cycle_runner",
    **{f"test_ppo.py::{name}": "ppo_reference" for name in (
        "test_resume_reaches_the_same_weights", "test_resume_after_sigkill",
        "test_bad_checkpoints_are_one_line_errors",
        "test_a_dead_rollout_worker_is_replaced_and_the_run_unchanged",
        "test_validation_logs_learning_curves_and_leaves_the_run_alone")},
    **{f"test_paper.py::{name}": "paper_quick_run" for name in (
        "test_paper_quick_writes_six_tables_figures_and_json",
        "test_rewrite_reads_the_documents_again_from_the_records_playing_nothing",
        "test_a_killed_paper_run_resumes_to_the_uninterrupted_tables")},
}


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``-n``'s default (``--dist load``) with :data:`WORKER_GROUPS`: a unit of work per test,
    a group's tests one unit, largest units first. (xdist 3.8's own ``--dist loadgroup`` marks
    change ``item._nodeid``, which pytest 9 no longer reads: its groups do not form.)"""
    if config.getvalue("dist") != "load":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class GroupedScheduling(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            path, _, test = nodeid.partition("::")
            name = Path(path).name
            return WORKER_GROUPS.get(f"{name}::{test.split('[')[0]}",
                                     WORKER_GROUPS.get(name, nodeid))

    return GroupedScheduling(config, log)


def load_script(path: str) -> ModuleType:
    """The script at ``REPO/path`` (``"train/ppo.py"``) as a module, loaded once: the
    scripts are no package. Registered as ``hierzoo_train_ppo``, so that what it defines
    pickles by that name."""
    script = REPO / path
    name = f"hierzoo_{script.parent.name}_{script.stem}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, script)
        module = sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return sys.modules[name]


def run_cycles(env, planner: Planner, cycles: int, on_cycle=None) -> int:
    """Drive ``env`` with ``planner`` and a mask-following shield until ``cycles`` are done
    or the episode ends; returns the cycles done.

    ``on_cycle(raw_env, proposal, verdict, shield_action)`` runs before each grid step.
    """
    hook = None if on_cycle is None else (
        lambda raw, d: on_cycle(raw, d.proposal, d.verdict, d.code))
    done = 0
    while done < cycles and not (env.terminations["shield_0"] or env.truncations["shield_0"]):
        play_cycle(env, planner, hook)
        done += 1
    return done


def connected(subs: set[int], line_or, line_ex) -> bool:
    """Whether substations ``subs`` form one connected area over the lines (or, ex)."""
    seen, todo = set(), [min(subs)]
    while todo:
        u = todo.pop()
        if u in seen:
            continue
        seen.add(u)
        todo += [int(b) for a, b in zip(line_or, line_ex, strict=True) if a == u and b in subs]
        todo += [int(a) for a, b in zip(line_or, line_ex, strict=True) if b == u and a in subs]
    return seen == subs


def without_wall(obj):
    """``obj`` with every wall-clock field dropped: the only fields two runs of one
    evaluation may differ in (interrupted and resumed, or on other engines)."""
    if isinstance(obj, dict):
        return {k: without_wall(v) for k, v in obj.items() if not k.startswith("wall")}
    if isinstance(obj, list):
        return [without_wall(v) for v in obj]
    return obj


@pytest.fixture
def case14_env():
    e = hierzoo.env(grid=CASE14, max_steps=50)
    e.reset(seed=0)
    yield e
    e.close()


#: The Ray tests' small flat PPO run (2 workers, 4 updates of 2 x 8 steps).
TINY_RAY_PPO = ["--mode", "flat", "--num-envs", "2", "--num-steps", "8", "--total-steps", "32",
                "--no-progress"]


@pytest.fixture(scope="session")
def tiny_local_ppo_run(tmp_path_factory) -> Path:
    """:data:`TINY_RAY_PPO` on local worker processes, played once for the Ray tests (one
    test worker runs them all: WORKER_GROUPS' ``ray`` group) that must end on its weights."""
    from train import ppo  # by name, as the Ray tests import it

    out = tmp_path_factory.mktemp("tiny_local_ppo") / "run"
    assert ppo.main([*TINY_RAY_PPO, "--out", str(out)]) == 0
    return out
