"""Keyed (animated) values of a spec (metadeform.spec): {"keys": [[t, value], ...], "interp": ...}."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import metadeform as md
from metadeform.spec import Keyed, frame_times, key_range, key_times, keyed_values, spec_at

POINT = {"kind": "point", "center": [0.0, 0.0, 0.0], "radius": 1.0, "offset": [0.0, 0.1, 0.0]}


def _spec(**fields):
    return {"constraints": [dict(POINT, **fields)]}


@given(
    st.lists(st.floats(-5, 5), min_size=2, max_size=6, unique=True),
    st.lists(st.floats(-3, 3), min_size=6, max_size=6),
    st.floats(-6, 6),
)
def test_linear_keys_are_numpys_interp(times, values, t):
    times = sorted(times)
    vals = values[: len(times)]
    k = Keyed({"keys": [[a, v] for a, v in zip(times, vals)]}, "x")
    assert k(t) == pytest.approx(float(np.interp(t, times, vals)), abs=1e-9)


def test_cubic_keys_pass_through_the_keys_and_are_smooth():
    keys = [[0.0, [0.0, 1.0]], [1.0, [2.0, 0.0]], [3.0, [1.0, 4.0]], [4.0, [0.5, 0.5]]]
    k = Keyed({"keys": keys, "interp": "cubic"}, "x")
    for t, v in keys:
        assert k(t) == pytest.approx(v, abs=1e-12)
    assert k(-1.0) == [0.0, 1.0] and k(9.0) == [0.5, 0.5]  # held outside the keys
    # C1 at an inner key: the one-sided slopes agree (Catmull-Rom tangent (v2 - v0) / (t2 - t0))
    h = 1e-6
    left = (np.array(k(3.0)) - np.array(k(3.0 - h))) / h
    right = (np.array(k(3.0 + h)) - np.array(k(3.0))) / h
    np.testing.assert_allclose(left, right, atol=1e-4)
    np.testing.assert_allclose(right, (np.array([0.5, 0.5]) - [2.0, 0.0]) / 3.0, atol=1e-4)
    # two keys: the cubic is the straight line
    two = Keyed({"keys": [[0, 0.0], [2, 4.0]], "interp": "cubic"}, "x")
    assert two(0.5) == pytest.approx(1.0)


def test_any_numeric_leaf_is_keyable_and_a_keyed_spec_is_used_at_its_first_key_time():
    spec = _spec(
        center=[0.0, {"keys": [[2, 0.5], [4, 1.0]]}, 0.0],
        radius={"keys": [[1, 0.8], [3, 1.2]]},
        offset={"keys": [[1, [0, 0, 0]], [3, [0, 0.2, 0]]], "interp": "cubic"},
        potential={"bezier": [1.0, {"keys": [[1, 0.6], [3, 0.3]]}, 0.0]},
        plateau={"keys": [[1, 0.0], [3, 0.1]]},
        metric={"blend": {"keys": [[1, 0.0], [3, 1.0]]}},
    )
    assert sorted(keyed_values(spec)) == [
        "constraints[0].center[1]",
        "constraints[0].metric.blend",
        "constraints[0].offset",
        "constraints[0].plateau",
        "constraints[0].potential.bezier[1]",
        "constraints[0].radius",
    ]
    assert key_range(spec) == (1.0, 4.0) and key_times(spec) == [1.0, 2.0, 3.0, 4.0]
    at2 = spec_at(spec, 2.0)["constraints"][0]
    assert at2["center"] == [0.0, 0.5, 0.0] and at2["radius"] == pytest.approx(1.0)
    assert at2["metric"] == {"blend": pytest.approx(0.5)} and at2["potential"]["bezier"][1] == pytest.approx(0.45)
    # Deformer.from_spec on a keyed spec: the spec at t0 (documented in the schema's "keyed")
    pts = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    np.testing.assert_array_equal(md.Deformer.from_spec(spec)(pts), md.Deformer.from_spec(spec_at(spec, 1.0))(pts))
    assert spec["constraints"][0]["radius"] == {"keys": [[1, 0.8], [3, 1.2]]}  # the input is not changed


def test_nested_objects_of_other_keys_are_keyable_too():
    # a whole list of vertices, and one vertex's coordinate, of a polygon
    verts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    moved = [[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]]
    spec = {
        "constraints": [
            {"kind": "polygon", "vertices": {"keys": [[0, verts], [1, moved]]}, "radius": 1.0, "offset": [0, 0, 0.1]}
        ]
    }
    assert spec_at(spec, 0.5)["constraints"][0]["vertices"][2] == [1, 1, 0.5]
    spec["constraints"][0]["vertices"] = [[0, 0, 0], [1, 0, 0], [1, 1, {"keys": [[0, 0.0], [1, 0.0]]}], [0, 1, 0]]
    assert md.Deformer.from_spec(spec).to_spec()["constraints"][0]["vertices"][2] == [1, 1, 0]


def test_a_transform_is_keyable_without_more_code():
    spec = _spec(
        offset=[0.0, 0.0, 0.0],
        transform={"pivot": [0, 0, 0], "rotate": {"axis": [0, 0, 1], "degrees": {"keys": [[0, 0.0], [1, 20.0]]}}},
    )
    assert spec_at(spec, 0.5)["constraints"][0]["transform"]["rotate"]["degrees"] == 10.0
    p = np.array([[0.3, 0.0, 0.0]])
    np.testing.assert_array_equal(md.Deformer.from_spec(spec)(p), p)  # t0: no rotation
    assert md.Deformer.from_spec(spec_at(spec, 1.0))(p)[0, 1] > 0  # t = 1: turned about z


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"kind": {"keys": [[0, 1]]}}, r"^constraints\[0\]\.kind: cannot be keyed"),
        (
            {"potential": {"keys": [[0, "wyvill"], [1, "linear"]]}},
            r"^constraints\[0\]\.potential\.keys\[0\]: a keyed value must be a number",
        ),
        (
            {"metric": {"keys": [[0, "euclidean"]]}},
            r"^constraints\[0\]\.metric\.keys\[0\]: a keyed value must be a number",
        ),
        ({"radius": {"keys": [[0, 1.0], [0, 2.0]]}}, r"^constraints\[0\]\.radius\.keys\[1\]: key times must increase"),
        ({"radius": {"keys": []}}, r"^constraints\[0\]\.radius\.keys: expected a non-empty list"),
        (
            {"radius": {"keys": [[0, 1.0]], "interp": "spline"}},
            r"^constraints\[0\]\.radius\.interp: expected one of linear, cubic",
        ),
        (
            {"radius": {"keys": [[0, 1.0]], "ease": 1}},
            r"^constraints\[0\]\.radius: unknown key 'ease' in a keyed value",
        ),
        (
            {"offset": {"keys": [[0, [0, 0, 0]], [1, [0, 0]]]}},
            r"^constraints\[0\]\.offset\.keys\[1\]: value of shape \[2\]",
        ),
        ({"radius": {"keys": [[0, True]]}}, r"^constraints\[0\]\.radius\.keys\[0\]: a keyed value must be a number"),
        ({"radius": {"keys": [[10**400, 1.0]]}}, r"^constraints\[0\]\.radius\.keys\[0\]: the time must be a finite"),
        (
            {"offset": {"keys": [[0, [0, [1], 0]]]}},
            r"^constraints\[0\]\.offset\.keys\[0\]: the value must be a number or nested lists of numbers of one",
        ),
        (
            {"radius": {"keys": [[0, 10**400]]}},
            r"^constraints\[0\]\.radius\.keys\[0\]: the value must be a number or nested lists .* float64's range",
        ),
        (
            {"radius": {"keys": [[0, 1.0], [1, -1.0]]}},
            r"^constraints\[0\]\.radius: must be > 0, got -1 \(in the spec at key time t = 1\)",
        ),
        ({"radiuss": {"keys": [[0, 1.0]]}}, r"^constraints\[0\]: unknown key 'radiuss'"),
    ],
)
def test_unkeyable_fields_and_bad_keys_name_the_spec_path(fields, message):
    with pytest.raises(md.SpecError, match=message):
        md.Deformer.from_spec(_spec(**fields))


def test_top_level_and_file_fields_cannot_be_keyed():
    with pytest.raises(md.SpecError, match=r"^spec\.model: cannot be keyed"):
        keyed_values({"model": {"keys": [[0, 1]]}, "constraints": []})
    entry = {"kind": "mesh", "path": {"keys": [[0, 1]]}, "radius": 1.0, "offset": [0, 0, 0]}
    with pytest.raises(md.SpecError, match=r"^constraints\[0\]\.path: cannot be keyed"):
        md.Deformer.from_spec({"constraints": [entry]})


def test_frame_times():
    spec = _spec(radius={"keys": [[0.5, 1.0], [2.5, 2.0]]})
    assert frame_times(spec, 5) == [0.5, 1.0, 1.5, 2.0, 2.5]
    assert frame_times(spec, 1) == [0.5]
    assert frame_times(_spec(), 3) == [0.0, 0.0, 0.0]
    with pytest.raises(md.SpecError, match="frames: expected an integer >= 1, got 0"):
        frame_times(spec, 0)


def test_schema_accepts_keyed_specs_and_rejects_bad_keys(data_dir):
    jsonschema = pytest.importorskip("jsonschema")
    v = jsonschema.Draft202012Validator(md.schema())
    for path in sorted(data_dir.glob("*_animation.json")):
        v.validate(json.loads(path.read_text()))
    v.validate(
        _spec(center=[0, {"keys": [[0, 1], [1, 2]], "interp": "cubic"}, 0], metric={"blend": {"keys": [[0, 0]]}})
    )
    v.validate(_spec(transform={"rotate": {"axis": [0, 0, 1], "degrees": {"keys": [[0, 0], [1, 90]]}}}))
    for bad in (
        _spec(radius={"keys": [[0, "big"]]}),
        _spec(radius={"keys": [[0, 1]], "interp": "spline"}),
        _spec(radius={"frames": [[0, 1]]}),
    ):
        assert not v.is_valid(bad), bad
