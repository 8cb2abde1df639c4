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

Workers die with the batch's process, however it ends (SIGKILL included), so that none goes on
writing outputs no report lists or holds the caller's pipes open: each watches the batch's process
(a Linux pidfd, else its pid polled every 0.2 s) from a thread and, when it ends, stops its task as
on SIGTERM (its temporary output removed) and is killed 0.5 s later; on Linux a parent-death
signal (``PR_SET_PDEATHSIG``) also kills it if the fork server that forked it ends. The fork server
ends by itself once the batch's process and every worker are gone (it waits for the end of a pipe
they all hold), and multiprocessing's resource tracker when the fork server has (started without
its warning about the semaphores of a killed process, which it removes anyway). A temporary file
left by a worker killed in a write is removed by the next batch into the same OUTDIR (under its
lock, :mod:`metadeform.batch.lock`).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import select
import signal
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from . import runner, tasks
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
    _start_resource_tracker()
    ctx = _mp_context()
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


#: The warning multiprocessing's resource tracker prints when it removes the semaphores of a
#: process that was killed (SIGKILL) before it could: it cleans them up either way.
_TRACKER_QUIET = "ignore::UserWarning:multiprocessing.resource_tracker"


def _start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (if not running yet) without its warning about
    the semaphores of a killed batch (two lines on the caller's stderr after the batch's own
    process is gone): the tracker removes them, as it always does."""
    if os.name != "posix":
        return
    from multiprocessing import resource_tracker

    added = _TRACKER_QUIET not in sys.warnoptions
    if added:  # (the tracker is started with this process's -W options)
        sys.warnoptions.append(_TRACKER_QUIET)
    try:
        resource_tracker.ensure_running()
    finally:
        if added:
            with contextlib.suppress(ValueError):
                sys.warnoptions.remove(_TRACKER_QUIET)


#: Seconds a worker whose batch process ended has to stop its task before it is killed.
ORPHAN_GRACE = 0.5


def _parent_death_signal() -> None:
    """Linux: SIGKILL this process when the one that forked it ends (the fork server, or the
    batch's process under ``spawn``): ``prctl(PR_SET_PDEATHSIG, SIGKILL)``. Nothing elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1


def _alive(pid: int) -> bool:
    """Whether the process ``pid`` is there (signal 0; another user's process counts as gone: the
    pid was reused)."""
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True


def _orphaned(parent: int, fd: int | None) -> None:
    """The watch thread of a worker: wait for the end of the batch's process ``parent``, then stop
    the task as SIGTERM does (its temporary output removed) and, after :data:`ORPHAN_GRACE`
    seconds, kill this process."""
    if fd is not None:
        with contextlib.suppress(OSError, ValueError):
            select.select([fd], [], [])
    else:
        while _alive(parent):
            time.sleep(0.2)
    with contextlib.suppress(OSError):
        os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(ORPHAN_GRACE)
    os.kill(os.getpid(), signal.SIGKILL)


def _die_with(parent: int) -> None:
    """Make this worker end when the batch's process ``parent`` ends (see the module docstring)."""
    _parent_death_signal()
    if os.name != "posix":  # (no signal 0 to ask with; Windows ends a job's processes itself)
        return
    fd = None
    if hasattr(os, "pidfd_open"):
        with contextlib.suppress(OSError):  # ProcessLookupError: gone already (seen below)
            fd = os.pidfd_open(parent)
    if fd is None and not _alive(parent):
        os.kill(os.getpid(), signal.SIGKILL)
    threading.Thread(target=_orphaned, args=(parent, fd), name="metadeform-parent-watch", daemon=True).start()


def _init(ctx: Context, environ: dict[str, str], parent: int | None = None) -> None:
    global _CTX
    _CTX = ctx
    if parent is not None:
        _die_with(parent)
    if os.environ != environ:  # the parent's environment now, not the fork server's at its start
        os.environ.clear()
        os.environ.update(environ)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), tasks.request_stop)


def _call(kind: str, *args: Any) -> dict[str, Any]:
    assert _CTX is not None
    return runner.run_task(kind, _CTX, *args)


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
            self.jobs,
            mp_context=_mp_context(),
            initializer=_init,
            initargs=(self.ctx, dict(os.environ), os.getpid()),
        )

    def submit(self, kind: str, *args: Any) -> Future:
        """Submit one task (see :func:`metadeform.batch.runner.run_task`); returns its handle."""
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
