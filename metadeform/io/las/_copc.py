"""COPC files (Cloud Optimized Point Cloud, copc.io 1.0): LAZ 1.4 files whose points are stored by
the nodes of an octree, written through copclib; read as any LAZ file (laspy), queried by laspy's
``CopcReader``.

The octree is built for the points as written. The root node is the cube around them (the COPC
info VLR's center and halfsize); every node has a sampling grid of 128 x 128 x 128 cells (the COPC
``spacing`` is the width of the root's cells, halved at each level). Going down from the root, a
node keeps the first point of each of its non-empty cells and passes the others to its children,
until a node has at most 100 000 points left, which it keeps (a leaf; level 20 keeps whatever is
left): every level is an even subsample of the cloud, as viewers expect. A point's node is chosen
with laspy's own node bounds (root minimum + key * root width / 2**level, in float64): every node
holds only points within its bounds, so a box query returns exactly the points in the box.

Memory. The octree needs every point before it can be written: the records are spooled to a file
beside the target as they come, in blocks. They are then sorted on disk into buckets, the subtrees
below the shallowest level at which no subtree holds more than 2**21 points (a counting sort over a
128**3 histogram of the points), and each bucket's octree is built in memory. The nodes above the
buckets take points from every bucket; those are gathered in a second spool and written last.
Memory holds one bucket (2**21 points at most, unless one 128th of the extent holds more) or one
block of records; disk holds two copies of the records (uncompressed) until the file is written.

copclib writes the LAS 1.4 header, the COPC info VLR, the extra-bytes and LAZ VLRs, one LAZ chunk
per node and the hierarchy EVLR. What it has no parameter for (the source's other VLRs and EVLRs,
its exact extra-bytes VLR, its header fields, the bounds and return counts) is put in by copying
its file once more with the source's VLRs after the COPC info VLR, every absolute offset after them
shifted (the LAZ chunk table's, the hierarchy entries', the COPC info's) and the header completed.
"""

from __future__ import annotations

import builtins
import contextlib
import functools
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from ...errors import InputError, require
from .._atomic import sync, temp_path
from .._format import DEFAULT_CHUNK
from ._header import _COPC_USER, _EXTRA_BYTES, _LASZIP, _c_string, _laspy, _one_line, _Record
from ._layout import _patch
from ._rewrite import _Source, _target_of

_INSTALL = "pip install 'metadeform[scans]'"
#: Point formats a COPC file may have.
COPC_POINT_FORMATS = (6, 7, 8)
#: The COPC point format of a LAS point format: 0 and 1 -> 6, 2 and 3 (colours) -> 7.
_COPC_OF = {0: 6, 1: 6, 2: 7, 3: 7, 6: 6, 7: 7, 8: 8}
_GRID = 7  # log2 of a node's sampling grid (128 cells per axis)
_DEPTH = 20  # the deepest level
_LEAF = 100_000  # a node with at most this many points left keeps them all
_BUCKET = 1 << 21  # points sorted in memory at once (one bucket)
_FINE = 7  # depth of the histogram the buckets are chosen from (at most _GRID: see _Octree)
_COPC_INFO_SIZE = 160
_ENTRY = np.dtype([("key", "<i4", (4,)), ("offset", "<u8"), ("size", "<i4"), ("count", "<i4")])
_WKT_BIT = 16  # global encoding: the CRS is WKT (required for point formats 6 to 10)
_WAVEFORM_BITS = 2 | 4


def _copclib() -> Any:
    return require("copclib", "writing COPC files", _INSTALL)


def copc_point_format(point_format: int, name: str) -> int:
    """The point format a COPC copy of a file of ``point_format`` has (6, 7 or 8).

    Raises
    ------
    InputError
        Point formats 4, 5, 9 and 10 (their waveform fields have no place in formats 6 to 8).
    """
    if point_format not in _COPC_OF:
        raise InputError(
            f"{name}: cannot write point format {point_format} as COPC: COPC holds point formats 6, 7 "
            f"and 8, without the waveform fields; write a .las or .laz file"
        )
    return _COPC_OF[point_format]


def converter(source: Any) -> tuple[Any, Callable[[np.ndarray], np.ndarray]]:
    """The COPC point format (laspy) of records of the laspy point format ``source`` (extra bytes
    kept), and the function converting such records to it: the dimensions copied by name (as
    laspy's ``convert``), the scan angle rank (degrees) to the scan angle (0.006 degree steps)."""
    laspy = _laspy()
    target_id = _COPC_OF[source.id]
    if target_id == source.id:
        return source, lambda array: array
    target = laspy.PointFormat(target_id)
    target.dimensions.extend(source.extra_dimensions)

    def convert(array: np.ndarray) -> np.ndarray:
        rec = laspy.PackedPointRecord.from_point_record(laspy.PackedPointRecord(array, source), target)
        rank = np.asarray(array["scan_angle_rank"], dtype=np.float64)
        rec["scan_angle"] = np.rint(rank / 0.006).astype(np.int16)
        return rec.array

    return target, convert


def scratch(target: str, what: str) -> str:
    """A new empty file beside ``target`` with a temporary name of :func:`metadeform.io.atomic_path`
    (``.<name>.<12 hex>.tmp.<what>``), so that a batch's clean-up removes it if the process is
    killed; the caller removes it."""
    for _ in range(100):
        path = temp_path(os.path.realpath(target), "." + what)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
            return path
        except FileExistsError:  # pragma: no cover - astronomically unlikely
            continue
        except OSError as exc:
            raise InputError(f"{target}: cannot write: {exc.strerror}") from None
    raise InputError(f"{target}: cannot create a temporary file beside it")  # pragma: no cover


def vlr_bytes(user_id: str, record_id: int, description: str, data: bytes) -> bytes:
    """One VLR as stored (54-byte header and data)."""
    return (
        b"\0\0"
        + user_id.encode("latin-1")[:16].ljust(16, b"\0")
        + struct.pack("<HH", record_id, len(data))
        + description.encode("latin-1")[:32].ljust(32, b"\0")
        + data
    )


def records_of(data: bytes, extended: bool) -> list[tuple[str, int, bytes]]:
    """The (user id, record id, whole record) of the VLRs (EVLRs) stored one after the other."""
    out, pos, head = [], 0, 60 if extended else 54
    while pos + head <= len(data):
        user = _c_string(data[pos + 2 : pos + 18])
        (rid,) = struct.unpack_from("<H", data, pos + 18)
        (length,) = struct.unpack_from("<Q" if extended else "<H", data, pos + 20)
        out.append((user, rid, data[pos : pos + head + length]))
        pos += head + length
    return out


@dataclass
class CopcSpec:
    """What a COPC file is made of besides its points.

    Attributes
    ----------
    point_format : laspy.PointFormat
        Of the records given to :meth:`CopcWriter.write` (6, 7 or 8, with extra bytes).
    scales, offsets : (3,) float
        Of the records' X, Y, Z.
    header : bytes
        The first 94 bytes of the source's LAS header (any version): file source id, global
        encoding, GUID, system identifier, generating software, creation date are taken from it.
    vlrs : list of bytes
        The VLRs to carry, whole (headers included), in order; a LAZ or COPC VLR among them is left
        out, the extra-bytes VLR replaces copclib's.
    evlrs : list of (size, write)
        The EVLRs to carry after the hierarchy: their whole size and a function writing them.
    wkt : str or None
        A WKT VLR to add where ``vlrs`` has a CRS only as GeoTIFF keys (point formats 6 to 8 need WKT).
    """

    point_format: Any
    scales: Any
    offsets: Any
    header: bytes
    vlrs: list = field(default_factory=list)
    evlrs: list = field(default_factory=list)
    wkt: str | None = None


class CopcWriter:
    """A COPC file written at ``path`` from blocks of point records (see the module docstring).

    ``write(records)`` spools a block; ``finish()`` builds the octree and writes the file;
    ``abandon()`` removes what was written. ``name`` is the target, for messages and for the
    temporary files beside it.
    """

    def __init__(self, spec: CopcSpec, path: str, name: str):
        _copclib()  # fail before anything is written
        self.spec, self.path, self.name = spec, path, name
        self.dtype = spec.point_format.dtype()
        self.files: list[str] = []
        self.spool = self._scratch("spool")
        self.out: IO[bytes] | None = builtins.open(self.spool, "wb")
        self.written = 0
        self.lo = np.full(3, np.iinfo(np.int32).max, dtype=np.int64)
        self.hi = np.full(3, np.iinfo(np.int32).min, dtype=np.int64)
        self.gps = [np.inf, -np.inf]
        self.returns = np.zeros(15, dtype=np.uint64)
        self.done = False

    def _scratch(self, what: str) -> str:
        path = scratch(self.name, what)
        self.files.append(path)
        return path

    def write(self, records: np.ndarray) -> None:
        """Spool a block of records (the dtype of ``spec.point_format``)."""
        if records.dtype != self.dtype:
            raise InputError(f"{self.name}: records of another point format given to the COPC writer")
        if not records.shape[0]:
            return
        assert self.out is not None
        records = np.ascontiguousarray(records)
        for j, axis in enumerate("XYZ"):
            self.lo[j] = min(self.lo[j], int(records[axis].min()))
            self.hi[j] = max(self.hi[j], int(records[axis].max()))
        if "gps_time" in (records.dtype.names or ()):
            self.gps = [
                min(self.gps[0], float(records["gps_time"].min())),
                max(self.gps[1], float(records["gps_time"].max())),
            ]
        # return number: the low 4 bits of byte 14 of a point format 6 to 10 record
        rn = records.view(np.uint8).reshape(records.shape[0], -1)[:, 14] & 0x0F
        self.returns += np.bincount(rn, minlength=16)[1:16].astype(np.uint64)
        records.tofile(self.out)
        self.written += records.shape[0]

    def finish(self) -> None:
        """Build the octree, write the COPC file at ``path`` and remove the temporary files."""
        assert self.out is not None
        self.out.close()
        self.out = None
        try:
            raw = self._scratch("copclib.laz")
            info = _Octree(self).write(raw)
            _assemble(self, raw, info)
        finally:
            self._cleanup()
        self.done = True

    def abandon(self) -> None:
        if self.out is not None:
            with contextlib.suppress(OSError):
                self.out.close()
            self.out = None
        self._cleanup()
        self.done = True

    def _cleanup(self) -> None:
        for path in self.files:
            with contextlib.suppress(OSError):
                os.unlink(path)
        self.files = []

    def scaled(self, records: np.ndarray) -> np.ndarray:
        """(n, 3) float64 coordinates of records, as laspy computes them (X * scale + offset)."""
        out = np.empty((records.shape[0], 3))
        for j, axis in enumerate("XYZ"):
            out[:, j] = records[axis] * float(self.spec.scales[j]) + float(self.spec.offsets[j])
        return out


@dataclass
class _Info:
    center: np.ndarray
    halfsize: float
    spacing: float


class _Octree:
    """The octree of a spooled COPC file, written through copclib (see the module docstring).

    Every point gets its cell at level ``_DEPTH`` (integer coordinates 0 .. 2**20 - 1 per axis),
    as a Morton code (the bits of x, y, z interleaved, 3 per level, the node's child digit of
    laspy's ``VoxelKey.child``): its node at level d is ``code >> 3 (20 - d)`` and the sampling-grid
    cell of that node its cell at level d + 7, ``code >> 3 (13 - d)``; sorted codes list the nodes
    of a level one after the other. The bucket level B is at most 7, so that a grid cell of a node
    above the buckets never spans two buckets: each bucket picks the points of the upper nodes in
    its own cells, independently of the others.
    """

    def __init__(self, w: CopcWriter):
        self.w = w
        self.n = w.written
        self.itemsize = w.dtype.itemsize
        lo = w.lo.astype(np.float64) * w.spec.scales + w.spec.offsets
        hi = w.hi.astype(np.float64) * w.spec.scales + w.spec.offsets
        if not self.n:
            lo = hi = np.asarray(w.spec.offsets, dtype=np.float64)
        center = (lo + hi) / 2
        # a margin of a few scale steps: every point strictly inside the root cube
        half = float(np.max(hi - lo)) / 2 * (1 + 1e-9) + 4 * float(np.max(w.spec.scales))
        self.info = _Info(center, half, 2 * half / 2**_GRID)
        self.root = center - half  # laspy's root bounds: center -/+ halfsize
        self.width = float((center[0] + half) - (center[0] - half))
        self.nodes = 0

    def codes(self, records: np.ndarray) -> np.ndarray:
        """The Morton codes (int64) of the level-20 cells of records, each the cell whose laspy
        bounds (root minimum + cell * width / 2**20) contain the point."""
        x = self.w.scaled(records)
        step = self.width / 2**_DEPTH
        c = np.floor((x - self.root) / step)
        c -= x < self.root + c * step
        c += x > self.root + (c + 1) * step
        c = np.clip(c, 0, 2**_DEPTH - 1).astype(np.int64)
        return (_spread(c[:, 2]) << 2) | (_spread(c[:, 1]) << 1) | _spread(c[:, 0])

    def write(self, path: str) -> _Info:
        copc = _copclib()
        spec = self.w.spec
        pf = spec.point_format
        eb = pf.num_extra_bytes
        cfg = copc.CopcConfigWriter(
            pf.id,
            copc.Vector3(*map(float, spec.scales)),
            copc.Vector3(*map(float, spec.offsets)),
            "",
            copc.EbVlr(eb),
            False,
        )
        try:
            self.writer = copc.FileWriter(path, cfg)
        except Exception as exc:
            raise InputError(f"{self.w.name}: cannot write COPC: {_one_line(exc)}") from None
        ci = self.writer.copc_config.copc_info
        ci.center_x, ci.center_y, ci.center_z = map(float, self.info.center)
        ci.halfsize, ci.spacing = self.info.halfsize, self.info.spacing
        self.copc = copc
        try:
            if self.n:
                self._build()
            self.writer.Close()
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{self.w.name}: cannot write COPC: {_one_line(exc)}") from None
        return self.info

    # -------------------------------------------------------------------------------- octree

    def _block(self, f: IO[bytes], start: int, count: int) -> np.ndarray:
        f.seek(start * self.itemsize)
        data = np.fromfile(f, dtype=self.w.dtype, count=count)
        if data.shape[0] != count:
            raise InputError(f"{self.w.name}: a temporary file of the COPC writer was cut short")
        return data

    def _build(self) -> None:
        spool = self.w.spool
        if self.n <= _BUCKET:
            with builtins.open(spool, "rb") as f:
                records = self._block(f, 0, self.n)
            self._bucket(records, 0, None)
            return
        # the histogram of the level-7 cells, and the bucket level
        counts = np.zeros(8**_FINE, dtype=np.int64)
        with builtins.open(spool, "rb") as f:
            for a in range(0, self.n, DEFAULT_CHUNK):
                code = self.codes(self._block(f, a, min(DEFAULT_CHUNK, self.n - a)))
                counts += np.bincount(code >> (3 * (_DEPTH - _FINE)), minlength=8**_FINE)
        level = next((b for b in range(_FINE + 1) if counts.reshape(8**b, -1).sum(axis=1).max() <= _BUCKET), _FINE)
        per = counts.reshape(8**level, -1).sum(axis=1)
        # counting sort of the spool by bucket, on disk
        starts = np.concatenate([[0], np.cumsum(per)[:-1]])
        sorted_path = self.w._scratch("buckets")
        fill = starts.copy()
        small = np.uint16 if 8**level <= 1 << 16 else np.uint32
        with builtins.open(spool, "rb") as f, builtins.open(sorted_path, "r+b") as out:
            out.truncate(self.n * self.itemsize)
            for a in range(0, self.n, DEFAULT_CHUNK):
                block = self._block(f, a, min(DEFAULT_CHUNK, self.n - a))
                bid = (self.codes(block) >> (3 * (_DEPTH - level))).astype(small)
                order = np.argsort(bid, kind="stable")  # a radix sort for 16-bit ids
                bid, block = bid[order], block[order]
                cuts = np.flatnonzero(bid[1:] != bid[:-1]) + 1
                for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [bid.size]])):
                    b = int(bid[lo])
                    out.seek(int(fill[b]) * self.itemsize)
                    block[lo:hi].tofile(out)
                    fill[b] += hi - lo
        with contextlib.suppress(OSError):
            os.unlink(spool)
        upper = _Upper(self)
        with builtins.open(sorted_path, "rb") as f:
            for i in np.flatnonzero(per):
                self._bucket(self._block(f, int(starts[i]), int(per[i])), level, upper)
        with contextlib.suppress(OSError):
            os.unlink(sorted_path)
        upper.write()

    def _bucket(self, records: np.ndarray, level: int, upper: _Upper | None) -> None:
        """Place the points of one bucket (a subtree at ``level``): the points of the upper nodes
        go to ``upper``, the others are written node by node.

        Level by level, the points left are sorted (stably) by their grid cell's code, which lists
        the nodes one after the other and, in a cell, the points in file order: the first of each
        cell is the node's; a node with few points left keeps them all."""
        codes = self.codes(records)
        left = np.arange(records.shape[0])
        for d in range(_DEPTH + 1):
            if not left.size:
                return
            cb = min(d + _GRID, _DEPTH) - d  # levels between a node and its grid cells
            key = codes[left] >> (3 * (_DEPTH - d - cb))
            order = np.argsort(key, kind="stable")
            left, key = left[order], key[order]
            node = key >> (3 * cb)
            new_node = np.concatenate([[True], node[1:] != node[:-1]])
            first = np.concatenate([[True], key[1:] != key[:-1]])  # the first point of its cell
            if d < level:  # a node above the buckets: this bucket's points of its grid
                assert upper is not None
                upper.add(d, _node_key(node[0]), records[left[first]])
                left = left[~first]
                continue
            starts = np.flatnonzero(new_node)
            sizes = np.diff(np.concatenate([starts, [node.size]]))
            leaf = (sizes <= _LEAF) | (d == _DEPTH)  # per node: it keeps every point left
            taken = first | np.repeat(leaf, sizes)
            mine = np.flatnonzero(taken)  # grouped by node
            bounds = np.searchsorted(mine, starts)
            ends = np.concatenate([bounds[1:], [mine.size]])
            for s_, a, e in zip(starts, bounds, ends):
                if e > a:
                    self.add(d, _node_key(node[s_]), records[left[mine[a:e]]])
            left = left[~taken]

    def add(self, depth: int, key: tuple[int, int, int], records: np.ndarray) -> None:
        """Write one node."""
        vk = self.copc.VoxelKey(int(depth), int(key[0]), int(key[1]), int(key[2]))
        data = np.ascontiguousarray(records).view(np.int8)
        self.writer.AddNode(vk, self.copc.VectorChar(data))
        self.nodes += 1


def _spread(v: np.ndarray) -> np.ndarray:
    """The 20 low bits of each int64 at every third bit (bit i at bit 3 i)."""
    v = v & 0x1FFFFF
    v = (v | (v << 32)) & 0x1F00000000FFFF
    v = (v | (v << 16)) & 0x1F0000FF0000FF
    v = (v | (v << 8)) & 0x100F00F00F00F00F
    v = (v | (v << 4)) & 0x10C30C30C30C30C3
    return (v | (v << 2)) & 0x1249249249249249


def _compact(v: int) -> int:
    """The inverse of :func:`_spread` for one value: every third bit, from bit 0."""
    return sum(((v >> (3 * i)) & 1) << i for i in range(21))


def _node_key(code: Any) -> tuple[int, int, int]:
    """The x, y, z of a node's key from its Morton code."""
    c = int(code)
    return _compact(c), _compact(c >> 1), _compact(c >> 2)


class _Upper:
    """The points of the nodes above the buckets, gathered from every bucket (spooled to a file
    with their node's number) and written node by node at the end."""

    def __init__(self, tree: _Octree):
        self.tree = tree
        self.path = tree.w._scratch("upper")
        self.f = builtins.open(self.path, "wb")
        self.keys: dict[tuple[int, int, int, int], int] = {}
        self.ids: list[np.ndarray] = []

    def add(self, depth: int, key: tuple[int, int, int], records: np.ndarray) -> None:
        k = (depth, *key)
        i = self.keys.setdefault(k, len(self.keys))
        records.tofile(self.f)
        self.ids.append(np.full(records.shape[0], i, dtype=np.int64))

    def write(self) -> None:
        self.f.close()
        if not self.ids:
            return
        ids = np.concatenate(self.ids)
        self.ids = []
        order = np.argsort(ids, kind="stable")
        counts = np.bincount(ids, minlength=len(self.keys))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        tree = self.tree
        with builtins.open(self.path, "rb") as f:
            for k, i in self.keys.items():
                rows = order[starts[i] : starts[i] + counts[i]]
                # rows of one node, read in runs (a node's points came from one bucket after another)
                parts = []
                cuts = np.flatnonzero(np.diff(rows) != 1) + 1
                for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [rows.size]])):
                    parts.append(tree._block(f, int(rows[a]), int(b - a)))
                tree.add(k[0], (k[1], k[2], k[3]), np.concatenate(parts))


def _assemble(w: CopcWriter, raw: str, info: _Info) -> None:
    """The final file at ``w.path``: copclib's file at ``raw`` with the source's VLRs, EVLRs and
    header fields put in (see the module docstring)."""
    spec = w.spec
    with builtins.open(raw, "rb") as f:
        head = bytearray(f.read(375))
        (old_offset,) = struct.unpack_from("<I", head, 96)
        (evlr_start,) = struct.unpack_from("<Q", head, 235)
        f.seek(375)
        theirs = records_of(f.read(old_offset - 375), extended=False)
        f.seek(evlr_start)
        hierarchy = [r for r in records_of(f.read(), extended=True) if r[:2] == (_COPC_USER, 1000)]
    by_key = {(u, r): data for u, r, data in theirs}
    copc_info = bytearray(by_key[(_COPC_USER, 1)])
    laszip = by_key[_LASZIP]
    carried = [v for v in spec.vlrs if not _skip(v)]
    if spec.wkt is not None:
        carried.append(vlr_bytes("LASF_Projection", 2112, "OGC WKT", spec.wkt.encode() + b"\0"))
    if not any(_key(v) == _EXTRA_BYTES for v in carried) and spec.point_format.num_extra_bytes:
        carried.append(by_key[_EXTRA_BYTES])
    vlrs = [bytes(copc_info), *carried, laszip]
    offset = 375 + sum(len(v) for v in vlrs)
    shift = offset - old_offset
    # COPC info: the root hierarchy page moves with everything else; the GPS time range
    (root,) = struct.unpack_from("<Q", copc_info, 54 + 40)
    struct.pack_into("<Q", copc_info, 54 + 40, root + shift)
    if np.isfinite(w.gps[0]):
        struct.pack_into("<dd", copc_info, 54 + 56, w.gps[0], w.gps[1])
    vlrs[0] = bytes(copc_info)
    # header: the source's identity fields, copclib's layout, the bounds and counts of the points
    head[4:24] = spec.header[4:24]
    head[26:94] = spec.header[26:94]
    (ge,) = struct.unpack_from("<H", head, 6)
    struct.pack_into("<H", head, 6, (ge & ~_WAVEFORM_BITS) | _WKT_BIT)
    struct.pack_into("<II", head, 96, offset, len(vlrs))
    lo = w.lo.astype(np.float64) * spec.scales + spec.offsets
    hi = w.hi.astype(np.float64) * spec.scales + spec.offsets
    if not w.written:
        lo = hi = np.zeros(3)
    struct.pack_into("<6d", head, 179, hi[0], lo[0], hi[1], lo[1], hi[2], lo[2])
    struct.pack_into("<Q", head, 247, w.written)
    struct.pack_into("<15Q", head, 255, *map(int, w.returns))
    hier = bytearray(hierarchy[0][2]) if hierarchy else bytearray()
    if hier:
        entries = np.frombuffer(hier, dtype=_ENTRY, offset=60).copy()
        moved = entries["offset"] >= old_offset
        entries["offset"][moved] = (entries["offset"][moved].astype(np.int64) + shift).astype(np.uint64)
        hier[60:] = entries.tobytes()
    struct.pack_into("<QI", head, 235, evlr_start + shift, (1 if hier else 0) + len(spec.evlrs))
    with builtins.open(raw, "rb") as f, builtins.open(w.path, "wb") as out:
        out.write(head)
        for v in vlrs:
            out.write(v)
        f.seek(old_offset)
        first = bytearray(f.read(min(8, evlr_start - old_offset)))
        if len(first) == 8:  # the LAZ chunk table's offset
            (table,) = struct.unpack("<q", first)
            struct.pack_into("<q", first, 0, table + shift)
        out.write(first)
        left = evlr_start - old_offset - len(first)
        while left:
            block = f.read(min(left, 1 << 20))
            if not block:
                raise InputError(f"{w.name}: copclib's file was cut short")
            out.write(block)
            left -= len(block)
        out.write(hier)
        for _, put in spec.evlrs:
            put(out)
        sync(out)


def _key(record: bytes) -> tuple[str, int]:
    return _c_string(record[2:18]), struct.unpack_from("<H", record, 18)[0]


def _skip(record: bytes) -> bool:
    """VLRs a COPC file does not take from its source: the LAZ VLR (copclib's is the one for its
    chunks) and the source's COPC records (they describe the source's octree)."""
    key = _key(record)
    return key == _LASZIP or key[0] == _COPC_USER


def _copy_record(copy: Callable[[IO[bytes], _Record], None], rec: _Record, out: IO[bytes]) -> None:
    copy(out, rec)


def geotiff_wkt(header: Any, vlrs: list[bytes], evlrs: list[tuple[str, int]]) -> str | None:
    """The WKT of a CRS recorded only as GeoTIFF keys (laspy's ``parse_crs``, through pyproj), for
    the WKT VLR that point formats 6 to 8 need; None where there is none to make (or no pyproj).
    ``vlrs``: the records carried; ``evlrs``: the (user id, record id) of the EVLRs carried."""
    keys = {_key(v) for v in vlrs} | set(evlrs)
    if ("LASF_Projection", 34735) not in keys or ("LASF_Projection", 2112) in keys:
        return None
    try:
        crs = header.parse_crs()
        return None if crs is None else str(crs.to_wkt())
    except Exception:  # no pyproj, or keys pyproj cannot read: the GeoTIFF VLRs are kept as they are
        return None


class CopcOutput:
    """A COPC copy of a LAS/LAZ source (the interface of :class:`._rewrite._Output`): the
    source's dimensions (point formats 0 to 3 converted to 6 or 7), VLRs, EVLRs and header fields,
    its points in octree order."""

    def __init__(self, src: _Source, path: str):
        self.src, self.path = src, path
        self.name = _target_of(path)
        probe = src.probe
        copc_point_format(probe.point_format, self.name)
        pf, self.convert = converter(src.header.point_format)
        vlrs = [v.raw for v in probe.vlrs]
        evlrs = [
            (rec.size, functools.partial(_copy_record, src.copy, rec))
            for rec in probe.evlrs
            if rec.user_id != _COPC_USER
        ]
        h = src.header
        spec = CopcSpec(pf, np.asarray(h.scales), np.asarray(h.offsets), probe.header[:94], vlrs, evlrs)
        spec.wkt = geotiff_wkt(h, vlrs, [r.key for r in probe.evlrs])
        self.out = CopcWriter(spec, path, self.name)
        self.written = 0

    def write(
        self,
        array: np.ndarray,
        points: np.ndarray | None,
        normals: np.ndarray | None,
        old: np.ndarray | None = None,
        inplace: bool = False,
    ) -> None:
        h = self.src.header
        out = (
            array
            if points is None
            else _patch(
                array, h.scales, h.offsets, points, normals, self.src.layout, self.written, self.src.path, old, inplace
            )
        )
        self.out.write(self.convert(out))
        self.written += out.shape[0]

    def finish(self) -> None:
        n = self.src.probe.n_points
        if self.written != n:
            self.abandon()
            raise InputError(
                f"{self.name}: {self.written} of the {n} points of {self.src.path} were written; "
                "a COPC copy needs them all"
            )
        self.out.finish()

    def abandon(self) -> None:
        if not self.out.done:
            self.out.abandon()
