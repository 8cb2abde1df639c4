"""The Grid wrapper of metadeform.vdb: trilinear sampling, its gradient, sorted sampling."""

import numpy as np
import pytest
from meshes import icosphere

import metadeform as md
from metadeform import vdb


@pytest.mark.seed(2)
def test_gradient_is_the_interpolants(rng):
    V, F = icosphere(3)
    g = vdb.bake_mesh(V, F, radius=0.3, mode="volume", voxel_size=0.02)
    d = rng.normal(size=(2000, 3))
    P = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.02, 1.25, (2000, 1))
    _, gr = g.sample(P, grad=True)
    h = 1e-6
    fd = np.stack([(g.sample(P + h * e) - g.sample(P - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    assert np.allclose(gr, fd, atol=1e-5)
    # outside a sphere the distance gradient is the radial direction, |grad| ~ 1
    radial = P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.median(np.einsum("ij,ij->i", gr, radial)) > 0.98
    inside = g.sample(0.5 * radial, grad=True)
    assert np.all(inside[0] == 0) and np.all(inside[1] == 0)


@pytest.mark.seed(4)
def test_sorted_sampling_same_result(rng):
    V, F = icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.03)
    P = rng.uniform(-1.5, 1.5, (50_000, 3))
    assert np.array_equal(g.sample(P), g.sample(P, sorted=True))


@pytest.mark.seed(5)
def test_sampling_equals_openvdbs_box_sampler(rng):
    """Every stencil case (inside one leaf; across two, four or eight leaves; over the band's edge,
    tiles and the background) against OpenVDB's own BoxSampler on the same grid."""
    from metadeform._core import _ext

    v = 0.02
    V, F = icosphere(3)
    g = vdb.bake_mesh(V, F, radius=0.3, voxel_size=v)
    P = rng.uniform(-1.6, 1.6, (100_000, 3))
    # index coordinates just below a multiple of 8 on every axis: the 2x2x2 stencil spans 8 leaves
    corners = (np.round(P / (8 * v)) * 8 - 0.5 + rng.uniform(-0.45, 0.45, P.shape)) * v
    edges = corners.copy()
    edges[::2, 0] = P[::2, 0]  # and on two axes only (four leaves), or one (two leaves)
    edges[::3, 1] = P[::3, 1]
    for Q in (P, corners, edges):
        raw = np.empty(len(Q))
        _ext.baseline.vdb_sample(g.handle, Q, raw)
        np.testing.assert_allclose(g.sample(Q), np.abs(raw), rtol=0, atol=1e-6)
        assert (np.abs(raw) < 0.3).mean() > 0.05  # points in the band, not only the background


@pytest.mark.seed(6)
@pytest.mark.parametrize("n", [2 * 65536 - 1, 2 * 65536 + 1, 300_001, 1_100_003])
@pytest.mark.slow
def test_bucketed_chunks_give_the_points_own_results(rng, n):
    """Sizes around and beyond the bucketed path's threshold (several chunks of up to 2^18 points,
    sorted by leaf within each): the same values as OpenVDB's BoxSampler in the given order, and
    the deformer's pass over a grid constraint the same bits as calls on slices too small to be
    bucketed."""
    from metadeform._core import _ext

    V, F = icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.03)
    P = rng.uniform(-1.3, 1.3, (n, 3))
    raw = np.empty(n)
    _ext.baseline.vdb_sample(g.handle, P, raw)
    np.testing.assert_allclose(g.sample(P), np.abs(raw), rtol=0, atol=1e-6)
    assert np.array_equal(g.sample(P), g.sample(P, sorted=True))
    d = md.Deformer([md.Mesh(vertices=V, faces=F, radius=0.2, voxel_size=0.03, offset=[0.01, 0, 0.02])])
    whole = d(P)
    parts = np.concatenate([d(P[i : i + 60_000]) for i in range(0, n, 60_000)])
    assert np.array_equal(whole, parts) and (whole != P).any(axis=1).mean() > 0.05
