"""metadeform.io.obj: vertices, vertex colors, normals and faces; every other line is kept."""

from __future__ import annotations

import re

import numpy as np
import pytest
from io_files import OBJ, bits_equal

from metadeform import io as mio
from metadeform.errors import FormatError, InputError


def test_obj_round_trip_keeps_everything(tmp_path):
    src = tmp_path / "t.obj"
    src.write_bytes(OBJ.encode())
    g = mio.read(src)
    assert g.format == "obj" and g.points.dtype == np.float64
    assert np.array_equal(g.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    assert np.array_equal(g.normals, np.tile([0.0, 0, 1], (4, 1)))
    assert np.array_equal(g.faces, [[0, 1, 2], [1, 3, 2], [1, 3, 2]])
    out = tmp_path / "o.obj"
    mio.write(g, out)
    assert out.read_bytes() == OBJ.encode()
    new = g.points.copy()
    new[3] = [2.0, 1 / 7, 0.0]
    normals = g.normals.copy()
    normals[0] = [0.0, 1.0, 0.0]
    mio.write(g.with_points(new, normals), out)
    expected = OBJ.replace("v 1.000000 1.000000 0.000000 0.5", f"v 2.0 {1 / 7!r} 0.000000 0.5").replace(
        "vn 0 0 1\n", "vn 0 1.0 0.0\n", 1
    )
    assert out.read_text() == expected
    g2 = mio.read(out)
    assert bits_equal(g2.points, new) and bits_equal(g2.normals, normals)


def test_obj_normals_only_when_one_to_one(tmp_path):
    shared = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 -1\nvn 1 0 0\nf 1//2 2//1 3//3\n"
    path = tmp_path / "n.obj"
    path.write_text(shared)
    assert mio.read(path).normals is None
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n")
    g = mio.read(path)
    assert g.normals is None
    with pytest.raises(InputError, match="new_normals: .*no per-vertex normals"):
        g.with_points(g.points, g.points)
    path.write_text("v 0 0 0\nvn 0 0 1\nv 1 0 0\nvn 0 1 0\n")  # a point cloud with normals
    assert np.array_equal(mio.read(path).normals, [[0, 0, 1], [0, 1, 0]])


def test_obj_quads_and_vertex_colors(tmp_path):
    text = "v 0 0 0 255 0 0\nv 1 0 0 0 255 0\nv 1 1 0 0 0 255\nv 0 1 0 9 9 9\nf 1 2 3 4\n"
    path = tmp_path / "q.obj"
    path.write_text(text)
    g = mio.read(path)
    assert g.faces is None and g.normals is None
    mio.write(g.with_points(g.points * 2), path)
    assert path.read_text() == ("v 0 0 0 255 0 0\nv 2.0 0 0 0 255 0\nv 2.0 2.0 0 0 0 255\nv 0 2.0 0 9 9 9\nf 1 2 3 4\n")


def test_broken_obj(tmp_path):
    cases = [
        (
            "v 0 0 0\nv 1 0\n",
            r"line 2: 'v' needs 3 coordinates \(x y z, with w: 4 numbers, with r g b \[a\]: 6 or 7\), got 2",
        ),
        ("v 0 0 0\nv 1 2 3 4 5\n", r"line 2: 'v' needs 3 coordinates .*, got 5$"),
        ("v 0 0 0\nv 1 2 3 0.5 0.5 x\n", r"line 2: 'v' value 'x' is not a number$"),
        ("v 0 0 0\nvn 1 2 3 4\n", r"line 2: 'vn' needs 3 coordinates, got 4$"),
        ("# made \x01by\nv 0 0 0\n", r"line 1: a control byte \(0x01\) at byte 7: not a text OBJ file$"),
        ("v 0 0 0\nv 1 x 0\n", r"line 2: 'v' coordinate 2 is not a number: 'x'"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", r"line 4: face refers to vertex 4, but the file has 3"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", r"line 4: invalid vertex index '0'"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 a/1\n", r"line 4: invalid vertex index in face corner 'a/1'"),
    ]
    for i, (text, pattern) in enumerate(cases):
        path = tmp_path / f"bad{i}.obj"
        path.write_text(text)
        with pytest.raises(FormatError, match=pattern):
            mio.read(path)


def test_shared_vn_are_carried_through_the_corners_that_use_them(tmp_path):
    # a flat quad with one face normal shared by its 4 corners (vn count != v count)
    import metadeform as md
    from metadeform.process import deform_file

    src = tmp_path / "quad.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\nf 1//1 2//1 3//1\nf 1//1 3//1 4//1\n")
    g = mio.read(src)
    assert g.normals is None and g.loose_normals is not None
    np.testing.assert_allclose(g.loose_normals[0], [[0.5, 0.5, 0]])
    spec = {"constraints": [{"kind": "point", "center": [0.7, 0.5, 0], "radius": 1.0, "offset": [0, 0, 0.2]}]}
    d = md.Deformer.from_spec(spec)
    deform_file(d, src, tmp_path / "out.obj")
    back = mio.read(tmp_path / "out.obj")
    expected = d.transform_normals(g.loose_normals[0], g.loose_normals[1])
    np.testing.assert_allclose(back.loose_normals[1], expected, rtol=1e-15)
    assert not np.allclose(expected, [[0, 0, 1]])  # the bump tilts it
    text = (tmp_path / "out.obj").read_text()
    assert "vt 0 0" in text and "f 1//1 2//1 3//1" in text  # everything else as it was
    with pytest.raises(md.FormatError, match="cannot hold OBJ vn normals shared by face corners"):
        mio.write(back, tmp_path / "out.ply")


# ------------------------------------------------------------------ checks against the bytes
OBJ_FULL = (
    "# cube corner\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nvn 0 1 0\n"
    "usemtl red\nf 1/1/1 2/2/1 3/3/1\nf 1/1/2 4/2/2 2/3/2\nf 1//1 3//1 4//1\nf 2/1 3/2 4/3\n"
)


def refused(path, pattern):
    """One line naming the file and the line, from io.read and from deform_file (nothing written)."""
    from metadeform.process import deform_file

    with pytest.raises(FormatError) as info:
        mio.read(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    assert re.search(pattern, msg[len(str(path)) + 2 :]), msg
    out = path.with_name("out.obj")
    spec = {"constraints": [{"kind": "point", "center": [0.0, 0, 0], "radius": 5.0, "offset": [0, 0, 0.5]}]}
    with pytest.raises(FormatError, match=re.escape(msg)):
        deform_file(spec, path, out)
    assert not out.exists()


def test_every_cut_inside_a_face_line_is_refused(tmp_path):
    path = tmp_path / "cut.obj"
    path.write_text(OBJ_FULL)
    assert mio.read(path).faces.shape == (4, 3)
    data = OBJ_FULL.encode()
    for start in [i + 1 for i in range(len(data)) if data[i : i + 3] == b"\nf "]:
        end = data.index(b"\n", start)
        for cut in range(start + 1, end):  # inside the line: never a face, and never silently dropped
            path.write_bytes(data[:cut])
            line = data[:cut].count(b"\n") + 1
            with pytest.raises(FormatError, match=rf"^{re.escape(str(path))}: line {line}: "):
                mio.read(path)
        path.write_bytes(data[:end])  # the whole line, without its newline: a face
        assert len(mio.read(path).faces) == data[:end].count(b"\nf ")


def test_a_cut_face_and_the_last_line(tmp_path):
    path = tmp_path / "t.obj"
    head = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    cases = [
        (head + "f 1 2 3\nf 306", r"^line 5: 'f' needs at least 3 vertices, got 1$"),
        (head + "f 1 2", r"^line 4: 'f' needs at least 3 vertices, got 2$"),
        (head + "f 1/1/1 2/2/1 3/3/", r"^line 4: face corner '3/3/' is cut \(expected v, v/vt, v//vn or v/vt/vn\)$"),
        (head + "f 1//1 2//1 3/", r"^line 4: face corner '3/' is cut"),
        (head + "f 1//1 2//1 3//", r"^line 4: face corner '3//' is cut"),
        (head + "f 1/1/1 2/2/1 3/3", r"^line 4: face corners '1/1/1' and '3/3' differ in form"),
        (
            head + "usem",
            r"^line 4: the file ends inside a line \('usem' is no OBJ statement, and no newline follows\)$",
        ),
        (head + "v 1 2", r"^line 4: 'v' needs 3 coordinates .*, got 2$"),
        (head + "vt", r"^line 4: 'vt' needs 1 to 3 coordinates, got 0$"),
        (head + "vt 0.5 x\n", r"^line 4: 'vt' coordinate is not a number: 'x'$"),
    ]
    for text, pattern in cases:
        path.write_text(text)
        refused(path, pattern)
    for text in (head + "f 1 2 3", head + "usemtl red", head + "# a comment", head + "f 1 2 3\n\n  "):
        path.write_text(text)
        mio.read(path)  # a whole last line, a newline or not


def test_indices_are_resolved_and_checked(tmp_path):
    path = tmp_path / "i.obj"
    head = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
    path.write_text(head + "f -3/-1/-1 -2/1/1 -1/-1/1\n")
    assert np.array_equal(mio.read(path).faces, [[0, 1, 2]])  # negative: counted back from the line
    cases = [
        ("f 1 2 4\n", r"^line 6: face refers to vertex 4, but the file has 3 vertices$"),
        ("f 1 2 -4\n", r"^line 6: face refers to vertex -4 \(counted back\), but 3 vertices come before it$"),
        ("f 1/1 2/2 3/1\n", r"^line 6: face refers to texture coordinate 2, but the file has 1 texture coordinates$"),
        ("f 1/-2 2/1 3/1\n", r"^line 6: face refers to texture coordinate -2 \(counted back\), but 1 texture"),
        ("f 1//1 2//2 3//1\n", r"^line 6: face refers to normal 2, but the file has 1 normals$"),
        ("f 1//-2 2//1 3//1\n", r"^line 6: face refers to normal -2 \(counted back\), but 1 normals come before it$"),
        ("f 1/x 2/1 3/1\n", r"^line 6: invalid texture coordinate index in face corner '1/x'$"),
    ]
    for face, pattern in cases:
        path.write_text(head + face)
        refused(path, pattern)
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//1 2//1 3//1\n")  # normals named, none in the file
    refused(path, r"^line 4: face refers to normal 1, but the file has 0 normals$")
    path.write_text("v 0 0 0\nf 1 3 -2\nv 1 0 0\nv 0 1 0\n")  # counted back from line 2: one vertex there
    refused(path, r"^line 2: face refers to vertex -2 \(counted back\), but 1 vertices come before it$")


def test_deform_of_a_cut_obj_is_one_line_exit_2(tmp_path, capsys):
    import json

    from metadeform.cli import main

    spec = tmp_path / "s.json"
    spec.write_text(
        json.dumps({"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 2.0, "offset": [0, 0, 1]}]})
    )
    src = tmp_path / "cut.obj"
    src.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 3")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["deform", str(spec), str(src), "-o", str(tmp_path / "out.obj")]) == 2
    err = capsys.readouterr().err
    assert err == f"metadeform: error: {src}: line 5: 'f' needs at least 3 vertices, got 1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == before
