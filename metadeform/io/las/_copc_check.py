"""The COPC records of a COPC file (copc.io 1.0) checked against the file before it is read.

metadeform builds a COPC output's octree from the points (see :mod:`._copc`): the input's info VLR
and hierarchy are never used, so a corrupt one would pass through unseen. These checks read them
as the COPC specification lays them out, and refuse a file that is not what it says:

* the COPC info VLR (``copc``, 1; 160 bytes, the first VLR of a LAS 1.4 file of point format 6, 7
  or 8 whose points are LAZ compressed): the octree's center (3 float64), halfsize and spacing
  (float64, finite, both > 0 where the file has points), the offset and byte size of the root
  hierarchy page (uint64 each), the GPS time range (2 float64, finite);
* the hierarchy EVLRs (``copc``, 1000; copclib writes one per page): pages of 32-byte entries, the
  root page where the info VLR says, every page inside one EVLR's data, each read once, no two
  overlapping. An entry is a voxel
  key (level ``d`` and ``x``, ``y``, ``z``, int32 each, ``0 <= x, y, z < 2**d``), an offset
  (uint64), a byte size and a point count (int32 each). A point count of -1 makes it a child page
  (offset and byte size a page inside the EVLR's data, a whole number of entries); 0, a node with
  no points; more, a node whose points are exactly one chunk of the LAZ chunk table (its offset,
  byte count and point count).
* the nodes: no key twice, every node's parent among them (the octree is one tree from the root),
  no chunk in two nodes, and their points add up to the header's point count (so that every chunk
  is a node's).
"""

from __future__ import annotations

import math
import struct
from typing import IO, NoReturn

import numpy as np

from ...errors import FormatError
from ._laz import Chunks

#: The COPC info VLR's data: center x, y, z, halfsize, spacing, root page offset and byte size,
#: GPS time minimum and maximum (then 88 reserved bytes).
_INFO = struct.Struct("<5dQQ2d")
_INFO_SIZE = 160
_POINT_FORMATS = (6, 7, 8)
#: One hierarchy entry.
_ENTRY = np.dtype(
    [("d", "<i4"), ("x", "<i4"), ("y", "<i4"), ("z", "<i4"), ("offset", "<u8"), ("size", "<i4"), ("count", "<i4")]
)
_KEY = np.dtype([("d", "<i4"), ("x", "<i4"), ("y", "<i4"), ("z", "<i4")])
_LEVELS = 32  # levels 0 to 31: x, y, z are int32
_PAGE = -1  # the point count of a child page entry


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def check_copc(
    path: str,
    f: IO[bytes],
    *,
    info: bytes,
    first: bool,
    version: str,
    point_format: int,
    chunks: Chunks | None,
    n: int,
    hierarchy: list[tuple[int, int]],
) -> None:
    """Check the COPC info VLR and the hierarchy of a COPC file (see the module docstring).

    Parameters
    ----------
    path : str
        The file, for messages.
    f : binary file
        The file, open (its position is left anywhere).
    info : bytes
        The data of the COPC info VLR.
    first : bool
        Whether the COPC info VLR is the file's first VLR.
    version : str
        The LAS version, ``"1.4"`` for a COPC file.
    point_format : int
        The header's point format.
    chunks : Chunks or None
        The chunks of the LAZ chunk table (:func:`._laz.check_laz`); None where the points are
        not compressed.
    n : int
        The header's point count.
    hierarchy : list of (int, int)
        The byte range (start, end) of the data of each hierarchy EVLR (``copc``, 1000), in the
        order of the file.

    Raises
    ------
    FormatError
        One line naming the element (the info VLR, the hierarchy, entry k of a page) and what was
        found.
    """
    what = "corrupt COPC"
    if version != "1.4" or point_format not in _POINT_FORMATS or chunks is None:
        _fail(
            path,
            f"{what}: it has the COPC info VLR but is a LAS {version} file of point format {point_format}"
            f"{' with uncompressed points' if chunks is None else ''} (COPC is LAZ 1.4 of point format 6, 7 or 8)",
        )
    if not first:
        _fail(path, f"{what}: the COPC info VLR is not the first VLR")
    if len(info) != _INFO_SIZE:
        _fail(path, f"{what} info VLR: {len(info)} bytes of data, {_INFO_SIZE} expected")
    cx, cy, cz, half, spacing, root, root_size, t0, t1 = _INFO.unpack_from(info)
    finite = (("center x", cx), ("center y", cy), ("center z", cz), ("GPS time minimum", t0), ("GPS time maximum", t1))
    for name, v in finite:
        if not math.isfinite(v):
            _fail(path, f"{what} info VLR: {name} is {v!r} (must be finite)")
    for name, v in (("halfsize", half), ("spacing", spacing)):
        if not (math.isfinite(v) and (v > 0 or (n == 0 and v == 0))):
            _fail(path, f"{what} info VLR: {name} is {v!r} (must be finite and > 0)")
    if not hierarchy:
        _fail(path, f"{what}: no hierarchy EVLR (copc 1000)")
    h = _Hierarchy(hierarchy)
    if not h.within(np.array([root], dtype=np.uint64), np.array([root_size], dtype=np.int64))[0]:
        _fail(
            path,
            f"{what} info VLR: the root hierarchy page at byte {root} of {root_size} bytes is not within {h.where}",
        )
    if root_size % _ENTRY.itemsize or (n and not root_size):
        _fail(
            path,
            f"{what} info VLR: a root hierarchy page of {root_size} bytes, not a whole non-zero number of "
            f"{_ENTRY.itemsize}-byte entries",
        )
    nodes = _walk(path, f, root, root_size, h, chunks)
    _check_nodes(path, nodes, n)


class _Hierarchy:
    """The byte ranges of the hierarchy EVLRs' data: where pages may be."""

    def __init__(self, ranges: list[tuple[int, int]]) -> None:
        self.lo = np.array([a for a, _ in ranges], dtype=np.uint64)
        self.hi = np.array([b for _, b in ranges], dtype=np.uint64)
        self.bytes = sum(b - a for a, b in ranges)
        spans = ", ".join(f"{a} to {b}" for a, b in ranges[:3]) + (", ..." if len(ranges) > 3 else "")
        self.where = (
            f"the hierarchy EVLR's data (bytes {spans})"
            if len(ranges) == 1
            else f"a hierarchy EVLR's data ({len(ranges)} EVLRs, bytes {spans})"
        )

    def within(self, offset: np.ndarray, size: np.ndarray) -> np.ndarray:
        """Whether each range ``offset`` (uint64), ``size`` (int64) bytes lies in one EVLR's data."""
        r = np.searchsorted(self.lo, offset, side="right") - 1
        hi = self.hi[np.maximum(r, 0)]
        # offset + size <= hi as hi - offset >= size: uint64 offsets may be near 2**64
        room = hi - np.minimum(offset, hi)
        return (r >= 0) & (offset <= hi) & (size >= 0) & (room >= np.maximum(size, 0).astype(np.uint64))


def _label(page: int, root: bool, i: int, e: np.void) -> str:
    at = "" if root else f" of the page at byte {page}"
    return f"entry {i}{at} (depth {e['d']}, {e['x']} {e['y']} {e['z']})"


def _walk(
    path: str, f: IO[bytes], root: int, root_size: int, h: _Hierarchy, chunks: Chunks
) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Read the pages from the root page, each checked: the node entries of each (the page's
    offset, its node entries, their indices in the page), the root page's first."""
    what = "corrupt COPC hierarchy"
    pending, seen, total = [(root, root_size)], set(), 0
    starts, ends, nodes = [], [], []
    while pending:
        at, size = pending.pop()
        if at in seen:
            _fail(path, f"{what}: the page at byte {at} is referred to twice")
        seen.add(at)
        total += size
        if total > h.bytes:
            _fail(path, f"{what}: its pages hold more than the {h.bytes} bytes of the hierarchy EVLRs' data")
        f.seek(at)
        raw = f.read(size)
        if len(raw) != size:
            _fail(path, f"{what}: the file ends inside the page at byte {at}")
        e = np.frombuffer(raw, dtype=_ENTRY)
        starts.append(at)
        ends.append(at + size)
        bad = _first_bad(e, h, chunks)
        if bad is not None:
            i, msg = bad
            _fail(path, f"{what}: {_label(at, at == root, i, e[i])}: {msg}")
        page = e["count"] == _PAGE
        pending += [(int(o), int(s)) for o, s in zip(e["offset"][page], e["size"][page])]
        nodes.append((at, e[~page], np.flatnonzero(~page)))
    order = np.argsort(starts)
    s, t = np.asarray(starts)[order], np.asarray(ends)[order]
    overlap = np.flatnonzero(s[1:] < t[:-1])
    if len(overlap):
        k = overlap[0]
        _fail(path, f"{what}: the page at byte {s[k + 1]} overlaps the page at byte {s[k]} ({t[k] - s[k]} bytes)")
    return nodes


def _first_bad(e: np.ndarray, h: _Hierarchy, chunks: Chunks) -> tuple[int, str] | None:
    """The first entry of a page that is not what it should be, and why (None where all are)."""
    d = e["d"].astype(np.int64)
    count = e["count"].astype(np.int64)
    size = e["size"].astype(np.int64)
    offset = e["offset"]
    bad = np.zeros(len(e), dtype=bool)
    why = np.zeros(len(e), dtype=np.int8)

    def flag(mask: np.ndarray, code: int) -> None:
        new = mask & ~bad
        why[new] = code
        bad[new] = True

    flag((d < 0) | (d >= _LEVELS), 1)
    side = np.left_shift(np.int64(1), np.clip(d, 0, _LEVELS - 1))
    for code, axis in ((2, "x"), (3, "y"), (4, "z")):
        v = e[axis].astype(np.int64)
        flag((v < 0) | (v >= side), code)
    flag(count < _PAGE, 5)
    page = count == _PAGE
    inside = h.within(offset, size)
    flag(page & ((size <= 0) | (size % _ENTRY.itemsize != 0)), 6)
    flag(page & ~inside, 7)
    node = count > 0
    k = np.searchsorted(chunks.offsets.astype(np.uint64), offset)
    k = np.minimum(k, max(len(chunks.offsets) - 1, 0))
    if len(chunks.offsets):
        at_chunk = chunks.offsets.astype(np.uint64)[k] == offset
        same = at_chunk & (chunks.byte_counts[k] == size) & (chunks.point_counts[k] == count)
    else:
        at_chunk = same = np.zeros(len(e), dtype=bool)
    flag(node & ~at_chunk, 8)
    flag(node & ~same, 9)
    if not bad.any():
        return None
    i = int(np.flatnonzero(bad)[0])
    x = e[i]
    messages = {
        1: f"depth {x['d']} is not an octree level (0 to {_LEVELS - 1})",
        5: f"a point count of {x['count']} (a node has 0 points or more, a child page -1)",
        6: f"a child page of {x['size']} bytes, not a whole non-zero number of {_ENTRY.itemsize}-byte entries",
        7: f"its child page at byte {x['offset']} of {x['size']} bytes is not within {h.where}",
        8: f"its {x['count']} points at byte {x['offset']} ({x['size']} bytes) are not a chunk of the LAZ chunk table",
    }
    if why[i] in (2, 3, 4):
        axis = "xyz"[why[i] - 2]
        messages[why[i]] = f"{axis} {x[axis]} is outside level {x['d']}'s 0 to {(1 << int(x['d'])) - 1}"
    if why[i] == 9:
        j = int(k[i])
        messages[9] = (
            f"{x['count']} points in {x['size']} bytes at byte {x['offset']}, the LAZ chunk there (chunk {j}) has "
            f"{chunks.point_counts[j]} points in {chunks.byte_counts[j]} bytes"
        )
    return i, messages[int(why[i])]


def _check_nodes(path: str, nodes: list[tuple[int, np.ndarray, np.ndarray]], n: int) -> None:
    """The nodes of all pages (the root page's first): keys once each, every parent present, no
    chunk twice, the points adding up to ``n``."""
    what = "corrupt COPC hierarchy"
    root = nodes[0][0]
    e = np.concatenate([x for _, x, _ in nodes])
    page = np.concatenate([np.full(len(x), at, dtype=np.int64) for at, x, _ in nodes])
    index = np.concatenate([i for _, _, i in nodes])

    def label(i: int) -> str:
        return _label(int(page[i]), int(page[i]) == root, int(index[i]), e[i])

    keys = np.zeros(len(e), dtype=_KEY)
    for name in _KEY.names or ():
        keys[name] = e[name]
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    twice = np.flatnonzero(ks[1:] == ks[:-1])
    if len(twice):
        a, b = sorted((int(order[twice[0]]), int(order[twice[0] + 1])))
        _fail(path, f"{what}: {label(b)}: the same node as {label(a)}")
    parents = np.zeros(len(e), dtype=_KEY)
    parents["d"] = keys["d"] - 1
    for name in ("x", "y", "z"):
        parents[name] = keys[name] >> 1
    child = keys["d"] > 0
    pos = np.minimum(np.searchsorted(ks, parents), max(len(ks) - 1, 0))
    orphan = np.flatnonzero(child & (ks[pos] != parents)) if len(ks) else np.zeros(0, dtype=np.int64)
    if len(orphan):
        i = int(orphan[0])
        p = parents[i]
        key = f"depth {p['d']}, {p['x']} {p['y']} {p['z']}"
        _fail(path, f"{what}: {label(i)}: its parent ({key}) is not in the hierarchy")
    full = np.flatnonzero(e["count"] > 0)
    by = full[np.argsort(e["offset"][full], kind="stable")]
    again = np.flatnonzero(e["offset"][by][1:] == e["offset"][by][:-1])
    if len(again):
        a, b = sorted((int(by[again[0]]), int(by[again[0] + 1])))
        _fail(path, f"{what}: {label(b)}: its chunk at byte {e['offset'][b]} is also {label(a)}'s")
    total = int(e["count"][full].astype(np.int64).sum())
    if total != n:
        _fail(path, f"{what}: its nodes hold {total} points, the header declares {n}")
