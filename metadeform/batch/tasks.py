"""The work of one task, in a worker process (a process of the local pool or a Dask worker).

A task is a whole file (:func:`process_file`, which calls :func:`metadeform.process.deform_file`)
or, for a file split across workers, one piece of it or its finishing step
(:mod:`metadeform.batch.split`). A task never raises for a bad file: it returns the file's report
line with status ``failed`` and the one-line reason. Every output goes through a temporary file
and a rename, so a task that fails or is stopped leaves no partial output.

The deformer is built once per worker process and spec (baked grids are read once, an exact mesh's
Open3D scene is built once), and checks before each chunk whether the batch is being abandoned:
a local worker is told by SIGTERM, a Dask worker by a :class:`distributed.Event` named in the
:class:`Context`. The task then raises :class:`Abandoned` through the writer, which removes its
temporary file, and returns ``{"status": "abandoned"}``. A task is committed just before its
output is renamed into place (:func:`metadeform.io._atomic.before_replace`): a signal from then on
lets it finish and report the file, so that no output is ever left without its report line.
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing.util
import os
import shutil
import tempfile
import time
import warnings
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import io
from ..deformer import Deformer, FoldWarning
from ..errors import MetadeformError, MetadeformWarning
from ..io._atomic import before_replace
from ..process import deform_file
from . import storage
from .report import new_row

__all__ = ["Context", "FileTask", "Abandoned", "process_file", "running", "request_stop", "reason"]


@dataclass(frozen=True)
class Context:
    """What every task of a batch shares; sent once to each worker.

    Attributes
    ----------
    spec : dict
        The workers' spec (:attr:`metadeform.batch.cache.Prepared.spec`).
    spec_sha256 : str
    threads : int
        Threads of each worker's deformer.
    check : bool
        Compute ``min_det`` and ``folded``.
    keep_normals : bool
        Leave normals as they are (instead of J^-T n).
    drop_attributes : bool
        In a conversion, drop what the output format cannot hold (with a warning).
    columns : str or None
        Column names of text inputs.
    chunk : int
        Points per streamed chunk.
    crs : str, int or None
        ``--crs``: the CRS of the inputs' coordinates (the spec's own ``"crs"`` is in ``spec``).
    stop_event : str or None
        Name of the Dask event that abandons the batch (None in the local pool).
    """

    spec: dict
    spec_sha256: str
    threads: int = 1
    check: bool = False
    keep_normals: bool = False
    drop_attributes: bool = False
    columns: str | None = None
    chunk: int = io.DEFAULT_CHUNK
    stop_event: str | None = None
    crs: str | int | None = None


@dataclass(frozen=True)
class FileTask:
    """One whole file: its index in the batch, its input and output (see :class:`~metadeform.batch.inputs.Item`)."""

    index: int
    source: str
    path: str
    output: str
    rel: str


class Abandoned(BaseException):
    """The batch is being abandoned (a signal): the task stops where it is."""


_stop = False
_in_task = False
_committed = False  # the task's output is complete: finish the task (hashes, report line), do not abandon
_deformers: OrderedDict[tuple[str, int], Deformer] = OrderedDict()
_grid_copies: dict[str, str] = {}


def request_stop(signum: int = 0, frame: Any = None) -> None:
    """Signal handler of local workers: abandon the task in progress (and any later one), unless
    its output is already complete (then the task ends normally and its line is reported)."""
    global _stop
    _stop = True
    if _in_task and not _committed:
        raise Abandoned(signum)


def _commit() -> None:
    global _committed
    _committed = True


def _event_set(name: str) -> bool:
    try:
        from distributed import Event

        return bool(Event(name).is_set())
    except Exception:  # no scheduler to ask: go on
        return False


def checkpoint(ctx: Context) -> None:
    """Raise :class:`Abandoned` when the batch is being abandoned."""
    if _stop or (ctx.stop_event is not None and _event_set(ctx.stop_event)):
        raise Abandoned()


class _Checked(Deformer):
    """A deformer that looks for abandonment before each chunk it deforms."""

    ctx: Context | None = None

    def __call__(self, points: Any, *, weights: Any = None, out: Any = None) -> np.ndarray:
        if self.ctx is not None:
            checkpoint(self.ctx)
        return super().__call__(points, weights=weights, out=out)

    def deform_with_normals(self, points: Any, normals: Any, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        if self.ctx is not None:
            checkpoint(self.ctx)
        return super().deform_with_normals(points, normals, **kw)


def _local_spec(spec: dict) -> dict:
    """The spec with grid files named by URL replaced by local copies (made once per process)."""
    entries = []
    for e in spec.get("constraints", []):
        p = e.get("path") if isinstance(e, dict) else None
        if isinstance(p, str) and storage.is_url(p):
            if p not in _grid_copies:
                d = tempfile.mkdtemp(prefix="metadeform-grid-")
                # removed when the process ends: atexit for a main process, a multiprocessing
                # finalizer for a worker process (which ends without running atexit)
                atexit.register(shutil.rmtree, d, True)
                multiprocessing.util.Finalize(None, shutil.rmtree, args=(d, True), exitpriority=1)
                local = os.path.join(d, os.path.basename(p))
                fs, inner = storage.filesystem(p)
                fs.get_file(inner, local)
                _grid_copies[p] = local
            e = dict(e, path=_grid_copies[p])
        entries.append(e)
    return dict(spec, constraints=entries)


_malloc_tuned = False
#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def tune_malloc() -> bool:
    """Undo, in this process, what ``MALLOC_TRIM_THRESHOLD_`` in the environment does to streaming.

    Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``. Setting that variable
    turns off glibc's adaptive mmap threshold, so every array of a chunk (tens of MB) becomes a
    fresh ``mmap``: its pages are faulted in and zeroed again for every chunk, which made each file
    25 % slower on a Dask worker than in the local pool. With the variable set, this sets the
    threshold to where glibc's adaptive rule takes it (32 MiB, its maximum) and the trim threshold
    to twice that, so freed chunk arrays are reused, and at most 64 MiB of free memory stays with
    the process. Called once per process, by the first task; does nothing without the variable or
    off glibc. Returns whether it changed anything.
    """
    global _malloc_tuned
    if _malloc_tuned or "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return False
    _malloc_tuned = True
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20) == 1
        return bool(libc.mallopt(_M_TRIM_THRESHOLD, 64 << 20) == 1 and ok)
    except (OSError, AttributeError):  # not glibc
        return False


def deformer(ctx: Context) -> _Checked:
    """The deformer of ``ctx``'s spec, built once per worker process."""
    tune_malloc()
    key = (ctx.spec_sha256, ctx.threads)
    d = _deformers.get(key)
    if d is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FoldWarning)  # said once, by the parent
            d = _Checked.from_spec(_local_spec(ctx.spec), threads=ctx.threads)
        _deformers[key] = d
        while len(_deformers) > 4:
            _deformers.popitem(last=False)
    assert isinstance(d, _Checked)
    d.ctx = ctx
    return d


def reason(exc: BaseException, path: str, names: dict[str, str] | None = None) -> str:
    """The one-line reason of a failure, naming the file.

    ``names`` maps local staging paths back to the URLs they stand for.
    """
    if isinstance(exc, MemoryError) and not isinstance(exc, MetadeformError):
        msg = "out of memory"
    elif isinstance(exc, OSError) and not isinstance(exc, MetadeformError):
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        msg = f"{where}{exc.strerror or exc}"
    elif isinstance(exc, MetadeformError):
        msg = str(exc)
    else:
        msg = f"{type(exc).__name__}: {exc}"
    msg = " ".join(msg.split()) or type(exc).__name__
    for local, url in (names or {}).items():
        msg = msg.replace(local, url)
    return msg if path in msg else f"{path}: {msg}"


def _columns(ctx: Context, path: str) -> str | None:
    ext = os.path.splitext(path)[1].lower()
    return ctx.columns if ctx.columns is not None and io.EXTENSIONS.get(ext) == "xyz" else None


def process_file(ctx: Context, task: FileTask) -> dict[str, Any]:
    """Deform one file (streamed where the output has the input's format) and hash both files.

    Returns
    -------
    dict
        The file's report line (:data:`metadeform.batch.report.KEYS`), plus ``_warnings``: the
        messages of the warnings raised (e.g. what a conversion dropped).
    """
    t0 = time.perf_counter()
    row = new_row(task.source, task.rel, ctx.spec_sha256)
    names: dict[str, str] = {}
    caught: list[warnings.WarningMessage] = []
    try:
        checkpoint(ctx)
        d = deformer(ctx)
        with storage.local_input(task.path) as src, storage.local_output(task.output) as dst:
            names = {src: task.source, dst: task.output}
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", MetadeformWarning)
                r = deform_file(
                    d,
                    src,
                    dst,
                    columns=_columns(ctx, src),
                    drop_attributes=ctx.drop_attributes,
                    keep_normals=ctx.keep_normals,
                    check=ctx.check,
                    chunk=ctx.chunk,
                    crs=ctx.spec.get("crs"),
                    file_crs=ctx.crs,
                )
            _commit()
            row.update(
                status="ok",
                points=r.points,
                moved=r.moved,
                displaced=r.displaced,
                nonfinite=r.nonfinite,
                min_det=r.min_det,
                folded=r.folded,
                dropped=list(r.dropped),
                crs=r.crs,
                output_sha256=storage.sha256(dst),
                input_sha256=storage.sha256(src),
            )
    except Abandoned:
        return {"status": "abandoned"}
    except Exception as exc:
        row.update(status="failed", error=reason(exc, task.source, names), output_sha256=None)
        if row["input_sha256"] is None:
            with contextlib.suppress(Exception):  # unreadable: no hash
                row["input_sha256"] = storage.sha256(task.path)
    row["seconds"] = time.perf_counter() - t0
    row["_warnings"] = [" ".join(str(w.message).split()) for w in caught if issubclass(w.category, Warning)]
    return row


@contextlib.contextmanager
def running() -> Iterator[None]:
    """The scope of one task (see :func:`metadeform.batch.runner.run_task`): a signal inside it asks
    the task to stop at its next checkpoint, and the task counts as committed once its output is
    renamed into place."""
    global _in_task, _committed
    _in_task, _committed = True, False
    try:
        with before_replace(_commit):  # committed as the output is renamed into place
            yield
    finally:
        _in_task = _committed = False
