"""E57 files (ASTM E2807 3D imaging data), through pye57 and its libE57Format bindings.

Reading
-------
Every scan of ``data3D`` is read whole, every point field of its prototype with it (pye57's
``read_scan`` reads only a fixed list of fields, so the fields are read through pye57's
``libe57`` buffers, one per field):

* ``points``: the points of all scans stacked in scan order, in **world coordinates**: each scan's
  pose (rotation quaternion ``w x y z`` and translation, :class:`pye57.ScanHeader`) applied to its
  ``cartesianX/Y/Z`` (or, for a scan that stores only ``sphericalRange/Azimuth/Elevation``, to the
  cartesian point pye57 derives from them); float64 world units. An identity rotation (or a zero
  translation) is not applied, so a NaN coordinate stays in its axis.
* ``normals``: the surface-normal extension fields (``nor:normalX/Y/Z``) when every scan has them,
  rotated by the pose (float64); otherwise these fields are attributes.
* ``attributes``: every other point field, by its E57 name: ``intensity``, ``colorRed``,
  ``colorGreen``, ``colorBlue``, ``rowIndex``, ``columnIndex``, ``returnIndex``, ``returnCount``,
  ``timeStamp``, ``cartesianInvalidState``, ``isColorInvalid`` ..., extension fields (``pre:name``)
  and fields of nested structures (``a/b``). Types: a single-precision float is float32, a double
  float64, a scaled integer its scaled float64 value, an integer the smallest of uint8, int8,
  uint16, int16, uint32, int32 and int64 that holds its declared range. A field some scans lack is
  0 for their points. ``scan_index`` (uint32) tells which scan each point comes from. Points whose
  ``cartesianInvalidState`` is not 0 are read like the others (their state is an attribute).
* ``metadata``: the file's structure, so that a conversion to npz and back gives the same file
  (:attr:`Geometry.metadata`): ``e57/structure``, every node but the points' records as JSON (the
  extensions, the root's nodes with ``images2D``, and each scan's name, GUID, pose, bounds, sensor
  and acquisition data, ``pointGroupingSchemes``, the points' prototype and codecs), and each
  blob's bytes (an image's JPEG or PNG) as ``e57/blob<node path>``
  (``e57/blob/images2D/0/pinholeRepresentation/jpegImage``). Other formats cannot hold them: a
  conversion to PLY, LAS, ... lists them (under ``--drop-attributes``: drops them).
* ``extras``: point fields that pye57's buffers cannot hold (strings).

Writing back (same format)
--------------------------
The file is rebuilt node by node with libE57Format (``libe57.ImageFile``), from a copy taken when
it was read: every metadata node of the root and of each scan (guid, names, sensor and
acquisition data, extensions and their namespaces, ``images2D`` with their blobs, grouping
schemes, codecs) with its type and value, and every point field with its prototype (type,
precision, bounds, scale and offset) and its values. Only the moved points change: for each scan,
a moved point is brought back to the scan's own frame (the pose undone) and stored in the field's
type (single or double float, or the scaled integer nearest to it; a value that does not fit is an
:class:`InputError` naming the point); a point whose world position did not change keeps its
stored values exactly. Spherical fields of a moved point are recomputed from its new cartesian
position; normals are rotated back the same way. In a scan with a moved point, the prototype
bounds of the moved fields are widened to hold the new values, and ``cartesianBounds`` (and
``sphericalBounds``) are recomputed, in the scan's own frame as the standard defines them, over
its valid points; every other node is kept as it was. Poses, names and the order of scans are
kept. What is kept is every node and every value, not the file's bytes: libE57Format writes its
own pages, packets and checksums. Not kept: point fields holding strings (pye57's buffers hold
numbers only); a file that has them cannot be written back (:class:`FormatError` naming the
field).

Writing fresh (a conversion)
----------------------------
A geometry with an ``e57/structure`` that fits its points (as many as its scans, ``scan_index``
numbering them in scan order: an E57 file's read through npz) is written as that file: every
node of the structure with its type and value, each scan's points brought back to its frame (the
pose undone) and stored in its fields' types, every other field from the attribute of its name.
A point whose stored values give back its world position exactly is stored as it was read (so
E57 -> npz -> E57 keeps the stored values and the bounds); the others are stored as a same-format
write stores moved points, and their scans' bounds are recomputed. Any other geometry is written as
one scan with the identity pose: ``cartesianX/Y/Z`` in the points' precision (float32 as single,
float64 as double floats), ``nor:normalX/Y/Z`` for normals, and the attributes named like the
standard's point fields (``intensity``, ``colorRed``, ``colorGreen``, ``colorBlue``, ``rowIndex``,
``columnIndex``, ``returnIndex``, ``returnCount``, ``timeStamp``, ``cartesianInvalidState``,
``isIntensityInvalid``, ``isColorInvalid``, ``isTimeStampInvalid``; ``red``, ``green`` and
``blue`` are written as ``colorRed``...) with their types; integers get the bounds of their type,
so that they read back with it. :func:`lost` names the rest: faces, other
attributes (``scan_index`` among them), ``(N, k)`` attributes, bool, float16 and uint64 values.

Streaming
---------
None: pye57 reads scans whole, so :func:`metadeform.io.open` reads an E57 file whole (one chunk).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import struct
import uuid
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError, require
from ._atomic import target_of
from ._format import Format, lost_metadata
from ._geometry import Geometry
from ._store import store

__all__ = ["FORMAT", "describe", "lost", "read", "write", "write_same", "write_fresh"]

_NOR_URI = "http://libe57.org/E57_NOR_surface_normals.txt"
_CART = ("cartesianX", "cartesianY", "cartesianZ")
_SPH = ("sphericalRange", "sphericalAzimuth", "sphericalElevation")
_NRM = ("nor:normalX", "nor:normalY", "nor:normalZ")
_SCAN_INDEX = "scan_index"
#: Records per buffer when reading or writing a compressed vector.
_CHUNK = 1 << 20
#: Per-point fields of the E57 standard a fresh write recognises (and their aliases).
_FIELDS = (
    "intensity",
    "colorRed",
    "colorGreen",
    "colorBlue",
    "rowIndex",
    "columnIndex",
    "returnIndex",
    "returnCount",
    "timeStamp",
    "cartesianInvalidState",
    "isIntensityInvalid",
    "isColorInvalid",
    "isTimeStampInvalid",
)
_ALIASES = {"red": "colorRed", "green": "colorGreen", "blue": "colorBlue"}
_INT_TYPES = tuple(np.dtype(t) for t in ("u1", "i1", "u2", "i2", "u4", "i4"))


def _pye57() -> Any:
    return require("pye57", "metadeform.io.e57", "pip install 'metadeform[scans]'")


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def _target(path: str) -> str:
    """The target of a temporary path from :func:`metadeform.io.atomic_path`, for messages."""
    return target_of(path) or path


def _first_line(exc: BaseException) -> str:
    lines = [s.strip() for s in str(exc).splitlines() if s.strip()]
    return lines[0] if lines else type(exc).__name__


# ----------------------------------------------------------------------------------- node snapshots
#
# A node is copied into plain tuples when the file is read, so that writing it back does not need
# the input file: ("float", value, single, min, max), ("int", value, min, max), ("scaled", raw,
# min, max, scale, offset), ("string", value), ("blob", uint8 array), ("struct", ((name, node),
# ...)), ("vector", allow_hetero, (node, ...)), ("cv", prototype, codecs, {path: values}, count).


@dataclass(frozen=True)
class _Leaf:
    path: str  # path of the field in the prototype ("intensity", "nor:normalX", "a/b")
    kind: str  # "float", "int", "scaled", or the tag of a field buffers cannot hold
    dtype: np.dtype  # values as stored: float32/float64, the integer type, int64 raw for "scaled"
    node: tuple

    @property
    def numeric(self) -> bool:
        return self.kind in ("float", "int", "scaled")

    def values(self, raw: np.ndarray) -> np.ndarray:
        """The field's values (scaled integers: ``raw * scale + offset``)."""
        if self.kind == "scaled":
            return raw * self.node[4] + self.node[5]
        return raw


def _int_dtype(lo: int, hi: int) -> np.dtype:
    for dt in _INT_TYPES:
        info = np.iinfo(dt)
        if info.min <= lo and hi <= info.max:
            return dt
    return np.dtype(np.int64)


def _buffer_dtype(dt: np.dtype) -> np.dtype:
    """The type of a libe57 buffer for values of ``dt`` (its bindings take 8- and 16-bit integers,
    64-bit ones as ``long long``, float and double)."""
    if dt.kind == "f" or dt.itemsize <= 2:
        return dt
    return np.dtype(np.longlong)


def _leaves(proto: tuple, prefix: str = "") -> list:
    out = []
    for name, node in proto[1]:
        path = prefix + name
        tag = node[0]
        if tag == "struct":
            out += _leaves(node, path + "/")
        elif tag == "float":
            out.append(_Leaf(path, "float", np.dtype(np.float32 if node[2] else np.float64), node))
        elif tag == "int":
            out.append(_Leaf(path, "int", _int_dtype(node[2], node[3]), node))
        elif tag == "scaled":
            out.append(_Leaf(path, "scaled", np.dtype(np.int64), node))
        else:
            out.append(_Leaf(path, tag, np.dtype(object), node))
    return out


class _Reader:
    """Snapshots of the nodes of an open E57 file."""

    def __init__(self, pye57: Any, image_file: Any):
        self.lib = pye57.libe57
        self.get_node = pye57.utils.get_node
        self.imf = image_file

    def cast(self, node: Any) -> Any:
        lib = self.lib
        kinds = {
            lib.NodeType.E57_BLOB: lib.BlobNode,
            lib.NodeType.E57_COMPRESSED_VECTOR: lib.CompressedVectorNode,
            lib.NodeType.E57_FLOAT: lib.FloatNode,
            lib.NodeType.E57_INTEGER: lib.IntegerNode,
            lib.NodeType.E57_SCALED_INTEGER: lib.ScaledIntegerNode,
            lib.NodeType.E57_STRING: lib.StringNode,
            lib.NodeType.E57_STRUCTURE: lib.StructureNode,
            lib.NodeType.E57_VECTOR: lib.VectorNode,
        }
        return kinds[node.type()](node)

    def children(self, node: Any) -> list:
        return [self.get_node(node, i) for i in range(node.childCount())]

    def snap(self, node: Any) -> tuple:
        lib = self.lib
        if isinstance(node, lib.FloatNode):
            return ("float", node.value(), node.precision() == lib.E57_SINGLE, node.minimum(), node.maximum())
        if isinstance(node, lib.ScaledIntegerNode):
            return ("scaled", node.rawValue(), node.minimum(), node.maximum(), node.scale(), node.offset())
        if isinstance(node, lib.IntegerNode):
            return ("int", node.value(), node.minimum(), node.maximum())
        if isinstance(node, lib.StringNode):
            return ("string", node.value())
        if isinstance(node, lib.BlobNode):
            buf = np.zeros(node.byteCount(), dtype=np.uint8)
            if len(buf):
                node.read(buf, 0, len(buf))
            return ("blob", buf)
        if isinstance(node, lib.StructureNode):
            return ("struct", tuple((c.elementName(), self.snap(c)) for c in self.children(node)))
        if isinstance(node, lib.VectorNode):
            return ("vector", bool(node.allowHeteroChildren()), tuple(self.snap(c) for c in self.children(node)))
        if isinstance(node, lib.CompressedVectorNode):
            proto = self.snap(self.cast(node.prototype()))
            records = self.records(node, [leaf for leaf in _leaves(proto) if leaf.numeric])
            return ("cv", proto, self.snap(node.codecs()), records, int(node.childCount()))
        raise FormatError(f"unknown E57 node type {type(node).__name__}")  # pragma: no cover

    def records(self, cv: Any, leaves: list) -> dict:
        """Every record of a compressed vector: field path -> values as stored."""
        lib = self.lib
        n = int(cv.childCount())
        out = {leaf.path: np.zeros(n, dtype=leaf.dtype) for leaf in leaves}
        if n == 0 or not leaves:
            return out
        cap = min(n, _CHUNK)
        bufs = {leaf.path: np.zeros(cap, dtype=_buffer_dtype(leaf.dtype)) for leaf in leaves}
        vec = lib.VectorSourceDestBuffer()
        for leaf in leaves:
            vec.append(lib.SourceDestBuffer(self.imf, leaf.path, bufs[leaf.path], cap, True, False))
        reader = cv.reader(vec)
        pos = 0
        try:
            while pos < n:
                k = int(reader.read())
                if k == 0:
                    break
                for path, buf in bufs.items():
                    out[path][pos : pos + k] = buf[:k]
                pos += k
        finally:
            reader.close()
        if pos != n:
            raise FormatError(f"truncated: {cv.pathName()} declares {n} records, {pos} could be read")
        return out


# ------------------------------------------------------------------------------------------ reading


@dataclass
class _Scan:
    index: int
    name: str
    children: tuple  # the scan structure's (name, node) pairs; "points" is a "cv" node
    start: int
    n: int
    posed: bool
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    leaves: dict  # path -> _Leaf of the points' prototype
    coords: str  # "cartesian" or "spherical"
    normals: tuple | None  # paths of the normal fields

    @property
    def points(self) -> tuple:
        return dict(self.children)["points"]

    def local(self, records: dict) -> np.ndarray:
        """(n, 3) float64 positions in the scan's own frame, from its stored values."""
        names = _CART if self.coords == "cartesian" else _SPH
        cols = np.stack([np.asarray(self.leaves[k].values(records[k]), dtype=np.float64) for k in names], axis=1)
        if self.coords == "cartesian":
            return cols
        from pye57.utils import convert_spherical_to_cartesian

        return np.asarray(convert_spherical_to_cartesian(cols), dtype=np.float64).reshape(-1, 3)

    def to_world(self, local: np.ndarray, vectors: bool = False) -> np.ndarray:
        # An identity rotation (or a zero translation) is not applied: NaN coordinates stay in their axis.
        out = local @ self.rotation.T if self.rotates else local
        return out + self.translation if self.shifts and not vectors else out

    def to_local(self, world: np.ndarray, vectors: bool = False) -> np.ndarray:
        out = world - self.translation if self.shifts and not vectors else world
        return out @ self.rotation if self.rotates else out

    @property
    def rotates(self) -> bool:
        return self.posed and not np.array_equal(self.rotation, np.eye(3))

    @property
    def shifts(self) -> bool:
        return self.posed and bool(self.translation.any())


@dataclass
class _E57State:
    extensions: tuple  # (prefix, uri) pairs
    root: tuple  # (name, node) pairs of the root; data3D as ("data3D", allow_hetero)
    scans: list
    world: np.ndarray  # (N, 3) float64 positions as read
    world_normals: np.ndarray | None
    n: int


def _check_file(path: str) -> None:
    """The E57 file header (signature, declared length, page size) and what the XML section
    declares against the file (see :func:`_check_xml`), for a clear message before libE57."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(48)
        if not head.startswith(b"ASTM-E57"[: len(head)]) or len(head) == 0:
            _fail(path, "not an E57 file (no ASTM-E57 signature)")
        if len(head) < 48:
            _fail(path, f"truncated: {size} bytes, shorter than the 48-byte E57 file header")
        declared, xml_at, xml_length, page = struct.unpack_from("<QQQQ", head, 16)
        if declared != size:
            what = "truncated" if declared > size else "wrong length"
            _fail(path, f"{what}: the E57 header declares {declared} bytes, the file has {size}")
        if page != _PAGE:
            _fail(path, f"corrupt E57 header: page size {page}, the standard's is {_PAGE}")
        if _logical_position(xml_at) + xml_length > _logical_position(size):
            _fail(path, f"corrupt E57 header: its XML section ({xml_length} bytes at byte {xml_at}) ends past the file")
        _check_xml(path, _Pages(f, size), xml_at, xml_length)


# --------------------------------------------------------------------------- the XML against the file
#
# E57 files are pages of 1024 bytes, 1020 of data and a CRC-32C (ASTM E2807 section 7): the
# "logical" byte stream is the pages' data, one after the other; the header's offsets are physical.
# libE57 parses the XML section and trusts it: a recordCount that is not a number reads as 0
# records, one smaller than what the binary section holds reads fewer, a pose of "nan" reads as 0.
# The XML is read here (the standard's element types and attributes) and checked: every
# compressed vector's recordCount and fileOffset, each against the bytes its binary section holds
# per field (its data packets' bytestream lengths: a field of b bits per record, bit-packed,
# takes n * b / 8 bytes, plus at most a register's padding per packet), every ScaledInteger's
# scale (finite, non-zero) and offset (finite), and every scan's pose (finite numbers, a unit
# quaternion: see _QUATERNION_TOLERANCE).

_PAGE = 1024
_PAGE_DATA = 1020
_E57_NS = "{http://www.astm.org/COMMIT/E57/2010-e57-v1.0}"
#: How far from 1 a pose's quaternion norm may be (ASTM E2807 8.4.23: a unit quaternion): 1e-6
#: admits quaternions written with 7 significant digits (the rotation is that of the normalized
#: quaternion, as pye57 applies it); anything farther (a zero quaternion, a component lost) is
#: refused.
_QUATERNION_TOLERANCE = 1e-6
#: Bytes a bit-packed field may take past n * b / 8 per data packet (its last register's padding).
_PACKET_SLACK = 8


def _logical_position(physical: int) -> int:
    page, within = divmod(physical, _PAGE)
    return page * _PAGE_DATA + min(within, _PAGE_DATA)


class _Pages:
    """The logical bytes of an E57 file (the pages' data without their checksums)."""

    def __init__(self, f: Any, size: int):
        self.f, self.size = f, size
        self.end = _logical_position(size)

    def read(self, logical: int, n: int) -> bytes:
        """``n`` logical bytes from logical position ``logical`` (fewer at the end of the file)."""
        out = []
        while n > 0 and logical < self.end:
            page, within = divmod(logical, _PAGE_DATA)
            take = min(n, _PAGE_DATA - within)
            self.f.seek(page * _PAGE + within)
            block = self.f.read(take)
            if not block:
                break
            out.append(block)
            n -= len(block)
            logical += len(block)
        return b"".join(out)


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1] if tag.startswith("{") else tag


def _check_xml(path: str, pages: _Pages, at: int, length: int) -> None:
    """Check what the XML section declares against the file (see the comment above); an XML that
    does not parse is left to libE57's message."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(pages.read(_logical_position(at), length))
    except (ET.ParseError, ValueError):
        return

    def walk(node: Any, where: str, scan: str | None) -> None:
        kind = node.get("type")
        if kind == "CompressedVector":
            _check_records(path, pages, node, where)
        elif kind == "ScaledInteger":
            for attr, default in (("scale", "1"), ("offset", "0")):
                value = _number(path, f"{where}: ScaledInteger {attr}", node.get(attr, default))
                if attr == "scale" and value == 0:
                    _fail(path, f"{where}: ScaledInteger scale is 0 (a scale must be finite and non-zero)")
        if scan is not None and _local(node.tag) == "pose" and kind == "Structure":
            _check_pose(path, node, where, scan)
        vector = kind == "Vector"
        for i, child in enumerate(node):
            name = str(i) if vector else _local(child.tag)
            inner = scan
            if vector and where == "/data3D":
                label = child.find(_E57_NS + "name")
                inner = f"scan {i}" + (f" ({label.text!r})" if label is not None and label.text else "")
            walk(child, f"{where}/{name}" if where != "/" else f"/{name}", inner)

    if root.find(_E57_NS + "data3D") is None:
        _fail(path, "corrupt E57 XML: the root has no data3D (ASTM E2807 8.4.1: every E57 file has one, empty or not)")
    walk(root, "/", None)


def _number(path: str, label: str, text: str | None) -> float:
    """A finite float from an XML text or attribute (empty: 0, the standard's default); ``label``
    names it in the message."""
    text = (text or "").strip() or "0"
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not np.isfinite(value):
        _fail(path, f"{label} is {text!r}, not a finite number")
    return value


def _integer(path: str, where: str, what: str, text: str | None, default: int | None = None) -> int:
    if text is None and default is not None:
        return default
    text = (text or "").strip()
    if not (text.lstrip("+-").isdigit() and text.isascii()):
        _fail(path, f"{where}: {what} {text!r} is not an integer")
    return int(text)


def _check_pose(path: str, node: Any, where: str, scan: str) -> None:
    """A scan's pose: finite numbers, a unit quaternion (within _QUATERNION_TOLERANCE)."""
    for part, names in (("rotation", "wxyz"), ("translation", "xyz")):
        el = node.find(_E57_NS + part)
        if el is None:
            continue  # no rotation: the identity; no translation: none (as pye57 reads them)
        values = []
        for k in names:
            c = el.find(_E57_NS + k)
            if c is None:
                _fail(path, f"{scan}: pose {part} has no {k} ({where}/{part})")
            values.append(_number(path, f"{scan}: pose {part} {k} ({where}/{part}/{k})", c.text))
        if part == "rotation":
            norm = float(np.sqrt(sum(v * v for v in values)))
            if abs(norm - 1) > _QUATERNION_TOLERANCE:
                _fail(
                    path,
                    f"{scan}: pose rotation (w, x, y, z) = ({', '.join(f'{v:g}' for v in values)}) is not a unit "
                    f"quaternion (norm {norm:.9g}; {where}/rotation)",
                )


def _leaf_bits(path: str, node: Any, where: str) -> list:
    """Bits per record of each terminal field of a prototype, depth first (None: strings)."""
    out: list = []
    for child in node:
        kind = child.get("type")
        here = f"{where}/{_local(child.tag)}"
        if kind in ("Structure", "Vector"):
            out += _leaf_bits(path, child, here)
        elif kind == "Float":
            out.append((here, 32 if child.get("precision") == "single" else 64))
        elif kind in ("Integer", "ScaledInteger"):
            lo = _integer(path, here, "minimum", child.get("minimum"), -(2**63))
            hi = _integer(path, here, "maximum", child.get("maximum"), 2**63 - 1)
            if hi < lo:
                _fail(path, f"{here}: maximum {hi} is below minimum {lo}")
            out.append((here, (hi - lo).bit_length()))
        else:
            out.append((here, None))
    return out


def _check_records(path: str, pages: _Pages, node: Any, where: str) -> None:
    """A compressed vector's recordCount and fileOffset against its binary section."""
    n = _integer(path, where, "recordCount", node.get("recordCount", ""))
    if n < 0:
        _fail(path, f"{where}: recordCount {n} is negative")
    at = _integer(path, where, "fileOffset", node.get("fileOffset", ""))
    proto = node.find(_E57_NS + "prototype")
    if proto is None:
        return  # libE57 says what is missing
    fields = _leaf_bits(path, proto, f"{where}/prototype")
    if not 0 < at < pages.size:
        _fail(path, f"{where}: fileOffset {at} is outside the file ({pages.size} bytes)")
    start = _logical_position(at)
    head = pages.read(start, 32)
    if len(head) < 32 or head[0] != 1:
        _fail(path, f"{where}: no compressed vector section at byte {at}")
    length, data_at, _ = struct.unpack_from("<QQQ", head, 8)
    end = start + length
    if end > pages.end:
        _fail(path, f"truncated: {where}: its binary section ({length} bytes at byte {at}) ends past the file")
    if n == 0 and data_at == 0:
        return
    pos = _logical_position(data_at)
    if not start + 32 <= pos <= end:
        _fail(path, f"{where}: its data packets (at byte {data_at}) are outside its binary section")
    totals = [0] * len(fields)
    packets = 0
    while pos < end:
        h = pages.read(pos, 6)
        if len(h) < 4:
            _fail(path, f"truncated: {where}: the file ends inside its binary section")
        kind, _, size = struct.unpack_from("<BBH", h)
        if kind == 1:
            (streams,) = struct.unpack_from("<H", h, 4)
            if streams != len(fields):
                _fail(
                    path,
                    f"{where}: a data packet at logical byte {pos} has {streams} bytestreams, the prototype "
                    f"{len(fields)} fields",
                )
            lengths = struct.unpack(f"<{streams}H", pages.read(pos + 6, 2 * streams))
            totals = [a + b for a, b in zip(totals, lengths)]
            packets += 1
        elif kind not in (0, 2):  # index and empty packets
            _fail(path, f"{where}: unknown packet type {kind} at logical byte {pos} of its binary section")
        pos += size + 1
    for (field, bits), have in zip(fields, totals):
        if not bits:
            continue
        need = -(-n * bits // 8)
        if need <= have <= need + _PACKET_SLACK * packets:
            continue
        holds = have * 8 // bits
        what = "truncated" if have < need else "wrong record count"
        _fail(
            path,
            f"{what}: {where} declares {n} records (recordCount), its binary section holds {holds} of "
            f"{field.rsplit('/', 1)[-1]} ({have} bytes of {bits}-bit values)",
        )


def _pose(header: Any) -> tuple:
    """(rotation matrix, translation) of a scan's pose, its quaternion taken by the names of its
    components (``w x y z``; pye57 takes them in the order stored) and normalized (ASTM E2807
    8.4.23: the rotation of a unit quaternion)."""
    try:
        pose = header.node["pose"]
    except Exception:  # no pose: the identity
        return np.eye(3), np.zeros(3)

    def values(part: str, names: str, default: list) -> list:
        try:
            node = pose[part]
        except Exception:
            return default
        return [float(node[k].value()) for k in names]

    q = values("rotation", "wxyz", [1.0, 0.0, 0.0, 0.0])
    t = values("translation", "xyz", [0.0, 0.0, 0.0])
    return _rotation(q), np.asarray(t, dtype=np.float64)


def _rotation(q: Any) -> np.ndarray:
    """The (3, 3) rotation matrix of a quaternion ``(w, x, y, z)``, normalized first (ASTM E2807
    8.4.23); the one the reader applies and the writers undo."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _read_scan(rd: _Reader, pye57: Any, node: Any, index: int, start: int) -> tuple:
    """(_Scan, local positions, local normals or None, {attribute: values}, extras)."""
    header = pye57.ScanHeader(node)
    children = []
    for child in rd.children(node):
        children.append((child.elementName(), rd.snap(child)))
    kids = dict(children)
    if "points" not in kids or kids["points"][0] != "cv":
        raise FormatError(f"scan {index} has no 'points' compressed vector")
    _, proto, _, records, n = kids["points"]
    leaves = {leaf.path: leaf for leaf in _leaves(proto)}
    name = kids["name"][1] if kids.get("name", ("",))[0] == "string" else f"scan {index}"
    if all(k in leaves and leaves[k].numeric for k in _CART):
        coords = "cartesian"
    elif all(k in leaves and leaves[k].numeric for k in _SPH):
        coords = "spherical"
    else:
        raise FormatError(
            f"scan {index} ({name!r}) has neither cartesianX/Y/Z nor spherical coordinates "
            f"(fields: {', '.join(leaves)})"
        )
    normals = _NRM if all(k in leaves and leaves[k].kind == "float" for k in _NRM) else None
    posed = bool(header.has_pose())
    rotation, translation = _pose(header)
    scan = _Scan(
        index,
        name,
        tuple(children),
        start,
        n,
        posed,
        rotation,
        translation,
        leaves,
        coords,
        normals,
    )
    local = scan.local(records)
    nrm = np.stack([records[k] for k in normals], axis=1).astype(np.float64) if normals else None
    skip = set(_CART) | set(_SPH) | set(normals or ())
    attrs = {p: leaf.values(records[p]) for p, leaf in leaves.items() if leaf.numeric and p not in skip}
    extras = [f"scan {index} field {p!r} ({leaf.kind})" for p, leaf in leaves.items() if not leaf.numeric]
    return scan, local, nrm, attrs, extras


def _read(path: str, pye57: Any, imf: Any) -> Geometry:
    rd = _Reader(pye57, imf)
    extensions = tuple((imf.extensionsPrefix(i), imf.extensionsUri(i)) for i in range(imf.extensionsCount()))
    root = []
    scans, locals_, normals, attrs, extras = [], [], [], [], []
    start = 0
    for child in rd.children(imf.root()):
        name = child.elementName()
        if name == "data3D" and isinstance(child, rd.lib.VectorNode):
            root.append((name, ("data3D", bool(child.allowHeteroChildren()))))
            for k, node in enumerate(rd.children(child)):
                scan, local, nrm, a, x = _read_scan(rd, pye57, node, k, start)
                scans.append(scan)
                locals_.append(scan.to_world(local))
                normals.append(None if nrm is None else scan.to_world(nrm, vectors=True))
                attrs.append(a)
                extras += x
                start += scan.n
        else:
            root.append((name, rd.snap(child)))
    n = start
    world = np.concatenate(locals_) if locals_ else np.zeros((0, 3))
    world_normals: np.ndarray | None = None
    if normals and all(v is not None for v in normals):
        world_normals = np.concatenate([v for v in normals if v is not None])
    if world_normals is None:  # not every scan has normals: their fields are attributes
        for scan, a in zip(scans, attrs):
            if scan.normals:
                recs = scan.points[3]
                for p in scan.normals:
                    a[p] = recs[p]
                scan.normals = None
    attributes = {}
    names = list(dict.fromkeys(k for a in attrs for k in a))
    for name in names:
        dt = np.result_type(*[a[name].dtype for a in attrs if name in a])
        col = np.zeros(n, dtype=dt)
        for scan, a in zip(scans, attrs):
            if name in a:
                col[scan.start : scan.start + scan.n] = a[name]
        attributes[name] = col
    index_name = _SCAN_INDEX if _SCAN_INDEX not in attributes else "e57:" + _SCAN_INDEX
    attributes[index_name] = np.repeat(np.arange(len(scans), dtype=np.uint32), [s.n for s in scans])
    state = _E57State(extensions, tuple(root), scans, world, world_normals, n)
    return Geometry(
        world.copy(),
        None if world_normals is None else world_normals.copy(),
        attributes=attributes,
        extras=extras,
        metadata=_metadata(state),
        format="e57",
        source=path,
        _state=state,
    )


def read(path: str) -> Geometry:
    """Read every scan of an E57 file, in world coordinates (see the module docstring)."""
    return _with_image(path, _read)


def _with_image(path: str, fn: Any) -> Any:
    """``fn(path, pye57, imf)`` on the file checked (:func:`_check_file`) and opened by libE57,
    closed after; libE57's errors (a bad checksum, a short page, a bad packet) and messages that
    do not name the file become one line naming it."""
    pye57 = _pye57()
    _check_file(path)
    try:
        imf = pye57.libe57.ImageFile(path, "r")
    except Exception as exc:  # libe57.E57Exception
        _fail(path, f"corrupt or truncated E57 file ({_first_line(exc)})")
    try:
        return fn(path, pye57, imf)
    except FormatError as exc:
        if str(exc).startswith(path):
            raise
        _fail(path, str(exc))
    except Exception as exc:  # libe57.E57Exception
        _fail(path, f"corrupt or truncated E57 file ({_first_line(exc)})")
    finally:
        with contextlib.suppress(Exception):
            imf.close()


# ----------------------------------------------------------------------------------------- summary


def _plain(rd: _Reader, node: Any, depth: int = 0) -> Any:
    """A node as JSON values, without reading blobs or records: strings, numbers (scaled integers
    as their scaled value), structures as dicts, vectors as lists, a blob as ``{"blob": bytes}``,
    a compressed vector as ``{"records": n}``."""
    lib = rd.lib
    if isinstance(node, lib.FloatNode | lib.IntegerNode | lib.StringNode):
        return node.value()
    if isinstance(node, lib.ScaledIntegerNode):
        return node.scaledValue()
    if isinstance(node, lib.BlobNode):
        return {"blob": int(node.byteCount())}
    if isinstance(node, lib.CompressedVectorNode):
        return {"records": int(node.childCount())}
    if depth > 16:  # pragma: no cover - a metadata tree this deep is not summarised
        return "..."
    if isinstance(node, lib.StructureNode):
        return {c.elementName(): _plain(rd, c, depth + 1) for c in rd.children(node)}
    if isinstance(node, lib.VectorNode):
        return [_plain(rd, c, depth + 1) for c in rd.children(node)]
    return None  # pragma: no cover


_IMAGE_KINDS = ("pinholeRepresentation", "sphericalRepresentation", "cylindricalRepresentation")


def _image_summary(index: int, image: Any) -> dict[str, Any]:
    image = image if isinstance(image, dict) else {}
    out: dict[str, Any] = {"name": image.get("name", f"image {index}"), "guid": image.get("guid")}
    out["scan_guid"] = image.get("associatedData3DGuid")
    for kind in (*_IMAGE_KINDS, "visualReferenceRepresentation"):
        rep = image.get(kind)
        if isinstance(rep, dict):
            out["representation"] = kind.removesuffix("Representation")
            blobs = {k: v["blob"] for k, v in rep.items() if isinstance(v, dict) and "blob" in v}
            out["image"] = next((k.removesuffix("Image") for k in blobs if k != "imageMask"), None)
            out["bytes"] = sum(blobs.values())
            out["width"], out["height"] = rep.get("imageWidth"), rep.get("imageHeight")
            break
    return out


def describe(path: str) -> dict[str, Any]:
    """What ``metadeform info`` says of an E57 file, read from its nodes without reading its points
    but their coordinates (for the world bounds).

    Returns
    -------
    dict
        ``version`` (``"1.0"``), ``points``, ``bounds`` (``[[x, y, z] min, [x, y, z] max]`` of the
        finite points in world coordinates, None when there are none), ``normals``, ``attributes``
        (name -> numpy type name, as :func:`read` gives them), ``coordinates`` (the type of the
        stored coordinates), and ``e57``: ``guid``, ``coordinate_metadata``, ``scans`` (per scan:
        name, guid, points, pose, coordinates, fields with their E57 types) and ``images``.

    Raises
    ------
    FormatError
        Not an E57 file, or a corrupt one (one line naming the file).
    """
    return _with_image(path, _describe)


def _field_type(leaf: _Leaf) -> str:
    node = leaf.node
    if leaf.kind == "float":
        return "single float" if node[2] else "double float"
    if leaf.kind == "int":
        return f"integer [{node[2]}, {node[3]}]"
    if leaf.kind == "scaled":
        return f"scaled integer [{node[2]}, {node[3]}] x {node[4]!r} + {node[5]!r}"
    return leaf.kind


def _describe(path: str, pye57: Any, imf: Any) -> dict[str, Any]:
    rd = _Reader(pye57, imf)
    lib = rd.lib
    root = imf.root()
    top = {c.elementName(): c for c in rd.children(root)}
    meta = {k: _plain(rd, v) for k, v in top.items() if k not in ("data3D", "images2D")}
    scans: list[dict[str, Any]] = []
    attrs: list[dict[str, np.dtype]] = []
    with_normals: list[bool] = []
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    total = 0
    coord_types: set[str] = set()
    data3d = top.get("data3D")
    for k, node in enumerate(rd.children(data3d) if isinstance(data3d, lib.VectorNode) else []):
        header = pye57.ScanHeader(node)
        kids = {c.elementName(): c for c in rd.children(node)}
        cv = kids.get("points")
        if not isinstance(cv, lib.CompressedVectorNode):
            raise FormatError(f"scan {k} has no 'points' compressed vector")
        proto = rd.snap(rd.cast(cv.prototype()))  # a prototype holds no blobs or records
        leaves = {leaf.path: leaf for leaf in _leaves(proto)}
        name = kids["name"].value() if isinstance(kids.get("name"), lib.StringNode) else f"scan {k}"
        if all(c in leaves and leaves[c].numeric for c in _CART):
            coords = "cartesian"
        elif all(c in leaves and leaves[c].numeric for c in _SPH):
            coords = "spherical"
        else:
            raise FormatError(
                f"scan {k} ({name!r}) has neither cartesianX/Y/Z nor spherical coordinates "
                f"(fields: {', '.join(leaves)})"
            )
        n = int(cv.childCount())
        names = _CART if coords == "cartesian" else _SPH
        coord_types.add(", ".join(sorted({_field_type(leaves[c]) for c in names})))
        posed = bool(header.has_pose())
        rotation, translation = _pose(header)
        scan = _Scan(
            k,
            name,
            (),
            total,
            n,
            posed,
            rotation,
            translation,
            leaves,
            coords,
            None,
        )
        world = scan.to_world(scan.local(rd.records(cv, [leaves[c] for c in names])))
        world = world[np.isfinite(world).all(axis=1)]
        if len(world):
            lo, hi = np.minimum(lo, world.min(axis=0)), np.maximum(hi, world.max(axis=0))
        total += n
        has_nrm = all(c in leaves and leaves[c].kind == "float" for c in _NRM)
        with_normals.append(has_nrm)
        skip = set(_CART) | set(_SPH)
        attrs.append(
            {
                p: np.dtype(np.float64) if leaf.kind == "scaled" else leaf.dtype
                for p, leaf in leaves.items()
                if leaf.numeric and p not in skip
            }
        )
        pose = _plain(rd, kids["pose"]) if posed else None  # as stored: rotation w x y z, translation x y z
        info = {k2: _plain(rd, v) for k2, v in kids.items() if k2 not in ("points", "pose", "name", "guid")}
        scans.append(
            {
                "name": name,
                "guid": kids["guid"].value() if isinstance(kids.get("guid"), lib.StringNode) else None,
                "points": n,
                "pose": pose,
                "coordinates": coords,
                "fields": {p: _field_type(leaf) for p, leaf in leaves.items()},
                "metadata": info,
            }
        )
    normals = bool(with_normals) and all(with_normals)
    attributes: dict[str, np.dtype] = {}
    for a in attrs:
        for p, dt in a.items():
            if normals and p in _NRM:
                continue
            attributes[p] = np.result_type(attributes[p], dt) if p in attributes else dt
    attributes[_SCAN_INDEX if _SCAN_INDEX not in attributes else "e57:" + _SCAN_INDEX] = np.dtype(np.uint32)
    images = top.get("images2D")
    image_list = _plain(rd, images) if isinstance(images, lib.VectorNode) else []
    major, minor = meta.pop("versionMajor", None), meta.pop("versionMinor", None)
    return {
        "version": f"{major}.{minor}" if major is not None else None,
        "points": total,
        "bounds": [lo.tolist(), hi.tolist()] if total and np.isfinite(lo).all() else None,
        "normals": normals,
        "coordinates": "; ".join(sorted(coord_types)) or None,
        "attributes": attributes,
        "e57": {
            "guid": meta.pop("guid", None),
            "coordinate_metadata": meta.pop("coordinateMetadata", None) or None,
            "extensions": {imf.extensionsPrefix(i): imf.extensionsUri(i) for i in range(imf.extensionsCount())},
            "scans": scans,
            "images": [_image_summary(i, im) for i, im in enumerate(image_list)],
            "metadata": meta,
        },
    }


# ------------------------------------------------------------- metadata (E57 -> npz -> E57 keeps it)
#
# Geometry.metadata["e57/structure"] is the file's node tree as JSON: the extensions, the root's
# nodes (images2D among them) and each scan's (name, guid, pose, bounds, sensor data, grouping
# schemes, the points' prototype and codecs), every node with its type, value and bounds, in order;
# what a scan's points hold per point is in the geometry (points, normals, attributes,
# scan_index). Each blob's bytes (an image's JPEG or PNG) are the item "e57/blob<node path>"
# ("e57/blob/images2D/0/pinholeRepresentation/jpegImage"). A fresh E57 write of a geometry with
# them rebuilds the same scans (see _write_structured).

_STRUCTURE = "e57/structure"
_BLOB = "e57/blob"


def _to_json(snap: tuple, path: str, blobs: dict[str, bytes], points: bool = False) -> list:
    """A node snapshot as JSON values (blob bytes into ``blobs`` by key; a scan's ``points``
    compressed vector without its records, which the geometry holds)."""
    tag = snap[0]
    if tag == "blob":
        key = _BLOB + path
        blobs[key] = snap[1].tobytes()
        return ["blob", key, len(snap[1])]
    if tag == "struct":
        return [
            "struct",
            [
                [name, _to_json(c, f"{path}/{name}", blobs, path.count("/") == 2 and name == "points")]
                for name, c in snap[1]
            ],
        ]
    if tag == "vector":
        return ["vector", snap[1], [_to_json(c, f"{path}/{i}", blobs) for i, c in enumerate(snap[2])]]
    if tag == "cv":
        _, proto, codecs, records, n = snap
        recs = None if points else {k: v.tolist() for k, v in records.items()}
        return ["cv", _to_json(proto, path + "/prototype", blobs), _to_json(codecs, path + "/codecs", blobs), recs, n]
    return [tag, *snap[1:]]


def _from_json(j: list, metadata: dict[str, bytes]) -> tuple:
    """The node snapshot of :func:`_to_json`'s JSON (a ``points`` vector's records: None)."""
    tag = j[0]
    if tag == "float":
        return ("float", float(j[1]), bool(j[2]), float(j[3]), float(j[4]))
    if tag == "int":
        return ("int", int(j[1]), int(j[2]), int(j[3]))
    if tag == "scaled":
        return ("scaled", int(j[1]), int(j[2]), int(j[3]), float(j[4]), float(j[5]))
    if tag == "string":
        return ("string", str(j[1]))
    if tag == "blob":
        if j[1] not in metadata:
            raise FormatError(f"metadata {j[1]!r}: missing (the bytes of a blob {_STRUCTURE} names)")
        data = np.frombuffer(metadata[j[1]], dtype=np.uint8).copy()
        if len(data) != int(j[2]):
            raise FormatError(f"metadata {j[1]!r}: {len(data)} bytes, {_STRUCTURE} says {j[2]}")
        return ("blob", data)
    if tag == "struct":
        return ("struct", tuple((str(name), _from_json(c, metadata)) for name, c in j[1]))
    if tag == "vector":
        return ("vector", bool(j[1]), tuple(_from_json(c, metadata) for c in j[2]))
    if tag == "cv":
        proto, codecs = _from_json(j[1], metadata), _from_json(j[2], metadata)
        records = None
        if j[3] is not None:
            dtypes = {leaf.path: leaf.dtype for leaf in _leaves(proto) if leaf.numeric}
            records = {k: np.asarray(v, dtype=dtypes[k]) for k, v in j[3].items() if k in dtypes}
        return ("cv", proto, codecs, records, int(j[4]))
    raise FormatError(f"metadata {_STRUCTURE!r}: unknown node {tag!r}")


def _metadata(state: _E57State) -> dict[str, bytes]:
    """Geometry.metadata of a file read: its structure and its blobs."""
    blobs: dict[str, bytes] = {}
    root = []
    for name, node in state.root:
        root.append([name, ["data3D", node[1]] if node[0] == "data3D" else _to_json(node, f"/{name}", blobs)])
    scans = [_to_json(("struct", scan.children), f"/data3D/{scan.index}", blobs)[1] for scan in state.scans]
    doc = {"extensions": [list(e) for e in state.extensions], "root": root, "scans": scans}
    return {_STRUCTURE: json.dumps(doc, separators=(",", ":")).encode("utf-8"), **blobs}


# ---------------------------------------------------------------------------------- writing nodes


class _Builder:
    """libe57 nodes from snapshots; blobs and compressed vectors are written once attached."""

    def __init__(self, lib: Any, imf: Any):
        self.lib, self.imf = lib, imf
        self.deferred: list = []

    def build(self, snap: tuple) -> Any:
        lib, imf, tag = self.lib, self.imf, snap[0]
        if tag == "float":
            return lib.FloatNode(imf, snap[1], lib.E57_SINGLE if snap[2] else lib.E57_DOUBLE, snap[3], snap[4])
        if tag == "int":
            return lib.IntegerNode(imf, snap[1], snap[2], snap[3])
        if tag == "scaled":
            return lib.ScaledIntegerNode(imf, int(snap[1]), int(snap[2]), int(snap[3]), snap[4], snap[5])
        if tag == "string":
            return lib.StringNode(imf, snap[1])
        if tag == "blob":
            blob = lib.BlobNode(imf, len(snap[1]))
            if len(snap[1]):
                self.deferred.append(functools.partial(blob.write, snap[1], 0, len(snap[1])))
            return blob
        if tag == "struct":
            node = lib.StructureNode(imf)
            for name, child in snap[1]:
                node.set(name, self.build(child))
            return node
        if tag == "vector":
            node = lib.VectorNode(imf, snap[1])
            for child in snap[2]:
                node.append(self.build(child))
            return node
        if tag == "cv":
            _, proto, codecs, records, n = snap
            node = lib.CompressedVectorNode(imf, self.build(proto), self.build(codecs))
            self.deferred.append(functools.partial(self.write_records, node, _leaves(proto), records, n))
            return node
        raise FormatError(f"unknown E57 node {tag!r}")  # pragma: no cover

    def write_records(self, cv: Any, leaves: list, records: dict, n: int) -> None:
        lib = self.lib
        cap = max(1, min(n, _CHUNK))
        bufs = {leaf.path: np.zeros(cap, dtype=_buffer_dtype(leaf.dtype)) for leaf in leaves}
        vec = lib.VectorSourceDestBuffer()
        for leaf in leaves:
            vec.append(lib.SourceDestBuffer(self.imf, leaf.path, bufs[leaf.path], cap, True, False))
        writer = cv.writer(vec)
        try:
            for start in range(0, n, cap):
                k = min(cap, n - start)
                for path, buf in bufs.items():
                    buf[:k] = records[path][start : start + k]
                writer.write(k)
        except BaseException:
            with contextlib.suppress(Exception):
                writer.close()
            raise
        writer.close()

    def finish(self) -> None:
        for job in self.deferred:
            job()
        self.deferred = []


def _replace(snap: tuple, path: list, fn: Any) -> tuple:
    """``snap`` (a struct) with the node at ``path`` replaced by ``fn(node)``."""
    head, rest = path[0], path[1:]
    kids = tuple(
        (name, (fn(node) if not rest else _replace(node, rest, fn)) if name == head else node) for name, node in snap[1]
    )
    return ("struct", kids)


def _widen(node: tuple, raw: np.ndarray) -> tuple:
    """A prototype field with bounds that hold ``raw`` (its stored values)."""
    finite = raw[np.isfinite(raw)] if raw.dtype.kind == "f" else raw
    if finite.size == 0:
        return node
    lo, hi = finite.min(), finite.max()
    if node[0] == "float":
        lo_, hi_ = min(node[3], float(lo)), max(node[4], float(hi))
        return ("float", min(max(node[1], lo_), hi_), node[2], lo_, hi_)
    lo_, hi_ = min(node[2], int(lo)), max(node[3], int(hi))
    return (node[0], min(max(node[1], lo_), hi_), lo_, hi_, *node[4:])


def _encode(leaf: _Leaf, values: np.ndarray, mask: np.ndarray, old: np.ndarray, start: int, name: str) -> np.ndarray:
    """New stored values of a field: ``values`` where ``mask``, checked to fit; ``old`` elsewhere."""
    if leaf.kind == "scaled":
        scale, offset = leaf.node[4], leaf.node[5]
        with np.errstate(invalid="ignore", over="ignore"):
            cand = np.where(mask, (values - offset) / scale, old.astype(np.float64))
        new = store(cand, np.int64, start, name, column=leaf.path)
    else:
        new = store(np.where(mask, values, old), leaf.dtype, start, name, column=leaf.path)
    return np.where(mask, new, old)


def _bounds(children: tuple, name: str, values: dict) -> tuple:
    """``children`` with the float values of the struct ``name`` set from ``values``."""
    out = []
    for key, node in children:
        if key == name and node[0] == "struct":
            kids = []
            for k, v in node[1]:
                if k in values and v[0] == "float" and np.isfinite(values[k]):
                    x = float(values[k])
                    v = ("float", x, v[2], min(v[3], x), max(v[4], x))
                kids.append((k, v))
            node = ("struct", tuple(kids))
        out.append((key, node))
    return tuple(out)


def _rewrite_scan(
    scan: _Scan, points: np.ndarray, moved: np.ndarray, normals: np.ndarray | None, nmoved: np.ndarray | None
) -> tuple:
    """The scan's children with its points (and bounds) updated for the moved rows."""
    _, proto, codecs, records, n = scan.points
    if not moved.any() and (nmoved is None or not nmoved.any()):
        return scan.children
    records = dict(records)
    local = scan.to_local(points)
    updates: list = []  # (path, new values in the field's units, mask, label)
    if all(k in scan.leaves for k in _CART):
        updates += [(k, local[:, j], moved, "points") for j, k in enumerate(_CART)]
    if all(k in scan.leaves and scan.leaves[k].numeric for k in _SPH):
        r = np.sqrt((local**2).sum(axis=1))
        sph = (r, np.arctan2(local[:, 1], local[:, 0]), np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1])))
        updates += [(k, v, moved, "points") for k, v in zip(_SPH, sph)]
    if scan.normals and normals is not None and nmoved is not None:
        nl = scan.to_local(normals, vectors=True)
        updates += [(k, nl[:, j], nmoved, "normals") for j, k in enumerate(scan.normals)]
    for path, values, mask, label in updates:
        leaf = scan.leaves[path]
        try:
            records[path] = _encode(leaf, values, mask, records[path], scan.start, label)
        except InputError as exc:
            raise InputError(f"{exc} (scan {scan.index} {scan.name!r} stores {path} in its own frame)") from None
        proto = _replace(proto, path.split("/"), functools.partial(_widen, raw=records[path]))
    children = tuple((k, ("cv", proto, codecs, records, n) if k == "points" else v) for k, v in scan.children)
    # Bounds in the scan's own frame, over its valid points.
    valid = np.ones(n, dtype=bool)
    if "cartesianInvalidState" in records:
        valid &= records["cartesianInvalidState"] == 0
    xyz = scan.local(records)[valid]
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz):
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        children = _bounds(
            children,
            "cartesianBounds",
            {f"{a}Minimum": lo[j] for j, a in enumerate("xyz")} | {f"{a}Maximum": hi[j] for j, a in enumerate("xyz")},
        )
    if all(k in scan.leaves and scan.leaves[k].numeric for k in _SPH):
        rae = np.stack([scan.leaves[k].values(records[k]) for k in _SPH], axis=1)[valid]
        rae = rae[np.isfinite(rae).all(axis=1)]
        if len(rae):
            children = _bounds(
                children,
                "sphericalBounds",
                {
                    "rangeMinimum": rae[:, 0].min(),
                    "rangeMaximum": rae[:, 0].max(),
                    "azimuthStart": rae[:, 1].min(),
                    "azimuthEnd": rae[:, 1].max(),
                    "elevationMinimum": rae[:, 2].min(),
                    "elevationMaximum": rae[:, 2].max(),
                },
            )
    return children


def _moved_rows(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    new = np.ascontiguousarray(new, dtype=np.float64)
    return (new.view(np.uint64) != np.ascontiguousarray(old).view(np.uint64)).any(axis=1)


def _unwritable(state: _E57State) -> list:
    out: list[str] = []

    def walk(snap: tuple, where: str) -> None:
        if snap[0] == "cv":
            out.extend(f"{where} field {leaf.path!r} ({leaf.kind})" for leaf in _leaves(snap[1]) if not leaf.numeric)
        elif snap[0] == "struct":
            for name, child in snap[1]:
                walk(child, f"{where}/{name}")
        elif snap[0] == "vector":
            for i, child in enumerate(snap[2]):
                walk(child, f"{where}/{i}")

    for name, node in state.root:
        if node[0] != "data3D":
            walk(node, name)
    for scan in state.scans:
        walk(("struct", scan.children), f"scan {scan.index}")
    return out


def _write_same(geometry: Geometry, state: _E57State, path: str) -> None:
    n = state.n
    if geometry.points.shape[0] != n:
        raise InputError(f"geometry.points: expected {n} rows (the file's points), got {geometry.points.shape[0]}")
    bad = _unwritable(state)
    if bad:
        raise FormatError(
            f"{_target(path)}: cannot write back {', '.join(bad)} of {geometry.source}: pye57's "
            f"buffers hold numbers only"
        )
    points = np.asarray(geometry.points, dtype=np.float64)
    moved = _moved_rows(points, state.world)
    normals = nmoved = None
    if state.world_normals is not None and geometry.normals is not None:
        if geometry.normals.shape[0] != n:
            raise InputError(f"geometry.normals: expected {n} rows, got {geometry.normals.shape[0]}")
        normals = np.asarray(geometry.normals, dtype=np.float64)
        nmoved = _moved_rows(normals, state.world_normals)
    scans = []
    for scan in state.scans:
        rows = slice(scan.start, scan.start + scan.n)
        scans.append(
            _rewrite_scan(
                scan,
                points[rows],
                moved[rows],
                None if normals is None else normals[rows],
                None if nmoved is None else nmoved[rows],
            )
        )
    _write_nodes(path, state.extensions, state.root, scans)


def _write_nodes(path: str, extensions: Any, root_nodes: Any, scans: list) -> None:
    """Write an E57 file of these extensions, root nodes (``("data3D", allow_hetero)`` for the
    scans' vector) and scans (each its children, snapshots)."""
    lib = _pye57().libe57
    imf = lib.ImageFile(path, "w")
    try:
        prefixes = {p for p, _ in extensions}
        if "" not in prefixes:
            imf.extensionsAdd("", lib.E57_V1_0_URI)
        for prefix, uri in extensions:
            imf.extensionsAdd(prefix, uri)
        builder = _Builder(lib, imf)
        root = imf.root()
        for name, node in root_nodes:
            if node[0] == "data3D":
                vec = lib.VectorNode(imf, node[1])
                for children in scans:
                    vec.append(builder.build(("struct", children)))
                root.set(name, vec)
            else:
                root.set(name, builder.build(node))
        builder.finish()
        imf.close()
    except BaseException:
        with contextlib.suppress(Exception):
            imf.cancel()
        raise


# ------------------------------------------------------------------- fresh writing with a structure


def _structure(geometry: Geometry) -> dict | None:
    """The ``e57/structure`` of a geometry when it still fits its points (as many points as its
    scans, ``scan_index`` telling them in scan order), else None."""
    raw = geometry.metadata.get(_STRUCTURE)
    if raw is None:
        return None
    try:
        doc = json.loads(raw)
        counts = [int(dict(kids)["points"][4]) for kids in doc["scans"]]
        if not isinstance(doc["extensions"], list) or not isinstance(doc["root"], list):
            return None
    except (ValueError, KeyError, TypeError, IndexError):
        return None
    index = geometry.attributes.get("e57:" + _SCAN_INDEX, geometry.attributes.get(_SCAN_INDEX))
    expected = np.repeat(np.arange(len(counts)), counts)
    if index is None or index.ndim != 1 or not np.array_equal(index, expected):
        return None
    return doc


def _structure_fields(doc: dict) -> set:
    """The point fields of every scan of a structure (attribute names)."""
    out = set()
    for kids in doc["scans"]:
        node = dict(kids)["points"]
        out |= set(_json_leaves(node[1]))
    return out


def _json_leaves(proto: list, prefix: str = "") -> list:
    out = []
    for name, node in proto[1]:
        out += _json_leaves(node, f"{prefix}{name}/") if node[0] == "struct" else [prefix + name]
    return out


def _field_values(leaf: _Leaf, values: np.ndarray, start: int) -> np.ndarray:
    """An attribute's values as the field stores them (a scaled integer's raw value), checked."""
    if leaf.kind == "scaled":
        with np.errstate(invalid="ignore", over="ignore"):
            raw = (np.asarray(values, dtype=np.float64) - leaf.node[5]) / leaf.node[4]
        return store(raw, np.int64, start, leaf.path)
    if leaf.kind == "int" and values.dtype.kind in "iu":
        lo, hi = leaf.node[2], leaf.node[3]
        bad = np.flatnonzero((values < lo) | (values > hi))
        if len(bad):
            k = int(bad[0])
            raise InputError(f"{leaf.path}[{start + k}]: {values[k]} is outside the field's bounds [{lo}, {hi}]")
        return values.astype(leaf.dtype)
    return store(values, leaf.dtype, start, leaf.path)


def _write_structured(geometry: Geometry, doc: dict, path: str) -> None:
    """Rebuild the scans of ``doc`` (an ``e57/structure``) from the geometry's points and
    attributes: every node as it was, each scan's points brought back to its frame and stored in
    its fields' types, its bounds recomputed (as a same-format write does for moved points)."""
    md = geometry.metadata
    extensions = [tuple(e) for e in doc["extensions"]]
    root = [
        (str(name), ("data3D", bool(node[1])) if node[0] == "data3D" else _from_json(node, md))
        for name, node in doc["root"]
    ]
    points = np.asarray(geometry.points, dtype=np.float64)
    normals = None if geometry.normals is None else np.asarray(geometry.normals, dtype=np.float64)
    scans = []
    start = 0
    for k, kids_json in enumerate(doc["scans"]):
        children = tuple((str(name), _from_json(node, md)) for name, node in kids_json)
        kids = dict(children)
        _, proto, codecs, _, n = kids["points"]
        leaves = {leaf.path: leaf for leaf in _leaves(proto)}
        strings = [p for p, leaf in leaves.items() if not leaf.numeric]
        if strings:
            raise FormatError(
                f"{_target(path)}: cannot write scan {k}'s fields {', '.join(strings)}: pye57's buffers "
                "hold numbers only"
            )
        cart = all(c in leaves for c in _CART)
        nrm = _NRM if normals is not None and all(c in leaves and leaves[c].kind == "float" for c in _NRM) else None
        own = set(_CART) | set(_SPH) | set(nrm or ())
        rows = slice(start, start + n)
        records = {}
        for p, leaf in leaves.items():
            v = geometry.attributes.get(p)
            if p in own or v is None or v.ndim != 1:
                records[p] = np.zeros(n, dtype=leaf.dtype)
            else:
                records[p] = _field_values(leaf, v[rows], start)
        pose = kids.get("pose")
        posed = pose is not None and pose[0] == "struct"
        rotation, translation = np.eye(3), np.zeros(3)
        if pose is not None and posed:
            parts = {name: dict(node[1]) for name, node in pose[1] if node[0] == "struct"}
            q = [parts.get("rotation", {}).get(a, ("float", 1.0 if a == "w" else 0.0))[1] for a in "wxyz"]
            rotation = _rotation(q)
            translation = np.array([parts.get("translation", {}).get(a, ("float", 0.0))[1] for a in "xyz"], float)
        name = kids["name"][1] if kids.get("name", ("",))[0] == "string" else f"scan {k}"
        scan = _Scan(
            k, name, children, start, n, posed, rotation, translation, leaves, "cartesian" if cart else "spherical", nrm
        )
        # The stored values the points' world positions give (the pose undone); a point whose
        # stored values map back to its position exactly is as read, the others are "moved" and
        # _rewrite_scan stores them and recomputes the scan's bounds, as a same-format write does.
        local = scan.to_local(points[rows])
        if cart:
            for j, c in enumerate(_CART):
                records[c] = _field_values(leaves[c], local[:, j], start)
        else:
            r = np.sqrt((local**2).sum(axis=1))
            rae = (r, np.arctan2(local[:, 1], local[:, 0]), np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1])))
            for c, v in zip(_SPH, rae):
                records[c] = _field_values(leaves[c], v, start)
        moved = _moved_rows(scan.to_world(scan.local(records)), points[rows])
        nmoved = None
        if nrm is not None and normals is not None:
            nl = scan.to_local(normals[rows], vectors=True)
            for j, c in enumerate(nrm):
                records[c] = _field_values(leaves[c], nl[:, j], start)
            back = scan.to_world(np.stack([records[c] for c in nrm], axis=1).astype(np.float64), vectors=True)
            nmoved = _moved_rows(back, normals[rows])
        scan.children = tuple((c, ("cv", proto, codecs, records, n) if c == "points" else v) for c, v in children)
        scan_normals = None if nrm is None or normals is None else normals[rows]
        scans.append(_rewrite_scan(scan, points[rows], moved, scan_normals, nmoved))
        start += n
    _write_nodes(path, extensions, root, scans)


# ------------------------------------------------------------------------------------ fresh writing


def _fresh_fields(geometry: Geometry) -> dict:
    """E57 field name -> values, for the attributes a fresh write holds."""
    out: dict = {}
    for name, values in geometry.attributes.items():
        e57 = _ALIASES.get(name, name)
        if e57 not in _FIELDS or (name in _ALIASES and e57 in geometry.attributes) or values.ndim != 1:
            continue
        dt = values.dtype
        if (dt.kind == "f" and dt.itemsize in (4, 8)) or dt.kind == "i" or (dt.kind == "u" and dt.itemsize <= 4):
            out[e57] = values
    return out


def _float_node(lib: Any, imf: Any, values: np.ndarray) -> Any:
    single = values.dtype.itemsize == 4
    finite = values[np.isfinite(values)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
    else:
        lo, hi = (lib.E57_FLOAT_MIN, lib.E57_FLOAT_MAX) if single else (lib.E57_DOUBLE_MIN, lib.E57_DOUBLE_MAX)
    return lib.FloatNode(imf, lo, lib.E57_SINGLE if single else lib.E57_DOUBLE, lo, hi)


def _write_fresh(geometry: Geometry, path: str) -> None:
    pye57 = _pye57()
    lib = pye57.libe57
    points = geometry.points
    n = len(points)
    fields = {k: points[:, j] for j, k in enumerate(_CART)}
    if geometry.normals is not None:
        fields |= {k: geometry.normals[:, j] for j, k in enumerate(_NRM)}
    fields |= _fresh_fields(geometry)
    e = pye57.E57(path, mode="w")
    imf = e.image_file
    try:
        if geometry.normals is not None:
            imf.extensionsAdd("nor", _NOR_URI)
        proto = lib.StructureNode(imf)
        records = {}
        leaves = []
        for name, values in fields.items():
            dt = np.dtype(values.dtype).newbyteorder("=")
            if dt.kind == "f":
                node = _float_node(lib, imf, values)
                leaves.append(_Leaf(name, "float", dt, ()))
            else:
                info = np.iinfo(dt)
                node = lib.IntegerNode(imf, 0, int(info.min), int(info.max))
                leaves.append(_Leaf(name, "int", dt, ()))
            proto.set(name, node)
            records[name] = np.asarray(values, dtype=dt)
        scan = lib.StructureNode(imf)
        scan.set("guid", lib.StringNode(imf, f"{{{uuid.uuid4()}}}"))
        label = os.path.splitext(os.path.basename(geometry.source))[0] if geometry.source else "scan 0"
        scan.set("name", lib.StringNode(imf, label))
        scan.set("description", lib.StringNode(imf, "written by metadeform"))
        finite = points[np.isfinite(points).all(axis=1)].astype(np.float64)
        if len(finite):
            bounds = lib.StructureNode(imf)
            for j, a in enumerate("xyz"):
                bounds.set(f"{a}Minimum", lib.FloatNode(imf, float(finite[:, j].min())))
                bounds.set(f"{a}Maximum", lib.FloatNode(imf, float(finite[:, j].max())))
            scan.set("cartesianBounds", bounds)
        if "intensity" in records and n:
            lim = lib.StructureNode(imf)
            v = records["intensity"]
            lim.set("intensityMinimum", lib.FloatNode(imf, float(np.nanmin(v))))
            lim.set("intensityMaximum", lib.FloatNode(imf, float(np.nanmax(v))))
            scan.set("intensityLimits", lim)
        if all(c in records for c in ("colorRed", "colorGreen", "colorBlue")) and n:
            lim = lib.StructureNode(imf)
            for c in ("colorRed", "colorGreen", "colorBlue"):
                v = records[c]
                if v.dtype.kind == "f":
                    lim.set(f"{c}Minimum", lib.FloatNode(imf, float(np.nanmin(v))))
                    lim.set(f"{c}Maximum", lib.FloatNode(imf, float(np.nanmax(v))))
                else:
                    small = v.dtype.kind == "u" and v.dtype.itemsize <= 2
                    lim.set(f"{c}Minimum", lib.IntegerNode(imf, 0 if small else int(v.min())))
                    lim.set(f"{c}Maximum", lib.IntegerNode(imf, int(np.iinfo(v.dtype).max) if small else int(v.max())))
            scan.set("colorLimits", lim)
        pose = lib.StructureNode(imf)
        rot, tr = lib.StructureNode(imf), lib.StructureNode(imf)
        for k, q in zip("wxyz", (1.0, 0.0, 0.0, 0.0)):
            rot.set(k, lib.FloatNode(imf, q))
        for k in "xyz":
            tr.set(k, lib.FloatNode(imf, 0.0))
        pose.set("rotation", rot)
        pose.set("translation", tr)
        scan.set("pose", pose)
        cv = lib.CompressedVectorNode(imf, proto, lib.VectorNode(imf, True))
        scan.set("points", cv)
        e.data3d.append(scan)
        _Builder(lib, imf).write_records(cv, leaves, records, n)
        e.close()
    except BaseException:
        with contextlib.suppress(Exception):
            imf.cancel()
        raise


def _guard(fn: Any, geometry: Geometry, path: str, *args: Any) -> None:
    try:
        fn(geometry, *args, path)
    except (FormatError, InputError):
        raise
    except Exception as exc:  # libe57.E57Exception
        raise FormatError(f"{_target(path)}: cannot write the E57 file ({_first_line(exc)})") from None


def write_same(geometry: Geometry, path: str) -> None:
    """Write back a geometry read from an E57 file: every node kept, the moved points stored in
    their scans' frames (see the module docstring).

    Raises
    ------
    InputError
        A moved point whose coordinate, in its scan's frame, does not fit the field's type (the
        message names the point), or rows that do not match the file the geometry was read from.
    FormatError
        A file read with fields pye57 cannot write back (strings in a compressed vector).
    """
    state = geometry._state
    assert isinstance(state, _E57State)  # io.write calls this for a geometry read from E57
    _guard(_write_same, geometry, path, state)


def write_fresh(geometry: Geometry, path: str) -> None:
    """Write any other geometry: the scans of its ``e57/structure`` (an E57 file's, through npz)
    when it fits the points, else one scan with the identity pose (see the module docstring)."""
    doc = _structure(geometry)
    if doc is not None:
        _guard(_write_structured, geometry, path, doc)
    else:
        _guard(_write_fresh, geometry, path)


def write(geometry: Geometry, path: str) -> None:
    """:func:`write_same` for a geometry read from an E57 file, else :func:`write_fresh`."""
    (write_same if isinstance(geometry._state, _E57State) else write_fresh)(geometry, path)


def lost(geometry: Geometry) -> list[str]:
    """What a fresh E57 write of ``geometry`` cannot hold: faces, the attributes that are not E57
    point fields (or not of a type E57 fields hold; with an ``e57/structure``: not fields of its
    scans), and the metadata of other formats (and an ``e57/structure`` that no longer fits the
    points, with its blobs)."""
    out = [] if geometry.faces is None else ["faces"]
    doc = _structure(geometry)
    if doc is not None:
        fields = _structure_fields(doc)
        if geometry.normals is not None and not set(_NRM) <= fields:
            out.append("normals")
        index = {_SCAN_INDEX, "e57:" + _SCAN_INDEX}
        for name, v in geometry.attributes.items():
            if name not in index and not (name in fields and v.ndim == 1 and v.dtype.kind in "iuf"):
                out.append(name)
        return out + lost_metadata(geometry, ("e57/",))
    keep = _fresh_fields(geometry)
    kept = {name for name, values in geometry.attributes.items() if keep.get(_ALIASES.get(name, name)) is values}
    return out + [k for k in geometry.attributes if k not in kept] + lost_metadata(geometry)


FORMAT = Format(
    "e57",
    (".e57",),
    read,
    None,
    lost,
    None,
    "ASTM E57 scans: every scan in world coordinates, poses, fields and metadata kept (read whole)",
    write_same=write_same,
    write_fresh=write_fresh,
)
