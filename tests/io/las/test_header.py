"""metadeform.io.las reading: every dimension in laspy's dtype, the header and records as
metadata, the format table; broken files give one line."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from las_files import (
    laspy,
    make_las,
    one_line_error,
    stored_records,
)

from metadeform import io as mio

# ----------------------------------------------------------------------------------------- read


@pytest.mark.parametrize("name", ["las12", "las14", "laz14", "las15"])
def test_read_every_dimension_in_laspy_dtype(request, name):
    path = request.getfixturevalue(name)
    g = mio.read(path)
    las = laspy.read(str(path))
    assert g.format == "las" and g.source == str(path) and g.normals is None and g.faces is None
    assert g.points.dtype == np.float64
    assert np.array_equal(g.points, np.column_stack([las.x, las.y, las.z]))
    dims = [d for d in las.point_format.dimension_names if d not in ("X", "Y", "Z")]
    assert list(g.attributes) == dims
    for d in dims:
        ref = np.asarray(las[d])
        assert g.attributes[d].dtype == ref.dtype and np.array_equal(g.attributes[d], ref), d
    assert g.extras == ()
    if name == "las12":
        assert {"gps_time", "red", "scan_angle_rank", "classification"} <= set(g.attributes)
        assert list(g.metadata) == ["las/header"]  # no VLRs, no EVLRs
    else:
        assert g.attributes["confidence"].dtype == np.float32 and g.attributes["range"].dtype == np.uint16
        assert list(g.metadata) == ["las/header", "las/vlrs", "las/evlrs"]
        vlrs = [r for u, i, r in stored_records(path) if u != "laszip encoded"]
        assert len(vlrs) == 3 and g.metadata["las/vlrs"] == b"".join(vlrs)  # extra bytes, WKT, custom
        assert g.metadata["las/evlrs"] == b"".join(r for _, _, r in stored_records(path, extended=True))
    h = las.header
    assert json.loads(g.metadata["las/header"]) == {
        "version": str(h.version),
        "point_format": h.point_format.id,
        "point_size": h.point_format.size,
        "scales": list(h.scales),
        "offsets": list(h.offsets),
        "guid": str(h.uuid),
        "global_encoding": h.global_encoding.value,
        "file_source_id": 77,
        "system_identifier": "metadeform test rig",
        "generating_software": "test_las.py generator",
        "creation_date": "2019-05-17",
    }


# -------------------------------------------------------------------------------- broken files


@pytest.mark.parametrize("stream", [False, True])
def test_broken_files_give_one_line(tmp_path, rng, las14, laz14, stream):
    data = las14.read_bytes()
    offset = int.from_bytes(data[96:100], "little")
    size = int.from_bytes(data[105:107], "little")
    cases = [
        (
            "points.las",
            data[: offset + size * 400 + 17],
            r"truncated: the header declares 1000 points, the file holds 400$",
        ),
        ("header.las", data[:150], r"truncated: the file ends inside the LAS header"),
        ("header14.las", data[:300], r"truncated: the file ends inside the LAS 1.4 header"),
        ("vlrs.las", data[: offset - 10], r"truncated: the point data should start at byte"),
        ("garbage.las", rng.bytes(5000), r"not a LAS file \(no 'LASF' signature\)"),
        ("lasf.las", b"LASF" + rng.bytes(5000), r"(corrupt|truncated|unsupported)"),
        ("empty.las", b"", r"empty file"),
        ("half.laz", laz14.read_bytes()[: laz14.stat().st_size // 2], r"truncated"),
        ("evlr.las", data[:-100], r"truncated: EVLR 0 declares 3000 bytes"),
    ]
    for name, content, match in cases:
        path = tmp_path / name
        path.write_bytes(content)
        one_line_error(path, match, stream)


def test_laz_cut_inside_the_points(tmp_path, rng):
    src = make_las(tmp_path / "p.laz", rng, n=200_000, extra=False, crs=False)
    data = src.read_bytes()
    offset = int.from_bytes(data[96:100], "little")
    path = tmp_path / "cut.laz"
    path.write_bytes(data[: offset + (len(data) - offset) // 3])
    for stream in (False, True):
        one_line_error(path, r"truncated", stream)
    # the chunk table kept (and pointed to), half of the compressed points gone
    (table,) = struct.unpack_from("<q", data, offset)
    keep = offset + (table - offset) // 2
    cut = bytearray(data[:keep] + data[table:])
    cut[offset : offset + 8] = struct.pack("<q", keep)
    path.write_bytes(bytes(cut))
    half = table - keep
    for stream in (False, True):  # refused from the chunk table, before lazrs decompresses
        one_line_error(
            path,
            rf"truncated or corrupt LAZ: its chunk table lists 4 chunks of {table - offset - 8} bytes in all, the "
            rf"file holds {table - offset - 8 - half} bytes of chunks$",
            stream,
        )


def test_las_is_in_the_format_table():
    fmt = mio.FORMATS["las"]
    assert fmt.extensions == (".las", ".laz") and fmt.open is not None
    assert mio.EXTENSIONS[".laz"] == "las" and mio.format_of("x.LAZ").name == "las"


# ------------------------------------------------------------------ the header's counts against the bytes


def _edited(tmp_path, data, name, edits):
    """``data`` with ``(offset, struct format, value)`` edits, as ``tmp_path/name``."""
    out = bytearray(data)
    for at, fmt, value in edits:
        struct.pack_into(fmt, out, at, value)
    path = tmp_path / name
    path.write_bytes(bytes(out))
    return path


@pytest.mark.parametrize("stream", [False, True])
@pytest.mark.seed(41)
def test_header_fields_checked_against_the_bytes(tmp_path, rng, stream):
    """Counts that do not fit the bytes between the point offset and the EVLRs (or the end), scales
    and offsets that are not finite, a point format the version does not have: one line each."""
    n = 110_000
    las14 = make_las(tmp_path / "big14.las", rng, n=n, extra=False, crs=False, evlr=True)
    data = las14.read_bytes()
    size = struct.unpack_from("<H", data, 105)[0]
    offset = struct.unpack_from("<I", data, 96)[0]
    (evlr_start,) = struct.unpack_from("<Q", data, 235)
    assert evlr_start == offset + n * size
    cases = [
        # the 64-bit count says 1000 while 110,000 records follow (was: a 37 KB output, the rest gone)
        (
            [(247, "<Q", 1000)],
            rf"wrong point count: the header declares 1000 points of {size} bytes, the {n * size} bytes from "
            rf"the point offset to the first EVLR hold {n}$",
        ),
        ([(247, "<Q", n + 1)], rf"truncated: the header declares {n + 1} points, the file holds {n}$"),
        ([(131, "<d", float("inf"))], r"corrupt LAS header: x scale is inf \(a scale must be finite and non-zero\)"),
        ([(147, "<d", 0.0)], r"corrupt LAS header: z scale is 0.0 \(a scale must be finite and non-zero\)"),
        ([(163, "<d", float("nan"))], r"corrupt LAS header: y offset is nan \(a offset must be finite\)"),
        (
            [(104, "<B", 8)],
            rf"corrupt LAS header: point size {size} is smaller than the 38 bytes of point format 8",
        ),
        (
            [(105, "<H", size - 1)],
            rf"corrupt LAS header: point size {size - 1} is smaller than the {size} bytes of point format 7",
        ),
        ([(72, "<B", 0x99)], r"corrupt LAS header: the generating software 'test_las.py ge\\x99erator' holds bytes"),
        ([(25, "<B", 2)], r"corrupt LAS header: point format 7 does not exist in LAS 1.2 \(it needs LAS 1.4"),
    ]
    for k, (edits, pattern) in enumerate(cases):
        path = _edited(tmp_path, data, f"bad{k}.las", edits)
        one_line_error(path, pattern, stream)
    # the EVLRs end the file
    path = tmp_path / "after_evlr.las"
    path.write_bytes(data + b"notes\n")
    one_line_error(
        path, rf"wrong length: 6 bytes after the last EVLR \(EVLR 0 ends at byte {len(data)}, the file", stream
    )
    # a legacy count (point formats 0-5) that contradicts the 64-bit one
    las = make_las(tmp_path / "pf3.las", rng, point_format=3, n=500, extra=False, crs=False)
    pf3 = las.read_bytes()
    path = _edited(tmp_path, pf3, "legacy.las", [(107, "<I", 400)])  # a count that contradicts the other
    one_line_error(path, r"the legacy point count 400 differs from the 64-bit one 500", stream)
    assert struct.unpack_from("<I", pf3, 107) == (0,)  # laspy's: the 64-bit count is the file's
    # bytes past the last point of a file without EVLRs
    path = tmp_path / "appended.las"
    path.write_bytes(pf3 + bytes(17))
    one_line_error(path, r"the 17017 bytes from the point offset to the end of the file hold 500 and 17 bytes$", stream)


@pytest.mark.seed(42)
def test_the_64_bit_count_is_refused_by_deform(tmp_path, rng):
    """The CLI: one line, exit 2, nothing written."""
    import subprocess
    import sys

    src = make_las(tmp_path / "s.las", rng, n=20_000, extra=False, crs=False)
    bad = _edited(tmp_path, src.read_bytes(), "bad.las", [(247, "<Q", 1000)])
    spec = tmp_path / "spec.json"
    spec.write_text(
        json.dumps(
            {"constraints": [{"kind": "point", "center": [500000, 5200000, 100], "offset": [0, 0, 1], "radius": 10}]}
        )
    )
    out = tmp_path / "out.las"
    r = subprocess.run(
        [sys.executable, "-m", "metadeform", "deform", str(spec), str(bad), "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "wrong point count: the header declares 1000 points" in r.stderr and str(bad) in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.las", "s.las", "spec.json"]
