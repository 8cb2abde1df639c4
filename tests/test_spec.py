"""Spec format: loading JSON/TOML, validation errors with their paths, the JSON Schema."""

import json
import pathlib

import numpy as np
import pytest

import metadeform as md

HERE = pathlib.Path(__file__).parent
DATA = HERE.parent / "data"


def one(**kw):
    c = {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.1]}
    c.update(kw)
    return {"constraints": [c]}


EVERY_KIND = {"constraints": [
    {"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 0.1], "metric": {"p": 3}},
    {"kind": "point", "center": [0, 0, 0], "radii": [1, 2, 3], "offset": [0, 0, 0.1], "plateau": 0.2,
     "rotation": [[0, -1, 0], [1, 0, 0], [0, 0, 1]]},
    {"kind": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 1, "offset": [0, 0, 0.1], "metric": "manhattan"},
    {"kind": "polyline", "points": [[0, 0, 0], [1, 0, 0], [1, 1, 0]], "radius": 1, "offset": [0, 0, 0.1],
     "metric": {"blend": 0.3}},
    {"kind": "bezier", "control_points": [[0, 0, 0], [1, 1, 0], [2, 0, 0]], "radius": 1, "offset": [0, 0, 0.1],
     "potential": {"bezier": [1, 0.8, 0.1, 0]}},
    {"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "radius": 1, "offset": [0, 0, 0.1],
     "potential": "murakami", "plateau": 0.5},
    {"kind": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "radius": 1, "offset": [0, 0, 0.1],
     "potential": "nishimura"},
    {"kind": "sphere", "center": [0, 0, 0], "sphere_radius": 0.5, "radius": 1, "offset": [0, 0, 0.1], "potential": "linear"},
    {"kind": "box", "center": [0, 0, 0], "half_extents": [1, 2, 3], "radius": 1, "offset": [0, 0, 0.1],
     "rotation": [[1, 0, 0], [0, 0, -1], [0, 1, 0]]},
    {"kind": "capsule", "start": [0, 0, 0], "end": [0, 0, 1], "capsule_radius": 0.2, "radius": 1, "offset": [0, 0, 0.1]},
]}


def test_every_kind_round_trips():
    d = md.Deformer.from_spec(EVERY_KIND)
    assert [c.kind for c in d.constraints] == [c["kind"] for c in EVERY_KIND["constraints"]]
    again = md.Deformer.from_spec(d.to_spec())
    pts = np.random.default_rng(0).uniform(-1, 2, (500, 3))
    np.testing.assert_array_equal(again(pts), d(pts))
    assert again.constraints == d.constraints


def test_json_and_toml_files(tmp_path):
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(EVERY_KIND))
    t = tmp_path / "spec.toml"
    t.write_text("""
description = "a segment and a Bezier potential"
[[constraints]]
kind = "segment"
start = [0, 0, 0]
end = [1, 0, 0]
radius = 0.5
offset = [0, 0, 0.1]
potential = { bezier = [1, 1, 0, 0] }
metric = { p = 4 }
""")
    assert len(md.Deformer.from_spec(p)) == 10
    d = md.Deformer.from_spec(str(t))
    assert d.constraints[0].potential.control_values == (1, 1, 0, 0)
    assert d.constraints[0].metric.to_spec() == {"p": 4.0}


@pytest.mark.parametrize("spec, match", [
    (one(radius=-1), r"^constraints\[0\]\.radius: must be > 0, got -1$"),
    (one(radius=0), r"constraints\[0\]\.radius: must be > 0, got 0"),
    (one(radius="big"), r"constraints\[0\]\.radius: expected a number, got 'big'"),
    (one(radius=float("nan")), r"constraints\[0\]\.radius: must be finite"),
    (one(radus=1), r"constraints\[0\]: unknown key 'radus' for kind 'point' \(did you mean 'radius'\?\)"),
    (one(offset=[0, 0]), r"constraints\[0\]\.offset: expected a list of 3 numbers, got \[0, 0\]"),
    (one(offset=None), r"constraints\[0\]\.offset: is required"),
    (one(center="origin"), r"constraints\[0\]\.center: expected a list of 3 numbers"),
    (one(plateau=1.0), r"constraints\[0\]\.plateau: must be < radius \(1\), got 1"),
    (one(plateau=-0.1), r"constraints\[0\]\.plateau: must be >= 0"),
    (one(potential="gauss"), r"constraints\[0\]\.potential: unknown potential 'gauss'"),
    (one(potential={"bezier": [0.9, 0.5, 0]}), r"constraints\[0\]\.potential\.bezier\[0\]: the first control value must be 1"),
    (one(potential={"bezier": [1, 0.5, 0.1]}), r"constraints\[0\]\.potential\.bezier\[2\]: the last control value must be 0"),
    (one(potential={"bezier": [1]}), r"constraints\[0\]\.potential\.bezier: needs 2 to 64 control values, got 1"),
    (one(potential={"bezier": [1, "x", 0]}), r"constraints\[0\]\.potential\.bezier\[1\]: expected a number"),
    (one(metric="taxicab"), r"constraints\[0\]\.metric: unknown metric 'taxicab'"),
    (one(metric={"p": 0.5}), r"constraints\[0\]\.metric\.p: must be >= 1, got 0.5"),
    (one(metric={"blend": 2}), r"constraints\[0\]\.metric\.blend: must be <= 1, got 2"),
    (one(radii=[1, 1, 1]), r"constraints\[0\]: give either 'radius' or 'radii', not both"),
    (one(rotation=np.eye(3).tolist()), r"constraints\[0\]\.rotation: only allowed with 'radii'"),
    ({"constraints": [{"kind": "point", "center": [0, 0, 0], "radii": [1, 0, 1], "offset": [0, 0, 1]}]},
     r"constraints\[0\]\.radii: each must be > 0"),
    ({"constraints": [{"kind": "point", "center": [0, 0, 0], "radii": [1, 1, 1], "offset": [0, 0, 1],
                       "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}]}, r"constraints\[0\]\.rotation: must be a rotation"),
    ({"constraints": [{"kind": "box", "center": [0, 0, 0], "half_extents": [1, 1, 1], "radius": 1, "offset": [0, 0, 1],
                       "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}]}, r"constraints\[0\]\.rotation: must be a rotation, got a reflection"),
    ({"constraints": [{"kind": "sphere", "center": [0, 0, 0], "sphere_radius": 1, "radius": 1, "offset": [0, 0, 1],
                       "metric": "manhattan"}]}, r"constraints\[0\]\.metric: kind 'sphere' supports only the euclidean metric"),
    ({"constraints": [{"kind": "segment", "start": [0, 0, 0], "end": [0, 0, 0], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\] \(segment\): start and end must differ \(zero-length segment\)"),
    ({"constraints": [{"kind": "segment", "start": [0, 0, 0], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\]\.end: is required for kind 'segment'"),
    ({"constraints": [{"kind": "polyline", "points": [[0, 0, 0]], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\]\.points: needs at least 2 points, got 1"),
    ({"constraints": [{"kind": "polyline", "points": [[0, 0, 0], [1, 0, 0], [1, 0, 0]], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\] \(polyline\): points 1 and 2 coincide"),
    ({"constraints": [{"kind": "bezier", "control_points": [[0, 0, 0]], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\]\.control_points: needs at least 2 points, got 1"),
    ({"constraints": [{"kind": "bezier", "control_points": [[1, 1, 1]] * 3, "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\] \(bezier\): all control points coincide"),
    ({"constraints": [{"kind": "polygon", "vertices": [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]], "radius": 1,
                       "offset": [0, 0, 1]}]}, r"constraints\[0\] \(polygon\): vertices are collinear"),
    ({"constraints": [{"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 1]], "radius": 1,
                       "offset": [0, 0, 1]}]}, r"constraints\[0\] \(polygon\): vertices are not coplanar"),
    ({"constraints": [{"kind": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\] \(triangle\): vertices are collinear"),
    ({"constraints": [{"kind": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1, 0]], "radius": 1,
                       "offset": [0, 0, 1]}]}, r"constraints\[0\]\.vertices: expected 3 points, got 4"),
    ({"constraints": [{"kind": "sphere", "center": [0, 0, 0], "sphere_radius": -1, "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\]\.sphere_radius: must be >= 0, got -1"),
    ({"constraints": [{"kind": "box", "center": [0, 0, 0], "half_extents": [1, -1, 1], "radius": 1, "offset": [0, 0, 1]}]},
     r"constraints\[0\]\.half_extents: each must be >= 0"),
    ({"constraints": [{"kind": "capsule", "start": [0, 0, 0], "end": [0, 0, 0], "capsule_radius": 1, "radius": 1,
                       "offset": [0, 0, 1]}]}, r"constraints\[0\] \(capsule\): start and end must differ"),
    ({"constraints": [{"kind": "pointt", "center": [0, 0, 0]}]}, r"constraints\[0\]\.kind: unknown kind 'pointt' \(did you mean 'point'\?\)"),
    ({"constraints": [{"center": [0, 0, 0]}]}, r"constraints\[0\]\.kind: is required"),
    ({"constraints": [5]}, r"constraints\[0\]: expected an object with a 'kind', got int"),
    ({"constraints": {}}, r"constraints: expected a list, got dict"),
    ({}, r"spec\.constraints: is required"),
    ({"constraints": [], "constrains": []}, r"spec: unknown key 'constrains' \(did you mean 'constraints'\?\)"),
    ([], r"spec: expected a dict or the path"),
])
def test_validation_errors_name_the_path(spec, match):
    with pytest.raises(md.SpecError, match=match):
        md.Deformer.from_spec(spec)


def test_error_in_later_constraint_names_its_index():
    spec = {"constraints": EVERY_KIND["constraints"][:2] + [dict(EVERY_KIND["constraints"][2], radius=-1)]}
    with pytest.raises(md.SpecError, match=r"^constraints\[2\]\.radius: must be > 0, got -1$"):
        md.Deformer.from_spec(spec)


def test_api_errors_name_the_class():
    with pytest.raises(md.SpecError, match=r"^Segment\.radius: must be > 0, got -1$"):
        md.Segment(start=[0, 0, 0], end=[1, 0, 0], radius=-1, offset=[0, 0, 1])
    with pytest.raises(md.SpecError, match=r"^Point\.center: is required$"):
        md.Point(radius=1, offset=[0, 0, 1])


def test_broken_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"constraints": [ {"kind": "point",, } ]}')
    with pytest.raises(md.FormatError, match=r"bad\.json: invalid JSON at line 1 column \d+"):
        md.Deformer.from_spec(bad)
    badt = tmp_path / "bad.toml"
    badt.write_text("[[constraints]\nkind = ")
    with pytest.raises(md.FormatError, match=r"bad\.toml: invalid TOML"):
        md.Deformer.from_spec(badt)
    with pytest.raises(md.FormatError, match=r"missing\.json: cannot read spec file"):
        md.Deformer.from_spec(tmp_path / "missing.json")
    with pytest.raises(md.FormatError, match=r"spec\.yaml: spec files must end in \.json or \.toml"):
        md.Deformer.from_spec(tmp_path / "spec.yaml")
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(md.FormatError, match=r"bin\.json: not a text file"):
        md.Deformer.from_spec(binary)
    arr = tmp_path / "list.json"
    arr.write_text("[1, 2]")
    with pytest.raises(md.SpecError, match=r"list\.json: the spec must be an object"):
        md.Deformer.from_spec(arr)


# -- JSON Schema ------------------------------------------------------------------------------------
jsonschema = pytest.importorskip("jsonschema")


def validator():
    return jsonschema.Draft202012Validator(md.schema())


def test_schema_is_valid_and_accepts_every_kind():
    jsonschema.Draft202012Validator.check_schema(md.schema())
    validator().validate(EVERY_KIND)


def test_schema_keys_match_the_classes():
    """schema.json and constraints.py describe the same keys, kind by kind."""
    s = md.schema()
    common = set(s["$defs"]["common"]["properties"])
    for kind, cls in md.constraints.KINDS.items() if hasattr(md, "constraints") else []:
        if kind not in s["$defs"]["kinds"]:
            continue
        entry = s["$defs"]["kinds"][kind]
        assert set(entry["properties"]) | common == set(cls.spec_keys()), kind
    from metadeform.constraints import KINDS
    assert set(s["$defs"]["constraint"]["properties"]["kind"]["enum"]) == set(KINDS)


@pytest.mark.parametrize("spec", [one(radius=-1), one(radus=1), one(offset=[0, 0]), one(potential="gauss"),
                                  one(metric={"p": 0.5}), {"constraints": [{"kind": "sphere", "center": [0, 0, 0], "sphere_radius": 1,
                                                           "radius": 1, "offset": [0, 0, 1], "metric": "manhattan"}]}])
def test_schema_rejects_what_validation_rejects(spec):
    assert not validator().is_valid(spec)


def test_data_specs_are_valid():
    specs = [p for p in sorted(DATA.glob("*.json")) + sorted(DATA.glob("*.toml"))
             if not p.stem.endswith("_animation")]  # animations name a spec and list offsets
    assert specs, "data/ holds the paper's experiment specs"
    for p in specs:
        d = md.Deformer.from_spec(p)
        assert len(d) >= 1, p
        if p.suffix == ".json":
            validator().validate(json.loads(p.read_text()))
