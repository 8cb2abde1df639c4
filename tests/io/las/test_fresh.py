"""metadeform.io.las fresh writes (conversions): attributes kept with their types, the scale rule,
what LAS cannot hold; the las/... metadata brings a file back through npz."""

from __future__ import annotations

import datetime
import uuid

import numpy as np
import pytest
from las_files import (
    VLRList,
    fill,
    header_fields,
    laspy,
    raw_vlrs,
    stored_records,
)

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning

# ---------------------------------------------------------------------------------- conversions


@pytest.mark.seed(10)
def test_las_to_ply_to_las_keeps_values_and_types(tmp_path, rng, las12):
    g = mio.read(las12)
    ply = tmp_path / "c.ply"
    with pytest.raises(FormatError, match=r"the ply format cannot hold las/header of .*pf3\.las; write a format"):
        mio.write(g, ply)  # the LAS header (scales, offsets, software, GPS time type) is not lost silently
    with pytest.warns(MetadeformWarning, match="dropped las/header"):
        assert mio.write(g, ply, drop_attributes=True) == ["las/header"]
    p = mio.read(ply)
    assert p.format == "ply"
    for name in ("intensity", "classification", "gps_time", "red", "green", "blue"):
        assert p.attributes[name].dtype == g.attributes[name].dtype, name
    back = tmp_path / "back.las"
    with pytest.warns(MetadeformWarning):  # the PLY header is not a LAS one
        assert all(k.startswith("ply/") for k in mio.write(p, back, drop_attributes=True))
    b = laspy.read(str(back))
    src = laspy.read(str(las12))
    assert str(b.header.version) == "1.4" and b.header.point_format.id == 7  # no LAS header to follow
    for name in (
        "intensity",
        "classification",
        "gps_time",
        "red",
        "green",
        "blue",
        "user_data",
        "point_source_id",
        "return_number",
        "number_of_returns",
        "scan_direction_flag",
    ):
        ref, got = np.asarray(src[name]), np.asarray(b[name])
        assert got.dtype == ref.dtype and np.array_equal(got, ref), name
    assert b.point_format.dimension_by_name("scan_angle_rank").is_standard is False  # no such field in 6..8
    assert np.array_equal(b.scan_angle_rank, src.scan_angle_rank) and b.scan_angle_rank.dtype == np.int8
    xyz = np.column_stack([b.x, b.y, b.z])
    assert np.all(np.abs(xyz - g.points) <= b.header.scales / 2 * (1 + 1e-6))
    assert np.array_equal(b.header.offsets, np.floor(g.points.min(axis=0)))


def test_las_metadata_goes_to_npz_and_is_lost_elsewhere(tmp_path, las14):
    g = mio.read(las14)
    assert mio.write(g, tmp_path / "c.npz") == []  # npz holds every item
    back = mio.read(tmp_path / "c.npz")
    assert back.metadata == g.metadata and back.attributes["confidence"].dtype == np.float32
    keys = "las/header, las/vlrs, las/evlrs"
    with pytest.raises(FormatError, match=f"the ply format cannot hold {keys} of"):
        mio.write(back, tmp_path / "c.ply")
    with pytest.warns(MetadeformWarning, match=f"dropped {keys}"):
        assert mio.write(back, tmp_path / "c.ply", drop_attributes=True) == keys.split(", ")
    assert mio.FORMATS["las"].lost(back) == [] and mio.FORMATS["copc"].lost(back) == []
    assert mio.FORMATS["las"].lost(mio.Geometry(back.points, metadata={"ply/header": b"{}"})) == ["ply/header"]


def _odd_file(path, rng, version, point_format):
    """A file with extra bytes of every kind (scaled, arrays, the columns of a conversion), a VLR laspy
    would not write back as it is and an EVLR (LAS 1.4), the GPS time type 'adjusted standard'."""
    header = laspy.LasHeader(version=version, point_format=point_format)
    header.add_extra_dims(
        [
            laspy.ExtraBytesParams("confidence", "f4", description="confidence"),
            laspy.ExtraBytesParams("height", "i2", scales=[0.01], offsets=[100.0]),
            laspy.ExtraBytesParams("triple", "3u1"),
            laspy.ExtraBytesParams("rgb_0", "u1", description="column 0 of 2"),
            laspy.ExtraBytesParams("rgb_1", "u1", description="column 1 of 2"),
        ]
    )
    header.scales = np.array([0.01, 0.01, 0.001])
    header.offsets = np.array([300000.0, 4000000.0, -10.0])
    header.system_identifier = "odd rig"
    header.generating_software = "test_fresh.py"
    header.creation_date = datetime.date(2021, 12, 31)
    header.uuid = uuid.UUID(bytes=rng.bytes(16))
    header.file_source_id = 4242
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD
    header.vlrs.append(laspy.VLR("metadeform_test", 4242, "custom record", rng.bytes(100)))
    las = laspy.LasData(header)
    n = 700
    fill(las, rng, n, header.offsets)
    las.confidence = rng.random(n).astype(np.float32)
    las.height = np.round(rng.uniform(0, 300, n), 2)
    las.triple = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    las.rgb_0 = rng.integers(0, 256, n).astype(np.uint8)
    las.rgb_1 = rng.integers(0, 256, n).astype(np.uint8)
    if header.version.minor >= 4:
        las.evlrs = VLRList([laspy.VLR("metadeform_test", 7, "an extended record", rng.bytes(3000))])
    las.write(str(path))
    # the custom VLR: a 16-character user id and a 32-byte description, no NUL, a non-ASCII byte
    data = bytearray(path.read_bytes())
    pos = int.from_bytes(data[94:96], "little")
    for _ in range(int.from_bytes(data[100:104], "little")):
        if data[pos + 18 : pos + 20] == (4242).to_bytes(2, "little"):
            data[pos + 2 : pos + 18] = b"metadeform_tests"
            data[pos + 22 : pos + 54] = b"a description of 32 bytes \xe9\xe9\xe9!!!"
        pos += 54 + int.from_bytes(data[pos + 20 : pos + 22], "little")
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("version, point_format", [("1.2", 3), ("1.4", 6), ("1.4", 8)])
@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.seed(13)
def test_las_to_npz_to_las_gives_the_file_back(tmp_path, rng, version, point_format, suffix):
    src = _odd_file(tmp_path / ("src" + suffix), rng, version, point_format)
    g = mio.read(src)
    assert mio.write(g, tmp_path / "c.npz") == []
    back = mio.read(tmp_path / "c.npz")
    assert back.format == "npz" and back.metadata == g.metadata
    out = tmp_path / ("out" + suffix)
    assert mio.write(back, out) == []
    a, b = laspy.read(str(src)), laspy.read(str(out))
    assert header_fields(a.header) == header_fields(b.header)  # version, point format, scales, GUID, ...
    assert str(b.header.version) == version and b.header.point_format.id == point_format
    assert b.header.global_encoding.gps_time_type == laspy.header.GpsTimeType.STANDARD
    assert raw_vlrs(a.header.vlrs) == raw_vlrs(b.header.vlrs)
    assert [r for u, _, r in stored_records(out) if u != "laszip encoded"] == [
        r for u, _, r in stored_records(src) if u != "laszip encoded"
    ]  # byte for byte
    if version == "1.4":
        assert stored_records(out, extended=True) == stored_records(src, extended=True)
    assert a.points.array.dtype == b.points.array.dtype
    for name in a.points.array.dtype.names:  # every dimension in its field, X, Y, Z included
        assert np.array_equal(a.points.array[name], b.points.array[name]), name
    if point_format == 3:  # the scan angle rank stays the standard one
        assert b.point_format.dimension_by_name("scan_angle_rank").is_standard
    if suffix == ".las":
        assert out.read_bytes() == src.read_bytes()


@pytest.mark.seed(14)
def test_npz_with_changed_attributes_to_las(tmp_path, rng):
    src = _odd_file(tmp_path / "src.las", rng, "1.4", 6)
    g = mio.read(src)
    n = len(g)
    attrs = dict(g.attributes)
    attrs["confidence"] = attrs["confidence"].astype(np.float64) + 1e-9  # no longer fits float32
    attrs["extra"] = np.arange(n, dtype=np.int32)
    del attrs["triple"]
    moved = g.points + [1000.0, 0.0, 0.0]
    h = mio.Geometry(moved, attributes=attrs, metadata=g.metadata)
    out = tmp_path / "out.las"
    assert mio.write(h, out) == []
    b = laspy.read(str(out))
    extra = [d.name for d in b.point_format.extra_dimensions]
    # the file's own dimensions first (triple: zeros), then the new ones, renamed where taken
    assert extra == ["confidence", "height", "triple", "rgb_0", "rgb_1", "confidence_float64", "extra"]
    assert not np.asarray(b.triple).any() and np.array_equal(b.confidence_float64, attrs["confidence"])
    assert np.array_equal(b.height, g.attributes["height"]) and np.array_equal(b.extra, attrs["extra"])
    a = laspy.read(str(src))
    assert header_fields(a.header)[5:11] == header_fields(b.header)[5:11]  # identity fields
    assert np.array_equal(b.header.scales, a.header.scales)
    assert np.array_equal(b.points.array["X"], a.points.array["X"] + 100000)  # the stored scale
    # the file's extra-bytes VLR no longer describes the points: laspy's own, last; the others as stored
    vlrs = stored_records(out)
    assert [(u, i) for u, i, _ in vlrs] == [("metadeform_tests", 4242), ("LASF_Spec", 4)]
    assert vlrs[:1] == [r for r in stored_records(src) if r[1] != 4]
    far = mio.Geometry(g.points * 1e6, attributes=g.attributes, metadata=g.metadata)  # beyond the stored scale
    mio.write(far, out)
    assert not np.array_equal(laspy.read(str(out)).header.scales, a.header.scales)
    bad = mio.Geometry(g.points, metadata={"las/header": b"[1, 2]"})
    with pytest.raises(InputError, match=r"metadata\['las/header'\]: not a LAS header"):
        mio.write(bad, out)


@pytest.mark.seed(11)
def test_fresh_write_holds_every_numeric_attribute(tmp_path, rng):
    n = 500
    pts = rng.uniform(-50, 250, (n, 3)).astype(np.float32)
    nrm = rng.standard_normal((n, 3)).astype(np.float32)
    attrs = {
        "intensity": rng.integers(0, 65536, n).astype(np.int64),  # fits uint16: standard
        "classification": rng.integers(0, 256, n).astype(np.uint8),
        "gps_time": rng.random(n) * 1e6,
        "return_number": rng.integers(1, 16, n).astype(np.int32),  # fits 4 bits
        "number_of_returns": rng.integers(0, 40, n).astype(np.uint8),  # 40 does not fit 4 bits
        "synthetic": rng.random(n) > 0.5,  # bool flag: standard
        "red": rng.integers(0, 256, n).astype(np.uint8),  # uint8 colors fit uint16
        "scan_angle": rng.random(n).astype(np.float32),  # not integral: extra bytes
        "confidence": rng.random(n).astype(np.float32),
        "label": rng.integers(-(2**40), 2**40, n),
        "count": rng.integers(0, 2**63, n, dtype=np.uint64),
        "small": rng.integers(-128, 128, n).astype(np.int8),
        "rgb": rng.integers(0, 256, (n, 3)).astype(np.uint8),
        "x": rng.random(n),  # collides with the coordinate
    }
    g = mio.Geometry(pts, nrm, attributes=attrs)
    assert mio.FORMATS["las"].lost(g) == []
    out = tmp_path / "f.laz"
    assert mio.write(g, out) == []
    b = laspy.read(str(out))
    assert str(b.header.version) == "1.4" and b.header.point_format.id == 7 and b.header.are_points_compressed
    assert b.header.global_encoding.wkt
    assert np.array_equal(b.header.offsets, np.floor(pts.min(axis=0)))
    assert np.array_equal(b.header.scales, [1e-6] * 3)  # extent ~300: 1e-7 would need 3e9 steps
    extra = {d.name: d for d in b.point_format.extra_dimensions}
    assert {k: np.dtype(d.dtype) for k, d in extra.items()} == {
        "nx": np.float32,
        "ny": np.float32,
        "nz": np.float32,
        "number_of_returns_uint8": np.uint8,
        "scan_angle_float32": np.float32,
        "confidence": np.float32,
        "label": np.int64,
        "count": np.uint64,
        "small": np.int8,
        "rgb_0": np.uint8,
        "rgb_1": np.uint8,
        "rgb_2": np.uint8,
        "x_float64": np.float64,
    }
    for name in ("intensity", "classification", "gps_time", "return_number", "synthetic", "red"):
        assert np.array_equal(np.asarray(b[name]), attrs[name]), name
    assert np.array_equal(b.number_of_returns_uint8, attrs["number_of_returns"])
    assert extra["number_of_returns_uint8"].description == "number_of_returns"
    back = mio.read(out)
    assert back.normals.dtype == np.float32 and np.array_equal(back.normals, nrm)
    assert np.all(np.abs(back.points - pts) <= b.header.scales / 2 + 1e-5)  # float32 input rounding
    for name in ("confidence", "label", "count", "small", "rgb"):
        assert back.attributes[name].dtype == attrs[name].dtype, name
        assert np.array_equal(back.attributes[name], attrs[name]), name
    assert back.attributes["rgb"].shape == (n, 3)
    assert back.attributes["x_float64"].dtype == np.float64 and back.extras == ()


def test_fresh_write_lists_what_it_cannot_hold(tmp_path, rng):
    n = 20
    g = mio.Geometry(
        rng.random((n, 3)),
        faces=[[0, 1, 2]],
        attributes={
            "flag": rng.random(n) > 0.5,
            "half": rng.random(n).astype(np.float16),
            "z": rng.random(n) + 0j,
            "tag": np.array([f"p{i}" for i in range(n)]),
            "a_name_that_is_longer_than_32_bytes": np.zeros(n),
            "intensity": rng.random(n).astype(np.float16),
            "ok": np.arange(n),
        },
    )
    expect = ["faces", "flag", "half", "z", "tag", "a_name_that_is_longer_than_32_bytes", "intensity"]
    assert mio.FORMATS["las"].lost(g) == expect
    out = tmp_path / "f.las"
    with pytest.raises(FormatError, match="cannot hold " + ", ".join(expect)):
        mio.write(g, out)
    with pytest.warns(MetadeformWarning):
        assert mio.write(g, out, drop_attributes=True) == expect
    assert list(mio.read(out).attributes)[-1] == "ok"


def test_fresh_scale_rule(tmp_path):
    for extent, scale in [(100.0, 1e-7), (1000.0, 1e-6), (2e6, 1e-3), (5e6, 1e-2), (1e12, 1e3)]:
        g = mio.Geometry(np.array([[10.25, -3.5, 0.0], [10.25 + extent, 0.0, 1.0]]))
        out = tmp_path / "s.las"
        mio.write(g, out)
        h = laspy.read(str(out)).header
        assert h.scales[0] == scale and np.array_equal(h.offsets, [10, -4, 0]), extent
    bad = mio.Geometry(np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]]))
    with pytest.raises(InputError, match=r"points\[1\]: .* is not finite"):
        mio.write(bad, out)
