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


# -- bounded specs: size, nesting, keys given twice, the parser by name and content ----------------


def test_a_spec_over_the_size_limit_is_refused_by_its_size(tmp_path, monkeypatch):
    big = tmp_path / "big.json"
    with open(big, "wb") as f:  # a sparse file of 64 MiB + 1 byte: refused before it is read
        f.truncate(md.spec.MAX_SPEC_SIZE + 1)
    read = []
    monkeypatch.setattr(md.spec, "_parse", lambda *a: read.append(a))
    with pytest.raises(md.FormatError) as e:
        md.load_spec(big)
    assert (
        str(e.value)
        == (
            f"{big}: the spec file is 67108865 bytes (64 MiB), over the limit of 67108864 bytes (64 MiB) "
            "(set METADEFORM_MAX_SPEC_SIZE to read larger specs)"
        )
        and not read
    )
    small = tmp_path / "small.json"
    small.write_text(json.dumps(one()))
    with pytest.raises(md.FormatError, match=r"small\.json: the spec file is \d+ bytes, over the limit of 10 bytes"):
        md.load_spec(small, max_size=10)
    monkeypatch.setenv("METADEFORM_MAX_SPEC_SIZE", "20")
    with pytest.raises(md.FormatError, match=r"over the limit of 20 bytes \(set METADEFORM_MAX_SPEC_SIZE"):
        md.load_spec(small)


@pytest.mark.parametrize(
    "value, size",
    [("", 64 << 20), ("200M", 200 << 20), ("1G", 1 << 30), ("1.5k", 1536), ("100000000", 10**8), ("2 GiB", 2 << 30)],
)
def test_the_size_limit_from_the_environment(monkeypatch, value, size):
    monkeypatch.setenv("METADEFORM_MAX_SPEC_SIZE", value)
    assert md.spec.max_spec_size() == size


@pytest.mark.parametrize("value", ["lots", "-5", "0", "12X"])
def test_a_bad_size_limit_is_named(monkeypatch, tmp_path, value):
    monkeypatch.setenv("METADEFORM_MAX_SPEC_SIZE", value)
    (tmp_path / "s.json").write_text(json.dumps(one()))
    with pytest.raises(md.InputError, match=rf"^METADEFORM_MAX_SPEC_SIZE: expected a size in bytes.*got '{value}'$"):
        md.load_spec(tmp_path / "s.json")


@pytest.mark.parametrize("name, text", [("deep.json", "[" * 100_000), ("deep.toml", "a = " + "[" * 100_000)])
def test_a_spec_nested_100000_deep_is_one_line(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    with pytest.raises(md.FormatError) as e:
        md.load_spec(tmp_path / name)
    line = " (line 1)" if name.endswith(".json") else ""  # (JSON: found by a scan before it is parsed)
    assert str(e.value) == f"{tmp_path / name}: nested more than 64 levels deep{line}"


def test_the_nesting_limit_is_64_levels(tmp_path):
    def nested(levels, open="[", close="]"):  # the spec itself is level 1
        return '{"constraints": ' + open * (levels - 1) + close * (levels - 1) + "}"

    (tmp_path / "ok.json").write_text(nested(64))
    assert md.load_spec(tmp_path / "ok.json")["constraints"] is not None
    (tmp_path / "over.json").write_text('{"description": "[[[[ in a \\"string\\" ]]",\n' + nested(65)[1:])
    with pytest.raises(md.FormatError, match=r"over\.json: nested more than 64 levels deep \(line 2\)$"):
        md.load_spec(tmp_path / "over.json")
    # brackets inside strings are not nesting
    (tmp_path / "text.json").write_text('{"description": "' + "[" * 100 + '", "constraints": []}')
    assert md.load_spec(tmp_path / "text.json")["description"] == "[" * 100
    # TOML: the same limit, found on the parsed document
    (tmp_path / "over.toml").write_text("a = " + "[" * 64 + "]" * 64 + "\n")
    with pytest.raises(md.FormatError, match=r"over\.toml: nested more than 64 levels deep \(at spec\.a\[0\]"):
        md.load_spec(tmp_path / "over.toml")


def test_keys_given_twice_are_refused_naming_key_and_place(tmp_path):
    cases = [
        ('{"constraints": [{"kind": "point", "radius": 1, "radius": 2}]}', "'radius' in constraints[0]"),
        ('{"constraints": [], "constraints": []}', "'constraints' in spec"),
        ('{"constraints": [{"kind": "point", "offset": {"keys": [], "keys": []}}]}', "'keys' in constraints[0].offset"),
        ('{"mask": {"a": 1, "a": 1}, "constraints": []}', "'a' in spec.mask"),
    ]
    for text, where in cases:
        (tmp_path / "twice.json").write_text(text)
        with pytest.raises(md.FormatError) as e:
            md.load_spec(tmp_path / "twice.json")
        assert str(e.value) == (
            f"{tmp_path / 'twice.json'}: duplicate key {where} (each key once per object; "
            "a JSON parser would keep only the last value)"
        )
    (tmp_path / "twice.toml").write_text('[[constraints]]\nkind = "point"\nradius = 1\nradius = 2\n')
    with pytest.raises(md.FormatError, match=r"twice\.toml: invalid TOML: duplicate key 'radius' at line 4"):
        md.load_spec(tmp_path / "twice.toml")


def test_json_errors_say_json(tmp_path):
    (tmp_path / "digits.json").write_text('{"constraints": [], "model": 1' + "0" * 5000 + "}")
    with pytest.raises(md.FormatError, match=r"digits\.json: invalid JSON: Exceeds the limit \(4300 digits\)"):
        md.load_spec(tmp_path / "digits.json")
    # a .toml file that holds JSON (its text starts with "{", which TOML never does) is read as JSON
    (tmp_path / "named.toml").write_text(json.dumps(one()))
    assert md.load_spec(tmp_path / "named.toml") == one()
    (tmp_path / "broken.toml").write_text('{"constraints": [,]}')
    with pytest.raises(md.FormatError, match=r"broken\.toml: invalid JSON at line 1 column 18: Expecting value"):
        md.load_spec(tmp_path / "broken.toml")


@pytest.mark.slow
def test_cli_bounded_specs_are_one_line_exit_2(tmp_path):
    import subprocess
    import sys

    (tmp_path / "deep.json").write_text("[" * 100_000)
    (tmp_path / "twice.json").write_text('{"constraints": [], "constraints": []}')
    (tmp_path / "ok.json").write_text(json.dumps(one()))
    for name, message in [
        ("deep.json", "deep.json: nested more than 64 levels deep"),
        ("twice.json", "twice.json: duplicate key 'constraints' in spec"),
        ("ok.json", "ok.json: the spec file is"),
    ]:
        env = dict(__import__("os").environ, METADEFORM_MAX_SPEC_SIZE="16")
        r = subprocess.run(
            [sys.executable, "-m", "metadeform", "validate", name],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=60,
            env=env if name == "ok.json" else None,
        )
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert r.stderr.startswith(f"metadeform: error: {message}")
