"""Streaming: a LAS/LAZ file read chunk by chunk (laspy's chunk iterator) and written back the same way."""

from __future__ import annotations

import builtins
import contextlib
import functools
import os
from collections.abc import Iterator

import numpy as np

from ...errors import FormatError, InputError
from .._atomic import atomic_path
from .._format import DEFAULT_CHUNK, Chunk, CommittingWriter, LazyAttributes, Records, check_records
from ._copc import CopcOutput
from ._header import (
    _WAVEFORM_FORMATS,
    _extras,
    _file_copier,
    _laspy,
    _library_error,
    _one_line,
    _open_checked,
    wants_copc,
)
from ._layout import _layout, _normals, _scaled, _values
from ._rewrite import _copy_wdp, _Output, _Source

__all__ = ["open"]


class _LasChunkWriter(CommittingWriter):
    """Writes a same-format copy of a LAS/LAZ file chunk by chunk (see :class:`ChunkWriter`)."""

    def __init__(self, reader: _LasReader, path: str, copc: bool = False):
        self._reader = reader
        self._target = os.fspath(path)
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self._target, suffix=os.path.splitext(self._target)[1]))
        try:
            self._out: _Output | CopcOutput = (CopcOutput if copc else _Output)(reader._src, tmp)
        except BaseException:
            self._stack.__exit__(*_exc_info())
            raise
        self._closed = False

    def write(self, chunk: Chunk, points: np.ndarray | None, normals: np.ndarray | None = None) -> None:
        if self._closed:
            raise InputError(f"{self._target}: the writer is closed")
        raw = getattr(chunk.raw, "array", None)
        if not isinstance(raw, np.ndarray) or raw.dtype != self._reader._dtype:
            raise InputError(f"chunk: not a chunk of {self._reader.source} (its raw point records are missing)")
        if chunk.start != self._out.written:
            raise InputError(
                f"chunk: expected the chunk starting at point {self._out.written}, got one "
                f"starting at {chunk.start} (chunks are written in order)"
            )
        if points is None:
            check_records(chunk, raw)
        try:
            # the chunk's records are the reader's own copy: patched in place
            self._out.write(raw, points, normals, old=None if points is None else chunk.points, inplace=True)
        except BaseException:
            self.abort()
            raise

    def commit(self) -> None:
        if self._closed:
            return
        try:
            self._out.finish()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        self._stack.close()
        if self._reader._src.probe.point_format in _WAVEFORM_FORMATS:
            _copy_wdp(self._reader.source, self._target)

    def abort(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._out.abandon()
        self._stack.__exit__(*_exc_info())


def _exc_info() -> tuple:
    exc = InputError("the LAS write was aborted")
    return type(exc), exc, None


class _LasReader:
    """A :class:`~metadeform.io.ChunkReader` over a LAS/LAZ file (laspy's chunk iterator)."""

    def __init__(self, path: str):
        self._file, probe, reader = _open_checked(path)
        header = reader.header
        self.format = "copc" if probe.copc else "las"
        self.source = path
        self.n_points = probe.n_points
        self._layout = _layout(header.point_format)
        self._dtype = header.point_format.dtype()
        self.has_normals = self._layout.normals is not None
        self.attributes = dict(self._layout.dtypes)
        self.extras = tuple(_extras(probe, path))
        self._src = _Source(path, header, probe, self._layout, _file_copier(self._file))

    def chunks(self, size: int = DEFAULT_CHUNK) -> Iterator[Chunk]:
        """Consecutive chunks of at most ``size`` points (laspy's ``chunk_iterator``)."""
        if int(size) < 1:
            raise InputError(f"size: expected a positive number of points, got {size}")
        laspy = _laspy()
        h = self._src.header
        with builtins.open(self.source, "rb") as f:
            a, b = os.fstat(f.fileno()), os.fstat(self._file.fileno())
            if (a.st_dev, a.st_ino) != (b.st_dev, b.st_ino):
                raise FormatError(f"{self.source}: the file was replaced since it was opened")
            try:
                reader = laspy.open(f, closefd=False, read_evlrs=False)
                it = reader.chunk_iterator(int(size))
            except BaseException as exc:  # a Rust panic in lazrs is a BaseException
                if not _library_error(exc):
                    raise
                raise FormatError(f"{self.source}: corrupt LAS header: {_one_line(exc)}") from None
            start = 0
            scale = (float(h.scales[0]), float(h.scales[1]), float(h.scales[2]))
            offset = (float(h.offsets[0]), float(h.offsets[1]), float(h.offsets[2]))
            while start < self.n_points:
                try:
                    record = next(it)
                except StopIteration:
                    break
                except BaseException as exc:  # a Rust panic in lazrs is a BaseException
                    if not _library_error(exc):
                        raise
                    what = "LAZ compressed points" if self._src.probe.compressed else "LAS points"
                    raise FormatError(
                        f"{self.source}: truncated or corrupt {what} after point {start}: {_one_line(exc)}"
                    ) from None
                attrs = LazyAttributes(functools.partial(lambda r: _values(r, self._layout)[1], record))
                arr = record.array
                records = (
                    Records(
                        arr, ("X", "Y", "Z"), self._layout.normals, scale, offset, "the LAS file's int32 coordinates"
                    )
                    if isinstance(arr, np.ndarray) and arr.flags.writeable and arr.flags.c_contiguous
                    else None
                )
                yield Chunk(
                    start,
                    functools.partial(_scaled, arr, h.scales, h.offsets),
                    functools.partial(_normals, record, self._layout),
                    attrs,
                    raw=record,
                    records=records,
                )
                start += len(record)
            if start != self.n_points:
                raise FormatError(
                    f"{self.source}: truncated: the header declares {self.n_points} points, the file holds {start}"
                )

    def writer(self, path: str, format: str | None = None) -> _LasChunkWriter:
        """A writer of a copy of the file: COPC where ``format`` is ``"copc"`` or, without
        ``format``, where ``path`` ends in ``.copc.laz``; else LAS or LAZ by the extension of
        ``path`` (a COPC source without its COPC records)."""
        return _LasChunkWriter(self, path, wants_copc(path, format))

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> _LasReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open(path: str) -> _LasReader:
    """Open a LAS/LAZ file for streaming (see :func:`metadeform.io.open`).

    Chunks come from laspy's chunk reader; ``Chunk.raw`` is the laspy point record of the chunk,
    from which the writer copies every dimension other than X, Y, Z bit for bit. Memory holds one
    chunk (its records, float64 positions and attributes) and 1 MB of copy buffer; EVLRs and
    waveform packets are copied from the file at commit.
    """
    return _LasReader(path)
