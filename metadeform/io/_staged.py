"""The one life cycle of a streaming writer: a temporary file in the target's directory, written
chunk by chunk in order, renamed onto the target by :meth:`StagedWriter.commit` and removed by
:meth:`StagedWriter.abort` (or by an exception in a ``with`` block). :class:`RangeWriter`: the same
writer's records of a range of points, written into a file opened by the caller at their offsets
(the pieces of a split file, :mod:`metadeform.batch.split`)."""

from __future__ import annotations

import builtins
import contextlib
import sys
from typing import IO

import numpy as np

from ..errors import InputError
from ._atomic import atomic_path, sync
from ._format import Chunk, CommittingWriter, check_records

__all__ = ["StagedWriter", "RangeWriter"]


class StagedWriter(CommittingWriter):
    """Base of the streaming writers (a :class:`~metadeform.io.ChunkWriter`).

    Subclasses implement :meth:`_write` (one chunk), :meth:`_write_records` where their chunks
    have :attr:`~metadeform.io.Chunk.records`, and may extend :meth:`_finish` (what comes
    after the last chunk); ``total`` is the number of points to write, or None where the reader
    does not know it beforehand (then ``done()`` must be true at commit).
    """

    def __init__(self, path: str, suffix: str, total: int | None):
        self._stack = contextlib.ExitStack()
        try:
            tmp = self._stack.enter_context(atomic_path(path, suffix=suffix))
            self.f: IO[bytes] = self._stack.enter_context(builtins.open(tmp, "wb"))
        except BaseException:  # a signal included: the temporary file goes
            self.abort()
            raise
        self.total = total
        self.next = 0

    def write(self, chunk: Chunk, points: np.ndarray | None, normals: np.ndarray | None = None) -> None:
        if chunk.start != self.next:
            raise InputError(f"chunk: expected the chunk starting at point {self.next}, got {chunk.start}")
        if points is None:
            self._write_records(chunk)
        else:
            self._write(chunk, points, normals)
        self.next += len(chunk)

    def _write(self, chunk: Chunk, points: np.ndarray, normals: np.ndarray | None) -> None:
        raise NotImplementedError

    def _write_records(self, chunk: Chunk) -> None:
        """Write a chunk whose :attr:`~metadeform.io.Chunk.records` were deformed in place."""
        check_records(chunk)
        raise InputError(f"chunk: a {type(self).__name__} has no records to write as they are")

    def _finish(self) -> None:
        """Called by :meth:`commit` after the last chunk."""

    def done(self) -> bool:
        """Whether every point was written."""
        return self.next == self.total

    def commit(self) -> None:
        try:
            if not self.done():
                of = f" of {self.total}" if self.total is not None else ""
                raise InputError(f"chunk: only {self.next}{of} points written; write every chunk of the reader")
            self._finish()
            sync(self.f)
        except BaseException:  # the disk full at the last bytes, a signal: the temporary file goes
            self.abort()
            raise
        self._stack.close()

    def abort(self) -> None:
        """Remove the temporary file. Called while an exception is handled, it is given to the
        temporary file's clean-up, which names the target and the cause where the exception came
        from the room left (a full disk, the file size limit: :func:`~metadeform.io._atomic.write_fault`)
        and then raises that one-line error instead."""
        exc = sys.exception() or InputError("aborted")
        self._stack.__exit__(type(exc), exc, exc.__traceback__)


class RangeWriter(StagedWriter):
    """Writes the fixed-size records of points ``start..stop-1`` into the open file ``f`` (opened
    ``"r+b"`` by the caller), at byte ``offset + index * record``: nothing before or after them,
    no temporary file, no rename. A format's ranged writer is this class mixed before its
    :class:`StagedWriter` (whose :meth:`~StagedWriter._write` and ``_write_records`` it uses, so
    the records have the bytes a whole-file write gives them).

    :meth:`commit` checks that every point of the range was written and flushes ``f``;
    :meth:`abort` does nothing (the caller owns the file).
    """

    def __init__(self, f: IO[bytes], offset: int, record: int, start: int, stop: int):
        self._stack = contextlib.ExitStack()
        self.f = f
        self.total, self.next = stop, start
        self._first, self._stop, self._end = start, stop, offset + stop * record
        f.seek(offset + start * record)

    def commit(self) -> None:
        if not self.done():
            raise InputError(
                f"chunk: only points {self._first}..{self.next - 1} of {self._first}..{self._stop - 1} written; "
                "write every chunk of the range"
            )
        if self.f.tell() != self._end:  # pragma: no cover - a writer that wrote the wrong sizes
            raise InputError(f"chunk: the range's records end at byte {self.f.tell()}, expected {self._end}")
        self.f.flush()

    def abort(self) -> None:
        pass
