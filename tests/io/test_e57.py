"""metadeform.io.e57: multi-scan E57 files (written in the tests with pye57, or node by node with
its libe57 bindings) read in world coordinates, written back with each scan's pose undone and
everything else kept, read back with pye57 as the independent client; broken files give one line."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from io_files import bits_equal

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning

pye57 = pytest.importorskip("pye57")
libe57 = pye57.libe57

CART = ("cartesianX", "cartesianY", "cartesianZ")
FIELDS = ("intensity", "colorRed", "colorGreen", "colorBlue", "rowIndex", "columnIndex")
SIZES = (1200, 800)


def quaternion(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def rotation(q):
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


POSES = [
    (quaternion([1, 1, 1], 2 * np.pi / 3), np.array([1.0, 2.0, 3.0])),
    (quaternion([0.2, -0.5, 1.0], 0.7), np.array([-10.0, 5.0, 0.5])),
]


def two_scans(path, rng):
    """A two-scan E57 written by pye57: different poses, intensity, colour, row/column."""
    scans = []
    with pye57.E57(str(path), mode="w") as e:
        for k, ((q, t), n) in enumerate(zip(POSES, SIZES)):
            d = {c: rng.standard_normal(n) * 5 for c in CART}
            d["intensity"] = rng.random(n).astype(np.float32)
            for c in ("colorRed", "colorGreen", "colorBlue"):
                d[c] = rng.integers(0, 256, n).astype(np.uint8)
            d["rowIndex"] = (np.arange(n) // 40).astype(np.uint16)
            d["columnIndex"] = (np.arange(n) % 40).astype(np.uint16)
            e.write_scan_raw(d, name=f"station {k}", rotation=q, translation=t)
            scans.append(d)
    # pye57 stores the coordinates as single-precision floats: the file's values.
    for d in scans:
        for c in CART:
            d[c] = d[c].astype(np.float32)
    return scans


def local_of(d):
    return np.stack([np.asarray(d[c], np.float64) for c in CART], axis=1)


def world_of(scans):
    return np.concatenate([local_of(d) @ rotation(q).T + t for d, (q, t) in zip(scans, POSES)])


def raw_scan(path, k):
    """The scan's fields as stored, and its name, rotation, translation and cartesianBounds."""
    with pye57.E57(str(path)) as e:
        h = e.get_header(k)
        head = {
            "name": h["name"].value(),
            "rotation": h.rotation,
            "translation": h.translation,
            "min": np.array([h.xMinimum, h.yMinimum, h.zMinimum]),
            "max": np.array([h.xMaximum, h.yMaximum, h.zMaximum]),
        }
        return e.read_scan_raw(k), head


def header_lines(path, k):
    with pye57.E57(str(path)) as e:
        return e.get_header(k).pretty_print()


# ------------------------------------------------------------------------------------------ reading


@pytest.mark.seed(1)
def test_every_scan_in_world_coordinates_with_its_fields(tmp_path, rng):
    src = tmp_path / "two.e57"
    scans = two_scans(src, rng)
    g = mio.read(src)
    assert g.format == "e57" and len(g) == sum(SIZES) and g.points.dtype == np.float64 and g.normals is None
    assert np.allclose(g.points, world_of(scans), rtol=0, atol=1e-12)
    with pye57.E57(str(src)) as e:  # pye57's own world coordinates
        ref = np.concatenate(
            [np.stack([e.read_scan(k, ignore_missing_fields=True)[c] for c in CART], axis=1) for k in range(2)]
        )
    assert np.allclose(g.points, ref, rtol=0, atol=1e-12)
    assert list(g.attributes) == [*FIELDS, "scan_index"] and g.extras == ()
    assert bits_equal(g.attributes["scan_index"], np.repeat(np.arange(2, dtype=np.uint32), SIZES))
    for name in FIELDS:
        expect = np.concatenate([d[name] for d in scans])
        assert np.array_equal(g.attributes[name], expect), name
    assert g.attributes["intensity"].dtype == np.float32 and g.attributes["colorRed"].dtype == np.uint8
    assert g.attributes["rowIndex"].dtype == np.uint8  # the declared range 0..29 fits a uint8


@pytest.mark.seed(2)
def test_unchanged_write_keeps_every_value_and_node(tmp_path, rng):
    src = tmp_path / "two.e57"
    two_scans(src, rng)
    g = mio.read(src)
    out = tmp_path / "out.e57"
    mio.write(g, out)
    for k in range(2):
        a, _ = raw_scan(src, k)
        b, _ = raw_scan(out, k)
        assert list(a) == list(b) and all(bits_equal(a[c], b[c]) for c in a)
        assert header_lines(src, k) == header_lines(out, k)  # every node: guid, name, pose, bounds...
    with pye57.E57(str(src)) as e, pye57.E57(str(out)) as f:
        assert e.root["guid"].value() == f.root["guid"].value()


@pytest.mark.seed(3)
def test_moved_points_go_back_to_each_scans_frame(tmp_path, rng):
    src = tmp_path / "two.e57"
    scans = two_scans(src, rng)
    g = mio.read(src)
    new = g.points * 1.01 + np.array([0.5, -0.25, 2.0])
    new[5] = g.points[5]  # one point that does not move
    out = tmp_path / "out.e57"
    mio.write(g.with_points(new), out)
    start = 0
    for k, ((q, t), n, d) in enumerate(zip(POSES, SIZES, scans)):
        raw, header = raw_scan(out, k)
        rows = slice(start, start + n)
        local = np.stack([raw[c] for c in CART], axis=1)  # pye57 reads them as float64
        expect = ((new[rows] - t) @ rotation(q)).astype(np.float32)  # the inverse pose, in the file's float32
        # (this test's rotation matrix may differ from pyquaternion's by an ulp: one float32 ulp apart at most)
        assert (np.abs(local.astype(np.float32) - expect) <= np.spacing(np.abs(expect))).all()
        assert bits_equal(local, local.astype(np.float32).astype(np.float64))
        if k == 0:
            assert bits_equal(local[5].astype(np.float32), local_of(d)[5].astype(np.float32))
        for name in FIELDS:
            assert np.array_equal(raw[name], d[name]), name
        assert np.allclose(header["rotation"], q, rtol=0, atol=1e-15) and bits_equal(header["translation"], t)
        assert header["name"] == f"station {k}"
        # cartesianBounds: recomputed in the scan's own frame
        assert bits_equal(header["min"], local.min(axis=0)) and bits_equal(header["max"], local.max(axis=0))
        with pye57.E57(str(out)) as e:  # pye57's world coordinates: the new positions
            w = np.stack([e.read_scan(k, ignore_missing_fields=True)[c] for c in CART], axis=1)
        assert np.allclose(w, new[rows], rtol=0, atol=1e-5)
        start += n
    g2 = mio.read(out)
    assert np.allclose(g2.points, new, rtol=0, atol=1e-5) and bits_equal(g2.points[5], g.points[5])


@pytest.mark.seed(4)
def test_float32_overflow_names_the_point(tmp_path, rng):
    src = tmp_path / "two.e57"
    two_scans(src, rng)
    g = mio.read(src)
    new = g.points.copy()
    new[1217] = [1e300, 0.0, 0.0]
    out = tmp_path / "out.e57"
    pattern = (
        r"points\[1217\]: cartesian[XYZ] = -?\d[\d.]*e\+\d+ does not fit the file's float32 "
        r"\(scan 1 'station 1' stores cartesian[XYZ] in its own frame\)"
    )
    with pytest.raises(InputError, match=pattern):
        mio.write(g.with_points(new), out)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["two.e57"]


# ------------------------------------------------------------------- scaled, spherical, images2D


def hand_built(path, rng, n=300):
    """Node by node with libe57: a scan with scaled-integer coordinates and returnIndex/timeStamp,
    a spherical-only scan with a pose, and an image with a blob."""
    imf = libe57.ImageFile(str(path), "w")
    imf.extensionsAdd("", libe57.E57_V1_0_URI)
    root = imf.root()
    root.set("formatName", libe57.StringNode(imf, "ASTM E57 3D Imaging Data File"))
    root.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
    root.set("versionMajor", libe57.IntegerNode(imf, 1))
    root.set("versionMinor", libe57.IntegerNode(imf, 0))
    data3d = libe57.VectorNode(imf, True)
    root.set("data3D", data3d)
    images = libe57.VectorNode(imf, True)
    root.set("images2D", images)
    values = []
    for k, (kind, names) in enumerate(
        [
            ("scaled", CART + ("returnIndex", "timeStamp")),
            ("spherical", ("sphericalRange", "sphericalAzimuth", "sphericalElevation")),
        ]
    ):
        scan = libe57.StructureNode(imf)
        scan.set("guid", libe57.StringNode(imf, f"{{scan-{k}}}"))
        scan.set("name", libe57.StringNode(imf, kind))
        proto = libe57.StructureNode(imf)
        v = {}
        if kind == "scaled":
            for c in CART:
                proto.set(c, libe57.ScaledIntegerNode(imf, 0, -100000, 100000, 0.001, 100.0))
                v[c] = rng.integers(-50000, 50000, n).astype(np.longlong)
            proto.set("returnIndex", libe57.IntegerNode(imf, 0, 0, 3))
            v["returnIndex"] = rng.integers(0, 4, n).astype(np.uint8)
            proto.set("timeStamp", libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE, 0.0, 1e6))
            v["timeStamp"] = rng.random(n) * 100
        else:
            pose = libe57.StructureNode(imf)
            rot, tr = libe57.StructureNode(imf), libe57.StructureNode(imf)
            for a, x in zip("wxyz", POSES[1][0]):
                rot.set(a, libe57.FloatNode(imf, float(x)))
            for a, x in zip("xyz", POSES[1][1]):
                tr.set(a, libe57.FloatNode(imf, float(x)))
            pose.set("rotation", rot)
            pose.set("translation", tr)
            scan.set("pose", pose)
            for c in names:
                proto.set(c, libe57.FloatNode(imf, 0.0, libe57.E57_DOUBLE))
            v["sphericalRange"] = 1 + rng.random(n) * 20
            v["sphericalAzimuth"] = rng.uniform(-3, 3, n)
            v["sphericalElevation"] = rng.uniform(-1.2, 1.2, n)
        cv = libe57.CompressedVectorNode(imf, proto, libe57.VectorNode(imf, True))
        scan.set("points", cv)
        data3d.append(scan)
        bufs = libe57.VectorSourceDestBuffer()
        for c in names:
            bufs.append(libe57.SourceDestBuffer(imf, c, v[c], n, True, False))
        writer = cv.writer(bufs)
        writer.write(n)
        writer.close()
        values.append(v)
    image = libe57.StructureNode(imf)
    image.set("guid", libe57.StringNode(imf, "{image}"))
    pin = libe57.StructureNode(imf)
    blob = libe57.BlobNode(imf, 1000)
    pin.set("jpegImage", blob)
    pin.set("imageWidth", libe57.IntegerNode(imf, 40))
    image.set("pinholeRepresentation", pin)
    images.append(image)
    jpeg = rng.integers(0, 256, 1000).astype(np.uint8)
    blob.write(jpeg, 0, 1000)
    imf.close()
    return values, jpeg


def read_fields(path, k, names):
    imf = libe57.ImageFile(str(path), "r")
    try:
        cv = imf.root().get("data3D")
        cv = libe57.StructureNode(libe57.VectorNode(cv).get(k)).get("points")
        cv = libe57.CompressedVectorNode(cv)
        n = cv.childCount()
        out = {}
        bufs = libe57.VectorSourceDestBuffer()
        for c in names:
            out[c] = np.zeros(n, np.longlong if c in CART or c == "returnIndex" else np.float64)
            bufs.append(libe57.SourceDestBuffer(imf, c, out[c], n, True, False))
        reader = cv.reader(bufs)
        reader.read()
        reader.close()
        return out
    finally:
        imf.close()


@pytest.mark.seed(5)
def test_scaled_and_spherical_scans_and_images(tmp_path, rng):
    src = tmp_path / "hand.e57"
    values, jpeg = hand_built(src, rng)
    g = mio.read(src)
    n = 300
    scaled = np.stack([values[0][c] * 0.001 + 100.0 for c in CART], axis=1)
    assert np.array_equal(g.points[:n], scaled)
    r, az, el = (values[1][c] for c in ("sphericalRange", "sphericalAzimuth", "sphericalElevation"))
    local = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], axis=1)
    assert np.allclose(g.points[n:], local @ rotation(POSES[1][0]).T + POSES[1][1], rtol=0, atol=1e-12)
    assert g.attributes["returnIndex"].dtype == np.uint8 and g.attributes["timeStamp"].dtype == np.float64
    assert np.array_equal(g.attributes["returnIndex"][:n], values[0]["returnIndex"])
    assert not g.attributes["returnIndex"][n:].any()  # the spherical scan has none: 0
    assert g.extras == ()  # the image is metadata: its structure and its bytes
    blob = "e57/blob/images2D/0/pinholeRepresentation/jpegImage"
    assert set(g.metadata) == {"e57/structure", blob} and g.metadata[blob] == jpeg.tobytes()
    with pytest.raises(FormatError, match=f"cannot hold e57/structure, {blob} of .*hand.e57; write a format"):
        mio.write(g, tmp_path / "c.ply")
    # Moved: scaled integers quantized to 0.001, unchanged points keep their raw values, spherical
    # fields recomputed, the image blob copied.
    new = g.points.copy()
    new[:150] += np.array([0.0123456, -1.0, 2.5])
    new[n : n + 10] *= 1.5
    out = tmp_path / "out.e57"
    mio.write(g.with_points(new), out)
    got = read_fields(out, 0, CART + ("returnIndex",))
    for j, c in enumerate(CART):
        assert bits_equal(got[c][150:], values[0][c][150:])
        assert np.array_equal(got[c][:150], np.rint((new[:150, j] - 100.0) / 0.001).astype(np.longlong))
    assert bits_equal(got["returnIndex"].astype(np.uint8), values[0]["returnIndex"])
    sph = read_fields(out, 1, ("sphericalRange", "sphericalAzimuth", "sphericalElevation"))
    assert bits_equal(sph["sphericalRange"][10:], values[1]["sphericalRange"][10:])
    moved_local = (new[n : n + 10] - POSES[1][1]) @ rotation(POSES[1][0])
    assert np.allclose(sph["sphericalRange"][:10], np.linalg.norm(moved_local, axis=1), rtol=1e-12)
    assert np.allclose(
        sph["sphericalElevation"][:10], np.arcsin(moved_local[:, 2] / sph["sphericalRange"][:10]), rtol=0, atol=1e-12
    )
    g2 = mio.read(out)
    assert np.allclose(g2.points[:150], new[:150], rtol=0, atol=0.0005 + 1e-9)
    assert np.allclose(g2.points[n:], new[n:], rtol=0, atol=1e-9)
    assert bits_equal(g2.points[150:n], g.points[150:n])
    with pye57.E57(str(out)) as e:
        blob = e.root["images2D"][0]["pinholeRepresentation"]["jpegImage"]
        back = np.zeros(blob.byteCount(), np.uint8)
        blob.read(back, 0, len(back))
        assert bits_equal(back, jpeg)
        assert e.get_header(1).has_pose() and not e.get_header(0).has_pose()


# -------------------------------------------------------------------------------------- conversions


@pytest.mark.seed(6)
def test_fresh_write_is_one_scan_with_identity_pose(tmp_path, rng):
    n = 400
    g = mio.Geometry(
        rng.standard_normal((n, 3)) * 10,
        rng.standard_normal((n, 3)).astype(np.float32),
        faces=rng.integers(0, n, (5, 3)),
        attributes={
            "intensity": rng.random(n).astype(np.float32),
            "red": rng.integers(0, 256, n).astype(np.uint8),
            "green": rng.integers(0, 256, n).astype(np.uint8),
            "blue": rng.integers(0, 256, n).astype(np.uint8),
            "rowIndex": rng.integers(0, 1000, n).astype(np.int32),
            "columnIndex": rng.integers(0, 1000, n).astype(np.uint16),
            "classification": np.ones(n, np.uint8),
            "scan_index": np.zeros(n, np.uint32),
        },
    )
    from metadeform.io import e57

    assert e57.lost(g) == ["faces", "classification", "scan_index"]
    out = tmp_path / "fresh.e57"
    with pytest.raises(FormatError, match="cannot hold faces, classification, scan_index"):
        mio.write(g, out)
    with pytest.warns(MetadeformWarning, match="dropped faces, classification, scan_index"):
        mio.write(g, out, drop_attributes=True)
    with pye57.E57(str(out)) as e:
        assert e.scan_count == 1
        h = e.get_header(0)
        assert bits_equal(h.rotation, np.array([1.0, 0, 0, 0])) and bits_equal(h.translation, np.zeros(3))
        assert h.point_fields == [
            *CART,
            "nor:normalX",
            "nor:normalY",
            "nor:normalZ",
            "intensity",
            "colorRed",
            "colorGreen",
            "colorBlue",
            "rowIndex",
            "columnIndex",
        ]
        d = e.read_scan(0, intensity=True, colors=True, ignore_missing_fields=True)
        assert bits_equal(np.stack([d[c] for c in CART], axis=1), g.points)  # double precision: exact
        assert np.array_equal(d["intensity"], g.attributes["intensity"]) and np.array_equal(
            d["colorRed"], g.attributes["red"]
        )
    r = mio.read(out)
    assert bits_equal(r.points, g.points) and bits_equal(r.normals, g.normals.astype(np.float64))
    assert bits_equal(r.attributes["intensity"], g.attributes["intensity"])
    assert bits_equal(r.attributes["colorBlue"], g.attributes["blue"])
    assert bits_equal(r.attributes["rowIndex"], g.attributes["rowIndex"])  # int32 bounds: read back int32
    assert bits_equal(r.attributes["columnIndex"], g.attributes["columnIndex"])


@pytest.mark.seed(7)
def test_e57_to_ply_and_back(tmp_path, rng):
    src = tmp_path / "two.e57"
    two_scans(src, rng)
    g = mio.read(src)
    ply = tmp_path / "c.ply"
    with pytest.raises(
        FormatError,
        match=r"the ply format cannot hold e57/structure of .*two\.e57; write a format "
        r"that holds them \(e57, npz\)",
    ):
        mio.write(g, ply)
    with pytest.warns(MetadeformWarning, match="dropped e57/structure"):
        assert mio.write(g, ply, drop_attributes=True) == ["e57/structure"]
    p = mio.read(ply)
    assert bits_equal(p.points, g.points)
    for name in (*FIELDS, "scan_index"):
        assert bits_equal(p.attributes[name], g.attributes[name]), name
    back = tmp_path / "back.e57"
    with pytest.raises(FormatError, match="cannot hold scan_index"):
        mio.write(p, back)
    with pytest.warns(MetadeformWarning, match="dropped scan_index"):
        mio.write(p, back, drop_attributes=True)
    r = mio.read(back)
    assert bits_equal(r.points, g.points)
    for name in FIELDS:
        assert bits_equal(r.attributes[name], g.attributes[name]), name


@pytest.mark.seed(8)
def test_e57_is_read_whole_when_streaming(tmp_path, rng):
    src = tmp_path / "two.e57"
    two_scans(src, rng)
    out = tmp_path / "out.e57"
    with mio.open(src) as reader, reader.writer(out) as writer:
        chunks = list(reader.chunks(100))
        assert len(chunks) == 1 and reader.n_points == sum(SIZES)
        writer.write(chunks[0], chunks[0].points + 1.0)
    assert np.allclose(mio.read(out).points, mio.read(src).points + 1.0, rtol=0, atol=1e-5)


# --------------------------------------------------------------------------------------- bad files


@pytest.mark.seed(9)
def test_truncated_and_corrupt_files_give_one_line(tmp_path, rng):
    src = tmp_path / "two.e57"
    two_scans(src, rng)
    data = src.read_bytes()
    bad = tmp_path / "bad.e57"
    cases = [
        (
            data[: len(data) // 2],
            rf"truncated: the E57 header declares {len(data)} bytes, the file has "
            rf"{len(data) // 2}",
        ),
        (data[:20], "truncated: 20 bytes, shorter than the 48-byte E57 file header"),
        (b"PK\x03\x04" + data[4:], r"not an E57 file \(no ASTM-E57 signature\)"),
        (data[:5000] + bytes(100) + data[5100:], r"corrupt or truncated E57 file \(checksum mismatch"),
    ]
    for content, pattern in cases:
        bad.write_bytes(content)
        with pytest.raises(FormatError, match=pattern) as info:
            mio.read(bad)
        msg = str(info.value)
        assert "\n" not in msg and msg.startswith(str(bad)), msg


def test_e57_is_in_the_format_table():
    assert mio.EXTENSIONS[".e57"] == "e57" and mio.FORMATS["e57"].open is None


# ------------------------------------------------------------------------- E57 -> npz -> E57 (metadata)


def tree(path):
    """Every node of an E57 file but the points' records and the blobs' bytes, as plain values."""
    from metadeform.io import e57

    imf = libe57.ImageFile(str(path), "r")
    try:
        rd = e57._Reader(pye57, imf)
        return {c.elementName(): e57._plain(rd, c) for c in rd.children(imf.root())}
    finally:
        imf.close()


@pytest.mark.seed(12)
def test_e57_npz_e57_keeps_scans_poses_nodes_and_images(tmp_path, rng):
    src = tmp_path / "hand.e57"
    values, jpeg = hand_built(src, rng)
    two = tmp_path / "two.e57"
    two_scans(two, rng)
    for source in (src, two):
        g = mio.read(source)
        npz = tmp_path / (source.stem + ".npz")
        assert mio.write(g, npz) == []  # npz holds the structure and the image bytes
        back = tmp_path / (source.stem + ".back.e57")
        h = mio.read(npz)
        assert h.metadata == g.metadata
        assert mio.write(h, back) == []
        r = mio.read(back)
        assert tree(back) == tree(source), source.name  # names, GUIDs, poses, bounds, prototypes, image nodes
        assert np.allclose(r.points, g.points, rtol=0, atol=1e-9)
        for name, v in g.attributes.items():
            assert bits_equal(r.attributes[name], v), name
        assert r.metadata == g.metadata
    # the stored values: scaled integers and single floats exactly as in the file (poses undone)
    got = read_fields(tmp_path / "hand.back.e57", 0, CART + ("returnIndex",))
    for c in CART:
        assert bits_equal(got[c], values[0][c])
    for k in range(2):
        a, _ = raw_scan(two, k)
        b, _ = raw_scan(tmp_path / "two.back.e57", k)
        assert list(a) == list(b) and all(bits_equal(a[c], b[c]) for c in a), k
    with pye57.E57(str(tmp_path / "hand.back.e57")) as e:
        blob = e.root["images2D"][0]["pinholeRepresentation"]["jpegImage"]
        data = np.zeros(blob.byteCount(), np.uint8)
        blob.read(data, 0, len(data))
        assert bits_equal(data, jpeg)


@pytest.mark.seed(13)
def test_a_structure_that_no_longer_fits_is_not_used(tmp_path, rng):
    src = tmp_path / "two.e57"
    two_scans(src, rng)
    g = mio.read(src)
    fewer = mio.Geometry(g.points[:100], attributes={k: v[:100] for k, v in g.attributes.items()}, metadata=g.metadata)
    with pytest.raises(
        FormatError,
        match="the e57 format cannot hold scan_index, e57/structure; write a format that holds them \\(npz\\)",
    ):
        mio.write(fewer, tmp_path / "f.e57")
    with pytest.warns(MetadeformWarning):
        mio.write(fewer, tmp_path / "f.e57", drop_attributes=True)
    r = mio.read(tmp_path / "f.e57")  # one scan, identity pose: what a fresh write makes
    assert np.allclose(r.points, g.points[:100], rtol=0, atol=1e-6)
    with pye57.E57(str(tmp_path / "f.e57")) as e:
        assert e.scan_count == 1
    # a deformed geometry keeps its structure: the moved points in their scans' frames, bounds new
    moved = g.with_points(g.points + [0.0, 0.0, 1.0])
    mio.write(moved, tmp_path / "m.npz")
    mio.write(mio.read(tmp_path / "m.npz"), tmp_path / "m.e57")
    r = mio.read(tmp_path / "m.e57")
    assert np.allclose(r.points, moved.points, rtol=0, atol=1e-5)
    for k in range(2):
        _, head = raw_scan(tmp_path / "m.e57", k)
        a, _ = raw_scan(tmp_path / "m.e57", k)
        local = np.stack([a[c] for c in CART], axis=1).astype(np.float64)
        assert np.allclose(head["min"], local.min(axis=0)) and np.allclose(head["max"], local.max(axis=0))


# ------------------------------------------------------------- the XML section checked against the file

ROTATION = '<w type="Float">9.39372712847378888e-01</w>\n          <x type="Float">6.03809370702442852e-02</x>'


@pytest.mark.seed(31)
@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        # a pose libE57 reads as 0 (deformation silently not applied), or that is not a rotation
        (
            "9.39372712847378888e-01</w>",
            "nan</w>",
            r"scan 1 \('spherical'\): pose rotation w \(/data3D/1/pose/"
            r"rotation/w\) is 'nan', not a finite number",
        ),
        (
            ROTATION,
            ROTATION.replace("9.39372712847378888e-01", "0").replace("6.03809370702442852e-02", "0"),
            r"scan 1 \('spherical'\): pose rotation \(w, x, y, z\) = \(0, 0, -0.150952, 0.301905\) is not a unit "
            r"quaternion \(norm 0.337",
        ),
        (
            '<x type="Float">-1e+01</x>',
            '<x type="Float">inf</x>',
            r"pose translation x .* is 'inf', not a "
            "finite number",
        ),
        # record counts: not a number (libE57 reads 0 records), fewer than the binary section holds
        (
            'fileOffset="4616" recordCount="300"',
            'fileOffset="4616" recordCount="x"',
            r"/data3D/1/points: recordCount 'x' is not an integer",
        ),
        (
            'fileOffset="4616" recordCount="300"',
            'fileOffset="4616" recordCount="200"',
            r"wrong record count: /data3D/1/points declares 200 records \(recordCount\), its binary section holds "
            r"300 of sphericalRange \(2400 bytes of 64-bit values\)",
        ),
        (
            'fileOffset="48" recordCount="300"',
            'fileOffset="48" recordCount="301"',
            r"truncated: /data3D/0/points declares 301 records",
        ),
        # scaled integers: a scale of 0 or a non-finite offset
        (
            'scale="1.00000000000000002e-03" offset="1e+02"/>\n          <cartesianY',
            'scale="0" offset="1e+02"/>\n          <cartesianY',
            r"/data3D/0/points/prototype/cartesianX: ScaledInteger scale is 0 \(a scale must be finite and non-zero\)",
        ),
        (
            'scale="1.00000000000000002e-03" offset="1e+02"/>\n          <cartesianZ',
            'scale="1.00000000000000002e-03" offset="nan"/>\n          <cartesianZ',
            r"/data3D/0/points/prototype/cartesianY: ScaledInteger offset is 'nan', not a finite number",
        ),
    ],
)
def test_what_the_xml_declares_is_checked_before_libe57(tmp_path, rng, old, new, pattern):
    """What libE57 trusts (record counts, poses, scales) is checked against the file: one line
    naming the file, the node and what was found, for reading whole and streaming."""
    from fuzz.mutants import e57_with_xml
    from fuzz.strict import e57_xml

    src = tmp_path / "hand.e57"
    hand_built(src, rng)
    data = src.read_bytes()
    _, xml = e57_xml(data)
    text = xml.decode()
    assert text.count(old) == 1, old
    bad = tmp_path / "bad.e57"
    bad.write_bytes(e57_with_xml(data, text.replace(old, new).encode()))
    for stream in (False, True):
        with pytest.raises(FormatError, match=pattern) as info:
            if stream:
                with mio.open(bad) as r:
                    list(r.chunks(100))
            else:
                mio.read(bad)
        msg = str(info.value)
        assert "\n" not in msg and msg.startswith(f"{bad}: "), msg
    # the same file with the original XML back is read
    bad.write_bytes(e57_with_xml(data, xml))
    assert len(mio.read(bad).points) == 600


@pytest.mark.seed(32)
def test_a_quaternion_of_seven_digits_is_normalized(tmp_path, rng):
    """A pose written with 7 significant digits (norm 1 within 1e-6) is read, its rotation that of
    the normalized quaternion."""
    from fuzz.mutants import e57_with_xml
    from fuzz.strict import e57_xml

    src = tmp_path / "hand.e57"
    hand_built(src, rng)
    data = src.read_bytes()
    _, xml = e57_xml(data)
    q = np.array([9.39372712847378888e-01, 6.03809370702442852e-02, -1.50952342675610696e-01, 3.01904685351221391e-01])
    short = [float(f"{v:.7g}") for v in q]
    text = xml.decode()
    for full, cut in zip(
        ("9.39372712847378888e-01", "6.03809370702442852e-02", "-1.50952342675610696e-01", "3.01904685351221391e-01"),
        short,
    ):
        text = text.replace(f">{full}<", f">{cut!r}<")
    seven = tmp_path / "seven.e57"
    seven.write_bytes(e57_with_xml(data, text.encode()))
    a, b = mio.read(src).points, mio.read(seven).points
    assert abs(np.linalg.norm(short) - 1) > 1e-9  # not a unit quaternion as written
    assert np.allclose(a, b, rtol=0, atol=1e-5)


@pytest.mark.seed(33)
def test_a_root_without_data3d_is_refused(tmp_path, rng):
    """libE57 reads a root whose data3D is renamed as a file of no scans: refused in one line."""
    from fuzz.mutants import e57_with_xml
    from fuzz.strict import e57_xml

    src = tmp_path / "hand.e57"
    hand_built(src, rng)
    data = src.read_bytes()
    _, xml = e57_xml(data)
    bad = tmp_path / "bad.e57"
    bad.write_bytes(e57_with_xml(data, xml.replace(b"data3D", b"dataXD")))
    with pytest.raises(FormatError, match=r"bad.e57: corrupt E57 XML: the root has no data3D") as info:
        mio.read(bad)
    assert "\n" not in str(info.value)
