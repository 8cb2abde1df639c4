"""Exact distances to a triangle mesh through Open3D's ``RaycastingScene`` (``"exact": true``).

Nothing is baked: the distance of every point is asked of Open3D (``compute_distance``, or
``compute_signed_distance`` clamped at 0 in volume mode; float32 geometry), and the constraint is
evaluated outside the C++ core, vectorized over the points. The Jacobian term dD grad f^T uses
grad r = (P - Q) / |P - Q|, Q the closest point of the mesh (paper eq. 3 differentiated).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError, require

__all__ = ["ExactMeshDistance"]


class ExactMeshDistance:
    """The exact distance field of one triangle mesh, for one constraint.

    Parameters
    ----------
    vertices : (V, 3) float64 ndarray
        World units.
    faces : (F, 3) int64 ndarray
        Triangles (vertex indices).
    mode : {"surface", "volume"}
        ``"surface"``: r = distance to the triangles; ``"volume"``: r = 0 inside the closed mesh.
    radius : float
        Influence radius R, world units: points outside the mesh's box grown by R do not move.

    Raises
    ------
    InputError
        An empty mesh, non-finite coordinates or a vertex index out of range.
    MissingDependencyError
        If Open3D is not installed.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, mode: str, radius: float):
        if len(vertices) == 0 or len(faces) == 0:
            raise InputError(f"mesh: empty mesh ({len(vertices)} vertices, {len(faces)} faces)")
        if not np.isfinite(vertices).all():
            raise InputError("vertices: non-finite coordinates")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise InputError(f"faces: vertex index out of range [0, {len(vertices)})")
        self._o3d = require("open3d", "metadeform.Mesh(exact=True)", "pip install 'metadeform[open3d]'")
        self._scene = self._o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            self._o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
            self._o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
        )
        self.mode = mode
        #: (2, 3) float64 ndarray: influence bounds [lo, hi], world units.
        self.bounds = np.stack([vertices.min(axis=0) - radius, vertices.max(axis=0) + radius])

    def evaluate(self, points: np.ndarray, grad: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Indices of the points inside the influence bounds, r there and (with grad) dr/dp.

        Returns
        -------
        idx : (M,) int64 ndarray
            Indices into ``points`` (NaN and infinite points are never inside).
        r : (M,) float64 ndarray
            Distances, world units.
        g : (M, 3) float64 ndarray or None
            Gradient of r (0 where r = 0).
        """
        lo, hi = self.bounds
        P = np.asarray(points)
        idx = np.flatnonzero(np.all((lo <= P) & (hi >= P), axis=1))
        Q = self._o3d.core.Tensor(np.ascontiguousarray(P[idx], dtype=np.float32))
        if self.mode == "volume":
            r = np.maximum(self._scene.compute_signed_distance(Q).numpy().astype(np.float64), 0.0)
        else:
            r = self._scene.compute_distance(Q).numpy().astype(np.float64)
        if not grad:
            return idx, r, None
        q = self._scene.compute_closest_points(Q)["points"].numpy().astype(np.float64)
        v = P[idx].astype(np.float64) - q
        n = np.linalg.norm(v, axis=1)
        ok = n > 0
        if self.mode == "volume":
            ok &= r > 0
        g = np.zeros_like(v)
        g[ok] = v[ok] / n[ok, None]
        return idx, r, g

    def displacement(self, points: Any, constraint: Any) -> np.ndarray:
        """``offset * f(r)`` of each point for ``constraint`` (its radius, plateau, potential and
        offset), ``(N, 3) float64``, world units."""
        P = np.asarray(points)
        out = np.zeros((len(P), 3), dtype=np.float64)
        if len(P):
            idx, r, _ = self.evaluate(P, grad=False)
            f, _ = constraint.potential.profile(r, constraint.radius, constraint.plateau)
            out[idx] = f[:, None] * constraint.offset[None, :]
        return out

    def jacobian(self, points: Any, constraint: Any) -> np.ndarray:
        """The constraint's Jacobian term ``offset grad f^T``, ``(N, 3, 3) float64``."""
        P = np.asarray(points)
        out = np.zeros((len(P), 3, 3), dtype=np.float64)
        if len(P):
            idx, r, g = self.evaluate(P, grad=True)
            _, dfdr = constraint.potential.profile(r, constraint.radius, constraint.plateau, derivative=True)
            out[idx] = constraint.offset[None, :, None] * (dfdr[:, None] * g)[:, None, :]
        return out
