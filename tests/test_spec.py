"""Spec format: loading JSON/TOML, validation errors with their paths, the JSON Schema, the specs in data/."""

import json
import warnings

import numpy as np
import pytest

import metadeform as md


def one(**kw):
    c = {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.1]}
    c.update(kw)
    return {"constraints": [c]}


EVERY_KIND = {
    "constraints": [
        {"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 0.1], "metric": {"p": 3}},
        {
            "kind": "point",
            "center": [0, 0, 0],
            "radii": [1, 2, 3],
            "offset": [0, 0, 0.1],
            "plateau": 0.2,
            "rotation": [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
        },
        {
            "kind": "segment",
            "start": [0, 0, 0],
            "end": [1, 0, 0],
            "radius": 1,
            "offset": [0, 0, 0.1],
            "metric": "manhattan",
        },
        {
            "kind": "polyline",
            "points": [[0, 0, 0], [1, 0, 0], [1, 1, 0]],
            "radius": 1,
            "offset": [0, 0, 0.1],
            "metric": {"blend": 0.3},
        },
        {
            "kind": "bezier",
            "control_points": [[0, 0, 0], [1, 1, 0], [2, 0, 0]],
            "radius": 1,
            "offset": [0, 0, 0.1],
            "potential": {"bezier": [1, 0.8, 0.1, 0]},
        },
        {
            "kind": "polygon",
            "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
            "radius": 1,
            "offset": [0, 0, 0.1],
            "potential": "murakami",
            "plateau": 0.5,
        },
        {
            "kind": "triangle",
            "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
            "radius": 1,
            "offset": [0, 0, 0.1],
            "potential": "nishimura",
        },
        {
            "kind": "sphere",
            "center": [0, 0, 0],
            "sphere_radius": 0.5,
            "radius": 1,
            "offset": [0, 0, 0.1],
            "potential": "linear",
        },
        {
            "kind": "box",
            "center": [0, 0, 0],
            "half_extents": [1, 2, 3],
            "radius": 1,
            "offset": [0, 0, 0.1],
            "rotation": [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
        },
        {
            "kind": "capsule",
            "start": [0, 0, 0],
            "end": [0, 0, 1],
            "capsule_radius": 0.2,
            "radius": 1,
            "offset": [0, 0, 0.1],
        },
    ]
}


def test_every_kind_round_trips(rng):
    d = md.Deformer.from_spec(EVERY_KIND)
    assert [c.kind for c in d.constraints] == [c["kind"] for c in EVERY_KIND["constraints"]]
    again = md.Deformer.from_spec(d.to_spec())
    pts = rng.uniform(-1, 2, (500, 3))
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


# common fields, potentials, metrics and the spec itself (each kind's own fields:
# constraints/test_analytic.py)
@pytest.mark.parametrize(
    "spec, match",
    [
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
        (
            one(potential={"bezier": [0.9, 0.5, 0]}),
            r"constraints\[0\]\.potential\.bezier\[0\]: the first control value must be 1",
        ),
        (
            one(potential={"bezier": [1, 0.5, 0.1]}),
            r"constraints\[0\]\.potential\.bezier\[2\]: the last control value must be 0",
        ),
        (one(potential={"bezier": [1]}), r"constraints\[0\]\.potential\.bezier: needs 2 to 64 control values, got 1"),
        (one(potential={"bezier": [1, "x", 0]}), r"constraints\[0\]\.potential\.bezier\[1\]: expected a number"),
        (one(metric="taxicab"), r"constraints\[0\]\.metric: unknown metric 'taxicab'"),
        (one(metric={"p": 0.5}), r"constraints\[0\]\.metric\.p: must be >= 1, got 0.5"),
        (one(metric={"blend": 2}), r"constraints\[0\]\.metric\.blend: must be <= 1, got 2"),
        (
            {"constraints": [{"kind": "pointt", "center": [0, 0, 0]}]},
            r"constraints\[0\]\.kind: unknown kind 'pointt' \(did you mean 'point'\?\)",
        ),
        ({"constraints": [{"center": [0, 0, 0]}]}, r"constraints\[0\]\.kind: is required"),
        ({"constraints": [{"kind": {"point": 1}}]}, r"^constraints\[0\]\.kind: unknown kind \{'point': 1\}"),
        ({"constraints": [{"kind": ["point"]}]}, r"^constraints\[0\]\.kind: unknown kind \['point'\]"),
        (one(radius=10**400), r"^constraints\[0\]\.radius: must be finite, got 1000000"),
        (one(center=[0, 0, 10**400]), r"^constraints\[0\]\.center: must be finite, got \[0, 0, 1000"),
        ({"constraints": [5]}, r"constraints\[0\]: expected an object with a 'kind', got int"),
        ({"constraints": {}}, r"constraints: expected a list, got dict"),
        ({}, r"spec\.constraints: is required"),
        ({"constraints": [], "constrains": []}, r"spec: unknown key 'constrains' \(did you mean 'constraints'\?\)"),
        ([], r"spec: expected a dict or the path"),
    ],
)
def test_validation_errors_name_the_path(spec, match):
    with pytest.raises(md.SpecError, match=match):
        md.Deformer.from_spec(spec)


def test_error_in_later_constraint_names_its_index():
    spec = {"constraints": EVERY_KIND["constraints"][:2] + [dict(EVERY_KIND["constraints"][2], radius=-1)]}
    with pytest.raises(md.SpecError, match=r"^constraints\[2\]\.radius: must be > 0, got -1$"):
        md.Deformer.from_spec(spec)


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


@pytest.mark.parametrize(
    "spec",
    [
        one(radius=-1),
        one(radus=1),
        one(offset=[0, 0]),
        one(potential="gauss"),
        one(metric={"p": 0.5}),
        {
            "constraints": [
                {
                    "kind": "sphere",
                    "center": [0, 0, 0],
                    "sphere_radius": 1,
                    "radius": 1,
                    "offset": [0, 0, 1],
                    "metric": "manhattan",
                }
            ]
        },
    ],
)
def test_schema_rejects_what_validation_rejects(spec):
    assert not validator().is_valid(spec)


def test_data_specs_are_valid_and_do_not_fold(data_spec):
    """Each spec in data/ (the paper's experiments; the animations: test_demo.py) loads without a
    fold warning and, in JSON, is valid against the schema."""
    assert data_spec is not None, "data/ holds the paper's experiment specs"
    with warnings.catch_warnings():
        warnings.simplefilter("error", md.FoldWarning)
        d = md.Deformer.from_spec(data_spec)
    assert len(d) >= 1, data_spec
    if data_spec.suffix == ".json":
        validator().validate(json.loads(data_spec.read_text()))


def test_animation_frames(tmp_path):
    from metadeform.spec import animation_frames

    (tmp_path / "base.json").write_text(
        json.dumps(
            {"model": "cow", "constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 0]}]}
        )
    )
    anim = tmp_path / "a_animation.json"
    anim.write_text(json.dumps({"spec": "base.json", "constraint": 0, "offsets": [[0, 0, 0], [0, 0.1, 0]]}))
    frames = animation_frames(anim)
    assert [f["constraints"][0]["offset"] for f in frames] == [[0, 0, 0], [0, 0.1, 0]]
    assert frames[1]["model"] == "cow"
    for doc, match in [
        ({"spec": "base.json", "offsets": [[0, 0]]}, r"animation.offsets\[0\]: expected \[dx, dy, dz\]"),
        (
            {"spec": "base.json", "constraint": 3, "offsets": [[0, 0, 0]]},
            r"animation.constraint: expected an index 0..0",
        ),
        ({"offsets": [[0, 0, 0]]}, r"animation.spec: is required"),
        ({"spec": "base.json", "offsets": [], "speed": 2}, r"animation: unknown key 'speed'"),
    ]:
        anim.write_text(json.dumps(doc))
        with pytest.raises(md.SpecError, match=match):
            animation_frames(anim)


def test_translate_entry_and_entry_points():
    from metadeform.constraints import entry_points, translate_entry

    seg = {"kind": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 1, "offset": [0, 0, 1]}
    moved = translate_entry(seg, [0, 0, 1])
    assert moved["start"] == [0, 0, 1] and moved["end"] == [1, 0, 1] and seg["start"] == [0, 0, 0]
    poly = {"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}
    np.testing.assert_array_equal(entry_points(poly), poly["vertices"])
    box = {"kind": "box", "center": [1, 2, 3], "half_extents": [1, 1, 1], "rotation": np.eye(3).tolist()}
    assert translate_entry(box, [1, 0, 0])["half_extents"] == [1, 1, 1]  # sizes do not move
    assert entry_points({"kind": "mesh", "path": "x.obj"}).shape == (0, 3)
