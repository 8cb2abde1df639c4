"""OpenVDB grid constraints (issue 3): accuracy against Open3D's exact distances, bad input,
.vdb round trips, deform-volume, the spec kinds and the command line."""

import json
import os

import numpy as np
import pytest

import metadeform as md
from metadeform import vdb
from metadeform.errors import FormatError, InputError, ResourceError, SpecError



# ---- data ------------------------------------------------------------------------------------

def _cow():
    pymeshlab = pytest.importorskip("pymeshlab")
    p = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", "cow.obj")
    if not os.path.isfile(p):
        pytest.skip("pymeshlab's sample cow.obj is not installed")
    return p


def _icosphere(subdiv=2, radius=1.0):
    """A closed, consistently oriented icosphere (outward normals), made here."""
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdiv):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = len(V) + inv.reshape(3, -1).T  # midpoints of edges 01, 12, 20
        V = np.concatenate([V, 0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]])])
        a, b, c = F.T
        ab, bc, ca = mid.T
        F = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1), np.stack([c, ca, bc], 1),
                            np.stack([ab, bc, ca], 1)])
    V = radius * V / np.linalg.norm(V, axis=1, keepdims=True)
    return V, F


def _write_obj(path, V, F):
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)


def _scene(V, F):
    o3d = pytest.importorskip("open3d")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    return o3d, scene


# ---- accuracy against exact distances -----------------------------------------------------------

@pytest.mark.parametrize("mode", ["surface", "volume"])
def test_cow_matches_raycasting_scene(mode):
    V, F = vdb.load_mesh(_cow())
    o3d, scene = _scene(V, F)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    vx, R = 0.005 * diag, 0.05 * diag
    g = vdb.bake_mesh(V, F, radius=R, mode=mode, voxel_size=vx)
    assert g.mode == mode and g.band == vdb.band_voxels(R, vx) and g.band >= R / vx + 1 - 1e-9
    rng = np.random.default_rng(1)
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


def test_gradient_is_the_interpolants():
    V, F = _icosphere(3)
    g = vdb.bake_mesh(V, F, radius=0.3, mode="volume", voxel_size=0.02)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(2000, 3))
    P = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.02, 1.25, (2000, 1))
    r, gr = g.sample(P, grad=True)
    h = 1e-6
    fd = np.stack([(g.sample(P + h * e) - g.sample(P - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    assert np.allclose(gr, fd, atol=1e-5)
    # outside a sphere the distance gradient is the radial direction, |grad| ~ 1
    radial = P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.median(np.einsum("ij,ij->i", gr, radial)) > 0.98
    inside = g.sample(0.5 * radial, grad=True)
    assert np.all(inside[0] == 0) and np.all(inside[1] == 0)


def test_points_exact_nearest_distance():
    rng = np.random.default_rng(3)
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


def test_sorted_sampling_same_result():
    V, F = _icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.03)
    P = np.random.default_rng(4).uniform(-1.5, 1.5, (50_000, 3))
    assert np.array_equal(g.sample(P), g.sample(P, sorted=True))


# ---- defaults, cache, memory ------------------------------------------------------------------

def test_default_voxel_size_and_cache():
    V, F = _icosphere(2)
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
    V, F = _icosphere(2)
    est = vdb.estimate_mesh_memory(V, F, radius=0.2, voxel_size=0.02)
    g = vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.02, cache=False)
    assert 0.5 < est["voxels"] / g.active_voxel_count < 3
    assert est["grid_bytes"] >= 0.5 * g.mem_bytes
    with pytest.raises(ResourceError, match="exceeds the memory limit"):
        vdb.bake_mesh(V, F, radius=0.2, voxel_size=0.001, memory_limit_bytes=64 << 20)
    with pytest.raises(ResourceError, match="voxel_size"):
        vdb.bake_points(V, radius=0.5, voxel_size=0.001, memory_limit_bytes=1 << 20)


# ---- bad input --------------------------------------------------------------------------------

def test_bad_mesh_input():
    V, F = _icosphere(1)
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


def test_bad_vdb_files(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        vdb.read_grid(tmp_path / "missing.vdb")
    bad = tmp_path / "corrupt.vdb"
    bad.write_bytes(b"this is not a vdb file" * 10)
    with pytest.raises(FormatError, match="not a readable .vdb file"):
        vdb.read_grid(bad)
    V, F = _icosphere(1)
    g = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    g.name = "ball"
    good = tmp_path / "ball.vdb"
    vdb.write_grids(good, [g])
    # truncated file
    trunc = tmp_path / "trunc.vdb"
    trunc.write_bytes(good.read_bytes()[:200])
    with pytest.raises(FormatError):
        vdb.read_grid(trunc, "ball")
    with pytest.raises(InputError, match=r"no grid named 'cow' in .*ball.vdb \(grids: 'ball'\)"):
        vdb.read_grid(good, "cow")
    vec = tmp_path / "vec.vdb"
    vdb._vdb()._write_test_grid(str(vec), "vel", "vec3s")
    with pytest.raises(FormatError, match="grid 'vel' has type 'vec3s'; expected a float grid"):
        vdb.read_grid(vec, "vel")
    # a foreign grid (no metadeform metadata) must be a level set
    fog = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    fog.name = "fog"
    fog.remove_metadata("metadeform_mode")
    fog.handle.set_grid_class("fog volume")
    vdb.write_grids(tmp_path / "fog.vdb", [fog])
    with pytest.raises(FormatError, match="grid 'fog' has class 'fog volume'; a vdb constraint needs a level set"):
        vdb.read_grid(tmp_path / "fog.vdb")
    # ... and several grids need a name
    vdb.write_grids(tmp_path / "two.vdb", [g, fog])
    with pytest.raises(InputError, match="holds 2 grids .*name one"):
        vdb.read_grid(tmp_path / "two.vdb")


def test_write_read_round_trip(tmp_path):
    V, F = _icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.25, mode="volume", voxel_size=0.04, source_hash="abc123", cache=False)
    g.name = "sphere"
    g.set_metadata("note", "hello")
    path = tmp_path / "out.vdb"
    vdb.write_grids(path, [g], {"who": "test", "n": 3})
    assert [p.name for p in tmp_path.iterdir()] == ["out.vdb"]  # no temporary left behind
    assert vdb.list_grids(path) == [{"name": "sphere", "type": "float", "class": "level set"}]
    h = vdb.read_grid(path, "sphere")
    meta = h.metadata
    assert meta["metadeform_source_hash"] == "abc123"
    assert meta["metadeform_mode"] == "volume" and meta["metadeform_source"] == "mesh"
    assert meta["metadeform_voxel_size"] == pytest.approx(0.04)
    assert meta["metadeform_band"] == vdb.band_voxels(0.25, 0.04)
    assert meta["metadeform_radius"] == pytest.approx(0.25)
    assert meta["note"] == "hello"
    assert h.mode == "volume" and h.voxel_size == pytest.approx(0.04)
    np.testing.assert_allclose(h.index_to_world, g.index_to_world)
    grids, fmeta = vdb.read_grids(path)
    assert fmeta["who"] == "test" and fmeta["n"] == 3
    P = np.random.default_rng(5).uniform(-1.4, 1.4, (5000, 3))
    np.testing.assert_allclose(h.sample(P), g.sample(P), atol=1e-6)
    with pytest.raises(InputError, match="names must be unique"):
        vdb.write_grids(tmp_path / "dup.vdb", [g, h])
    assert not (tmp_path / "dup.vdb").exists()


def test_narrow_band_grid_is_rebuilt_or_refused(tmp_path):
    V, F = _icosphere(2)
    u = vdb.bake_mesh(V, F, radius=0.1, mode="surface", voxel_size=0.04, cache=False)
    u.name = "s"
    path = tmp_path / "s.vdb"
    vdb.write_grids(path, [u])
    # an unsigned grid baked for R = 0.1: a larger R needs a new bake
    with pytest.raises(InputError, match="bake it again with this radius"):
        vdb.read_grid(path, "s", radius=0.5)
    assert vdb.read_grid(path, "s", radius=0.1).band_distance >= 0.1
    # a level set with a narrow band is rebuilt with a band wide enough for R
    g = vdb.bake_mesh(V, F, radius=0.1, mode="volume", voxel_size=0.04, cache=False)
    g.name = "s"
    g.remove_metadata("metadeform_mode")  # as if made by another tool
    vdb.write_grids(tmp_path / "foreign.vdb", [g])
    wide = vdb.read_grid(tmp_path / "foreign.vdb", radius=0.5)
    assert wide.band_distance >= 0.5 + 0.04 and wide.grid_class == "level set" and wide.name == "s"
    P = np.random.default_rng(6).uniform(-1.5, 1.5, (20_000, 3))
    exact = np.maximum(np.linalg.norm(P, axis=1) - 1.0, 0)
    m = exact < 0.5
    assert np.percentile(np.abs(wide.sample(P)[m] - exact[m]), 99) < 0.04  # icosphere faceting + 1 voxel


# ---- deform-volume ----------------------------------------------------------------------------

def _bump(center, R, offset):
    center, offset = np.asarray(center, float), np.asarray(offset, float)

    def fn(P):
        w = P - center
        r = np.linalg.norm(w, axis=1)
        t = np.minimum(r / R, 1.0)
        f = 1 - 22 / 9 * t ** 2 + 17 / 9 * t ** 4 - 4 / 9 * t ** 6
        df = np.where(t < 1, (-44 / 9 * t + 68 / 9 * t ** 3 - 24 / 9 * t ** 5) / R, 0.0)
        gr = (df / np.maximum(r, 1e-300))[:, None] * w
        return offset[None] * f[:, None], np.eye(3)[None] + offset[None, :, None] * gr[:, None, :]

    return fn


def test_deform_grid_keeps_class_name_transform_metadata():
    V, F = _icosphere(3)
    g = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.03, cache=False)
    g.name = "ball"
    g.set_metadata("note", "kept")
    fn = _bump([0, 0, 1], 0.8, [0, 0, 0.3])
    out, rep = vdb.deform_grid(g, fn)
    assert rep["folded"] == 0 and rep["voxels"] > 0 and rep["max_iterations"] <= 10
    assert out.grid_class == "level set" and out.name == "ball" and out.mode == "volume"
    np.testing.assert_allclose(out.index_to_world, g.index_to_world)
    assert out.metadata["note"] == "kept"
    assert out.band_distance == pytest.approx(g.band_distance)
    # the deformed surface is the zero level set of the output
    moved = V + fn(V)[0]
    assert np.percentile(out.sample(moved) / 0.03, 99) <= 1.0
    # points pushed inside are inside
    assert out.sample(np.array([[0, 0, 1.2]]))[0] == 0.0
    assert g.sample(np.array([[0, 0, 1.2]]))[0] > 0.1


def test_deform_grid_counts_folds():
    V, F = _icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    fold = _bump([0, 0, 1], 0.3, [0, 0, 2.0])  # |offset| x slope >> 1: folds
    out, rep = vdb.deform_grid(g, fold)
    assert rep["folded"] > 0
    with pytest.raises(InputError, match="folds"):
        vdb.deform_grid(g, fold, on_fold="error")


def test_deform_grid_with_deformer():
    V, F = _icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    d = md.Deformer([md.Point(center=[0, 0, 1], radius=0.8, offset=[0, 0, 0.2])])
    out, rep = vdb.deform_grid(g, d)
    assert rep["folded"] == 0
    moved = d(V)
    assert np.percentile(out.sample(moved), 99) <= 0.05


# ---- spec kinds and the command line ----------------------------------------------------------

def test_mesh_points_vdb_constraints_in_a_deformer(tmp_path):
    V, F = _icosphere(2, radius=0.5)
    _write_obj(tmp_path / "ball.obj", V, F)
    spec = {"constraints": [
        {"kind": "mesh", "path": str(tmp_path / "ball.obj"), "mode": "volume", "voxel_size": 0.02,
         "radius": 0.3, "offset": [0, 0, 0.1]},
        {"kind": "points", "points": [[3, 0, 0], [3, 0.1, 0]], "radius": 0.3, "offset": [0.1, 0, 0]},
    ]}
    d = md.Deformer.from_spec(spec)
    disp = d.displacement(np.array([[0, 0, 0], [0, 0, 0.5 + 0.15], [3, 0, 0], [10, 10, 10]]))
    np.testing.assert_allclose(disp[0], [0, 0, 0.1])         # inside the volume: full offset
    assert 0 < disp[1, 2] < 0.1                               # halfway out: part of it
    np.testing.assert_allclose(disp[2], [0.1, 0, 0], atol=1e-6)  # on a point
    np.testing.assert_allclose(disp[3], 0)
    with pytest.raises(SpecError, match=r"constraints\[0\].*mode: must be 'surface' or 'volume'"):
        md.Deformer.from_spec({"constraints": [dict(spec["constraints"][0], mode="solid")]})
    with pytest.raises(SpecError, match=r"constraints\[0\].voxel_size: must be > 0"):
        md.Deformer.from_spec({"constraints": [dict(spec["constraints"][0], voxel_size=0)]})
    with pytest.raises(FormatError, match="no such file"):
        md.Deformer.from_spec({"constraints": [dict(spec["constraints"][0], path=str(tmp_path / "no.obj"))]})


def _cli(argv):
    from metadeform.cli import main  # the real entry point: its one error printer, exit status 2

    return main(argv)


def test_cli_bake_and_deform_volume(tmp_path, capsys):
    V, F = _icosphere(2, radius=0.5)
    _write_obj(tmp_path / "ball.obj", V, F)
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"constraints": [
        {"kind": "mesh", "path": "ball.obj", "mode": "volume", "voxel_size": 0.03, "radius": 0.2,
         "offset": [0, 0, 0.05]}]}))
    out = tmp_path / "baked.vdb"
    assert _cli(["bake", str(spec), "-o", str(out)]) == 0
    grids = vdb.list_grids(out)
    assert grids == [{"name": "constraints[0]", "type": "float", "class": "level set"}]
    g = vdb.read_grid(out, "constraints[0]")
    assert g.metadata["metadeform_source_hash"] == vdb._hash_file(str(tmp_path / "ball.obj"))
    # a spec can point at the baked grid
    spec2 = tmp_path / "spec2.json"
    spec2.write_text(json.dumps({"constraints": [
        {"kind": "vdb", "path": "baked.vdb", "grid": "constraints[0]", "radius": 0.2, "offset": [0, 0, 0.05]}]}))
    d = md.Deformer.from_spec(spec2)
    np.testing.assert_allclose(d.displacement(np.zeros((1, 3))), [[0, 0, 0.05]])
    # deform-volume
    defspec = tmp_path / "bump.json"
    defspec.write_text(json.dumps({"constraints": [
        {"kind": "point", "center": [0, 0, 0.5], "radius": 0.5, "offset": [0, 0, 0.1]}]}))
    moved = tmp_path / "moved.vdb"
    assert _cli(["deform-volume", str(defspec), str(out), "-o", str(moved)]) == 0
    assert "folded 0" in capsys.readouterr().out
    assert vdb.list_grids(moved) == grids
    # bad input: one line on stderr, exit 2, nothing written
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"constraints": [
        {"kind": "mesh", "path": "ball.obj", "voxel_size": -1, "radius": 0.2, "offset": [0, 0, 0]}]}))
    capsys.readouterr()
    assert _cli(["bake", str(bad), "-o", str(tmp_path / "x.vdb")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "voxel_size" in err
    assert not (tmp_path / "x.vdb").exists()
    assert _cli(["deform-volume", str(defspec), str(tmp_path / "none.vdb"), "-o", str(tmp_path / "y.vdb")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "y.vdb").exists()


# ---- exact mesh constraints (Open3D RaycastingScene) ------------------------------------------

def _wyvill(t):
    t = np.clip(t, 0, 1)
    return 1 - 22 / 9 * t**2 + 17 / 9 * t**4 - 4 / 9 * t**6


@pytest.mark.parametrize("mode", ["surface", "volume"])
def test_exact_mesh_matches_direct_raycasting(mode):
    V, F = _icosphere(2, radius=0.5)
    o3d, scene = _scene(V, F)
    R, RU, off = 0.3, 0.05, np.array([0.02, -0.03, 0.05])
    c = md.Mesh(vertices=V, faces=F, mode=mode, exact=True, radius=R, offset=off, plateau=RU)
    assert c.external and "_grid" not in c.__dict__
    d = md.Deformer([c])
    assert "_grid" not in c.__dict__  # nothing baked
    rng = np.random.default_rng(10)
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
def test_exact_mesh_against_grid_on_the_cow(mode):
    cow = _cow()
    V, F = vdb.load_mesh(cow)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    vx, R = 0.005 * diag, 0.05 * diag
    off = np.array([0.3, -0.2, 0.4]) * R
    base = {"kind": "mesh", "path": cow, "mode": mode, "voxel_size": vx, "radius": R,
            "offset": off.tolist(), "plateau": 0.1 * R}
    grid = md.Deformer.from_spec({"constraints": [base]})
    exact = md.Deformer.from_spec({"constraints": [dict(base, exact=True)]})
    assert exact.constraints[0].external and not grid.constraints[0].external
    assert exact.to_spec()["constraints"][0]["exact"] is True
    assert "exact" not in grid.to_spec()["constraints"][0]
    assert md.Deformer.from_spec(exact.to_spec()).constraints[0] == exact.constraints[0]
    rng = np.random.default_rng(11)
    lo, hi = V.min(0) - R, V.max(0) + R
    P = np.concatenate([lo + rng.random((100_000, 3)) * (hi - lo),
                        V[rng.integers(0, len(V), 50_000)] + rng.normal(scale=2 * vx, size=(50_000, 3))])
    de, dg = exact.displacement(P), grid.displacement(P)
    bound = np.linalg.norm(off) * exact.constraints[0].max_slope() * 2 * vx
    diff = np.linalg.norm(de - dg, axis=1)
    assert diff.max() <= bound, (diff.max(), bound)
    assert np.count_nonzero(np.linalg.norm(de, axis=1) > 0) > 50_000


def test_exact_mesh_surface_points_move_by_the_offset():
    V, F = _icosphere(2, radius=0.5)
    off = np.array([0.0, 0.05, 0.1])
    rng = np.random.default_rng(12)
    w = rng.dirichlet([1, 1, 1], size=5000)
    on = np.einsum("nk,nkj->nj", w, V[F[rng.integers(0, len(F), 5000)]])  # on the triangles
    on = np.concatenate([on, V])
    for mode in ("surface", "volume"):
        d = md.Deformer([md.Mesh(vertices=V, faces=F, mode=mode, exact=True, radius=0.2, offset=off)])
        np.testing.assert_allclose(d.displacement(on), np.broadcast_to(off, on.shape), rtol=0, atol=1e-9)
    d = md.Deformer([md.Mesh(vertices=V, faces=F, mode="volume", exact=True, radius=0.2, offset=off)])
    np.testing.assert_allclose(d.displacement(0.3 * on), np.broadcast_to(off, on.shape), rtol=0, atol=0)


@pytest.mark.parametrize("mode,potential", [("surface", "wyvill"), ("volume", "murakami"),
                                            ("surface", {"bezier": [1, 0.9, 0.2, 0]}), ("volume", "nishimura")])
def test_exact_mesh_jacobian_matches_finite_differences(mode, potential):
    V, F = _icosphere(3, radius=0.5)
    off = np.array([0.03, -0.02, 0.04])
    d = md.Deformer([md.Mesh(vertices=V, faces=F, mode=mode, exact=True, radius=0.3, offset=off,
                             potential=potential, plateau=0.04),
                     md.Point(center=[0.2, 0, 0], radius=0.4, offset=[0, 0.01, 0])])
    rng = np.random.default_rng(13)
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


def test_exact_mesh_float32():
    V, F = _icosphere(2, radius=0.5)
    c = md.Mesh(vertices=V, faces=F, exact=True, radius=0.3, offset=[0, 0, 0.1])
    d = md.Deformer([c])
    P = np.random.default_rng(14).uniform(-1, 1, (5000, 3))
    out32, disp32 = d(P.astype(np.float32)), d.displacement(P.astype(np.float32))
    assert out32.dtype == np.float32 and disp32.dtype == np.float32
    P32 = P.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(disp32, d.displacement(P32), atol=1e-6)
    np.testing.assert_allclose(out32, d(P32), atol=1e-6)
    assert d.jacobian(P.astype(np.float32)).dtype == np.float64


def test_exact_mesh_spec_errors(tmp_path):
    V, F = _icosphere(1, radius=0.5)
    _write_obj(tmp_path / "ball.obj", V, F)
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
