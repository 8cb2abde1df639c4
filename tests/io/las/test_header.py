"""metadeform.io.las reading: every dimension in laspy's dtype, the header and records as
metadata, the format table; broken files give one line."""

from __future__ import annotations

import json
import re
import struct

import numpy as np
import pytest
from las_files import (
    laspy,
    make_las,
    stored_records,
)

from metadeform import io as mio
from metadeform.errors import FormatError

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


def _one_line_error(path, match, stream=False):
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
        _one_line_error(path, match, stream)


def test_laz_cut_inside_the_points(tmp_path, rng):
    src = make_las(tmp_path / "p.laz", rng, n=200_000, extra=False, crs=False)
    data = src.read_bytes()
    offset = int.from_bytes(data[96:100], "little")
    path = tmp_path / "cut.laz"
    path.write_bytes(data[: offset + (len(data) - offset) // 3])
    for stream in (False, True):
        _one_line_error(path, r"truncated", stream)
    # the chunk table kept (and pointed to), half of the compressed points gone
    (table,) = struct.unpack_from("<q", data, offset)
    keep = offset + (table - offset) // 2
    cut = bytearray(data[:keep] + data[table:])
    cut[offset : offset + 8] = struct.pack("<q", keep)
    path.write_bytes(bytes(cut))
    _one_line_error(path, r"truncated or corrupt LAZ compressed points: IoError")
    _one_line_error(path, r"truncated or corrupt LAZ compressed points after point 100000: IoError", stream=True)


def test_las_is_in_the_format_table():
    fmt = mio.FORMATS["las"]
    assert fmt.extensions == (".las", ".laz") and fmt.open is not None
    assert mio.EXTENSIONS[".laz"] == "las" and mio.format_of("x.LAZ").name == "las"
