"""Mesh constraints with `"exact": true`: exact distances from Open3D's RaycastingScene instead of a
baked grid (docs/paper.md, section 11)."""

import json

import numpy as np
import pytest
from meshes import icosphere, raycasting_scene, write_obj

import metadeform as md
from metadeform import vdb
from metadeform.errors import FormatError, SpecError


def _wyvill(t):
    t = np.clip(t, 0, 1)
    return 1 - 22 / 9 * t**2 + 17 / 9 * t**4 - 4 / 9 * t**6


@pytest.mark.parametrize("mode", ["surface", "volume"])
@pytest.mark.seed(10)
def test_exact_mesh_matches_direct_raycasting(mode, rng):
    V, F = icosphere(2, radius=0.5)
    o3d, scene = raycasting_scene(V, F)
    R, RU, off = 0.3, 0.05, np.array([0.02, -0.03, 0.05])
    c = md.Mesh(vertices=V, faces=F, mode=mode, exact=True, radius=R, offset=off, plateau=RU)
    assert c.external and "_grid" not in c.__dict__
    d = md.Deformer([c])
    assert "_grid" not in c.__dict__  # nothing baked
    P = rng.uniform(-1.2, 1.2, (20_000, 3))
    Pt = o3d.core.Tensor(P.astype(np.float32))
    if mode == "surface":
        r = scene.compute_distance(Pt).numpy().astype(np.float64)
    else:
        r = np.maximum(scene.compute_signed_distance(Pt).numpy().astype(np.float64), 0)
    f = np.where(r <= RU, 1.0, _wyvill((r - RU) / (R - RU)))
    want = f[:, None] * off
    got = d.displacement(P)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d(P), P + want, rtol=0, atol=1e-9)
    assert np.count_nonzero(np.abs(got).sum(1) > 0) > 1000
    # non-finite points pass through
    Q = np.array([[np.nan, 0, 0], [np.inf, 0, 0]])
    assert np.all(d.displacement(Q) == 0)
    assert d.displacement(np.zeros((0, 3))).shape == (0, 3)


@pytest.mark.parametrize("mode", ["surface", "volume"])
@pytest.mark.seed(11)
@pytest.mark.slow
def test_exact_mesh_against_grid_on_the_cow(mode, cow_obj, rng):
    cow = str(cow_obj)
    V, _ = vdb.load_mesh(cow)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    vx, R = 0.005 * diag, 0.05 * diag
    off = np.array([0.3, -0.2, 0.4]) * R
    base = {
        "kind": "mesh",
        "path": cow,
        "mode": mode,
        "voxel_size": vx,
        "radius": R,
        "offset": off.tolist(),
        "plateau": 0.1 * R,
    }
    grid = md.Deformer.from_spec({"constraints": [base]})
    exact = md.Deformer.from_spec({"constraints": [dict(base, exact=True)]})
    assert exact.constraints[0].external and not grid.constraints[0].external
    assert exact.to_spec()["constraints"][0]["exact"] is True
    assert "exact" not in grid.to_spec()["constraints"][0]
    assert md.Deformer.from_spec(exact.to_spec()).constraints[0] == exact.constraints[0]
    lo, hi = V.min(0) - R, V.max(0) + R
    P = np.concatenate(
        [
            lo + rng.random((100_000, 3)) * (hi - lo),
            V[rng.integers(0, len(V), 50_000)] + rng.normal(scale=2 * vx, size=(50_000, 3)),
        ]
    )
    de, dg = exact.displacement(P), grid.displacement(P)
    bound = np.linalg.norm(off) * exact.constraints[0].max_slope() * 2 * vx
    diff = np.linalg.norm(de - dg, axis=1)
    assert diff.max() <= bound, (diff.max(), bound)
    assert np.count_nonzero(np.linalg.norm(de, axis=1) > 0) > 50_000


@pytest.mark.seed(12)
def test_exact_mesh_surface_points_move_by_the_offset(rng):
    V, F = icosphere(2, radius=0.5)
    off = np.array([0.0, 0.05, 0.1])
    w = rng.dirichlet([1, 1, 1], size=5000)
    on = np.einsum("nk,nkj->nj", w, V[F[rng.integers(0, len(F), 5000)]])  # on the triangles
    on = np.concatenate([on, V])
    for mode in ("surface", "volume"):
        d = md.Deformer([md.Mesh(vertices=V, faces=F, mode=mode, exact=True, radius=0.2, offset=off)])
        np.testing.assert_allclose(d.displacement(on), np.broadcast_to(off, on.shape), rtol=0, atol=1e-9)
    d = md.Deformer([md.Mesh(vertices=V, faces=F, mode="volume", exact=True, radius=0.2, offset=off)])
    np.testing.assert_allclose(d.displacement(0.3 * on), np.broadcast_to(off, on.shape), rtol=0, atol=0)


@pytest.mark.parametrize(
    "mode,potential",
    [("surface", "wyvill"), ("volume", "murakami"), ("surface", {"bezier": [1, 0.9, 0.2, 0]}), ("volume", "nishimura")],
)
@pytest.mark.seed(13)
def test_exact_mesh_jacobian_matches_finite_differences(mode, potential, rng):
    V, F = icosphere(3, radius=0.5)
    off = np.array([0.03, -0.02, 0.04])
    d = md.Deformer(
        [
            md.Mesh(
                vertices=V, faces=F, mode=mode, exact=True, radius=0.3, offset=off, potential=potential, plateau=0.04
            ),
            md.Point(center=[0.2, 0, 0], radius=0.4, offset=[0, 0.01, 0]),
        ]
    )
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    P = dirs * rng.uniform(0.3, 0.85, (3000, 1))  # inside, across the plateau, the profile, beyond R
    J = d.jacobian(P)
    h = 1e-4
    fd = np.stack([(d(P + h * e) - d(P - h * e)) / (2 * h) for e in np.eye(3)], axis=2)
    # float32 distances (about 3e-8 here) limit the finite differences to ~1e-3
    err = np.abs(J - fd).max(axis=(1, 2))
    assert np.percentile(err, 99) < 2e-3 and np.median(err) < 2e-4
    assert np.abs(J - np.eye(3)).max() > 0.05
    far = np.array([[2.0, 2.0, 2.0]])
    np.testing.assert_array_equal(d.jacobian(far), np.eye(3)[None])


@pytest.mark.seed(14)
def test_exact_mesh_float32(rng):
    V, F = icosphere(2, radius=0.5)
    c = md.Mesh(vertices=V, faces=F, exact=True, radius=0.3, offset=[0, 0, 0.1])
    d = md.Deformer([c])
    P = rng.uniform(-1, 1, (5000, 3))
    out32, disp32 = d(P.astype(np.float32)), d.displacement(P.astype(np.float32))
    assert out32.dtype == np.float32 and disp32.dtype == np.float32
    P32 = P.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(disp32, d.displacement(P32), atol=1e-6)
    np.testing.assert_allclose(out32, d(P32), atol=1e-6)
    assert d.jacobian(P.astype(np.float32)).dtype == np.float64


def test_exact_mesh_spec_errors(tmp_path):
    V, F = icosphere(1, radius=0.5)
    write_obj(tmp_path / "ball.obj", V, F)
    entry = {"kind": "mesh", "path": str(tmp_path / "ball.obj"), "radius": 0.3, "offset": [0, 0, 0.1]}
    for bad in ("yes", 1, 0, None, [True]):
        with pytest.raises(SpecError, match=r"constraints\[1\]\.exact: expected true or false"):
            md.Deformer.from_spec({"constraints": [dict(entry), dict(entry, exact=bad)]})
    with pytest.raises(SpecError, match=r"Mesh\.exact: expected true or false"):
        md.Mesh(vertices=V, faces=F, exact="true", radius=0.3, offset=[0, 0, 0.1])
    with pytest.raises(FormatError, match="no such file"):
        md.Deformer.from_spec({"constraints": [dict(entry, exact=True, path=str(tmp_path / "no.obj"))]})
    # relative paths resolve against the spec file's directory
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"constraints": [dict(entry, path="ball.obj", exact=True)]}))
    d = md.Deformer.from_spec(str(spec))
    np.testing.assert_allclose(d.displacement(V[:3]), [[0, 0, 0.1]] * 3, atol=1e-9)
    jsonschema = pytest.importorskip("jsonschema")
    v = jsonschema.Draft202012Validator(md.schema())
    assert v.is_valid({"constraints": [dict(entry, exact=True)]})
    assert not v.is_valid({"constraints": [dict(entry, exact="yes")]})
