"""Splitting a huge file across workers: binary PLY and ``.npy`` written by byte range.

A file is split when it has more than ``split`` points, its output has its format (no
conversion), both are local paths, and its points are fixed-size records: a C-order ``.npy``
(rows of 3 floats after the header) or a binary PLY (the vertex element's records). Then

1. the parent preallocates the output's temporary file (hidden, beside the output, named like
   every temporary file of :func:`metadeform.io.atomic_path`): the bytes before the points and
   after them are copied from the input, the points' byte range is left to the pieces
   (:func:`prepare`);
2. each piece, a task, deforms its range of points chunk by chunk and writes their records at
   their offsets (:func:`process_piece`); a piece done twice (a worker died) writes the same bytes;
3. when every piece is done, a last task flushes the file, hashes the input and the output and
   renames the file onto the output (:func:`finish`).

Each chunk goes through the format's own streaming code, by its ranged access
(:class:`metadeform.io._format.RangedReader`): the reader's ``record_span()`` gives the records'
byte range, ``chunks(size, start=, stop=)`` makes the piece's chunks and ``writer_at(f, start,
stop)`` writes them at their offsets, so the output has the same bytes as
:func:`metadeform.process.deform_file` writes (the tests compare them).
A failed or abandoned file's temporary file is removed by the parent (:func:`discard`).
"""

from __future__ import annotations

import builtins
import contextlib
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import io
from ..errors import InputError
from ..io._atomic import replace, sync, temp_path
from ..io._format import RangedReader
from ..io._records import copy_range
from ..process import FileReport, Tally, deform_chunk
from . import storage
from .tasks import Context, deformer, reason

__all__ = ["SplitPlan", "plan", "prepare", "process_piece", "finish", "discard", "DEFAULT_SPLIT"]

#: Files with more points than this are split (points).
DEFAULT_SPLIT = 1 << 24


@dataclass(frozen=True)
class SplitPlan:
    """A file split into pieces.

    Attributes
    ----------
    index : int
        The file's index in the batch.
    source, path, output, rel : str
        As in :class:`~metadeform.batch.inputs.Item`.
    format : str
        ``"npy"`` or ``"ply"``.
    n_points : int
    start : int
        Byte offset of the first point's record.
    record : int
        Bytes per point record.
    end : int
        Byte offset just after the last record.
    size : int
        The output's size, bytes (the input's).
    pieces : tuple of (int, int)
        Point ranges [start, stop) of the pieces.
    tmp : str
        The preallocated temporary output.
    """

    index: int
    source: str
    path: str
    output: str
    rel: str
    format: str
    n_points: int
    start: int
    record: int
    end: int
    size: int
    pieces: tuple[tuple[int, int], ...]
    tmp: str


def _records(path: str, fmt: str) -> bool:
    """True when the points of the file are fixed-size records (read from its first bytes only)."""
    with builtins.open(path, "rb") as f:
        if fmt == "ply":
            head = f.read(1 << 16)
            end = head.find(b"end_header")
            return end > 0 and b"format binary_" in head[:end]
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        _, fortran, _ = read(f)
        return not fortran


def plan(index: int, source: str, path: str, output: str, rel: str, split: int, chunk: int) -> SplitPlan | None:
    """The split of one file, or None when it is not split (too small, another format, a URL,
    a text or Fortran-order file, a file that cannot be read: it is then done whole, and its
    error reported as usual).

    Parameters
    ----------
    split : int
        Split files with more points than this; each piece has at most this many points (a
        multiple of ``chunk`` where it is larger).
    chunk : int
        Points per chunk.
    """
    if split <= 0 or storage.is_url(path) or storage.is_url(output):
        return None
    try:
        fin, fout = io.format_of(path), io.format_of(output, what="write")
        if fin.name != fout.name or fin.name not in ("npy", "ply"):
            return None
        # at least 6 bytes a point (3 float16): smaller files are never split, and are not opened here
        if os.path.getsize(path) <= 6 * split or not _records(path, fin.name):
            return None
        with io.open(path) as reader:
            span = reader.record_span() if isinstance(reader, RangedReader) else None
            if span is None:
                return None
            start, end, record = span
            n = reader.n_points
    except Exception:
        return None
    if n <= split:
        return None
    step = max(chunk, split // chunk * chunk) if split >= chunk else split
    pieces = tuple((s, min(s + step, n)) for s in range(0, n, step))
    tmp = temp_path(os.path.abspath(output), os.path.splitext(output)[1])
    return SplitPlan(
        index, source, path, output, rel, fin.name, n, start, record, end, os.path.getsize(path), pieces, tmp
    )


def prepare(p: SplitPlan) -> None:
    """Create the temporary output: the input's bytes around the points, the points' range to
    be written by the pieces (a sparse file until then).

    Raises
    ------
    InputError
        The output's folder cannot be made, or the file cannot be created.
    """
    directory = os.path.dirname(p.tmp)
    try:
        os.makedirs(directory, exist_ok=True)
        fd = os.open(p.tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise InputError(f"{p.output}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as dst, builtins.open(p.path, "rb") as src:
            dst.truncate(p.size)
            dst.seek(0)
            copy_range(src, dst, 0, p.start)
            dst.seek(p.end)
            copy_range(src, dst, p.end, p.size)
    except BaseException:
        discard(p)
        raise


def discard(p: SplitPlan) -> None:
    """Remove the temporary output of a failed or abandoned split file (if any)."""
    with contextlib.suppress(OSError):
        os.unlink(p.tmp)


def process_piece(ctx: Context, p: SplitPlan, k: int) -> dict[str, Any]:
    """Deform piece ``k`` of a split file into its temporary output.

    Returns
    -------
    dict
        ``status`` (``ok`` or ``failed``), ``points``, ``moved``, ``nonfinite``, ``min_det``,
        ``folded``, ``seconds``, and ``error`` when failed.
    """
    t0 = time.perf_counter()
    start, stop = p.pieces[k]
    rep = FileReport(p.path, p.output)
    try:
        d = deformer(ctx)
        tally = Tally(rep, d, ctx.check, False)
        mask = d.mask  # the spec's mask (metadeform.mask): weight 0 for the points it leaves out
        with io.open(p.path) as reader, builtins.open(p.tmp, "r+b") as f:
            if mask is not None:
                mask.check_names(reader.attributes, p.source)
            if not isinstance(reader, RangedReader) or reader.record_span() != (p.start, p.end, p.record):
                raise InputError(f"{p.path}: changed since the batch planned its split")
            with reader.writer_at(f, start, stop) as w:
                for c in reader.chunks(ctx.chunk, start=start, stop=stop):
                    wt = None if mask is None else mask.weights(c.attributes, p.source)
                    deform_chunk(d, c, w, tally, wt, ctx.keep_normals)
    except Exception as exc:
        return {"status": "failed", "error": reason(exc, p.source), "seconds": time.perf_counter() - t0}
    return {
        "status": "ok",
        "points": rep.points,
        "moved": rep.moved,
        "nonfinite": rep.nonfinite,
        "min_det": rep.min_det,
        "folded": rep.folded,
        "seconds": time.perf_counter() - t0,
    }


def finish(ctx: Context, p: SplitPlan) -> dict[str, Any]:
    """Flush the temporary output, hash both files and rename it onto the output.

    Returns
    -------
    dict
        ``status``, ``input_sha256``, ``output_sha256``, ``seconds`` (``error`` when failed).
    """
    t0 = time.perf_counter()
    try:
        with builtins.open(p.tmp, "r+b") as f:
            sync(f)
        with contextlib.suppress(OSError):
            os.chmod(p.tmp, os.stat(p.output).st_mode & 0o7777)
        out_sha = storage.sha256(p.tmp)
        in_sha = storage.sha256(p.path)
        replace(p.tmp, p.output)
    except Exception as exc:
        return {"status": "failed", "error": reason(exc, p.source), "seconds": time.perf_counter() - t0}
    return {"status": "ok", "input_sha256": in_sha, "output_sha256": out_sha, "seconds": time.perf_counter() - t0}
