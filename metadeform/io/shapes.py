"""Reading the shapes of constraints: triangle meshes and point sets (for the mesh and points kinds).

Triangle meshes in PLY files are read by metadeform's own reader (the file's vertices and faces
as they are, with no Open3D import, which costs half a second), other meshes with Open3D (or
pymeshlab for formats Open3D does not read); point sets from ``.npy``, text columns, or anything
Open3D reads as a point cloud. Coordinates are world units.
"""

from __future__ import annotations

import os

import numpy as np

from .._arrays import as_points64
from ..errors import FormatError, InputError, require

__all__ = ["load_mesh", "load_points"]


def load_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh: metadeform's own reader for a PLY file of triangles, else Open3D (or
    pymeshlab for formats Open3D does not read).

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
    V: np.ndarray | None = None
    F: np.ndarray | None = None
    from . import read

    if os.path.splitext(p)[1].lower() == ".ply":
        try:
            g = read(p)
        except (FormatError, InputError):
            g = None  # left to Open3D and pymeshlab, which read more variants
        if g is not None and g.faces is not None and len(g.faces):
            return np.ascontiguousarray(g.points, dtype=np.float64), np.ascontiguousarray(g.faces, dtype=np.int64)
    try:
        o3d = require("open3d", "metadeform.io.load_mesh", "pip install 'metadeform[open3d]'")
        m = o3d.io.read_triangle_mesh(p)
        if len(m.triangles):
            V = np.asarray(m.vertices, dtype=np.float64)
            F = np.asarray(m.triangles, dtype=np.int64)
    except ImportError:
        pass
    if V is None:
        try:
            ml = require("pymeshlab", "metadeform.io.load_mesh", "pip install 'metadeform[meshlab]'")
            ms = ml.MeshSet()
            ms.load_new_mesh(p)
            cm = ms.current_mesh()
            V = np.asarray(cm.vertex_matrix(), dtype=np.float64)
            F = np.asarray(cm.face_matrix(), dtype=np.int64)
        except ImportError:
            raise
        except Exception as exc:  # pymeshlab raises its own exception types
            raise FormatError(f"{p}: cannot read mesh ({exc})") from None
    if V is None or F is None or len(F) == 0:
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
            return as_points64(np.load(p, allow_pickle=False), p)
        if ext in (".xyz", ".txt", ".csv"):
            a = np.loadtxt(p, delimiter="," if ext == ".csv" else None, ndmin=2)
            return as_points64(a[:, :3], p)
    except (ValueError, OSError) as exc:
        raise FormatError(f"{p}: cannot read points ({exc})") from None
    o3d = require("open3d", "metadeform.io.load_points", "pip install 'metadeform[open3d]'")
    pc = o3d.io.read_point_cloud(p)
    P = np.asarray(pc.points, dtype=np.float64)
    if len(P) == 0:
        raise FormatError(f"{p}: no points read")
    return P
