"""The spec's global base (docs/paper.md, section 11.8): Deform(P) = B(P) + sum_i dD_i f(r(P, C_i), R_i),
the local terms at the original P, B(P) = A P + t. Checked against a numpy reference of the formula
(tests/reference.py for the sum, the base built here from its spec form), by Hypothesis properties
(an identity base is no base bit for bit; a base alone is the affine map everywhere; the Jacobian
is the finite differences'), and on every path: the fold check, normals, files (PLY, streamed LAS,
a mask), the CRS path, deform-volume and batch.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import reference_displacement

import metadeform as md
from metadeform.cli import main
from metadeform.errors import SpecError
from metadeform.process import deform_file
from metadeform.spec import spec_base
from metadeform.transform import base_spec, parse_base

LOCAL = [
    {"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.4, "offset": [0.05, -0.02, 0.08]},
    {"kind": "segment", "start": [0.1, 0.2, 0.3], "end": [0.9, 0.6, 0.4], "radius": 0.3, "offset": [0, 0.04, -0.03]},
    {
        "kind": "sphere",
        "center": [0.2, 0.8, 0.5],
        "sphere_radius": 0.1,
        "radius": 0.35,
        "offset": [0.02, 0, 0],
        "transform": {"rotate": {"axis": [0, 0, 1], "degrees": 10}},
    },
]
BASE = {"pivot": [0.5, 0.5, 0], "rotate": {"axis": [1, 2, 3], "degrees": 12}, "scale": [1.1, 0.95, 1.02]}
BASE["translate"] = [0.3, -0.2, 0.1]


def _rodrigues(axis, degrees):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = math.radians(degrees)
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def _reference_base(base, P):
    """B(P) = pivot + R S (P - pivot) + translate, straight from the spec's words."""
    c = np.asarray(base.get("pivot", [0, 0, 0]), float)
    S = np.diag(np.broadcast_to(np.asarray(base.get("scale", 1.0), float), (3,)))
    rot = base.get("rotate")
    R = np.eye(3) if rot is None else _rodrigues(rot["axis"], rot["degrees"])
    return c + (P - c) @ (R @ S).T + np.asarray(base.get("translate", [0, 0, 0]), float)


def _points(n=2000, seed=0):
    return np.random.default_rng(seed).uniform(-0.2, 1.2, (n, 3))


def _spec(base=BASE, constraints=LOCAL):
    return {"constraints": constraints, "base": base}


def _fd_jacobian(d, P, h=1e-6):
    return np.stack([(d(P + h * e) - d(P - h * e)) / (2 * h) for e in np.eye(3)], axis=2)


# ---------------------------------------------------------------------------------- the formula
def test_deform_is_the_base_plus_the_local_terms_at_the_original_points():
    P = _points()
    d = md.Deformer.from_spec(_spec())
    want = _reference_base(BASE, P) + reference_displacement({"constraints": LOCAL}, P)
    np.testing.assert_allclose(d(P), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.displacement(P), want - P, rtol=0, atol=1e-12)
    assert np.abs(reference_displacement({"constraints": LOCAL}, P)).max() > 0.05  # the local terms act
    # the same bits whatever the chunks (a file is deformed chunk by chunk)
    np.testing.assert_array_equal(np.vstack([d(P[:777]), d(P[777:])]), d(P))
    # float32 points: the same, rounded once
    got32 = d(P.astype(np.float32))
    assert got32.dtype == np.float32
    np.testing.assert_allclose(got32, d(P.astype(np.float32).astype(np.float64)).astype(np.float32), rtol=0, atol=0)


def test_jacobian_normals_and_fold_check_use_the_whole_jacobian():
    P = _points(1500, 1)
    d = md.Deformer.from_spec(_spec())
    J = d.jacobian(P)
    np.testing.assert_allclose(J, _fd_jacobian(d, P), atol=2e-7)
    A = spec_base(_spec())[:3, :3]
    far = np.array([[5.0, 5.0, 5.0], [-4.0, 3.0, 9.0]])
    np.testing.assert_array_equal(d.jacobian(far), np.broadcast_to(A, (2, 3, 3)))
    rep = d.check(P)
    assert rep.ok and rep.min_det == pytest.approx(float(np.linalg.det(J).min()), rel=1e-12)
    n = np.random.default_rng(2).normal(size=P.shape)
    want = np.einsum("nba,nb->na", np.linalg.inv(J), n)  # J^-T n
    want *= (np.linalg.norm(n, axis=1) / np.linalg.norm(want, axis=1))[:, None]
    np.testing.assert_allclose(d.transform_normals(P, n), want, atol=1e-12)
    moved, carried = d.deform_with_normals(P, n)
    np.testing.assert_array_equal(moved, d(P))
    np.testing.assert_allclose(carried, want, atol=1e-12)


def test_weights_nonfinite_points_and_in_place():
    P = _points(500, 3)
    P[7] = [np.nan, 0, 0]
    P[8] = [np.inf, 1, 2]
    d = md.Deformer.from_spec(_spec())
    w = np.random.default_rng(4).random(len(P))
    w[:50] = 0
    got = d(P, weights=w)
    assert got[:50].tobytes() == P[:50].tobytes()  # weight 0: bit for bit, base included
    assert got[7:9].tobytes() == P[7:9].tobytes()  # non-finite points pass through
    fin = np.isfinite(P).all(axis=1)
    np.testing.assert_allclose(got[fin], P[fin] + w[fin, None] * (d(P[fin]) - P[fin]), atol=1e-15)
    np.testing.assert_array_equal(d.jacobian(P[7:9]), np.broadcast_to(np.eye(3), (2, 3, 3)))
    buf = P.copy()
    assert d(buf, out=buf) is buf
    np.testing.assert_array_equal(buf, d(P))


# ------------------------------------------------------------------------------------ properties
unit = st.floats(-1, 1, allow_nan=False)
axes = st.tuples(unit, unit, unit).filter(lambda a: np.linalg.norm(a) > 0.1)
vec = st.tuples(*(st.floats(-10, 10, allow_nan=False),) * 3)
factors = st.tuples(*(st.floats(0.5, 2.0),) * 3)


@st.composite
def bases(draw):
    base = {"rotate": {"axis": list(draw(axes)), "degrees": draw(st.floats(-180, 180))}}
    base["scale"] = list(draw(factors))
    base["translate"] = list(draw(vec))
    if draw(st.booleans()):
        base["pivot"] = list(draw(vec))
    return base


identities = st.sampled_from(
    [
        {"matrix": np.eye(4).tolist()},
        {"translate": [0, 0, 0]},
        {"scale": 1},
        {"rotate": {"axis": [0.3, 0.1, 2], "degrees": 0}},
        {"pivot": [4, 5, 6]},
        {},
    ]
)


@settings(max_examples=25, deadline=None)
@given(identities, st.integers(0, 2**31))
def test_an_identity_base_is_no_base_bit_for_bit(base, seed):
    P = _points(300, seed)
    n = np.random.default_rng(seed).normal(size=P.shape)
    plain = md.Deformer.from_spec({"constraints": LOCAL})
    with_base = md.Deformer.from_spec(_spec(base))
    assert with_base.base is None and "base" not in with_base.to_spec()
    assert with_base(P).tobytes() == plain(P).tobytes()
    assert with_base.jacobian(P).tobytes() == plain.jacobian(P).tobytes()
    assert with_base.check(P).min_det == plain.check(P).min_det
    for a, b in zip(with_base.deform_with_normals(P, n), plain.deform_with_normals(P, n)):
        assert a.tobytes() == b.tobytes()


@settings(max_examples=30, deadline=None)
@given(bases(), st.integers(0, 2**31))
def test_a_base_alone_is_the_affine_map_everywhere(base, seed):
    P = np.random.default_rng(seed).uniform(-100, 100, (200, 3))
    d = md.Deformer.from_spec({"constraints": [], "base": base})
    M = spec_base({"constraints": [], "base": base})
    np.testing.assert_allclose(d(P), _reference_base(base, P), rtol=1e-13, atol=1e-11)
    A, t = M[:3, :3], M[:3, 3]
    expect = np.stack([A[k, 0] * P[:, 0] + A[k, 1] * P[:, 1] + A[k, 2] * P[:, 2] + t[k] for k in range(3)], axis=1)
    np.testing.assert_array_equal(d(P), expect)  # each coordinate as (a_k0 x + a_k1 y) + a_k2 z + t_k
    np.testing.assert_array_equal(
        md.Deformer([], base=np.array([[1.0, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, -2], [0, 0, 0, 1]]))(P), P + [5, 0, -2]
    )
    np.testing.assert_array_equal(d.jacobian(P), np.broadcast_to(M[:3, :3], (len(P), 3, 3)))
    assert d.check(P).min_det == pytest.approx(float(np.linalg.det(M[:3, :3])), rel=1e-12)
    # the spec round trip: base_spec gives the matrix back bit for bit
    assert np.array_equal(parse_base(base_spec(M)), M)
    assert md.Deformer.from_spec(d.to_spec())(P).tobytes() == d(P).tobytes()


@settings(max_examples=25, deadline=None)
@given(bases(), st.integers(0, 2**31))
def test_jacobian_equals_finite_differences(base, seed):
    base = dict(base, translate=[0.1, 0.2, 0.3])
    P = _points(200, seed)
    d = md.Deformer.from_spec(_spec(base))
    np.testing.assert_allclose(d.jacobian(P), _fd_jacobian(d, P), atol=1e-6)


# ------------------------------------------------------------------------------ the spec's base
@pytest.mark.parametrize(
    "base, message",
    [
        ({"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}, r"^base\.matrix\[3\]: the last row"),
        (
            {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]},
            r"^base\.matrix: the linear part .* invertible",
        ),
        (
            {"matrix": [[1, 0, 0, 0], [0, 1, 0, "a"], [0, 0, 1, 0], [0, 0, 0, 1]]},
            r"^base\.matrix\[1\]\[3\]: expected a number",
        ),
        ({"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, r"^base\.matrix: expected a 4x4 matrix"),
        ({"matrix": [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, r"^base\.matrix\[1\]: expected a row of 4"),
        ({"matrix": np.eye(4).tolist(), "translate": [1, 0, 0]}, r"^base: 'matrix' stands alone"),
        ({"twist": {"degrees": 4}}, r"^base: unknown key 'twist'"),
        ({"shift": [0, 0, 1]}, r"^base: unknown key 'shift'"),
        ({"scale": 0}, r"^base\.scale: each factor must be > 0"),
        ({"translate": [0, 0]}, r"^base\.translate: expected a list of 3 numbers"),
        ({"rotate": {"axis": [0, 0, 0], "degrees": 3}}, r"^base\.rotate\.axis: must not be zero"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], r"^base: expected an object"),
    ],
)
def test_bad_bases_name_their_spec_path(base, message):
    with pytest.raises(SpecError, match=message):
        md.Deformer.from_spec({"constraints": [], "base": base})


def test_schema_accepts_every_form():
    jsonschema = pytest.importorskip("jsonschema")
    v = jsonschema.Draft202012Validator(md.schema())
    for base in (BASE, {"translate": [0, 0, 1]}, {"scale": 2}, {"matrix": np.eye(4).tolist()}):
        v.validate({"constraints": [], "base": base})
        md.Deformer.from_spec({"constraints": [], "base": base})


def test_python_api_and_keyed_base():
    M = np.eye(4)
    M[:3, 3] = [1, 2, 3]
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=1, offset=[0, 0, 0.1])], base=M)
    assert d.to_spec()["base"] == {"translate": [1.0, 2.0, 3.0]} and "base" in repr(d)
    np.testing.assert_array_equal(d.base, M)
    assert not d.base.flags.writeable
    spec = {"constraints": [], "base": {"translate": {"keys": [[0, [0, 0, 0]], [1, [0, 0, 2]]]}}}
    assert md.Deformer.from_spec(spec).base is None  # at the first key time: the identity
    later = md.spec.spec_at(spec, 0.5)
    np.testing.assert_array_equal(spec_base(later)[:3, 3], [0, 0, 1])


def test_cli_validate_and_deform_check(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"constraints": [], "base": {"matrix": [[1, 0, 0, 0]] * 4}}))
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "base.matrix[3]: the last row" in err
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"constraints": [], "base": {"scale": 0.5}}))
    np.save(tmp_path / "p.npy", _points(100))
    assert main(["deform", str(spec), str(tmp_path / "p.npy"), "-o", str(tmp_path / "o.npy"), "--check"]) == 0
    out = capsys.readouterr().out
    assert "100 moved by 0 constraints and a base" in out and "0.125" in out  # min det J = det A = 0.5 ** 3
    np.testing.assert_array_equal(np.load(tmp_path / "o.npy"), _points(100) * 0.5)


# ------------------------------------------------------------------------------------- files
def test_ply_file_points_normals_and_moved_count(tmp_path):
    P = _points(800, 5)
    n = np.random.default_rng(6).normal(size=P.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    md.io.write(md.io.Geometry(P, n), tmp_path / "in.ply")
    d = md.Deformer.from_spec(_spec())
    rep = deform_file(d, tmp_path / "in.ply", tmp_path / "out.ply", check=True)
    g = md.io.read(str(tmp_path / "out.ply"))
    want, nwant = d.deform_with_normals(P, n)
    np.testing.assert_array_equal(g.points, want)
    np.testing.assert_allclose(g.normals, nwant, atol=1e-12)
    assert rep.moved == rep.points == len(P) and rep.folded == 0
    assert rep.min_det == pytest.approx(d.check(P).min_det)


def test_streamed_las_every_point_moves_but_masked_ones_keep_their_bytes(tmp_path):
    laspy = pytest.importorskip("laspy")
    from las_files import assert_same_file_but_xyz, make_las

    rng = np.random.default_rng(7)
    src = make_las(tmp_path / "in.las", rng, n=5000)
    las = laspy.read(str(src))
    xyz = np.column_stack([las.x, las.y, las.z])
    c = xyz.mean(axis=0)
    spec = {
        "constraints": [{"kind": "point", "center": c.tolist(), "radius": 100.0, "offset": [0, 0, 1.0]}],
        "base": {"translate": [0.25, 0, -0.5], "rotate": {"axis": [0, 0, 1], "degrees": 0.01}, "pivot": c.tolist()},
    }
    rep = deform_file(spec, src, tmp_path / "out.las", chunk=1200)
    assert rep.streamed and rep.moved == rep.points == len(xyz)
    want = md.Deformer.from_spec(spec)(xyz)
    assert_same_file_but_xyz(src, tmp_path / "out.las", np.ones((len(xyz), 3), bool), want)
    # a mask: the points it leaves out keep their stored integers
    spec["mask"] = {"attribute": "classification", "in": [2]}
    rep = deform_file(spec, src, tmp_path / "masked.las", chunk=1200)
    keep = np.asarray(las.classification) != 2
    assert keep.any() and rep.moved == int((~keep).sum())
    out = laspy.read(str(tmp_path / "masked.las"))
    for axis in "XYZ":
        np.testing.assert_array_equal(np.asarray(out[axis])[keep], np.asarray(las[axis])[keep])


def test_base_applies_in_the_specs_crs(tmp_path):
    pytest.importorskip("pyproj")
    from test_crs import FT_US, read_ply, to_projected, write_ply

    centre = to_projected("EPSG:2277", -97.7, 30.3)  # Texas central, US survey feet
    rng = np.random.default_rng(8)
    xyz = np.column_stack([rng.uniform(-1500, 1500, (400, 2)) + centre, rng.uniform(300, 500, 400)])
    src = write_ply(tmp_path / "scan.ply", xyz)
    spec = {"constraints": [], "crs": "EPSG:32139", "base": {"translate": [0, 0, 0.2]}}  # metres
    rep = deform_file(spec, src, tmp_path / "out.ply", file_crs="EPSG:2277", check=True)
    new = read_ply(tmp_path / "out.ply")
    assert rep.moved == len(xyz) and rep.min_det == 1.0 and rep.folded == 0
    np.testing.assert_allclose(new[:, 2] - xyz[:, 2], 0.2 / FT_US, atol=1e-9)  # 0.2 m up, in feet
    np.testing.assert_allclose(new[:, :2], xyz[:, :2], atol=1e-6)


def test_deform_volume_moves_the_level_set(tmp_path):
    from meshes import icosphere

    from metadeform import vdb

    V, F = icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    d = md.Deformer(
        [md.Point(center=[0, 0, 1], radius=0.8, offset=[0, 0, 0.2])],
        base={"translate": [0.5, -0.25, 0.1], "scale": 1.2},
    )
    out, rep = vdb.deform_grid(g, d)
    assert rep["folded"] == 0
    assert np.percentile(np.abs(out.sample(d(V))), 99) <= 0.05  # the deformed surface is the zero set
    assert np.abs(g.sample(d(V))).max() > 0.2  # (not where the input's was)
    # the file path: deform-volume
    vdb.write_grids(tmp_path / "in.vdb", [g])
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(d.to_spec()))
    assert main(["deform-volume", str(spec), str(tmp_path / "in.vdb"), "-o", str(tmp_path / "out.vdb")]) == 0
    (again,), _ = vdb.read_grids(tmp_path / "out.vdb")
    probe = np.random.default_rng(9).uniform(-1.5, 1.5, (3000, 3))
    np.testing.assert_array_equal(again.sample(probe), out.sample(probe))


def test_batch_carries_the_base(tmp_path):
    from metadeform import batch

    scans = tmp_path / "scans"
    scans.mkdir()
    rng = np.random.default_rng(10)
    for i in range(2):
        P = rng.random((600, 3)).astype(np.float32)
        n = rng.normal(size=P.shape).astype(np.float32)
        md.io.write(md.io.Geometry(P, n / np.linalg.norm(n, axis=1, keepdims=True)), scans / f"t{i}.ply")
    np.save(scans / "a.npy", rng.random((500, 3)))
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(_spec({"translate": [0, 0, 0.5], "scale": 1.01})))
    rows = batch.run(spec, [scans], tmp_path / "out", jobs=1, recursive=True, progress=False)
    d = md.Deformer.from_spec(spec)
    (tmp_path / "expected").mkdir()
    assert len(rows) == 3
    for r in rows:
        assert r["status"] == "ok" and r["moved"] == r["points"] > 0
        rep = deform_file(d, scans / r["output"], tmp_path / "expected" / r["output"].replace("/", "_"))
        assert (tmp_path / "out" / r["output"]).read_bytes() == Path(rep.output).read_bytes()
    # files split across workers: the same bytes
    pieces = batch.run(spec, [scans], tmp_path / "split", jobs=2, split=200, chunk=100, recursive=True, progress=False)
    assert [r["moved"] for r in pieces] == [r["moved"] for r in rows]
    for r in rows:
        assert (tmp_path / "split" / r["output"]).read_bytes() == (tmp_path / "out" / r["output"]).read_bytes()


def test_cli_validate_summary_and_mlx_filter_count(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(_spec()))
    assert main(["validate", str(spec)]) == 0
    assert capsys.readouterr().out.strip().endswith("(1 point, 1 segment, 1 sphere, a base)")
    assert main(["mlx", str(spec), "-o", str(tmp_path / "s.mlx")]) == 0
    out = capsys.readouterr().out
    n = (tmp_path / "s.mlx").read_text().count("<filter ")
    assert f"({n} filters," in out and "Matrix: Set/Copy Transformation" in (tmp_path / "s.mlx").read_text()


def test_a_mirror_base_warns_and_every_point_folds():
    P = _points(50)
    with pytest.warns(md.FoldWarning, match="mirror"):
        d = md.Deformer([], base={"matrix": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]})
    np.testing.assert_array_equal(d(P), P * [-1, 1, 1])
    rep = d.check(P)
    assert rep.min_det == -1 and len(rep.folded) == len(P)
