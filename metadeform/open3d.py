"""Deform Open3D geometries (legacy and tensor), keeping every attribute.

``import metadeform`` never imports Open3D; this module does, when it is used.

>>> import open3d as o3d, metadeform as md                       # doctest: +SKIP
>>> from metadeform.open3d import deform                         # doctest: +SKIP
>>> mesh = o3d.io.read_triangle_mesh("cow.obj")                  # doctest: +SKIP
>>> moved = deform(mesh, md.Deformer.from_spec("spec.json"))     # doctest: +SKIP

Supported: ``open3d.geometry.PointCloud``, ``TriangleMesh``, ``LineSet`` and
``open3d.t.geometry.PointCloud``, ``TriangleMesh``, ``LineSet``. Positions are deformed; every
other attribute (colors, UVs, textures, materials, custom tensor attributes) is kept as it is,
except the ones that describe the local geometry, which are carried through the deformation with
the Jacobian J of the core (``Deformer.jacobian``, analytic), never recomputed from faces:

* vertex / point normals: n' = J^-T n, re-normalized to the input length (unit stays unit),
  computed with the positions in one pass of the core (``Deformer.deform_with_normals``);
* triangle normals: the same, with J evaluated at each triangle's centroid (in the undeformed
  geometry);
* point covariances (legacy ``covariances``, tensor ``covariances``): C' = J C J^T.

Tensor geometries keep their dtype (float32 stays float32; the arithmetic is float64) and
device (CUDA tensors are copied to the CPU for the core and back).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import InputError, require

__all__ = ["deform", "CHUNK"]

#: Points per chunk for the Jacobian-based transports (bounds the (N, 3, 3) temporaries).
CHUNK = 1 << 20


def _o3d():
    return require("open3d", "metadeform.open3d", "pip install 'metadeform[open3d]'")


def _transport_normals(deformer, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """n' = J^-T n at ``points``, chunked; same dtype as ``normals``."""
    out = np.empty(normals.shape, dtype=normals.dtype)
    for s in range(0, len(points), CHUNK):
        out[s : s + CHUNK] = deformer.transform_normals(points[s : s + CHUNK], normals[s : s + CHUNK])
    return out


def _transport_covariances(deformer, points: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """C' = J C J^T at ``points``, chunked; same dtype as ``cov``."""
    out = np.empty(cov.shape, dtype=cov.dtype)
    for s in range(0, len(points), CHUNK):
        j = deformer.jacobian(points[s : s + CHUNK])
        out[s : s + CHUNK] = np.einsum("nab,nbc,ndc->nad", j, cov[s : s + CHUNK].astype(np.float64), j)
    return out


def _centroids(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    return (p[t[:, 0]] + p[t[:, 1]] + p[t[:, 2]]) / 3.0


# -- legacy ---------------------------------------------------------------------------------------
def _deform_legacy(o3d, g: Any, deformer, in_place: bool) -> Any:
    out = g if in_place else type(g)(g)  # copy constructor: every attribute
    if isinstance(g, o3d.geometry.TriangleMesh):
        pts = np.asarray(g.vertices)
    else:
        pts = np.asarray(g.points)
    pts = np.array(pts, dtype=np.float64, copy=True)  # the undeformed positions (g may be out)
    if isinstance(g, o3d.geometry.TriangleMesh):
        if g.has_vertex_normals() and len(g.vertex_normals) == len(pts):
            moved, n = deformer.deform_with_normals(pts, np.asarray(g.vertex_normals))
            new = {"vertices": o3d.utility.Vector3dVector(moved), "vertex_normals": o3d.utility.Vector3dVector(n)}
        else:
            new = {"vertices": o3d.utility.Vector3dVector(deformer(pts))}
        if g.has_triangle_normals() and len(g.triangle_normals) == len(g.triangles):
            c = _centroids(pts, np.asarray(g.triangles))
            n = np.asarray(g.triangle_normals, dtype=np.float64)
            new["triangle_normals"] = o3d.utility.Vector3dVector(_transport_normals(deformer, c, n))
    elif isinstance(g, o3d.geometry.PointCloud):
        if g.has_normals():
            moved, n = deformer.deform_with_normals(pts, np.asarray(g.normals))
            new = {"points": o3d.utility.Vector3dVector(moved), "normals": o3d.utility.Vector3dVector(n)}
        else:
            new = {"points": o3d.utility.Vector3dVector(deformer(pts))}
        if g.has_covariances():
            cov = np.asarray(g.covariances, dtype=np.float64)
            new["covariances"] = o3d.utility.Matrix3dVector(_transport_covariances(deformer, pts, cov))
    else:  # LineSet
        new = {"points": o3d.utility.Vector3dVector(deformer(pts))}
    for name, value in new.items():
        setattr(out, name, value)
    return out


# -- tensor ---------------------------------------------------------------------------------------
def _to_numpy(t: Any) -> np.ndarray:
    return (t.cpu() if t.device.get_type().name != "CPU" else t).numpy()


def _clone_without(o3d, g: Any, drop: set[str]) -> Any:
    """A deep copy of the tensor geometry ``g`` (its attribute maps and its material) without the
    per-point attributes named in ``drop``, which the caller sets next: copying them would cost a
    pass over memory and, in fresh pages, a page fault per 4 KiB (2-5x the copy itself here). The
    positions, the map's primary key, are kept as an empty view until they are set."""
    is_mesh = isinstance(g, o3d.t.geometry.TriangleMesh)
    shallow = type(g)(g.device)
    points, points_out = (g.vertex, shallow.vertex) if is_mesh else (g.point, shallow.point)
    for name in points:
        if name not in drop:
            points_out[name] = points[name]  # shared; copied by the clone below
    points_out["positions"] = points["positions"][:0]
    for m in ("triangle",) if is_mesh else ("line",) if isinstance(g, o3d.t.geometry.LineSet) else ():
        src, dst = getattr(g, m), getattr(shallow, m)
        for name in src:
            dst[name] = src[name]
    out = shallow.clone()
    if g.has_valid_material():  # which Open3D's clone() drops
        out.material = g.material
    return out


def _to_tensor(o3d, arr: np.ndarray, device: Any) -> Any:
    t = o3d.core.Tensor.from_numpy(np.ascontiguousarray(arr))
    return t if device.get_type().name == "CPU" else t.to(device)


def _deform_tensor(o3d, g: Any, deformer, in_place: bool) -> Any:
    is_mesh = isinstance(g, o3d.t.geometry.TriangleMesh)
    attrs = g.vertex if is_mesh else g.point
    if "positions" not in attrs:
        raise InputError(f"geometry: this {type(g).__name__} has no positions")
    pos_t = attrs["positions"]
    device = pos_t.device
    # Every new value is computed from g's own arrays (views, never written) before the copy of
    # what is kept.
    pts = _to_numpy(pos_t)
    if pts.dtype not in (np.float32, np.float64):
        raise InputError(f"geometry: positions must be Float32 or Float64, got {pos_t.dtype}")
    if "normals" in attrs and not isinstance(g, o3d.t.geometry.LineSet):
        moved, n = deformer.deform_with_normals(pts, _to_numpy(attrs["normals"]))
        new = {"positions": moved, "normals": n}
    else:
        new = {"positions": deformer(pts)}
    if "covariances" in attrs and not is_mesh:
        cov = _to_numpy(attrs["covariances"])
        if cov.ndim == 3 and cov.shape[1:] == (3, 3):
            new["covariances"] = _transport_covariances(deformer, pts, cov)
    tri_normals = None
    if is_mesh and "normals" in g.triangle and "indices" in g.triangle:
        c = _centroids(pts, _to_numpy(g.triangle["indices"]))
        tri_normals = _transport_normals(deformer, c, _to_numpy(g.triangle["normals"]))
    out = g if in_place else _clone_without(o3d, g, set(new))  # every other attribute, same device
    out_attrs = out.vertex if is_mesh else out.point
    for name, value in new.items():
        out_attrs[name] = _to_tensor(o3d, value, device)
    if tri_normals is not None:
        out.triangle["normals"] = _to_tensor(o3d, tri_normals, device)
    return out


def deform(geometry: Any, deformer: Any, in_place: bool = False) -> Any:
    """Deform an Open3D geometry with a :class:`metadeform.Deformer`.

    Parameters
    ----------
    geometry : open3d.geometry or open3d.t.geometry PointCloud, TriangleMesh or LineSet
        Geometry in world units. Not modified unless ``in_place``.
    deformer : metadeform.Deformer, spec dict or spec path
        The deformation (see :func:`metadeform.as_deformer`).
    in_place : bool
        If True, modify ``geometry`` and return it; otherwise return a deformed copy.

    Returns
    -------
    Same type as ``geometry``
        Positions deformed; normals (vertex, point, triangle) and covariances carried through the
        Jacobian (see the module docstring); every other attribute unchanged. Tensor dtypes and
        device are kept.

    Raises
    ------
    InputError
        If ``geometry`` is not one of the supported types.
    MissingDependencyError
        If Open3D is not installed.
    """
    o3d = _o3d()
    legacy = (o3d.geometry.PointCloud, o3d.geometry.TriangleMesh, o3d.geometry.LineSet)
    tensor = (o3d.t.geometry.PointCloud, o3d.t.geometry.TriangleMesh, o3d.t.geometry.LineSet)
    from .deformer import as_deformer

    deformer = as_deformer(deformer)
    if isinstance(geometry, legacy):
        return _deform_legacy(o3d, geometry, deformer, bool(in_place))
    if isinstance(geometry, tensor):
        return _deform_tensor(o3d, geometry, deformer, bool(in_place))
    names = (
        ", ".join(f"open3d.geometry.{t.__name__}" for t in legacy)
        + ", "
        + ", ".join(f"open3d.t.geometry.{t.__name__}" for t in tensor)
    )
    raise InputError(f"geometry: expected one of {names}; got {type(geometry).__module__}.{type(geometry).__name__}")
