"""Running the tasks of a batch on a runner (the local pool or a Dask cluster), in input order.

The engine keeps at most ``runner.window`` tasks in flight, records each file's report line as
its task (or, for a split file, its last piece's finishing task) ends, and on an interrupt
abandons the tasks in flight (:meth:`Engine.abandon`) after recording the files that finished.
A task whose worker died is submitted again (up to :data:`MAX_LOST` times); a file's report line
counts its task's runs in ``attempts`` (those the engine submitted, and those a Dask scheduler
ran again by itself, :attr:`~metadeform.batch.local.Outcome.attempts`).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
import warnings
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from ..errors import MetadeformWarning
from . import split, storage
from .cache import CACHE_DIR
from .inputs import Item
from .local import Outcome
from .progress import Display
from .report import REPORT_NAME, Report, new_row
from .split import SplitPlan
from .tasks import FileTask, reason

__all__ = ["Engine", "Runner", "MAX_LOST", "sweep"]

#: Times a task is submitted again when the worker running it died.
MAX_LOST = 2

_TMP = re.compile(r"^\.(?P<base>.+)\.[0-9a-f]{12}\.tmp")


class Runner(Protocol):
    """What the engine needs of a runner (:class:`~metadeform.batch.local.LocalRunner`,
    :class:`~metadeform.batch.cluster.DaskRunner`)."""

    window: int
    where: str

    def submit(self, kind: str, *args: Any) -> Any: ...

    def wait(self, timeout: float) -> list[Outcome]: ...

    def abandon(self) -> list[Outcome]: ...

    def outcome(self, handle: Any) -> Outcome | None: ...

    def close(self) -> None: ...


@dataclass
class _File:
    task: FileTask
    lost: int = 0  # times submitted again after its worker died
    tries: int = 0  # runs of the task, over every submission


@dataclass
class _Split:
    plan: SplitPlan
    t0: float = 0.0
    left: set[int] = field(default_factory=set)
    failed: str | None = None
    done: bool = False
    reruns: int = 0  # runs of its pieces and finish beyond the first of each
    counts: dict[str, Any] = field(
        default_factory=lambda: {
            "points": 0,
            "moved": 0,
            "displaced": 0,
            "nonfinite": 0,
            "min_det": None,
            "folded": None,
        }
    )


@dataclass
class _Start:
    state: _Split


@dataclass
class _Piece:
    state: _Split
    k: int
    lost: int = 0
    tries: int = 0


@dataclass
class _Finish:
    state: _Split
    lost: int = 0
    tries: int = 0


_Unit = _File | _Start | _Piece | _Finish


class Engine:
    """Runs the files of a batch.

    Parameters
    ----------
    items : sequence of Item
    runner : Runner
    report : Report
    display : Display
    spec_sha256 : str
    """

    def __init__(
        self,
        items: Sequence[Item],
        runner: Runner,
        report: Report,
        display: Display,
        spec_sha256: str,
    ):
        self.items, self.runner, self.report, self.display = items, runner, report, display
        self.spec_sha256 = spec_sha256
        self.in_flight: dict[Any, _Unit] = {}
        self.splits: list[_Split] = []
        self.interrupted = False

    # -- the loop -------------------------------------------------------------------------------
    def run(self, todo: Sequence[int], plans: dict[int, SplitPlan] | None = None) -> None:
        """Run the files ``todo`` (indices into ``items``), those in ``plans`` split into pieces;
        on any exception (a signal), abandon the tasks in flight and re-raise."""
        queue: deque[_Unit] = deque()
        for i in todo:
            p = (plans or {}).get(i)
            if p is not None:
                state = _Split(p)
                self.splits.append(state)
                queue.append(_Start(state))
            else:
                it = self.items[i]
                queue.append(_File(FileTask(i, it.source, it.path, it.output, it.rel)))
        try:
            while queue or self.in_flight:
                while queue and len(self.in_flight) < self.runner.window:
                    self._submit(queue.popleft(), queue)
                for o in self.runner.wait(0.2):
                    self._handle(o, queue)
                self.report.flush()
                self.display.tick()
        except BaseException:
            self.abandon()
            raise

    def _submit(self, u: _Unit, queue: deque[_Unit]) -> None:
        if isinstance(u, _Start):
            s = u.state
            try:
                split.prepare(s.plan)
            except Exception as exc:
                s.done = True
                self._fail(s.plan.index, reason(exc, s.plan.source))
                return
            s.t0 = time.perf_counter()
            s.left = set(range(len(s.plan.pieces)))
            self.display.begin(s.plan.index, s.plan.source)
            queue.extendleft(_Piece(s, k) for k in reversed(range(len(s.plan.pieces))))
            return
        if isinstance(u, _File):
            h = self.runner.submit("file", u.task)
            if u.lost == 0:
                self.display.begin(u.task.index, u.task.source)
        elif isinstance(u, _Piece):
            if u.state.failed is not None:  # another piece failed: this one is not needed
                self._piece_done(u.state, u.k, queue)
                return
            h = self.runner.submit("piece", u.state.plan, u.k)
        else:
            h = self.runner.submit("finish", u.state.plan)
        self.in_flight[h] = u

    def _handle(self, o: Outcome, queue: deque[_Unit]) -> None:
        """Apply a finished task. Its unit leaves ``in_flight`` only once applied, so that a signal
        arriving meanwhile leaves it to :meth:`abandon` (recording a file again is harmless)."""
        u = self.in_flight.get(o.handle)
        if u is None:
            return
        if isinstance(u, (_File, _Piece, _Finish)):
            self._apply(o, u, queue)
        self.in_flight.pop(o.handle, None)

    def _apply(self, o: Outcome, u: _File | _Piece | _Finish, queue: deque[_Unit]) -> None:
        result = o.result
        u.tries += o.attempts
        if result is None:
            if o.lost and u.lost < MAX_LOST:
                u.lost += 1
                queue.appendleft(u)
                return
            source = u.task.source if isinstance(u, _File) else u.state.plan.source
            if o.error is not None:
                msg = reason(o.error, source)
            else:
                msg = f"{source}: the worker process running it died (killed, or out of memory)"
            result = {"status": "failed", "error": msg}
        elif result.get("status") == "abandoned":
            source = u.task.source if isinstance(u, _File) else u.state.plan.source
            result = {"status": "failed", "error": f"{source}: stopped by a signal sent to its worker process"}
        if isinstance(u, _File):
            if "input" in result:
                self._record(u.task.index, dict(result, attempts=u.tries))
            else:
                self._fail(u.task.index, str(result.get("error")), u.tries)
        elif isinstance(u, _Piece):
            s = u.state
            s.reruns += u.tries - 1
            if result.get("status") == "ok":
                c = s.counts
                for k in ("points", "moved", "nonfinite"):
                    c[k] += int(result[k])
                c["displaced"] += int(result.get("displaced", result["moved"]))  # (float coordinates)
                if result.get("min_det") is not None:
                    c["min_det"] = min(result["min_det"], c["min_det"] if c["min_det"] is not None else 1.0)
                    c["folded"] = int(c["folded"] or 0) + int(result["folded"] or 0)
                self.display.points(int(result["points"]))
            elif s.failed is None:
                s.failed = str(result.get("error"))
            self._piece_done(s, u.k, queue)
        else:
            s = u.state
            s.done = True
            s.reruns += u.tries - 1
            if result.get("status") != "ok":
                split.discard(s.plan)
                self._fail(s.plan.index, str(result.get("error")), 1 + s.reruns)
                return
            self._record_split(s, result)

    def _record_split(self, s: _Split, result: dict[str, Any]) -> None:
        p = s.plan
        row = new_row(p.source, p.rel, self.spec_sha256)
        row.update(s.counts)
        row.update(
            status="ok",
            seconds=time.perf_counter() - s.t0,
            attempts=1 + s.reruns,
            input_sha256=result["input_sha256"],
            output_sha256=result["output_sha256"],
        )
        self._record(p.index, row, counted=True)

    def _piece_done(self, s: _Split, k: int, queue: deque[_Unit]) -> None:
        s.left.discard(k)
        if s.left or s.done:
            return
        if s.failed is not None:
            s.done = True
            split.discard(s.plan)
            self._fail(s.plan.index, s.failed, 1 + s.reruns)
        else:
            queue.appendleft(_Finish(s))

    # -- rows -----------------------------------------------------------------------------------
    def _fail(self, index: int, error: str, attempts: int = 1) -> None:
        it = self.items[index]
        row = new_row(it.source, it.rel, self.spec_sha256)
        row.update(status="failed", error=error, attempts=max(1, attempts))
        self._record(index, row)

    def _record(self, index: int, row: dict[str, Any], counted: bool = False) -> None:
        """Record a file's line; ``counted``: its points were shown as its pieces ended."""
        for message in row.pop("_warnings", None) or ():
            warnings.warn(message, MetadeformWarning, stacklevel=2)
        self.report.set(index, row)
        if row.get("status") == "ok" and not counted:
            self.display.points(int(row.get("points") or 0))
        self.display.end(index, row)

    # -- interruption ---------------------------------------------------------------------------
    def abandon(self) -> None:
        """Stop the tasks in flight (no partial output remains); record the files that finished
        meanwhile; remove the temporary outputs of unfinished split files."""
        self.interrupted = True
        finished = self.runner.abandon()
        # Tasks that ended before the signal but were not applied yet (taken from the runner's
        # queue, or applied halfway) are still in flight: ask the runner for each.
        seen = {id(o.handle) for o in finished}
        for h in list(self.in_flight):
            if id(h) not in seen:
                o = self.runner.outcome(h)
                if o is not None:
                    finished.append(o)
        for o in finished:
            u = self.in_flight.pop(o.handle, None)
            r = o.result
            if r is None or r.get("status") not in ("ok", "failed"):
                continue
            if isinstance(u, _File) and "input" in r:
                self._record(u.task.index, dict(r, attempts=u.tries + o.attempts))
            elif isinstance(u, _Finish) and r.get("status") == "ok":
                u.state.done = True
                u.state.reruns += u.tries + o.attempts - 1
                self._record_split(u.state, r)
        for s in self.splits:
            if not s.done:
                split.discard(s.plan)


def sweep(items: Sequence[Item], out_dir: str, folders: Sequence[str] = ()) -> int:
    """Remove the temporary files that writers killed outright (SIGKILL, a machine lost) left
    beside the batch's outputs (hidden ``.<name>.<12 hex>.tmp...`` files of
    :func:`metadeform.io.atomic_path`), in the grid cache ``OUTDIR/.metadeform/``, and in
    ``folders``. Called under the OUTDIR lock (:mod:`metadeform.batch.lock`), when no task of the
    batch runs: when the batch starts (what a batch that died left) and when it ends.

    Parameters
    ----------
    items : sequence of Item
        The batch's files: the temporary files of their outputs (and of the report) are removed.
    out_dir : str
        OUTDIR.
    folders : sequence of str
        Folders relative to OUTDIR where every temporary file is removed (those of a batch that
        died holding the lock, whose files this batch may not have).

    Returns
    -------
    int
        Files removed.
    """
    names: dict[str, set[str] | None] = {}  # folder -> the outputs whose temporaries go; None: all
    for it in items:
        if not storage.is_url(it.output):
            d, b = os.path.split(it.output)
            bases = names.setdefault(d, set())
            if bases is not None:
                bases.add(b)
    if not storage.is_url(out_dir):
        bases = names.setdefault(out_dir, set())
        if bases is not None:
            bases.add(REPORT_NAME)
        names[os.path.join(out_dir, CACHE_DIR)] = None
        root = os.path.realpath(out_dir)
        for rel in folders:
            d = os.path.normpath(os.path.join(out_dir, rel))
            real = os.path.realpath(d)
            if real == root or real.startswith(root.rstrip(os.sep) + os.sep):  # never outside OUTDIR
                names[d] = None
    removed = 0
    for d, keep in names.items():
        try:
            entries = list(os.scandir(d))
        except OSError:
            continue
        for e in entries:
            m = _TMP.match(e.name)
            if m and (keep is None or m.group("base") in keep) and e.is_file(follow_symlinks=False):
                with contextlib.suppress(OSError):
                    os.unlink(e.path)
                    removed += 1
    return removed
