"""Headless rendering of Open3D geometries to images.

Meshes are shaded here, on the CPU, with a two-light Lambert model baked into vertex colors
(:func:`shade_mesh`). The pictures are then drawn by one of two backends:

* ``"numpy"`` (the default): a z-buffer rasterizer over whole arrays (triangles in buckets of
  similar screen size, lines sampled a pixel apart, 2x2 supersampling). No graphics stack is
  needed, the picture is the same on every machine, and a 400 x 300 frame of the cow takes a
  fraction of a second on two CPU cores.
* ``"open3d"``: Open3D's ``OffscreenRenderer`` (Filament) with the unlit shader, post-processing
  and anti-aliasing off. Without a GPU, Open3D runs on Mesa's software Vulkan (llvmpipe /
  lavapipe) or EGL, at several seconds per frame on two loaded cores.

Open3D is imported inside the functions (``import metadeform.render`` does not load it); the
geometries are Open3D's (legacy or tensor).

>>> from metadeform import render                                     # doctest: +SKIP
>>> cam = render.camera_for([mesh], direction=(1.8, 0.6, 1.0))        # doctest: +SKIP
>>> image = render.render_geometries([mesh], camera=cam)              # doctest: +SKIP
>>> render.write_png(image, "out/cow.png")                            # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import FormatError, InputError, MissingDependencyError, require
from .io._atomic import atomic_path

__all__ = [
    "Camera",
    "camera_for",
    "render_geometries",
    "side_by_side",
    "write_png",
    "render_before_after",
    "shade_mesh",
]

#: Default mesh color (RGB in [0, 1]) for meshes without vertex colors.
MESH_COLOR = (0.80, 0.66, 0.52)
#: Image background (RGBA in [0, 1]).
BACKGROUND = (1.0, 1.0, 1.0, 1.0)


def _o3d():
    return require("open3d", "metadeform.render", "pip install 'metadeform[render]'")


@dataclass(frozen=True)
class Camera:
    """A perspective camera looking from ``eye`` at ``center``.

    Parameters
    ----------
    center : (3,) float64 ndarray
        Point looked at, world units.
    eye : (3,) float64 ndarray
        Camera position, world units.
    up : (3,) float64 ndarray
        Up direction (need not be orthogonal to the view direction).
    fov : float
        Vertical field of view in degrees.
    """

    center: np.ndarray
    eye: np.ndarray
    up: np.ndarray
    fov: float = 30.0

    @property
    def view_dir(self) -> np.ndarray:
        """Unit vector from the eye towards the center."""
        d = np.asarray(self.center, float) - np.asarray(self.eye, float)
        return d / np.linalg.norm(d)


def _bounds(geometries: Iterable[Any]) -> np.ndarray:
    """(2, 3) [lo, hi] of the vertices/points of Open3D geometries (legacy or tensor)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for g in geometries:
        pts = _points_of(g)
        if pts is not None and len(pts):
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts):
                lo = np.minimum(lo, pts.min(axis=0))
                hi = np.maximum(hi, pts.max(axis=0))
    if not np.isfinite(lo).all():
        raise InputError("geometries: nothing to frame (no finite points)")
    return np.stack([lo, hi])


def _points_of(g: Any) -> np.ndarray | None:
    for attr in ("vertices", "points"):
        if hasattr(g, attr):
            try:
                return np.asarray(getattr(g, attr), dtype=np.float64)
            except (TypeError, ValueError):
                pass
    if hasattr(g, "vertex") and "positions" in g.vertex:
        return g.vertex.positions.cpu().numpy().astype(np.float64)
    if hasattr(g, "point") and "positions" in g.point:
        return g.point.positions.cpu().numpy().astype(np.float64)
    return None


def camera_for(
    geometries: Sequence[Any] | np.ndarray,
    direction: Sequence[float] = (1.8, 0.6, 1.0),
    up: Sequence[float] = (0.0, 1.0, 0.0),
    fov: float = 30.0,
    margin: float = 0.85,
) -> Camera:
    """A camera that frames geometries (or a (2, 3) [lo, hi] box) from a direction.

    Parameters
    ----------
    geometries : list of Open3D geometries, or (2, 3) array_like
        What must be in view, or its bounding box [lo, hi] in world units.
    direction : (3,) array_like
        From the center towards the eye (any length).
    up : (3,) array_like
        Up direction of the image.
    fov : float
        Vertical field of view in degrees.
    margin : float
        Distance factor: 1 fits the bounding sphere of the box into the vertical field of view;
        less zooms in (the box's corners are rarely all in view, so 0.85 is usually safe).

    Returns
    -------
    Camera
    """
    if isinstance(geometries, np.ndarray) or (
        isinstance(geometries, (list, tuple))
        and len(geometries) == 2
        and all(np.ndim(x) == 1 and np.size(x) == 3 for x in geometries)
    ):
        box = np.asarray(geometries, dtype=np.float64).reshape(2, 3)
    else:
        box = _bounds(geometries)
    center = box.mean(axis=0)
    radius = 0.5 * float(np.linalg.norm(box[1] - box[0])) or 1.0
    d = np.asarray(direction, dtype=np.float64)
    if not np.isfinite(d).all() or np.linalg.norm(d) == 0:
        raise InputError(f"direction: expected a nonzero 3-vector, got {d.tolist()}")
    d = d / np.linalg.norm(d)
    dist = margin * radius / np.sin(np.radians(fov) / 2.0)
    return Camera(center=center, eye=center + dist * d, up=np.asarray(up, dtype=np.float64), fov=float(fov))


def shade_mesh(mesh: Any, camera: Camera, color: Sequence[float] | None = None) -> Any:
    """A copy of a legacy TriangleMesh with two-light Lambert shading baked into vertex colors.

    Parameters
    ----------
    mesh : open3d.geometry.TriangleMesh
        Mesh to shade; its vertex colors (or ``color``, or :data:`MESH_COLOR`) are the albedo.
        Not modified.
    camera : Camera
        The lights are placed relative to the camera: a key light above-left of the eye and a
        head light.
    color : (3,) array_like, optional
        Albedo for a mesh without vertex colors.

    Returns
    -------
    open3d.geometry.TriangleMesh
    """
    o3d = _o3d()
    m = o3d.geometry.TriangleMesh(mesh)
    if not m.has_vertex_normals() or len(m.vertex_normals) != len(m.vertices):
        m.compute_vertex_normals()
    n = np.asarray(m.vertex_normals, dtype=np.float64)
    if m.has_vertex_colors():
        albedo = np.asarray(m.vertex_colors, dtype=np.float64)
    else:
        albedo = np.broadcast_to(np.asarray(color if color is not None else MESH_COLOR, float), n.shape)
    view = -camera.view_dir
    up = np.asarray(camera.up, dtype=np.float64)
    up = up - view * (up @ view)
    up = up / (np.linalg.norm(up) or 1.0)
    right = np.cross(up, view)
    key = view + 0.9 * up - 0.6 * right
    key /= np.linalg.norm(key)
    # two-sided: the visible side of a surface faces the camera
    facing = np.sign(n @ view)
    facing[facing == 0] = 1.0
    nn = n * facing[:, None]
    lam = 0.22 + 0.55 * np.clip(nn @ key, 0.0, None) + 0.30 * np.clip(nn @ view, 0.0, None)
    m.vertex_colors = o3d.utility.Vector3dVector(np.clip(albedo * lam[:, None], 0.0, 1.0))
    return m


def _material(o3d, kind: str, point_size: float = 4.0, line_width: float = 2.0):
    mat = o3d.visualization.rendering.MaterialRecord()
    if kind == "line":
        mat.shader = "unlitLine"
        mat.line_width = float(line_width)
    else:
        mat.shader = "defaultUnlit"
        mat.point_size = float(point_size)
    mat.base_color = [1.0, 1.0, 1.0, 1.0]
    return mat


_RENDERER: dict[str, Any] = {}


def _renderer(o3d, width: int, height: int):
    """One OffscreenRenderer per process, recreated when the size changes.

    Open3D's Filament engine is process-wide; reusing one renderer avoids re-initializing it
    (and crashes seen when many renderers are created and destroyed).
    """
    key = (width, height)
    r = _RENDERER.get("r")
    if r is not None and _RENDERER.get("size") == key:
        r.scene.clear_geometry()
        return r
    if r is not None:
        _RENDERER.clear()
        del r
    try:
        r = o3d.visualization.rendering.OffscreenRenderer(width, height)
    except Exception as exc:  # pragma: no cover - depends on the machine's graphics stack
        raise MissingDependencyError(
            f"metadeform.render: Open3D's OffscreenRenderer could not start ({type(exc).__name__}: {exc}); "
            "headless rendering needs a GPU driver or Mesa (Debian: libegl1 libgl1-mesa-dri "
            "mesa-vulkan-drivers)"
        ) from None
    view = r.scene.view
    view.set_post_processing(False)
    view.set_antialiasing(False)
    view.set_shadowing(False)
    view.set_ambient_occlusion(False)
    _RENDERER["r"] = r
    _RENDERER["size"] = key
    return r


def _legacy(o3d, g: Any) -> Any:
    """Legacy copy of a tensor geometry (rendering only)."""
    if isinstance(g, (o3d.t.geometry.TriangleMesh, o3d.t.geometry.PointCloud, o3d.t.geometry.LineSet)):
        return g.to_legacy()
    return g


# -- the numpy rasterizer --------------------------------------------------------------------------
def _project(camera: Camera, points: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (x right, y down; pixel centres at .5) and depth along the view of points."""
    f = camera.view_dir
    up = np.asarray(camera.up, dtype=np.float64)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-12:  # up along the view: any perpendicular
        r = np.cross(f, [1.0, 0.0, 0.0] if abs(f[0]) < 0.9 else [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = np.asarray(points, dtype=np.float64) - np.asarray(camera.eye, dtype=np.float64)
    z = rel @ f
    scale = 0.5 * height / np.tan(np.radians(camera.fov) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = 0.5 * width + scale * (rel @ r) / z
        y = 0.5 * height - scale * (rel @ u) / z
    return np.stack([x, y], axis=1), z


def _triangle_fragments(
    xy: np.ndarray, z: np.ndarray, colors: np.ndarray, tris: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pixel index, depth, color) of every pixel centre covered by a triangle, triangles in
    buckets of similar screen size (candidates of a bucket: its triangles x a square of pixels)."""
    near = 1e-6
    tris = tris[(z[tris] > near).all(axis=1)]
    p = xy[tris]  # (T, 3, 2)
    lo = np.floor(p.min(axis=1) - 0.5).astype(np.int64)
    hi = np.ceil(p.max(axis=1) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    keep = (hi >= lo).all(axis=1)
    tris, p, lo, hi = tris[keep], p[keep], lo[keep], hi[keep]
    size = (hi - lo).max(axis=1) + 1
    bucket = np.ceil(np.log2(np.maximum(size, 1))).astype(np.int64)
    out_idx, out_z, out_c = [], [], []
    for b in np.unique(bucket):
        sel = np.flatnonzero(bucket == b)
        s = 1 << int(b)
        oy, ox = np.divmod(np.arange(s * s), s)
        step = max(1, 4_000_000 // (s * s))
        for k in range(0, len(sel), step):
            part = sel[k : k + step]
            t, pp = tris[part], p[part]
            px = lo[part, 0:1] + ox[None, :]
            py = lo[part, 1:2] + oy[None, :]
            cx, cy = px + 0.5, py + 0.5
            a, bb, c = pp[:, 0], pp[:, 1], pp[:, 2]
            area = (bb[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (bb[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
            ok = np.abs(area) > 1e-12
            area = np.where(ok, area, 1.0)[:, None]
            w0 = ((bb[:, 0:1] - cx) * (c[:, 1:2] - cy) - (bb[:, 1:2] - cy) * (c[:, 0:1] - cx)) / area
            w1 = ((c[:, 0:1] - cx) * (a[:, 1:2] - cy) - (c[:, 1:2] - cy) * (a[:, 0:1] - cx)) / area
            w2 = 1.0 - w0 - w1
            inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & ok[:, None]
            inside &= (px <= hi[part, 0:1]) & (py <= hi[part, 1:2])
            ti, ci = np.nonzero(inside)
            if not len(ti):
                continue
            b0, b1, b2 = w0[ti, ci], w1[ti, ci], w2[ti, ci]
            tt = t[ti]
            inv = b0 / z[tt[:, 0]] + b1 / z[tt[:, 1]] + b2 / z[tt[:, 2]]
            out_idx.append(py[ti, ci] * width + px[ti, ci])
            out_z.append(1.0 / inv)
            out_c.append(
                b0[:, None] * colors[tt[:, 0]] + b1[:, None] * colors[tt[:, 1]] + b2[:, None] * colors[tt[:, 2]]
            )
    if not out_idx:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3))
    return np.concatenate(out_idx), np.concatenate(out_z), np.concatenate(out_c)


def _line_fragments(
    xy: np.ndarray, z: np.ndarray, colors: np.ndarray, lines: np.ndarray, width: int, height: int, thick: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fragments of line segments: samples one pixel apart, ``thick`` pixels wide."""
    lines = lines[(z[lines] > 1e-6).all(axis=1)]
    a, b = xy[lines[:, 0]], xy[lines[:, 1]]
    finite = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    lines, a, b = lines[finite], a[finite], b[finite]
    n = np.clip(np.ceil(np.linalg.norm(b - a, axis=1)).astype(np.int64) + 1, 2, 4 * (width + height))
    seg = np.repeat(np.arange(len(lines)), n)
    start = np.cumsum(n) - n
    t = (np.arange(int(n.sum())) - np.repeat(start, n)) / np.repeat(n - 1, n)
    pts = a[seg] + t[:, None] * (b[seg] - a[seg])
    i0, i1 = lines[seg, 0], lines[seg, 1]
    depth = 1.0 / ((1 - t) / z[i0] + t / z[i1])
    col = (1 - t)[:, None] * colors[i0] + t[:, None] * colors[i1]
    idx, dep, cols = [], [], []
    for dx in range(thick):
        for dy in range(thick):
            px = np.floor(pts[:, 0] - 0.5 * (thick - 1) + dx).astype(np.int64)
            py = np.floor(pts[:, 1] - 0.5 * (thick - 1) + dy).astype(np.int64)
            ok = (px >= 0) & (px < width) & (py >= 0) & (py < height)
            idx.append(py[ok] * width + px[ok])
            dep.append(depth[ok])
            cols.append(col[ok])
    return np.concatenate(idx), np.concatenate(dep), np.concatenate(cols)


def _rasterize(
    geoms: Sequence[Any],
    camera: Camera,
    width: int,
    height: int,
    background: Sequence[float],
    mesh_color: Sequence[float] | None,
    point_size: float,
    line_width: float,
    o3d: Any,
) -> np.ndarray:
    """Render legacy Open3D geometries with the numpy z-buffer; (height, width, 3) float64 in [0, 1]."""
    frags = []
    scale = min(width, height)
    for i, g in enumerate(geoms):
        if isinstance(g, o3d.geometry.TriangleMesh):
            m = shade_mesh(g, camera, mesh_color)
            v = np.asarray(m.vertices, dtype=np.float64)
            xy, z = _project(camera, v, width, height)
            cols = np.asarray(m.vertex_colors, dtype=np.float64)
            frags.append(_triangle_fragments(xy, z, cols, np.asarray(m.triangles, dtype=np.int64), width, height))
        elif isinstance(g, o3d.geometry.LineSet):
            v = np.asarray(g.points, dtype=np.float64)
            lines = np.asarray(g.lines, dtype=np.int64)
            if not len(lines):
                continue
            xy, z = _project(camera, v, width, height)
            if g.has_colors():  # colors per line: on both ends of a line's own copy
                lc = np.asarray(g.colors, dtype=np.float64)
                cols = np.repeat(lc, 2, axis=0)
                xy, z = xy[lines.ravel()], z[lines.ravel()]
                lines = np.arange(2 * len(lines)).reshape(-1, 2)
            else:
                cols = np.zeros((len(v), 3))
            idx, dep, c = _line_fragments(xy, z, cols, lines, width, height, max(1, round(line_width)))
            frags.append((idx, dep * (1.0 - 2e-3), c))  # lines drawn over the surfaces they lie on
        elif isinstance(g, o3d.geometry.PointCloud):
            v = np.asarray(g.points, dtype=np.float64)
            xy, z = _project(camera, v, width, height)
            cols = np.asarray(g.colors, dtype=np.float64) if g.has_colors() else np.broadcast_to(MESH_COLOR, v.shape)
            ok = (z > 1e-6) & np.isfinite(xy).all(axis=1)
            k = max(1, round(point_size * scale / 600.0))
            pidx: list[np.ndarray] = []
            pdep: list[np.ndarray] = []
            pcol: list[np.ndarray] = []
            for dx in range(k):
                for dy in range(k):
                    px = np.floor(xy[ok, 0] - 0.5 * (k - 1) + dx).astype(np.int64)
                    py = np.floor(xy[ok, 1] - 0.5 * (k - 1) + dy).astype(np.int64)
                    inside = (px >= 0) & (px < width) & (py >= 0) & (py < height)
                    pidx.append(py[inside] * width + px[inside])
                    pdep.append(z[ok][inside])
                    pcol.append(np.asarray(cols)[ok][inside])
            frags.append((np.concatenate(pidx), np.concatenate(pdep), np.concatenate(pcol)))
        else:
            raise InputError(f"geometries[{i}]: cannot render a {type(g).__name__}")
    img = np.empty((height * width, 3), dtype=np.float64)
    img[:] = np.asarray(background, dtype=np.float64)[:3]
    if frags:
        idx = np.concatenate([f[0] for f in frags])
        dep = np.concatenate([f[1] for f in frags])
        col = np.concatenate([f[2] for f in frags])
        if len(idx):
            order = np.lexsort((dep, idx))  # by pixel, nearest first
            first = np.ones(len(order), dtype=bool)
            first[1:] = idx[order][1:] != idx[order][:-1]
            win = order[first]
            img[idx[win]] = col[win]
    return img.reshape(height, width, 3)


def render_geometries(
    geometries: Sequence[Any],
    camera: Camera | None = None,
    width: int = 800,
    height: int = 600,
    background: Sequence[float] = BACKGROUND,
    mesh_color: Sequence[float] | None = None,
    point_size: float = 4.0,
    line_width: float = 1.0,
    backend: str = "numpy",
    supersample: int = 2,
) -> np.ndarray:
    """Render Open3D geometries to an RGB image.

    Parameters
    ----------
    geometries : list of Open3D geometries
        ``TriangleMesh`` (shaded, see :func:`shade_mesh`), ``PointCloud`` and ``LineSet`` (drawn
        in their colors), legacy or tensor.
    camera : Camera, optional
        Default: :func:`camera_for` the geometries.
    width, height : int
        Image size in pixels.
    background : (4,) array_like
        RGBA background in [0, 1].
    mesh_color : (3,) array_like, optional
        Albedo of meshes without vertex colors (default :data:`MESH_COLOR`).
    point_size : float
        Point size in pixels.
    line_width : float
        Line width in pixels (with ``backend="open3d"``: where the graphics driver supports wide
        lines).
    backend : str
        ``"numpy"`` (default): the z-buffer rasterizer of this module, the same picture on every
        machine, in about a second on a CPU; ``"open3d"``: Open3D's ``OffscreenRenderer``
        (Filament, on a GPU or Mesa's software Vulkan / EGL).
    supersample : int
        ``backend="numpy"``: render at this many times the size and average (anti-aliasing).

    Returns
    -------
    (height, width, 3) uint8 ndarray

    Raises
    ------
    MissingDependencyError
        If Open3D is not installed or its offscreen renderer cannot start.
    """
    o3d = _o3d()
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise InputError(f"width, height: must be >= 1, got {width}x{height}")
    geoms = [_legacy(o3d, g) for g in geometries]
    if camera is None:
        camera = camera_for(geoms)
    if backend == "numpy":
        k = max(1, int(supersample))
        big = _rasterize(
            geoms, camera, k * width, k * height, background, mesh_color, k * point_size, k * line_width, o3d
        )
        small = big.reshape(height, k, width, k, 3).mean(axis=(1, 3))
        return np.clip(np.round(small * 255.0), 0, 255).astype(np.uint8)
    if backend != "open3d":
        raise InputError(f"backend: expected 'numpy' or 'open3d', got {backend!r}")
    r = _renderer(o3d, width, height)
    r.scene.set_background(np.asarray(background, dtype=np.float32))
    for i, g in enumerate(geoms):
        if isinstance(g, o3d.geometry.TriangleMesh):
            r.scene.add_geometry(f"g{i}", shade_mesh(g, camera, mesh_color), _material(o3d, "mesh"))
        elif isinstance(g, o3d.geometry.LineSet):
            r.scene.add_geometry(f"g{i}", g, _material(o3d, "line", line_width=line_width))
        elif isinstance(g, o3d.geometry.PointCloud):
            r.scene.add_geometry(f"g{i}", g, _material(o3d, "points", point_size=point_size))
        else:
            raise InputError(f"geometries[{i}]: cannot render a {type(g).__name__}")
    r.setup_camera(
        float(camera.fov),
        np.asarray(camera.center, np.float32),
        np.asarray(camera.eye, np.float32),
        np.asarray(camera.up, np.float32),
    )
    img = np.asarray(r.render_to_image())
    r.scene.clear_geometry()
    return np.ascontiguousarray(img[:, :, :3]).astype(np.uint8, copy=False)


def side_by_side(images: Sequence[np.ndarray], gap: int = 8, gap_color: int = 255) -> np.ndarray:
    """Concatenate images of the same height left to right, with a gap between them.

    Parameters
    ----------
    images : list of (H, W_i, 3) uint8 ndarray
    gap : int
        Gap in pixels between images.
    gap_color : int
        Gray level of the gap.

    Returns
    -------
    (H, sum W_i + gaps, 3) uint8 ndarray
    """
    if not images:
        raise InputError("images: expected at least one image")
    h = images[0].shape[0]
    parts = []
    for i, im in enumerate(images):
        im = np.asarray(im)
        if im.ndim != 3 or im.shape[0] != h or im.shape[2] != 3:
            raise InputError(f"images[{i}]: expected shape ({h}, W, 3), got {im.shape}")
        if i and gap:
            parts.append(np.full((h, gap, 3), gap_color, dtype=np.uint8))
        parts.append(im.astype(np.uint8, copy=False))
    return np.concatenate(parts, axis=1)


def write_png(image: np.ndarray, path: str | os.PathLike) -> str:
    """Write an RGB uint8 image as PNG (temporary file in the target directory, then renamed).

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
    path : str or os.PathLike
        Output file (``.png``).

    Returns
    -------
    str
        The path written.
    """
    o3d = _o3d()
    path = os.fspath(path)
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"image: expected shape (H, W, 3), got {image.shape}")
    with atomic_path(path, suffix=".png") as tmp:
        if not o3d.io.write_image(tmp, o3d.geometry.Image(image)):
            raise FormatError(f"{path}: Open3D could not write the PNG")
    return path


def render_before_after(
    before: Sequence[Any],
    after: Sequence[Any],
    path: str | os.PathLike | None = None,
    camera: Camera | None = None,
    width: int = 800,
    height: int = 600,
    **kwargs: Any,
) -> np.ndarray:
    """Render two scenes with the same camera and put them side by side (before | after).

    Parameters
    ----------
    before, after : list of Open3D geometries
    path : str or os.PathLike, optional
        If given, the composed image is written there as PNG.
    camera : Camera, optional
        Default: frames both scenes together.
    width, height : int
        Size of each panel in pixels.
    **kwargs
        Passed to :func:`render_geometries`.

    Returns
    -------
    (height, 2 * width + gap, 3) uint8 ndarray
    """
    if camera is None:
        camera = camera_for(list(before) + list(after))
    left = render_geometries(before, camera=camera, width=width, height=height, **kwargs)
    right = render_geometries(after, camera=camera, width=width, height=height, **kwargs)
    image = side_by_side([left, right])
    if path is not None:
        write_png(image, path)
    return image
