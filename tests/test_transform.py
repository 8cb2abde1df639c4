"""Transform constraints (metadeform.transform): rotate, scale, translate and twist a region."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import reference_displacement, transform_delta

import metadeform as md
from metadeform.errors import MetadeformWarning, SpecError
from metadeform.spec import parse_constraints, spec_at

ROTATE = {
    "kind": "point",
    "center": [0.1, -0.2, 0.3],
    "radius": 1.0,
    "plateau": 0.4,
    "transform": {"rotate": {"axis": [1, 2, 0.5], "degrees": 35}, "scale": [1.1, 0.9, 1.0], "translate": [0, 0, 0.05]},
}
TWIST_SEGMENT = {
    "kind": "segment",
    "start": [-0.5, 0, 0],
    "end": [1.0, 0.2, 0],
    "radius": 0.6,
    "offset": [0, 0.02, 0],
    "transform": {"twist": {"degrees": 60}},
}
TWIST_POLYLINE = {
    "kind": "polyline",
    "points": [[0, 0, 0], [1, 0, 0], [1, 1, 0.2]],
    "radius": 0.5,
    "transform": {"twist": {"degrees": 90}, "pivot": [0.5, 0.5, 0]},
}
TWIST_BEZIER = {
    "kind": "bezier",
    "control_points": [[0, 0, 0], [0.5, 1, 0], [1.5, -0.5, 0.3], [2, 0, 0]],
    "radius": 0.5,
    "transform": {"twist": {"degrees": -45}, "scale": 1.05},
}
ENTRIES = [ROTATE, TWIST_SEGMENT, TWIST_POLYLINE, TWIST_BEZIER]


def deformer(*entries):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)
        return md.Deformer.from_spec({"constraints": list(entries)})


@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e["kind"])
def test_displacement_matches_the_numpy_reference(entry, rng):
    P = rng.uniform(-1.0, 2.0, (3000, 3))
    d = deformer(entry)
    got = d.displacement(P)
    want = reference_displacement({"constraints": [entry]}, P)
    assert np.abs(got).max() > 1e-2  # the region moves
    err = np.abs(got - want).max(axis=1)
    if entry["kind"] == "bezier":
        # the closest of the curve's 128 chords is ambiguous within rounding near the bisector
        # planes of neighbouring chords, where the chord's axis turns by a fraction of a degree
        assert np.mean(err < 1e-12) > 0.99 and err.max() < 1e-4
    else:
        assert err.max() < 1e-12


def test_transform_and_offset_constraints_add_up(rng):
    plain = {"kind": "point", "center": [0.5, 0, 0], "radius": 0.7, "offset": [0, 0, 0.1]}
    P = rng.uniform(-1.0, 1.5, (2000, 3))
    got = deformer(ROTATE, plain)(P)
    np.testing.assert_allclose(got, P + reference_displacement({"constraints": [ROTATE, plain]}, P), atol=1e-12)


@pytest.mark.parametrize("entry", ENTRIES, ids=lambda e: e["kind"])
def test_jacobian_against_finite_differences(entry, rng):
    P = rng.uniform(-1.0, 2.0, (1500, 3))
    d = deformer(entry)
    J = d.jacobian(P)
    h = 1e-6
    fd = np.stack([(d(P + h * e) - d(P - h * e)) / (2 * h) for e in np.eye(3)], axis=2)
    err = np.abs(J - fd).max(axis=(1, 2))
    # a twist's closest chord changes across the bisector planes of a polyline's or curve's
    # corners (the twist is continuous there only in the angle): allow those few points
    assert np.mean(err < 1e-6) > 0.99
    assert np.median(err) < 1e-8


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1) for _ in range(3)]).filter(lambda a: np.linalg.norm(a) > 0.1),
    degrees=st.floats(-180, 180),
    seed=st.integers(0, 2**16),
)
def test_a_rotation_keeps_lengths_inside_the_plateau(axis, degrees, seed):
    rng = np.random.default_rng(seed)
    c = md.Point(
        center=[0, 0, 0], radius=2.0, plateau=1.0, transform={"rotate": {"axis": list(axis), "degrees": degrees}}
    )
    v = rng.normal(size=(60, 3))
    P = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0, 0.999, (60, 1))
    Q = deformer(c.to_dict())(P)
    i, j = np.triu_indices(len(P), 1)
    np.testing.assert_allclose(
        np.linalg.norm(Q[i] - Q[j], axis=1), np.linalg.norm(P[i] - P[j], axis=1), rtol=0, atol=1e-12
    )


def test_normals_check_and_the_one_pass_path_work_with_transforms(rng):
    d = deformer(ROTATE, TWIST_SEGMENT)
    P = rng.uniform(-1.0, 1.5, (1000, 3))
    n = rng.normal(size=P.shape)
    pts, nrm = d.deform_with_normals(P, n)
    np.testing.assert_array_equal(pts, d(P))
    # n' = J^-T n, re-normalized to |n|: J^T n' is parallel to n
    J = d.jacobian(P)
    back = np.einsum("nba,nb->na", J, nrm)
    cos = np.einsum("na,na->n", back, n) / np.linalg.norm(back, axis=1) / np.linalg.norm(n, axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)
    np.testing.assert_allclose(nrm, d.transform_normals(P, n), atol=1e-12)
    rep = d.check(P)
    np.testing.assert_allclose(rep.min_det, np.linalg.det(J).min())


def test_inside_the_plateau_a_point_moves_by_T(rng):
    d = deformer(ROTATE)
    v = rng.normal(size=(200, 3))
    P = np.asarray(ROTATE["center"]) + v / np.linalg.norm(v, axis=1, keepdims=True) * 0.39
    np.testing.assert_allclose(d(P), P + transform_delta(ROTATE, P), atol=1e-13)


def test_spec_round_trip_and_default_offset():
    (c,) = parse_constraints({"constraints": [ROTATE]})
    assert np.array_equal(c.offset, [0, 0, 0])
    again = parse_constraints({"constraints": [c.to_dict()]})[0]
    assert again == c
    assert c.to_dict()["transform"]["rotate"]["degrees"] == 35


@pytest.mark.parametrize(
    ("transform", "message"),
    [
        ({"twist": {"degrees": 10}}, r"constraints\[0\]\.transform\.twist: only for segment, polyline, bezier"),
        ({"scale": [1, 0, 1]}, r"constraints\[0\]\.transform\.scale: each factor must be > 0"),
        ({"rotate": {"axis": [0, 0, 0], "degrees": 3}}, r"constraints\[0\]\.transform\.rotate\.axis: must not be zero"),
        ({"rotate": {"degrees": 3}}, r"constraints\[0\]\.transform\.rotate\.axis: is required"),
        ({"spin": 3}, r"constraints\[0\]\.transform: unknown key 'spin'"),
        ({"translate": [1, 2]}, r"constraints\[0\]\.transform\.translate: expected a list of 3 numbers"),
        ("rotate", r"constraints\[0\]\.transform: expected an object"),
    ],
)
def test_spec_errors_name_the_path(transform, message):
    entry = {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "transform": transform}
    with pytest.raises(SpecError, match=message):
        parse_constraints({"constraints": [entry]})


def test_offset_stays_required_without_a_transform():
    with pytest.raises(SpecError, match=r"constraints\[0\]\.offset: is required"):
        parse_constraints({"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1.0}]})


def test_schema_accepts_transforms():
    jsonschema = pytest.importorskip("jsonschema")
    v = jsonschema.Draft202012Validator(md.schema())
    v.validate({"constraints": ENTRIES})
    bad = {"constraints": [dict(ROTATE, transform={"rotate": {"degrees": 3}})]}
    assert not v.is_valid(bad)


def test_fold_warning_names_the_transform():
    entry = dict(ROTATE, plateau=0.0, radius=0.2, transform={"rotate": {"axis": [0, 0, 1], "degrees": 170}})
    with pytest.warns(md.FoldWarning, match=r"constraints\[0\] \(point\): \|T\(P\) - P\| x max slope"):
        md.Deformer.from_spec({"constraints": [entry]})


def test_keyed_transform_leaves(rng):
    entry = dict(ROTATE)
    entry["transform"] = dict(ROTATE["transform"], rotate={"axis": [0, 0, 1], "degrees": {"keys": [[0, 0], [1, 90]]}})
    spec = {"constraints": [entry]}
    half = spec_at(spec, 0.5)
    assert half["constraints"][0]["transform"]["rotate"]["degrees"] == pytest.approx(45)
    P = rng.uniform(-1, 1, (100, 3))
    np.testing.assert_allclose(deformer(*half["constraints"])(P), P + reference_displacement(half, P), atol=1e-12)


# -- the MeshLab script --------------------------------------------------------------------------
@pytest.mark.meshlab
def test_mlx_matches_the_deformer(cow_obj, tmp_path):
    pymeshlab = pytest.importorskip("pymeshlab")
    from metadeform import mlx

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(cow_obj))
    V = ms.current_mesh().vertex_matrix().copy()
    lo, hi = V.min(axis=0), V.max(axis=0)
    c, ext = (lo + hi) / 2, float((hi - lo).max())
    spec = {
        "constraints": [
            {
                "kind": "point",
                "center": c.tolist(),
                "radius": 0.4 * ext,
                "plateau": 0.1 * ext,
                "transform": {"rotate": {"axis": [0, 1, 0], "degrees": 25}, "scale": [1.1, 1, 0.9]},
            },
            {
                "kind": "segment",
                "start": (c - [0.3 * ext, 0, 0]).tolist(),
                "end": (c + [0.3 * ext, 0, 0]).tolist(),
                "radius": 0.3 * ext,
                "offset": [0, 0.01, 0],
                "transform": {"twist": {"degrees": 40}, "translate": [0.01, 0, 0]},
            },
            {"kind": "point", "center": lo.tolist(), "radius": 0.3 * ext, "offset": [0.02, 0, 0]},
        ]
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)
        script = mlx.write_mlx(spec, tmp_path / "t.mlx")
    ms.load_filter_script(str(script))
    ms.apply_filter_script()
    native = deformer(*spec["constraints"])(V)
    assert np.abs(native - V).max() > 1e-2
    np.testing.assert_allclose(ms.current_mesh().vertex_matrix(), native, atol=1e-9)


def test_mlx_refuses_a_polyline_twist():
    from metadeform import mlx

    warnings.simplefilter("ignore", MetadeformWarning)
    with pytest.raises(
        SpecError, match=r"constraints\[0\]\.transform\.twist: a MeshLab filter script can twist a segment"
    ):
        mlx.mlx_passes({"constraints": [TWIST_POLYLINE]})


@pytest.mark.slow
def test_deform_volume_sees_the_transform():
    from meshes import icosphere

    from metadeform import vdb

    V, F = icosphere(3)
    g = vdb.bake_mesh(V, F, radius=0.3, mode="volume", voxel_size=0.04, cache=False)
    # a plateau around the whole ball: the ball is scaled rigidly by 1.25 about its centre
    c = md.Point(center=[0, 0, 0], radius=3.0, plateau=1.5, transform={"scale": 1.25})
    out, rep = vdb.deform_grid(g, md.Deformer([c]))
    assert rep["folded"] == 0
    # the surface is where the scaled sphere is (to a fraction of a voxel)
    assert np.abs(out.sample(1.25 * V)).max() < 0.02
