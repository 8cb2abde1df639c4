"""metadeform.io.npz: the lossless container carries points, normals, faces and every attribute with
its dtype; a same-format write keeps the user's own arrays and the compression; conversions to and
from PLY keep attributes with their types; broken archives give one-line format errors. Archives
are read back with numpy itself."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from io_files import bits_equal

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning


def attributes(rng, n):
    return {
        "colors": rng.integers(0, 256, (n, 3)).astype(np.uint8),
        "intensity": rng.integers(0, 1 << 16, n).astype(np.uint16),
        "label": rng.integers(-(1 << 40), 1 << 40, n),  # int64
        "gps_time": rng.random(n) * 1e9,  # float64
        "confidence": rng.random(n).astype(np.float16),
        "big_endian": rng.integers(0, 1000, n).astype(">i4"),
        "flags": rng.random(n) > 0.5,  # bool
        "tag": np.array([f"p{i}" for i in range(n)]),  # unicode strings
        "stamp": np.arange(n).astype("datetime64[s]"),
        "pair": np.zeros(n, dtype=[("a", "<i2"), ("b", "<f4")]),  # structured
    }


def geometry(rng, n=50, dtype=np.float64):
    pts = rng.standard_normal((n, 3)).astype(dtype)
    nrm = rng.standard_normal((n, 3)).astype(dtype)
    faces = rng.integers(0, n, (2 * n, 3))
    return mio.Geometry(pts, nrm, faces, attributes=attributes(rng, n))


def members(path):
    with zipfile.ZipFile(path) as zf:
        return {i.filename: (zf.read(i), i.compress_type) for i in zf.infolist()}


@pytest.mark.seed(50)
def test_npz_holds_every_attribute_with_its_dtype(tmp_path, rng):
    g = geometry(rng)
    out = tmp_path / "g.npz"
    assert mio.write(g, out) == []
    with np.load(out, allow_pickle=False) as npz:  # numpy as an independent client
        assert sorted(npz.files) == sorted(["points", "normals", "faces"] + [f"attributes/{k}" for k in g.attributes])
        assert bits_equal(npz["points"], g.points) and bits_equal(npz["faces"], g.faces)
        for name, values in g.attributes.items():
            assert bits_equal(npz[f"attributes/{name}"], values), name
    assert all(c == zipfile.ZIP_STORED for _, c in members(out).values())  # np.savez: not compressed
    back = mio.read(out)
    assert back.format == "npz" and back.extras == ()
    assert bits_equal(back.points, g.points) and bits_equal(back.normals, g.normals)
    assert bits_equal(back.faces, g.faces)
    assert list(back.attributes) == list(g.attributes)
    for name, values in g.attributes.items():
        assert bits_equal(back.attributes[name], values), name


@pytest.mark.seed(51)
@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("dtype", ["<f4", ">f8"])
def test_same_format_write_keeps_user_arrays_and_compression(tmp_path, rng, compressed, dtype):
    n = 40
    pts = rng.standard_normal((n, 3)).astype(dtype)
    arrays = {
        "points": pts,
        "faces": rng.integers(0, n, (30, 3)).astype(np.int32),
        "attributes/quality": rng.random(n).astype(np.float32),
        "transform": np.eye(4),
        "file": np.arange(3),
        "allow_pickle": np.ones(2),
    }
    src = tmp_path / "in.npz"
    with zipfile.ZipFile(src, "w", zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED) as zf:
        for key, arr in arrays.items():
            with zf.open(key + ".npy", "w") as fp:
                np.lib.format.write_array(fp, arr)
        zf.writestr("readme.txt", "not an array")
    before = members(src)
    g = mio.read(src)
    assert g.points.dtype == np.dtype(dtype).newbyteorder("=") and g.points.dtype.isnative
    assert g.faces.dtype == np.int64 and g.extras == ("transform", "file", "allow_pickle", "readme.txt")
    out = tmp_path / "out.npz"
    mio.write(g, out)
    assert members(out) == before  # unchanged: every member's bytes and compression
    new = g.points.astype(np.float64) * 2 + 1
    mio.write(g.with_points(new), out)
    after = members(out)
    assert list(after) == list(before)
    for name in before:
        assert after[name][1] == before[name][1], name  # compression kept, member by member
        if name != "points.npy":
            assert after[name][0] == before[name][0], name
    with np.load(out, allow_pickle=False) as npz:
        assert npz["points"].dtype == np.dtype(dtype)
        assert bits_equal(npz["points"], new.astype(dtype))
        assert bits_equal(npz["faces"], arrays["faces"])
    assert members(src) == before  # the input is untouched


@pytest.mark.seed(52)
def test_points_that_do_not_fit_and_attributes_that_cannot_be_stored(tmp_path, rng):
    src = tmp_path / "f.npz"
    np.savez(src, points=rng.standard_normal((10, 3)).astype(np.float32))
    g = mio.read(src)
    new = g.points.astype(np.float64)
    new[7, 2] = -1e300
    with pytest.raises(InputError, match=r"points\[7\]: z = -1e\+300 does not fit the file's float32"):
        mio.write(g.with_points(new), tmp_path / "o.npz")
    h = mio.Geometry(np.zeros((2, 3)), attributes={"obj": np.array([{}, []], dtype=object), "ok": np.ones(2)})
    with pytest.raises(FormatError, match="the npz format cannot hold obj"):
        mio.write(h, tmp_path / "o.npz")
    with pytest.warns(MetadeformWarning, match="dropped obj"):
        mio.write(h, tmp_path / "o.npz", drop_attributes=True)
    assert list(mio.read(tmp_path / "o.npz").attributes) == ["ok"]


@pytest.mark.seed(53)
def test_compressed_archive_from_numpy_stays_compressed(tmp_path, rng):
    src = tmp_path / "c.npz"
    np.savez_compressed(
        src, points=rng.standard_normal((100, 3)), normals=rng.standard_normal((100, 3)), mine=np.arange(5)
    )
    g = mio.read(src)
    out = tmp_path / "o.npz"
    mio.write(g.with_points(g.points + 1, g.normals * 0), out)
    assert {c for _, c in members(out).values()} == {zipfile.ZIP_DEFLATED}
    with np.load(out) as npz:
        assert bits_equal(npz["points"], g.points + 1) and bits_equal(npz["normals"], g.normals * 0)
        assert bits_equal(npz["mine"], np.arange(5))


def ply_with_attributes(rng, n=30):
    """A binary PLY with typed vertex properties and triangles, built independently of metadeform."""
    vertex = [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("nx", "<f4"),
        ("ny", "<f4"),
        ("nz", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("quality", "<f8"),
        ("label", "<i4"),
        ("count", "<u2"),
        ("offset", "<i2"),
        ("flag", "i1"),
    ]
    names = {
        "<f4": "float",
        "<f8": "double",
        "u1": "uchar",
        "<i4": "int",
        "<u2": "ushort",
        "<i2": "short",
        "i1": "char",
    }
    rec = np.zeros(n, dtype=vertex)
    for name, t in vertex:
        rec[name] = rng.standard_normal(n) * 10 if t[-2] == "f" else rng.integers(0, 100, n)
    faces = np.zeros(2 * n, dtype=[("k", "u1"), ("v", "<i4", (3,))])
    faces["k"], faces["v"] = 3, rng.integers(0, n, (2 * n, 3))
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    head += [f"property {names[t]} {name}" for name, t in vertex]
    head += [f"element face {2 * n}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(head) + "\n").encode() + rec.tobytes() + faces.tobytes(), rec, faces["v"]


@pytest.mark.seed(54)
def test_ply_to_npz_to_ply_keeps_attributes_with_their_types(tmp_path, rng):
    data, rec, faces = ply_with_attributes(rng)
    src = tmp_path / "in.ply"
    src.write_bytes(data)
    g = mio.read(src)
    mio.write(g, tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as npz:
        for name in ("red", "green", "blue", "quality", "label", "count", "offset", "flag"):
            assert bits_equal(npz[f"attributes/{name}"], rec[name]), name
        assert bits_equal(npz["points"], np.stack([rec[k] for k in "xyz"], axis=1))
        assert np.array_equal(npz["faces"], faces)
    mid = mio.read(tmp_path / "m.npz")
    mio.write(mid.with_points(mid.points * 2), tmp_path / "back.ply")
    back = mio.read(tmp_path / "back.ply")
    assert bits_equal(back.points, mid.points * 2) and bits_equal(back.normals, g.normals)
    assert np.array_equal(back.faces, faces)
    for name, values in g.attributes.items():
        assert bits_equal(back.attributes[name], values), name


@pytest.mark.seed(55)
def test_hand_made_geometry_through_ply_and_back(tmp_path, rng):
    """npz -> PLY -> npz with the attribute types PLY has (not depending on a PLY file from elsewhere)."""
    n = 25
    attrs = {
        "intensity": rng.integers(0, 1 << 16, n).astype(np.uint16),
        "t": rng.random(n),
        "rgb": rng.integers(0, 256, (n, 3)).astype(np.uint8),
        "w": rng.random(n).astype(np.float32),
    }
    g = mio.Geometry(rng.standard_normal((n, 3)), faces=rng.integers(0, n, (10, 3)), attributes=attrs)
    mio.write(g, tmp_path / "a.npz")
    mio.write(mio.read(tmp_path / "a.npz"), tmp_path / "a.ply")
    mio.write(mio.read(tmp_path / "a.ply"), tmp_path / "b.npz")
    back = mio.read(tmp_path / "b.npz")
    assert bits_equal(back.points, g.points) and np.array_equal(back.faces, g.faces)
    for name in ("intensity", "t", "w"):
        assert bits_equal(back.attributes[name], attrs[name]), name
    # an (N, k) attribute travels through PLY as k properties
    got = back.attributes.get("rgb")
    if got is None:
        got = np.stack([back.attributes[f"rgb_{j}"] for j in range(3)], axis=1)
    assert bits_equal(got, attrs["rgb"])


@pytest.mark.seed(56)
def test_broken_archives_give_one_line(tmp_path, rng):
    good = tmp_path / "good.npz"
    np.savez(good, points=rng.standard_normal((20, 3)), normals=rng.standard_normal((20, 3)))
    data = good.read_bytes()
    cases = []
    nopoints = tmp_path / "nopoints.npz"
    np.savez(nopoints, xyz=np.zeros((3, 3)), colors=np.zeros((3, 3)))
    cases.append((nopoints, r"no 'points' array \(the archive holds: xyz, colors\)"))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    cases.append((cut, r"truncated or not a \.npz archive"))
    text = tmp_path / "text.npz"
    text.write_bytes(b"x y z\n1 2 3\n")
    cases.append((text, r"truncated or not a \.npz archive"))
    crc = tmp_path / "crc.npz"
    crc.write_bytes(data.replace(np.load(good)["points"].tobytes()[:16], b"\0" * 16))
    cases.append((crc, r"member 'points.npy' fails its CRC check"))
    shape = tmp_path / "shape.npz"
    np.savez(shape, points=np.zeros((5, 2)))
    cases.append((shape, r"'points' has shape \(5, 2\), expected \(N, 3\)"))
    rows = tmp_path / "rows.npz"
    np.savez(rows, points=np.zeros((5, 3)), **{"attributes/a": np.zeros(4)})
    cases.append((rows, r"'attributes/a' has shape \(4,\), expected \(5,\) or \(5, k\)"))
    faces = tmp_path / "faces.npz"
    np.savez(faces, points=np.zeros((5, 3)), faces=np.array([[0, 1, 5]]))
    cases.append((faces, r"face 0 refers to vertex 5, but there are 5 points"))
    obj = tmp_path / "obj.npz"
    np.savez(obj, points=np.array([[None] * 3], dtype=object))
    cases.append((obj, r"array 'points' holds Python objects"))
    for label, old, new, pattern in [  # a member's header edited (its CRC stays right: stored, header re-zipped)
        (
            "dtype",
            b"'descr': '<f8'",
            b"'descr': '<f4'",
            r"array 'points': wrong length: its header declares shape "
            r"\(20, 3\) of float32 \(240 bytes\), the member holds 480 bytes of data",
        ),
        (
            "rows",
            b"'shape': (20, 3)",
            b"'shape': (30, 3)",
            r"array 'points': truncated: its header declares shape "
            r"\(30, 3\) of float64 \(720 bytes\), the member holds 480 bytes",
        ),
    ]:
        edited = tmp_path / f"edited_{label}.npz"
        with zipfile.ZipFile(good) as src, zipfile.ZipFile(edited, "w") as dst:
            for info in src.infolist():
                body = src.read(info)
                dst.writestr(info.filename, body.replace(old, new) if info.filename == "points.npy" else body)
        cases.append((edited, pattern))
    for path, pattern in cases:
        with pytest.raises(FormatError, match=pattern) as exc_info:
            mio.read(path)
        msg = str(exc_info.value)
        assert "\n" not in msg and msg.startswith(str(path)), msg


@pytest.mark.seed(57)
def test_arrays_changed_in_place_are_written(tmp_path, rng):
    src = tmp_path / "p.npz"
    np.savez(src, points=rng.standard_normal((10, 3)), **{"attributes/q": np.arange(10)})
    g = mio.read(src)
    g.points[0] = [7, 8, 9]  # the geometry's arrays are the caller's to change
    g.attributes["q"][3] = -1
    out = tmp_path / "o.npz"
    mio.write(g, out)
    with np.load(out) as npz:
        assert np.array_equal(npz["points"][0], [7, 8, 9]) and npz["attributes/q"][3] == -1


METADATA = {
    "las/header": b'{"version": "1.2", "point_format": 3}',
    "las/vlrs": bytes(range(256)) * 3,
    "ply/element/camera": b"\x00\x01\x02",
    "pcd/header": b"",
}


@pytest.mark.seed(58)
def test_metadata_items_are_uint8_members_and_read_back(tmp_path, rng):
    g = mio.Geometry(rng.standard_normal((12, 3)), attributes={"q": np.arange(12)}, metadata=METADATA)
    out = tmp_path / "m.npz"
    assert mio.write(g, out) == []
    with np.load(out, allow_pickle=False) as npz:  # numpy as an independent client
        assert sorted(npz.files) == sorted(["points", "attributes/q"] + [f"metadata/{k}" for k in METADATA])
        for key, value in METADATA.items():
            arr = npz[f"metadata/{key}"]
            assert arr.dtype == np.uint8 and arr.shape == (len(value),) and arr.tobytes() == value, key
    back = mio.read(out)
    assert back.metadata == METADATA and list(back.metadata) == list(METADATA)
    assert back.extras == () and list(back.attributes) == ["q"]  # metadata members are not extras
    assert back.with_points(back.points + 1).metadata == METADATA


@pytest.mark.seed(59)
def test_npz_to_npz_keeps_metadata_bytes_and_drops_removed_items(tmp_path, rng):
    src = tmp_path / "in.npz"
    mio.write(mio.Geometry(rng.standard_normal((8, 3)), metadata=METADATA), src)
    before = members(src)
    g = mio.read(src)
    mio.write(g.with_points(g.points * 3), tmp_path / "o.npz")
    after = members(tmp_path / "o.npz")
    assert list(after) == list(before)
    for name in before:
        if name != "points.npy":
            assert after[name] == before[name], name  # metadata members: the same bytes
    assert mio.read(tmp_path / "o.npz").metadata == METADATA
    del g.metadata["las/vlrs"]  # the geometry's dict is the caller's to change
    g.metadata["e57/root"] = b"{}"
    mio.write(g, tmp_path / "p.npz")
    assert mio.read(tmp_path / "p.npz").metadata == {
        **{k: v for k, v in METADATA.items() if k != "las/vlrs"},
        "e57/root": b"{}",
    }
    assert g.without(["las/header"]).metadata.keys() == {"ply/element/camera", "pcd/header", "e57/root"}


@pytest.mark.seed(60)
def test_metadata_a_format_cannot_hold_is_refused_by_name(tmp_path, rng):
    g = mio.Geometry(rng.standard_normal((5, 3)), metadata={"las/header": b"{}", "las/vlrs": b"v"})
    with pytest.raises(FormatError, match="the xyz format cannot hold las/header, las/vlrs"):
        mio.write(g, tmp_path / "o.xyz")
    assert not (tmp_path / "o.xyz").exists()
    with pytest.warns(MetadeformWarning, match="dropped las/header, las/vlrs"):
        assert mio.write(g, tmp_path / "o.xyz", drop_attributes=True) == ["las/header", "las/vlrs"]


def test_broken_metadata_members_give_one_line(tmp_path):
    for name, arr, pattern in [
        ("shape", np.zeros((2, 2), np.uint8), r"'metadata/las/header' has shape \(2, 2\) dtype uint8"),
        ("dtype", np.zeros(3, np.float32), r"'metadata/las/header' has shape \(3,\) dtype float32"),
    ]:
        path = tmp_path / f"{name}.npz"
        np.savez(path, points=np.zeros((2, 3)), **{"metadata/las/header": arr})
        with pytest.raises(FormatError, match=pattern) as exc_info:
            mio.read(path)
        assert "\n" not in str(exc_info.value)
    path = tmp_path / "key.npz"
    np.savez(path, points=np.zeros((2, 3)), **{"metadata/header": np.zeros(2, np.uint8)})
    with pytest.raises(FormatError, match="expected 'metadata/<format>/<item>'"):
        mio.read(path)
