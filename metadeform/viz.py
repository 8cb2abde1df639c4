"""Open3D geometries that show constraints: the constraint, its region of influence, its offset.

As in the paper's figure 6: each constraint is drawn (point: small sphere; segment, polyline,
Bezier curve: line set; polygon, triangle: filled mesh plus outline; sphere, box, capsule:
meshes), its region of influence (the points within distance R, where it moves space) as a
wireframe, and its offset as an arrow from the constraint. Open3D is imported inside the
functions; the shapes are built with numpy.

>>> from metadeform.viz import constraint_geometry                      # doctest: +SKIP
>>> geoms = constraint_geometry("data/fig3_cow_segment.json")           # doctest: +SKIP
"""

from __future__ import annotations

from math import comb
from typing import Any

import numpy as np

from .constraints import entry_points
from .errors import require

__all__ = [
    "constraint_geometry",
    "constraint_dicts",
    "model_mesh",
    "COLORS",
    "ANALYTIC_KINDS",
    "influence_wire",
    "influence_radius",
    "offset_anchor",
    "curve_path",
    "constraints_span",
    "constraint_wire",
]

#: Colors (RGB in [0, 1]) of the drawn parts.
COLORS = {
    "constraint": (0.85, 0.10, 0.10),
    "influence": (0.45, 0.62, 0.95),
    "offset": (0.10, 0.65, 0.20),
    "control": (0.55, 0.55, 0.55),
}


def _o3d():
    return require("open3d", "metadeform.viz", "pip install 'metadeform[open3d]'")


# -- spec access -------------------------------------------------------------------------------
def constraint_dicts(spec_or_deformer: Any) -> list[dict]:
    """The constraints of a spec, a spec file, a Deformer or a list of constraints, as spec dicts.

    Parameters
    ----------
    spec_or_deformer : dict, str, os.PathLike, Deformer, Constraint or list of Constraint
        See :func:`metadeform.deformer.as_constraints` (specs are checked, nothing is baked).

    Returns
    -------
    list of dict
        One spec dict per constraint, with the defaults filled in.
    """
    from .deformer import as_constraints

    return [c.to_dict() for c in as_constraints(spec_or_deformer, "spec_or_deformer")]


# -- primitive builders (numpy) ------------------------------------------------------------------
def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to ``axis`` and to each other."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _lineset(o3d: Any, points: np.ndarray, lines: np.ndarray, color: Any) -> Any:
    ls = o3d.geometry.LineSet(
        o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)),
        o3d.utility.Vector2iVector(np.asarray(lines, dtype=np.int32)),
    )
    ls.paint_uniform_color(np.asarray(color, dtype=np.float64))
    return ls


def _polyline_lines(n: int, closed: bool = False) -> np.ndarray:
    idx = np.arange(n)
    lines = np.stack([idx[:-1], idx[1:]], axis=1)
    if closed and n > 2:
        lines = np.vstack([lines, [[n - 1, 0]]])
    return lines


def _circle(center, normal, radius, n=48) -> np.ndarray:
    u, v = _frame(np.asarray(normal, float))
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.asarray(center, float) + radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)


def _merge_lines(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    pts, lines, base = [], [], 0
    for p, l in parts:
        pts.append(p)
        lines.append(l + base)
        base += len(p)
    return np.vstack(pts), np.vstack(lines)


def _ring_parts(center, normal, radius, n=48) -> tuple[np.ndarray, np.ndarray]:
    return _circle(center, normal, radius, n), _polyline_lines(n, closed=True)


def _sphere_wire(center, radius, rotation=None, radii=None, n_lat=7, n_lon=8, n=48) -> tuple[np.ndarray, np.ndarray]:
    """Latitude/longitude wireframe of a sphere (or ellipsoid) as (points, lines)."""
    parts = []
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    for phi in np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)[1:-1]:
        ring = np.stack([np.cos(phi) * np.cos(a), np.cos(phi) * np.sin(a), np.full_like(a, np.sin(phi))], 1)
        parts.append((ring, _polyline_lines(n, closed=True)))
    b = np.linspace(0.0, np.pi, n // 2 + 1)
    for lon in np.linspace(0.0, np.pi, n_lon, endpoint=False):
        half = np.stack([np.sin(b) * np.cos(lon), np.sin(b) * np.sin(lon), np.cos(b)], 1)
        full = np.vstack([half, (half * [-1, -1, 1])[1:-1][::-1]])
        parts.append((full, _polyline_lines(len(full), closed=True)))
    pts, lines = _merge_lines(parts)
    scale = np.asarray(radii, float) if radii is not None else np.full(3, float(radius))
    pts = pts * scale
    if rotation is not None:
        pts = pts @ np.asarray(rotation, float).T
    return pts + np.asarray(center, float), lines


def _unit_ball_wire(metric, center, radius, rotation=None, radii=None) -> tuple[np.ndarray, np.ndarray]:
    """Wireframe of the unit ball of a metric (sphere, octahedron, cube, or a sampled p-ball)."""
    name = metric if isinstance(metric, str) else next(iter(metric))
    scale = np.asarray(radii, float) if radii is not None else np.full(3, float(radius))
    rot = np.eye(3) if rotation is None else np.asarray(rotation, float)
    c = np.asarray(center, float)
    if name == "manhattan":
        v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
        lines = np.array([[i, j] for i in range(6) for j in range(i + 1, 6) if not (v[i] + v[j] == 0).all()])
        return (v * scale) @ rot.T + c, lines
    if name == "chebyshev":
        v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        lines = np.array([[i, j] for i in range(8) for j in range(i + 1, 8) if np.abs(v[i] - v[j]).sum() == 2])
        return (v * scale) @ rot.T + c, lines
    if name in ("p", "blend"):
        pts, lines = _sphere_wire(np.zeros(3), 1.0)
        if name == "p":
            p = float(metric["p"])
            norm = (np.abs(pts) ** p).sum(axis=1) ** (1.0 / p)
        else:
            u = float(metric["blend"])
            norm = (1 - u) * np.linalg.norm(pts, axis=1) + u * np.abs(pts).max(axis=1)
        pts = pts / norm[:, None]
        return (pts * scale) @ rot.T + c, lines
    return _sphere_wire(c, radius, rotation=rot, radii=scale)


def _tube_wire(
    path: np.ndarray, radius: float, closed: bool = False, n=32, n_long=8, max_rings=24
) -> tuple[np.ndarray, np.ndarray]:
    """Wireframe of the set of points within ``radius`` of a polyline (rings, rails, end caps)."""
    path = np.asarray(path, float)
    parts = []
    seg_pts = np.vstack([path, path[:1]]) if closed else path
    # rings at the vertices and along each segment; rails between consecutive rings
    for a, b in zip(seg_pts[:-1], seg_pts[1:]):
        axis = b - a
        length = float(np.linalg.norm(axis))
        if length == 0:
            continue
        k = int(np.clip(np.ceil(length / radius * 1.5), 1, max_rings))
        u, v = _frame(axis)
        ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
        centers = a + np.linspace(0.0, 1.0, k + 1)[:, None] * axis
        pts = (centers[:, None, :] + ring[None]).reshape(-1, 3)
        rings = np.vstack([_polyline_lines(n, closed=True) + i * n for i in range(k + 1)])
        sel = np.arange(0, n, n // n_long)
        rails = np.stack([sel, sel + k * n], axis=1)
        parts.append((pts, np.vstack([rings, rails])))
    if not closed:
        for end in (path[0], path[-1]):
            parts.append(_sphere_wire(end, radius, n_lat=3, n_lon=4, n=n))
    else:
        for vtx in path:
            parts.append(_sphere_wire(vtx, radius, n_lat=1, n_lon=2, n=n))
    if not parts:
        return _sphere_wire(path[0], radius)
    return _merge_lines(parts)


def _rounded_rect(center, a, b, ha, hb, radius, n=12) -> tuple[np.ndarray, np.ndarray]:
    """Closed contour of a rectangle (half sides ha, hb along unit a, b) grown by radius."""
    arcs = []
    for k, (sa, sb) in enumerate([(1, 1), (-1, 1), (-1, -1), (1, -1)]):
        start = k * np.pi / 2
        ang = np.linspace(start, start + np.pi / 2, n)
        corner = center + sa * ha * a + sb * hb * b
        arcs.append(corner + radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b))
    pts = np.vstack(arcs)
    return pts, _polyline_lines(len(pts), closed=True)


def _bezier_curve(ctrl: np.ndarray, n: int = 96) -> np.ndarray:
    deg = len(ctrl) - 1
    u = np.linspace(0.0, 1.0, n)[:, None]
    basis = np.hstack([comb(deg, j) * u**j * (1 - u) ** (deg - j) for j in range(deg + 1)])
    return basis @ ctrl


def _polygon_frame(vertices: np.ndarray):
    c = vertices.mean(axis=0)
    normal = np.zeros(3)
    for p, q in zip(vertices, np.roll(vertices, -1, axis=0)):  # Newell's method (K vertices)
        normal += np.cross(p - c, q - c)
    normal /= np.linalg.norm(normal)
    u, v = _frame(normal)
    return c, normal, u, v


def _ear_clip(xy: np.ndarray) -> np.ndarray:
    """Triangulate a simple (possibly non-convex) 2-D polygon by ear clipping; (K-2, 3) indices."""
    idx = list(range(len(xy)))
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    if area < 0:
        idx.reverse()
    tris = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    guard = 0
    while len(idx) > 3 and guard < 10 * len(xy) ** 2:
        guard += 1
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = xy[i0], xy[i1], xy[i2]
            if cross(a, b, c) <= 0:
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                p = xy[j]
                if cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0:
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                break
        else:  # degenerate input: fall back to a fan
            break
    for k in range(1, len(idx) - 1):
        tris.append((idx[0], idx[k], idx[k + 1]))
    return np.asarray(tris, dtype=np.int32)


def _mesh(o3d, vertices: np.ndarray, triangles: np.ndarray, color, two_sided: bool = False):
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, np.int32)
    if two_sided:  # back faces on their own vertices, so vertex normals do not cancel
        t = np.vstack([t, t[:, ::-1] + len(v)])
        v = np.vstack([v, v])
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    m.compute_vertex_normals()
    m.paint_uniform_color(np.asarray(color, float))
    return m


def _sphere_mesh(o3d, center, radius, color, radii=None, rotation=None):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=20)
    v = np.asarray(m.vertices)
    scale = np.asarray(radii, float) if radii is not None else np.full(3, float(radius))
    v = v * scale
    if rotation is not None:
        v = v @ np.asarray(rotation, float).T
    m.vertices = o3d.utility.Vector3dVector(v + np.asarray(center, float))
    m.compute_vertex_normals()
    m.paint_uniform_color(np.asarray(color, float))
    return m


def _capsule_mesh(o3d, start, end, radius, color, n=32, n_cap=8):
    """Closed capsule surface (cylinder with hemispherical ends) as a TriangleMesh."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    length = float(np.linalg.norm(axis))
    if length == 0:
        return _sphere_mesh(o3d, start, radius, color)
    a = axis / length
    u, v = _frame(a)
    # profile (distance along the axis, ring radius): start cap, then end cap
    th = np.linspace(-np.pi / 2, 0.0, n_cap + 1)
    prof = [(radius * np.sin(t), radius * np.cos(t)) for t in th]
    prof += [(length + radius * np.sin(t), radius * np.cos(t)) for t in -th[::-1]]
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
    verts = np.vstack([start + z * a + rr * ring for z, rr in prof])
    rings = len(prof)
    i = np.arange(rings - 1)[:, None] * n
    j = np.arange(n)[None, :]
    p00, p01 = i + j, i + (j + 1) % n
    p10, p11 = p00 + n, p01 + n
    tris = np.vstack([np.stack([p00, p10, p11], -1).reshape(-1, 3), np.stack([p00, p11, p01], -1).reshape(-1, 3)])
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))
    m.remove_duplicated_vertices()
    m.remove_degenerate_triangles()
    m.compute_vertex_normals()
    m.paint_uniform_color(np.asarray(color, float))
    return m


def _arrow(o3d, origin, offset, scale, color):
    """Arrow mesh from ``origin`` to ``origin + offset`` (None for a zero offset)."""
    d = np.asarray(offset, float)
    length = float(np.linalg.norm(d))
    if length == 0 or not np.isfinite(length):
        return None
    shaft_r = max(0.015 * scale, 0.04 * length)
    cone_r = 2.2 * shaft_r
    cone_h = min(0.35 * length, 4.0 * cone_r)
    m = o3d.geometry.TriangleMesh.create_arrow(
        cylinder_radius=shaft_r, cone_radius=cone_r, cylinder_height=length - cone_h, cone_height=cone_h, resolution=16
    )
    # create_arrow points along +z from the origin; rotate +z onto d
    z = np.array([0.0, 0.0, 1.0])
    a = d / length
    w = np.cross(z, a)
    s, c = np.linalg.norm(w), float(z @ a)
    if s < 1e-12:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = w / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + s * kx + (1 - c) * (kx @ kx)
    v = np.asarray(m.vertices) @ rot.T + np.asarray(origin, float)
    m.vertices = o3d.utility.Vector3dVector(v)
    m.compute_vertex_normals()
    m.paint_uniform_color(np.asarray(color, float))
    return m


# -- the numpy pieces of a constraint's picture (shared with metadeform.edit) ----------------------
#: The kinds drawn from their own geometry; the others (grid-backed: mesh, points, vdb) are drawn by
#: their influence bounds only.
ANALYTIC_KINDS = ("point", "segment", "polyline", "bezier", "polygon", "triangle", "sphere", "box", "capsule")


def influence_radius(c: dict) -> float:
    """R of a constraint spec dict (the largest of an anisotropic point's ``radii``), world units."""
    return float(c["radius"]) if c.get("radius") is not None else float(np.max(c["radii"]))


def constraints_span(cons: list[dict]) -> float:
    """The largest extent of the constraints' own points (0 for fewer than two), world units."""
    pts = [entry_points(c) for c in cons if c["kind"] in ANALYTIC_KINDS]
    all_pts = np.vstack(pts) if pts else np.zeros((0, 3))
    return float(np.ptp(all_pts, axis=0).max()) if len(all_pts) > 1 else 0.0


def curve_path(c: dict) -> np.ndarray:
    """The polyline drawn for a segment, polyline or Bezier curve (sampled, 96 points), ``(M, 3)``."""
    if c["kind"] == "segment":
        return np.asarray([c["start"], c["end"]], float)
    if c["kind"] == "polyline":
        return np.asarray(c["points"], float)
    return _bezier_curve(np.asarray(c["control_points"], float))


def influence_wire(c: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """The region of influence of an analytic constraint as a wireframe.

    Parameters
    ----------
    c : dict
        A constraint's spec dict, defaults filled in (:func:`constraint_dicts`).

    Returns
    -------
    (points, lines) or None
        ``(M, 3) float64`` vertices, world units, and ``(L, 2) int`` index pairs: the points within
        R of the constraint in its metric (see :func:`constraint_geometry`); None for the kinds
        not in :data:`ANALYTIC_KINDS`.
    """
    kind = c["kind"]
    R = influence_radius(c)
    if kind == "point":
        return _unit_ball_wire(
            c.get("metric", "euclidean"),
            np.asarray(c["center"], float),
            R,
            rotation=c.get("rotation"),
            radii=c.get("radii"),
        )
    if kind in ("segment", "polyline", "bezier"):
        path = curve_path(c)
        if kind == "bezier":
            tube_path = path[:: max(1, len(path) // 12)]
            if not np.array_equal(tube_path[-1], path[-1]):
                tube_path = np.vstack([tube_path, path[-1:]])
        else:
            tube_path = path
        return _tube_wire(tube_path, R)
    if kind in ("polygon", "triangle"):
        verts = np.asarray(c["vertices"], float)
        normal = _polygon_frame(verts)[1]
        parts = [(verts + s * R * normal, _polyline_lines(len(verts), closed=True)) for s in (-1, 1)]
        parts.append(_tube_wire(verts, R, closed=True, n_long=4))
        return _merge_lines(parts)
    if kind == "sphere":
        return _sphere_wire(np.asarray(c["center"], float), float(c["sphere_radius"]) + R)
    if kind == "box":
        center = np.asarray(c["center"], float)
        h = np.asarray(c["half_extents"], float)
        axes = np.asarray(c.get("rotation", np.eye(3)), float).T  # rows: the box axes in world coordinates
        parts = [_rounded_rect(center, axes[i], axes[j], h[i], h[j], R) for i, j in ((0, 1), (1, 2), (2, 0))]
        return _merge_lines(parts)
    if kind == "capsule":
        ends = np.stack([np.asarray(c["start"], float), np.asarray(c["end"], float)])
        return _tube_wire(ends, float(c["capsule_radius"]) + R)
    return None


def constraint_wire(c: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """An analytic constraint itself as a wireframe (what ``solid=False`` draws, as numpy).

    Parameters
    ----------
    c : dict
        A constraint's spec dict, defaults filled in (:func:`constraint_dicts`).

    Returns
    -------
    (points, lines) or None
        ``(M, 3) float64`` vertices, world units, and ``(L, 2) int`` index pairs: a point's small
        ring triple (5% of R), a curve's polyline (a Bezier curve sampled, its control polygon
        appended), a polygon's outline, a sphere's or capsule's wireframe, a box's 12 edges; None
        for the kinds not in :data:`ANALYTIC_KINDS`.
    """
    kind = c["kind"]
    if kind == "point":
        center = np.asarray(c["center"], float)
        rr = 0.05 * influence_radius(c)
        return _merge_lines([_ring_parts(center, axis, rr, n=16) for axis in np.eye(3)])
    if kind in ("segment", "polyline", "bezier"):
        path = curve_path(c)
        parts = [(path, _polyline_lines(len(path)))]
        if kind == "bezier":
            ctrl = np.asarray(c["control_points"], float)
            parts.append((ctrl, _polyline_lines(len(ctrl))))
        return _merge_lines(parts)
    if kind in ("polygon", "triangle"):
        verts = np.asarray(c["vertices"], float)
        return verts, _polyline_lines(len(verts), closed=True)
    if kind == "sphere":
        return _sphere_wire(np.asarray(c["center"], float), float(c["sphere_radius"]), n_lat=3, n_lon=4)
    if kind == "box":
        h = np.asarray(c["half_extents"], float)
        rot = np.asarray(c.get("rotation", np.eye(3)), float)
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        lines = np.array([[i, j] for i in range(8) for j in range(i + 1, 8) if np.abs(signs[i] - signs[j]).sum() == 2])
        return (signs * h) @ rot.T + np.asarray(c["center"], float), lines
    if kind == "capsule":
        ends = np.stack([np.asarray(c["start"], float), np.asarray(c["end"], float)])
        return _tube_wire(ends, float(c["capsule_radius"]))
    return None


def offset_anchor(c: dict) -> np.ndarray | None:
    """Where a constraint's offset arrow starts, ``(3,) float64``, world units: the centre of a
    point, sphere or box, the middle (by length) of a curve, a polygon's centroid, a capsule's
    midpoint; None for the kinds not in :data:`ANALYTIC_KINDS`."""
    kind = c["kind"]
    if kind in ("point", "sphere", "box"):
        return np.asarray(c["center"], float)
    if kind in ("segment", "polyline", "bezier"):
        path = curve_path(c)
        lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
        half = 0.5 * lengths.sum()
        k = min(int(np.searchsorted(np.cumsum(lengths), half)), len(lengths) - 1)
        before = np.cumsum(lengths)[k] - lengths[k]
        t = (half - before) / lengths[k] if lengths[k] > 0 else 0.0
        return path[k] + t * (path[k + 1] - path[k])
    if kind in ("polygon", "triangle"):
        return np.asarray(c["vertices"], float).mean(axis=0)
    if kind == "capsule":
        return 0.5 * (np.asarray(c["start"], float) + np.asarray(c["end"], float))
    return None


# -- public ---------------------------------------------------------------------------------------
def model_mesh(points: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> Any:
    """The model itself (a mesh being deformed) as an Open3D mesh, with vertex normals.

    Parameters
    ----------
    points : (N, 3) float ndarray
        Vertex positions, world units.
    faces : (F, 3) int ndarray
        Triangles (0-based).
    colors : (N, 3) float ndarray, optional
        Vertex colors in [0, 1] (default: none; rendered in :data:`metadeform.render.MESH_COLOR`).

    Returns
    -------
    open3d.geometry.TriangleMesh
    """
    o3d = _o3d()
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)),
        o3d.utility.Vector3iVector(np.asarray(faces, dtype=np.int32)),
    )
    m.compute_vertex_normals()
    if colors is not None:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
    return m


def constraint_geometry(
    spec_or_deformer: Any, influence: bool = True, offsets: bool = True, colors: dict | None = None, solid: bool = True
) -> list:
    """Open3D geometries showing each constraint, its region of influence and its offset.

    Parameters
    ----------
    spec_or_deformer : dict, str, os.PathLike, Deformer or list of constraints
        The constraints (see :func:`constraint_dicts`).
    influence : bool
        Draw the region of influence (points within distance R of the constraint, in the
        constraint's metric: sphere, octahedron, cube, ellipsoid; tube around curves; slab with
        rounded boundary around polygons; grown sphere, rounded box, grown capsule around
        volumes) as a wireframe :class:`open3d.geometry.LineSet`.
    offsets : bool
        Draw each offset as an arrow mesh starting at the constraint (at its center, midpoint or
        centroid) with the offset's length.
    colors : dict, optional
        Overrides of :data:`COLORS` (keys "constraint", "influence", "offset", "control").
    solid : bool
        If False, polygons are drawn as outlines and spheres, boxes and capsules as wireframes
        (so that a surface behind them stays visible).

    Returns
    -------
    list of open3d.geometry.TriangleMesh / open3d.geometry.LineSet
        Legacy geometries in world units, colored (constraint red, influence blue, offset green).
        A Bezier curve is sampled (96 points) for display only. Kinds other than the nine
        analytic ones (the grid-backed kinds of :mod:`metadeform.vdb`) are not drawn.
    """
    o3d = _o3d()
    col = dict(COLORS, **(colors or {}))
    out = []
    cons = constraint_dicts(spec_or_deformer)
    span = constraints_span(cons)
    for c in cons:
        kind = c["kind"]
        if kind not in ANALYTIC_KINDS:  # grid-backed kinds (metadeform.vdb) and future kinds: not drawn
            continue
        scale = max(span, influence_radius(c))
        wire = influence_wire(c) if influence else None
        if kind == "point":
            radii = c.get("radii")
            rr = 0.05 * (float(np.mean(radii)) if radii is not None else influence_radius(c))
            out.append(_sphere_mesh(o3d, np.asarray(c["center"], float), rr, col["constraint"]))
        elif kind in ("segment", "polyline", "bezier"):
            path = curve_path(c)
            if kind == "bezier":
                ctrl = np.asarray(c["control_points"], float)
                out.append(_lineset(o3d, ctrl, _polyline_lines(len(ctrl)), col["control"]))
            out.append(_lineset(o3d, path, _polyline_lines(len(path)), col["constraint"]))
            # a thin tube makes the curve visible where wide lines are not supported
            for a, b in zip(path[:-1], path[1:]):
                out.append(_capsule_mesh(o3d, a, b, 0.012 * scale, col["constraint"], n=12, n_cap=2))
        elif kind in ("polygon", "triangle"):
            verts = np.asarray(c["vertices"], float)
            center, _, u, v = _polygon_frame(verts)
            xy = np.stack([(verts - center) @ u, (verts - center) @ v], axis=1)
            if solid:
                out.append(_mesh(o3d, verts, _ear_clip(xy), col["constraint"], two_sided=True))
            out.append(_lineset(o3d, verts, _polyline_lines(len(verts), closed=True), col["constraint"]))
        elif kind == "sphere":
            center = np.asarray(c["center"], float)
            rs = float(c["sphere_radius"])
            if solid:
                out.append(_sphere_mesh(o3d, center, rs, col["constraint"]))
            else:
                out.append(_lineset(o3d, *_sphere_wire(center, rs, n_lat=3, n_lon=4), col["constraint"]))
        elif kind == "box":
            center = np.asarray(c["center"], float)
            h = np.asarray(c["half_extents"], float)
            rot = np.asarray(c.get("rotation", np.eye(3)), float)
            m = o3d.geometry.TriangleMesh.create_box(*(2 * h))
            v = (np.asarray(m.vertices) - h) @ rot.T + center
            m.vertices = o3d.utility.Vector3dVector(v)
            m.compute_vertex_normals()
            m.paint_uniform_color(np.asarray(col["constraint"], float))
            if solid:
                out.append(m)
            else:
                out.append(o3d.geometry.LineSet.create_from_triangle_mesh(m).paint_uniform_color(col["constraint"]))
        elif kind == "capsule":
            start, end = np.asarray(c["start"], float), np.asarray(c["end"], float)
            rc = float(c["capsule_radius"])
            if solid:
                out.append(_capsule_mesh(o3d, start, end, rc, col["constraint"]))
            else:
                out.append(_lineset(o3d, *_tube_wire(np.stack([start, end]), rc), col["constraint"]))
        if wire is not None:
            out.append(_lineset(o3d, *wire, col["influence"]))
        if offsets:
            arrow = _arrow(o3d, offset_anchor(c), c["offset"], scale, col["offset"])
            if arrow is not None:
                out.append(arrow)
    return out
