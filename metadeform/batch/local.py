"""The local process pool: ``jobs`` worker processes on this machine.

Workers are forked from a ``forkserver`` process (where the platform has one; ``spawn`` elsewhere):
a process that does no work of its own, started once per Python process (:func:`warm_up`, called
when a batch starts, so that it comes up while the batch is being prepared), which has already
imported metadeform, numpy and the core. A worker then starts in milliseconds instead of the 0.3-0.5
s of a fresh interpreter, and inherits nothing of the parent's threads (the parent may have baked
with TBB threads). Like a spawned one, it runs in the parent's working directory with its
``sys.path``, and it is given the parent's environment as it is when the pool starts (the fork
server's own is the one of its start). Workers get the batch's
:class:`~metadeform.batch.tasks.Context` once, when they start. They ignore SIGINT (Ctrl-C reaches
the whole process group; the parent decides) and stop their task on SIGTERM or SIGHUP
(:func:`metadeform.batch.tasks.request_stop`), which the parent sends them when the batch is
abandoned: the task's temporary output is removed as the exception goes through its writer.

A worker that dies (killed, out of memory) breaks the pool; the pool is started again and the
tasks that were in it are submitted once more (:class:`Outcome` ``lost``), each submission an
attempt in the file's report line.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import signal
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from . import tasks
from .tasks import Context

__all__ = ["LocalRunner", "Outcome", "warm_up"]

_CTX: Context | None = None
#: What the fork server imports once, before it forks any worker.
_PRELOAD = ["metadeform.batch.local"]


def _mp_context() -> Any:
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(_PRELOAD)
        return ctx
    return multiprocessing.get_context("spawn")


def warm_up() -> None:
    """Start the fork server now (if the platform has one and it is not running yet), so that its
    imports overlap the batch's preparation. Returns at once."""
    ctx = _mp_context()
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def _init(ctx: Context, environ: dict[str, str]) -> None:
    global _CTX
    _CTX = ctx
    if os.environ != environ:  # the parent's environment now, not the fork server's at its start
        os.environ.clear()
        os.environ.update(environ)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), tasks.request_stop)


def _call(kind: str, *args: Any) -> dict[str, Any]:
    assert _CTX is not None
    return tasks.run_task(kind, _CTX, *args)


def drain(done: queue.Queue, timeout: float) -> list[Any]:
    """Everything in ``done`` now, after waiting up to ``timeout`` seconds for a first item."""
    try:
        out = [done.get(timeout=timeout)]
    except queue.Empty:
        return []
    with contextlib.suppress(queue.Empty):
        while True:
            out.append(done.get_nowait())
    return out


class Outcome:
    """What became of a task: ``result`` (its dict), or ``error`` (the exception that the runner,
    not the task, raised), with ``lost`` True when the worker running it died, and ``attempts``
    the times it ran (more than 1 where a Dask scheduler ran it again after a worker died; the
    local pool runs a task once per submission)."""

    __slots__ = ("handle", "result", "error", "lost", "attempts")

    def __init__(
        self, handle: Any, result: dict | None, error: BaseException | None, lost: bool = False, attempts: int = 1
    ):
        self.handle, self.result, self.error, self.lost, self.attempts = handle, result, error, lost, attempts


class LocalRunner:
    """Runs tasks in a pool of worker processes.

    Parameters
    ----------
    ctx : Context
        Sent once to each worker.
    jobs : int
        Worker processes (started as tasks come, up to ``jobs``).
    """

    def __init__(self, ctx: Context, jobs: int):
        self.ctx = ctx
        self.jobs = jobs
        #: Tasks kept in flight at once (one per worker, so "in flight" is "being processed").
        self.window = jobs
        self.where = f"{jobs} worker process{'es' if jobs != 1 else ''}"
        self._done: queue.Queue[Future] = queue.Queue()
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self.jobs, mp_context=_mp_context(), initializer=_init, initargs=(self.ctx, dict(os.environ))
        )

    def submit(self, kind: str, *args: Any) -> Future:
        """Submit one task (see :func:`metadeform.batch.tasks.run_task`); returns its handle."""
        try:
            f = self._pool.submit(_call, kind, *args)
        except BrokenProcessPool:  # a worker died: a new pool for the tasks to come
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._start()
            f = self._pool.submit(_call, kind, *args)
        f.add_done_callback(self._done.put)
        return f

    @staticmethod
    def _outcome(f: Future) -> Outcome:
        if f.cancelled():
            return Outcome(f, None, None, lost=True)
        exc = f.exception()
        if exc is None:
            return Outcome(f, f.result(), None)
        return Outcome(f, None, exc, lost=isinstance(exc, BrokenProcessPool))

    def wait(self, timeout: float) -> list[Outcome]:
        """The tasks finished since the last call, waiting up to ``timeout`` seconds for one."""
        return [self._outcome(f) for f in drain(self._done, timeout)]

    def abandon(self, grace: float = 30.0) -> list[Outcome]:
        """Stop every task: the workers get SIGTERM, abandon their task (removing its temporary
        output) and exit. Returns the tasks that finished meanwhile."""
        procs = list(getattr(self._pool, "_processes", {}).values())
        for p in procs:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                if p.pid is not None and p.is_alive():
                    os.kill(p.pid, signal.SIGTERM)
        self._pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + grace
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():  # stuck: its temporary file, if any, is swept by the batch
                with contextlib.suppress(OSError, ValueError, AttributeError):
                    p.kill()
                p.join(5.0)
        self._pool.shutdown(wait=True)  # the results the workers sent last are handed over
        return self._drain()

    def outcome(self, handle: Future) -> Outcome | None:
        """What became of the task ``handle`` if it has ended, else None."""
        return self._outcome(handle) if handle.done() else None

    def _drain(self) -> list[Outcome]:
        out = []
        with contextlib.suppress(queue.Empty):
            while True:
                out.append(self._outcome(self._done.get_nowait()))
        return out

    def close(self) -> None:
        """Stop the workers once the batch is done."""
        self._pool.shutdown(wait=True)
