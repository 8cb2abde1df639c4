"""metadeform.io.ply: every PLY variant round-trips every attribute, unchanged values keep their
exact bytes, the input is never touched, and broken files give one-line format errors."""

from __future__ import annotations

import json
import time
import warnings

import numpy as np
import pytest
from io_files import CAMERA, FORMATS, bits_equal, header_len, make_mesh, ply_bytes, stacked

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.seed(1)
def test_ply_read_values_and_unchanged_round_trip_is_byte_exact(tmp_path, fmt, rng):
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
@pytest.mark.seed(2)
def test_binary_ply_modified_points_keep_every_other_attribute(tmp_path, fmt, rng):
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
    assert got[h : h + cam] == data[h : h + cam]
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
    head = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty double x\n"
        b"property double y\nproperty double z\nend_header\n"
    )
    pts = np.array([[1.5, -2.0, 1e-300], [np.pi, 0.1, -7.25]])
    path = tmp_path / "be.ply"
    path.write_bytes(head + pts.astype(">f8").tobytes())
    g = mio.read(path)
    assert g.points.dtype == np.float64 and g.points.dtype.isnative
    assert bits_equal(g.points, pts) and g.normals is None and g.faces is None
    new = pts + np.array([1e-9, 0, 0])
    mio.write(g.with_points(new), path)  # onto the input path
    assert path.read_bytes() == head + new.astype(">f8").tobytes()


@pytest.mark.seed(3)
def test_ascii_ply_modified_points_keep_every_other_token(tmp_path, rng):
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
    rows_a = [line.split(" ") for line in a[h + 1 : h + 41]]
    rows_b = [line.split(" ") for line in b[h + 1 : h + 41]]
    for i, (ra, rb) in enumerate(zip(rows_a, rows_b)):
        assert ra[3:] == rb[3:]  # normals, colors, quality, label: same text
        for j in range(3):
            if new[i, j].astype(np.float32) == g.points[i, j]:
                assert rb[j] == ra[j]  # unchanged values keep their exact text
            else:
                assert np.float32(rb[j]) == np.float32(new[i, j])
    assert rows_b[1][2] == "0.1"  # shortest float32 text
    assert b[h + 41 :] == a[h + 41 :]  # faces and edges
    g2 = mio.read(out)
    assert bits_equal(g2.points, new.astype(np.float32))
    assert bits_equal(g2.normals, g.normals)
    assert np.array_equal(g2.faces, g.faces)


@pytest.mark.seed(4)
def test_ply_double_precision_is_kept(tmp_path, rng):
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
    text = (
        "ply\r\nformat ascii 1.0\r\ncomment crlf\r\nelement vertex 3\r\nproperty float x\r\n"
        "property float y\r\nproperty float z\r\nproperty uchar red\r\nelement face 1\r\n"
        "property list uchar int vertex_indices\r\nend_header\r\n"
        "0  0\t0 255\r\n1.000000 0 0   7\r\n0 1 0 9\r\n3 0 1 2\r\n"
    )
    src = tmp_path / "crlf.ply"
    src.write_bytes(text.encode())
    g = mio.read(src)
    assert np.array_equal(g.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.array_equal(g.faces, [[0, 1, 2]])
    new = g.points.copy()
    new[2, 1] = 2.5
    mio.write(g.with_points(new), src)
    assert src.read_bytes() == text.replace("0 1 0 9", "0 2.5 0 9").encode()


@pytest.mark.seed(5)
def test_ply_non_triangle_faces_are_kept_and_faces_is_none(tmp_path, rng):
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
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 2\n"
        b"property list uchar int vertex_indices\nend_header\n"
    )
    pts = np.arange(12, dtype="<f4").reshape(4, 3)
    tail = bytes([3]) + np.array([0, 1, 2], "<i4").tobytes() + bytes([4]) + np.array([0, 1, 2, 3], "<i4").tobytes()
    src = tmp_path / "mixed.ply"
    src.write_bytes(head + pts.tobytes() + tail)
    g = mio.read(src)
    assert g.faces is None and bits_equal(g.points, pts)
    mio.write(g.with_points(g.points * 2), src)
    assert src.read_bytes() == head + (pts * 2).tobytes() + tail


def test_ply_normal_x_names_and_int_coordinates(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty int x\nproperty int y\nproperty int z\n"
        "property float normal_x\nproperty float normal_y\nproperty float normal_z\nend_header\n"
        "1 2 3 0 0 1\n4 5 6 1 0 0\n"
    )
    src = tmp_path / "int.ply"
    src.write_text(text)
    g = mio.read(src)
    assert g.points.dtype == np.float64 and np.array_equal(g.points, [[1, 2, 3], [4, 5, 6]])
    assert np.array_equal(g.normals, [[0, 0, 1], [1, 0, 0]])
    mio.write(g.with_points(g.points + [[0.4, 0, 0], [0, 0, 0]], -g.normals), src)
    assert src.read_text().endswith("end_header\n1 2 3 -0.0 -0.0 -1.0\n4 5 6 -1.0 -0.0 -0.0\n")


@pytest.mark.seed(11)
def test_fresh_ply_is_readable_by_open3d(tmp_path, rng):
    o3d = pytest.importorskip("open3d")
    pts = rng.standard_normal((50, 3))
    faces = rng.integers(0, 50, (30, 3))
    mio.write(mio.Geometry(pts, faces=faces), tmp_path / "f.ply")
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "f.ply"))
    assert np.array_equal(np.asarray(mesh.vertices), pts)
    assert np.array_equal(np.asarray(mesh.triangles), faces)


@pytest.mark.seed(13)
@pytest.mark.slow
def test_million_point_binary_ply_round_trip(tmp_path, rng):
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


# ------------------------------------------------------------------------------- broken PLY
def _ply_errors(rng):
    mesh = make_mesh(rng, n=10)
    good_bin = ply_bytes("binary_little_endian", mesh)
    good_asc = ply_bytes("ascii", mesh).decode()
    h = header_len(good_bin)
    return [
        (
            "cut_vertices",
            good_bin[: h + 50],
            r"element 'vertex' declares 10 records, the file ends after 0 \(byte \d+ of \d+\)$",
        ),
        ("cut_faces", good_bin[:-30], r"element 'edge' declares 5 records, the file ends after 1 \(byte"),
        ("cut_header", good_bin[:40], r"end_header"),
        ("not_ply", b"hello\nworld\n", r"not a PLY file"),
        (
            "bad_format",
            good_bin.replace(b"binary_little_endian 1.0", b"binary_middle_endian 1.0"),
            r"unsupported format line",
        ),
        ("bad_keyword", good_bin.replace(b"comment made", b"kommentar made"), r"line 3: unknown keyword 'kommentar'"),
        (
            "bad_type",
            good_bin.replace(b"property double quality", b"property real quality"),
            r"unknown property type 'real'",
        ),
        ("no_y", good_bin.replace(b"property float y\n", b"property float w\n"), r"vertex element has no property 'y'"),
        (
            "no_vertex",
            b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n",
            r"no 'vertex' element",
        ),
        ("bad_count", good_bin.replace(b"element vertex 10", b"element vertex ten"), r"invalid count"),
        ("extra_binary", good_bin + b"garbage!", r"8 unexpected bytes after element 'edge'"),
        (
            "ascii_count_high",
            good_asc.replace("element vertex 10", "element vertex 12").encode(),
            r"line 61: element 'face' record 18 has 2 values, expected 5 \(do the element counts in the header",
        ),
        (
            "ascii_count_low",
            good_asc.replace("element vertex 10", "element vertex 9").encode(),
            r"(vertex|unexpected data|values)",
        ),
        ("ascii_truncated", good_asc.encode()[: len(good_asc) // 2], r"truncated|values, expected"),
        ("ascii_extra", (good_asc + "1 2\n").encode(), r"unexpected data after the last element"),
        (
            "face_range",
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
            b"0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
            r"element 'face' record 0 refers to vertex 7, but there are 3 vertices",
        ),
        (
            "list_before_vertex",
            b"ply\nformat binary_little_endian 1.0\nelement face 1\n"
            b"property list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n" + bytes([1]) + bytes(4) + bytes(12),
            r"before the vertex element has list properties",
        ),
        (
            "vertex_list",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nproperty list uchar int nbrs\nend_header\n0 0 0 1 0\n",
            r"vertex element has list properties",
        ),
    ]


@pytest.mark.seed(6)
def test_broken_ply_files_give_one_line_format_errors(tmp_path, rng):
    for name, data, pattern in _ply_errors(rng):
        path = tmp_path / f"{name}.ply"
        path.write_bytes(data)
        with pytest.raises(FormatError, match=pattern) as info:
            mio.read(path)
        msg = str(info.value)
        assert msg.startswith(str(path) + ": "), (name, msg)
        assert "\n" not in msg, (name, msg)


def test_ascii_ply_bad_number_names_line_and_property(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 0 0\n0 1.5.2 0\n"
    )
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(FormatError, match=r"line 10: vertex 2 property 'y' is not a number: '1\.5\.2'"):
        mio.read(path)


def test_ascii_ply_list_element_before_vertices_is_skipped_by_lines(tmp_path):
    text = (
        "ply\nformat ascii 1.0\nelement range_grid 2\nproperty list uchar int vertex_indices\n"
        "element vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        "1 0\n0\n0 0 0\n1 2 3\n"
    )
    path = tmp_path / "grid.ply"
    path.write_text(text)
    g = mio.read(path)
    assert np.array_equal(g.points, [[0, 0, 0], [1, 2, 3]])
    mio.write(g.with_points(g.points * 2), path)
    assert path.read_text() == text.replace("1 2 3\n", "2.0 4.0 6.0\n")


def test_corrupt_list_count_is_a_format_error(tmp_path):
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 2\n"
        b"property list uint int vertex_indices\nend_header\n"
    )
    path = tmp_path / "c.ply"
    path.write_bytes(head + bytes(12) + np.array([4_000_000_000], "<u4").tobytes() + bytes(8))
    with pytest.raises(
        FormatError,
        match=r"element 'face' declares 2 records, the file ends after 0 \(byte 180 of 192\): record 0 has a list "
        r"'vertex_indices' of 4000000000 items$",
    ):
        mio.read(path)


# ------------------------------------------------------------------- PLY -> npz -> PLY, metadata
OBJ_INFO = [
    "obj_info is_cyberware_data 0",
    "obj_info num_cols 8",
    "obj_info num_rows 5",
    "obj_info echo_rgb_offset_x 0.013",
]


def range_scan(fmt, rng, face_after_grid=False, cols=8, rows=5):
    """A range scan as a scanner writes it (Stanford's layout): obj_info calibration lines, a
    comment, the vertices (float32 x y z confidence, shortest texts in ASCII) and a range_grid of
    ``cols * rows`` lists of 0 or 1 vertex index; optionally a face element after the grid (a
    variable-length element that is not the last). Returns the bytes and the grid's bytes."""
    hit = rng.random(cols * rows) < 0.6
    n = int(hit.sum())
    vals = (rng.integers(-64, 64, (n, 4)) / 8).astype(np.float32)  # short dyadic texts
    index = np.full(cols * rows, -1)
    index[hit] = np.arange(n)
    faces = np.array([[0, 1, 2], [2, 1, 3]]) if face_after_grid else None
    lines = ["ply", f"format {fmt} 1.0", *OBJ_INFO, "comment scanned by test", f"element vertex {n}"]
    lines += [f"property float {k}" for k in ("x", "y", "z", "confidence")]
    lines += [f"element range_grid {cols * rows}", "property list uchar int vertex_indices"]
    if faces is not None:
        lines += ["comment triangles follow", f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head = ("\n".join(lines + ["end_header"]) + "\n").encode()
    if fmt == "ascii":
        vtext = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in vals).encode()
        grid = "".join("0\n" if k < 0 else f"1 {k}\n" for k in index).encode()
        ftext = b"" if faces is None else "".join("3 " + " ".join(map(str, f)) + "\n" for f in faces).encode()
        return head + vtext + grid + ftext, grid
    e = "<" if fmt == "binary_little_endian" else ">"
    grid = b"".join(b"\0" if k < 0 else b"\1" + np.array([k], e + "i4").tobytes() for k in index)
    fbytes = b""
    if faces is not None:
        frec = np.zeros(len(faces), dtype=[("n", "u1"), ("v", e + "i4", (3,))])
        frec["n"], frec["v"] = 3, faces
        fbytes = frec.tobytes()
    return head + vals.astype(e + "f4").tobytes() + grid + fbytes, grid


def via_npz(tmp_path, src):
    """src -> .npz -> .ply (no --drop-attributes: npz holds everything); the PLY's bytes."""
    assert mio.write(mio.read(src), tmp_path / "via.npz") == []
    back = mio.read(tmp_path / "via.npz")
    assert mio.write(back, tmp_path / "back.ply") == []
    return (tmp_path / "back.ply").read_bytes()


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("face_after_grid", [False, True])
@pytest.mark.seed(20)
def test_range_scan_through_npz_is_byte_identical(tmp_path, rng, fmt, face_after_grid):
    data, grid = range_scan(fmt, rng, face_after_grid)
    src = tmp_path / "scan.ply"
    src.write_bytes(data)
    g = mio.read(src)
    assert g.extras == ()
    assert json.loads(g.metadata["ply/obj_info"]) == OBJ_INFO
    assert json.loads(g.metadata["ply/comments"])[0] == "comment scanned by test"
    assert g.metadata["ply/element/range_grid"] == grid  # the element's bytes, exactly
    assert "ply/element/face" not in g.metadata  # triangles only: carried by faces
    assert (g.faces is not None) == face_after_grid
    layout = json.loads(g.metadata["ply/layout"])
    assert layout["format"] == fmt and [e["name"] for e in layout["elements"]][:2] == ["vertex", "range_grid"]
    # every byte back: the header's lines, the grid, the faces, and the vertex texts (the shortest)
    assert via_npz(tmp_path, src) == data


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.seed(21)
def test_mesh_with_comments_obj_info_and_elements_through_npz(tmp_path, rng, fmt):
    mesh = make_mesh(rng)
    data = ply_bytes(fmt, mesh)  # camera before the vertices, faces with flags, edges, comments between
    src = tmp_path / "m.ply"
    src.write_bytes(data)
    back = via_npz(tmp_path, src)
    if fmt != "ascii":
        assert back == data  # binary: byte-identical
        return
    # ASCII: content-identical. The header, the camera, faces and edges come back byte for byte;
    # the vertex lines hold the same values, in the shortest text that reads back to each (the
    # file's %.9g texts are not kept: npz holds values, not their text)
    h = header_len(data)
    assert back[:h] == data[:h]
    a, b = data[h:].split(b"\n"), back[h:].split(b"\n")
    assert len(a) == len(b) and a[0] == b[0] and a[41:] == b[41:]
    g, g2 = mio.read(src), mio.read(tmp_path / "back.ply")
    assert bits_equal(g2.points, g.points) and bits_equal(g2.normals, g.normals)
    for name, values in g.attributes.items():
        assert bits_equal(g2.attributes[name], values), name
    assert g2.metadata == g.metadata


@pytest.mark.seed(22)
def test_other_formats_refuse_or_list_comments_obj_info_and_elements(tmp_path, rng):
    data, _ = range_scan("binary_little_endian", rng)
    src = tmp_path / "scan.ply"
    src.write_bytes(data)
    g = mio.read(src)
    lost = "confidence, ply/comments, ply/obj_info, ply/element/range_grid"
    with pytest.raises(FormatError, match=rf"the npy format cannot hold {lost} of .*scan\.ply") as info:
        mio.write(g, tmp_path / "o.npy")
    assert "ply/layout" not in str(info.value)  # how the file was laid out is not content
    assert not (tmp_path / "o.npy").exists()
    with pytest.raises(
        FormatError, match=r"the xyz format cannot hold ply/comments, ply/obj_info, ply/element/range_grid"
    ):
        mio.write(g, tmp_path / "o.xyz")
    with pytest.warns(MetadeformWarning, match="dropped ply/comments, ply/obj_info, ply/element/range_grid"):
        dropped = mio.write(g, tmp_path / "o.xyz", drop_attributes=True)
    assert dropped == ["ply/comments", "ply/obj_info", "ply/element/range_grid"]
    assert bits_equal(mio.read(tmp_path / "o.xyz").points.astype(np.float32), g.points)
    # a PLY metadeform wrote (no comment but its own, no other element) converts without a word
    mio.write(mio.Geometry(g.points, attributes=g.attributes), tmp_path / "plain.ply")
    plain = mio.read(tmp_path / "plain.ply")
    assert sorted(plain.metadata) == ["ply/layout"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mio.write(plain, tmp_path / "plain.xyz") == []


@pytest.mark.seed(23)
def test_npz_geometry_changed_since_the_ply_keeps_what_still_fits(tmp_path, rng):
    mesh = make_mesh(rng)
    src = tmp_path / "m.ply"
    src.write_bytes(ply_bytes("binary_little_endian", mesh))
    mio.write(mio.read(src), tmp_path / "m.npz")
    g = mio.read(tmp_path / "m.npz")
    # an attribute gone: a new vertex declaration; comments, obj_info, camera, faces, edges kept
    mio.write(g.without(["label"]), tmp_path / "a.ply")
    a = mio.read(tmp_path / "a.ply")
    assert list(a.attributes) == ["red", "green", "blue", "quality"] and bits_equal(a.points, g.points)
    assert {k: v for k, v in a.metadata.items() if k != "ply/layout"} == {
        k: v for k, v in g.metadata.items() if k != "ply/layout"
    }
    assert b"property int label" not in (tmp_path / "a.ply").read_bytes()[:2000]
    # new triangles: the face element (with its flags) no longer matches them, a plain one replaces it
    faces = g.faces[::-1].copy()
    new = mio.Geometry(g.points, g.normals, faces, attributes=g.attributes, metadata=g.metadata)
    mio.write(new, tmp_path / "b.ply")
    b = mio.read(tmp_path / "b.ply")
    assert np.array_equal(b.faces, faces) and "ply/element/face" not in b.metadata
    assert b.metadata["ply/element/edge"] == g.metadata["ply/element/edge"]
    # without its comments (dropped on the way): the header without them
    mio.write(g.without(["ply/comments"]), tmp_path / "c.ply")
    assert b"comment" not in (tmp_path / "c.ply").read_bytes()[:2000]
    assert json.loads(mio.read(tmp_path / "c.ply").metadata["ply/obj_info"]) == ["obj_info test object"]
    # a broken layout item is one line naming it
    bad = mio.Geometry(g.points, metadata={"ply/layout": b'{"lines": ["ply", "end_header"]}'})
    with pytest.raises(InputError, match=r"metadata\['ply/layout'\]: PLY header has no 'format' line"):
        mio.write(bad, tmp_path / "d.ply")


def test_variable_element_before_another_is_split_exactly_or_refused(tmp_path, rng):
    data, grid = range_scan("binary_big_endian", rng, face_after_grid=True, cols=300, rows=7)
    src = tmp_path / "s.ply"
    src.write_bytes(data)
    g = mio.read(src)
    assert g.metadata["ply/element/range_grid"] == grid and np.array_equal(g.faces, [[0, 1, 2], [2, 1, 3]])
    h = header_len(data)
    cut = data[: len(data) - 26 - 12]  # the faces and the end of the grid gone
    src.write_bytes(cut)
    with pytest.raises(
        FormatError,
        match=rf"element 'range_grid' declares 2100 records, the file ends after \d+ "
        rf"\(byte {len(cut)} of {len(cut)}\)$",
    ):
        mio.read(src)
    assert h < len(cut)


@pytest.mark.seed(24)
def test_batch_format_npz_takes_range_scans_and_gives_them_back(tmp_path, rng):
    from metadeform import batch

    scans = tmp_path / "scans"
    scans.mkdir()
    originals = {}
    for i, fmt in enumerate(FORMATS):
        data, _ = range_scan(fmt, rng, face_after_grid=bool(i % 2))
        (scans / f"s{i}.ply").write_bytes(data)
        originals[f"s{i}"] = data
    still = {"constraints": [{"kind": "point", "center": [0.0, 0, 0], "radius": 3.0, "offset": [0, 0, 0.0]}]}
    rows = batch.run(still, [scans], tmp_path / "npz", jobs=1, format="npz", progress=False)
    assert [r["status"] for r in rows] == ["ok"] * 3, rows
    assert all(r["dropped"] in (None, []) for r in rows), rows
    # nothing moved: npz -> ply gives every file back
    rows = batch.run(still, [tmp_path / "npz"], tmp_path / "ply", jobs=1, format="ply", progress=False)
    assert [r["status"] for r in rows] == ["ok"] * 3, rows
    for name, data in originals.items():
        assert (tmp_path / "ply" / f"{name}.ply").read_bytes() == data, name
