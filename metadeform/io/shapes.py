"""Reading the shapes of constraints: triangle meshes and point sets (for the mesh and points kinds).

Triangle meshes in PLY and OBJ files are read by metadeform's own readers (the file's vertices
and faces as they are, checked against the file's bytes, with no Open3D import, which costs half
a second; a broken file is one line, not a library's complaint on stderr), other meshes with Open3D (or
pymeshlab for formats Open3D does not read); point sets from ``.npy``, text columns, or anything
Open3D reads as a point cloud. Coordinates are world units. Only regular files are read (a
directory, a FIFO or a device is refused by its ``stat``, :mod:`metadeform.io._regular`).
"""

from __future__ import annotations

import os

import numpy as np

from .._arrays import as_points64
from ..errors import FormatError, InputError, require
from ._regular import check_regular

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

    Raises
    ------
    FormatError
        A missing file, one that is not a regular file (a directory, a FIFO, a device), or one no
        reader reads.
    InputError
        A mesh without triangles.
    """
    p = os.fspath(path)
    check_regular(p)  # a directory, a FIFO, a device: said so (a FIFO would block the readers)
    V: np.ndarray | None = None
    F: np.ndarray | None = None
    from . import read

    if os.path.splitext(p)[1].lower() in (".ply", ".obj"):
        from ._ply_header import UnsupportedPly

        try:
            g = read(p)
        except (UnsupportedPly, InputError):
            g = None  # a layout metadeform does not read: left to Open3D and pymeshlab
        # any other FormatError is a broken file: said in one line, not by Open3D's PLY library
        # on stderr before pymeshlab reads what it can of it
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

    Raises
    ------
    FormatError
        A missing file, one that is not a regular file (a directory, a FIFO, a device), or one
        that holds no points.
    """
    p = os.fspath(path)
    check_regular(p)  # a directory, a FIFO, a device: said so (a FIFO would block the readers)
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
