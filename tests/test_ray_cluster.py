"""Beyond one machine: a two-node Ray cluster on this machine (``ray.cluster_utils.Cluster``)
loses a node mid-run; the evaluation's records and a short PPO run's weights are those of
an unbroken run (the pool replaces the lost actors and replays their work)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import torch
from conftest import TINY_RAY_PPO

from hierzoo.controllers import resolve_controller
from hierzoo.evaluation import episodes as ev
from hierzoo.evaluation.scenarios import episode_seed
from hierzoo.workers import HANG_ENV, WorkerPool, connect, shutdown_ray

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402 - only with Ray installed

pytestmark = pytest.mark.slow  # three raylets start on the loaded 2 cores


@pytest.fixture(scope="module")
def cluster():
    """A head with no CPUs (the driver's node: no actor lands there) and two 2-CPU nodes,
    either of which can hold the other's actors once it is gone."""
    shutdown_ray()
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    for _ in range(2):
        c.add_node(num_cpus=2)
    c.wait_for_nodes()
    connect(c.address, 0)
    yield c
    ev.close_workers()
    shutdown_ray()
    c.shutdown()


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def _alive(pid: int) -> bool:
    try:  # a zombie (state Z) is dead, only not yet reaped
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def kill_node_of(c: Cluster, pid: int) -> None:
    """Remove the cluster node whose raylet started the worker process ``pid``, and wait
    until that worker is gone: its raylet's death reaches it late on a busy machine, and a
    worker that still answers the run's next, last rollout makes the loss unseen."""
    for node in c.worker_nodes:
        if node.all_processes["raylet"][0].process.pid == _parent(pid):
            c.remove_node(node, allow_graceful=False)
            deadline = time.monotonic() + 60
            while _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            return
    raise AssertionError(f"no worker node runs process {pid}")


def _strip(records):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "retries", "timeouts")}
            for r in records]


def test_a_lost_node_changes_no_record_and_no_weight(cluster, tmp_path, monkeypatch, capsys,
                                                     tiny_local_ppo_run):
    spec = resolve_controller("expert")
    tasks = [ev.Task(spec, "stress", i, episode_seed(0, i), 5) for i in range(4)]
    alone = ev.run_tasks(tasks, 1)

    # Task 1 hangs on its first attempt, so when task 0's record arrives, worker 1 is sure to
    # be mid-task: losing its node must be a replay (no deadline would ever end the hang).
    monkeypatch.setenv(HANG_ENV, "1")
    records = [None] * len(tasks)
    with WorkerPool(ev.run_task, 2, initializer=ev.init_worker, ray=cluster.address,
                    task_timeout=600) as pool:
        for i, rec in pool.imap(tasks, label=ev.Task.describe):
            if all(r is None for r in records):  # after the first record: mid-run
                kill_node_of(cluster, pool.pids()[1])
            records[i] = rec
        assert pool.replays[1] == {"retries": 1, "timeouts": 0}  # (worker 0 may share the node)
    monkeypatch.delenv(HANG_ENV)
    assert _strip(records) == _strip(alone)

    from hierzoo.planners.policy import load_checkpoint
    from hierzoo.training.collector import Rollouts
    from train import ppo

    cluster.add_node(num_cpus=2)  # two nodes again
    cluster.wait_for_nodes()
    anchor, anchors = Rollouts.anchor, []

    def anchor_then_lose_a_node(self: Rollouts) -> None:
        anchors.append(1)
        if len(anchors) == 2:  # the second update's rollout starts without worker 0's node
            kill_node_of(cluster, self.pool.pids()[0])
        anchor(self)

    monkeypatch.setattr(Rollouts, "anchor", anchor_then_lose_a_node)
    assert ppo.main([*TINY_RAY_PPO, "--ray", cluster.address, "--out", str(tmp_path / "ray")]
                    ) == 0
    assert "dead or hung rollout workers replaced" in capsys.readouterr().err
    a = load_checkpoint(tiny_local_ppo_run / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "ray" / "checkpoint.pt")
    assert a["global_step"] == b["global_step"] == 32
    assert all(torch.equal(v, b["model"][k]) for k, v in a["model"].items())
    assert a["rng"]["workers"] == b["rng"]["workers"]
