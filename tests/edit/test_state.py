"""The editor's state: every change checked as ``metadeform validate`` checks it (the same
message), undo and redo (a drag or the keystrokes into one field are one step), every kind the
panel adds valid, saving validated, atomic and only to the path given."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metadeform import cli
from metadeform.deformer import Deformer
from metadeform.edit.state import ADD_KINDS, EditorState, new_entry, parse_value

POINT = {"kind": "point", "center": [0.0, 0.0, 0.0], "radius": 0.5, "offset": [0.0, 0.0, 0.1]}


def _cli_message(tmp_path, doc) -> str:
    """What ``metadeform validate`` prints for a spec, less ``metadeform: error: ``."""
    path = tmp_path / "cli.json"
    path.write_text(json.dumps(doc))
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = cli.main(["validate", str(path)])
    assert rc == 2
    line = err.getvalue().strip()
    assert line.startswith("metadeform: error: "), line
    return line[len("metadeform: error: ") :]


@pytest.mark.parametrize(
    "key, text",
    [
        ("radius", "-1"),
        ("radius", "abc"),
        ("offset", "[0, 0"),
        ("plateau", "0.7"),
        ("potential", "wyvil"),
        ("metric", '{"p": 0.5}'),
        ("center", "[1, 2]"),
    ],
)
def test_a_refused_value_has_the_message_of_validate(tmp_path, key, text):
    state = EditorState({"constraints": [POINT]})
    before = state.doc
    message = state.set_field(0, key, parse_value(text))
    bad = {"constraints": [dict(POINT, **{key: parse_value(text)})]}
    assert message == _cli_message(tmp_path, bad)
    assert state.doc == before and not state.can_undo


def test_the_core_checks_geometry_too(tmp_path):
    state = EditorState(
        {"constraints": [dict(kind="segment", start=[0, 0, 0], end=[1, 0, 0], radius=0.5, offset=[0, 0, 0.1])]}
    )
    message = state.set_field(0, "end", [0, 0, 0])
    assert message == _cli_message(tmp_path, {"constraints": [dict(state.doc["constraints"][0], end=[0, 0, 0])]})


def test_undo_redo_and_gestures():
    state = EditorState({"constraints": [POINT]})
    for r in (0.4, 0.41, 0.412):  # keystrokes into one field: one step
        assert state.set_field(0, "radius", r, tag="field:0:radius") is None
    assert state.set_field(0, "offset", [0, 0, 0.2], tag="field:0:offset") is None
    assert state.entry(0)["radius"] == 0.412
    assert state.undo() and state.entry(0)["offset"] == [0, 0, 0.1] and state.entry(0)["radius"] == 0.412
    assert state.undo() and state.entry(0)["radius"] == 0.5
    assert not state.undo()
    assert state.redo() and state.entry(0)["radius"] == 0.412
    state.end_gesture()
    assert state.set_field(0, "radius", 0.3, tag="field:0:radius") is None  # a new gesture: a new step
    assert state.undo() and state.entry(0)["radius"] == 0.412
    assert state.redo() and not state.redo()


def test_rows_of_a_position_list_are_fields():
    state = EditorState()
    assert state.add(new_entry("polygon", [0, 0, 0], 0.5)) is None
    message = state.set_field(0, "vertices[2]", [0.3, 0.3, 0.1])
    assert message == "constraints[0] (polygon): vertices are not coplanar"
    assert state.set_field(0, "vertices[2]", [0.3, 0.3, 0.0]) is None
    assert state.entry(0)["vertices"][2] == [0.3, 0.3, 0.0]
    assert state.remove(0) is None and len(state) == 0


@settings(max_examples=30, deadline=None)
@given(
    kind=st.sampled_from(ADD_KINDS),
    at=st.lists(st.floats(-1e5, 1e5), min_size=3, max_size=3),
    radius=st.floats(1e-2, 1e3),
    up=st.sampled_from([(0, 0, 1), (0, 1, 0), (1, 0, 0), (0, 0, -1), (1, 1, 1)]),
)
def test_every_new_constraint_is_valid_and_does_not_fold(kind, at, radius, up):
    import warnings

    entry = new_entry(kind, at, radius, up)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fold warning
        d = Deformer.from_spec({"constraints": [entry]})
    pts = np.asarray(at) + radius * np.random.default_rng(0).uniform(-1.5, 1.5, (500, 3))
    assert d.check(pts).ok


def test_keyed_specs_are_refused():
    keyed = {"constraints": [dict(POINT, radius={"keys": [[0, 0.5], [1, 0.6]]})]}
    with pytest.raises(Exception, match="keyed"):
        EditorState(keyed)


def test_save_is_validated_atomic_and_keeps_relative_paths(tmp_path):
    pts = tmp_path / "specs" / "fragment.npy"
    pts.parent.mkdir()
    np.save(pts, np.random.default_rng(0).random((50, 3)))
    spec = tmp_path / "specs" / "spec.json"
    spec.write_text(
        json.dumps(
            {"constraints": [POINT, {"kind": "points", "path": "fragment.npy", "radius": 0.1, "offset": [0, 0, 0.01]}]}
        )
    )
    state = EditorState(spec)
    assert state.set_field(0, "radius", 0.25) is None
    out = tmp_path / "elsewhere" / "out.json"
    out.parent.mkdir()
    assert state.save(out) == str(out)
    saved = json.loads(out.read_text())
    assert saved["constraints"][1]["path"] == os.path.join("..", "specs", "fragment.npy")
    assert saved["constraints"][0]["radius"] == 0.25
    probe = np.random.default_rng(1).random((200, 3))
    assert np.array_equal(Deformer.from_spec(out)(probe), state.built.deformer(probe))
    assert sorted(os.listdir(out.parent)) == ["out.json"]  # no temporary file left
    assert state.save(spec) == str(spec) and json.loads(spec.read_text())["constraints"][1]["path"] == "fragment.npy"
