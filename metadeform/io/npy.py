"""NumPy ``.npy`` files holding one ``(N, 3)`` float32 or float64 array."""

from __future__ import annotations

import builtins
import io
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from ..errors import FormatError, InputError, one_line
from ._format import DEFAULT_CHUNK, Chunk, bytes_format, lost_except, point_range
from ._geometry import Geometry
from ._records import RecordFile
from ._staged import RangeWriter, StagedWriter
from ._store import store

__all__ = ["read", "write_same", "write_fresh", "FORMAT"]


@dataclass(frozen=True)
class _NpyState:
    header: bytes  # magic + header exactly as in the file
    dtype: np.dtype  # dtype as stored (byte order included)
    fortran: bool
    n: int


def _header(path: str, data: bytes, size: int) -> tuple[_NpyState, int]:
    """The state of a ``.npy`` from its first bytes (``data``) and its size; checks the data size."""
    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:  # pragma: no cover - numpy rejects unknown versions in read_magic
            raise ValueError(f"unsupported .npy version {version}")
    except Exception as exc:  # ValueError, SyntaxError, tokenize errors from a broken header
        msg = one_line(exc)
        raise FormatError(f"{path}: not a valid .npy file ({msg})") from None
    offset = f.tell()
    if len(shape) != 2 or shape[1] != 3:
        raise FormatError(f"{path}: expected an (N, 3) array of points, got shape {tuple(shape)}")
    if dtype.kind != "f" or dtype.itemsize not in (4, 8) or dtype.fields is not None:
        raise FormatError(f"{path}: expected a float32 or float64 array, got dtype {dtype}")
    n = int(shape[0])
    need = n * 3 * dtype.itemsize
    if size - offset < need:
        raise FormatError(
            f"{path}: truncated: the header declares {n} points ({need} bytes of "
            f"data), the file has {size - offset} bytes of data"
        )
    if size - offset > need:
        raise FormatError(f"{path}: {size - offset - need} unexpected bytes after the {n} x 3 array")
    return _NpyState(header=data[:offset], dtype=dtype, fortran=bool(fortran), n=n), offset


def read(path: str, data: bytes) -> Geometry:
    """Parse the bytes of a ``.npy`` file (see :func:`metadeform.io.read`)."""
    state, offset = _header(path, data, len(data))
    arr = np.frombuffer(data, dtype=state.dtype, count=state.n * 3, offset=offset)
    arr = arr.reshape((state.n, 3), order="F" if state.fortran else "C")
    points = np.array(arr, dtype=state.dtype.newbyteorder("="), order="C")
    return Geometry(points, format="npy", source=path, _state=state)


def write_same(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from a ``.npy`` file to the open binary file ``f``, with the file's
    header, dtype (byte order included) and memory order, so unchanged data gives identical bytes."""
    state = geometry._state
    assert isinstance(state, _NpyState)  # io.write calls this for a geometry read from a .npy
    points = geometry.points
    if points.shape[0] != state.n:
        raise InputError(f"geometry.points: expected {state.n} rows (the file's points), got {points.shape[0]}")
    out = store(points, state.dtype)
    f.write(state.header)
    f.write(out.tobytes(order="F" if state.fortran else "C"))


def write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry``'s points to the open binary file ``f`` with :func:`numpy.save`, in their
    dtype (normals and faces are not stored)."""
    np.save(f, np.ascontiguousarray(store(geometry.points, geometry.points.dtype)), allow_pickle=False)


def _lost(geometry: Geometry) -> list[str]:
    return lost_except(geometry)


class _NpyWriter(StagedWriter):
    """Writes a same-layout ``.npy`` chunk by chunk (C order only; Fortran-order files are
    written whole, through :class:`~metadeform.io._whole.WholeFileReader`)."""

    def __init__(self, reader: _NpyReader, path: str):
        super().__init__(path, ".npy", reader.n_points)
        self._dtype = reader.state.dtype
        self.f.write(reader.state.header)

    def _write(self, chunk: Chunk, points: np.ndarray, normals: np.ndarray | None) -> None:
        self.f.write(store(points, self._dtype, chunk.start).tobytes())


class _NpyRangeWriter(RangeWriter, _NpyWriter):
    """Writes rows ``start..stop-1`` of a same-layout ``.npy`` into an open file (see
    :class:`~metadeform.io._format.RangedReader`)."""

    def __init__(self, reader: _NpyReader, f: IO[bytes], start: int, stop: int):
        offset, _, record = reader.record_span()
        super().__init__(f, offset, record, start, stop)
        self._dtype = reader.state.dtype


class _NpyReader:
    """Streams the rows of a C-order ``.npy``, a slice at a time (:class:`~metadeform.io._records.RecordFile`);
    a :class:`~metadeform.io._format.RangedReader`."""

    format = "npy"
    has_normals = False

    def __init__(self, path: str):
        with builtins.open(path, "rb") as f:
            head = f.read(1 << 16)
        self.source = path
        size = os.path.getsize(path)
        self.state, self._offset = _header(path, head, size)
        self.n_points = self.state.n
        self.attributes: dict[str, np.dtype] = {}
        self._map: Any = RecordFile(path, np.dtype((self.state.dtype, (3,))), self._offset, self.n_points)

    def record_span(self) -> tuple[int, int, int]:
        """``(start, end, record)`` bytes of the rows (see :class:`~metadeform.io._format.RangedReader`)."""
        record = 3 * self.state.dtype.itemsize
        return self._offset, self._offset + self.n_points * record, record

    def chunks(self, size: int = DEFAULT_CHUNK, start: int = 0, stop: int | None = None) -> Iterator[Chunk]:
        """Chunks of ``size`` rows of rows ``start..stop-1`` (all by default)."""
        first, end = point_range(start, stop, self.n_points)
        for s in range(first, end, size):
            block = self._map[s : min(s + size, end)].astype(self.state.dtype.newbyteorder("="), copy=False)
            yield Chunk(s, block)

    def writer(self, path: str) -> _NpyWriter:
        return _NpyWriter(self, path)

    def writer_at(self, f: IO[bytes], start: int, stop: int) -> _NpyRangeWriter:
        """A writer of rows ``start..stop-1`` into the open file ``f`` at their offsets."""
        first, end = point_range(start, stop, self.n_points)
        return _NpyRangeWriter(self, f, first, end)

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
        self._map = None

    def __enter__(self) -> _NpyReader:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()


def _open(path: str) -> Any:
    with builtins.open(path, "rb") as f:
        head = f.read(1 << 16)
    state, _ = _header(path, head, os.path.getsize(path))
    if state.fortran:
        from ._whole import WholeFileReader

        with builtins.open(path, "rb") as f:
            return WholeFileReader(read(path, f.read()), FORMAT)
    return _NpyReader(path)


FORMAT = bytes_format(
    "npy",
    (".npy",),
    read,
    None,
    _lost,
    _open,
    "one (N, 3) float32/float64 array",
    dump_same=write_same,
    dump_fresh=write_fresh,
)
