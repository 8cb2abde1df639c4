"""The one place that coerces and checks arrays and scalar arguments.

Point arrays are ``(N, 3)`` float64 or float32 ndarrays in any memory order; they are passed to the
C++ core as they are (no up-casting copy, no contiguity copy). Everything else is converted to
float64. Every error names the argument (or spec path) it is about.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import InputError, SpecError

__all__ = [
    "as_points",
    "as_points64",
    "as_faces",
    "as_positive",
    "as_vec3",
    "as_matrix3",
    "as_rows",
    "as_scalar",
    "as_weights",
    "as_out",
    "fmt",
]

#: Relative tolerance for "is this 3x3 matrix a rotation".
ROTATION_TOL = 1e-6


def fmt(value: Any) -> str:
    """Short representation of a user value for error messages."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return repr(int(value)) if not math.isnan(value) else "nan"
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= 60 else text[:57] + "..."


def as_points(points: Any, name: str = "points", allow_nonfinite: bool = True) -> np.ndarray:
    """Check and coerce an array of 3-D points.

    Parameters
    ----------
    points : array_like, (N, 3)
        Points in world units. float64 and float32 arrays are returned as they are, in any memory
        order; other numeric input is converted to float64.
    name : str
        Argument name used in error messages.
    allow_nonfinite : bool
        If False, NaN or infinite coordinates are an error.

    Returns
    -------
    (N, 3) float64 or float32 ndarray
    """
    if isinstance(points, np.ndarray):
        arr = points
    else:
        try:
            arr = np.asarray(points)
        except (ValueError, TypeError, OverflowError) as exc:
            raise InputError(f"{name}: cannot be read as an (N, 3) array of numbers ({exc})") from None
    if arr.dtype not in (np.float64, np.float32):
        if arr.dtype.kind not in "iuf" or arr.dtype == np.bool_:
            raise InputError(f"{name}: expected an (N, 3) array of numbers, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        if arr.ndim == 1 and arr.shape[0] == 0:
            arr = arr.reshape(0, 3)
        else:
            raise InputError(f"{name}: expected shape (N, 3), got {tuple(arr.shape)}")
    if not allow_nonfinite and arr.size and not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise InputError(f"{name}: row {bad} is not finite ({fmt(arr[bad])})")
    return arr


def as_points64(points: Any, name: str = "points") -> np.ndarray:
    """An ``(N, 3)`` array of points as a C-contiguous float64 ndarray (a copy only where needed).

    For the parts of the core that read float64 rows (baking, grid sampling); errors as
    :func:`as_points`.
    """
    return np.ascontiguousarray(as_points(points, name), dtype=np.float64)


def as_weights(weights: Any, n: int, name: str = "weights") -> np.ndarray:
    """Check per-point weights: ``(n,)`` finite values in [0, 1], returned as float64.

    Parameters
    ----------
    weights : array_like, (n,)
        One weight per point (dimensionless): a point moves by its weight times its displacement.
    n : int
        Number of points.
    name : str
        Argument name used in error messages.
    """
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: expected {n} numbers in [0, 1], got {type(weights).__name__}") from None
    if w.shape != (n,):
        raise InputError(f"{name}: expected shape ({n},) (one weight per point), got {w.shape}")
    bad = np.flatnonzero(~((w >= 0) & (w <= 1)))
    if bad.size:
        raise InputError(f"{name}[{bad[0]}]: must be in [0, 1], got {fmt(float(w[bad[0]]))}")
    return w


def as_out(out: Any, shape: tuple[int, ...], dtype: np.dtype, name: str = "out") -> np.ndarray:
    """Check a caller's output array: a writeable C-contiguous ndarray of ``shape`` and ``dtype``."""
    if not isinstance(out, np.ndarray):
        raise InputError(f"{name}: expected a numpy array, got {type(out).__name__}")
    if out.shape != shape or out.dtype != dtype:
        raise InputError(f"{name}: expected a {dtype} array of shape {shape}, got {out.dtype} {out.shape}")
    if not out.flags.c_contiguous or not out.flags.writeable:
        raise InputError(f"{name}: must be C-contiguous and writeable")
    return out


def as_faces(faces: Any, name: str = "faces") -> np.ndarray:
    """An ``(F, 3)`` array of triangle vertex indices as a C-contiguous int64 ndarray."""
    try:
        arr = np.asarray(faces)
    except (ValueError, TypeError, OverflowError) as exc:
        raise InputError(f"{name}: cannot be read as an (F, 3) array of vertex indices ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name}: expected shape (F, 3), got {tuple(arr.shape)}")
    if arr.size and (arr.dtype.kind not in "iu" or arr.dtype == np.bool_):
        raise InputError(f"{name}: expected integer vertex indices, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def as_positive(value: Any, name: str) -> float:
    """A finite number > 0 (an argument, not a spec field: errors are :class:`InputError`)."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name}: must be a number > 0, got {fmt(value)}") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
        raise InputError(f"{name}: must be > 0, got {fmt(value)}")
    return v


def _finite_array(value: Any, path: str, shape_text: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (ValueError, TypeError):
        raise SpecError(f"{path}: expected {shape_text}, got {fmt(value)}") from None
    except OverflowError:  # an integer beyond float64's range
        raise SpecError(f"{path}: must be finite, got {fmt(value)}") from None
    return arr


def as_vec3(value: Any, path: str) -> np.ndarray:
    """A finite 3-vector as a read-only float64 array; ``path`` names it in errors."""
    arr = _finite_array(value, path, "a list of 3 numbers")
    if arr.shape != (3,):
        raise SpecError(f"{path}: expected a list of 3 numbers, got {fmt(value)}")
    if not np.isfinite(arr).all():
        raise SpecError(f"{path}: must be finite, got {fmt(value)}")
    arr.setflags(write=False)
    return arr


def as_rows(value: Any, path: str, min_rows: int) -> np.ndarray:
    """A finite ``(M, 3)`` array with at least ``min_rows`` rows, read-only float64."""
    arr = _finite_array(value, path, "a list of [x, y, z] points")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SpecError(f"{path}: expected a list of [x, y, z] points, got shape {tuple(arr.shape)}")
    if arr.shape[0] < min_rows:
        raise SpecError(f"{path}: needs at least {min_rows} points, got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        raise SpecError(f"{path}: must be finite")
    arr.setflags(write=False)
    return arr


def as_matrix3(value: Any, path: str, rotation: bool = True) -> np.ndarray:
    """A 3x3 matrix; with ``rotation`` it must be orthonormal with determinant +1."""
    arr = _finite_array(value, path, "a 3x3 matrix")
    if arr.shape != (3, 3):
        raise SpecError(f"{path}: expected a 3x3 matrix (3 rows of 3 numbers), got shape {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise SpecError(f"{path}: must be finite")
    if rotation:
        err = float(np.abs(arr.T @ arr - np.eye(3)).max())
        if err > ROTATION_TOL:
            raise SpecError(f"{path}: must be a rotation (orthonormal columns), |R^T R - I| = {err:.3g}")
        if np.linalg.det(arr) < 0:
            raise SpecError(f"{path}: must be a rotation, got a reflection (determinant -1)")
    arr.setflags(write=False)
    return arr


def as_scalar(
    value: Any,
    path: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    """A finite real number with optional bounds; ``path`` names it in errors."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SpecError(f"{path}: expected a number, got {fmt(value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float64's range
        raise SpecError(f"{path}: must be finite, got {fmt(value)}") from None
    if not math.isfinite(v):
        raise SpecError(f"{path}: must be finite, got {fmt(v)}")
    if gt is not None and not v > gt:
        raise SpecError(f"{path}: must be > {fmt(float(gt))}, got {fmt(v)}")
    if ge is not None and not v >= ge:
        raise SpecError(f"{path}: must be >= {fmt(float(ge))}, got {fmt(v)}")
    if lt is not None and not v < lt:
        raise SpecError(f"{path}: must be < {fmt(float(lt))}, got {fmt(v)}")
    if le is not None and not v <= le:
        raise SpecError(f"{path}: must be <= {fmt(float(le))}, got {fmt(v)}")
    return v
