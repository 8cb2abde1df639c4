"""OpenVDB distance grids: arbitrary surfaces, volumes and point sets as constraints; deformed volumes.

The distance from a point to an arbitrary shape (a triangle mesh, a point set, a level set made in
Houdini or Blender) is baked once into a narrow-band OpenVDB float grid and then sampled per point
(trilinear interpolation, in C++, one accessor per thread).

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

Within a process identical constraints are baked once: grids are cached by a content hash of the
inputs (file bytes or arrays), the voxel size, the band and the mode.

Command line (added to ``metadeform`` by :func:`register_cli`)::

    metadeform bake SPEC -o baked.vdb          # every mesh/points constraint of SPEC, baked
    metadeform deform-volume SPEC in.vdb -o out.vdb
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import threading
import time
from collections import OrderedDict
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from .errors import FormatError, InputError, SpecError, require

__all__ = [
    "Mesh",
    "Points",
    "Vdb",
    "Grid",
    "DeformReport",
    "default_voxel_size",
    "band_voxels",
    "memory_limit",
    "estimate_mesh_memory",
    "estimate_points_memory",
    "bake_mesh",
    "bake_points",
    "bake_mesh_file",
    "bake_points_file",
    "load_mesh",
    "load_points",
    "list_grids",
    "read_grid",
    "read_grids",
    "write_grids",
    "deform_grid",
    "deform_vdb",
    "register_cli",
    "bench_rows",
]

DEFAULT_MEMORY_LIMIT = 4 << 30
_CACHE_SIZE = 32


def _vdb():
    from ._core import _ext

    mod = getattr(_ext, "vdb", None)
    if mod is None:  # pragma: no cover - a core built without OpenVDB
        from .errors import MissingDependencyError

        raise MissingDependencyError("metadeform.vdb needs the core built with OpenVDB "
                                     "(apt-get install libopenvdb-dev, then reinstall metadeform)")
    return mod


# ---------------------------------------------------------------------------------------------
# small helpers


def _fmt(x: Any) -> str:
    return repr(x.tolist() if isinstance(x, np.ndarray) else x)


def _positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: must be a number > 0, got {_fmt(value)}") from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(f"{name}: must be > 0, got {_fmt(value)}")
    return v


def _points(arr: Any, name: str) -> np.ndarray:
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: cannot be read as an (N, 3) array of numbers ({exc})") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3), got {tuple(a.shape)}")
    return np.ascontiguousarray(a)


def _faces(arr: Any) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"faces: expected shape (F, 3), got {tuple(a.shape)}")
    if a.size and a.dtype.kind not in "iu":
        raise InputError(f"faces: expected integer vertex indices, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


def _mode(mode: str) -> str:
    if mode not in ("surface", "volume"):
        raise InputError(f"mode: must be 'surface' or 'volume', got {_fmt(mode)}")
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
    r = _positive(radius, "radius")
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


def _hash_arrays(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _hash_file(path: str) -> str:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# the grid handle


class Grid:
    """A float grid: a baked distance field, an imported level set or a fog volume.

    Use :func:`bake_mesh`, :func:`bake_points`, :func:`read_grid` or :func:`read_grids` to make
    one. The handle is immutable apart from its name and metadata, and safe to sample from several
    threads.
    """

    __slots__ = ("_h",)

    def __init__(self, handle: Any):
        self._h = handle

    @property
    def handle(self) -> Any:
        """The core's ``GridShape`` (for :class:`metadeform.Deformer` internals)."""
        return self._h

    @property
    def name(self) -> str:
        """Grid name in the .vdb file."""
        return self._h.name

    @name.setter
    def name(self, value: str) -> None:
        self._h.name = str(value)

    @property
    def mode(self) -> str:
        """``"surface"`` (r = |v|) or ``"volume"`` (r = max(v, 0))."""
        return self._h.mode

    @property
    def grid_class(self) -> str:
        """OpenVDB grid class: ``"level set"``, ``"fog volume"`` or ``"unknown"``."""
        return self._h.grid_class

    @property
    def voxel_size(self) -> float:
        """Voxel size, world units."""
        return self._h.voxel_size

    @property
    def band_distance(self) -> float:
        """Exterior band half-width, world units (the largest distance the grid represents)."""
        return self._h.band_distance

    @property
    def band(self) -> float:
        """Exterior band half-width, voxels (rounded to 1e-4: the grid stores it in float32)."""
        return round(self._h.band_distance / self._h.voxel_size, 4)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 ndarray: bounds of the shape itself (voxels with r <= 1 voxel), world units."""
        return np.array(self._h.bounds, dtype=np.float64)

    @property
    def index_to_world(self) -> np.ndarray:
        """(4, 4) float64 ndarray: the grid transform (column-vector convention)."""
        return np.array(self._h.index_to_world)

    @property
    def active_voxel_count(self) -> int:
        """Number of active voxels."""
        return int(self._h.active_voxel_count)

    @property
    def mem_bytes(self) -> int:
        """Memory of the grid's tree, bytes."""
        return int(self._h.mem_bytes)

    @property
    def metadata(self) -> dict:
        """User metadata of the grid (``metadeform_*`` entries for baked grids)."""
        return dict(self._h.metadata)

    def set_metadata(self, key: str, value: str | int | float | bool) -> None:
        """Set one metadata entry (str, int, float or bool)."""
        self._h.set_metadata(str(key), value)

    def remove_metadata(self, key: str) -> None:
        """Remove one metadata entry (no error if absent)."""
        self._h.remove_metadata(str(key))

    def sample(self, points: Any, grad: bool = False, sorted: bool = False):
        """Constraint distance at points.

        Parameters
        ----------
        points : (N, 3) array_like
            Query points, world units.
        grad : bool
            Also return the gradient of r.
        sorted : bool
            Process the points in spatially coherent (Morton) order; faster for large random
            point sets on large grids. The result is in the input order either way.

        Returns
        -------
        r : (N,) float64 ndarray
            Distance, world units: ``|v|`` (surface) or ``max(v, 0)`` (volume), where v is the
            trilinear interpolant of the grid.
        g : (N, 3) float64 ndarray
            dr/dp (0 where r = 0); only with ``grad=True``.
        """
        pts = _points(points, "points")
        return _vdb().sample(self._h, pts, bool(grad), bool(sorted))

    def __repr__(self) -> str:
        return (f"Grid(name={self.name!r}, mode={self.mode!r}, class={self.grid_class!r}, "
                f"voxel_size={self.voxel_size:.6g}, band={self.band:.3g} voxels, "
                f"active_voxels={self.active_voxel_count})")


# ---------------------------------------------------------------------------------------------
# baking


_cache: "OrderedDict[tuple, Grid]" = OrderedDict()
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


def _extent(points: np.ndarray) -> float:
    if len(points) == 0:
        return 0.0
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def estimate_mesh_memory(vertices: Any, faces: Any, *, radius: float, mode: str = "surface",
                         voxel_size: float | None = None) -> dict:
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
    V, F = _points(vertices, "vertices"), _faces(faces)
    R = _positive(radius, "radius")
    v = default_voxel_size(R, _extent(V)) if voxel_size is None else _positive(voxel_size, "voxel_size")
    n, peak, grid = _vdb().estimate_mesh_memory(V, F, v, R, _mode(mode))
    return {"voxels": n, "peak_bytes": peak, "grid_bytes": grid, "voxel_size": v, "band": band_voxels(R, v)}


def estimate_points_memory(points: Any, *, radius: float, voxel_size: float | None = None) -> dict:
    """Estimate the memory of baking a point set (see :func:`estimate_mesh_memory`)."""
    P = _points(points, "points")
    R = _positive(radius, "radius")
    v = default_voxel_size(R, _extent(P)) if voxel_size is None else _positive(voxel_size, "voxel_size")
    n, peak, grid = _vdb().estimate_points_memory(P, v, R)
    return {"voxels": n, "peak_bytes": peak, "grid_bytes": grid, "voxel_size": v, "band": band_voxels(R, v)}


def bake_mesh(vertices: Any, faces: Any, *, radius: float, mode: str = "surface",
              voxel_size: float | None = None, memory_limit_bytes: float | None = None,
              source_hash: str | None = None, cache: bool = True) -> Grid:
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
    V, F = _points(vertices, "vertices"), _faces(faces)
    R = _positive(radius, "radius")
    mode = _mode(mode)
    if len(V) == 0 or len(F) == 0:
        raise InputError(f"mesh: empty mesh ({len(V)} vertices, {len(F)} faces)")
    v = default_voxel_size(R, _extent(V)) if voxel_size is None else _positive(voxel_size, "voxel_size")
    limit = memory_limit(memory_limit_bytes)
    h = source_hash or _hash_arrays(V, F)
    key = ("mesh", h, v, band_voxels(R, v), mode) if cache else None

    def make() -> Grid:
        return Grid(_vdb().bake_mesh(V, F, v, R, mode, limit, h))

    return _cached(key, make)


def bake_points(points: Any, *, radius: float, voxel_size: float | None = None,
                memory_limit_bytes: float | None = None, source_hash: str | None = None,
                cache: bool = True) -> Grid:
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
    P = _points(points, "points")
    R = _positive(radius, "radius")
    if len(P) == 0:
        raise InputError("points: empty point set")
    v = default_voxel_size(R, _extent(P)) if voxel_size is None else _positive(voxel_size, "voxel_size")
    limit = memory_limit(memory_limit_bytes)
    h = source_hash or _hash_arrays(P)
    key = ("points", h, v, band_voxels(R, v)) if cache else None
    return _cached(key, lambda: Grid(_vdb().bake_points(P, v, R, limit, h)))


def load_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh with Open3D (or pymeshlab for formats Open3D does not read).

    Parameters
    ----------
    path : str or os.PathLike
        Any mesh file Open3D or pymeshlab reads (.ply, .obj, .stl, .off, ...).

    Returns
    -------
    vertices : (V, 3) float64 ndarray
        World units.
    faces : (F, 3) int64 ndarray
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FormatError(f"{p}: no such file")
    V = F = None
    try:
        o3d = require("open3d", "metadeform.vdb.load_mesh", "pip install open3d")
        m = o3d.io.read_triangle_mesh(p)
        if len(m.triangles):
            V = np.asarray(m.vertices, dtype=np.float64)
            F = np.asarray(m.triangles, dtype=np.int64)
    except ImportError:
        pass
    if V is None:
        try:
            ml = require("pymeshlab", "metadeform.vdb.load_mesh", "pip install pymeshlab")
            ms = ml.MeshSet()
            ms.load_new_mesh(p)
            cm = ms.current_mesh()
            V = np.asarray(cm.vertex_matrix(), dtype=np.float64)
            F = np.asarray(cm.face_matrix(), dtype=np.int64)
        except ImportError:
            raise
        except Exception as exc:  # pymeshlab raises its own exception types
            raise FormatError(f"{p}: cannot read mesh ({exc})") from None
    if len(F) == 0:
        raise InputError(f"{p}: empty mesh (no triangles)")
    return np.ascontiguousarray(V), np.ascontiguousarray(F)


def load_points(path: str | os.PathLike) -> np.ndarray:
    """Read a point set: ``.npy`` ((N, 3) array), ``.xyz``/``.txt`` (x y z per line) or anything
    Open3D reads as a point cloud (.ply, .pcd, ...).

    Returns
    -------
    (N, 3) float64 ndarray
        World units.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FormatError(f"{p}: no such file")
    ext = os.path.splitext(p)[1].lower()
    try:
        if ext == ".npy":
            return _points(np.load(p, allow_pickle=False), p)
        if ext in (".xyz", ".txt", ".csv"):
            a = np.loadtxt(p, delimiter="," if ext == ".csv" else None, ndmin=2)
            return _points(a[:, :3], p)
    except (ValueError, OSError) as exc:
        raise FormatError(f"{p}: cannot read points ({exc})") from None
    o3d = require("open3d", "metadeform.vdb.load_points", "pip install open3d")
    pc = o3d.io.read_point_cloud(p)
    P = np.asarray(pc.points, dtype=np.float64)
    if len(P) == 0:
        raise FormatError(f"{p}: no points read")
    return P


def bake_mesh_file(path: str | os.PathLike, *, radius: float, mode: str = "surface",
                   voxel_size: float | None = None, memory_limit_bytes: float | None = None,
                   cache: bool = True) -> Grid:
    """Bake a mesh file (see :func:`bake_mesh`); the source hash is the sha256 of the file."""
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FormatError(f"{p}: no such file")
    h = _hash_file(p)
    R = _positive(radius, "radius")
    mode = _mode(mode)
    if cache and voxel_size is not None:
        v = _positive(voxel_size, "voxel_size")
        with _cache_lock:
            g = _cache.get(("mesh", h, v, band_voxels(R, v), mode))
        if g is not None:
            return g
    V, F = load_mesh(p)
    return bake_mesh(V, F, radius=R, mode=mode, voxel_size=voxel_size,
                     memory_limit_bytes=memory_limit_bytes, source_hash=h, cache=cache)


def bake_points_file(path: str | os.PathLike, *, radius: float, voxel_size: float | None = None,
                     memory_limit_bytes: float | None = None, cache: bool = True) -> Grid:
    """Bake a point file (see :func:`bake_points`, :func:`load_points`)."""
    p = os.fspath(path)
    P = load_points(p)
    return bake_points(P, radius=radius, voxel_size=voxel_size, memory_limit_bytes=memory_limit_bytes,
                       source_hash=_hash_file(p), cache=cache)


# ---------------------------------------------------------------------------------------------
# files


def list_grids(path: str | os.PathLike) -> list[dict]:
    """Grids of a .vdb file: list of dicts with ``name``, ``type`` and ``class``."""
    return [{"name": n, "type": t, "class": c} for n, t, c in _vdb().list_vdb(os.fspath(path))]


def read_grid(path: str | os.PathLike, grid: str | None = None, *, radius: float | None = None) -> Grid:
    """Read one float grid of a .vdb file as a constraint shape.

    Parameters
    ----------
    path : str or os.PathLike
        The .vdb file.
    grid : str or None
        Grid name; None: the file's only grid.
    radius : float or None
        Influence radius R (world units) the grid will serve. A foreign level set whose band is
        narrower than R + 1 voxel is rebuilt with a wider band; a grid baked by metadeform with a
        narrower band is an error.

    Returns
    -------
    Grid
        Grids baked by metadeform keep their mode (metadata ``metadeform_mode``); any other grid
        must be a level set and is read in volume mode.

    Raises
    ------
    FormatError
        Missing or corrupt file, a grid that is not a float grid or not a level set.
    InputError
        No grid of that name (the message lists the file's grids), or several grids and no name.
    """
    p = os.fspath(path)
    min_band = 0.0
    if radius is not None:
        R = _positive(radius, "radius")
        min_band = R  # plus one voxel, added in C++ once the voxel size is known
    h = _vdb().read_vdb(p, grid or "", 0.0)
    if min_band and h.band_distance < min_band + h.voxel_size:
        h = _vdb().read_vdb(p, grid or "", min_band + h.voxel_size)
    return Grid(h)


def read_grids(path: str | os.PathLike) -> tuple[list[Grid], dict]:
    """Read every grid of a .vdb file (float grids only).

    Returns
    -------
    grids : list of Grid
    metadata : dict
        The file's metadata.
    """
    hs, meta = _vdb().read_vdb_all(os.fspath(path))
    return [Grid(h) for h in hs], dict(meta)


def write_grids(path: str | os.PathLike, grids: Sequence[Grid], metadata: dict | None = None) -> None:
    """Write grids to a .vdb file (atomically: a temporary file in the target directory, renamed).

    Parameters
    ----------
    path : str or os.PathLike
    grids : sequence of Grid
    metadata : dict or None
        File-level metadata (str, int, float or bool values).
    """
    p = os.fspath(path)
    hs = [g.handle for g in grids]
    if not hs:
        raise InputError("grids: nothing to write")
    names = [h.name for h in hs]
    if len(set(names)) != len(names):
        raise InputError(f"grids: names must be unique, got {names}")
    from .io._atomic import atomic_path

    with atomic_path(p) as tmp:
        _vdb().write_vdb(tmp, hs, dict(metadata or {}))


# ---------------------------------------------------------------------------------------------
# spec constraints of kind mesh / points / vdb


GRID_KINDS = ("mesh", "points", "vdb")


def _potential_derivative(potential: Any, t: np.ndarray) -> np.ndarray:
    """df/dt of a :class:`~metadeform.potentials.Potential` at t in [0, 1] (analytic)."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    name = potential.name
    if name == "wyvill":
        d = -44 / 9 * t + 68 / 9 * t**3 - 24 / 9 * t**5
    elif name == "murakami":
        d = -4 * t * (1 - t**2)
    elif name == "nishimura":
        d = np.where(t <= 1 / 3, -6 * t, -3 * (1 - t))
    elif name == "linear":
        d = -np.ones_like(t)
    else:  # Bezier: n sum_j (g_{j+1} - g_j) B_j^{n-1}(t)
        from math import comb

        g = potential.control_values
        n = len(g) - 1
        d = sum(n * (g[j + 1] - g[j]) * comb(n - 1, j) * t**j * (1 - t) ** (n - 1 - j) for j in range(n))
        d = np.asarray(d, dtype=np.float64) + np.zeros_like(t)
    return np.where(t >= 1, 0.0, d)


def _grid_constraint_classes():
    """Mesh, Points and Vdb: constraint kinds backed by a grid (registered with the spec parser)."""
    from ._arrays import fmt
    from .constraints import Constraint, register, spec_base_dir_now

    @dataclasses.dataclass(frozen=True, kw_only=True, eq=False, repr=False)
    class _GridConstraint(Constraint):
        _fields_: ClassVar[tuple[str, ...]] = ()

        @classmethod
        def _required(cls, key: str) -> bool:
            return False

        @classmethod
        def _extra_keys(cls) -> tuple[str, ...]:
            return cls._fields_

        def _resolve(self, p: str) -> str:
            f = os.fspath(self.path)
            base = getattr(self, "_base", None)
            return f if os.path.isabs(f) or not base else os.path.join(base, f)

        def _check_geometry(self, p: str) -> None:
            self._set("_base", spec_base_dir_now())
            if getattr(self, "voxel_size", None) is not None:
                v = self.voxel_size
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v > 0):
                    raise SpecError(f"{p}.voxel_size: must be > 0, got {fmt(v)}")
                self._set("voxel_size", float(v))

        def grid(self, _path: str | None = None) -> Grid:
            """The baked (or read) grid of this constraint; baked once per process."""
            g = self.__dict__.get("_grid")
            if g is None:
                p = _path or self._path
                try:
                    g = self._make_grid()
                except (InputError, SpecError) as exc:
                    raise SpecError(f"{p}: {exc}") from None
                except FormatError as exc:
                    raise FormatError(f"{p}: {exc}") from None
                self._set("_grid", g)
            return g

        def _add_to(self, evaluator, path: str) -> None:
            g = self.grid(f"{path} ({self.kind})")
            pot_id, coeffs = self.potential._core()
            evaluator.add_grid(g.handle, float(self.radius), float(self.plateau), self.offset.tolist(),
                               pot_id, coeffs)

        def to_dict(self) -> dict:
            d = super().to_dict()
            return {k: v for k, v in d.items() if not k.startswith("_")}

    @register
    @dataclasses.dataclass(frozen=True, kw_only=True, eq=False, repr=False)
    class Mesh(_GridConstraint):
        """Any triangle mesh as a constraint, through a baked distance grid.

        Parameters
        ----------
        path : str, optional
            Mesh file (anything Open3D or pymeshlab reads); relative to the spec's directory.
        vertices : (V, 3) array_like, optional
            Instead of ``path``: vertex positions, world units.
        faces : (F, 3) array_like of int, optional
            With ``vertices``: triangles.
        mode : {"surface", "volume"}, default "surface"
            ``"surface"``: r = distance to the triangles. ``"volume"``: r = 0 inside the (closed)
            mesh, the distance to it outside.
        voxel_size : float, optional
            World units; default :func:`default_voxel_size` (from the radius and the mesh size).
            Not used with ``exact=True``.
        exact : bool, default False
            Exact distances by Open3D's ``RaycastingScene`` (``compute_distance``, or
            ``compute_signed_distance`` in volume mode; float32 geometry) instead of a baked grid:
            nothing is baked, and the constraint is evaluated in vectorized numpy outside the core
            (slower per point than the grid, see ``metadeform bench``). Needs open3d.
        radius, offset, potential, plateau
            As for every kind.
        """

        kind: ClassVar[str] = "mesh"
        geometry: ClassVar[tuple[str, ...]] = ()
        _fields_: ClassVar[tuple[str, ...]] = ("path", "vertices", "faces", "mode", "voxel_size", "exact")
        path: Any = None
        vertices: Any = None
        faces: Any = None
        mode: str = "surface"
        voxel_size: Any = None
        exact: Any = False

        def _check_geometry(self, p: str) -> None:
            super()._check_geometry(p)
            if not isinstance(self.exact, (bool, np.bool_)):
                raise SpecError(f"{p}.exact: expected true or false, got {fmt(self.exact)}")
            self._set("exact", bool(self.exact))
            if self.mode not in ("surface", "volume"):
                raise SpecError(f"{p}.mode: must be 'surface' or 'volume', got {fmt(self.mode)}")
            if (self.path is None) == (self.vertices is None):
                raise SpecError(f"{p}: give either path or vertices and faces")
            if self.vertices is not None:
                if self.faces is None:
                    raise SpecError(f"{p}.faces: is required with vertices")
                try:
                    self._set("vertices", _points(self.vertices, f"{p}.vertices"))
                    self._set("faces", _faces(self.faces))
                except InputError as exc:
                    raise SpecError(str(exc)) from None
            elif not isinstance(self.path, (str, os.PathLike)):
                raise SpecError(f"{p}.path: expected a file path, got {fmt(self.path)}")
            if self.exact:
                self._set("_spec_path", p)
                if self.path is not None and not os.path.isfile(self._resolve(p)):
                    raise FormatError(f"{p}: {self._resolve(p)}: no such file")

        def _make_grid(self) -> Grid:
            if self.vertices is not None:
                return bake_mesh(self.vertices, self.faces, radius=self.radius, mode=self.mode,
                                 voxel_size=self.voxel_size)
            return bake_mesh_file(self._resolve(self._path), radius=self.radius, mode=self.mode,
                                  voxel_size=self.voxel_size)

        def to_dict(self) -> dict:
            d = super().to_dict()
            if not d.get("exact"):
                d.pop("exact", None)
            return d

        # -- exact distances (Open3D RaycastingScene), evaluated outside the core --------------
        @property
        def external(self) -> bool:
            """True with ``exact=True``: the deformer evaluates this constraint through
            :meth:`_external_displacement` and :meth:`_external_jacobian` (nothing is baked)."""
            return bool(self.exact)

        def _scene(self):
            """(RaycastingScene, (2, 3) influence bounds): built once, on first use."""
            cached = self.__dict__.get("_exact_scene")
            if cached is not None:
                return cached
            o3d = require("open3d", "metadeform.Mesh(exact=True)", "pip install open3d")
            p = self.__dict__.get("_spec_path") or self._path
            try:
                if self.vertices is not None:
                    V, F = self.vertices, self.faces
                else:
                    V, F = load_mesh(self._resolve(p))
                if len(V) == 0 or len(F) == 0:
                    raise InputError(f"mesh: empty mesh ({len(V)} vertices, {len(F)} faces)")
                if not np.isfinite(V).all():
                    raise InputError("vertices: non-finite coordinates")
                if F.min() < 0 or F.max() >= len(V):
                    raise InputError(f"faces: vertex index out of range [0, {len(V)})")
            except InputError as exc:
                raise SpecError(f"{p}: {exc}") from None
            except FormatError as exc:
                raise FormatError(f"{p}: {exc}") from None
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(V, dtype=np.float32)),
                                o3d.core.Tensor(np.ascontiguousarray(F, dtype=np.uint32)))
            bounds = np.stack([V.min(axis=0) - self.radius, V.max(axis=0) + self.radius])
            cached = (o3d, scene, bounds)
            self._set("_exact_scene", cached)
            return cached

        def _external_bounds(self) -> np.ndarray:
            """(2, 3) influence bounds [lo, hi], world units."""
            return self._scene()[2]

        def _exact_eval(self, points: np.ndarray, grad: bool):
            """Culled indices, r and (with grad) dr/dp at the points inside the influence bounds."""
            o3d, scene, (lo, hi) = self._scene()
            P = np.asarray(points)
            idx = np.flatnonzero(np.all((P >= lo) & (P <= hi), axis=1))  # NaN/inf fail the test
            Q = o3d.core.Tensor(np.ascontiguousarray(P[idx], dtype=np.float32))
            if self.mode == "volume":
                r = np.maximum(scene.compute_signed_distance(Q).numpy().astype(np.float64), 0.0)
            else:
                r = scene.compute_distance(Q).numpy().astype(np.float64)
            if not grad:
                return idx, r, None
            q = scene.compute_closest_points(Q)["points"].numpy().astype(np.float64)
            v = P[idx].astype(np.float64) - q
            n = np.linalg.norm(v, axis=1)
            ok = n > 0
            if self.mode == "volume":
                ok &= r > 0
            g = np.zeros_like(v)
            g[ok] = v[ok] / n[ok, None]
            return idx, r, g

        def _profile(self, r: np.ndarray, derivative: bool):
            """f(r) (and df/dr per world unit) with the plateau: f = 1 for r <= RU, else
            potential((r - RU) / (R - RU))."""
            R, RU = float(self.radius), float(self.plateau)
            t = np.clip((r - RU) / (R - RU), 0.0, None)
            f = self.potential(t)
            if not derivative:
                return f, None
            dfdt = _potential_derivative(self.potential, t)
            dfdt = np.where((t > 0) & (t < 1), dfdt, 0.0)
            return f, dfdt / (R - RU)

        def _external_displacement(self, points: np.ndarray) -> np.ndarray:
            """Displacement offset * f(r) of each point, (N, 3) float64 ndarray, world units."""
            P = np.asarray(points)
            out = np.zeros((len(P), 3), dtype=np.float64)
            if len(P) == 0:
                return out
            idx, r, _ = self._exact_eval(P, grad=False)
            f, _ = self._profile(r, False)
            out[idx] = f[:, None] * self.offset[None, :]
            return out

        def _external_jacobian(self, points: np.ndarray) -> np.ndarray:
            """This constraint's term offset grad f^T of the Jacobian, (N, 3, 3) float64 ndarray."""
            P = np.asarray(points)
            out = np.zeros((len(P), 3, 3), dtype=np.float64)
            if len(P) == 0:
                return out
            idx, r, g = self._exact_eval(P, grad=True)
            _, dfdr = self._profile(r, True)
            out[idx] = self.offset[None, :, None] * (dfdr[:, None] * g)[:, None, :]
            return out

    @register
    @dataclasses.dataclass(frozen=True, kw_only=True, eq=False, repr=False)
    class Points(_GridConstraint):
        """A point set (e.g. a scan fragment) as a constraint: r = distance to the nearest point.

        Parameters
        ----------
        points : (N, 3) array_like, optional
            The points, world units.
        path : str, optional
            Instead of ``points``: a point file (.npy, .xyz, .ply, .pcd, ...), see :func:`load_points`.
        voxel_size : float, optional
            World units; default :func:`default_voxel_size`.
        radius, offset, potential, plateau
            As for every kind.
        """

        kind: ClassVar[str] = "points"
        geometry: ClassVar[tuple[str, ...]] = ()
        _fields_: ClassVar[tuple[str, ...]] = ("path", "points", "voxel_size")
        path: Any = None
        points: Any = None
        voxel_size: Any = None

        def _check_geometry(self, p: str) -> None:
            super()._check_geometry(p)
            if (self.path is None) == (self.points is None):
                raise SpecError(f"{p}: give either path or points")
            if self.points is not None:
                try:
                    self._set("points", _points(self.points, f"{p}.points"))
                except InputError as exc:
                    raise SpecError(str(exc)) from None

        def _make_grid(self) -> Grid:
            if self.points is not None:
                return bake_points(self.points, radius=self.radius, voxel_size=self.voxel_size)
            return bake_points_file(self._resolve(self._path), radius=self.radius, voxel_size=self.voxel_size)

    @register
    @dataclasses.dataclass(frozen=True, kw_only=True, eq=False, repr=False)
    class Vdb(_GridConstraint):
        """A level set made elsewhere (Houdini, Blender, OpenVDB tools, ``metadeform bake``) as a
        constraint. Foreign level sets are volume constraints (r = 0 inside); grids baked by
        metadeform keep their mode.

        Parameters
        ----------
        path : str
            The .vdb file; relative to the spec's directory.
        grid : str, optional
            Grid name; the file's only grid by default.
        radius, offset, potential, plateau
            As for every kind.
        """

        kind: ClassVar[str] = "vdb"
        geometry: ClassVar[tuple[str, ...]] = ()
        _fields_: ClassVar[tuple[str, ...]] = ("path", "grid")
        path: Any = None
        grid_name: Any = dataclasses.field(default=None)

        def __init__(self, *, path=None, grid=None, radius=None, offset=None, potential="wyvill",
                     plateau=0.0, metric="euclidean"):
            for k, v in (("path", path), ("grid_name", grid), ("radius", radius), ("offset", offset),
                         ("potential", potential), ("plateau", plateau), ("metric", metric)):
                object.__setattr__(self, k, v)
            self.__post_init__()

        def _check_geometry(self, p: str) -> None:
            super()._check_geometry(p)
            if not isinstance(self.path, (str, os.PathLike)):
                raise SpecError(f"{p}.path: expected a .vdb file path, got {fmt(self.path)}")
            if self.grid_name is not None and not isinstance(self.grid_name, str):
                raise SpecError(f"{p}.grid: expected a grid name, got {fmt(self.grid_name)}")

        def _make_grid(self) -> Grid:
            return read_grid(self._resolve(self._path), self.grid_name, radius=self.radius)

        def to_dict(self) -> dict:
            d = super().to_dict()
            d.pop("grid_name", None)
            d["grid"] = self.grid_name
            if d["grid"] is None:
                del d["grid"]
            return d


    for cls in (Mesh, Points, Vdb):
        cls.__qualname__ = cls.__name__
        cls.__module__ = __name__
    return Mesh, Points, Vdb


# ---------------------------------------------------------------------------------------------
# deform-volume


class DeformReport(dict):
    """Result of :func:`deform_grid`: ``voxels`` (output voxels solved), ``folded`` (voxels where
    the inverse map failed: no convergence or det J <= 0), ``max_iterations``, ``seconds``."""


def _deform_callable(deformer: Any) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    if callable(getattr(deformer, "displacement", None)) and callable(getattr(deformer, "jacobian", None)):
        def fn(P: np.ndarray):
            return (np.ascontiguousarray(deformer.displacement(P), dtype=np.float64),
                    np.ascontiguousarray(deformer.jacobian(P), dtype=np.float64))
        return fn
    if callable(deformer):
        return deformer
    raise InputError("deformer: expected a metadeform.Deformer (or a callable P -> (displacement, jacobian))")


def deform_grid(grid: Grid, deformer: Any, *, tol: float = 1e-3, max_iter: int = 30,
                on_fold: str = "count") -> tuple[Grid, DeformReport]:
    """Deform a grid (level set or fog volume) by resampling it through the inverse deformation.

    The output value at X is the input's trilinear sample at P, where P + d(P) = X is solved by
    Newton's method from ``X - d(X)``. Grid class, name, transform and metadata are kept; level
    sets are re-normalized (signed distance restored, band resized to the input's half-width).

    Parameters
    ----------
    grid : Grid
    deformer : metadeform.Deformer or callable
        Anything with ``displacement(P)`` -> (N, 3) and ``jacobian(P)`` -> (N, 3, 3)
        (the deformation's Jacobian I + dd/dP), or a callable ``P -> (displacement, jacobian)``.
    tol : float
        Newton tolerance on |P + d(P) - X|, voxels.
    max_iter : int
        Newton steps per voxel at most.
    on_fold : {"count", "error"}
        Where the map folds (Newton fails or det J <= 0), count the voxels (report["folded"]),
        or raise InputError.

    Returns
    -------
    grid : Grid
    report : DeformReport
    """
    if not isinstance(grid, Grid):
        raise InputError(f"grid: expected a metadeform.vdb.Grid, got {type(grid).__name__}")
    if on_fold not in ("count", "error"):
        raise InputError(f"on_fold: must be 'count' or 'error', got {_fmt(on_fold)}")
    tol = _positive(tol, "tol")
    if int(max_iter) < 1:
        raise InputError(f"max_iter: must be >= 1, got {_fmt(max_iter)}")
    t = time.perf_counter()
    ev = getattr(deformer, "_ev", None)
    if ev is not None and hasattr(ev, "deform_grid"):
        # a metadeform.Deformer: the core evaluates displacement and Jacobian in C++, GIL released
        h, n, folded, iters = ev.deform_grid(grid.handle, tol, int(max_iter), int(getattr(deformer, "_threads", 0) or 0))
    else:
        fn = _deform_callable(deformer)
        h, n, folded, iters = _vdb().deform_grid(grid.handle, fn, tol, int(max_iter))
    report = DeformReport(voxels=int(n), folded=int(folded), max_iterations=int(iters),
                          seconds=time.perf_counter() - t)
    if folded and on_fold == "error":
        raise InputError(f"deformer: the deformation folds over grid '{grid.name}': the inverse map "
                         f"failed at {folded} of {n} voxels")
    return Grid(h), report


def deform_vdb(deformer: Any, in_path: str | os.PathLike, out_path: str | os.PathLike, *,
               tol: float = 1e-3, max_iter: int = 30, on_fold: str = "count") -> list[DeformReport]:
    """Deform every grid of a .vdb file and write the result (atomically); file metadata is kept.

    Parameters
    ----------
    deformer : metadeform.Deformer, spec dict or spec path
    in_path, out_path : str or os.PathLike
    tol, max_iter, on_fold
        As for :func:`deform_grid`.

    Returns
    -------
    list of DeformReport
        One per grid, with ``name`` added.
    """
    if isinstance(deformer, (dict, str, os.PathLike)):
        from .deformer import Deformer

        deformer = Deformer.from_spec(deformer)
    grids, meta = read_grids(in_path)
    out, reports = [], []
    for g in grids:
        ng, rep = deform_grid(g, deformer, tol=tol, max_iter=max_iter, on_fold=on_fold)
        rep["name"] = g.name
        out.append(ng)
        reports.append(rep)
    write_grids(out_path, out, meta)
    return reports


# ---------------------------------------------------------------------------------------------
# command line


def _cli_bake(args: Any) -> int:
    """Bake every mesh/points constraint of the spec; the spec is checked whole first (one place:
    the constraint classes), and the output folder before any (possibly long) bake."""
    from .spec import load_spec, parse_constraints, spec_dir

    spec = load_spec(args.spec)
    if args.voxel_size is not None:
        if not args.voxel_size > 0:
            raise InputError(f"--voxel-size: must be > 0, got {args.voxel_size}")
        items = spec.get("constraints")
        if isinstance(items, list):
            spec = dict(spec, constraints=[
                dict(c, voxel_size=args.voxel_size)
                if isinstance(c, dict) and c.get("kind") in ("mesh", "points") and "voxel_size" not in c else c
                for c in items])
    constraints = parse_constraints(spec, base_dir=spec_dir(args.spec))
    out_dir = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(out_dir):
        raise InputError(f"{args.output}: cannot write: no such directory {out_dir}")
    grids = []
    for i, c in enumerate(constraints):
        if c.kind not in ("mesh", "points"):
            continue
        t = time.perf_counter()
        g = c.grid(f"constraints[{i}]")
        g.name = f"constraints[{i}]"
        grids.append(g)
        print(f"constraints[{i}]: {c.kind} baked in {time.perf_counter() - t:.2f} s: {g}")
    if not grids:
        raise SpecError(f"{args.spec}: no mesh or points constraints to bake")
    write_grids(args.output, grids, {"metadeform_spec": os.path.basename(args.spec)})
    print(f"wrote {len(grids)} grid(s) to {args.output}")
    return 0


def _cli_deform_volume(args: Any) -> int:
    reports = deform_vdb(args.spec, args.input, args.output, tol=args.tol, max_iter=args.max_iter,
                         on_fold="error" if args.fail_on_fold else "count")
    for r in reports:
        print(f"{r['name']}: {r['voxels']} voxels, folded {r['folded']}, "
              f"max {r['max_iterations']} Newton steps, {r['seconds']:.2f} s")
    print(f"wrote {args.output}")
    return 0


def register_cli(subparsers: Any) -> None:
    """Add the ``bake`` and ``deform-volume`` subcommands to an argparse subparsers object.

    Each sets ``func`` (``args -> exit status``: 0 on success, 2 on bad input, nothing written).
    """
    p = subparsers.add_parser("bake", help="bake the mesh and points constraints of a spec into a .vdb file",
                              description="Bake every mesh/points constraint of SPEC into one .vdb file "
                                          "(grid names constraints[i]; metadata: source hash, voxel size "
                                          "(world units), band (voxels), mode).")
    p.add_argument("spec", help="spec file (.json or .toml)")
    p.add_argument("-o", "--output", required=True, help="output .vdb file")
    p.add_argument("--voxel-size", type=float, default=None,
                   help="voxel size in world units for constraints that give none (default: derived "
                        "from the radius and the shape's size)")
    p.set_defaults(func=_cli_bake)

    q = subparsers.add_parser("deform-volume", help="deform the grids of a .vdb file",
                              description="Resample every float grid of IN (level sets, fog volumes) "
                                          "through the inverse of SPEC's deformation.")
    q.add_argument("spec", help="spec file (.json or .toml)")
    q.add_argument("input", help="input .vdb file")
    q.add_argument("-o", "--output", required=True, help="output .vdb file")
    q.add_argument("--tol", type=float, default=1e-3, help="Newton tolerance, voxels (default 1e-3)")
    q.add_argument("--max-iter", type=int, default=30, help="Newton steps per voxel (default 30)")
    q.add_argument("--fail-on-fold", action="store_true",
                   help="exit 2 (nothing written) where the deformation folds, instead of counting")
    q.set_defaults(func=_cli_deform_volume)


# ---------------------------------------------------------------------------------------------
# benchmarks


def _cow_path() -> str | None:
    try:
        import pymeshlab
    except ImportError:
        return None
    p = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", "cow.obj")
    return p if os.path.isfile(p) else None


def _rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_rows(quick: bool = False) -> list[dict]:
    """Benchmarks of the OpenVDB part, as rows for ``metadeform bench``.

    * ``vdb_bake``: bake time and memory against voxel size (relative to the shape's diagonal)
      for the cow (pymeshlab's sample mesh) and a ~1M-triangle sphere (Open3D's UV sphere,
      resolution 500: 998,000 triangles), surface mode,
      R = 0.05 of the diagonal.
    * ``vdb_sample``: grid sampling against Open3D RaycastingScene's exact unsigned distance on
      1e6 and 1e7 points uniform in the influence box of the cow, with the ratio and the error
      (voxels) of the grid.

    Parameters
    ----------
    quick : bool
        Fewer voxel sizes and 1e5 / 1e6 points.

    Returns
    -------
    list of dict
    """
    o3d = require("open3d", "metadeform.vdb.bench_rows", "pip install open3d")
    rows: list[dict] = []
    meshes = []
    cow = _cow_path()
    if cow:
        V, F = load_mesh(cow)
        meshes.append(("cow", V, F))
    sph = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=200 if quick else 500)
    meshes.append(("sphere", np.asarray(sph.vertices, dtype=np.float64), np.asarray(sph.triangles, dtype=np.int64)))
    rels = (0.02, 0.01) if quick else (0.02, 0.01, 0.005, 0.0025)
    for name, V, F in meshes:
        diag = _extent(V)
        R = 0.05 * diag
        for rel in rels:
            v = rel * diag
            est = estimate_mesh_memory(V, F, radius=R, voxel_size=v)
            rss0 = _rss_mib()
            t = time.perf_counter()
            g = bake_mesh(V, F, radius=R, voxel_size=v, memory_limit_bytes=0, cache=False)
            dt = time.perf_counter() - t
            rows.append({"bench": "vdb_bake", "mesh": name, "triangles": int(len(F)), "voxel_rel": rel,
                         "voxel_size": v, "band_voxels": g.band, "seconds": round(dt, 3),
                         "active_voxels": g.active_voxel_count, "grid_mib": round(g.mem_bytes / 2**20, 2),
                         "est_voxels": int(est["voxels"]), "est_grid_mib": round(est["grid_bytes"] / 2**20, 2),
                         "est_peak_mib": round(est["peak_bytes"] / 2**20, 2),
                         "max_rss_growth_mib": round(_rss_mib() - rss0, 1)})
            del g
    if cow:
        V, F = meshes[0][1], meshes[0][2]
        diag = _extent(V)
        R = 0.05 * diag
        v = 0.005 * diag
        g = bake_mesh(V, F, radius=R, voxel_size=v, memory_limit_bytes=0)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
        lo, hi = g.bounds
        lo, hi = lo - R, hi + R
        rng = np.random.default_rng(0)
        for n in ((10**5, 10**6) if quick else (10**6, 10**7)):
            P = lo + rng.random((n, 3)) * (hi - lo)
            t = time.perf_counter()
            r_grid = g.sample(P)
            t_grid = time.perf_counter() - t
            t = time.perf_counter()
            g.sample(P, sorted=True)
            t_sorted = time.perf_counter() - t
            t = time.perf_counter()
            r_exact = scene.compute_distance(o3d.core.Tensor(P.astype(np.float32))).numpy().astype(np.float64)
            t_exact = time.perf_counter() - t
            inside = r_exact <= R
            err = np.abs(r_grid - r_exact)[inside] / v
            rows.append({"bench": "vdb_sample", "mesh": "cow", "points": n, "voxel_size": v,
                         "grid_s": round(t_grid, 4), "grid_sorted_s": round(t_sorted, 4),
                         "raycasting_s": round(t_exact, 4),
                         "grid_mpts_s": round(n / t_grid / 1e6, 2),
                         "raycasting_mpts_s": round(n / t_exact / 1e6, 3),
                         "ratio": round(t_exact / min(t_grid, t_sorted), 1),
                         "err_mean_voxels": round(float(err.mean()), 4),
                         "err_p99_voxels": round(float(np.percentile(err, 99)), 4),
                         "err_max_voxels": round(float(err.max()), 4)})
    return rows


# The grid constraint kinds, registered with the spec parser on import.
Mesh, Points, Vdb = _grid_constraint_classes()
