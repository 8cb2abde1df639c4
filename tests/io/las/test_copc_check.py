"""COPC inputs checked against their bytes before anything is written: the COPC info VLR, the
hierarchy pages and entries against the LAZ chunk table, and the LAS offset against its scale;
every fault one line, for a read and for a stream, and exit 2 from ``metadeform deform``."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from las_files import WKT, fill, laspy, make_copc, make_las, one_line_error

from metadeform import io as mio
from metadeform.cli import main

copclib = pytest.importorskip("copclib")

_INFO_AT = 375 + 54  # the COPC info VLR's data: the first VLR after the LAS 1.4 header
_ENTRY = np.dtype(
    [("d", "<i4"), ("x", "<i4"), ("y", "<i4"), ("z", "<i4"), ("offset", "<u8"), ("size", "<i4"), ("count", "<i4")]
)


def make_paged(path, rng, n=2000, origin=(500000.0, 5200000.0, 100.0)):
    """A COPC file written by copclib: a root node of every 8th point, the others in the 8 nodes of
    level 1 by octant; node (1, 0, 0, 0) on a child page of its own (copclib writes each page as a
    hierarchy EVLR)."""
    header = laspy.LasHeader(version="1.4", point_format=laspy.PointFormat(7))
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array(origin)
    las = laspy.LasData(header)
    fill(las, rng, n, origin)
    rec = np.ascontiguousarray(las.points.array)
    xyz = np.column_stack([las.x, las.y, las.z])
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    cfg = copclib.CopcConfigWriter(7, copclib.Vector3(*header.scales), copclib.Vector3(*header.offsets), WKT)
    w = copclib.FileWriter(str(path), cfg)
    info = w.copc_config.copc_info
    c, half = (lo + hi) / 2, float((hi - lo).max()) / 2 + 1
    info.center_x, info.center_y, info.center_z, info.halfsize, info.spacing = *c, half, 2 * half / 128
    w.copc_config.las_header.min, w.copc_config.las_header.max = copclib.Vector3(*lo), copclib.Vector3(*hi)
    root = np.arange(n) % 8 == 0
    w.AddNode(copclib.VoxelKey(0, 0, 0, 0), copclib.VectorChar(rec[root].view(np.int8)))
    octant = (xyz >= c).astype(int)
    for k in range(8):
        ix, iy, iz = k & 1, (k >> 1) & 1, k >> 2
        sel = ~root & (octant[:, 0] == ix) & (octant[:, 1] == iy) & (octant[:, 2] == iz)
        page = copclib.VoxelKey(1, 0, 0, 0) if k == 0 else copclib.VoxelKey(0, 0, 0, 0)
        w.AddNode(
            copclib.VoxelKey(1, ix, iy, iz), copclib.VectorChar(np.ascontiguousarray(rec[sel]).view(np.int8)), page
        )
    w.Close()
    return path


def _layout(data):
    """The root page (offset, size), its entries, and the other hierarchy pages {offset: entries}."""
    root, size = struct.unpack_from("<QQ", data, _INFO_AT + 40)
    at, n_evlrs = struct.unpack_from("<QI", data, 235)
    pages = {}
    for _ in range(n_evlrs):
        user, rid, length = struct.unpack_from("<16sHQ", data, at + 2)
        if user.rstrip(b"\0") == b"copc" and rid == 1000:
            pages[at + 60] = np.frombuffer(data, dtype=_ENTRY, count=length // 32, offset=at + 60)
        at += 60 + length
    return root, size, pages.pop(root), pages


def _edited(tmp_path, data, edits, name="bad.copc.laz"):
    out = bytearray(data)
    for at, fmt, value in edits:
        struct.pack_into(fmt, out, at, value)
    path = tmp_path / name
    path.write_bytes(bytes(out))
    return path


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """make_copc's file (every point in the root node): its bytes."""
    return make_copc(tmp_path_factory.mktemp("copc") / "one.copc.laz", np.random.default_rng(3)).read_bytes()


@pytest.fixture(scope="module")
def paged(tmp_path_factory):
    return make_paged(tmp_path_factory.mktemp("copc") / "paged.copc.laz", np.random.default_rng(4)).read_bytes()


def test_untouched_copc_files_read_whole(tmp_path, single, paged, rng):
    for name, data, n in (("one", single, 3000), ("paged", paged, 2000)):
        path = tmp_path / f"{name}.copc.laz"
        path.write_bytes(data)
        g = mio.read(path)
        assert g.format == "copc" and len(g.points) == n
        with mio.open(path) as r:
            assert sum(len(c.points) for c in r.chunks(700)) == n
    _, _, root, pages = _layout(paged)
    assert len(root) == 9 and len(pages) == 1 and (root["count"] == -1).sum() == 1
    # metadeform's own COPC output (several levels) and copclib's empty file
    src = make_las(tmp_path / "in.laz", rng, n=3000, evlr=True)
    mio.write(mio.read(src), tmp_path / "own.copc.laz")
    assert len(mio.read(tmp_path / "own.copc.laz").points) == 3000
    w = copclib.FileWriter(str(tmp_path / "empty.copc.laz"), copclib.CopcConfigWriter(7))
    w.Close()
    assert len(mio.read(tmp_path / "empty.copc.laz").points) == 0


_INFO_CASES = [
    ("center x", 0, "<d", float("nan"), r"corrupt COPC info VLR: center x is nan \(must be finite\)$"),
    ("halfsize", 24, "<d", -1.0, r"corrupt COPC info VLR: halfsize is -1.0 \(must be finite and > 0\)$"),
    ("halfsize 0", 24, "<d", 0.0, r"corrupt COPC info VLR: halfsize is 0.0 "),
    ("spacing", 32, "<d", float("inf"), r"corrupt COPC info VLR: spacing is inf \(must be finite and > 0\)$"),
    ("gps", 56, "<d", float("nan"), r"corrupt COPC info VLR: GPS time minimum is nan"),
]


@pytest.mark.parametrize("stream", [False, True])
@pytest.mark.parametrize("name, at, fmt, value, match", _INFO_CASES, ids=[c[0] for c in _INFO_CASES])
def test_a_corrupt_info_vlr_is_one_line(tmp_path, single, stream, name, at, fmt, value, match):
    one_line_error(_edited(tmp_path, single, [(_INFO_AT + at, fmt, value)]), match, stream)


def _root_cases(data):
    root, size, _, _ = _layout(data)
    off = r"corrupt COPC info VLR: the root hierarchy page at byte {} of {} bytes is not within (the|a) hierarchy EVLR"
    return [
        ("offset +1", 40, root + 1, off.format(root + 1, size)),
        ("offset -32", 40, root - 32, off.format(root - 32, size)),
        ("offset past the file", 40, len(data) + 100, off.format(len(data) + 100, size)),
        ("size 0", 48, 0, r"a root hierarchy page of 0 bytes, not a whole non-zero number of 32-byte entries$"),
        ("size +32", 48, size + 32, off.format(root, size + 32)),
        ("size 2**40", 48, 2**40, off.format(root, 2**40)),
        ("size 31", 48, 31, r"a root hierarchy page of 31 bytes"),
    ]


@pytest.mark.parametrize("stream", [False, True])
def test_a_root_page_off_the_hierarchy_is_one_line(tmp_path, single, paged, stream):
    for data in (single, paged):
        for _, at, value, match in _root_cases(data):
            one_line_error(_edited(tmp_path, data, [(_INFO_AT + at, "<Q", value)]), match, stream)


_STRUCT = {"d": "<i", "x": "<i", "y": "<i", "z": "<i", "offset": "<Q", "size": "<i", "count": "<i"}


def _entry_edits(page, k, **fields):
    """Edits of entry ``k`` of the page at byte ``page``."""
    return [(page + 32 * k + _ENTRY.fields[f][1], _STRUCT[f], int(v)) for f, v in fields.items()]


@pytest.mark.parametrize("stream", [False, True])
def test_corrupt_entries_are_one_line(tmp_path, paged, stream):
    data = paged
    root, _, entries, pages = _layout(data)
    ((child_at, child),) = pages.items()
    # entry 8 is the child page of node (1, 0, 0, 0); entry 7 the root node; 0 to 6 the others
    assert tuple(entries[7])[:4] == (0, 0, 0, 0) and entries[8]["count"] == -1
    e0 = entries[0]
    k0 = f"entry 0 \\(depth 1, {e0['x']} {e0['y']} {e0['z']}\\)"
    cases = [
        (
            dict(d=-1),
            r"corrupt COPC hierarchy: entry 0 \(depth -1, .*\): depth -1 is not an octree level \(0 to 31\)$",
        ),
        (dict(d=2**30), r"entry 0 \(depth 1073741824, .*\): depth 1073741824 is not an octree level"),
        (dict(x=2), rf"entry 0 \(depth 1, 2 {e0['y']} {e0['z']}\): x 2 is outside level 1's 0 to 1$"),
        (dict(y=-1), rf"entry 0 \(depth 1, {e0['x']} -1 {e0['z']}\): y -1 is outside level 1's 0 to 1$"),
        (dict(z=7), r"z 7 is outside level 1's 0 to 1$"),
        (dict(offset=0), rf"{k0}: its {e0['count']} points at byte 0 "),
        (dict(offset=1), rf"{k0}: its {e0['count']} points at byte 1 "),
        (dict(offset=len(data) + 100), rf"{k0}: its {e0['count']} points at byte {len(data) + 100} \("),
        (dict(offset=int(e0["offset"]) + 1), rf"{k0}: .* are not a chunk of the LAZ chunk table$"),
    ]
    for v in (int(e0["size"]) + 1, int(e0["size"]) - 1, 0, 2**31 - 1, -1):
        have = f"the LAZ chunk there \\(chunk \\d+\\) has {e0['count']} points in {e0['size']} bytes$"
        cases.append((dict(size=v), rf"{k0}: {e0['count']} points in {v} bytes at byte {e0['offset']}, {have}"))
    for v in (int(e0["count"]) + 1, int(e0["count"]) - 1, 2**31 - 1):
        cases.append((dict(count=v), rf"{k0}: {v} points in {e0['size']} bytes at byte {e0['offset']}, the LAZ chunk"))
    cases += [
        (dict(count=-2), rf"{k0}: a point count of -2 \(a node has 0 points or more, a child page -1\)$"),
        (dict(count=-1), rf"{k0}: (a child page of {e0['size']} bytes|its child page at byte {e0['offset']} of)"),
        (
            dict(count=0),
            rf"corrupt COPC hierarchy: its nodes hold {2000 - e0['count']} points, the header declares 2000$",
        ),
        # the same key as entry 1, the same chunk as entry 1
        (
            dict(x=entries[1]["x"], y=entries[1]["y"], z=entries[1]["z"]),
            r"entry 1 \(depth 1, .*\): the same node as entry 0 ",
        ),
        (
            dict(offset=entries[1]["offset"], size=entries[1]["size"], count=entries[1]["count"]),
            rf"entry 1 \(depth 1, .*\): its chunk at byte {entries[1]['offset']} is also entry 0 \(depth 1, .*\)'s$",
        ),
        (dict(d=2, x=2 * int(e0["x"]), y=2 * int(e0["y"]), z=2 * int(e0["z"])), None),  # a grandchild: its parent
    ]
    for fields, match in cases:
        if match is None:  # node (1, x, y, z) made its own child
            match = (
                r"corrupt COPC hierarchy: entry 0 \(depth 2, .*\): its parent \(depth 1, .*\) is not in the hierarchy$"
            )
        one_line_error(_edited(tmp_path, data, _entry_edits(root, 0, **fields)), match, stream)
    # the child page: off the hierarchy, or back to the root page
    page = "corrupt COPC hierarchy: entry 8 \\(depth 1, 0 0 0\\): its child page at byte {} of {} bytes is not within"
    for fields, match in [
        (dict(offset=child_at + 1), page.format(child_at + 1, 32)),
        (dict(offset=len(data)), page.format(len(data), 32)),
        (dict(size=64), page.format(child_at, 64)),
        (dict(size=33), r"entry 8 \(depth 1, 0 0 0\): a child page of 33 bytes, not a whole non-zero number"),
        (dict(size=0), r"entry 8 \(depth 1, 0 0 0\): a child page of 0 bytes"),
        (dict(offset=root, size=288), rf"corrupt COPC hierarchy: the page at byte {root} is referred to twice$"),
    ]:
        one_line_error(_edited(tmp_path, data, _entry_edits(root, 8, **fields)), match, stream)
    # an entry of the child page names its page
    node = child[0]
    one_line_error(
        _edited(tmp_path, data, _entry_edits(child_at, 0, size=int(node["size"]) + 1)),
        rf"corrupt COPC hierarchy: entry 0 of the page at byte {child_at} \(depth 1, 0 0 0\): {node['count']} points",
        stream,
    )


def test_an_orphan_root_is_one_line(tmp_path, single):
    root, _, _, _ = _layout(single)
    path = _edited(tmp_path, single, _entry_edits(root, 0, d=1))
    for stream in (False, True):
        one_line_error(
            path,
            r"entry 0 \(depth 1, 0 0 0\): its parent \(depth 0, 0 0 0\) is not in the hierarchy$",
            stream,
        )


# ----------------------------------------------------------------------------------- the offset


@pytest.mark.parametrize("stream", [False, True])
def test_an_offset_beyond_its_scale_is_one_line(tmp_path, single, rng, stream):
    las = make_las(tmp_path / "in.las", rng, n=500, extra=False, crs=False).read_bytes()
    match = (
        r"corrupt LAS header: x offset 1e\+308 is too large for its scale 0.001: one step of the scale is below "
        r"float64's resolution at the offset \(2.22e\+292\)$"
    )
    for data, name in ((las, "big.las"), (single, "big.copc.laz")):
        path = _edited(tmp_path, data, [(131, "<d", 0.001), (155, "<d", 1e308)], name)
        one_line_error(path, match, stream)
    # at the limit and just below it
    one_line_error(
        _edited(tmp_path, las, [(131, "<d", 2.0**-20), (155, "<d", 2.0**32)], "edge.las"), "too large", stream
    )
    ok = _edited(tmp_path, las, [(131, "<d", 2.0**-20), (155, "<d", 2.0**31)], "ok.las")
    assert len(mio.read(ok).points) == 500


# ----------------------------------------------------------------------------------- command line


def test_deform_refuses_a_corrupt_copc_with_exit_2(tmp_path, single, capsys):
    path = _edited(tmp_path, single, [(_INFO_AT + 24, "<d", -1.0)])
    spec = tmp_path / "s.json"
    spec.write_text(
        json.dumps({"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 10.0, "offset": [0, 0, 1.0]}]})
    )
    out = tmp_path / "out.copc.laz"
    assert main(["deform", str(spec), str(path), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "corrupt COPC info VLR: halfsize is -1.0" in err, err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.copc.laz", "s.json"]
