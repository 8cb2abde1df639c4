"""metadeform.io.las COPC: a COPC input (made by copclib, or by metadeform from a LAS file) written to
.copc.laz is a valid COPC file whose octree is built for the moved points: laspy's CopcReader reads
every point and a box query gives exactly the points in the box; any LAS/LAZ becomes COPC by the
name .copc.laz or format "copc"; a COPC input written to .las/.laz has no COPC records (a warning);
the dimensions, VLRs, EVLRs, CRS and header fields are the source's."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from las_files import (
    check_copc,
    laspy,
    make_copc,
    make_las,
    move,
    stored_records,
    waveform_file,
)

import metadeform as md
from metadeform import io as mio
from metadeform.cli import main
from metadeform.errors import InputError, MetadeformWarning
from metadeform.io.las import _copc
from metadeform.process import deform_file

pytest.importorskip("copclib")


@pytest.fixture
def small_nodes(monkeypatch):
    """Octrees of several levels and buckets for a few thousand points: nodes of 8**3 cells, leaves
    of 400 points, buckets of 3000 points (128**3, 100 000 and 2**21 otherwise)."""
    monkeypatch.setattr(_copc, "_GRID", 3)
    monkeypatch.setattr(_copc, "_FINE", 3)
    monkeypatch.setattr(_copc, "_LEAF", 400)
    monkeypatch.setattr(_copc, "_BUCKET", 3000)


def _expected(src, new):
    """The records of ``src`` with X, Y, Z re-quantized where ``new`` moved them (as a LAS write)."""
    a = laspy.read(str(src))
    rec = a.points.array.copy()
    old = np.column_stack([a.x, a.y, a.z])
    for j, axis in enumerate("XYZ"):
        moved = new[:, j] != old[:, j]
        rec[axis][moved] = np.rint((new[moved, j] - a.header.offsets[j]) / a.header.scales[j]).astype(np.int32)
    return rec


def _copc_records(path):
    return [(u, i) for u, i, _ in stored_records(path)], [(u, i) for u, i, _ in stored_records(path, extended=True)]


def _listing(path):
    return sorted(os.listdir(path))


# --------------------------------------------------------------------------------- COPC inputs


@pytest.mark.seed(20)
def test_a_copc_input_is_read_as_copc(tmp_path, rng):
    src = make_copc(tmp_path / "in.copc.laz", rng)
    assert mio.format_of(src).name == "copc" and mio.format_of(tmp_path / "x.COPC.LAZ").name == "copc"
    assert mio.format_of(tmp_path / "x.laz").name == "las" and mio.EXTENSIONS[".copc.laz"] == "copc"
    g = mio.read(src)
    las = laspy.read(str(src))
    assert g.format == "copc" and np.array_equal(g.points, np.column_stack([las.x, las.y, las.z]))
    assert json.loads(g.metadata["las/header"])["point_format"] == 7
    assert "las/vlrs" not in g.metadata  # the COPC info VLR describes the file's own octree: not carried
    assert [r[:2] for r in stored_records_of(g.metadata["las/evlrs"])] == [("LASF_Projection", 2112)]
    plain = tmp_path / "plain.laz"  # a COPC file by its content, whatever its name
    plain.write_bytes(src.read_bytes())
    assert mio.read(plain).format == "copc"
    with mio.open(plain) as r:
        assert r.format == "copc" and r.n_points == 3000


def stored_records_of(data):
    out, pos = [], 0
    while pos < len(data):
        size = int.from_bytes(data[pos + 20 : pos + 28], "little")
        out.append(
            (data[pos + 2 : pos + 18].split(b"\0")[0].decode(), int.from_bytes(data[pos + 18 : pos + 20], "little"))
        )
        pos += 60 + size
    return out


@pytest.mark.parametrize("stream", [False, True])
@pytest.mark.seed(21)
@pytest.mark.slow
def test_copc_to_copc_rebuilds_the_octree_for_the_moved_points(tmp_path, rng, small_nodes, stream):
    src = make_copc(tmp_path / "in.copc.laz", rng, n=12000)
    g = mio.read(src)
    new, _ = move(g, rng)
    new[:50] += [400.0, -300.0, 60.0]  # far out of the source's octree
    out = tmp_path / "out.copc.laz"
    if stream:
        with mio.open(src) as r, r.writer(out) as w:
            for chunk in r.chunks(2500):
                w.write(chunk, new[chunk.start : chunk.start + len(chunk)])
    else:
        assert mio.write(g.with_points(new), out) == []
    info = check_copc(out, _expected(src, new), rng)
    xyz = np.column_stack([laspy.read(str(out)).x, laspy.read(str(out)).y, laspy.read(str(out)).z])
    assert np.all(np.abs(xyz - xyz.mean(axis=0)) <= info.halfsize + np.abs(info.center - xyz.mean(axis=0)))
    assert _copc_records(out) == (
        [("copc", 1), ("laszip encoded", 22204)],
        [("copc", 1000), ("LASF_Projection", 2112)],
    )
    a, b = laspy.read(str(src)), laspy.read(str(out))
    for key in ("uuid", "system_identifier", "generating_software", "creation_date", "file_source_id"):
        assert getattr(a.header, key) == getattr(b.header, key), key
    assert a.header.global_encoding.value == b.header.global_encoding.value
    assert b.header.parse_crs() is None or b.header.parse_crs() == a.header.parse_crs()
    with laspy.CopcReader.open(str(out)) as r:  # an octree of several levels, each a subsample
        top, deeper = len(r.query(level=0)), len(r.query(level=range(1, 30)))
        assert 0 < top <= 8**3 and top + deeper == 12000 and len(r.query(level=1)) > 0
        assert r.copc_info.gps_min == a.gps_time.min() and r.copc_info.gps_max == a.gps_time.max()
    assert _listing(tmp_path) == ["in.copc.laz", "out.copc.laz"]


@pytest.mark.seed(22)
def test_copc_in_place_and_through_deform(tmp_path, rng, small_nodes):
    src = make_copc(tmp_path / "in.copc.laz", rng, n=6000)
    g = mio.read(src)
    spec = {
        "constraints": [
            {"kind": "point", "center": g.points.mean(axis=0).tolist(), "radius": 150.0, "offset": [0, 0, 25.0]}
        ]
    }
    d = md.Deformer.from_spec(spec)
    expect = _expected(src, d(g.points))
    r = deform_file(d, src, src, in_place=True, chunk=1000)
    assert r.streamed and r.points == 6000 and r.moved > 0
    check_copc(src, expect, rng)
    assert _listing(tmp_path) == ["in.copc.laz"]


# ----------------------------------------------------------------------- LAS and LAZ to COPC


@pytest.mark.parametrize("version, point_format, suffix", [("1.4", 7, ".laz"), ("1.2", 3, ".las"), ("1.4", 6, ".las")])
@pytest.mark.seed(23)
def test_any_las_becomes_copc(tmp_path, rng, small_nodes, version, point_format, suffix):
    src = make_las(
        tmp_path / ("in" + suffix), rng, version=version, point_format=point_format, n=5000, evlr=version == "1.4"
    )
    g = mio.read(src)
    new, _ = move(g, rng)
    out = tmp_path / "out.copc.laz"
    mio.write(g.with_points(new), out)
    a, b = laspy.read(str(src)), laspy.read(str(out))
    assert str(b.header.version) == "1.4" and b.header.point_format.id == {3: 7}.get(point_format, point_format)
    expect = _expected(src, new)
    if point_format == 3:  # to point format 7, as laspy converts, the scan angle in its 1.4 units
        conv = laspy.convert(a, point_format_id=7).points.array
        conv["scan_angle"] = np.rint(a.scan_angle_rank / 0.006).astype(np.int16)
        for axis in "XYZ":
            conv[axis] = expect[axis]
        expect = conv
        assert np.array_equal(np.sort(np.rint(b.scan_angle * 0.006)), np.sort(a.scan_angle_rank.astype(float)))
    check_copc(out, expect, rng)
    vlrs, evlrs = _copc_records(out)
    assert vlrs[0] == ("copc", 1) and vlrs[-1] == ("laszip encoded", 22204)
    carried = [r for r in stored_records(out) if r[0] not in ("copc", "laszip encoded")]
    source = [r for r in stored_records(src) if r[0] != "laszip encoded"]
    assert carried[: len(source)] == source  # the source's VLRs, byte for byte
    if version == "1.2":  # GeoTIFF keys only: the WKT that point formats 6 to 8 need, added
        assert [r[:2] for r in carried[len(source) :]] == [("LASF_Projection", 2112)]
        assert b.header.parse_crs().to_epsg() == a.header.parse_crs().to_epsg() == 32632
        mio.write(g.with_points(new), tmp_path / "c.npz")
        mio.write(mio.read(tmp_path / "c.npz"), tmp_path / "fresh.copc.laz")  # the same through npz
        assert stored_records(tmp_path / "fresh.copc.laz") == stored_records(out)
        check_copc(tmp_path / "fresh.copc.laz", expect, rng)
    else:
        assert len(carried) == len(source)
    if version == "1.4":
        assert evlrs == [("copc", 1000), ("metadeform_test", 7)]
        assert stored_records(out, extended=True)[1:] == stored_records(src, extended=True)
    for key in ("uuid", "system_identifier", "generating_software", "creation_date", "file_source_id"):
        assert getattr(a.header, key) == getattr(b.header, key), key
    assert b.header.global_encoding.wkt


@pytest.mark.seed(24)
def test_copc_by_format_name_and_from_npz(tmp_path, rng):
    src = make_las(tmp_path / "in.las", rng, n=2000, evlr=True)
    g = mio.read(src)
    named = tmp_path / "named.laz"
    mio.write(g, named, format="copc")  # COPC whatever the name
    check_copc(named, laspy.read(str(src)).points.array, rng)
    with mio.open(src) as r, r.writer(tmp_path / "s.laz", format="copc") as w:
        for chunk in r.chunks(700):
            w.write(chunk, chunk.points)
    assert (tmp_path / "s.laz").read_bytes() == named.read_bytes()
    with pytest.raises(InputError, match="format: expected 'las' or 'copc'"), mio.open(src) as r:
        r.writer(tmp_path / "x.laz", format="ply")
    with pytest.raises(RuntimeError, match="user code"), mio.open(src) as r, r.writer(tmp_path / "x.copc.laz") as w:
        for chunk in r.chunks(700):
            w.write(chunk, chunk.points)
        raise RuntimeError("user code")  # the spool and the temporary file removed
    assert _listing(tmp_path) == ["in.las", "named.laz", "s.laz"]
    mio.write(g, tmp_path / "c.npz")
    fresh = tmp_path / "fresh.copc.laz"
    assert mio.write(mio.read(tmp_path / "c.npz"), fresh) == []  # a fresh write from the LAS metadata
    assert fresh.read_bytes() == named.read_bytes()
    hand = mio.Geometry(rng.random((500, 3)) * 100, attributes={"intensity": np.arange(500, dtype=np.uint16)})
    mio.write(hand, tmp_path / "hand.copc.laz")
    h = laspy.read(str(tmp_path / "hand.copc.laz"))
    assert h.header.point_format.id == 6 and np.array_equal(np.sort(h.intensity), np.arange(500))
    check_copc(tmp_path / "hand.copc.laz", h.points.array, rng)


@pytest.mark.seed(25)
def test_copc_to_plain_laz_has_no_copc_records(tmp_path, rng):
    src = make_las(tmp_path / "in.las", rng, n=1500, evlr=True)
    copc = tmp_path / "in.copc.laz"
    mio.write(mio.read(src), copc)
    g = mio.read(copc)
    for out in (tmp_path / "plain.laz", tmp_path / "plain.las"):
        with pytest.warns(
            MetadeformWarning, match=r"plain\.la[sz]: written as plain LAS/LAZ, without the COPC records"
        ):
            mio.write(g.with_points(g.points + 1.0), out)
        vlrs, evlrs = _copc_records(out)
        assert ("copc", 1) not in vlrs and evlrs == [("metadeform_test", 7)]
        assert [r for r in stored_records(out) if r[0] != "laszip encoded"] == [
            r for r in stored_records(copc) if r[0] not in ("copc", "laszip encoded")
        ]
        with pytest.raises(Exception, match="not a valid COPC"):
            laspy.CopcReader.open(str(out))
        b = laspy.read(str(out))
        assert np.array_equal(b.points.array["gps_time"], laspy.read(str(copc)).points.array["gps_time"])
    with mio.open(copc) as r, pytest.warns(MetadeformWarning, match="without the COPC records"):
        with r.writer(tmp_path / "s.laz") as w:
            for chunk in r.chunks(500):
                w.write(chunk, chunk.points + 1.0)
    assert (tmp_path / "s.laz").read_bytes() == (tmp_path / "plain.laz").read_bytes()


@pytest.mark.seed(26)
def test_what_copc_cannot_hold_is_refused(tmp_path, rng):
    src, _ = waveform_file(tmp_path / "w.las", rng, "1.4", 9, "internal")
    out = tmp_path / "w.copc.laz"
    with pytest.raises(
        InputError, match=r"w\.copc\.laz: cannot write point format 9 as COPC: COPC holds point formats 6, 7"
    ):
        mio.write(mio.read(src), out)
    with pytest.raises(InputError, match="cannot write point format 9 as COPC"), mio.open(src) as r:
        r.writer(out)
    assert _listing(tmp_path) == ["w.las"]
    empty = make_las(tmp_path / "e.las", rng, n=0, crs=False, extra=False)
    mio.write(mio.read(empty), tmp_path / "e.copc.laz")
    with laspy.CopcReader.open(str(tmp_path / "e.copc.laz")) as r:
        assert r.header.point_count == 0 and len(r.query()) == 0


# ------------------------------------------------------------------------------ command line


@pytest.mark.seed(27)
@pytest.mark.slow
def test_cli_deform_and_batch_write_copc(tmp_path, rng, capsys):
    src = make_las(tmp_path / "in.laz", rng, n=3000, evlr=True)
    g = mio.read(src)
    spec = tmp_path / "s.json"
    c = g.points.mean(axis=0).tolist()
    spec.write_text(
        json.dumps({"constraints": [{"kind": "point", "center": c, "radius": 200.0, "offset": [0, 0, 5.0]}]})
    )
    assert main(["deform", str(spec), str(src), "-o", str(tmp_path / "o.copc.laz"), "-q"]) == 0
    d = md.Deformer.from_spec(json.loads(spec.read_text()))
    check_copc(tmp_path / "o.copc.laz", _expected(src, d(g.points)), rng)
    assert main(["deform", str(spec), str(src), "-o", str(tmp_path / "f.laz"), "--format", "copc", "-q"]) == 0
    assert (tmp_path / "f.laz").read_bytes() == (tmp_path / "o.copc.laz").read_bytes()
    (tmp_path / "scans").mkdir()
    os.replace(src, tmp_path / "scans" / "in.laz")
    assert (
        main(["batch", str(spec), str(tmp_path / "scans"), "-o", str(tmp_path / "out"), "--format", "copc", "-q"]) == 0
    )
    assert (tmp_path / "out" / "in.copc.laz").read_bytes() == (tmp_path / "o.copc.laz").read_bytes()
    (tmp_path / "copc").mkdir()
    os.replace(tmp_path / "out" / "in.copc.laz", tmp_path / "copc" / "in.copc.laz")
    assert (
        main(["batch", str(spec), str(tmp_path / "copc"), "-o", str(tmp_path / "again"), "--format", "copc", "-q"]) == 0
    )
    assert "in.copc.laz" in os.listdir(tmp_path / "again")  # not in.copc.copc.laz


@pytest.mark.seed(28)
def test_copc_of_points_on_top_of_each_other(tmp_path, rng, small_nodes):
    src = make_las(tmp_path / "in.las", rng, n=4000, extra=False)
    g = mio.read(src)
    new = g.points.copy()
    new[:2500] = new[7]  # 2500 points in one place: down to the deepest level, which keeps them all
    out = tmp_path / "o.copc.laz"
    mio.write(g.with_points(new), out)
    check_copc(out, _expected(src, new), rng)
    with laspy.CopcReader.open(str(out)) as r:
        assert len(r.query(level=_copc._DEPTH)) > 400 and len(r.query(level=range(_copc._DEPTH + 1, 40))) == 0
