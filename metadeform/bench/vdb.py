"""OpenVDB section of ``metadeform bench``: bake time and memory against the voxel size, and grid
sampling against Open3D's exact distances (``RaycastingScene``), with the grid's error in voxels."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np

from ..errors import require
from ..io.shapes import load_mesh
from ..vdb.bake import bake_mesh, estimate_mesh_memory, extent
from ._timing import SHORT_S, interleaved

__all__ = ["rows"]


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


def rows(sizes: Sequence[int] | None = None, repeat: int = 5) -> list[dict]:
    """Benchmarks of the OpenVDB part, as rows for ``metadeform bench``.

    * ``vdb_bake``: bake time and memory against voxel size (relative to the shape's diagonal)
      for the cow (pymeshlab's sample mesh) and a ~1M-triangle sphere (Open3D's UV sphere,
      resolution 500: 998,000 triangles), surface mode,
      R = 0.05 of the diagonal.
    * ``vdb_sample``: sampling the raw-scale cow's grid (voxel 0.005, R 0.1 world units) on 1e6
      and 1e7 points near its surface, in random order, against raw OpenVDB (BoxSampler), a
      global Morton sort and Open3D RaycastingScene's exact unsigned distance, round robin,
      with the grid's error (voxels).

    Parameters
    ----------
    sizes : sequence of int, optional
        Point counts of the sampling rows (default 1e6 and 1e7). Sizes below 1e6 also take the
        quick bake table (two voxel sizes, a sphere of resolution 200).
    repeat : int
        Timed runs per sampling case (median); bakes run once each (they take seconds).

    Returns
    -------
    list of dict
    """
    o3d = require("open3d", "metadeform bench (vdb section)", "pip install 'metadeform[open3d]'")
    sizes = tuple(sizes) if sizes else (10**6, 10**7)
    quick = max(sizes) < 10**6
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
        diag = extent(V)
        R = 0.05 * diag
        for rel in rels:
            v = rel * diag
            est = estimate_mesh_memory(V, F, radius=R, voxel_size=v)
            rss0 = _rss_mib()
            t = time.perf_counter()
            g = bake_mesh(V, F, radius=R, voxel_size=v, memory_limit_bytes=0, cache=False)
            dt = time.perf_counter() - t
            rows.append(
                {
                    "bench": "vdb_bake",
                    "mesh": name,
                    "triangles": int(len(F)),
                    "voxel_rel": rel,
                    "voxel_size": v,
                    "band_voxels": g.band,
                    "seconds": round(dt, 3),
                    "active_voxels": g.active_voxel_count,
                    "grid_mib": round(g.mem_bytes / 2**20, 2),
                    "est_voxels": int(est["voxels"]),
                    "est_grid_mib": round(est["grid_bytes"] / 2**20, 2),
                    "est_peak_mib": round(est["peak_bytes"] / 2**20, 2),
                    "max_rss_growth_mib": round(_rss_mib() - rss0, 1),
                }
            )
            del g
    if cow:
        rows += _sample_rows(o3d, meshes[0][1], meshes[0][2], sizes, repeat)
    return rows


def near_surface_points(V: np.ndarray, F: np.ndarray, n: int, reach: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` points within ``reach`` (world units) of the triangles: a point uniform on the surface
    (by area) moved along a random direction by a distance uniform in [0, reach), in random order."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    t = rng.choice(len(F), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    P = a[t] + u[:, None] * (b[t] - a[t]) + v[:, None] * (c[t] - a[t])
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return P + d * (rng.random(n) * reach)[:, None]


def _sample_rows(o3d, V: np.ndarray, F: np.ndarray, sizes: Sequence[int], repeat: int) -> list[dict]:
    """The raw-scale cow (voxel 0.005, R 0.1 world units), points near its surface in random
    order: metadeform's sampling (chunks in leaf order), a global Morton sort, raw OpenVDB
    (BoxSampler, one accessor per task, the given order) and Open3D's exact distance."""
    from .._core import _ext

    R, v = 0.1, 0.005
    g = bake_mesh(V, F, radius=R, voxel_size=v, memory_limit_bytes=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    rows = []
    for n in sizes:
        P = near_surface_points(V, F, int(n), R, np.random.default_rng(0))
        raw = np.empty(len(P))
        Pf = o3d.core.Tensor(P.astype(np.float32))
        t = interleaved(
            {
                "grid": lambda: g.sample(P),
                "grid_sorted": lambda: g.sample(P, sorted=True),
                "raw_openvdb": lambda: _ext.baseline.vdb_sample(g.handle, P, raw),
                "raycasting": lambda: scene.compute_distance(Pf),
            },
            repeat,
            short_s=SHORT_S,
        )
        r_grid = g.sample(P)
        r_exact = scene.compute_distance(Pf).numpy().astype(np.float64)
        err = np.abs(r_grid - r_exact)[r_exact <= R] / v
        rows.append(
            {
                "bench": "vdb_sample",
                "mesh": "cow (raw scale), near-surface points",
                "points": int(n),
                "voxel_size": v,
                "grid_mib": round(g.mem_bytes / 2**20, 1),
                "grid_s": round(t["grid"], 4),
                "raw_openvdb_s": round(t["raw_openvdb"], 4),
                "grid_sorted_s": round(t["grid_sorted"], 4),
                "raycasting_s": round(t["raycasting"], 4),
                "x raw_openvdb": round(t["raw_openvdb"] / t["grid"], 2),
                "x raycasting": round(t["raycasting"] / t["grid"], 1),
                "err_mean_voxels": round(float(err.mean()), 4),
                "err_p99_voxels": round(float(np.percentile(err, 99)), 4),
                "err_max_voxels": round(float(err.max()), 4),
            }
        )
    return rows
