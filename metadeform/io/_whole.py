"""Streaming for formats read whole: the file as one chunk, and a writer that writes it back."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from ..errors import InputError
from ._format import DEFAULT_CHUNK, Chunk, CommittingWriter, Format, check_records
from ._geometry import Geometry

__all__ = ["WholeFileReader"]


class _WholeFileWriter(CommittingWriter):
    def __init__(self, geometry: Geometry, path: str):
        self._geometry, self._path = geometry, path
        self._points: np.ndarray | None = None
        self._normals: np.ndarray | None = None

    def write(self, chunk: Chunk, points: np.ndarray | None, normals: np.ndarray | None = None) -> None:
        if points is None:
            check_records(chunk)  # a whole file's chunk has none
            raise InputError("chunk: a whole-file writer has no records to write as they are")
        if chunk.start != 0 or len(chunk) != len(self._geometry):
            raise InputError("chunk: this writer takes the whole file as one chunk")
        self._points, self._normals = points, normals

    def commit(self) -> None:
        from . import write

        if self._points is None:
            raise InputError("chunk: nothing was written")
        write(self._geometry.with_points(self._points, self._normals), self._path)

    def abort(self) -> None:
        self._points = None


class WholeFileReader:
    """A :class:`~metadeform.io.ChunkReader` over a file read whole (one chunk)."""

    def __init__(self, geometry: Geometry, fmt: Format):
        self._geometry = geometry
        self.format = fmt.name
        self.source = geometry.source or ""
        self.n_points = len(geometry)
        self.has_normals = geometry.normals is not None
        self.attributes = {k: v.dtype for k, v in geometry.attributes.items()}

    @property
    def geometry(self) -> Geometry:
        """The whole geometry (faces included)."""
        return self._geometry

    def chunks(self, size: int = DEFAULT_CHUNK) -> Iterator[Chunk]:
        g = self._geometry
        yield Chunk(0, g.points, g.normals, dict(g.attributes))

    def writer(self, path: str) -> _WholeFileWriter:
        return _WholeFileWriter(self._geometry, path)

    def close(self) -> None:
        pass

    def __enter__(self) -> WholeFileReader:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()
