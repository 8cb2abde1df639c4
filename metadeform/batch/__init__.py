"""Batch processing (``metadeform batch``): one spec over folders of scans, with one bake, a
progress display, a report, resume, and Dask beyond one machine.

>>> from metadeform import batch
>>> rows = batch.run("spec.json", ["scans/"], "out/", jobs=4)          # doctest: +SKIP
>>> [r["input"] for r in rows if r["status"] == "failed"]               # doctest: +SKIP

=============  ==========================================================================================
``inputs``     files, folders (``recursive``) and glob patterns; outputs mirroring their paths
``cache``      mesh and points constraints baked once into ``OUTDIR/.metadeform/<key>.vdb``
``tasks``      the work of one task in a worker (:func:`metadeform.process.deform_file`)
``split``      files too large for one worker, split across workers (binary PLY, ``.npy``)
``local``      the local process pool (``jobs`` processes)
``cluster``    a dask.distributed cluster (``scheduler``)
``engine``     tasks in flight, report lines in input order, interruption, the temporary files' sweep
``lock``       ``OUTDIR/.metadeform/lock``: one batch at a time into an OUTDIR
``report``     ``OUTDIR/report.jsonl``, resume, the summary table
``progress``   the live bar (rich), plain lines, or nothing
=============  ==========================================================================================

The order of a run: the arguments, the inputs and the spec are checked, the scheduler (if any) is
reached and the constraints are baked in memory, and only then is anything written (OUTDIR, the
grid cache, the outputs, the report), so a usage or spec error leaves nothing behind. Each file's
failure (a corrupt, truncated, unsupported or unreadable file) is its report line's ``error``; the
batch goes on. Inputs are never modified.

One batch at a time writes into an OUTDIR: from the moment it writes anything until its report is
written, a batch holds the OUTDIR lock (:mod:`metadeform.batch.lock`), and a second batch into
the same OUTDIR fails at once, naming the running one (its pid and start time). Under the lock, the
batch first removes the temporary files an earlier batch killed outright left there
(:func:`metadeform.batch.engine.sweep`), and ``resume`` checks the earlier run's outputs by their
hashes. The local pool's workers die with the batch's process (:mod:`metadeform.batch.local`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

from .. import io
from ..deformer import Deformer
from ..errors import InputError
from . import cache, report, storage
from .cache import CACHE_DIR
from .engine import Engine, sweep
from .inputs import Item, expand
from .lock import OutdirLock
from .progress import make_display
from .report import KEYS, REPORT_NAME
from .split import DEFAULT_SPLIT, SplitPlan
from .split import plan as plan_split
from .tasks import Context

__all__ = ["run", "expand", "Item", "KEYS", "REPORT_NAME", "CACHE_DIR", "DEFAULT_SPLIT", "default_jobs"]


def default_jobs() -> int:
    """The cores this process may run on (the default number of worker processes)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _count(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _out_dir(out_dir: str | os.PathLike) -> str:
    out = os.fspath(out_dir)
    if not out:
        raise InputError("out_dir: an empty path")
    if storage.is_url(out):
        return out.rstrip("/")
    out = os.path.abspath(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"{out}: OUTDIR exists and is not a folder")
    return out


def run(
    spec: dict | str | os.PathLike,
    inputs: Sequence[str | os.PathLike] | str | os.PathLike,
    out_dir: str | os.PathLike,
    jobs: int | None = None,
    scheduler: Any = None,
    resume: bool = False,
    progress: bool = True,
    *,
    recursive: bool = False,
    format: str | None = None,
    check: bool = False,
    keep_normals: bool = False,
    drop_attributes: bool = False,
    columns: str | None = None,
    threads: int | None = None,
    split: int = DEFAULT_SPLIT,
    chunk: int = io.DEFAULT_CHUNK,
    crs: str | int | None = None,
) -> list[dict[str, Any]]:
    """Deform many files with one spec.

    Parameters
    ----------
    spec : dict, str or os.PathLike
        A spec, or the path of a ``.json`` / ``.toml`` spec file.
    inputs : str, os.PathLike or sequence of them
        Files, folders and glob patterns (expanded here, see :mod:`metadeform.batch.inputs`), or
        fsspec URLs.
    out_dir : str or os.PathLike
        OUTDIR: outputs mirror the inputs' relative paths inside it; the report is
        ``OUTDIR/report.jsonl`` and the grid cache ``OUTDIR/.metadeform/``. Made if missing.
    jobs : int, optional
        Worker processes of the local pool; default :func:`default_jobs`. Not with ``scheduler``.
    scheduler : str or distributed.Client, optional
        Run on this Dask cluster (``"tcp://HOST:8786"``) instead of the local pool.
    resume : bool
        Skip the files an earlier run of the same batch finished (see
        :func:`metadeform.batch.report.resumable`).
    progress : bool
        Show the progress (a live bar on a terminal, plain lines otherwise) and the summary on
        stdout.
    recursive : bool
        Folders: also the files in the folders inside (``-r``).
    format : str, optional
        Output extension for every file (``"las"``): a conversion, refused for a file whose
        attributes the format cannot hold unless ``drop_attributes``.
    check : bool
        Report ``min_det`` and ``folded`` (det J per point).
    keep_normals : bool
        Leave normals as they are instead of carrying them by the Jacobian.
    drop_attributes : bool
        In a conversion, drop (with a warning) what the output format cannot hold.
    columns : str, optional
        Column names of text inputs (``"x,y,z,nx,ny,nz,intensity"``); other formats ignore it.
    threads : int, optional
        Threads of each task's deformer (default 1: the parallelism is the files, one per worker
        process or Dask worker thread).
    split : int
        Split files with more points than this across workers (binary PLY and C-order ``.npy``
        with the input's format; 0: never).
    chunk : int
        Points per streamed chunk.
    crs : str or int, optional
        ``--crs``: the CRS of the inputs' coordinates (any pyproj input), for files that record
        none; overrides what a LAS/LAZ/COPC file records. Each file's CRS (and, with a spec's
        ``"crs"``, the transform into it) is its report line's ``crs``
        (:func:`metadeform.process.deform_file`).

    Returns
    -------
    list of dict
        The report lines (:data:`KEYS`), in input order.

    Raises
    ------
    InputError
        Bad arguments, an input that does not exist or selects no file, outputs that collide, an
        unreachable scheduler, another batch running into ``out_dir`` (nothing is written).
    SpecError, FormatError, ResourceError
        An invalid spec or shape file, a bake over the memory limit (nothing is written).
    KeyboardInterrupt, BaseException
        An interrupt (or a signal the caller turns into an exception): the files in flight are
        abandoned without partial outputs, the report is written with the finished files, and
        the exception goes on.
    """
    t_start = time.perf_counter()
    if jobs is not None and scheduler is not None:
        raise InputError("jobs: not with scheduler (the cluster's workers run the batch)")
    n_jobs = default_jobs() if jobs is None else _count(jobs, "jobs", 1)
    n_threads = 1 if threads is None else _count(threads, "threads", 1)
    split_points = _count(split, "split", 0)
    chunk = _count(chunk, "chunk", 1)
    if crs is not None:
        from ..crs import parse_crs

        parse_crs(crs, "--crs", "--crs")  # checked before anything is written
    out = _out_dir(out_dir)
    items = expand(inputs, out, recursive=recursive, format=format, columns=columns)
    lock = OutdirLock(out)
    lock.probe()  # another batch running into OUTDIR: refused now, before anything is baked

    display = make_display(progress)
    client = own = None
    runner: Any = None
    try:
        if scheduler is None:
            from .local import warm_up

            warm_up()  # the local pool's fork server comes up while the batch is prepared
        if scheduler is not None:
            from . import cluster

            client, own = cluster.connect(scheduler)
            cluster.check_workers(client, [it.path for it in items], out)
        cache_dir = storage.join(out, CACHE_DIR)
        prepared = cache.prepare(spec, cache_dir, on_baked=display.baked)
        options = {
            "check": bool(check),
            "keep_normals": bool(keep_normals),
            "drop_attributes": bool(drop_attributes),
            "columns": columns,
            **({"crs": crs} if crs is not None else {}),
        }
        spec_hash = cache.spec_sha256(prepared, options)
        report_path = storage.join(out, REPORT_NAME)
        previous = report.load(report_path) if resume else []  # (a broken report: before anything is written)

        # -- from here on, things are written ---------------------------------------------------
        if not storage.is_url(out):
            try:
                os.makedirs(out, exist_ok=True)
            except OSError as exc:
                raise InputError(f"{out}: cannot create OUTDIR: {exc.strerror or exc}") from None
        lock.acquire(sorted({os.path.dirname(it.rel) or "." for it in items}))
        stale = (lock.previous or {}).get("folders") or []  # a batch that died holding the lock
        sweep(items, out, [f for f in stale if isinstance(f, str)])
        skipped: dict[int, dict[str, Any]] = {}
        if resume:  # under the lock: no other batch changes the outputs while they are checked
            if lock.fresh:
                previous = report.load(report_path)
            skipped = report.resumable(previous, items, spec_hash, threads=max(2, n_jobs))
        resumed = len(skipped)
        for i, it in enumerate(items):  # not a point cloud by its content, not a regular file: skipped
            if it.skip is not None and i not in skipped:
                skipped[i] = report.new_row(it.source, it.rel, spec_hash)
                skipped[i].update(status="skipped", error=f"{it.source}: {it.skip}")
        cache.write(prepared)
        if not any(storage.is_url(b.path) for b in prepared.baked):  # (URL grids: read by the workers)
            Deformer.from_spec(prepared.spec)  # reads the grids back; fold warnings come here, once
        ctx = Context(
            prepared.spec,
            spec_hash,
            threads=n_threads,
            check=bool(check),
            keep_normals=bool(keep_normals),
            drop_attributes=bool(drop_attributes),
            columns=columns,
            chunk=chunk,
            crs=crs,
        )
        todo = [i for i in range(len(items)) if i not in skipped]
        plans: dict[int, SplitPlan] = {}
        # a file split across workers is deformed in its own coordinates: not with a CRS transform
        transforms = crs is not None and prepared.spec.get("crs") is not None
        if split_points > 0 and (client is not None or n_jobs > 1) and not transforms:
            for i in todo:
                it = items[i]
                p = plan_split(i, it.source, it.path, it.output, it.rel, split_points, chunk)
                if p is not None:
                    plans[i] = p
        if client is not None:
            from .cluster import DaskRunner

            runner = DaskRunner(client, ctx, own=bool(own))
            client = None
        else:
            from .local import LocalRunner

            tasks = len(todo) + sum(len(p.pieces) - 1 for p in plans.values())
            runner = LocalRunner(ctx, max(1, min(n_jobs, tasks)))
        rep = report.Report(report_path, len(items))
        display.start(len(items), resumed, runner.where)
        for i, row in sorted(skipped.items()):
            rep.set(i, row)
            display.end(i, row)
        engine = Engine(items, runner, rep, display, spec_hash)
        try:
            engine.run(todo, plans)
        finally:
            runner.close()
            runner = None
            sweep(items, out)
            rep.flush(force=True)
            display.stop(rep.done(), time.perf_counter() - t_start, report_path, engine.interrupted)
        return rep.done()
    finally:
        if runner is not None:
            runner.close()
        if client is not None and own:
            client.close()
        lock.release()
