"""A local pool of episode workers that survives a worker's death.

``multiprocessing.Pool`` waits forever for the result of a worker the OOM killer or a C++
solver crash took away. Here each worker has its own pipe and the parent watches the pipes
and the processes together: a worker that dies mid-episode is replaced and its episode
played again on another worker (episodes are seeded one by one, so the replay's record is
the one the first attempt would have given). An episode that kills :data:`MAX_ATTEMPTS`
workers in a row is an error, not an endless loop.

Test hook: ``HIERZOO_TEST_KILL_EPISODE=N`` (read by the parent when it hands out a task)
makes the worker playing episode ``N`` kill itself with SIGKILL on its first attempt.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import traceback
from collections import deque
from collections.abc import Iterator, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

#: Attempts per episode before its worker deaths end the run.
MAX_ATTEMPTS = 3
KILL_ENV = "HIERZOO_TEST_KILL_EPISODE"


class WorkerDiedError(RuntimeError):
    """An episode killed its worker on every attempt."""


def crash_requested(task: Any, attempt: int) -> bool:
    """Whether the test hook asks the first attempt at ``task`` to kill its worker."""
    target = os.environ.get(KILL_ENV, "")
    return attempt == 0 and target.strip() != "" and int(target) == task[2]


def die_now() -> None:
    """What a solver segfault or the OOM killer does to a worker: no cleanup, no message."""
    os.kill(os.getpid(), signal.SIGKILL)


def _serve(conn: Connection) -> None:
    """A worker: play each task it is sent, send back its record (or the error's text)."""
    from hierzoo.evaluation.episodes import _init_worker, run_task

    _init_worker()
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        if msg == "ping":  # the bench's round trip: nothing played
            conn.send(("ok", os.getpid()))
            continue
        task, crash = msg
        if crash:
            die_now()
        try:
            conn.send(("ok", run_task(task)))
        except Exception:  # noqa: BLE001 - the parent re-raises it
            conn.send(("error", traceback.format_exc()))


class LocalPool:
    """``size`` spawned worker processes, each keeping its envs warm between tasks."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.retries = 0  # episodes played again after their worker died, over the pool's life
        self._ctx = mp.get_context("spawn")
        self._workers: list[tuple[Any, Connection]] = [self._start() for _ in range(size)]

    def _start(self) -> tuple[Any, Connection]:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(child,), daemon=True)
        proc.start()
        child.close()
        return proc, parent

    def _replace(self, w: int) -> None:
        proc, conn = self._workers[w]
        if proc.is_alive():
            proc.kill()
        proc.join(timeout=5)
        conn.close()
        self._workers[w] = self._start()

    def pids(self) -> list[int]:
        return [proc.pid for proc, _ in self._workers]

    def ping(self) -> int:
        """One round trip to an idle worker, playing nothing (the engine's own cost)."""
        conn = self._workers[0][1]
        conn.send("ping")
        return conn.recv()[1]

    def imap_unordered(self, tasks: Sequence[Any]) -> Iterator[dict[str, Any]]:
        """Records of ``tasks`` as they finish; tasks are handed out in the given order."""
        pending = deque((i, t, 0) for i, t in enumerate(tasks))
        busy: dict[int, tuple[int, Any, int]] = {}  # worker → (task index, task, attempt)
        try:
            while pending or busy:
                for w in range(self.size):
                    if w not in busy and pending:
                        i, task, attempt = pending.popleft()
                        try:
                            self._workers[w][1].send((task, crash_requested(task, attempt)))
                        except (BrokenPipeError, OSError):  # died while idle
                            self._replace(w)
                            self._workers[w][1].send((task, crash_requested(task, attempt)))
                        busy[w] = (i, task, attempt)
                handles: list[Any] = []
                for w in busy:
                    handles += [self._workers[w][1], self._workers[w][0].sentinel]
                ready = set(wait(handles))
                for w in list(busy):
                    proc, conn = self._workers[w]
                    if conn in ready:
                        try:
                            status, payload = conn.recv()
                        except (EOFError, OSError):
                            status, payload = "died", None
                    elif proc.sentinel in ready:
                        status, payload = "died", None
                    else:
                        continue
                    i, task, attempt = busy.pop(w)
                    if status == "ok":
                        yield payload
                    elif status == "error":
                        raise RuntimeError(f"episode {task[2]} of {task[1]} failed in a "
                                           f"worker:\n{payload}")
                    else:
                        self._died(w, i, task, attempt, pending)
        finally:
            for w in busy:  # abandoned mid-run: those workers' results would come late
                self._replace(w)

    def _died(self, w: int, i: int, task: Any, attempt: int, pending: deque) -> None:
        proc = self._workers[w][0]
        proc.join(timeout=5)  # its pipe can close before the OS has reaped it
        code = proc.exitcode
        self._replace(w)
        if attempt + 1 >= MAX_ATTEMPTS:
            raise WorkerDiedError(f"episode {task[2]} of {task[0].name} on {task[1]} killed "
                                  f"its worker {MAX_ATTEMPTS} times (last exit code {code})")
        self.retries += 1
        print(f"hierzoo: a worker died (exit code {code}) playing episode {task[2]} of "
              f"{task[0].name} on {task[1]}; playing it again (retry {self.retries})",
              file=sys.stderr)
        pending.appendleft((i, task, attempt + 1))

    def terminate(self) -> None:
        for _proc, conn in self._workers:
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
        for proc, _ in self._workers:
            proc.join(timeout=2)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2)
        self._workers = []
