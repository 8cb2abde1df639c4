"""Expe binary point sets (``.pts`` files starting with ``[Expe/PointSet/Binary/0.1]``).

The header lists ``property NAME SIZE`` lines, ``nofpoints N`` and ``data``; then come N
little-endian records. ``position`` (3 float32) is required, ``normal`` (3 float32) gives the
normals; every other property (``radius``, ``color``, ...) is kept as raw bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import IO

import numpy as np

from ..errors import FormatError, InputError
from ._geometry import Geometry

__all__ = ["MAGIC", "read", "write_same"]

MAGIC = b"[Expe/PointSet/Binary/"


@dataclass(frozen=True)
class _ExpeState:
    data: bytes
    offset: int  # start of the records
    dtype: np.dtype  # one record
    n: int


def read(path: str, data: bytes) -> Geometry:
    """Parse the bytes of an Expe binary point set (see :func:`metadeform.io.read`)."""
    pos = data.find(b"\n") + 1
    fields: list = []
    n = None
    line_no = 1
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise FormatError(f"{path}: Expe .pts header: no 'data' line (truncated header)")
        line_no += 1
        words = data[pos:end].decode("latin-1").split()
        pos = end + 1
        if not words:
            continue
        if words[0] == "data":
            break
        try:
            if words[0] == "property" and len(words) == 3:
                name, size = words[1], int(words[2])
                if size <= 0:
                    raise ValueError
                if name in ("position", "normal") and size == 12:
                    fields.append((name, "<f4", (3,)))
                else:
                    fields.append((name, f"V{size}"))
                continue
            if words[0] == "nofpoints" and len(words) == 2:
                n = int(words[1])
                if n < 0:
                    raise ValueError
                continue
        except ValueError:
            pass
        raise FormatError(f"{path}: Expe .pts header line {line_no}: cannot read {' '.join(words)!r}")
    names = [f[0] for f in fields]
    if n is None:
        raise FormatError(f"{path}: Expe .pts header has no 'nofpoints' line")
    if "position" not in names:
        raise FormatError(f"{path}: Expe .pts header has no 'property position 12' line")
    if len(set(names)) != len(names):
        raise FormatError(f"{path}: Expe .pts header declares a property twice")
    dtype = np.dtype(fields)
    need = n * dtype.itemsize
    if len(data) - pos < need:
        raise FormatError(f"{path}: truncated: {n} points need {need} bytes of data, the file has {len(data) - pos}")
    rec = np.frombuffer(data, dtype=dtype, count=n, offset=pos)
    points = rec["position"].astype(np.float32)
    normals = rec["normal"].astype(np.float32) if "normal" in names else None
    state = _ExpeState(data=data, offset=pos, dtype=dtype, n=n)
    return Geometry(points, normals, format="expe", source=path, _state=state)


def write_same(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from an Expe ``.pts`` file back, every property kept (the only
    write: a fresh ``.pts`` is a text one, :func:`metadeform.io.xyz.write_fresh`)."""
    state = geometry._state
    assert isinstance(state, _ExpeState)  # io.write calls this for a geometry read from Expe .pts
    if geometry.points.shape[0] != state.n:
        raise InputError(
            f"geometry.points: expected {state.n} rows (the file's points), got {geometry.points.shape[0]}"
        )
    rec = np.frombuffer(state.data, dtype=state.dtype, count=state.n, offset=state.offset).copy()
    rec["position"] = geometry.points
    if geometry.normals is not None and "normal" in (state.dtype.names or ()):
        rec["normal"] = geometry.normals
    end = state.offset + state.n * state.dtype.itemsize
    f.write(memoryview(state.data)[: state.offset])
    f.write(rec.tobytes())
    f.write(memoryview(state.data)[end:])
