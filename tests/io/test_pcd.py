"""metadeform.io.pcd: PCD files in the three encodings, written and read back with pypcd4 as the
independent client: every field kept bit for bit, moved coordinates re-stored in the field's type,
the header (VIEWPOINT, WIDTH/HEIGHT) and the encoding kept, broken files giving one line, binary
files streamed chunk by chunk to the same bytes as the whole-file write."""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
from io_files import bits_equal

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning

pypcd4 = pytest.importorskip("pypcd4")
lzf = pytest.importorskip("lzf")

ENCODINGS = ["ascii", "binary", "binary_compressed"]
FIELDS = ("x", "y", "z", "normal_x", "normal_y", "normal_z", "intensity", "rgb", "ring")
TYPES = ("F",) * 8 + ("U",)
SIZES = (4,) * 8 + (2,)
VIEWPOINT = (1.5, -2.0, 0.25, 0.5, 0.5, -0.5, 0.5)


def make_cloud(rng, n=5000):
    """Per-field values (quantized so that LZF compresses them)."""
    q = lambda a, s: (np.round(a * s) / s).astype(np.float32)  # noqa: E731
    xyz = q(rng.standard_normal((n, 3)) * 4, 64)
    nrm = q(rng.standard_normal((n, 3)), 16)
    colors = rng.integers(0, 4, (n, 3)) * 64
    return {
        "x": xyz[:, 0],
        "y": xyz[:, 1],
        "z": xyz[:, 2],
        "normal_x": nrm[:, 0],
        "normal_y": nrm[:, 1],
        "normal_z": nrm[:, 2],
        "intensity": q(rng.random(n), 32),
        "rgb": pypcd4.PointCloud.encode_rgb(colors),
        "ring": (np.arange(n) % 32).astype(np.uint16),
    }


def save(
    path,
    cloud,
    encoding,
    fields=FIELDS,
    types=TYPES,
    sizes=SIZES,
    counts=None,
    width=100,
    height=50,
    viewpoint=VIEWPOINT,
):
    """A PCD file written by pypcd4 (organized ``width`` x ``height`` by default)."""
    n = len(cloud[fields[0]])
    counts = counts or (1,) * len(fields)
    meta = pypcd4.MetaData.model_validate(
        {
            "fields": fields,
            "size": sizes,
            "type": types,
            "count": counts,
            "points": n,
            "width": width,
            "height": height,
            "viewpoint": viewpoint,
        }
    )
    columns = []
    for name, k in zip(fields, counts):
        v = cloud[name]
        columns += [v] if k == 1 else [v[:, j] for j in range(k)]
    pc = pypcd4.PointCloud(meta, np.rec.fromarrays(columns, dtype=meta.build_dtype()))
    pc.save(str(path), encoding=pypcd4.Encoding(encoding))
    data = path.read_bytes()
    assert f"DATA {encoding}\n".encode() in data[:1000], "pypcd4 fell back to another encoding"
    return data


def header_of(data):
    i = data.index(b"DATA ")
    return data[: data.index(b"\n", i) + 1]


def pcd_file(tmp_path, rng, encoding, n=5000, **kw):
    cloud = make_cloud(rng, n)
    src = tmp_path / f"in_{encoding}.pcd"
    data = save(src, cloud, encoding, **kw)
    return src, data, cloud


def stacked(cloud, names):
    return np.stack([cloud[k] for k in names], axis=1)


# ------------------------------------------------------------------------------------------ reading


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.seed(1)
def test_read_every_field_with_its_type(tmp_path, rng, encoding):
    src, _, cloud = pcd_file(tmp_path, rng, encoding)
    g = mio.read(src)
    ref = pypcd4.PointCloud.from_path(src).pc_data  # the library's own decode of the file
    assert g.format == "pcd" and g.source == str(src) and len(g) == 5000 and g.faces is None
    assert g.points.dtype == np.float32 and g.normals.dtype == np.float32
    assert bits_equal(g.points, stacked(ref, ("x", "y", "z")))
    assert bits_equal(g.normals, stacked(ref, ("normal_x", "normal_y", "normal_z")))
    assert list(g.attributes) == ["intensity", "rgb", "ring"] and g.extras == ()
    for name in ("intensity", "rgb", "ring"):
        assert bits_equal(g.attributes[name], np.asarray(ref[name])), name
    assert g.attributes["rgb"].dtype == np.float32 and g.attributes["ring"].dtype == np.uint16
    assert bits_equal(g.points, stacked(cloud, ("x", "y", "z")))  # the values are exact in every encoding


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
@pytest.mark.seed(2)
def test_count_k_field_is_an_n_by_k_attribute(tmp_path, rng, encoding):
    cloud = make_cloud(rng, 300)
    cloud["hist"] = rng.integers(-5, 5, (300, 4)).astype(np.int16)
    fields, types, sizes = ("x", "y", "z", "hist", "ring"), ("F", "F", "F", "I", "U"), (4, 4, 4, 2, 2)
    src = tmp_path / "h.pcd"
    save(src, cloud, encoding, fields, types, sizes, counts=(1, 1, 1, 4, 1), width=300, height=1)
    g = mio.read(src)
    assert g.normals is None and g.attributes["hist"].shape == (300, 4)
    assert bits_equal(g.attributes["hist"], cloud["hist"]) and bits_equal(g.attributes["ring"], cloud["ring"])
    mio.write(g.with_points(g.points + 1), tmp_path / "o.pcd")
    back = pypcd4.PointCloud.from_path(tmp_path / "o.pcd")
    assert back.metadata.count == (1, 1, 1, 4, 1)
    assert bits_equal(back.numpy([f"hist__{j:04d}" for j in range(4)]).astype(np.int16), cloud["hist"])


@pytest.mark.seed(3)
def test_compressed_count_k_field_follows_pcl_layout(tmp_path, rng):
    # PCL stores a COUNT k field of binary_compressed data as one block of N records of k values.
    n = 200
    xyz = rng.standard_normal((n, 3)).astype(np.float32)
    sig = rng.random((n, 33)).astype(np.float32)
    head = (
        b"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z fpfh\nSIZE 4 4 4 4\n"
        b"TYPE F F F F\nCOUNT 1 1 1 33\nWIDTH 200\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 200\n"
        b"DATA binary_compressed\n"
    )
    raw = b"".join(np.ascontiguousarray(a).tobytes() for a in (xyz[:, 0], xyz[:, 1], xyz[:, 2], sig))
    comp = lzf.compress(raw, 2 * len(raw))
    src = tmp_path / "fpfh.pcd"
    src.write_bytes(head + struct.pack("<II", len(comp), len(raw)) + comp)
    g = mio.read(src)
    assert bits_equal(g.points, xyz) and bits_equal(g.attributes["fpfh"], sig)
    out = tmp_path / "o.pcd"
    mio.write(g.with_points(g.points * 2), out)
    got = out.read_bytes()
    assert got.startswith(head)
    csize, usize = struct.unpack_from("<II", got, len(head))
    back = lzf.decompress(got[len(head) + 8 : len(head) + 8 + csize], usize)
    assert back[3 * 4 * n :] == raw[3 * 4 * n :]  # the signature block: the same bytes
    assert bits_equal(np.frombuffer(back, np.float32, 3 * n).reshape(3, n).T, xyz * 2)


def test_padding_fields_and_nx_names(tmp_path):
    n = 4
    rec = np.zeros(
        n,
        dtype=[
            ("x", "<f8"),
            ("y", "<f8"),
            ("z", "<f8"),
            ("_", "u1", (4,)),
            ("nx", "<f4"),
            ("ny", "<f4"),
            ("nz", "<f4"),
            ("label", "<u4"),
        ],
    )
    rec["x"], rec["y"], rec["z"] = np.arange(4.0), 2.0, -1.0
    rec["_"] = 0xAB
    rec["nz"] = 1
    rec["label"] = [7, 8, 9, 10]
    head = (
        b"VERSION .7\nFIELDS x y z _ nx ny nz label\nSIZE 8 8 8 1 4 4 4 4\nTYPE F F F U F F F U\n"
        b"COUNT 1 1 1 4 1 1 1 1\nWIDTH 4\nHEIGHT 1\nPOINTS 4\nDATA binary\n"
    )
    src = tmp_path / "pad.pcd"
    src.write_bytes(head + rec.tobytes())
    g = mio.read(src)
    assert g.points.dtype == np.float64 and g.normals.dtype == np.float32
    assert list(g.attributes) == ["label"] and g.attributes["label"].dtype == np.uint32
    mio.write(g.with_points(g.points + 0.5, -g.normals), tmp_path / "o.pcd")
    got = (tmp_path / "o.pcd").read_bytes()
    assert got.startswith(head) and len(got) == len(src.read_bytes())
    back = np.frombuffer(got, rec.dtype, n, len(head))
    assert (back["_"] == 0xAB).all() and bits_equal(back["label"], rec["label"])
    assert bits_equal(back["x"], rec["x"] + 0.5) and bits_equal(back["nz"], -rec["nz"])


# ------------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.seed(4)
def test_unchanged_round_trip_is_byte_exact(tmp_path, rng, encoding):
    src, data, _ = pcd_file(tmp_path, rng, encoding)
    g = mio.read(src)
    out = tmp_path / "out.pcd"
    mio.write(g, out)
    assert out.read_bytes() == data
    mio.write(g.with_points(g.points.astype(np.float64), g.normals.copy()), out)  # equal values
    assert out.read_bytes() == data


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.seed(5)
def test_moved_points_keep_every_other_field_bit_for_bit(tmp_path, rng, encoding):
    src, data, cloud = pcd_file(tmp_path, rng, encoding)
    ref = pypcd4.PointCloud.from_path(src).pc_data  # (pypcd4's ascii text of rgb is "%.10f": 0.0000000000)
    g = mio.read(src)
    new = g.points.astype(np.float64) * 1.5 + np.array([0.1, -7.0, 1e3])
    new_normals = g.normals[:, [1, 2, 0]]
    out = tmp_path / "out.pcd"
    mio.write(g.with_points(new, new_normals), out)
    got = out.read_bytes()
    assert header_of(got) == header_of(data)  # VIEWPOINT, WIDTH/HEIGHT, DATA kept byte for byte
    back = pypcd4.PointCloud.from_path(out)
    meta = back.metadata
    assert (meta.width, meta.height, meta.viewpoint, meta.data.value) == (100, 50, VIEWPOINT, encoding)
    assert meta.fields == FIELDS and meta.type == TYPES and meta.size == SIZES
    rec = back.pc_data
    assert bits_equal(stacked(rec, ("x", "y", "z")), new.astype(np.float32))
    assert bits_equal(stacked(rec, ("normal_x", "normal_y", "normal_z")), new_normals)
    for name in ("intensity", "rgb", "ring"):
        assert bits_equal(np.asarray(rec[name]), np.asarray(ref[name])), name
        assert encoding == "ascii" or bits_equal(np.asarray(rec[name]), cloud[name]), name
    g2 = mio.read(out)
    assert bits_equal(g2.points, new.astype(np.float32)) and bits_equal(g2.normals, new_normals)
    if encoding == "binary":
        assert len(got) == len(data)
        h = len(header_of(data))
        dt = np.dtype([(k, "<f4") for k in FIELDS[:8]] + [("ring", "<u2")])
        before, after = np.frombuffer(data, dt, 5000, h), np.frombuffer(got, dt, 5000, h)
        for name in ("intensity", "rgb", "ring"):
            assert after[name].tobytes() == before[name].tobytes()
    assert src.read_bytes() == data  # the input is untouched


@pytest.mark.seed(6)
def test_ascii_keeps_the_text_of_every_unchanged_value(tmp_path, rng):
    src, data, _ = pcd_file(tmp_path, rng, "ascii")
    g = mio.read(src)
    new = g.points.copy()
    new[17] = [0.1, -2.5, 1e-3]
    out = tmp_path / "out.pcd"
    mio.write(g.with_points(new), out)
    lines_in, lines_out = data.split(b"\n"), out.read_bytes().split(b"\n")
    h = header_of(data).count(b"\n")
    changed = [i for i, (a, b) in enumerate(zip(lines_in, lines_out)) if a != b]
    assert changed == [h + 17] and len(lines_in) == len(lines_out)
    tokens_in, tokens_out = lines_in[h + 17].split(b" "), lines_out[h + 17].split(b" ")
    assert tokens_out[3:] == tokens_in[3:]  # normals, intensity, rgb, ring: their exact text
    assert tokens_out[:3] == [b"0.1", b"-2.5", b"0.001"]  # the shortest text of the float32 values
    assert bits_equal(mio.read(out).points[17], np.array([0.1, -2.5, 1e-3], np.float32))


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.seed(7)
def test_float32_overflow_names_the_point(tmp_path, rng, encoding):
    src, _, _ = pcd_file(tmp_path, rng, encoding, n=100, width=100, height=1)
    g = mio.read(src)
    new = g.points.astype(np.float64)
    new[17, 0] = 1e300
    out = tmp_path / "out.pcd"
    with pytest.raises(InputError, match=r"points\[17\]: x = 1e\+300 does not fit the file's float32"):
        mio.write(g.with_points(new), out)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == [src.name]


# --------------------------------------------------------------------------------------- bad files


def one_line_error(path, pattern):
    with pytest.raises(FormatError, match=pattern) as info:
        mio.read(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    return msg


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.seed(8)
def test_truncated_copies_give_one_line(tmp_path, rng, encoding):
    _src, data, _ = pcd_file(tmp_path, rng, encoding, n=1000, width=1000, height=1)
    h = len(header_of(data))
    cut = tmp_path / "cut.pcd"
    cut.write_bytes(data[: h // 2])
    one_line_error(cut, "truncated: the header ends before its DATA line")
    cut.write_bytes(data[: h + (len(data) - h) // 2])
    expect = {
        "ascii": "truncated: the header declares 1000 points, the file holds 500 lines|line 5..: point 499",
        "binary": r"truncated: the header declares 1000 points \(34000 bytes of binary data\), the file has "
        r"17000 bytes",
        "binary_compressed": r"truncated: the compressed block declares \d+ bytes, the file has \d+",
    }
    one_line_error(cut, expect[encoding])
    cut.write_bytes(data[: h + 3])
    one_line_error(cut, "truncated|wrong counts|line 12: point 0 has 1 values")
    if encoding == "binary":
        with pytest.raises(FormatError, match="truncated: the header declares 1000 points"):
            mio.open(cut)


@pytest.mark.seed(9)
def test_corrupt_and_inconsistent_files(tmp_path, rng):
    _src, data, _ = pcd_file(tmp_path, rng, "binary_compressed", n=1000, width=1000, height=1)
    h = len(header_of(data))
    bad = tmp_path / "bad.pcd"
    broken = bytearray(data)
    broken[h + 8 : h + 40] = b"\xff" * 32
    bad.write_bytes(bytes(broken))
    one_line_error(bad, "corrupt compressed block")
    broken = bytearray(data)
    struct.pack_into("<I", broken, h + 4, 999)
    bad.write_bytes(bytes(broken))
    one_line_error(
        bad,
        r"wrong counts: the compressed block holds 999 bytes of data, the header declares 1000 "
        r"points of 34 bytes",
    )
    bad.write_bytes(data.replace(b"POINTS 1000", b"POINTS 900"))
    one_line_error(bad, "wrong counts: WIDTH 1000 x HEIGHT 1 = 1000, but POINTS is 900")
    bad.write_bytes(data.replace(b"SIZE 4 4 4 4 4 4 4 4 2", b"SIZE 4 4 4 4 4 4 4 2"))
    one_line_error(bad, "SIZE has 8 values for 9 FIELDS")
    bad.write_bytes(data.replace(b"TYPE F", b"TYPE Q"))
    one_line_error(bad, "field 'x' has TYPE Q SIZE 4, which PCD does not define")
    bad.write_bytes(data.replace(b"DATA binary_compressed", b"DATA zip"))
    one_line_error(bad, "unsupported DATA 'zip'")
    bad.write_bytes(data.replace(b"FIELDS x ", b"FIELDS q "))
    one_line_error(bad, "PCD file has no field 'x'")
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(rng.integers(0, 256, 200, dtype=np.uint8)))
    one_line_error(bad, r"not a PCD file \(no VERSION/FIELDS header\)")
    _asc, adata, _ = pcd_file(tmp_path, rng, "ascii", n=50, width=50, height=1)
    lines = adata.split(b"\n")
    hl = header_of(adata).count(b"\n")
    lines[hl + 3] = lines[hl + 3] + b" 7"
    bad.write_bytes(b"\n".join(lines))
    one_line_error(bad, rf"line {hl + 4}: point 3 has 10 values, expected 9")
    lines = adata.split(b"\n")
    tokens = lines[hl + 5].split(b" ")
    lines[hl + 5] = b" ".join([tokens[0], b"abc", *tokens[2:]])
    bad.write_bytes(b"\n".join(lines))
    one_line_error(bad, rf"line {hl + 6}: point 5 field 'y' is not a number: 'abc'")
    bad.write_bytes(adata + adata[len(header_of(adata)) :])
    one_line_error(bad, "wrong counts: the file holds 100 lines of points, the header declares 50")


# --------------------------------------------------------------------------------------- streaming


@pytest.mark.seed(10)
def test_streaming_binary_equals_the_whole_file_write(tmp_path, rng):
    src, _data, _ = pcd_file(tmp_path, rng, "binary", n=10_000, width=100, height=100)
    whole = mio.read(src)
    shift = np.array([0.5, -1.25, 3.0])
    mio.write(whole.with_points(whole.points * 1.1 + shift, -whole.normals), tmp_path / "whole.pcd")
    out = tmp_path / "stream.pcd"
    seen = []
    with mio.open(src) as reader, reader.writer(out) as writer:
        assert reader.n_points == 10_000 and reader.has_normals
        assert reader.attributes == {"intensity": np.float32, "rgb": np.float32, "ring": np.uint16}
        for chunk in reader.chunks(1000):
            assert len(chunk) <= 1000 and chunk.points.dtype == np.float32
            seen.append(chunk.start)
            for name in ("intensity", "rgb", "ring"):
                assert bits_equal(chunk.attributes[name], whole.attributes[name][chunk.start : chunk.start + 1000])
            writer.write(chunk, chunk.points * 1.1 + shift, -chunk.normals)
    assert seen == list(range(0, 10_000, 1000))
    assert out.read_bytes() == (tmp_path / "whole.pcd").read_bytes()
    back = pypcd4.PointCloud.from_path(out)
    assert (back.metadata.width, back.metadata.height) == (100, 100)
    assert bits_equal(stacked(back.pc_data, ("x", "y", "z")), (whole.points * 1.1 + shift).astype(np.float32))


@pytest.mark.seed(11)
def test_streaming_writer_checks_and_aborts(tmp_path, rng):
    src, _, _ = pcd_file(tmp_path, rng, "binary", n=3000, width=3000, height=1)
    out = tmp_path / "out.pcd"
    with mio.open(src) as reader:
        chunks = list(reader.chunks(1000))
        w = reader.writer(out)
        with pytest.raises(InputError, match="starts at point 1000, expected 0"):
            w.write(chunks[1], chunks[1].points)
        w.write(chunks[0], chunks[0].points)
        with pytest.raises(InputError, match="only 1000 of the 3000 points were written"):
            w.commit()
        with pytest.raises(RuntimeError), reader.writer(out) as w2:
            w2.write(chunks[0], chunks[0].points)
            raise RuntimeError("stop")
        bad = chunks[0].points.astype(np.float64)
        bad[5, 2] = -1e300
        with pytest.raises(InputError, match=r"points\[5\]: z = -1e\+300 does not fit"), reader.writer(out) as w3:
            w3.write(chunks[0], bad)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == [src.name]


@pytest.mark.parametrize("encoding", ["ascii", "binary_compressed"])
@pytest.mark.seed(12)
def test_ascii_and_compressed_are_streamed_whole(tmp_path, rng, encoding):
    src, _data, _ = pcd_file(tmp_path, rng, encoding, n=2000, width=2000, height=1)
    out = tmp_path / "out.pcd"
    with mio.open(src) as reader, reader.writer(out) as writer:
        chunks = list(reader.chunks(500))
        assert len(chunks) == 1 and len(chunks[0]) == 2000
        writer.write(chunks[0], chunks[0].points + 1)
    g = mio.read(src)
    mio.write(g.with_points(g.points + 1), tmp_path / "whole.pcd")
    assert out.read_bytes() == (tmp_path / "whole.pcd").read_bytes()


# -------------------------------------------------------------------------------------- conversions


@pytest.mark.seed(13)
def test_fresh_write_holds_every_numeric_attribute(tmp_path, rng):
    n = 500
    g = mio.Geometry(
        rng.standard_normal((n, 3)),
        rng.standard_normal((n, 3)).astype(np.float32),
        faces=rng.integers(0, n, (10, 3)),
        attributes={
            "intensity": rng.random(n).astype(np.float32),
            "ring": rng.integers(0, 64, n).astype(np.uint16),
            "gps_time": rng.random(n) * 1e9,
            "id": rng.integers(-(2**62), 2**62, n),
            "hist": rng.integers(0, 255, (n, 5)).astype(np.uint8),
            "be": rng.random(n).astype(">f4"),
            "flag": rng.random(n) > 0.5,
            "half": rng.random(n).astype(np.float16),
            "my name": np.zeros(n),
            "x": np.zeros(n),
        },
    )
    from metadeform.io import pcd

    assert pcd.lost(g) == ["faces", "flag", "half", "my name", "x"]
    out = tmp_path / "fresh.pcd"
    with pytest.raises(FormatError, match="cannot hold faces, flag, half, my name, x"):
        mio.write(g, out)
    with pytest.warns(MetadeformWarning, match="dropped faces, flag, half, my name, x"):
        assert mio.write(g, out, drop_attributes=True) == ["faces", "flag", "half", "my name", "x"]
    back = pypcd4.PointCloud.from_path(out)
    meta = back.metadata
    assert meta.data.value == "binary" and (meta.width, meta.height) == (n, 1)
    assert meta.fields == (
        "x",
        "y",
        "z",
        "normal_x",
        "normal_y",
        "normal_z",
        "intensity",
        "ring",
        "gps_time",
        "id",
        "hist",
        "be",
    )
    assert meta.type == ("F",) * 7 + ("U", "F", "I", "U", "F")
    assert meta.size == (8, 8, 8, 4, 4, 4, 4, 2, 8, 8, 1, 4) and meta.count == (1,) * 10 + (5, 1)
    assert bits_equal(back.numpy(("x", "y", "z")), g.points)
    r = mio.read(out)
    assert bits_equal(r.points, g.points) and bits_equal(r.normals, g.normals)
    for name in ("intensity", "ring", "gps_time", "id", "hist"):
        assert bits_equal(r.attributes[name], g.attributes[name]), name
    assert bits_equal(r.attributes["be"], g.attributes["be"].astype(np.float32))


@pytest.mark.seed(14)
def test_pcd_to_ply_and_back_keeps_fields_and_types(tmp_path, rng):
    src, _, cloud = pcd_file(tmp_path, rng, "binary")
    g = mio.read(src)
    ply = tmp_path / "c.ply"
    # an organized cloud seen from a viewpoint: PLY has no place for WIDTH x HEIGHT and VIEWPOINT
    with pytest.raises(
        FormatError, match=r"the ply format cannot hold pcd/header of .*; write a format that holds them \(pcd, npz\)"
    ):
        mio.write(g, ply)
    with pytest.warns(MetadeformWarning, match="dropped pcd/header"):
        assert mio.write(g, ply, drop_attributes=True) == ["pcd/header"]
    p = mio.read(ply)
    assert bits_equal(p.points, g.points) and bits_equal(p.normals, g.normals)
    for name in ("intensity", "rgb", "ring"):
        assert bits_equal(p.attributes[name], g.attributes[name]), name
    back = tmp_path / "back.pcd"
    mio.write(p, back)
    r = pypcd4.PointCloud.from_path(back)
    assert r.metadata.fields == FIELDS and r.metadata.type == TYPES and r.metadata.size == SIZES
    for name in FIELDS:
        assert bits_equal(np.asarray(r.pc_data[name]), cloud[name]), name


@pytest.mark.seed(15)
def test_pcd_to_npz_and_back_keeps_fields_and_types(tmp_path, rng):
    if "npz" not in mio.FORMATS:
        pytest.skip("the npz format is not in metadeform.io yet")
    src, _, cloud = pcd_file(tmp_path, rng, "binary_compressed")
    g = mio.read(src)
    npz = tmp_path / "c.npz"
    mio.write(g, npz)
    z = mio.read(npz)
    for name in ("intensity", "rgb", "ring"):
        assert bits_equal(z.attributes[name], g.attributes[name]), name
    back = tmp_path / "back.pcd"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mio.write(z, back)
    r = mio.read(back)
    assert bits_equal(r.points, g.points) and bits_equal(r.normals, g.normals)
    for name in ("intensity", "rgb", "ring"):
        assert bits_equal(r.attributes[name], cloud[name]), name


def test_pcd_is_in_the_format_table():
    assert mio.EXTENSIONS[".pcd"] == "pcd" and mio.FORMATS["pcd"].open is not None


# ------------------------------------------------------------------- PDAL's fields, PCD -> npz -> PCD
def pdal_pcd(path, rng, encoding, n=300):
    """A PCD as PDAL's writers.pcd writes one: fields named as PDAL's dimensions (``X Y Z``,
    ``Intensity``...), X Y Z as F 4 and the others as F 8, VIEWPOINT in fixed notation; ascii
    values with 2 decimals, each followed by a space."""
    xyz = (rng.integers(-4000, 4000, (n, 3)) / 100).astype(np.float32)
    intensity = rng.integers(0, 65535, n).astype(np.float64)
    returns = rng.integers(1, 4, n).astype(np.float64)
    head = (
        "VERSION 0.7\nFIELDS X Y Z Intensity ReturnNumber\nSIZE 4 4 4 8 8\nTYPE F F F F F\nCOUNT 1 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0.000000 0.000000 0.000000 1.000000 0.000000 0.000000 0.000000\n"
        f"POINTS {n}\nDATA {encoding}\n"
    ).encode()
    if encoding == "ascii":
        rows = [f"{a:.2f} {b:.2f} {c:.2f} {i:.2f} {r:.2f} \n" for (a, b, c), i, r in zip(xyz, intensity, returns)]
        body = "".join(rows).encode()
    else:
        rec = np.zeros(
            n, dtype=[("X", "<f4"), ("Y", "<f4"), ("Z", "<f4"), ("Intensity", "<f8"), ("ReturnNumber", "<f8")]
        )
        rec["X"], rec["Y"], rec["Z"], rec["Intensity"], rec["ReturnNumber"] = *xyz.T, intensity, returns
        body = rec.tobytes()
    path.write_bytes(head + body)
    return head + body, xyz, {"Intensity": intensity, "ReturnNumber": returns}


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
@pytest.mark.seed(30)
def test_pdal_upper_case_fields_are_read_and_written_back_as_they_came(tmp_path, rng, encoding):
    data, xyz, attrs = pdal_pcd(tmp_path / "pdal.pcd", rng, encoding)
    g = mio.read(tmp_path / "pdal.pcd")
    assert bits_equal(g.points, xyz) and g.normals is None
    assert list(g.attributes) == ["Intensity", "ReturnNumber"]
    for name, values in attrs.items():
        assert bits_equal(g.attributes[name], values), name
    assert sorted(g.metadata) == ["pcd/layout"]  # not organized, identity viewpoint: nothing else
    layout = json.loads(g.metadata["pcd/layout"])
    assert layout["FIELDS"] == ["X", "Y", "Z", "Intensity", "ReturnNumber"] and layout["DATA"] == encoding
    # deformed and written back: the header byte for byte (X Y Z as spelled), every other value kept
    mio.write(g.with_points(g.points + np.float32(0.5)), tmp_path / "moved.pcd")
    got = (tmp_path / "moved.pcd").read_bytes()
    assert header_of(got) == header_of(data)
    back = mio.read(tmp_path / "moved.pcd")
    assert bits_equal(back.points, xyz + np.float32(0.5))
    for name, values in attrs.items():
        assert bits_equal(back.attributes[name], values), name
    if encoding == "ascii":  # PDAL's texts of the other fields, trailing spaces included
        rows_a, rows_b = data.split(b"\n")[10:-1], got.split(b"\n")[10:-1]
        assert [r.split(b" ")[3:] for r in rows_a] == [r.split(b" ")[3:] for r in rows_b]
    # streamed (binary: chunk by chunk), the same bytes
    with mio.open(tmp_path / "pdal.pcd") as reader, reader.writer(tmp_path / "streamed.pcd") as writer:
        for chunk in reader.chunks(70):
            writer.write(chunk, chunk.points + np.float32(0.5))
    assert (tmp_path / "streamed.pcd").read_bytes() == got


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
@pytest.mark.seed(31)
def test_pdal_pcd_through_npz_keeps_its_header(tmp_path, rng, encoding):
    data, xyz, attrs = pdal_pcd(tmp_path / "pdal.pcd", rng, encoding)
    assert mio.write(mio.read(tmp_path / "pdal.pcd"), tmp_path / "p.npz") == []
    assert mio.write(mio.read(tmp_path / "p.npz"), tmp_path / "back.pcd") == []
    got = (tmp_path / "back.pcd").read_bytes()
    if encoding == "binary":
        assert got == data  # byte-identical
        return
    # ascii: the header byte for byte; the values the same, in their shortest texts (npz holds
    # values, not PDAL's 2-decimal texts): content-identical
    assert header_of(got) == header_of(data)
    back = mio.read(tmp_path / "back.pcd")
    assert bits_equal(back.points, xyz)
    for name, values in attrs.items():
        assert bits_equal(back.attributes[name], values), name
    # and PDAL's text to xyz: nothing of the header is content here, nothing is refused
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mio.write(mio.read(tmp_path / "pdal.pcd"), tmp_path / "p.xyz") == []


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.seed(32)
def test_organized_cloud_through_npz_keeps_width_height_viewpoint_and_encoding(tmp_path, rng, encoding):
    src, data, _ = pcd_file(tmp_path, rng, encoding)  # pypcd4's: 100 x 50, a viewpoint
    g = mio.read(src)
    assert json.loads(g.metadata["pcd/header"]) == {"WIDTH": 100, "HEIGHT": 50, "VIEWPOINT": list(VIEWPOINT)}
    mio.write(g, tmp_path / "c.npz")
    z = mio.read(tmp_path / "c.npz")
    mio.write(z, tmp_path / "back.pcd")
    got = (tmp_path / "back.pcd").read_bytes()
    assert header_of(got) == header_of(data)
    if encoding != "ascii":  # binary; binary_compressed: the same LZF codec as pypcd4's
        assert got == data
    r, ref = (pypcd4.PointCloud.from_path(p).pc_data for p in (tmp_path / "back.pcd", src))
    for name in FIELDS:  # (pypcd4's ascii has 10 decimals: the file's packed rgb floats are 0)
        assert bits_equal(np.asarray(r[name]), np.asarray(ref[name])), name
    # one field fewer: a new header, composed by pypcd4, still 100 x 50 from the same viewpoint
    mio.write(z.without(["ring"]), tmp_path / "less.pcd")
    meta = pypcd4.PointCloud.from_path(tmp_path / "less.pcd").metadata
    assert (meta.width, meta.height, meta.viewpoint, meta.data.value) == (100, 50, VIEWPOINT, encoding)
    assert meta.fields == FIELDS[:-1]
    # other formats cannot hold the grid and the viewpoint: refused, or dropped when asked
    with pytest.raises(FormatError, match=r"the xyz format cannot hold pcd/header of .*in_"):
        mio.write(g, tmp_path / "c.xyz")
    with pytest.warns(MetadeformWarning, match=r"dropped pcd/header"):
        assert mio.write(g, tmp_path / "c.xyz", drop_attributes=True) == ["pcd/header"]


def test_normal_field_case_variants_are_the_normals(tmp_path):
    head = (
        b"# .PCD v0.7 - Point Cloud Data file format\nVERSION .7\nFIELDS x y z Normal_X Normal_Y Normal_Z\n"
        b"SIZE 4 4 4 4 4 4\nTYPE F F F F F F\nCOUNT 1 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
        b"POINTS 2\nDATA ascii\n"
    )
    src = tmp_path / "n.pcd"
    src.write_bytes(head + b"0 0 0 0 0 1\n1 0 0 1 0 0\n")
    g = mio.read(src)
    assert np.array_equal(g.normals, [[0, 0, 1], [1, 0, 0]]) and g.attributes == {}
    mio.write(g.with_points(g.points, -g.normals), src)
    assert src.read_bytes() == head + b"0 0 0 -0.0 -0.0 -1.0\n1 0 0 -1.0 -0.0 -0.0\n"
    mio.write(g, tmp_path / "n.npz")
    mio.write(mio.read(tmp_path / "n.npz"), tmp_path / "back.pcd")  # the comment, VERSION .7, Normal_X kept
    assert (tmp_path / "back.pcd").read_bytes() == head + b"0.0 0.0 0.0 0.0 0.0 1.0\n1.0 0.0 0.0 1.0 0.0 0.0\n"
    # x in two spellings: the exact one is the coordinate, the other an attribute
    src.write_bytes(head.replace(b"Normal_X", b"X") + b"0 0 0 7 0 1\n1 0 0 8 0 0\n")
    g = mio.read(src)
    assert np.array_equal(g.points[:, 0], [0, 1]) and np.array_equal(g.attributes["X"], [7, 8])


@pytest.mark.seed(11)
def test_bytes_past_the_declared_points_are_refused(tmp_path, rng):
    """A binary PCD whose POINTS says fewer records than its data hold (or with bytes appended), or
    a compressed block that does not end the file: one line, whole-file and streaming (the bytes
    were carried to the output as a trailing block)."""
    _src, data, _ = pcd_file(tmp_path, rng, "binary", n=1000, width=1000, height=1)
    bad = tmp_path / "bad.pcd"
    fewer = data.replace(b"WIDTH 1000", b"WIDTH 990").replace(b"POINTS 1000", b"POINTS 990")
    for content, pattern in [
        (
            fewer,
            r"wrong counts: the header declares 990 points \(POINTS, 33660 bytes of binary data\), the file has "
            r"34000 bytes of data \(340 bytes past the last point, 10 more records\)$",
        ),
        (data + b"\0\0", r"\(2 bytes past the last point\)$"),
    ]:
        bad.write_bytes(content)
        one_line_error(bad, pattern)
        with pytest.raises(FormatError, match=pattern):
            mio.open(bad)
    _src, cdata, _ = pcd_file(tmp_path, rng, "binary_compressed", n=1000, width=1000, height=1)
    bad.write_bytes(cdata + b"\x01" * 5)
    one_line_error(
        bad,
        r"wrong length: the compressed block declares \d+ bytes, the file has \d+ after its size "
        r"words \(5 bytes past the block\)$",
    )


@pytest.mark.seed(12)
@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_the_header_is_pcd_0_7_in_order(tmp_path, rng, encoding):
    """VERSION 0.7, the entries in the order PCD 0.7 gives (VIEWPOINT may be left out), ASCII,
    a finite VIEWPOINT: the header is written back as it is, so a header pypcd4 cannot read is
    refused rather than passed on."""
    _src, data, _ = pcd_file(tmp_path, rng, encoding, n=100, width=100, height=1)
    head = header_of(data).decode()
    lines = head.split("\n")
    line = {w.split()[0]: i + 1 for i, w in enumerate(lines) if w and not w.startswith("#")}
    bad = tmp_path / "bad.pcd"

    def without(kw):
        return "\n".join(w for w in lines if not w.startswith(kw + " ")).encode() + data[len(head) :]

    cases = [
        (data.replace(b"VERSION 0.7", b"VERSION .5"), rf"header line {line['VERSION']}: VERSION '\.5', expected 0\.7"),
        (without("COUNT"), r"WIDTH where COUNT belongs \(PCD 0\.7: VERSION FIELDS SIZE TYPE COUNT WIDTH HEIGHT"),
        (without("WIDTH"), r"HEIGHT where WIDTH belongs"),
        (without("VERSION"), r"header line \d+: FIELDS where VERSION belongs"),
        (data.replace(b"VIEWPOINT 1.5", b"VIEWPOINT nan"), r"VIEWPOINT needs 7 finite numbers"),
        (data.replace(b"FIELDS x", "FIELDS \u00e9 x".encode()), r"a byte that is not ASCII in 'FIELDS"),
        (b"# made by \xff\xfe\n" + data, r"header line 1: a comment that is not UTF-8 text"),
    ]
    for content, pattern in cases:
        bad.write_bytes(content)
        one_line_error(bad, pattern)
    bad.write_bytes("# made by Andr\u00e9\n".encode() + without("VIEWPOINT"))  # the identity; a UTF-8 comment
    assert len(mio.read(bad).points) == 100


@pytest.mark.seed(13)
def test_ascii_integer_fields_are_plain_integers(tmp_path):
    """An integer field's value is a plain integer of its type: '1.0', '-0' (unsigned), '300'
    (uint8) are refused, as numpy's and pypcd4's readers refuse them."""
    head = (
        b"VERSION 0.7\nFIELDS x y z label k\nSIZE 4 4 4 4 1\nTYPE F F F U U\nCOUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\n"
        b"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n"
    )
    bad = tmp_path / "ints.pcd"
    for body, pattern in [
        (b"0 0 0 7 1\n1 1 1 8 255\n", None),
        (b"0 0 0 7 1\n1 1 1 -0 2\n", r"line 12: point 1 field 'label' = '-0' is not a valid uint32$"),
        (b"0 0 0 7.0 1\n1 1 1 8 2\n", r"line 11: point 0 field 'label' = '7\.0' is not a valid uint32$"),
        (b"0 0 0 7 1\n1 1 1 8 300\n", r"line 12: point 1 field 'k' = '300' is not a valid uint8$"),
    ]:
        bad.write_bytes(head + body)
        if pattern is None:
            assert mio.read(bad).attributes["label"].tolist() == [7, 8]
        else:
            one_line_error(bad, pattern)
