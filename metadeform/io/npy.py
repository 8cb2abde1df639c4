"""NumPy ``.npy`` files holding one ``(N, 3)`` float32 or float64 array."""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import IO

import numpy as np

from ..errors import FormatError, InputError
from ._geometry import Geometry

__all__ = ["read", "write"]


@dataclass(frozen=True)
class _NpyState:
    header: bytes        # magic + header exactly as in the file
    dtype: np.dtype      # dtype as stored (byte order included)
    fortran: bool
    n: int


def read(path: str, data: bytes) -> Geometry:
    """Parse the bytes of a ``.npy`` file (see :func:`metadeform.io.read`)."""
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
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise FormatError(f"{path}: not a valid .npy file ({msg})") from None
    offset = f.tell()
    if len(shape) != 2 or shape[1] != 3:
        raise FormatError(f"{path}: expected an (N, 3) array of points, got shape {tuple(shape)}")
    if dtype.kind != "f" or dtype.itemsize not in (4, 8) or dtype.fields is not None:
        raise FormatError(f"{path}: expected a float32 or float64 array, got dtype {dtype}")
    n = int(shape[0])
    need = n * 3 * dtype.itemsize
    if len(data) - offset < need:
        raise FormatError(f"{path}: truncated: the header declares {n} points ({need} bytes of "
                          f"data), the file has {len(data) - offset} bytes of data")
    if len(data) - offset > need:
        raise FormatError(f"{path}: {len(data) - offset - need} unexpected bytes after the "
                          f"{n} x 3 array")
    arr = np.frombuffer(data, dtype=dtype, count=n * 3, offset=offset)
    arr = arr.reshape((n, 3), order="F" if fortran else "C")
    points = np.array(arr, dtype=dtype.newbyteorder("="), order="C")
    state = _NpyState(header=data[:offset], dtype=dtype, fortran=bool(fortran), n=n)
    return Geometry(points, format="npy", source=path, _state=state)


def write(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry`` to the open binary file ``f``.

    A geometry read from a ``.npy`` file is written with the file's header, dtype (byte order
    included) and memory order, so unchanged data gives identical bytes; others with
    :func:`numpy.save` in the points' dtype. Normals and faces are not stored.
    """
    state = geometry._state if isinstance(geometry._state, _NpyState) else None
    points = geometry.points
    if state is None:
        np.save(f, np.ascontiguousarray(points), allow_pickle=False)
        return
    if points.shape[0] != state.n:
        raise InputError(f"geometry.points: expected {state.n} rows (the file's points), "
                         f"got {points.shape[0]}")
    out = np.asarray(points, dtype=state.dtype)
    f.write(state.header)
    f.write(out.tobytes(order="F" if state.fortran else "C"))
