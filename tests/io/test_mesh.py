"""metadeform.io.mesh: STL (binary and ASCII) and OFF keep their files (header, solid names, facet
attribute bytes, comments, colours, face lists), store moved vertices and recompute facet normals,
convert to and from PLY and npz, and broken files give one-line format errors. Files are written and
read back with trimesh, an independent client."""

from __future__ import annotations

import io
import warnings

import meshes
import numpy as np
import pytest
from io_files import bits_equal

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning

trimesh = pytest.importorskip("trimesh")
from trimesh.exchange import stl as tstl  # noqa: E402

RECORD = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


def icosphere(rng, jitter=0.05):
    """An icosahedron (12 vertices, 20 triangles) on the unit sphere, jittered."""
    v, f = meshes.icosphere(subdiv=0)
    return v + rng.normal(scale=jitter, size=v.shape), f


def deform(p):
    """A smooth non-linear map (float64)."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[:, 0] * 1.5 + 0.1 * np.sin(p[:, 1]), p[:, 1] - 0.2 * p[:, 2] ** 2, p[:, 2] + 0.3], axis=1)


def unit_normals(tri):
    tri = np.asarray(tri, dtype=np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


HEADER = b"COLOR=\x11\x22\x33\xff made by a scanner".ljust(80, b"\0")


def binary_stl(rng, v, f):
    """A binary STL written by trimesh, with a custom header and non-zero attribute bytes."""
    data = bytearray(tstl.export_stl(trimesh.Trimesh(v, f, process=False)))
    data[:80] = HEADER
    rec = np.frombuffer(bytes(data), RECORD, offset=84).copy()
    rec["attribute"] = rng.integers(1, 1 << 16, len(rec))
    return bytes(data[:84]) + rec.tobytes()


def ascii_stl(v, f, name="my_part"):
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.metadata["name"] = name
    return tstl.export_stl_ascii(mesh).encode()


def records(data):
    return np.frombuffer(data, RECORD, offset=84)


def one_line(exc_info, path):
    msg = str(exc_info.value)
    assert "\n" not in msg and str(path) in msg, msg
    return msg


# ------------------------------------------------------------------------------------------ STL


@pytest.mark.seed(31)
def test_binary_stl_reads_three_vertices_per_facet_and_round_trips_byte_exact(tmp_path, rng):
    v, f = icosphere(rng)
    data = binary_stl(rng, v, f)
    src = tmp_path / "part.stl"
    src.write_bytes(data)
    g = mio.read(src)
    assert g.format == "stl" and len(g) == 60 and g.points.dtype == np.float32 and g.normals is None
    ref = trimesh.load(src, process=False)  # the same unmerged vertices, in file order
    assert np.array_equal(g.points, ref.vertices.astype(np.float32))
    assert bits_equal(g.points, v[f].reshape(-1, 3).astype(np.float32))
    assert np.array_equal(g.faces, np.arange(60).reshape(20, 3)) and g.faces.dtype == np.int64
    attr = g.attributes["facet_attribute"]
    assert attr.dtype == np.uint16 and np.array_equal(attr, np.repeat(records(data)["attribute"], 3))
    out = tmp_path / "out.stl"
    mio.write(g, out)
    assert out.read_bytes() == data
    mio.write(g.with_points(g.points.astype(np.float64)), out)  # the same values: still byte-exact
    assert out.read_bytes() == data


@pytest.mark.seed(32)
def test_binary_stl_deformed_keeps_header_and_attribute_bytes_and_recomputes_normals(tmp_path, rng):
    v, f = icosphere(rng)
    data = binary_stl(rng, v, f)
    src = tmp_path / "part.stl"
    src.write_bytes(data)
    g = mio.read(src)
    new = deform(g.points)
    out = tmp_path / "out.stl"
    mio.write(g.with_points(new), out)
    got = out.read_bytes()
    assert len(got) == len(data) and got[:84] == data[:84]  # header and facet count
    assert np.array_equal(records(got)["attribute"], records(data)["attribute"])
    back = trimesh.load(out, process=False)
    moved = new.astype(np.float32)
    assert np.array_equal(back.vertices, moved.astype(np.float64))
    raw = tstl.load_stl_binary(io.BytesIO(got))
    expect = unit_normals(moved.reshape(-1, 3, 3)).astype(np.float32)
    np.testing.assert_allclose(raw["face_normals"], expect, rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(raw["face_normals"], axis=1), 1, atol=1e-6)
    assert src.read_bytes() == data  # the input is untouched
    # read back through metadeform: a same-format file again
    g2 = mio.read(out)
    assert bits_equal(g2.points, moved) and np.array_equal(
        g2.attributes["facet_attribute"], g.attributes["facet_attribute"]
    )


@pytest.mark.seed(33)
def test_binary_stl_unmoved_facets_keep_their_bytes_and_degenerate_facets_get_zero_normals(tmp_path, rng):
    v, f = icosphere(rng)
    data = binary_stl(rng, v, f)
    src = tmp_path / "part.stl"
    src.write_bytes(data)
    g = mio.read(src)
    new = g.points.astype(np.float64)
    new[3:6] += [0.5, 0, 0]  # facet 1 moves
    new[9:12] = new[9]  # facet 3 collapses to a point
    new[15:18] = [[0, 0, 0], [1, 1, 1], [2, 2, 2]]  # facet 5 becomes collinear
    out = tmp_path / "out.stl"
    mio.write(g.with_points(new), out)
    before, after = records(data), records(out.read_bytes())
    changed = [1, 3, 5]
    keep = np.setdiff1d(np.arange(20), changed)
    assert after[keep].tobytes() == before[keep].tobytes()
    assert np.array_equal(after["normal"][[3, 5]], np.zeros((2, 3), np.float32))
    np.testing.assert_allclose(after["normal"][1], unit_normals(new[3:6].astype(np.float32)[None])[0], atol=1e-7)
    assert np.array_equal(after["attribute"], before["attribute"])


@pytest.mark.seed(34)
def test_ascii_stl_keeps_solid_name_and_text_and_recomputes_normals(tmp_path, rng):
    v, f = icosphere(rng)
    data = ascii_stl(v, f)
    src = tmp_path / "part.stl"
    src.write_bytes(data)
    g = mio.read(src)
    assert g.points.dtype == np.float64 and len(g) == 60 and g.attributes == {}
    assert np.array_equal(g.points, trimesh.load(src, process=False).vertices)
    out = tmp_path / "out.stl"
    mio.write(g, out)
    assert out.read_bytes() == data
    new = g.points.copy()
    new[:3] = deform(new[:3])  # facet 0 only
    mio.write(g.with_points(new), out)
    text = out.read_text()
    assert text.startswith("solid my_part\n") and text.rstrip().endswith("endsolid")
    facets_before = data.decode().split("endfacet")
    facets_after = text.split("endfacet")
    assert facets_after[1:] == facets_before[1:]  # unmoved facets: the same text
    back = tstl.load_stl_ascii(io.BytesIO(out.read_bytes()))
    assert np.array_equal(back["vertices"], new)
    np.testing.assert_allclose(back["face_normals"][0], unit_normals(new[None, :3])[0], rtol=0, atol=1e-15)
    assert np.array_equal(back["face_normals"][1:], tstl.load_stl_ascii(io.BytesIO(data))["face_normals"][1:])
    # every facet moved
    mio.write(g.with_points(deform(g.points)), out)
    back = trimesh.load(out, process=False)
    assert np.array_equal(back.vertices, deform(g.points))
    np.testing.assert_allclose(back.face_normals, unit_normals(deform(g.points).reshape(-1, 3, 3)), atol=1e-12)
    assert out.read_text().startswith("solid my_part\n")


def test_ascii_stl_in_capitals_with_crlf_keeps_its_text(tmp_path):
    text = (
        b"SOLID Part 1\r\n FACET NORMAL 0 0 1\r\n  OUTER LOOP\r\n   VERTEX 0 0 0\r\n   VERTEX 1 0 0\r\n"
        b"   VERTEX 0 1 0\r\n  ENDLOOP\r\n ENDFACET\r\nENDSOLID Part 1\r\n"
    )
    src = tmp_path / "caps.stl"
    src.write_bytes(text)
    g = mio.read(src)
    assert np.array_equal(g.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    out = tmp_path / "out.stl"
    mio.write(g.with_points(g.points + [0, 0, 2]), out)  # a translation: the normal's value is unchanged
    assert out.read_bytes() == text.replace(b"0 0 0\r", b"0 0 2.0\r").replace(b"1 0 0\r", b"1 0 2.0\r").replace(
        b"0 1 0\r", b"0 1 2.0\r"
    )
    mio.write(g.with_points(g.points[[0, 2, 1]]), out)  # the orientation flips
    assert b"FACET NORMAL 0 0 -1.0\r\n" in out.read_bytes()


@pytest.mark.seed(35)
def test_ascii_stl_with_two_solids_keeps_both(tmp_path, rng):
    v, f = icosphere(rng)
    data = ascii_stl(v, f[:8], "first") + ascii_stl(v + 3, f[8:], "second")
    src = tmp_path / "two.stl"
    src.write_bytes(data)
    g = mio.read(src)
    assert len(g) == 60
    assert np.array_equal(g.points, np.concatenate([v[f[:8]], (v + 3)[f[8:]]]).reshape(-1, 3))
    out = tmp_path / "out.stl"
    mio.write(g.with_points(g.points * 2), out)
    text = out.read_text()
    assert text.count("solid first\n") == 1 and text.count("solid second\n") == 1
    assert np.array_equal(mio.read(out).points, g.points * 2)


@pytest.mark.seed(36)
def test_stl_value_that_does_not_fit_float32_names_the_point(tmp_path, rng):
    v, f = icosphere(rng)
    src = tmp_path / "part.stl"
    src.write_bytes(binary_stl(rng, v, f))
    g = mio.read(src)
    new = g.points.astype(np.float64)
    new[17, 1] = 1e300
    with pytest.raises(InputError, match=r"points\[17\]: y = 1e\+300 does not fit the file's float32"):
        mio.write(g.with_points(new), tmp_path / "out.stl")
    assert not (tmp_path / "out.stl").exists()


@pytest.mark.seed(37)
def test_fresh_stl_from_a_mesh_and_what_it_cannot_hold(tmp_path, rng):
    v, f = icosphere(rng)
    out = tmp_path / "fresh.stl"
    mio.write(mio.Geometry(v, faces=f), out)
    data = out.read_bytes()
    assert len(data) == 84 + 50 * 20 and not data.startswith(b"solid")
    back = trimesh.load(out, process=False)
    assert np.array_equal(back.vertices, v[f].reshape(-1, 3).astype(np.float32))
    raw = tstl.load_stl_binary(io.BytesIO(data))
    np.testing.assert_allclose(raw["face_normals"], unit_normals(v.astype(np.float32)[f]), atol=1e-7)
    # what STL cannot hold: per-vertex normals, attributes, vertices outside every triangle
    g = mio.Geometry(
        np.vstack([v, [[9, 9, 9]]]), normals=np.ones((13, 3)), faces=f, attributes={"quality": np.arange(13.0)}
    )
    with pytest.raises(FormatError, match="cannot hold normals, quality, vertices in no face"):
        mio.write(g, out)
    with pytest.warns(MetadeformWarning, match="dropped normals, quality, vertices in no face"):
        assert mio.write(g, out, drop_attributes=True) == ["normals", "quality", "vertices in no face"]
    assert np.array_equal(mio.read(out).points, v[f].reshape(-1, 3).astype(np.float32))
    with pytest.raises(InputError, match="an STL file holds triangles, and this geometry has no faces"):
        mio.write(mio.Geometry(v), out)
    bad = f.copy()
    bad[19] = [9, 8, 12]
    with pytest.raises(InputError, match=r"faces\[19\]: vertex index 12 is out of range for 12 points"):
        mio.write(mio.Geometry(v, faces=bad), out)


@pytest.mark.seed(38)
def test_stl_through_npz_and_ply_keeps_facet_attribute_bytes(tmp_path, rng):
    v, f = icosphere(rng)
    data = binary_stl(rng, v, f)
    src = tmp_path / "part.stl"
    src.write_bytes(data)
    g = mio.read(src)
    mio.write(g, tmp_path / "part.npz")
    mio.write(mio.read(tmp_path / "part.npz"), tmp_path / "part.ply")
    via = mio.read(tmp_path / "part.ply")
    assert via.attributes["facet_attribute"].dtype == np.uint16
    mio.write(via, tmp_path / "back.stl")
    back = records((tmp_path / "back.stl").read_bytes())
    assert np.array_equal(back["attribute"], records(data)["attribute"])
    assert np.array_equal(back["vertices"], records(data)["vertices"])


@pytest.mark.seed(39)
def test_ply_mesh_to_stl_and_off_and_back(tmp_path, rng):
    v, f = icosphere(rng)
    ply = tmp_path / "m.ply"
    mio.write(mio.Geometry(v, faces=f), ply)
    g = mio.read(ply)
    mio.write(g, tmp_path / "m.off")
    off = mio.read(tmp_path / "m.off")
    assert np.array_equal(off.points, v) and np.array_equal(off.faces, f)
    mio.write(off, tmp_path / "m.stl")
    stl = mio.read(tmp_path / "m.stl")
    assert np.array_equal(stl.points, v[f].reshape(-1, 3).astype(np.float32))
    mio.write(stl, tmp_path / "m2.ply")
    assert np.array_equal(mio.read(tmp_path / "m2.ply").faces, stl.faces)


# ------------------------------------------------------------------------------------------ OFF

COFF = """COFF
# a comment line
# vertices faces edges
6 4 0
0.000000 0.000000 0.000000 255 0 0 255
1.000000 0.000000 0.000000 0 255 0 255   # trailing comment
0.000000 1.000000 0.000000 0 0 255 128

1.000000 1.000000 0.000000 10 20 30 40
0.500000 0.500000 1.000000 1 2 3 4
0.500000 0.500000 -1.00000 5 6 7 8
3 0 1 2
4 0 1 3 2 0.5 0.5 0.5
3 0 1 4
3  1 3 5
"""


def test_coff_round_trip_keeps_colours_comments_and_face_list(tmp_path):
    src = tmp_path / "c.off"
    src.write_text(COFF)
    g = mio.read(src)
    assert g.format == "off" and len(g) == 6 and g.points.dtype == np.float64 and g.normals is None
    colors = g.attributes["colors"]
    assert colors.dtype == np.uint8 and colors.shape == (6, 4)
    assert np.array_equal(colors[:2], [[255, 0, 0, 255], [0, 255, 0, 255]])
    assert np.array_equal(g.faces, [[0, 1, 2], [0, 1, 4], [1, 3, 5]])
    assert g.extras == ("polygon faces", "face colors")
    out = tmp_path / "o.off"
    mio.write(g, out)
    assert out.read_bytes() == src.read_bytes()
    new = g.points.copy()
    new[1] += [0.25, 0, 0]
    new[4] = deform(new[4:5])[0]
    mio.write(g.with_points(new), out)
    before, after = COFF.splitlines(), out.read_text().splitlines()
    assert len(before) == len(after)
    changed = [i for i, (a, b) in enumerate(zip(before, after)) if a != b]
    assert changed == [5, 9]  # the two moved vertices' lines; header, comments, faces unchanged
    assert after[5] == "1.25 0.000000 0.000000 0 255 0 255   # trailing comment"
    assert after[9].endswith(" 1 2 3 4")
    back = mio.read(out)
    assert np.array_equal(back.points, new) and bits_equal(back.attributes["colors"], colors)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tm = trimesh.load(out, process=False)  # trimesh triangulates the quad and drops colours
    assert np.array_equal(tm.vertices, new)


def test_off_with_counts_on_the_keyword_line_and_crlf(tmp_path):
    text = b"# made by hand\r\nOFF 4 2 0\r\n0 0 0\r\n1 0 0\r\n0 1 0\r\n1 1 0\r\n3 0 1 2\r\n3 1 3 2\r\n"
    src = tmp_path / "h.off"
    src.write_bytes(text)
    g = mio.read(src)
    assert np.array_equal(g.faces, [[0, 1, 2], [1, 3, 2]]) and g.attributes == {} and g.extras == ()
    out = tmp_path / "o.off"
    new = g.points.copy()
    new[3] = [2, 2, 0]
    mio.write(g.with_points(new), out)
    assert out.read_bytes() == text.replace(b"1 1 0\r", b"2.0 2.0 0\r")


def test_off_written_by_trimesh_round_trips(tmp_path, rng):
    v, f = icosphere(rng)
    src = tmp_path / "t.off"
    src.write_text(trimesh.exchange.off.export_off(trimesh.Trimesh(v, f, process=False)))
    g = mio.read(src)
    assert np.allclose(g.points, v, rtol=0, atol=1e-9) and np.array_equal(g.faces, f) and g.extras == ()
    out = tmp_path / "o.off"
    mio.write(g.with_points(deform(g.points)), out)
    tm = trimesh.load(out, process=False)
    assert np.array_equal(tm.vertices, deform(g.points)) and np.array_equal(tm.faces, f)


def test_noff_normals_float_colours_and_texture_coordinates(tmp_path):
    text = (
        "STCNOFF 3 1 0\n0 0 0  0 0 1  1.0 0.5 0.0 1.0  0 0\n1 0 0  0 0 1  0 1 0 1  1 0\n"
        "0 1 0  0 0 1  0 0 1 1  0 1\n3 0 1 2\n"
    )
    src = tmp_path / "n.off"
    src.write_text(text)
    g = mio.read(src)
    assert np.array_equal(g.normals, [[0, 0, 1]] * 3)
    assert g.attributes["colors"].dtype == np.float64  # written as 1.0 0.5 ...: float colours
    assert np.array_equal(g.attributes["colors"][0], [1, 0.5, 0, 1])
    assert np.array_equal(g.attributes["texcoords"], [[0, 0], [1, 0], [0, 1]])
    out = tmp_path / "o.off"
    mio.write(g.with_points(g.points + [0, 0, 2], -g.normals), out)
    assert out.read_text().splitlines()[1] == "0 0 2.0  -0.0 -0.0 -1.0  1.0 0.5 0.0 1.0  0 0"
    back = mio.read(out)
    assert np.array_equal(back.normals, -g.normals) and np.array_equal(back.points, g.points + [0, 0, 2])


@pytest.mark.seed(40)
def test_fresh_off_holds_points_colours_and_triangles(tmp_path, rng):
    v, f = icosphere(rng)
    rgb = rng.integers(0, 256, (12, 3)).astype(np.uint8)
    attrs = {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]}  # PLY's colour names
    out = tmp_path / "f.off"
    mio.write(mio.Geometry(v, faces=f, attributes=attrs), out)
    assert out.read_text().startswith("COFF\n12 20 0\n")
    g = mio.read(out)
    assert bits_equal(g.points, v) and np.array_equal(g.faces, f) and bits_equal(g.attributes["colors"], rgb)
    tm = trimesh.load(out, process=False)
    assert np.array_equal(tm.vertices, v) and np.array_equal(tm.faces, f)
    # float colours (N, 4), float32 points, a point cloud
    colors = rng.random((12, 4))
    mio.write(mio.Geometry(v.astype(np.float32), attributes={"colors": colors}), out)
    g = mio.read(out)
    assert bits_equal(g.points.astype(np.float32), v.astype(np.float32))  # float32 text, read as float64
    assert bits_equal(g.attributes["colors"], colors)
    assert g.faces is None
    # normals and other attributes cannot be held
    with pytest.raises(FormatError, match="the off format cannot hold normals, quality"):
        mio.write(mio.Geometry(v, normals=v, attributes={"quality": np.ones(12)}), out)


# --------------------------------------------------------------------------------- broken files


@pytest.mark.seed(41)
def test_truncated_and_corrupt_files_give_one_line(tmp_path, rng):
    v, f = icosphere(rng)
    cases = []
    binary = binary_stl(rng, v, f)
    cases.append(
        (
            "cut.stl",
            binary[:-7],
            r"truncated or corrupt binary STL: the header declares 20 facets "
            r"\(1084 bytes\), the file has 1077 bytes",
        )
    )
    cases.append(("tiny.stl", binary[:40], r"truncated: 40 bytes, less than the 84-byte header"))
    cases.append(("empty.stl", b"", "empty file"))
    text = ascii_stl(v, f)
    cut = text[: text.index(b"vertex", len(text) // 2) + 10]
    cases.append(("cut_ascii.stl", cut, r"truncated: the ASCII STL ends inside facet \d+ \(after \d+ complete"))
    whole = text[: text.rindex(b"endsolid")]
    cases.append(("noend.stl", whole, r"truncated: the ASCII STL has no 'endsolid' after its last facet \(20"))
    off = COFF.split("\n")
    cases.append(
        (
            "few.off",
            "\n".join(off[:7]).encode(),
            r"truncated: the header declares 6 vertices, the file has 3 vertex lines",
        )
    )
    cases.append(
        (
            "nofaces.off",
            "\n".join(off[:14]).encode(),
            r"truncated: the header declares 4 faces, the file has 3 face lines",
        )
    )
    cases.append(
        (
            "bad.off",
            COFF.replace("10 20 30 40", "10 20 30").encode(),
            r"line 9: vertex 3 has 6 values, expected 7 \(x y z r g b \[a\]",
        )
    )
    cases.append(
        (
            "index.off",
            COFF.replace("3  1 3 5", "3  1 3 6").encode(),
            r"face 3 refers to vertex 6, but there are 6 vertices",
        )
    )
    cases.append(
        (
            "word.off",
            COFF.replace("0.500000 0.500000 1.0", "0.500000 x 1.0").encode(),
            r"line 10: vertex 4 value 2 is not a number: 'x'",
        )
    )
    cases.append(
        (
            "twogon.off",
            COFF.replace("3  1 3 5", "2  1 3").encode(),
            r"face 3 declares 2 vertices \(a polygon has 3 or more\)$",
        )
    )
    cases.append(("extra.off", (COFF + "3 0 1 2\n").encode(), r"unexpected data after the 4 faces"))
    cases.append(("ply.off", b"ply\nformat ascii 1.0\n", r"not an OFF file \(the first word is 'ply'"))
    cases.append(("bin.off", b"OFF BINARY\n\0\0\0\3", "binary OFF files are not supported"))
    cases.append(("4d.off", b"4OFF\n1 0 0\n0 0 0 0\n", "4-D and n-D OFF files are not supported"))
    cases.append(("counts.off", b"OFF\n3 x 0\n", r"line 2: expected the counts 'VERTICES FACES EDGES', got '3 x 0'"))
    for name, data, pattern in cases:
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(FormatError, match=pattern) as exc_info:
            mio.read(path)
        one_line(exc_info, path)


@pytest.mark.seed(43)
def test_every_ascii_stl_token_is_in_its_place(tmp_path, rng):
    """A byte flipped into a keyword or a number, a line after 'endsolid', a stray word between
    facets: one line (the bytes of unchanged facets are written back as they are); a solid name
    in UTF-8 is a name."""
    v, f = icosphere(rng)
    text = ascii_stl(v, f).decode()
    lines = text.split("\n")
    k = next(i for i, line in enumerate(lines) if line.strip().startswith("vertex"))
    number = lines[k].split()[2]
    cases = [
        (text.replace("outer loop", "outer lopp", 1), r"line \d+: facet 0: expected 'loop', found 'lopp'$"),
        (
            "\n".join(lines[:k] + [lines[k].replace(number, number + "\u0398", 1)] + lines[k + 1 :]),
            rf"line {k + 1}: facet 0: '.*' is not a number$",
        ),
        (text + "junk\n", r"line \d+: unexpected 'junk' \(not part of a facet, a 'solid' or an 'endsolid' line\)$"),
        (text.replace("endfacet\n", "endfacet\nhello\n", 1), r"unexpected 'hello'"),
        (text.replace("endloop", "endloop 7", 1), r"facet 0: expected 'endfacet', found '7'$"),
    ]
    path = tmp_path / "bad.stl"
    for data, pattern in cases:
        path.write_bytes(data.encode())
        with pytest.raises(FormatError, match=pattern) as exc_info:
            mio.read(path)
        one_line(exc_info, path)
    path.write_bytes(ascii_stl(v, f, name="pi\u00e8ce").replace(b"\n", b"\r\n"))
    assert len(mio.read(path).points) == 3 * len(f)


@pytest.mark.seed(42)
def test_points_changed_in_place_are_written(tmp_path, rng):
    v, f = icosphere(rng)
    for name, data in (("b.stl", binary_stl(rng, v, f)), ("a.stl", ascii_stl(v, f)), ("c.off", COFF.encode())):
        src = tmp_path / name
        src.write_bytes(data)
        g = mio.read(src)
        g.points[0] = [7, 8, 9]
        out = tmp_path / f"o_{name}"
        mio.write(g, out)
        assert np.array_equal(mio.read(out).points[0], [7, 8, 9]), name
