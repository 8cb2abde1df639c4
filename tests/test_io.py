"""Tests of metadeform.io: every format round-trips every attribute, errors are clear one-liners,
writes are atomic and never touch the input."""

from __future__ import annotations

import os
import pathlib
import sys
import time

import numpy as np
import pytest

try:
    from metadeform import io as mio
    from metadeform.errors import FormatError, InputError
except ImportError:  # pragma: no cover - only when the compiled core is not built yet
    # metadeform.io is pure Python: load it (with errors/_arrays) without the package __init__,
    # which imports the compiled core.
    import types

    for _name in [m for m in sys.modules if m == "metadeform" or m.startswith("metadeform.")]:
        del sys.modules[_name]
    _pkg = types.ModuleType("metadeform")
    _pkg.__path__ = [str(pathlib.Path(__file__).resolve().parents[1] / "metadeform")]
    sys.modules["metadeform"] = _pkg
    from metadeform import io as mio
    from metadeform.errors import FormatError, InputError

from metadeform.io import _atomic, _text

# ----------------------------------------------------------------------------------- helpers

PLY_NAMES = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int", "i2": "short", "u2": "ushort"}
VERTEX = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
          ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("quality", "f8"), ("label", "i4")]
CAMERA = [("view_px", "f4"), ("view_py", "f4"), ("view_pz", "f4"), ("viewportx", "i4")]


def make_mesh(rng, n=40, vertex=VERTEX, quads=False):
    """Random vertices (structured), faces, face flags, edges and one camera record."""
    verts = np.zeros(n, dtype=vertex)
    for name, t in vertex:
        if t[0] == "f":
            verts[name] = rng.standard_normal(n) * 10
        elif t == "u1":
            verts[name] = rng.integers(0, 256, n)
        else:
            verts[name] = rng.integers(-1000, 1000, n)
    k = 4 if quads else 3
    faces = rng.integers(0, n, (2 * n, k)).astype(np.int32)
    flags = rng.integers(0, 1 << 20, 2 * n).astype(np.int32)
    edges = rng.integers(0, n, (n // 2, 2)).astype(np.int32)
    camera = np.zeros(1, dtype=CAMERA)
    for name, t in CAMERA:
        camera[name] = rng.standard_normal(1) if t[0] == "f" else 640
    return {"verts": verts, "faces": faces, "flags": flags, "edges": edges, "camera": camera}


def _fmt_value(v, t):
    if t == "f4":
        return "%.9g" % v
    if t == "f8":
        return "%.17g" % v
    return "%d" % v


def ply_header(fmt, mesh):
    verts = mesh["verts"]
    lines = ["ply", f"format {fmt} 1.0", "comment made by test_io", "obj_info test object",
             f"element camera 1"]
    lines += [f"property {PLY_NAMES[t]} {name}" for name, t in CAMERA]
    lines += [f"element vertex {len(verts)}"]
    lines += [f"property {PLY_NAMES[verts.dtype[name].str[1:]]} {name}" for name in verts.dtype.names]
    lines += ["comment faces follow", f"element face {len(mesh['faces'])}",
              "property list uchar int vertex_indices", "property int flags",
              f"element edge {len(mesh['edges'])}", "property int vertex1", "property int vertex2",
              "end_header"]
    return ("\n".join(lines) + "\n").encode()


def ply_bytes(fmt, mesh):
    """A PLY file built independently of metadeform.io."""
    head = ply_header(fmt, mesh)
    verts, faces, flags, edges, camera = (mesh[k] for k in ("verts", "faces", "flags", "edges", "camera"))
    if fmt == "ascii":
        rows = []
        rows.append(" ".join(_fmt_value(camera[0][name], t) for name, t in CAMERA))
        for v in verts:
            rows.append(" ".join(_fmt_value(v[name], verts.dtype[name].str[1:])
                                 for name in verts.dtype.names))
        for f, fl in zip(faces, flags):
            rows.append(" ".join(map(str, [len(f), *f, fl])))
        for e in edges:
            rows.append(f"{e[0]} {e[1]}")
        return head + ("\n".join(rows) + "\n").encode()
    e = "<" if fmt == "binary_little_endian" else ">"
    k = faces.shape[1]
    frec = np.zeros(len(faces), dtype=[("n", "u1"), ("v", e + "i4", (k,)), ("flags", e + "i4")])
    frec["n"], frec["v"], frec["flags"] = k, faces, flags
    return (head + camera.astype(camera.dtype.newbyteorder(e)).tobytes()
            + verts.astype(verts.dtype.newbyteorder(e)).tobytes() + frec.tobytes()
            + edges.astype(e + "i4").tobytes())


def header_len(data: bytes) -> int:
    return data.index(b"end_header\n") + len(b"end_header\n")


def stacked(verts, names=("x", "y", "z")):
    return np.stack([verts[k] for k in names], axis=1)


def bits_equal(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def listing(directory) -> list:
    return sorted(os.listdir(directory))


FORMATS = ["ascii", "binary_little_endian", "binary_big_endian"]


# --------------------------------------------------------------------------------------- PLY


@pytest.mark.parametrize("fmt", FORMATS)
def test_ply_read_values_and_unchanged_round_trip_is_byte_exact(tmp_path, fmt):
    rng = np.random.default_rng(1)
    mesh = make_mesh(rng)
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes(fmt, mesh))
    g = mio.read(src)
    assert g.format == "ply" and len(g) == 40
    assert g.points.dtype == np.float32 and g.normals.dtype == np.float32
    verts = mesh["verts"]
    assert bits_equal(g.points, stacked(verts))
    assert bits_equal(g.normals, stacked(verts, ("nx", "ny", "nz")))
    assert np.array_equal(g.faces, mesh["faces"]) and g.faces.dtype == np.int64
    out = tmp_path / "out.ply"
    mio.write(g, out)
    assert out.read_bytes() == src.read_bytes()
    mio.write(g.with_points(g.points.copy()), out)  # equal values: still byte-exact
    assert out.read_bytes() == src.read_bytes()


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_binary_ply_modified_points_keep_every_other_attribute(tmp_path, fmt):
    rng = np.random.default_rng(2)
    mesh = make_mesh(rng)
    data = ply_bytes(fmt, mesh)
    src = tmp_path / "in.ply"
    src.write_bytes(data)
    g = mio.read(src)
    new = g.points.astype(np.float64) * 1.5 + 0.25
    new_normals = -g.normals
    out = tmp_path / "out.ply"
    mio.write(g.with_points(new, new_normals), out)
    got = out.read_bytes()
    assert len(got) == len(data)
    h = header_len(data)
    assert got[:h] == data[:h]
    e = "<" if fmt == "binary_little_endian" else ">"
    cam = np.dtype(CAMERA).itemsize
    vdt = mesh["verts"].dtype.newbyteorder(e)
    assert got[h:h + cam] == data[h:h + cam]
    before = np.frombuffer(data, vdt, 40, h + cam)
    after = np.frombuffer(got, vdt, 40, h + cam)
    for name in ("red", "green", "blue", "quality", "label"):
        assert bits_equal(after[name], before[name]), name
    assert bits_equal(stacked(after).astype(np.float32), new.astype(np.float32))
    assert bits_equal(stacked(after, ("nx", "ny", "nz")).astype(np.float32), new_normals)
    vend = h + cam + 40 * vdt.itemsize
    assert got[vend:] == data[vend:]  # faces, flags, edges untouched
    g2 = mio.read(out)
    assert bits_equal(g2.points, new.astype(np.float32))
    assert np.array_equal(g2.faces, mesh["faces"])
    assert src.read_bytes() == data  # input untouched


def test_big_endian_values_are_decoded(tmp_path):
    head = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\n" \
           b"property double y\nproperty double z\nend_header\n"
    pts = np.array([[1.5, -2.0, 1e-300], [np.pi, 0.1, -7.25]])
    path = tmp_path / "be.ply"
    path.write_bytes(head + pts.astype(">f8").tobytes())
    g = mio.read(path)
    assert g.points.dtype == np.float64 and g.points.dtype.isnative
    assert bits_equal(g.points, pts) and g.normals is None and g.faces is None
    new = pts + np.array([1e-9, 0, 0])
    mio.write(g.with_points(new), path)  # onto the input path
    assert path.read_bytes() == head + new.astype(">f8").tobytes()


def test_ascii_ply_modified_points_keep_every_other_token(tmp_path):
    rng = np.random.default_rng(3)
    mesh = make_mesh(rng)
    data = ply_bytes("ascii", mesh)
    src = tmp_path / "in.ply"
    src.write_bytes(data)
    g = mio.read(src)
    new = g.points.astype(np.float64).copy()
    new[::3] += 0.1  # change a third of the points
    new[1, 2] = 0.1
    out = tmp_path / "out.ply"
    mio.write(g.with_points(new), out)
    a = data.decode().split("\n")
    b = out.read_bytes().decode().split("\n")
    h = a.index("end_header") + 1
    assert b[:h] == a[:h] and len(a) == len(b)
    assert b[h] == a[h]  # camera line
    rows_a = [line.split(" ") for line in a[h + 1:h + 41]]
    rows_b = [line.split(" ") for line in b[h + 1:h + 41]]
    for i, (ra, rb) in enumerate(zip(rows_a, rows_b)):
        assert ra[3:] == rb[3:]  # normals, colors, quality, label: same text
        for j in range(3):
            if new[i, j].astype(np.float32) == g.points[i, j]:
                assert rb[j] == ra[j]  # unchanged values keep their exact text
            else:
                assert np.float32(rb[j]) == np.float32(new[i, j])
    assert rows_b[1][2] == "0.1"  # shortest float32 text
    assert b[h + 41:] == a[h + 41:]  # faces and edges
    g2 = mio.read(out)
    assert bits_equal(g2.points, new.astype(np.float32))
    assert bits_equal(g2.normals, g.normals)
    assert np.array_equal(g2.faces, g.faces)


def test_ply_double_precision_is_kept(tmp_path):
    rng = np.random.default_rng(4)
    vertex = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1")]
    for fmt in FORMATS:
        mesh = make_mesh(rng, n=30, vertex=vertex)
        src = tmp_path / f"{fmt}.ply"
        src.write_bytes(ply_bytes(fmt, mesh))
        g = mio.read(src)
        assert g.points.dtype == np.float64 and g.normals is None
        new = g.points / 3.0 + 1e-12
        mio.write(g.with_points(new), src)
        g2 = mio.read(src)
        assert bits_equal(g2.points, new), fmt
        assert np.array_equal(mio.read(src).faces, mesh["faces"])


def test_ascii_ply_crlf_and_mixed_spacing(tmp_path):
    text = ("ply\r\nformat ascii 1.0\r\ncomment crlf\r\nelement vertex 3\r\nproperty float x\r\n"
            "property float y\r\nproperty float z\r\nproperty uchar red\r\nelement face 1\r\n"
            "property list uchar int vertex_indices\r\nend_header\r\n"
            "0  0\t0 255\r\n1.000000 0 0   7\r\n0 1 0 9\r\n3 0 1 2\r\n")
    src = tmp_path / "crlf.ply"
    src.write_bytes(text.encode())
    g = mio.read(src)
    assert np.array_equal(g.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.array_equal(g.faces, [[0, 1, 2]])
    new = g.points.copy()
    new[2, 1] = 2.5
    mio.write(g.with_points(new), src)
    assert src.read_bytes() == text.replace("0 1 0 9", "0 2.5 0 9").encode()


def test_ply_non_triangle_faces_are_kept_and_faces_is_none(tmp_path):
    rng = np.random.default_rng(5)
    for fmt in FORMATS:
        mesh = make_mesh(rng, quads=True)
        src = tmp_path / f"q_{fmt}.ply"
        data = ply_bytes(fmt, mesh)
        src.write_bytes(data)
        g = mio.read(src)
        assert g.faces is None
        out = tmp_path / f"q_{fmt}_out.ply"
        mio.write(g.with_points(g.points + 1), out)
        g2 = mio.read(out)
        assert bits_equal(g2.points, (g.points + 1).astype(np.float32))
        if fmt != "ascii":
            assert out.read_bytes()[-200:] == data[-200:]


def test_ply_mixed_polygons_binary(tmp_path):
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 2\n"
            b"property list uchar int vertex_indices\nend_header\n")
    pts = np.arange(12, dtype="<f4").reshape(4, 3)
    tail = bytes([3]) + np.array([0, 1, 2], "<i4").tobytes() + bytes([4]) + np.array([0, 1, 2, 3], "<i4").tobytes()
    src = tmp_path / "mixed.ply"
    src.write_bytes(head + pts.tobytes() + tail)
    g = mio.read(src)
    assert g.faces is None and bits_equal(g.points, pts)
    mio.write(g.with_points(g.points * 2), src)
    assert src.read_bytes() == head + (pts * 2).tobytes() + tail


def test_ply_normal_x_names_and_int_coordinates(tmp_path):
    text = ("ply\nformat ascii 1.0\nelement vertex 2\nproperty int x\nproperty int y\nproperty int z\n"
            "property float normal_x\nproperty float normal_y\nproperty float normal_z\nend_header\n"
            "1 2 3 0 0 1\n4 5 6 1 0 0\n")
    src = tmp_path / "int.ply"
    src.write_text(text)
    g = mio.read(src)
    assert g.points.dtype == np.float64 and np.array_equal(g.points, [[1, 2, 3], [4, 5, 6]])
    assert np.array_equal(g.normals, [[0, 0, 1], [1, 0, 0]])
    mio.write(g.with_points(g.points + [[0.4, 0, 0], [0, 0, 0]], -g.normals), src)
    assert src.read_text().endswith("end_header\n1 2 3 -0.0 -0.0 -1.0\n4 5 6 -1.0 -0.0 -0.0\n")


# ------------------------------------------------------------------------------- broken PLY


def _ply_errors(tmp_path):
    rng = np.random.default_rng(6)
    mesh = make_mesh(rng, n=10)
    good_bin = ply_bytes("binary_little_endian", mesh)
    good_asc = ply_bytes("ascii", mesh).decode()
    h = header_len(good_bin)
    return [
        ("cut_vertices", good_bin[: h + 50], r"truncated: 10 vertices need"),
        ("cut_faces", good_bin[:-30], r"truncated: element 'edge'"),
        ("cut_header", good_bin[:40], r"end_header"),
        ("not_ply", b"hello\nworld\n", r"not a PLY file"),
        ("bad_format", good_bin.replace(b"binary_little_endian 1.0", b"binary_middle_endian 1.0"),
         r"unsupported format line"),
        ("bad_keyword", good_bin.replace(b"comment made", b"kommentar made"), r"line 3: unknown keyword 'kommentar'"),
        ("bad_type", good_bin.replace(b"property double quality", b"property real quality"),
         r"unknown property type 'real'"),
        ("no_y", good_bin.replace(b"property float y\n", b"property float w\n"),
         r"vertex element has no property 'y'"),
        ("no_vertex", b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n",
         r"no 'vertex' element"),
        ("bad_count", good_bin.replace(b"element vertex 10", b"element vertex ten"), r"invalid count"),
        ("extra_binary", good_bin + b"garbage!", r"8 unexpected bytes after element 'edge'"),
        ("ascii_count_high", good_asc.replace("element vertex 10", "element vertex 12").encode(),
         r"vertex 10 has 5 values, expected 11"),
        ("ascii_count_low", good_asc.replace("element vertex 10", "element vertex 9").encode(),
         r"(vertex|unexpected data|values)"),
        ("ascii_truncated", good_asc.encode()[: len(good_asc) // 2], r"truncated|values, expected"),
        ("ascii_extra", (good_asc + "1 2\n").encode(), r"unexpected data after the last element"),
        ("face_range", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
         b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
         b"0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", r"face 0 refers to vertex 7, but there are 3 vertices"),
        ("list_before_vertex", b"ply\nformat binary_little_endian 1.0\nelement face 1\n"
         b"property list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n" + bytes([1]) + bytes(4) + bytes(12),
         r"before the vertex element has list properties"),
        ("vertex_list", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
         b"property float z\nproperty list uchar int nbrs\nend_header\n0 0 0 1 0\n",
         r"vertex element has list properties"),
    ]


def test_broken_ply_files_give_one_line_format_errors(tmp_path):
    for name, data, pattern in _ply_errors(tmp_path):
        path = tmp_path / f"{name}.ply"
        path.write_bytes(data)
        with pytest.raises(FormatError, match=pattern) as info:
            mio.read(path)
        msg = str(info.value)
        assert msg.startswith(str(path) + ": "), (name, msg)
        assert "\n" not in msg, (name, msg)


def test_ascii_ply_bad_number_names_line_and_property(tmp_path):
    text = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n0 0 0\n1 0 0\n0 1.5.2 0\n")
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(FormatError, match=r"line 10: vertex 2 property 'y' is not a number: '1\.5\.2'"):
        mio.read(path)


def test_ascii_ply_list_element_before_vertices_is_skipped_by_lines(tmp_path):
    text = ("ply\nformat ascii 1.0\nelement range_grid 2\nproperty list uchar int vertex_indices\n"
            "element vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
            "1 0\n0\n0 0 0\n1 2 3\n")
    path = tmp_path / "grid.ply"
    path.write_text(text)
    g = mio.read(path)
    assert np.array_equal(g.points, [[0, 0, 0], [1, 2, 3]])
    mio.write(g.with_points(g.points * 2), path)
    assert path.read_text() == text.replace("1 2 3\n", "2.0 4.0 6.0\n")


def test_corrupt_list_count_is_a_format_error(tmp_path):
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 2\n"
            b"property list uint int vertex_indices\nend_header\n")
    path = tmp_path / "c.ply"
    path.write_bytes(head + bytes(12) + np.array([4_000_000_000], "<u4").tobytes() + bytes(8))
    with pytest.raises(FormatError, match=r"element 'face' record 0 has a list 'vertex_indices' of 4000000000 items"):
        mio.read(path)


def test_fuzzed_files_raise_only_format_errors(tmp_path):
    rng = np.random.default_rng(14)
    samples = {f"{fmt}.ply": ply_bytes(fmt, make_mesh(rng, n=6)) for fmt in FORMATS}
    samples["t.obj"] = OBJ.encode()
    samples["t.xyz"] = b"# c\n1 2 3 4\n5 6 7\n8 9 10 a b\n"
    for name, data in samples.items():
        path = tmp_path / name
        variants = [data[:k] for k in range(0, len(data), max(1, len(data) // 40))]
        for _ in range(40):
            d = bytearray(data)
            d[rng.integers(0, len(d))] = rng.integers(0, 256)
            variants.append(bytes(d))
        for v in variants:
            path.write_bytes(v)
            try:
                g = mio.read(path)
            except FormatError as exc:
                assert "\n" not in str(exc)
                continue
            mio.write(g.with_points(g.points), tmp_path / ("out_" + name))
            assert (tmp_path / ("out_" + name)).read_bytes() == v


# -------------------------------------------------------------------------------------- xyz


def test_xyz_keeps_extra_columns_comments_and_layout(tmp_path):
    text = ("# scan 42\n"
            "1.000000 2.0 3 255 0 0 intensity=7\r\n"
            "\n"
            "  -4.5e+00\t5 6 0 255 0\r\n"
            "# mid comment\n"
            "7 8 9\n")
    src = tmp_path / "scan.xyz"
    src.write_bytes(text.encode())
    g = mio.read(src)
    assert g.format == "xyz" and g.points.dtype == np.float64 and g.normals is None
    assert np.array_equal(g.points, [[1, 2, 3], [-4.5, 5, 6], [7, 8, 9]])
    mio.write(g, tmp_path / "same.xyz")
    assert (tmp_path / "same.xyz").read_bytes() == text.encode()
    new = g.points.copy()
    new[1, 0] = 1 / 3
    new[2, 2] = -1e-20
    out = tmp_path / "out.xyz"
    mio.write(g.with_points(new), out)
    expected = text.replace("-4.5e+00", repr(1 / 3)).replace("7 8 9", "7 8 -1e-20")
    assert out.read_bytes() == expected.encode()
    assert bits_equal(mio.read(out).points, new)


@pytest.mark.parametrize("ext", [".xyz", ".txt", ".pts"])
def test_xyz_full_precision_round_trip(tmp_path, ext):
    rng = np.random.default_rng(7)
    pts = rng.standard_normal((500, 3)) * 10.0 ** rng.integers(-30, 30, (500, 1))
    pts[0] = [np.nan, np.inf, -np.inf]
    pts[1] = [0.0, -0.0, 5e-324]
    path = tmp_path / f"p{ext}"
    mio.write(mio.Geometry(pts), path)
    g = mio.read(path)
    assert bits_equal(g.points, pts)
    extra = np.full((500, 1), 9)
    lines = "\n".join(" ".join(row) for row in np.hstack([pts, extra]).astype(str)) + "\n"
    path.write_text(lines)
    g = mio.read(path)
    moved = g.points * (1 + 1e-15)
    mio.write(g.with_points(moved), path)
    assert bits_equal(mio.read(path).points, moved)
    assert all(line.endswith(" 9.0") for line in path.read_text().splitlines())


def test_leica_pts_count_header_is_kept(tmp_path):
    text = "3\n0 0 0 -1200 10 20 30\n1 0 0 -1100 10 20 30\n0 1 0 -900 10 20 30\n"
    path = tmp_path / "leica.pts"
    path.write_text(text)
    g = mio.read(path)
    assert g.points.shape == (3, 3)
    mio.write(g.with_points(g.points + [0, 0, 2]), path)
    assert path.read_text() == text.replace(" 0 -", " 2.0 -")


def test_xyz_header_lines_and_slash_comments(tmp_path):
    text = "//X Y Z R G B\n1 2 3 4 5 6\n// note\n7 8 9 1 1 1\n"
    path = tmp_path / "cc.txt"
    path.write_text(text)
    assert np.array_equal(mio.read(path).points, [[1, 2, 3], [7, 8, 9]])
    text = "X Y Z Intensity\n1 2 3 4\n7 8 9 1\n"
    path.write_text(text)
    g = mio.read(path)
    assert np.array_equal(g.points, [[1, 2, 3], [7, 8, 9]])
    mio.write(g.with_points(g.points + [1, 0, 0]), path)
    assert path.read_text() == "X Y Z Intensity\n2.0 2 3 4\n8.0 8 9 1\n"


def test_broken_xyz(tmp_path):
    cases = [("1 2 3\n4 5\n", r"line 2: expected at least 3 columns \(x y z\), got 2"),
             ("1,2,3\n4,5,6\n", r"line 1: .*got 1 \(comma-separated values are not supported\)"),
             ("1 2 3\nfoo 5 6\n", r"line 2: column 1 \(x\) is not a number: 'foo'"),
             ("1 2 3\n4 five 6\n", r"line 2: column 2 \(y\) is not a number: 'five'"),
             ("1 2 3\n4 5 6-7\n", r"line 2: column 3 \(z\)"),
             ("1 2 3\r4 5 6\r", r"CR only")]
    for i, (text, pattern) in enumerate(cases):
        path = tmp_path / f"bad{i}.xyz"
        path.write_bytes(text.encode())
        with pytest.raises(FormatError, match=pattern):
            mio.read(path)
    path = tmp_path / "bin.xyz"
    path.write_bytes(b"\x00\x01\x02")
    with pytest.raises(FormatError, match="NUL"):
        mio.read(path)


def test_empty_xyz_is_zero_points(tmp_path):
    path = tmp_path / "e.xyz"
    path.write_text("# nothing\n")
    g = mio.read(path)
    assert g.points.shape == (0, 3)
    mio.write(g, path)
    assert path.read_text() == "# nothing\n"


# -------------------------------------------------------------------------------------- npy


@pytest.mark.parametrize("dtype", ["<f4", "<f8", ">f8"])
@pytest.mark.parametrize("order", ["C", "F"])
def test_npy_round_trip(tmp_path, dtype, order):
    rng = np.random.default_rng(8)
    arr = np.asarray(rng.standard_normal((100, 3)), dtype=dtype, order=order)
    src = tmp_path / "p.npy"
    np.save(src, arr)
    g = mio.read(src)
    assert g.points.dtype == np.dtype(dtype).newbyteorder("=") and bits_equal(g.points, arr.astype(g.points.dtype))
    out = tmp_path / "o.npy"
    mio.write(g, out)
    assert out.read_bytes() == src.read_bytes()
    mio.write(g.with_points(g.points.astype(np.float64) + 1), out)
    back = np.load(out)
    assert back.dtype == np.dtype(dtype) and back.flags.f_contiguous == (order == "F")
    assert np.array_equal(back, (arr.astype(np.float64) + 1).astype(dtype))


def test_broken_npy(tmp_path):
    cases = [(np.zeros((5, 2)), r"expected an \(N, 3\) array of points, got shape \(5, 2\)"),
             (np.zeros((2, 3, 3)), r"got shape \(2, 3, 3\)"),
             (np.zeros((5, 3), dtype=np.int32), r"expected a float32 or float64 array, got dtype int32")]
    for i, (arr, pattern) in enumerate(cases):
        path = tmp_path / f"bad{i}.npy"
        np.save(path, arr)
        with pytest.raises(FormatError, match=pattern):
            mio.read(path)
    path = tmp_path / "cut.npy"
    np.save(path, np.zeros((10, 3)))
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(FormatError, match="truncated"):
        mio.read(path)
    path.write_bytes(b"not numpy at all")
    with pytest.raises(FormatError, match="not a valid .npy file"):
        mio.read(path)
    path = tmp_path / "obj.npy"
    np.save(path, np.array([[None] * 3], dtype=object), allow_pickle=True)
    with pytest.raises(FormatError, match="dtype object"):
        mio.read(path)


# -------------------------------------------------------------------------------------- obj

OBJ = """# test object
mtllib test.mtl
o thing
v 0.000000 0.000000 0.000000 1.0 0.0 0.0
v 1.000000 0.000000 0.000000 0.0 1.0 0.0
v 0.000000 1.000000 0.000000 0.0 0.0 1.0
v 1.000000 1.000000 0.000000 0.5 0.5 0.5
vn 0 0 1
vn 0 0 1
vn 0 0 1
vn 0 0 1
vt 0 0
vt 1 0
g side
usemtl red
s off
f 1/1/1 2/2/2 3/1/3
f 2//2 4//4 3//3
f -3 -1 -2
l 1 4
"""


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
    expected = (OBJ.replace("v 1.000000 1.000000 0.000000 0.5", f"v 2.0 {1 / 7!r} 0.000000 0.5")
                .replace("vn 0 0 1\n", "vn 0 1.0 0.0\n", 1))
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
    assert path.read_text() == ("v 0 0 0 255 0 0\nv 2.0 0 0 0 255 0\nv 2.0 2.0 0 0 0 255\n"
                                "v 0 2.0 0 9 9 9\nf 1 2 3 4\n")


def test_broken_obj(tmp_path):
    cases = [("v 0 0 0\nv 1 0\n", r"line 2: 'v' needs 3 coordinates, got 2"),
             ("v 0 0 0\nv 1 x 0\n", r"line 2: 'v' coordinate 2 is not a number: 'x'"),
             ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", r"line 4: face refers to vertex 4, but the file has 3"),
             ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", r"line 4: invalid vertex index '0'"),
             ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 a/1\n", r"line 4: invalid vertex index in face corner 'a/1'")]
    for i, (text, pattern) in enumerate(cases):
        path = tmp_path / f"bad{i}.obj"
        path.write_text(text)
        with pytest.raises(FormatError, match=pattern):
            mio.read(path)


# -------------------------------------------------------------------------------- Expe .pts


def test_expe_binary_pts_round_trip(tmp_path):
    rng = np.random.default_rng(9)
    n = 20
    rec = np.zeros(n, dtype=[("position", "<f4", (3,)), ("radius", "<f4"), ("normal", "<f4", (3,)),
                             ("color", "u1", (4,))])
    rec["position"] = rng.standard_normal((n, 3))
    rec["radius"] = rng.random(n)
    rec["normal"] = rng.standard_normal((n, 3))
    rec["color"] = rng.integers(0, 256, (n, 4))
    head = (b"[Expe/PointSet/Binary/0.1]\nproperty position 12\nproperty radius 4\nproperty normal 12\n"
            b"property color 4\nnofpoints 20\ndata\n")
    src = tmp_path / "e.pts"
    src.write_bytes(head + rec.tobytes())
    g = mio.read(src)
    assert g.format == "expe" and bits_equal(g.points, rec["position"]) and bits_equal(g.normals, rec["normal"])
    mio.write(g, src)
    assert src.read_bytes() == head + rec.tobytes()
    mio.write(g.with_points(g.points + 1), src)
    back = np.frombuffer(src.read_bytes(), rec.dtype, n, len(head))
    assert bits_equal(back["position"], rec["position"] + np.float32(1))
    assert bits_equal(back["color"], rec["color"]) and bits_equal(back["radius"], rec["radius"])
    src.write_bytes(head + rec.tobytes()[:-5])
    with pytest.raises(FormatError, match="truncated"):
        mio.read(src)
    src.write_bytes(b"[Expe/PointSet/Ascii/0.1]\nproperty position 12\n")
    with pytest.raises(FormatError, match="only binary Expe point sets"):
        mio.read(src)


# ----------------------------------------------------------------- cross-format and dispatch


def test_cross_format_writes_points_normals_faces(tmp_path):
    rng = np.random.default_rng(10)
    mesh = make_mesh(rng)
    src = tmp_path / "m.ply"
    src.write_bytes(ply_bytes("binary_big_endian", mesh))
    g = mio.read(src)
    for ext in (".obj", ".xyz", ".npy"):
        out = tmp_path / f"conv{ext}"
        mio.write(g, out)
        back = mio.read(out)
        assert np.array_equal(back.points, g.points), ext
        if ext == ".obj":
            assert np.array_equal(back.faces, g.faces) and np.array_equal(back.normals, g.normals)
    # obj -> ply: a fresh binary_little_endian PLY with normals and faces
    mio.write(mio.read(tmp_path / "conv.obj"), tmp_path / "conv.ply")
    assert b"format binary_little_endian 1.0" in (tmp_path / "conv.ply").read_bytes()[:60]
    fresh = mio.read(tmp_path / "conv.ply")
    assert np.array_equal(fresh.points, g.points) and fresh.points.dtype == np.float64
    assert np.array_equal(fresh.faces, g.faces) and np.array_equal(fresh.normals, g.normals)
    # an explicit format overrides the extension
    mio.write(g, tmp_path / "conv.dat", format="xyz")
    assert np.array_equal(mio.read(tmp_path / "conv.dat", format="xyz").points, g.points)


def test_fresh_ply_is_readable_by_open3d(tmp_path):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(11)
    pts = rng.standard_normal((50, 3))
    faces = rng.integers(0, 50, (30, 3))
    mio.write(mio.Geometry(pts, faces=faces), tmp_path / "f.ply")
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "f.ply"))
    assert np.array_equal(np.asarray(mesh.vertices), pts)
    assert np.array_equal(np.asarray(mesh.triangles), faces)


def test_unknown_extension_and_missing_file(tmp_path):
    path = tmp_path / "mesh.stl"
    path.write_bytes(b"solid x\n")
    with pytest.raises(FormatError, match=r"extension '\.stl'; supported: \.npy, \.xyz, \.txt, \.pts, \.ply, \.obj"):
        mio.read(path)
    with pytest.raises(FormatError, match="supported: .npy"):
        mio.write(mio.Geometry(np.zeros((1, 3))), tmp_path / "out.vtk")
    with pytest.raises(FormatError, match="no such file"):
        mio.read(tmp_path / "missing.ply")
    (tmp_path / "dir.ply").mkdir()
    with pytest.raises(FormatError, match="is a directory"):
        mio.read(tmp_path / "dir.ply")
    with pytest.raises(InputError, match="format: expected one of"):
        mio.read(path, format="stl")
    path.write_text("1 2 3\n")
    assert np.array_equal(mio.read(path, format="xyz").points, [[1, 2, 3]])


def test_with_points_validation_and_in_place_edits(tmp_path):
    path = tmp_path / "p.xyz"
    path.write_text("1 2 3\n4 5 6\n")
    g = mio.read(path)
    with pytest.raises(InputError, match=r"new_points: expected 2 rows"):
        g.with_points(np.zeros((3, 3)))
    with pytest.raises(InputError, match=r"new_points: expected shape \(N, 3\)"):
        g.with_points(np.zeros((2, 2)))
    g2 = g.with_points([[0, 0, 0], [4, 5, 6]])
    assert np.array_equal(g.points, [[1, 2, 3], [4, 5, 6]])  # the original is not changed
    g.points[1, 1] = -5  # in-place edits are written too
    mio.write(g, path)
    assert path.read_text() == "1 2 3\n4 -5.0 6\n"
    g.points = np.zeros((5, 3))
    with pytest.raises(InputError, match="geometry.points: expected 2 rows"):
        mio.write(g, tmp_path / "q.xyz")
    assert not (tmp_path / "q.xyz").exists()
    mio.write(g2, tmp_path / "g2.xyz")
    assert (tmp_path / "g2.xyz").read_text() == "0.0 0.0 0.0\n4 5 6\n"


# ----------------------------------------------------------------------------------- atomic


def test_atomic_output_removes_temp_file_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with _atomic.atomic_output(target, "wb") as f:
            f.write(b"partial")
            raise RuntimeError("boom")
    assert listing(tmp_path) == []
    target.write_bytes(b"old")
    os.chmod(target, 0o640)
    with pytest.raises(KeyboardInterrupt):
        with _atomic.atomic_output(target, "wb") as f:
            f.write(b"partial")
            raise KeyboardInterrupt
    assert listing(tmp_path) == ["out.bin"] and target.read_bytes() == b"old"
    with _atomic.atomic_output(target, "w") as f:
        f.write("new\r\n")
    assert target.read_bytes() == b"new\r\n"
    assert (os.stat(target).st_mode & 0o777) == 0o640
    assert listing(tmp_path) == ["out.bin"]
    with pytest.raises(InputError, match="cannot write"):
        with _atomic.atomic_output(tmp_path / "no" / "such" / "dir.bin"):
            pass


def test_failed_write_leaves_nothing_and_input_is_untouched(tmp_path, monkeypatch):
    rng = np.random.default_rng(12)
    src = tmp_path / "in.ply"
    data = ply_bytes("binary_little_endian", make_mesh(rng))
    src.write_bytes(data)
    os.utime(src, (1_000_000_000, 1_000_000_000))
    g = mio.read(src)

    def explode(texts):
        raise RuntimeError("disk full")

    out = tmp_path / "out.ply"
    monkeypatch.setattr(mio.ply, "_cast", lambda *a: explode(a))
    with pytest.raises(RuntimeError, match="disk full"):
        mio.write(g.with_points(g.points + 1), out)
    with pytest.raises(RuntimeError, match="disk full"):
        mio.write(g.with_points(g.points + 1), src)  # onto the input: input must survive
    assert listing(tmp_path) == ["in.ply"]
    assert src.read_bytes() == data and os.stat(src).st_mtime == 1_000_000_000
    monkeypatch.undo()
    mio.write(g.with_points(g.points + 1), out)
    assert src.read_bytes() == data and os.stat(src).st_mtime == 1_000_000_000
    assert listing(tmp_path) == ["in.ply", "out.ply"]
    mio.write(g.with_points(g.points + 1), src)  # onto the input path itself
    assert bits_equal(mio.read(src).points, g.points + np.float32(1))
    assert listing(tmp_path) == ["in.ply", "out.ply"]


def test_write_through_symlink(tmp_path):
    real = tmp_path / "real.xyz"
    real.write_text("1 2 3\n")
    link = tmp_path / "link.xyz"
    link.symlink_to(real)
    g = mio.read(link)
    mio.write(g.with_points([[0.5, 2, 3]]), link)
    assert link.is_symlink() and real.read_text() == "0.5 2 3\n"


# -------------------------------------------------------------------------------- text core


def test_splice_and_parse_helpers():
    buf = np.frombuffer(b"aa 1.0  bb\n2 c", np.uint8)
    tok = _text.Tokens(buf)
    assert list(tok.per_line) == [3, 2]
    out = _text.splice(buf, tok.starts[[1, 3]], tok.ends[[1, 3]], np.array([b"-7.25", b"x"]))
    assert out.tobytes() == b"aa -7.25  bb\nx c"
    with pytest.raises(_text.BadToken) as info:
        _text.parse_numbers(buf, tok.starts[[1, 2, 3]], tok.ends[[1, 2, 3]])
    assert info.value.index == 1
    assert list(_text.parse_numbers(buf, tok.starts[[1, 3]], tok.ends[[1, 3]])) == [1.0, 2.0]


# -------------------------------------------------------------------------------------- big


def test_million_point_binary_ply_round_trip(tmp_path):
    rng = np.random.default_rng(13)
    n = 1_000_000
    pts = rng.standard_normal((n, 3)).astype(np.float32)
    normals = rng.standard_normal((n, 3)).astype(np.float32)
    faces = rng.integers(0, n, (2 * n, 3))
    path = tmp_path / "big.ply"
    mio.write(mio.Geometry(pts, normals, faces), path)
    t0 = time.perf_counter()
    g = mio.read(path)
    t_read = time.perf_counter() - t0
    assert bits_equal(g.points, pts) and bits_equal(g.normals, normals)
    assert np.array_equal(g.faces, faces)
    new = g.points * np.float32(0.5)
    out = tmp_path / "big2.ply"
    t0 = time.perf_counter()
    mio.write(g.with_points(new), out)
    t_write = time.perf_counter() - t0
    g2 = mio.read(out)
    assert bits_equal(g2.points, new) and bits_equal(g2.normals, normals)
    assert np.array_equal(g2.faces, faces)
    assert out.read_bytes()[-1000:] == path.read_bytes()[-1000:]
    # generous bounds: the point is "no Python loop", not a benchmark (shared CI machines)
    assert t_read < 10 and t_write < 10, (t_read, t_write)


# ---------------------------------------------------------------------------- sample meshes


def _sample(name):
    pymeshlab = pytest.importorskip("pymeshlab")
    path = pathlib.Path(os.path.dirname(pymeshlab.__file__)) / "tests" / "sample_meshes" / name
    if not path.exists():
        pytest.skip(f"{path} not installed")
    return pymeshlab, path


@pytest.mark.parametrize("name", ["cow.obj", "bunny.obj", "rangemaps/face000.ply", "chameleon.pts"])
def test_sample_meshes_round_trip(tmp_path, name):
    pymeshlab, path = _sample(name)
    original = path.read_bytes()
    g = mio.read(path)
    assert len(g) > 1000 and np.isfinite(g.points).all()
    out = tmp_path / pathlib.Path(name).name
    mio.write(g.with_points(g.points.copy()), out)
    assert out.read_bytes() == original
    assert path.read_bytes() == original
    if name != "chameleon.pts":
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(path))
        m = ms.current_mesh()
        assert np.array_equal(m.vertex_matrix(), g.points.astype(np.float64))
        assert np.array_equal(m.face_matrix(), g.faces)
        # a moved copy is read back by pymeshlab with the new coordinates
        moved = g.points + g.points.dtype.type(0.125)
        mio.write(g.with_points(moved), out)
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(out))
        m2 = ms.current_mesh()
        assert np.array_equal(m2.vertex_matrix(), moved.astype(np.float64))
        assert np.array_equal(m2.face_matrix(), g.faces)
    if name == "bunny.obj":
        assert g.normals is not None and g.normals.shape == g.points.shape
    if name == "chameleon.pts":
        assert g.format == "expe" and g.normals is not None
