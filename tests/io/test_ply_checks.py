"""PLY files checked against their headers before anything is written: every element's count,
every list's length, face indices, the exact end of the data, whole-file (``io.read``) and
streamed (``io.open``, as ``metadeform deform`` reads a PLY) alike, one line each."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from io_files import FORMATS, header_len, make_mesh, ply_bytes

from metadeform import io as mio
from metadeform.cli import main
from metadeform.errors import FormatError
from metadeform.io import _ply_header
from metadeform.process import deform_file

SPEC = {"constraints": [{"kind": "point", "center": [0.0, 0, 0], "radius": 5.0, "offset": [0, 0, 0.5]}]}
BINARY = FORMATS[1:]
LIST_37 = "record 37 has a list 'vertex_indices' of 3 items"
#: bytes of a record of io_files' mesh: camera, vertex, face (3 corners and flags), edge
RECORD = {"camera": 16, "vertex": 39, "face": 17, "edge": 8}


def refused(path, pattern=None) -> str:
    """The one-line error of ``path``, the same whole-file, streamed and through deform_file
    (which writes nothing)."""
    with pytest.raises(FormatError) as whole:
        mio.read(path)
    with pytest.raises(FormatError) as streamed:
        with mio.open(path) as reader:
            for _ in reader.chunks(7):
                pass
    out = path.with_name("out" + path.suffix)
    with pytest.raises(FormatError) as deformed:
        deform_file(SPEC, path, out)
    assert not out.exists()
    msg = str(whole.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    assert str(streamed.value) == msg == str(deformed.value), (msg, str(streamed.value))
    if pattern is not None:
        assert re.search(pattern, msg[len(str(path)) + 2 :]), msg
    return msg[len(str(path)) + 2 :]


def accepted(path) -> None:
    mio.read(path)
    with mio.open(path) as reader:
        for _ in reader.chunks(7):
            pass


def cut_at(element, count, done, where, size, end=False, unit="byte") -> str:
    """The pattern of the message of a cut inside ``element``."""
    tail = rf"\({unit} {where} of {size}\)" + ("$" if end else "")
    return rf"^element '{element}' declares {count} records, the file ends after {done} {tail}"


def offsets(fmt, data, mesh) -> dict:
    """Byte offset of the start of each element's records, and of the end."""
    h = header_len(data)
    counts = {"camera": 1, "vertex": len(mesh["verts"]), "face": len(mesh["faces"]), "edge": len(mesh["edges"])}
    out, pos = {}, h
    if fmt == "ascii":
        ends = [h + i + 1 for i, b in enumerate(data[h:]) if b == 10]
        line = 0
        for name, count in counts.items():
            out[name] = pos
            line += count
            pos = ends[line - 1]
    else:
        for name, count in counts.items():
            out[name] = pos
            pos += count * RECORD[name]
    out["end"] = pos
    assert pos == len(data)
    return out


# ----------------------------------------------------------------------------------------- cuts
@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.seed(40)
def test_every_cut_of_the_data_is_refused(tmp_path, rng, fmt):
    mesh = make_mesh(rng, n=4)
    data = ply_bytes(fmt, mesh)
    path = tmp_path / "cut.ply"
    path.write_bytes(data)
    accepted(path)
    for cut in range(header_len(data) - 3, len(data)):
        path.write_bytes(data[:cut])
        with pytest.raises(FormatError) as whole:
            mio.read(path)
        with pytest.raises(FormatError) as streamed:
            with mio.open(path) as reader:
                for _ in reader.chunks(3):
                    pass
        for exc in (whole, streamed):
            msg = str(exc.value)
            assert msg.startswith(f"{path}: ") and "\n" not in msg, (cut, msg)


@pytest.mark.parametrize("fmt", BINARY)
@pytest.mark.seed(41)
def test_binary_cuts_at_each_boundary_name_the_element_and_the_records_found(tmp_path, rng, fmt):
    mesh = make_mesh(rng, n=40)
    data = ply_bytes(fmt, mesh)
    at = offsets(fmt, data, mesh)
    v, f, e = at["vertex"], at["face"], at["edge"]
    cases = [
        (at["camera"], cut_at("camera", 1, 0, v - 16, at["camera"], end=True)),
        (v, cut_at("vertex", 40, 0, v, v, end=True)),
        (v + 39 * 17 + 5, cut_at("vertex", 40, 17, v + 39 * 17, v + 39 * 17 + 5, end=True)),
        (f, cut_at("face", 80, 0, f, f, end=True)),
        (f + 17 * 37, cut_at("face", 80, 37, f + 17 * 37, f + 17 * 37, end=True)),
        (f + 17 * 37 + 1, cut_at("face", 80, 37, f + 17 * 37, f + 17 * 37 + 1) + f": {LIST_37}$"),
        (f + 17 * 37 + 9, cut_at("face", 80, 37, f + 17 * 37, f + 17 * 37 + 9)),
        (e, cut_at("edge", 20, 0, e, e, end=True)),
        (e + 8 * 11 + 3, cut_at("edge", 20, 11, e + 88, e + 91, end=True)),
        (len(data) - 1, cut_at("edge", 20, 19, len(data) - 8, len(data) - 1, end=True)),
    ]  # fmt: skip
    path = tmp_path / "cut.ply"
    for cut, pattern in cases:
        path.write_bytes(data[:cut])
        refused(path, pattern)


@pytest.mark.seed(42)
def test_ascii_cuts_at_each_boundary_name_the_element_and_the_records_found(tmp_path, rng):
    mesh = make_mesh(rng, n=40)
    data = ply_bytes("ascii", mesh)
    at = offsets("ascii", data, mesh)
    lines = data[: at["vertex"]].count(b"\n")  # the header and the camera line
    path = tmp_path / "cut.ply"
    face_line = data.index(b"\n", at["face"] + 1) + 1  # after the first face line
    n = lines
    cases = [
        (at["camera"], cut_at("camera", 1, 0, n - 1, n - 1, end=True, unit="line")),
        (at["vertex"], cut_at("vertex", 40, 0, n, n, end=True, unit="line")),
        (at["vertex"] + 5, cut_at("vertex", 40, 0, n, n + 1, end=True, unit="line")),
        (at["face"], cut_at("face", 80, 0, n + 40, n + 40, end=True, unit="line")),
        (face_line, cut_at("face", 80, 1, n + 41, n + 41, end=True, unit="line")),
        (face_line + 3, rf"^line {n + 42}: element 'face' record 1 has 2 values, expected \d+ \(do the element"),
        (at["edge"], cut_at("edge", 20, 0, n + 120, n + 120, end=True, unit="line")),
        (at["edge"] + 2, rf"^line {n + 121}: element 'edge' record 0 has 1 values, expected 2 \(do the element"),
        (len(data) - 1, rf"^the file ends inside its last line \(byte {len(data) - 1} of {len(data) - 1}, no newline"),
    ]
    for cut, pattern in cases:
        path.write_bytes(data[:cut])
        refused(path, pattern)


# ------------------------------------------------------------------------------ appended bytes
@pytest.mark.parametrize("fmt", BINARY)
@pytest.mark.parametrize("extra", [b"\n", b"\0", b"garbage!", bytes(17)])
@pytest.mark.seed(43)
def test_binary_bytes_after_the_last_element_are_refused(tmp_path, rng, fmt, extra):
    data = ply_bytes(fmt, make_mesh(rng, n=10))
    path = tmp_path / "extra.ply"
    path.write_bytes(data + extra)
    pattern = rf"^{len(extra)} unexpected bytes after element 'edge' \(byte {len(data)} of {len(data) + len(extra)}\)"
    refused(path, pattern)


@pytest.mark.seed(44)
def test_ascii_data_after_the_last_element_is_refused_whitespace_is_not(tmp_path, rng):
    data = ply_bytes("ascii", make_mesh(rng, n=10))
    path = tmp_path / "extra.ply"
    last = data.count(b"\n") + 1
    for extra, line in ((b"1 2\n", last), (b"garbage", last), (b"\n\n7\n", last + 2), (b"\0\n", last)):
        path.write_bytes(data + extra)
        refused(path, rf"^line {line}: unexpected data after the last element")
    for extra in (b"\n", b"  \r\n\t\n"):
        path.write_bytes(data + extra)
        accepted(path)


# -------------------------------------------------------------------------------- count edits
@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("element", ["camera", "vertex", "face", "edge"])
@pytest.mark.parametrize("delta", [-1, 1])
@pytest.mark.seed(45)
def test_a_count_edited_up_or_down_is_refused(tmp_path, rng, fmt, element, delta):
    mesh = make_mesh(rng, n=12)
    data = ply_bytes(fmt, mesh)
    count = {"camera": 1, "vertex": 12, "face": 24, "edge": 6}[element]
    edited = data.replace(f"element {element} {count}\n".encode(), f"element {element} {count + delta}\n".encode(), 1)
    assert edited != data
    path = tmp_path / "count.ply"
    path.write_bytes(edited)
    refused(path)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("element", ["vertex", "face", "edge"])
@pytest.mark.seed(46)
def test_a_count_of_a_trillion_is_refused_without_allocating(tmp_path, rng, fmt, element):
    mesh = make_mesh(rng, n=12)
    count = {"vertex": 12, "face": 24, "edge": 6}[element]
    declared = f"element {element} {count}\n".encode()
    data = ply_bytes(fmt, mesh).replace(declared, f"element {element} {10**12}\n".encode())
    path = tmp_path / "huge.ply"
    path.write_bytes(data)
    tracemalloc.start()
    try:
        msg = refused(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert f"element '{element}' declares 1000000000000 records, the file ends after" in msg or element != "vertex"
    assert peak < 64 << 20, peak


# ------------------------------------------------------------------------------- face indices
def _set_corner(fmt, data, mesh, face, corner, value):
    """The file with the vertex index of one face corner replaced (ascii: the token rewritten)."""
    at = offsets(fmt, data, mesh)
    if fmt == "ascii":
        lines = data[at["face"] :].split(b"\n")
        words = lines[face].split()
        words[1 + corner] = str(value).encode()
        lines[face] = b" ".join(words)
        return data[: at["face"]] + b"\n".join(lines)
    e = "<" if fmt == "binary_little_endian" else ">"
    pos = at["face"] + face * RECORD["face"] + 1 + 4 * corner
    return data[:pos] + np.array([value], e + "i4").tobytes() + data[pos + 4 :]


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("value", [40, 1000, -1])
@pytest.mark.seed(47)
def test_a_face_index_out_of_range_is_refused(tmp_path, rng, fmt, value):
    mesh = make_mesh(rng, n=40)
    data = ply_bytes(fmt, mesh)
    path = tmp_path / "index.ply"
    path.write_bytes(_set_corner(fmt, data, mesh, 57, 2, value))
    refused(path, rf"^element 'face' record 57 refers to vertex {value}, but there are 40 vertices$")
    path.write_bytes(_set_corner(fmt, data, mesh, 57, 2, 39))
    accepted(path)


# --------------------------------------------------------------------- text under a binary line
@pytest.mark.parametrize("fmt", BINARY)
@pytest.mark.seed(48)
def test_an_ascii_ply_whose_header_says_binary_is_refused(tmp_path, rng, fmt):
    data = ply_bytes("ascii", make_mesh(rng, n=10)).replace(b"format ascii 1.0", f"format {fmt} 1.0".encode())
    path = tmp_path / "text.ply"
    path.write_bytes(data)
    refused(path, rf"^the header says {fmt}, but the data after it is text \(an ASCII PLY\?\)$")


@pytest.mark.seed(49)
def test_a_binary_ply_whose_header_says_ascii_is_refused(tmp_path, rng):
    data = ply_bytes("binary_little_endian", make_mesh(rng, n=10))
    path = tmp_path / "bin.ply"
    path.write_bytes(data.replace(b"format binary_little_endian 1.0", b"format ascii 1.0"))
    with pytest.raises(FormatError, match=f"^{re.escape(str(path))}: "):
        mio.read(path)
    with pytest.raises(FormatError, match=f"^{re.escape(str(path))}: "):
        with mio.open(path) as reader:
            for _ in reader.chunks():
                pass


# ----------------------------------------------------------------------- variable-size records
def polygons(rng, n, sizes, fmt="binary_little_endian", flags=True, grid=0):
    """A binary PLY with polygons of the given corner counts (a face element with a uchar count,
    int corners and, with ``flags``, an int property after the list), then an edge element; its
    bytes and the face records' start offsets."""
    e = "<" if fmt == "binary_little_endian" else ">"
    pts = rng.standard_normal((n, 3)).astype(e + "f4")
    sizes = np.asarray(sizes)
    corners = [rng.integers(0, n, k) for k in sizes]
    records = [
        bytes([k]) + np.asarray(c, e + "i4").tobytes() + (np.array([i], e + "i4").tobytes() if flags else b"")
        for i, (k, c) in enumerate(zip(sizes, corners))
    ]
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {n}"] + [f"property float {k}" for k in "xyz"]
    lines += [f"element face {len(sizes)}", "property list uchar int vertex_indices"]
    lines += ["property int flags"] if flags else []
    lines += ["element edge 2", "property int vertex1", "property int vertex2", "end_header"]
    head = ("\n".join(lines) + "\n").encode() + pts.tobytes()
    starts = len(head) + np.cumsum([0] + [len(r) for r in records])
    data = head + b"".join(records) + np.array([0, 1, 1, 2], e + "i4").tobytes()
    return data, starts


@pytest.mark.parametrize("small_windows", [False, True])
@pytest.mark.seed(50)
def test_variable_polygons_are_walked_exactly(tmp_path, rng, monkeypatch, small_windows):
    if small_windows:  # windows refilled, lanes restarted, one record longer than a window
        monkeypatch.setattr(_ply_header, "WINDOW", 512)
        monkeypatch.setattr(_ply_header, "CHAIN", 256)
    sizes = np.concatenate([rng.integers(3, 7, 3000), [3] * 700, [200], rng.integers(3, 5, 500), [4] * 300])
    data, starts = polygons(rng, 500, sizes)
    path = tmp_path / "poly.ply"
    path.write_bytes(data)
    g = mio.read(path)
    assert g.faces is None and g.metadata["ply/element/face"] == data[starts[0] : starts[-1]]
    assert g.metadata["ply/element/edge"] == data[starts[-1] :]
    accepted(path)
    records = (1234, 3700, 3701) if small_windows else (0, 1, 1234, 3000, 3699, 3700, 3701, 4500)
    for record in records:
        for extra in (0, 3) if small_windows else (0, 1, 3):
            cut = int(starts[record]) + extra
            path.write_bytes(data[:cut])
            refused(path, cut_at("face", len(sizes), record, starts[record], cut, end=extra == 0))
        corner = int(starts[record]) + 1 + 4 * int(rng.integers(0, sizes[record]))
        path.write_bytes(data[:corner] + np.array([500], "<i4").tobytes() + data[corner + 4 :])
        refused(path, rf"^element 'face' record {record} refers to vertex 500, but there are 500 vertices$")
    # a list longer than the rest of the file, a count that names nothing
    path.write_bytes(data[: starts[10]] + b"\xff" + data[starts[10] + 1 :])
    refused(path, r"^element 'face' (declares 4501 records, the file ends after \d+ |record 10 refers to vertex)")


@pytest.mark.seed(51)
def test_polygons_without_other_properties_and_big_endian(tmp_path, rng):
    sizes = rng.integers(3, 9, 2000)
    data, starts = polygons(rng, 300, sizes, fmt="binary_big_endian", flags=False)
    path = tmp_path / "poly.ply"
    path.write_bytes(data)
    accepted(path)
    path.write_bytes(data[: starts[1999] + 2])
    refused(path, rf"ends after 1999 \(byte {starts[1999]} of {starts[1999] + 2}\): record 1999 has a list")
    corner = int(starts[777]) + 1
    path.write_bytes(data[:corner] + np.array([-3], ">i4").tobytes() + data[corner + 4 :])
    refused(path, r"^element 'face' record 777 refers to vertex -3, but there are 300 vertices$")


def test_a_negative_list_length_is_refused(tmp_path):
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 2\nproperty list char int vertex_indices\nend_header\n"
    )
    tri = bytes([3]) + np.array([0, 1, 2], "<i4").tobytes()
    path = tmp_path / "neg.ply"
    path.write_bytes(head + bytes(36) + tri + bytes([0xFD]) + bytes(12))
    refused(path, r"^element 'face' record 1 has a negative list length -3 for 'vertex_indices'$")


def test_ascii_lists_are_read_and_checked(tmp_path):
    head = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nproperty int flags\nend_header\n"
        "0 0 0\n1 0 0\n0 1 0\n"
    )
    path = tmp_path / "lists.ply"
    cases = [
        ("3 0 1 2 7\n4 0 1 2 0 9\n", None),  # a triangle and a quad, variable lists
        ("3 0 1 2 7\n4 0 1 2 0 9 1\n", r"^line 15: element 'face' record 1 has 7 values, expected 6 "),
        ("3 0 1 2 7\n4 0 1 2\n", r"^line 15: element 'face' record 1 has 4 values, expected 6 "),
        ("3 0 1 2 7\n-1 0\n", r"^line 15: element 'face' record 1: list 'vertex_indices' has length -1$"),
        ("3 0 1 2 7\n256 0\n", r"^line 15: element 'face' record 1: list 'vertex_indices' has length 256$"),
        ("3 0 1 2 7\n2.5 0 1\n", r"^line 15: element 'face' record 1: the length of list 'vertex_indices' is '2\.5'"),
        ("3 0 1 2 7\n3 0 1 2.5 0\n", r"^line 15: element 'face' record 1: vertex index '2\.5' is not a whole number$"),
        ("3 0 1 3 7\n3 0 1 2 0\n", r"^element 'face' record 0 refers to vertex 3, but there are 3 vertices$"),
        ("3 0 1 2 x\n3 0 1 2 0\n", r"^line 14: element 'face' record 0 has a value that is not a number: 'x'$"),
        ("3 0 1 2 7\n\n", r"^line 15: element 'face' record 1 has 0 values, expected 2 or more "),
        ("3 0 1 2 7\n3 0 1 2 0", r"^the file ends inside its last line"),
    ]
    for body, pattern in cases:
        path.write_text(head + body)
        if pattern is None:
            accepted(path)
        else:
            refused(path, pattern)


def test_ascii_integer_values_are_whole_and_in_their_type(tmp_path):
    """An integer property of an element after the vertices (kept byte for byte in the output)
    holds a whole number in its type's range: '-inf' or '1.5' as an edge's vertex is refused."""
    head = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element edge 2\nproperty int vertex1\nproperty int vertex2\nproperty uchar red\n"
        "property list uchar short ids\nproperty float w\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    path = tmp_path / "edges.ply"
    cases = [
        ("0 1 255 2 -7 9 0.5\n1 2 0 0 inf\n", None),  # a float may be inf
        (
            "0 1 255 2 -7 9 0.5\n1 -inf 0 0 1\n",
            r"^line 18: element 'edge' record 1: property 'vertex2' \(int32\) "
            r"is '-inf', not a whole number$",
        ),
        ("0 1.5 255 0 0\n1 2 0 0 1\n", r"^line 17: element 'edge' record 0: property 'vertex2' \(int32\) is '1\.5'"),
        (
            "0 1 256 0 0\n1 2 0 0 1\n",
            r"^line 17: element 'edge' record 0: property 'red' is 256, outside its type "
            r"uint8 \[0, 255\]$",
        ),
        (
            "0 1 255 2 -7 40000 0.5\n1 2 0 0 1\n",
            r"^line 17: element 'edge' record 0: property 'ids' is 40000, "
            r"outside its type int16",
        ),
        ("0 1 255 2 -7 nan 0.5\n1 2 0 0 1\n", r"property 'ids' \(int16\) is 'nan', not a whole number$"),
    ]
    for body, pattern in cases:
        path.write_text(head + body)
        if pattern is None:
            accepted(path)
        else:
            refused(path, pattern)


def test_a_header_line_that_is_not_ascii_is_refused_comments_may_be_utf8(tmp_path):
    head = "ply\nformat binary_little_endian 1.0\ncomment scanned by Andr\u00e9\nelement vertex 1\nproperty float x\n"
    tail = "property float y\nproperty float z\nend_header\n"
    path = tmp_path / "h.ply"
    path.write_bytes((head + tail).encode() + bytes(12))
    accepted(path)
    path.write_bytes((head + tail.replace("property float y", "property float \u00fd")).encode() + bytes(12))
    refused(path, r"^PLY header line 6: a byte that is not ASCII in 'property float ")


# ---------------------------------------------------------------------- the command line, batch
@pytest.mark.seed(52)
def test_deform_prints_one_line_and_writes_nothing(tmp_path, rng, capsys):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(SPEC))
    mesh = make_mesh(rng, n=40)
    data = ply_bytes("binary_little_endian", mesh)
    cut = tmp_path / "cut.ply"
    end = len(data) - 200  # 40 bytes before the end of the faces: 2 records and 6 bytes of the 3rd missing
    cut.write_bytes(data[:end])
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["deform", str(spec), str(cut), "-o", str(tmp_path / "out.ply")]) == 2
    captured = capsys.readouterr()
    at = offsets("binary_little_endian", data, mesh)["face"] + 77 * 17
    assert captured.err == (
        f"metadeform: error: {cut}: element 'face' declares 80 records, the file ends after 77 (byte {at} of {end}): "
        "record 77 has a list 'vertex_indices' of 3 items\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    # the same from a fresh interpreter: exactly one line on stderr, exit 2, nothing written
    text = ply_bytes("ascii", make_mesh(rng, n=40)).replace(b"format ascii", b"format binary_little_endian")
    (tmp_path / "text.ply").write_bytes(text)
    before = sorted(p.name for p in tmp_path.iterdir())
    run = subprocess.run(
        [sys.executable, "-m", "metadeform", "deform", str(spec), str(tmp_path / "text.ply"), "-o", "o.ply"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2, run.stderr
    said = "the header says binary_little_endian, but the data after it is text (an ASCII PLY?)"
    assert run.stderr.splitlines() == [f"metadeform: error: {tmp_path / 'text.ply'}: {said}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.seed(53)
def test_batch_reports_a_corrupt_ply_failed_and_writes_only_the_good_one(tmp_path, rng):
    from metadeform import batch

    folder = tmp_path / "in"
    folder.mkdir()
    good = ply_bytes("binary_big_endian", make_mesh(rng, n=40))
    (folder / "good.ply").write_bytes(good)
    (folder / "extra.ply").write_bytes(good + b"!!")
    mesh = make_mesh(rng, n=40)
    data = ply_bytes("ascii", mesh)
    (folder / "index.ply").write_bytes(_set_corner("ascii", data, mesh, 3, 0, 40))
    rows = batch.run(SPEC, [folder], tmp_path / "out", jobs=1, progress=False)
    status = {r["input"].rsplit("/", 1)[-1]: (r["status"], r.get("error")) for r in rows}
    assert status["good.ply"] == ("ok", None)
    assert status["extra.ply"][0] == "failed" and "2 unexpected bytes after element 'edge'" in status["extra.ply"][1]
    assert status["index.ply"][0] == "failed"
    assert "element 'face' record 3 refers to vertex 40, but there are 40 vertices" in status["index.ply"][1]
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.suffix == ".ply") == ["good.ply"]


@pytest.mark.seed(54)
def test_a_broken_mesh_shape_is_one_line_not_a_library_s(tmp_path, rng):
    # a cut PLY as a mesh constraint's shape: was Open3D's warning and RPly's error on stderr,
    # then pymeshlab read what it could and the deform exited 0
    mesh = make_mesh(rng, n=40)
    data = ply_bytes("binary_little_endian", mesh)
    (tmp_path / "shape.ply").write_bytes(data[: offsets("binary_little_endian", data, mesh)["face"] + 100])
    (tmp_path / "shape.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 2 3")
    np.save(tmp_path / "pts.npy", rng.random((50, 3)))
    for shape, said in (
        ("shape.ply", "element 'face' declares 80 records, the file ends after 5 "),
        ("shape.obj", "line 5: 'f' needs at least 3 vertices, got 2"),
    ):
        spec = {"constraints": [{"kind": "mesh", "path": shape, "radius": 0.2, "offset": [0, 0, 0.1]}]}
        (tmp_path / "s.json").write_text(json.dumps(spec))
        run = subprocess.run(
            [sys.executable, "-m", "metadeform", "deform", "s.json", "pts.npy", "-o", "out.npy"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 2, run.stderr
        lines = run.stderr.splitlines()
        assert len(lines) == 1 and said in lines[0] and str(tmp_path / shape) in lines[0], lines
        assert not (tmp_path / "out.npy").exists()
