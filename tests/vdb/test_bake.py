"""Baking distance grids (metadeform.vdb): accuracy against Open3D's exact distances, the band, the
default voxel size, the cache, the memory estimate and bad input (docs/paper.md, section 11)."""

import numpy as np
import pytest
from meshes import icosphere, raycasting_scene

from metadeform import vdb
from metadeform.errors import InputError, ResourceError


@pytest.mark.parametrize("mode", ["surface", "volume"])
@pytest.mark.seed(1)
@pytest.mark.slow
def test_cow_matches_raycasting_scene(mode, cow_obj, rng):
    V, F = vdb.load_mesh(str(cow_obj))
    o3d, scene = raycasting_scene(V, F)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    vx, R = 0.005 * diag, 0.05 * diag
    g = vdb.bake_mesh(V, F, radius=R, mode=mode, voxel_size=vx)
    assert g.mode == mode and g.band == vdb.band_voxels(R, vx) and g.band >= R / vx + 1 - 1e-9
    lo, hi = g.bounds
    P = lo - R + rng.random((200_000, 3)) * (hi - lo + 2 * R)
    # plus points near the surface, where the errors are largest
    P = np.concatenate([P, V[rng.integers(0, len(V), 50_000)] + rng.normal(scale=2 * vx, size=(50_000, 3))])
    r = g.sample(P)
    Pt = o3d.core.Tensor(P.astype(np.float32))
    exact = scene.compute_distance(Pt).numpy().astype(np.float64)
    inband = exact <= g.band_distance - vx
    if mode == "surface":
        want = exact
    else:
        sd = scene.compute_signed_distance(Pt).numpy().astype(np.float64)
        want = np.maximum(sd, 0)
        # sign errors: inside (r == 0) vs outside, farther than 2 voxels from the surface
        far = inband & (np.abs(sd) > 2 * vx)
        assert np.count_nonzero((r[far] == 0) != (sd[far] < 0)) == 0
    err = np.abs(r - want)[inband] / vx
    assert inband.sum() > 100_000
    assert np.percentile(err, 99) <= 1.0
    assert err.max() <= 2.0
    # beyond R the constraint has no influence: the grid says r > R there (or the background)
    assert np.all(r[want > R + 2 * vx] > R)


@pytest.mark.seed(3)
def test_points_exact_nearest_distance(rng):
    pts = rng.random((400, 3))
    vx, R = 0.02, 0.15
    g = vdb.bake_points(pts, radius=R, voxel_size=vx)
    assert g.mode == "surface"
    Q = rng.uniform(-0.2, 1.2, (20_000, 3))
    exact = np.sqrt(((Q[:, None, :] - pts[None, :, :]) ** 2).sum(-1)).min(1)
    r = g.sample(Q)
    m = exact <= g.band_distance - vx
    err = np.abs(r - exact)[m] / vx
    assert np.percentile(err, 99) <= 1.0 and err.max() <= 2.0


def test_default_voxel_size_and_cache():
    V, F = icosphere(2)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    assert vdb.default_voxel_size(0.5, diag) == pytest.approx(diag / 200)
    assert vdb.default_voxel_size(0.004, diag) == pytest.approx(diag / 2000)
    assert vdb.default_voxel_size(10.0, diag) == pytest.approx(10.0 / 64)
    g1 = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.05)
    g2 = vdb.bake_mesh(V.copy(), F.copy(), radius=0.2, voxel_size=0.05)
    assert g1 is g2  # identical inputs: baked once
    g3 = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.04)
    assert g3 is not g1


def test_memory_estimate_and_refusal():
    V, F = icosphere(2)
    est = vdb.estimate_mesh_memory(V, F, radius=0.2, voxel_size=0.02)
    g = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.02, cache=False)
    assert 0.5 < est["voxels"] / g.active_voxel_count < 3
    assert est["grid_bytes"] >= 0.5 * g.mem_bytes
    with pytest.raises(ResourceError, match="exceeds the memory limit"):
        vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.001, memory_limit_bytes=64 << 20)
    with pytest.raises(ResourceError, match="voxel_size"):
        vdb.bake_points(V, radius=0.5, voxel_size=0.001, memory_limit_bytes=1 << 20)


def test_bad_mesh_input():
    V, F = icosphere(1)
    with pytest.raises(InputError, match=r"^mesh: empty mesh"):
        vdb.bake_mesh(V, F[:0], radius=0.2)
    with pytest.raises(InputError, match=r"^voxel_size: must be > 0, got 0"):
        vdb.bake_mesh(V, F, radius=0.2, voxel_size=0)
    with pytest.raises(InputError, match=r"^voxel_size: must be > 0, got -1"):
        vdb.bake_mesh(V, F, radius=0.2, voxel_size=-1.0)
    with pytest.raises(InputError, match=r"^radius: must be > 0"):
        vdb.bake_mesh(V, F, radius=0)
    with pytest.raises(InputError, match=r"faces: vertex indices must be in \[0, 42\)"):
        vdb.bake_mesh(V, F + 1, radius=0.2, voxel_size=0.05, cache=False)
    with pytest.raises(InputError, match="vertices: coordinates must be finite"):
        W = V.copy()
        W[3, 1] = np.nan
        vdb.bake_mesh(W, F, radius=0.2, voxel_size=0.05)
    with pytest.raises(InputError, match=r"faces: expected shape \(F, 3\)"):
        vdb.bake_mesh(V, F[:, :2], radius=0.2)
    with pytest.raises(InputError, match="mode: must be 'surface' or 'volume'"):
        vdb.bake_mesh(V, F, radius=0.2, mode="solid")
    # open mesh in volume mode: clear error; surface mode is fine
    with pytest.raises(InputError, match=r"volume mode needs a closed.*boundary \(open\) edges.*mode='surface'"):
        vdb.bake_mesh(V, F[1:], radius=0.2, mode="volume", voxel_size=0.05)
    # flipped face: inconsistent orientation
    G = F.copy()
    G[0] = G[0, ::-1]
    with pytest.raises(InputError, match="inconsistently oriented"):
        vdb.bake_mesh(V, G, radius=0.2, mode="volume", voxel_size=0.05)
    assert vdb.bake_mesh(V, F[1:], radius=0.2, mode="surface", voxel_size=0.05).active_voxel_count > 0
    with pytest.raises(InputError, match="points: empty point set"):
        vdb.bake_points(np.zeros((0, 3)), radius=0.1)
