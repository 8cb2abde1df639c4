"""The Dask runner: the same tasks on a dask.distributed cluster (``--scheduler tcp://HOST:PORT``).

* A :class:`distributed.Client` connects to the scheduler; every file, and every piece of a split
  file, is one task (``client.submit``).
* The :class:`~metadeform.batch.tasks.Context` (the workers' spec, which names the baked grids in
  ``OUTDIR/.metadeform/``, and the options) is scattered to every worker once
  (``client.scatter(..., broadcast=True)``); tasks get its future, not a copy. Workers read the
  grid files themselves (once per worker process), as they read the inputs and write the outputs:
  on a file system every worker sees at the same paths, or at fsspec URLs.
* A worker that dies has its tasks run again by the scheduler (``distributed.scheduler.allowed-
  failures`` times, 3 by default, then the file is reported failed with ``KilledWorker``). Outputs
  are written to temporary files and renamed, so a task killed half-way leaves only a hidden
  temporary file, which the batch removes when it ends; report lines are written by the client,
  one per file, whatever the number of attempts. Each task, as it starts on a worker, logs an event
  with its key (``Worker.log_event``) to a topic the client subscribes to: the client counts the
  starts of each task, its line's ``attempts``.
* Abandoning the batch (a signal) sets a :class:`distributed.Event` that running tasks look at
  before each chunk (they stop and remove their temporary file), and cancels the tasks not
  started.

Each task's deformer uses ``ctx.threads`` threads (1 by default: a worker with ``--nthreads N``
runs N files at a time).
"""

from __future__ import annotations

import collections
import contextlib
import os
import queue
import secrets
import time
from dataclasses import replace
from typing import Any

from ..errors import InputError, one_line, require
from . import runner, storage
from .local import Outcome, drain
from .tasks import Context

__all__ = ["DaskRunner", "connect"]


def connect(scheduler: Any, timeout: float = 10.0) -> tuple[Any, bool]:
    """A client of ``scheduler`` (an address, or a :class:`distributed.Client` used as is).

    Returns
    -------
    client : distributed.Client
    own : bool
        True when the client was made here (and is closed with the runner).

    Raises
    ------
    MissingDependencyError
        dask.distributed is not installed.
    InputError
        No scheduler answers at the address, or it has no workers.
    """
    require("distributed", "scheduler: running on a Dask cluster", "pip install 'metadeform[batch]'")
    from distributed import Client

    if isinstance(scheduler, Client):
        client, own = scheduler, False
    else:
        address = os.fspath(scheduler) if isinstance(scheduler, os.PathLike) else scheduler
        if not isinstance(address, str) or not address:
            raise InputError(f"scheduler: expected an address such as tcp://HOST:8786, got {scheduler!r}")
        try:
            client, own = Client(address, timeout=timeout, set_as_default=False), True
        except (OSError, TimeoutError, ValueError) as exc:
            reason = one_line(exc)
            raise InputError(f"scheduler {address}: cannot connect ({reason})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        if own:
            client.close()
        raise InputError(f"scheduler {client.scheduler.address}: no workers ({type(exc).__name__})") from None
    return client, own


def _probe(paths: list[str]) -> dict[str, Any]:
    """On each worker: the metadeform version and which of ``paths`` it sees."""
    import metadeform

    return {"version": metadeform.__version__, "missing": [p for p in paths if not os.path.exists(p)]}


def _nearest_existing(path: str) -> str:
    p = os.path.abspath(path)
    while not os.path.exists(p) and os.path.dirname(p) != p:
        p = os.path.dirname(p)
    return p


def check_workers(client: Any, paths: list[str], out_dir: str) -> None:
    """Check that every worker runs this metadeform and sees the batch's files.

    Parameters
    ----------
    paths : list of str
        Input paths (local ones are checked; URLs are left to the workers).
    out_dir : str
        OUTDIR: its nearest existing folder must exist on every worker.

    Raises
    ------
    InputError
        A worker without metadeform, with another version, or that does not see a path.
    """
    import metadeform

    local = [p for p in paths if not storage.is_url(p)][:1]
    if not storage.is_url(out_dir):
        local.append(_nearest_existing(out_dir))
    try:
        seen = client.run(_probe, local)
    except Exception as exc:
        raise InputError(
            f"scheduler {client.scheduler.address}: the workers cannot run metadeform.batch "
            f"(is metadeform installed there?): {' '.join(str(exc).split()) or type(exc).__name__}"
        ) from None
    for worker, info in sorted(seen.items()):
        if info["version"] != metadeform.__version__:
            raise InputError(
                f"worker {worker}: runs metadeform {info['version']}, this client {metadeform.__version__}"
            )
        if info["missing"]:
            raise InputError(
                f"worker {worker}: does not see {info['missing'][0]} (the workers need the inputs and OUTDIR at "
                "the same paths, on a shared file system, or fsspec URLs)"
            )


def _worker_task(topic: str, kind: str, ctx: Context, *args: Any) -> dict[str, Any]:
    with contextlib.suppress(Exception):  # counting the attempts never fails a task
        from distributed import get_worker

        w = get_worker()
        w.log_event(topic, w.get_current_task())
    return runner.run_task(kind, ctx, *args)


class DaskRunner:
    """Runs tasks on a Dask cluster.

    Parameters
    ----------
    client : distributed.Client
    ctx : Context
        Scattered to every worker once.
    own : bool
        Close the client with the runner.
    """

    def __init__(self, client: Any, ctx: Context, own: bool = False):
        from distributed import Event

        self.client = client
        self._own = own
        self._token = secrets.token_hex(6)
        self.ctx = replace(ctx, stop_event=f"metadeform-batch-{self._token}")
        self._event = Event(self.ctx.stop_event, client=client)
        self._ctx_future = client.scatter(self.ctx, broadcast=True, hash=False)
        threads = sum(client.nthreads().values()) or 1
        #: Tasks kept in flight at once: two per worker thread, so that none waits for the client.
        self.window = max(2, 2 * threads)
        self.where = f"the Dask cluster at {client.scheduler.address} ({threads} worker threads)"
        self._done: queue.Queue[Any] = queue.Queue()
        self._count = 0
        self._futures: set[Any] = set()
        #: task key -> times it started on a worker (events of :func:`_worker_task`)
        self._starts: collections.Counter[str] = collections.Counter()
        self._topic = f"metadeform-batch-{self._token}-starts"
        client.subscribe_topic(self._topic, self._started)

    def _started(self, event: tuple[float, Any]) -> None:
        """An event of the topic (on the client's event loop): a task started on a worker."""
        self._starts[str(event[1])] += 1

    def submit(self, kind: str, *args: Any) -> Any:
        """Submit one task; returns its future."""
        self._count += 1
        key = f"metadeform-{kind}-{self._count}-{self._token}"
        f = self.client.submit(_worker_task, self._topic, kind, self._ctx_future, *args, key=key, pure=False)
        self._futures.add(f)
        f.add_done_callback(self._done.put)
        return f

    def _outcome(self, f: Any) -> Outcome:
        self._futures.discard(f)
        # the start events came before the result, on the same streams (worker -> scheduler ->
        # client); a start whose event was lost with its worker is not counted
        n = max(1, self._starts.pop(str(f.key), 0))
        if f.status == "finished":
            try:
                return Outcome(f, f.result(timeout=60), None, attempts=n)
            except Exception as exc:  # the result was lost with its worker
                return Outcome(f, None, exc, lost=True, attempts=n)
        if f.status == "cancelled":
            return Outcome(f, None, None, lost=True, attempts=n)
        error: BaseException | None
        try:
            error = f.exception(timeout=60)
        except Exception as e:
            error = e
        return Outcome(f, None, error, lost=False, attempts=n)

    def wait(self, timeout: float) -> list[Outcome]:
        """The tasks finished since the last call, waiting up to ``timeout`` seconds for one."""
        return [self._outcome(f) for f in drain(self._done, timeout)]

    def abandon(self, grace: float = 10.0) -> list[Outcome]:
        """Stop every task: running ones stop at their next chunk (removing their temporary
        output), the others do nothing; after ``grace`` seconds the rest are cancelled.
        Returns the tasks that finished meanwhile."""
        with contextlib.suppress(Exception):
            self._event.set()
        out: list[Outcome] = []
        deadline = time.monotonic() + grace
        while self._futures and time.monotonic() < deadline:
            out += self.wait(0.1)
        with contextlib.suppress(Exception):
            self.client.cancel(list(self._futures))
        return out

    def outcome(self, handle: Any) -> Outcome | None:
        """What became of the task ``handle`` if it has ended, else None."""
        return self._outcome(handle) if handle.status in ("finished", "error") else None

    def close(self) -> None:
        """Release the context and close the client (if made by :func:`connect`)."""
        with contextlib.suppress(Exception):
            self.client.cancel([self._ctx_future])
        with contextlib.suppress(Exception):
            self._event.clear()
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic(self._topic)
        if self._own:
            with contextlib.suppress(Exception):
                self.client.close()
