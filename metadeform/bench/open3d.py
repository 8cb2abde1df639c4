"""Open3D section of ``metadeform bench``: deforming Open3D point clouds (tensor and legacy,
normals carried by J^-T in the same pass as the positions) against the bare array call on the same
points, every method timed round robin."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..constraints import Point
from ..deformer import Deformer
from ..errors import require
from ..open3d import deform
from ._timing import SHORT_S, interleaved

__all__ = ["rows"]


def rows(sizes: Sequence[int] | None = None, repeat: int = 5) -> list[dict]:
    """Open3D round trips for ``metadeform bench``: deforming tensor and legacy point clouds and a
    tensor mesh of ``n_points`` vertices (8 point constraints), against the bare array call.

    Returns
    -------
    list of dict
        One row per case: seconds (median), ratio to the bare ``Deformer`` call on the same array.
    """
    o3d = require("open3d", "metadeform bench (open3d section)", "pip install 'metadeform[open3d]'")
    out = []
    for n in tuple(sizes) if sizes else (10**6,):
        out += _rows(o3d, int(n), repeat)
    return out


def _rows(o3d: Any, n_points: int, repeat: int) -> list[dict]:
    rng = np.random.default_rng(3)
    pts = rng.random((n_points, 3)).astype(np.float32)
    nrm = rng.normal(size=(n_points, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    d = Deformer([Point(center=c, radius=0.2, offset=[0, 0, 0.02]) for c in rng.uniform(0.2, 0.8, (8, 3))])
    tpc = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    tpc.point.normals = o3d.core.Tensor(nrm)
    tpc_plain = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    lpc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    lpc.normals = o3d.utility.Vector3dVector(nrm.astype(np.float64))
    bare = "Deformer(points) on the (N, 3) float32 array"
    cases = {
        bare: lambda: d(pts),
        "Deformer.deform_with_normals on the float32 arrays": lambda: d.deform_with_normals(pts, nrm),
        "tensor PointCloud, float32, positions": lambda: deform(tpc_plain, d),
        "tensor PointCloud, float32, positions + normals": lambda: deform(tpc, d),
        "legacy PointCloud, positions + normals (float64 Vector3dVector copies)": lambda: deform(lpc, d),
    }
    t = interleaved(cases, repeat, short_s=SHORT_S)
    rows = [{"case": name, "N": n_points, "seconds": t[name], "x bare": t[name] / t[bare]} for name in cases]
    return rows
