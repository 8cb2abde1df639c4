"""Baking shapes into narrow-band distance grids: voxel size, band, memory estimate, cache.

* ``mode="surface"``: the grid holds the unsigned distance to the triangles (or points);
  the constraint distance is ``r = |v|``.
* ``mode="volume"``: the grid holds the signed distance (negative inside a closed mesh);
  ``r = max(v, 0)``, i.e. 0 inside the shape and the distance to it outside.

Units: voxel sizes, radii, distances and grid values are in world units; band half-widths are in
voxels (one voxel = ``voxel_size`` world units).

Band. Every grid is baked with an exterior band half-width of ``ceil(R / voxel_size) + 1`` voxels
(at least 3), so every point within the influence radius R of the shape is inside the band and
sampled from real distance values; beyond the band the grid returns its background, the band's
half-width in world units (> R, so the potential is 0 there).

Default voxel size. With ``voxel_size=None`` the voxel size is derived from the influence radius R
and the diagonal D of the shape's bounding box::

    voxel_size = max(min(R / 4, D / 200), R / 64, D / 2000)

i.e. 1/200 of the shape's size (the accuracy figures of the tests are measured there), fine enough
for at least 5 band voxels per R, but never so fine that the band exceeds 65 voxels or the shape
2000 voxels across.

Memory. Before baking, the peak memory is estimated from the mesh area and the band (a tube volume,
capped by the dense box); above ``memory_limit`` (default 4 GiB, or the environment variable
``METADEFORM_VDB_MEMORY_LIMIT`` in bytes, with an optional K/M/G suffix) the bake is refused with
:class:`~metadeform.errors.ResourceError` instead of running out of memory.

Cache. Within a process identical constraints are baked once: grids are cached by a content hash
of the inputs (file bytes or arrays), the voxel size, the band and the mode.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from .._arrays import as_faces, as_points64, as_positive, fmt
from .._core import vdb as _cvdb
from ..errors import FormatError, InputError
from ..io._regular import open_regular
from ..io.shapes import load_mesh, load_points
from .grid import Grid

__all__ = [
    "DEFAULT_MEMORY_LIMIT",
    "default_voxel_size",
    "band_voxels",
    "memory_limit",
    "estimate_mesh_memory",
    "estimate_points_memory",
    "bake_mesh",
    "bake_points",
    "bake_mesh_file",
    "bake_points_file",
    "hash_file",
    "hash_arrays",
    "extent",
]

DEFAULT_MEMORY_LIMIT = 4 << 30
_CACHE_SIZE = 32


def _mode(mode: str) -> str:
    if mode not in ("surface", "volume"):
        raise InputError(f"mode: must be 'surface' or 'volume', got {fmt(mode)}")
    return mode


def band_voxels(radius: float, voxel_size: float) -> float:
    """Exterior band half-width for an influence radius.

    Parameters
    ----------
    radius : float
        Influence radius R, world units.
    voxel_size : float
        Voxel size, world units.

    Returns
    -------
    float
        ``max(3, ceil(R / voxel_size) + 1)``, voxels.
    """
    return max(3.0, float(np.ceil(radius / voxel_size)) + 1.0)


def default_voxel_size(radius: float, extent: float) -> float:
    """Default voxel size for a shape of bounding-box diagonal ``extent`` and influence ``radius``.

    Parameters
    ----------
    radius : float
        Influence radius R, world units.
    extent : float
        Diagonal D of the shape's bounding box, world units (0 for a single point).

    Returns
    -------
    float
        ``max(min(R / 4, D / 200), R / 64, D / 2000)`` world units (``R / 4`` when D = 0).
    """
    r = as_positive(radius, "radius")
    d = float(extent)
    if not (d > 0):
        return r / 4
    return max(min(r / 4, d / 200), r / 64, d / 2000)


def memory_limit(value: float | None = None) -> float:
    """The memory limit for baking, in bytes.

    Parameters
    ----------
    value : float or None
        Explicit limit in bytes (0 or negative: no limit). None: the environment variable
        ``METADEFORM_VDB_MEMORY_LIMIT`` (bytes, optional suffix K, M or G), else 4 GiB.

    Returns
    -------
    float
    """
    if value is not None:
        return float(value)
    env = os.environ.get("METADEFORM_VDB_MEMORY_LIMIT", "").strip()
    if not env:
        return float(DEFAULT_MEMORY_LIMIT)
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(env[-1].upper(), 1)
    try:
        return float(env[:-1] if mult != 1 else env) * mult
    except ValueError:
        raise InputError(f"METADEFORM_VDB_MEMORY_LIMIT: expected bytes (e.g. 4G), got {env!r}") from None


def hash_arrays(*arrays: np.ndarray) -> str:
    """sha256 of arrays' shapes and bytes (hex): the cache key of shapes given as arrays."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def hash_file(path: str) -> str:
    """sha256 of a file's bytes (hex), read in 1 MiB blocks."""
    h = hashlib.sha256()
    try:
        with open_regular(path) as fh:  # a directory, a FIFO, a device: said so, never read
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return h.hexdigest()


_cache: OrderedDict[tuple, Grid] = OrderedDict()
_cache_lock = threading.Lock()


def _cached(key: tuple | None, make: Callable[[], Grid]) -> Grid:
    if key is None:
        return make()
    with _cache_lock:
        g = _cache.get(key)
        if g is not None:
            _cache.move_to_end(key)
            return g
    g = make()
    with _cache_lock:
        _cache[key] = g
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return g


def extent(points: np.ndarray) -> float:
    """Diagonal of the bounding box of (N, 3) points, world units (0 for no points)."""
    if len(points) == 0:
        return 0.0
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def estimate_mesh_memory(
    vertices: Any, faces: Any, *, radius: float, mode: str = "surface", voxel_size: float | None = None
) -> dict:
    """Estimate the memory of baking a mesh, without baking.

    Parameters
    ----------
    vertices : (V, 3) array_like
        Vertex positions, world units.
    faces : (F, 3) array_like of int
        Triangles (vertex indices).
    radius : float
        Influence radius R, world units.
    mode : {"surface", "volume"}
    voxel_size : float or None
        World units; None: :func:`default_voxel_size`.

    Returns
    -------
    dict
        ``voxels`` (estimated active voxels), ``peak_bytes`` (while baking), ``grid_bytes``
        (the result), ``voxel_size`` (world units), ``band`` (voxels).
    """
    V, F = as_points64(vertices, "vertices"), as_faces(faces)
    R = as_positive(radius, "radius")
    v = default_voxel_size(R, extent(V)) if voxel_size is None else as_positive(voxel_size, "voxel_size")
    n, peak, grid = _cvdb.estimate_mesh_memory(V, F, v, R, _mode(mode))
    return {"voxels": n, "peak_bytes": peak, "grid_bytes": grid, "voxel_size": v, "band": band_voxels(R, v)}


def estimate_points_memory(points: Any, *, radius: float, voxel_size: float | None = None) -> dict:
    """Estimate the memory of baking a point set (see :func:`estimate_mesh_memory`)."""
    P = as_points64(points, "points")
    R = as_positive(radius, "radius")
    v = default_voxel_size(R, extent(P)) if voxel_size is None else as_positive(voxel_size, "voxel_size")
    n, peak, grid = _cvdb.estimate_points_memory(P, v, R)
    return {"voxels": n, "peak_bytes": peak, "grid_bytes": grid, "voxel_size": v, "band": band_voxels(R, v)}


def bake_mesh(
    vertices: Any,
    faces: Any,
    *,
    radius: float,
    mode: str = "surface",
    voxel_size: float | None = None,
    memory_limit_bytes: float | None = None,
    source_hash: str | None = None,
    cache: bool = True,
) -> Grid:
    """Bake a triangle mesh into a distance grid.

    Parameters
    ----------
    vertices : (V, 3) array_like
        Vertex positions, world units.
    faces : (F, 3) array_like of int
        Triangles (vertex indices into ``vertices``).
    radius : float
        Influence radius R of the constraint, world units: the band is
        ``ceil(R / voxel_size) + 1`` voxels wide.
    mode : {"surface", "volume"}
        ``"surface"``: unsigned distance to the triangles (any mesh, open or not).
        ``"volume"``: signed distance, 0 inside; the mesh must be closed and consistently
        oriented (every edge shared by exactly two faces in opposite directions).
    voxel_size : float or None
        World units; None: :func:`default_voxel_size`.
    memory_limit_bytes : float or None
        Refuse (ResourceError) when the estimated peak memory exceeds this many bytes;
        None: :func:`memory_limit`; 0: no limit.
    source_hash : str or None
        Recorded as ``metadeform_source_hash``; None: sha256 of the arrays.
    cache : bool
        Reuse a grid baked from identical inputs earlier in this process.

    Returns
    -------
    Grid

    Raises
    ------
    InputError
        Empty mesh, bad shapes or indices, non-finite coordinates, ``voxel_size <= 0``, an open
        or non-manifold mesh in volume mode.
    ResourceError
        The estimated memory exceeds the limit.
    """
    V, F = as_points64(vertices, "vertices"), as_faces(faces)
    R = as_positive(radius, "radius")
    mode = _mode(mode)
    if len(V) == 0 or len(F) == 0:
        raise InputError(f"mesh: empty mesh ({len(V)} vertices, {len(F)} faces)")
    v = default_voxel_size(R, extent(V)) if voxel_size is None else as_positive(voxel_size, "voxel_size")
    limit = memory_limit(memory_limit_bytes)
    h = source_hash or hash_arrays(V, F)
    key = ("mesh", h, v, band_voxels(R, v), mode) if cache else None

    def make() -> Grid:
        return Grid(_cvdb.bake_mesh(V, F, v, R, mode, limit, h))

    return _cached(key, make)


def bake_points(
    points: Any,
    *,
    radius: float,
    voxel_size: float | None = None,
    memory_limit_bytes: float | None = None,
    source_hash: str | None = None,
    cache: bool = True,
) -> Grid:
    """Bake a point set into an unsigned distance grid (distance to the nearest point).

    Distances are exact at voxel centres (each point is a degenerate triangle for OpenVDB's
    mesh-to-volume conversion) and trilinearly interpolated in between.

    Parameters
    ----------
    points : (N, 3) array_like
        The points, world units.
    radius, voxel_size, memory_limit_bytes, source_hash, cache
        As for :func:`bake_mesh`.

    Returns
    -------
    Grid
        Surface mode.
    """
    P = as_points64(points, "points")
    R = as_positive(radius, "radius")
    if len(P) == 0:
        raise InputError("points: empty point set")
    v = default_voxel_size(R, extent(P)) if voxel_size is None else as_positive(voxel_size, "voxel_size")
    limit = memory_limit(memory_limit_bytes)
    h = source_hash or hash_arrays(P)
    key = ("points", h, v, band_voxels(R, v)) if cache else None
    return _cached(key, lambda: Grid(_cvdb.bake_points(P, v, R, limit, h)))


def bake_mesh_file(
    path: str | os.PathLike,
    *,
    radius: float,
    mode: str = "surface",
    voxel_size: float | None = None,
    memory_limit_bytes: float | None = None,
    cache: bool = True,
) -> Grid:
    """Bake a mesh file (see :func:`bake_mesh`); the source hash is the sha256 of the file."""
    p = os.fspath(path)
    h = hash_file(p)
    R = as_positive(radius, "radius")
    mode = _mode(mode)
    if cache and voxel_size is not None:
        v = as_positive(voxel_size, "voxel_size")
        with _cache_lock:
            g = _cache.get(("mesh", h, v, band_voxels(R, v), mode))
        if g is not None:
            return g
    V, F = load_mesh(p)
    return bake_mesh(
        V,
        F,
        radius=R,
        mode=mode,
        voxel_size=voxel_size,
        memory_limit_bytes=memory_limit_bytes,
        source_hash=h,
        cache=cache,
    )


def bake_points_file(
    path: str | os.PathLike,
    *,
    radius: float,
    voxel_size: float | None = None,
    memory_limit_bytes: float | None = None,
    cache: bool = True,
) -> Grid:
    """Bake a point file (see :func:`bake_points`, :func:`load_points`)."""
    p = os.fspath(path)
    P = load_points(p)
    return bake_points(
        P,
        radius=radius,
        voxel_size=voxel_size,
        memory_limit_bytes=memory_limit_bytes,
        source_hash=hash_file(p),
        cache=cache,
    )
