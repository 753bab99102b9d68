"""hierzoo's one supervised worker pool: evaluation episodes, PPO rollouts, imitation.

``multiprocessing.Pool`` waits forever for a worker that the OOM killer or a solver crash
took away, or that hangs in an endless loop. :class:`WorkerPool` watches every worker: one
that dies is replaced and its task run again (``retries``); one that misses its deadline
(``task_timeout`` seconds) is killed, replaced and its task run again (``timeouts``). A task
that fails :data:`MAX_ATTEMPTS` times is a one-line :class:`WorkerFailedError`. Tasks must
be deterministic (seeded on their own), so a replay gives the result the first try would
have. This is the only module of hierzoo that starts worker processes or Ray actors.

The API, in ``multiprocessing.Pool``'s words (``task`` and ``initializer`` are importable
top-level callables, ``initargs`` and the tasks picklable)::

    pool = WorkerPool(task, workers=2, initializer=init, initargs=(a, b),
                      ray=None,            # or "local" / "auto" / "HOST:PORT": Ray actors
                      task_timeout=None)   # seconds per task, None: wait forever
    for index, result in pool.imap(tasks, label=str):   # completion order, keyed by index
        results[index] = result                         # merge in task order
    pool.retries, pool.timeouts                         # replays after a death / a deadline
    pool.close()                                        # or ``with WorkerPool(...) as pool``

Each worker runs ``initializer(*initargs)`` once (build envs, set torch threads; keep them
in module globals, as with ``multiprocessing.Pool``), then ``task(x)`` for each task ``x``
it is handed. ``label(x)`` names a task in messages, ``key(x)`` is what the test hooks below
match (both default to its index).

Stateful workers (PPO's rollout envs): ``slot_initargs=[args_0, args_1, ...]`` gives worker
``i`` the initializer arguments ``(*initargs, *args_i)``, and commands go to one worker:
``submit(i, x)``, ``ready(slots)`` (the slots whose answer, death or deadline has come),
``result(i)``. Every answered command is logged per slot; a replacement replays the log
before it gets the pending command again, so it stands where the dead one stood.
``rebase(i, x)`` makes ``x`` (e.g. "restore this state") the whole log, keeping replays short.

Test hooks, read by the parent when it hands out a task's first attempt (never a replay):
``HIERZOO_TEST_KILL=KEY`` makes the worker running that task SIGKILL itself (what a solver
segfault does), ``HIERZOO_TEST_HANG=KEY`` makes it sleep forever (an endless loop). In slot
mode a command's key is ``SLOT:N``, its worker's N-th command (from 1).

``ray``: ``local`` starts a Ray cluster on this machine with ``workers`` CPUs, anything else
joins one (``auto``, ``ray://…``, ``HOST:PORT``); every node needs hierzoo at the driver's
commit importable. Each actor takes one CPU and is never restarted by Ray: the pool does it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from multiprocessing import forkserver
from multiprocessing.connection import wait as wait_connections
from pathlib import Path
from typing import Any

#: Attempts per task (deaths and missed deadlines together) before the run ends.
MAX_ATTEMPTS = 3
KILL_ENV = "HIERZOO_TEST_KILL"
HANG_ENV = "HIERZOO_TEST_HANG"
#: Seconds a new worker may take to start (imports, initializer) before it counts as dead.
START_TIMEOUT = 600.0
#: The niceness of a ``--ray local`` cluster's workers (Ray's default is 15). For a cluster of
#: your own, ``RAY_worker_niceness=0 ray start ...`` does the same.
WORKER_NICENESS = 0
_PING = "ping"
#: What the local engine's forkserver imports once, so that a new worker is a fork of a
#: process that has them (~0.05 s) instead of a fresh interpreter importing grid2op and torch
#: (~3 s of CPU per worker).
PRELOAD = ("hierzoo.evaluation.episodes", "hierzoo.training.collector",
           "hierzoo.training.imitation")
#: The forkserver's threading environment unless the user set it: one worker per core, so
#: numpy's OpenBLAS and OpenMP stay single-threaded in each (forked workers would otherwise
#: start their own BLAS threads on first use, which the soak counts as growth).
SERVER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class WorkerFailedError(RuntimeError):
    """A task killed or hung its worker on every attempt."""


class TaskError(RuntimeError):
    """A task raised in its worker (the worker's traceback is the message)."""


class _Lost(Exception):
    """A worker's answer will never come: it is dead (the reason is the message)."""


def _hook(label: str) -> str | None:
    """What the test hooks ask of a task's first attempt: ``kill``, ``hang`` or nothing."""
    for env, action in ((KILL_ENV, "kill"), (HANG_ENV, "hang")):
        if os.environ.get(env, "").strip() == label:
            return action
    return None


def _run(task: Callable[[Any], Any], payload: Any, hook: str | None,
         init_error: str | None) -> tuple[str, Any]:
    """A worker's side of one task: its answer as ``(status, payload)``."""
    if hook == "kill":  # what a solver segfault or the OOM killer does: no cleanup, no message
        os.kill(os.getpid(), signal.SIGKILL)
    while hook == "hang":  # a solver in an endless loop: alive, silent
        time.sleep(3600)
    if init_error is not None:
        return "error", init_error
    try:
        return "ok", task(payload)
    except Exception:  # noqa: BLE001 - the parent raises it as a TaskError
        return "error", traceback.format_exc()


def _init(initializer: Callable[..., Any] | None, initargs: tuple) -> str | None:
    """Run the initializer; its traceback (reported with every task) if it raised."""
    try:
        if initializer is not None:
            initializer(*initargs)
        return None
    except Exception:  # noqa: BLE001 - every task of this worker reports it
        return traceback.format_exc()


# ----- engine 1: local processes --------------------------------------------------------------
def _serve(conn: Any, task: Callable, initializer: Callable | None, initargs: tuple,
           environ: dict[str, str]) -> None:
    """A worker process: take the parent's environment as it is now (the forkserver holds
    the one of its own start), initialise, then answer each message until told to stop."""
    os.environ.clear()
    os.environ.update(environ)
    init_error = _init(initializer, initargs)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, KeyboardInterrupt):
            return
        if msg is None:
            return
        if msg == _PING:
            conn.send(("ok", (os.getpid(), os.nice(0))))
            continue
        conn.send(_run(task, *msg, init_error))


class _Process:
    def __init__(self, ctx: Any, task: Callable, initializer: Callable | None,
                 initargs: tuple) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, daemon=True,
                                args=(child, task, initializer, initargs, dict(os.environ)))
        self.proc.start()
        child.close()
        self.pid = self.proc.pid


class ProcessEngine:
    """Processes forked from a forkserver that has imported :data:`PRELOAD` and nothing
    else (a fork of this process, which may hold Ray, torch threads or a grid2op env, is
    not safe), one pipe each. The server's working directory and ``sys.path`` are set from
    this process's by multiprocessing, its environment by :func:`_serve`. ``spawn``: a
    fresh interpreter per worker instead (hierzoo's pools before; eval/bench.py compares)."""

    name = "local pool"

    def __init__(self, start_method: str = "forkserver") -> None:
        self.ctx = mp.get_context(start_method)
        if start_method != "forkserver":
            return
        self.ctx.set_forkserver_preload(list(PRELOAD))
        added = {k: v for k, v in SERVER_ENV.items() if k not in os.environ}
        os.environ.update(added)  # the server inherits the environment it starts in
        try:
            forkserver.ensure_running()
        finally:
            for k in added:
                del os.environ[k]

    def start(self, task: Callable, initializer: Callable | None, initargs: tuple) -> _Process:
        return _Process(self.ctx, task, initializer, initargs)

    def send(self, w: _Process, msg: Any) -> None:
        try:
            w.conn.send(msg)
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass  # dead: recv says so

    def wait(self, ws: Sequence[_Process], timeout: float | None) -> list[_Process]:
        handles = {}
        for w in ws:
            handles[w.conn] = handles[w.proc.sentinel] = w
        ready = wait_connections(list(handles), timeout)
        return list({id(handles[h]): handles[h] for h in ready}.values())

    def recv(self, w: _Process) -> tuple[str, Any]:
        try:
            if w.conn.poll():
                return w.conn.recv()
        except (EOFError, OSError):
            pass
        w.proc.join(timeout=5)  # its pipe can close before the OS has reaped it
        raise _Lost(f"exit code {w.proc.exitcode}")

    def kill(self, w: _Process) -> None:
        if w.proc.is_alive():
            w.proc.kill()
        w.proc.join(timeout=5)
        w.conn.close()

    def stop(self, ws: Sequence[_Process]) -> None:
        for w in ws:
            self.send(w, None)
        for w in ws:
            w.proc.join(timeout=2)
            self.kill(w)


# ----- engine 2: Ray actors -------------------------------------------------------------------
class RayError(RuntimeError):
    """``--ray`` cannot be honoured: Ray is not installed, or no cluster at that address."""


def connect(address: str, num_cpus: int) -> Any:
    """Ray, initialised once per process: ``local`` starts a ``num_cpus`` cluster here."""
    try:
        import ray
    except ImportError:
        raise RayError("--ray needs Ray: pip install -e '.[ray]'") from None
    if not ray.is_initialized():
        kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                                      logging_level="error")
        if address == "local":  # actors import this checkout's hierzoo, as the driver does
            root = str(Path(__file__).resolve().parent.parent)
            path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
            # Ray runs its workers at nice 15: on a machine shared with other work they get
            # a sliver of the CPU (measured here: episodes 7.6x slower than the local pool's
            # under a load of 10); a cluster started for this run runs them as its driver.
            ray.init(num_cpus=num_cpus, runtime_env={"env_vars": {"PYTHONPATH": path}},
                     _system_config={"worker_niceness": WORKER_NICENESS}, **kwargs)
        else:
            _reachable(address)
            try:
                ray.init(address=address, **kwargs)
            except (ValueError, ConnectionError) as exc:
                first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
                raise RayError(f"--ray {address!r}: no Ray cluster there ({first}): give "
                               "'local' (a cluster of this machine), 'auto' or host:port of "
                               "a running head node") from None
    return ray


def _reachable(address: str, timeout: float = 5.0) -> None:
    """A :class:`RayError` at once when nothing listens at a ``host:port`` address (Ray
    itself retries for minutes before it says so); other forms (``auto``) are Ray's to
    resolve."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise RayError(f"--ray {address!r}: nothing listens there ({exc.strerror or exc}): "
                       "start the head node (ray start --head) or give 'local' for a cluster "
                       "of this machine") from None


def ray_cpus(address: str, num_cpus: int) -> int:
    """The CPUs of the Ray cluster at ``address`` (``local``: one of ``num_cpus`` started)."""
    return int(connect(address, num_cpus).cluster_resources().get("CPU", 1))


def shutdown_ray() -> None:
    """Disconnect from Ray (a ``local`` cluster stops with it)."""
    import ray

    if ray.is_initialized():
        ray.shutdown()


class WorkerActor:
    """A Ray actor: the initializer once, then tasks, like a worker process."""

    def __init__(self, task: Callable, initializer: Callable | None, initargs: tuple) -> None:
        self.task = task
        self.init_error = _init(initializer, initargs)

    def run(self, payload: Any, hook: str | None) -> tuple[str, Any]:
        return _run(self.task, payload, hook, self.init_error)

    def ping(self) -> tuple[str, tuple[int, int]]:
        return "ok", (os.getpid(), os.nice(0))


def _writable(x: Any) -> Any:
    """Ray hands back numpy arrays as read-only views of its object store: copies."""
    if isinstance(x, tuple | list):
        return type(x)(_writable(v) for v in x)
    if isinstance(x, dict):
        return {k: _writable(v) for k, v in x.items()}
    if type(x).__module__ == "numpy" and hasattr(x, "flags") and not x.flags.writeable:
        return x.copy()
    return x


class _Actor:
    def __init__(self, handle: Any) -> None:
        self.handle, self.ref = handle, None


class RayEngine:
    """One Ray actor per worker, each with one CPU, none restarted by Ray."""

    def __init__(self, address: str, num_cpus: int) -> None:
        self.ray = connect(address, num_cpus)
        self.remote = self.ray.remote(num_cpus=1, max_restarts=0)(WorkerActor)
        self.name = f"Ray cluster ({address})"
        deadline = time.time() + 30  # a previous pool's killed actors free theirs late
        while (free := self.ray.available_resources().get("CPU", 0)) < num_cpus \
                and time.time() < deadline:
            time.sleep(0.2)
        if free < num_cpus:  # the actors would wait for CPUs forever
            raise RayError(f"--ray {address}: {num_cpus} actors need as many free CPUs, "
                           f"the cluster has {free:g}")

    def start(self, task: Callable, initializer: Callable | None, initargs: tuple) -> _Actor:
        return _Actor(self.remote.remote(task, initializer, initargs))

    def send(self, w: _Actor, msg: Any) -> None:
        w.ref = w.handle.ping.remote() if msg == _PING else w.handle.run.remote(*msg)

    def wait(self, ws: Sequence[_Actor], timeout: float | None) -> list[_Actor]:
        refs = {w.ref: w for w in ws}
        done, _ = self.ray.wait(list(refs), num_returns=1, timeout=timeout)
        if done:
            done, _ = self.ray.wait(list(refs), num_returns=len(refs), timeout=0)
        return [refs[r] for r in done]

    def recv(self, w: _Actor) -> tuple[str, Any]:
        ref, w.ref = w.ref, None
        try:
            out = self.ray.get(ref)
        except self.ray.exceptions.RayTaskError:
            raise  # the task's own error travels as ("error", traceback) instead
        except self.ray.exceptions.RayError as exc:  # actor, node or object lost
            raise _Lost(type(exc).__name__) from None
        status, payload = out
        return status, _writable(payload)

    def kill(self, w: _Actor) -> None:
        self.ray.kill(w.handle, no_restart=True)

    def stop(self, ws: Sequence[_Actor]) -> None:
        if not self.ray.is_initialized():  # at exit, Ray may have shut down first
            return
        for w in ws:
            self.kill(w)


# ----- the pool -------------------------------------------------------------------------------
class WorkerPool:
    """``workers`` supervised workers (processes, or Ray actors with ``ray``): see the module
    docstring for the API."""

    def __init__(self, task: Callable[[Any], Any], workers: int = 1, *,
                 initializer: Callable[..., Any] | None = None, initargs: tuple = (),
                 slot_initargs: Sequence[tuple] | None = None, ray: str | None = None,
                 task_timeout: float | None = None, max_attempts: int = MAX_ATTEMPTS,
                 start_method: str = "forkserver") -> None:
        if task_timeout is not None and task_timeout <= 0:
            raise ValueError(f"task_timeout must be > 0 seconds, got {task_timeout}")
        self.size = len(slot_initargs) if slot_initargs is not None else workers
        if self.size < 1:
            raise ValueError(f"a worker pool needs at least 1 worker, got {self.size}")
        self.task, self.initializer = task, initializer
        self.initargs = [tuple(initargs) + tuple(slot_initargs[i] if slot_initargs else ())
                         for i in range(self.size)]
        self.task_timeout, self.max_attempts = task_timeout, max_attempts
        self.engine: ProcessEngine | RayEngine = (RayEngine(ray, self.size) if ray
                                                  else ProcessEngine(start_method))
        self.retries = 0
        """Tasks run again because their worker died, over the pool's life."""
        self.timeouts = 0
        """Tasks run again because their worker missed the deadline (and was killed)."""
        self.replays: dict[int, dict[str, int]] = {}
        """The last :meth:`imap`'s replayed tasks: index → ``{"retries", "timeouts"}``."""
        self._workers: list[Any] = [None] * self.size
        self._info: list[tuple[int, int]] = [(0, 0)] * self.size
        self._logs: list[list[Any]] = [[] for _ in range(self.size)]
        self._sent = [0] * self.size
        self._pending: dict[int, tuple[Any, str, float | None]] = {}
        self._start(range(self.size))

    # -- lifecycle
    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def engine_name(self) -> str:
        return self.engine.name

    @property
    def _late(self) -> str:
        return f"no answer in {self.task_timeout:g} s" if self.task_timeout else "no answer"

    def _deadline(self, seconds: float | None) -> float | None:
        return None if seconds is None else time.monotonic() + seconds

    def _start(self, slots: Sequence[int]) -> None:
        """Start the workers of ``slots`` and wait until each has initialised (a ping)."""
        for s in slots:
            self._workers[s] = self.engine.start(self.task, self.initializer, self.initargs[s])
            self.engine.send(self._workers[s], _PING)
        for s in slots:
            for attempt in range(self.max_attempts):
                status, out = self._await(s, self._deadline(max(START_TIMEOUT,
                                                                 self.task_timeout or 0)))
                if status == "ok":
                    self._info[s] = out
                    break
                if attempt + 1 == self.max_attempts:
                    raise WorkerFailedError(f"hierzoo: a worker {status} starting "
                                            f"{self.max_attempts} times ({out}): giving up")
                self.engine.kill(self._workers[s])
                self._workers[s] = self.engine.start(self.task, self.initializer,
                                                     self.initargs[s])
                self.engine.send(self._workers[s], _PING)

    def _await(self, s: int, deadline: float | None) -> tuple[str, Any]:
        """Slot ``s``'s answer: ``("ok"|"error", payload)``, or ``("died"|"hung", reason)``."""
        w = self._workers[s]
        timeout = None if deadline is None else max(deadline - time.monotonic(), 0)
        if not self.engine.wait([w], timeout):
            return "hung", self._late
        try:
            return self.engine.recv(w)
        except _Lost as exc:
            return "died", str(exc)

    def _replace(self, s: int) -> None:
        self.engine.kill(self._workers[s])
        self._start([s])

    def _failed(self, s: int, status: str, reason: str, label: str, attempt: int) -> None:
        """Count a death or a missed deadline, replace the worker; raise after the last try."""
        self._replace(s)
        what = "died" if status == "died" else "missed its deadline"
        if attempt + 1 >= self.max_attempts:
            raise WorkerFailedError(f"hierzoo: {label} killed or hung its worker "
                                    f"{self.max_attempts} times (last: {what}, {reason}): "
                                    "giving up")
        if status == "died":
            self.retries += 1
            count = f"retry {self.retries}"
        else:
            self.timeouts += 1
            count = f"timeout {self.timeouts}"
        print(f"hierzoo: a worker {what} ({reason}) running {label}; replaced, running it "
              f"again ({count})", file=sys.stderr)

    def pids(self) -> list[int]:
        return [pid for pid, _ in self._info]

    def niceness(self) -> list[int]:
        return [nice for _, nice in self._info]

    def ping(self) -> int:
        """One round trip to idle worker 0, running nothing (the engine's own cost); its pid."""
        self.engine.send(self._workers[0], _PING)
        status, out = self._await(0, self._deadline(self.task_timeout))
        if status != "ok":
            raise WorkerFailedError(f"hierzoo: worker 0 {status} answering a ping ({out})")
        return out[0]

    def close(self) -> None:
        """Stop every worker (the pool is not usable after)."""
        self.engine.stop([w for w in self._workers if w is not None])
        self._workers = [None] * self.size

    # -- independent tasks
    def imap(self, tasks: Sequence[Any], label: Callable[[Any], str] | None = None,
             key: Callable[[Any], object] | None = None) -> Iterator[tuple[int, Any]]:
        """``(index, result)`` of every task as it finishes; tasks are handed out in order to
        whichever worker is free. A death or missed deadline replays the task first.
        ``label(task)`` names it in messages, ``key(task)`` is what the test hooks match
        (both default to the task's index)."""
        labels = [f"task {i}" if label is None else label(t) for i, t in enumerate(tasks)]
        hooks = [_hook(str(i if key is None else key(t))) for i, t in enumerate(tasks)]
        pending = deque((i, 0) for i in range(len(tasks)))
        self.replays = {}
        busy: dict[int, tuple[int, int, float | None]] = {}  # slot → (task, attempt, deadline)
        try:
            while pending or busy:
                for s in range(self.size):
                    if s not in busy and pending:
                        i, attempt = pending.popleft()
                        hook = hooks[i] if attempt == 0 else None
                        self.engine.send(self._workers[s], (tasks[i], hook))
                        busy[s] = (i, attempt, self._deadline(self.task_timeout))
                deadlines = [d for _, _, d in busy.values() if d is not None]
                timeout = (max(min(deadlines) - time.monotonic(), 0) if deadlines else None)
                ready = {id(w) for w in self.engine.wait([self._workers[s] for s in busy],
                                                         timeout)}
                now = time.monotonic()
                for s in list(busy):
                    i, attempt, deadline = busy[s]
                    if id(self._workers[s]) in ready:
                        try:
                            status, out = self.engine.recv(self._workers[s])
                        except _Lost as exc:
                            status, out = "died", str(exc)
                    elif deadline is not None and now >= deadline:
                        status, out = "hung", self._late
                    else:
                        continue
                    del busy[s]
                    if status == "ok":
                        yield i, out
                    elif status == "error":
                        raise TaskError(f"{labels[i]} failed in a worker:\n{out}")
                    else:
                        self._failed(s, status, out, labels[i], attempt)
                        counts = self.replays.setdefault(i, {"retries": 0, "timeouts": 0})
                        counts["retries" if status == "died" else "timeouts"] += 1
                        pending.appendleft((i, attempt + 1))
        finally:
            for s in busy:  # abandoned mid-run: those workers' results would come late
                self._replace(s)

    # -- one stateful worker per slot
    def submit(self, s: int, payload: Any) -> None:
        """Send ``payload`` to worker ``s`` (one command at a time per worker)."""
        self._sent[s] += 1
        label = f"{s}:{self._sent[s]}"
        self._pending[s] = (payload, label, self._deadline(self.task_timeout))
        self.engine.send(self._workers[s], (payload, _hook(label)))

    def ready(self, slots: Sequence[int]) -> list[int]:
        """The slots among ``slots`` whose answer (or death, or missed deadline) has come;
        blocks until one has."""
        deadlines = [self._pending[s][2] for s in slots if self._pending[s][2] is not None]
        timeout = max(min(deadlines) - time.monotonic(), 0) if deadlines else None
        ready = {id(w) for w in self.engine.wait([self._workers[s] for s in slots], timeout)}
        now = time.monotonic()
        return sorted(s for s in slots if id(self._workers[s]) in ready
                      or (self._pending[s][2] is not None and now >= self._pending[s][2]))

    def result(self, s: int, label: Callable[[Any], str] = lambda x: f"{x!r:.60}") -> Any:
        """Worker ``s``'s answer to its pending command; a dead or hung worker is replaced,
        replayed to where it stood and sent the command again."""
        payload, _, deadline = self._pending.pop(s)
        name = f"worker {s}'s {label(payload)}"
        status, out = self._await(s, deadline)
        attempt = 0
        while status in ("died", "hung"):
            self._failed(s, status, out, name, attempt)
            attempt += 1
            status, out = self._replay(s)
            if status == "ok":
                self.engine.send(self._workers[s], (payload, None))
                status, out = self._await(s, self._deadline(self.task_timeout))
        if status == "error":
            raise TaskError(f"{name} failed in a worker:\n{out}")
        self._logs[s].append(payload)
        return out

    def _replay(self, s: int) -> tuple[str, Any]:
        """Send a fresh worker ``s`` its log; the first failure's status, or ``ok``."""
        for payload in self._logs[s]:
            self.engine.send(self._workers[s], (payload, None))
            status, out = self._await(s, self._deadline(self.task_timeout))
            if status == "error":
                raise TaskError(f"worker {s}'s replacement failed replaying "
                                f"{payload!r:.60}:\n{out}")
            if status != "ok":
                return status, out
        return "ok", None

    def rebase(self, s: int, payload: Any | None) -> None:
        """Worker ``s``'s log becomes ``[payload]`` (nothing with None): a replacement
        replays only that from now on."""
        self._logs[s] = [] if payload is None else [payload]
