"""LAS, LAZ and COPC files for the tests of metadeform.io.las, written by laspy (and copclib),
independently of metadeform, and the comparisons the tests make with laspy."""

from __future__ import annotations

import datetime
import uuid

import numpy as np
import pytest

laspy = pytest.importorskip("laspy")
pytest.importorskip("lazrs")

from laspy.vlrs.known import WktCoordinateSystemVlr  # noqa: E402
from laspy.vlrs.vlrlist import VLRList  # noqa: E402

WKT = (
    'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,'
    '298.257223563]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],'
    'PARAMETER["central_meridian",9],PARAMETER["scale_factor",0.9996],PARAMETER["false_easting",500000],'
    'UNIT["metre",1],AUTHORITY["EPSG","32632"]]'
)


def fill(las, rng, n, origin):
    """Random values in every standard dimension of ``las`` (n points around ``origin``)."""
    las.x = origin[0] + rng.uniform(0, 500, n)
    las.y = origin[1] + rng.uniform(0, 500, n)
    las.z = origin[2] + rng.uniform(-20, 80, n)
    fmt = las.point_format
    for dim in fmt.dimensions:
        if dim.name in ("X", "Y", "Z") or not dim.is_standard:
            continue
        if dim.kind.name == "BitField":
            las[dim.name] = rng.integers(0, 2**dim.num_bits, n)
        elif np.dtype(dim.dtype).kind == "f":
            las[dim.name] = rng.uniform(0, 1e6, n).astype(dim.dtype)
        else:
            info = np.iinfo(dim.dtype)
            las[dim.name] = rng.integers(info.min, info.max, n, dtype=dim.dtype, endpoint=True)


def make_las(path, rng, *, version="1.4", point_format=7, n=1000, extra=True, crs=True, evlr=False):
    """A LAS (or LAZ, by extension) file written by laspy, with a distinctive header."""
    header = laspy.LasHeader(version=version, point_format=point_format)
    if extra:
        header.add_extra_dims(
            [
                laspy.ExtraBytesParams("confidence", "f4", description="confidence"),
                laspy.ExtraBytesParams("range", "u2", description="range in cm"),
            ]
        )
    header.scales = np.array([0.001, 0.001, 0.0005])
    header.offsets = np.array([500000.0, 5200000.0, 100.0])
    header.system_identifier = "metadeform test rig"
    header.generating_software = "test_las.py generator"
    header.creation_date = datetime.date(2019, 5, 17)
    header.uuid = uuid.UUID(bytes=rng.bytes(16))
    header.file_source_id = 77
    if crs:
        try:  # laspy's own CRS VLRs where pyproj is installed, else a hand-made WKT VLR
            import pyproj
        except ImportError:
            header.vlrs.append(WktCoordinateSystemVlr(WKT))
            if header.version.minor >= 4:
                header.global_encoding.wkt = True
        else:
            header.add_crs(pyproj.CRS.from_wkt(WKT))
        header.vlrs.append(laspy.VLR("metadeform_test", 4242, "custom record", rng.bytes(100)))
    las = laspy.LasData(header)
    fill(las, rng, n, header.offsets)
    if extra:
        las.confidence = rng.random(n).astype(np.float32)
        las.range = rng.integers(0, 65536, n).astype(np.uint16)
    if evlr:
        las.evlrs = VLRList([laspy.VLR("metadeform_test", 7, "an extended record", rng.bytes(3000))])
    las.write(str(path))
    return path


def raw_vlrs(vlrs):
    return [
        (v.user_id, v.record_id, v.description, v.record_data_bytes()) for v in vlrs if v.user_id != "laszip encoded"
    ]


def header_fields(h):
    return (
        str(h.version),
        h.point_format.id,
        list(h.point_format.dimension_names),
        tuple(h.scales),
        tuple(h.offsets),
        h.system_identifier,
        h.generating_software,
        h.uuid,
        h.creation_date,
        h.file_source_id,
        h.global_encoding.value,
        h.point_count,
        tuple(h.number_of_points_by_return),
    )


def assert_same_file_but_xyz(src, out, moved=None, new_points=None):
    """``out`` holds every dimension of ``src`` other than X, Y, Z bit for bit, its header, VLRs and
    EVLRs; X, Y, Z: the source's integers where not moved, re-quantized where moved; bounds of the
    written points."""
    a, b = laspy.read(str(src)), laspy.read(str(out))
    assert header_fields(a.header) == header_fields(b.header)
    assert raw_vlrs(a.header.vlrs) == raw_vlrs(b.header.vlrs)
    assert raw_vlrs(a.header.evlrs or []) == raw_vlrs(b.header.evlrs or [])
    ra, rb = a.points.array, b.points.array
    assert ra.dtype == rb.dtype
    for name in ra.dtype.names:
        if name not in ("X", "Y", "Z"):
            assert np.array_equal(ra[name], rb[name]), name
    h = a.header
    for j, axis in enumerate("XYZ"):
        if moved is None:
            assert np.array_equal(ra[axis], rb[axis])
            continue
        keep = ~moved[:, j]
        assert np.array_equal(ra[axis][keep], rb[axis][keep]), axis
        expect = np.rint((new_points[moved[:, j], j] - h.offsets[j]) / h.scales[j]).astype(np.int32)
        assert np.array_equal(rb[axis][moved[:, j]], expect), axis
    xyz = np.column_stack([b.x, b.y, b.z])
    assert np.array_equal(b.header.mins, xyz.min(axis=0)) and np.array_equal(b.header.maxs, xyz.max(axis=0))
    return a, b


def move(g, rng, fraction=0.2):
    """New positions: a random fifth of the coordinates moved by up to a metre."""
    new = g.points.copy()
    moved = rng.random(new.shape) < fraction
    new[moved] += rng.uniform(-1, 1, int(moved.sum()))
    return new, moved


def waveform_file(path, rng, version, point_format, where):
    header = laspy.LasHeader(version=version, point_format=point_format)
    las = laspy.LasData(header)
    n = 200
    fill(las, rng, n, (0, 0, 0))
    las.wavepacket_index = np.ones(n, np.uint8)
    las.wavepacket_size = np.full(n, 64, np.uint32)
    las.wavepacket_offset = 60 + 64 * np.arange(n)
    if point_format >= 6:  # one scanner channel: lazrs mis-encodes waveform fields across channels
        las.scanner_channel = np.full(n, 2, np.uint8)
    packets = rng.bytes(64 * n)
    if where == "internal" and version == "1.4":
        las.header.global_encoding.waveform_data_packets_internal = True
        las.evlrs = VLRList(
            [
                laspy.VLR("metadeform_test", 1, "before the packets", rng.bytes(40)),
                laspy.VLR("LASF_Spec", 65535, "waveform packets", packets),
            ]
        )
    elif where == "external":
        las.header.global_encoding.waveform_data_packets_external = True
        (path.parent / (path.stem + ".wdp")).write_bytes(b"\0" * 60 + packets)
    las.write(str(path))
    if where == "internal" and version == "1.4":  # laspy keeps the header's packet offset: set it
        data = bytearray(path.read_bytes())
        data[227:235] = (laspy.read(str(path)).header.start_of_first_evlr + 60 + 40).to_bytes(8, "little")
        path.write_bytes(bytes(data))
    if where == "internal" and version == "1.3":  # LAS 1.3: the packet record after the points
        data = bytearray(path.read_bytes())
        start = len(data)
        rec = (
            b"\0\0"
            + b"LASF_Spec".ljust(16, b"\0")
            + (65535).to_bytes(2, "little")
            + len(packets).to_bytes(8, "little")
            + b"waveform packets".ljust(32, b"\0")
        )
        data += rec + packets
        data[6:8] = (int.from_bytes(data[6:8], "little") | 2).to_bytes(2, "little")
        data[227:235] = start.to_bytes(8, "little")
        path.write_bytes(bytes(data))
    return path, packets


def packets_of(path):
    """The internal waveform packets of a file, found through its header's offset."""
    data = path.read_bytes()
    start = int.from_bytes(data[227:235], "little")
    length = int.from_bytes(data[start + 20 : start + 28], "little")
    assert data[start + 2 : start + 11] == b"LASF_Spec"
    return data[start + 60 : start + 60 + length]


def stored_records(path, extended=False):
    """The VLRs (or EVLRs) of a file as stored: (user id, record id, whole record), in order."""
    data = path.read_bytes()
    if extended:
        pos, n, head = int.from_bytes(data[235:243], "little"), int.from_bytes(data[243:247], "little"), 60
    else:
        pos, n, head = int.from_bytes(data[94:96], "little"), int.from_bytes(data[100:104], "little"), 54
    out = []
    for _ in range(n):
        size = int.from_bytes(data[pos + 20 : pos + (28 if extended else 22)], "little")
        user = data[pos + 2 : pos + 18].split(b"\0")[0].decode("latin-1")
        out.append((user, int.from_bytes(data[pos + 18 : pos + 20], "little"), data[pos : pos + head + size]))
        pos += head + size
    return out


def make_copc(path, rng, n=3000, origin=(500000.0, 5200000.0, 100.0)):
    """A COPC file written by copclib (point format 7, a WKT CRS; every point in the root node)."""
    copc = pytest.importorskip("copclib")
    pf = laspy.PointFormat(7)
    header = laspy.LasHeader(version="1.4", point_format=pf)
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array(origin)
    las = laspy.LasData(header)
    fill(las, rng, n, origin)
    las.return_number = rng.integers(1, 4, n)
    rec = las.points.array
    xyz = np.column_stack([las.x, las.y, las.z])
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    cfg = copc.CopcConfigWriter(7, copc.Vector3(*header.scales), copc.Vector3(*header.offsets), WKT)
    w = copc.FileWriter(str(path), cfg)
    info = w.copc_config.copc_info
    c, half = (lo + hi) / 2, float((hi - lo).max()) / 2 + 1
    info.center_x, info.center_y, info.center_z, info.halfsize, info.spacing = *c, half, 2 * half / 128
    w.copc_config.las_header.min, w.copc_config.las_header.max = copc.Vector3(*lo), copc.Vector3(*hi)
    w.AddNode(copc.VoxelKey(0, 0, 0, 0), copc.VectorChar(np.ascontiguousarray(rec).view(np.int8)))
    w.Close()
    return path


def sorted_records(array):
    """The records of a point array as a sorted array of bytes strings (a multiset of points)."""
    array = np.ascontiguousarray(array)
    return np.sort(array.view(np.dtype((np.void, array.dtype.itemsize))).ravel())


def check_copc(path, expect, rng, boxes=12):
    """``path`` is a COPC file that laspy's CopcReader reads whole, with the records ``expect``
    (in any order), and whose box queries give exactly the points in the box."""
    with laspy.CopcReader.open(str(path)) as r:
        assert r.header.point_count == len(expect)
        everything = r.query()
        assert everything.array.dtype == expect.dtype
        assert np.array_equal(sorted_records(everything.array), sorted_records(expect))
        s, o = r.header.scales, r.header.offsets
        ints = np.column_stack([expect["X"], expect["Y"], expect["Z"]]).astype(np.int64)
        lo, hi = ints.min(axis=0), ints.max(axis=0)
        for k in range(boxes):
            a = lo + ((hi - lo) * rng.random(3) * 0.8).astype(np.int64)
            b = a + ((hi - lo) * rng.random(3) * (0.05 if k % 2 else 0.6)).astype(np.int64)
            two_d = k % 3 == 0
            bounds = (
                laspy.copc.Bounds(a[:2] * s[:2] + o[:2], b[:2] * s[:2] + o[:2])
                if two_d
                else laspy.copc.Bounds(a * s + o, b * s + o)
            )
            got = r.query(bounds)
            axes = 2 if two_d else 3
            inside = np.all((ints[:, :axes] >= a[:axes]) & (ints[:, :axes] <= b[:axes]), axis=1)
            assert np.array_equal(sorted_records(got.array), sorted_records(expect[inside])), k
        return r.copc_info


def one_line_error(path, match, stream=False):
    """A FormatError of one line that starts with the file's name and matches ``match``, from
    ``io.read`` or (``stream``) from reading every chunk through ``io.open``."""
    import re

    import pytest

    from metadeform import io as mio
    from metadeform.errors import FormatError

    with pytest.raises(FormatError) as info:
        if stream:
            with mio.open(path) as r:
                for _ in r.chunks(100):
                    pass
        else:
            mio.read(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    assert re.search(match, msg), msg
