"""The vdb benchmark's ingredients: near-surface points and the raw OpenVDB baseline agree with the
grid's own sampling."""

import numpy as np
import pytest
from meshes import icosphere

import metadeform as md
from metadeform._core import _ext
from metadeform.bench.vdb import near_surface_points


@pytest.mark.slow
def test_near_surface_points_and_raw_openvdb_baseline(rng):
    V, F = icosphere(3)
    pts = near_surface_points(V, F, 300_000, 0.1, rng)  # above a chunk (2^17): the leaf-order path
    radial = np.abs(np.linalg.norm(pts, axis=1) - 1.0)
    assert radial.max() < 0.1 + 0.02 and radial.mean() > 0.02  # spread within the reach
    g = md.vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.01, memory_limit_bytes=0, cache=False)
    raw = np.empty(len(pts))
    _ext.baseline.vdb_sample(g.handle, pts, raw)
    ours = g.sample(pts)
    np.testing.assert_allclose(np.abs(raw), ours, atol=1e-6)  # the same trilinear samples, |signed|
    np.testing.assert_array_equal(ours, g.sample(pts, sorted=True))
    np.testing.assert_array_equal(g.sample(pts[:100]), ours[:100])  # small input: no bucketing
    # the deformer's pass in leaf order gives what it gives point by point (small calls)
    d = md.Deformer([md.Mesh(vertices=V, faces=F, radius=0.2, voxel_size=0.01, offset=[0, 0, 0.05])])
    whole = d(pts)
    parts = np.concatenate([d(pts[s : s + 50_000]) for s in range(0, len(pts), 50_000)])
    np.testing.assert_array_equal(whole, parts)
    moved, normals = d.deform_with_normals(pts, pts)
    np.testing.assert_array_equal(moved, whole)
    np.testing.assert_allclose(normals, d.transform_normals(pts, pts), atol=1e-12)
