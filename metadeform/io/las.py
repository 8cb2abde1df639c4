"""LAS and LAZ lidar point clouds (ASPRS LAS 1.0 to 1.5, point formats 0 to 10), through laspy.

Reading gives the scaled coordinates as ``points`` ((N, 3) float64, world units) and every other
point dimension as an attribute in laspy's own dtype: the standard ones (``intensity``,
``return_number``, ``classification``, ``gps_time``, ``red``, ``nir``, the waveform fields, ...)
and every extra-bytes dimension (array extra bytes as (N, k) arrays, scaled extra bytes as their
scaled float64 values). Extra-bytes dimensions ``nx ny nz`` (or ``normal_x normal_y normal_z``) of
one float type, unscaled, are read as :attr:`Geometry.normals`.

Writing back to LAS/LAZ (a geometry read from a LAS or LAZ file) keeps the whole file: every point
dimension bit for bit, the header (version, point format, scales, offsets, system identifier,
generating software, GUID, creation date, global encoding, point counts), every VLR and EVLR byte
for byte, and the waveform data packets (internal; an external ``.wdp`` file is copied beside the
target). Only X, Y, Z change, for the points that moved: they are re-quantized with the file's own
scale and offset (``rint((v - offset) / scale)``); the header bounds are those of the written
points. The target's extension chooses LAS or LAZ (lazrs), whatever the source was; a LAZ target
for a point format 9 or 10 file whose scanner channel varies is refused (lazrs 0.8 mis-encodes the
waveform fields of such points).

Writing another geometry (a conversion) makes a LAS 1.4 file of point format 6, 7 (with ``red``,
``green`` or ``blue``) or 8 (with ``nir``): see :func:`write` for how attributes map onto
dimensions and how the scale and offset are chosen.
"""

from __future__ import annotations

import builtins
import contextlib
import functools
import importlib
import os
import re
import shutil
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import date
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError, require
from ._atomic import atomic_path, sync
from ._format import DEFAULT_CHUNK, Chunk, CommittingWriter, Format, LazyAttributes, Records, check_records
from ._geometry import Geometry

__all__ = ["read", "write", "lost", "open", "FORMAT"]

_INSTALL = "pip install 'laspy[lazrs]'"
_INT32 = (-(2**31), 2**31 - 1)
#: Public header sizes by minor version (LAS 1.0 has the 1.1 layout).
_HEADER_SIZE = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375, 5: 393}
#: Byte ranges of the header kept from the source after laspy wrote it: the creation date and the
#: point counts (legacy fields; LAS 1.4: the 64-bit ones), which a same-format write never changes.
_KEPT_RANGES = {"date": (90, 94), "legacy counts": (107, 131), "counts": (247, 375)}
_WDP_OFFSET = 227  # "start of waveform data packet record" (LAS >= 1.3)
_WAVEFORM_INTERNAL = 2  # global encoding bits
_WAVEFORM_EXTERNAL = 4
_WAVEFORM_FORMATS = (4, 5, 9, 10)
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
#: Column j of an (N, k) attribute written fresh: extra-bytes dimension ``<name>_<j>`` with this
#: description; the reader puts such dimensions back together.
_COLUMN = "column {j} of {k}"
_COLUMN_RE = re.compile(r"column (\d+) of (\d+)")
#: Extra-bytes names are at most 32 bytes (LAS 1.4).
_NAME_BYTES = 32
_SCALES = [10.0**e for e in range(-7, 301)]


def _laspy() -> Any:
    return require("laspy", "metadeform.io.las", _INSTALL)


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# ------------------------------------------------------------------------------------ file probe


@dataclass
class _Record:
    """One VLR or EVLR as stored: its header fields and the byte range of the whole record."""

    user_id: str
    record_id: int
    description: str
    start: int
    size: int  # header + data
    raw: bytes | None = None  # the whole record, VLRs only (EVLRs are copied from the file)


@dataclass
class _Probe:
    """The layout of a LAS/LAZ file, checked against its size before laspy reads it."""

    minor: int
    header_size: int
    point_offset: int
    point_size: int
    point_format: int
    compressed: bool
    n_points: int
    global_encoding: int
    file_size: int
    header: bytes  # the public header, as stored
    vlrs: list = field(default_factory=list)
    evlrs: list = field(default_factory=list)
    wdp: _Record | None = None  # the internal waveform packets record (LAS 1.3 and 1.4)
    wdp_evlr: int | None = None  # its index in ``evlrs`` (LAS 1.4)


def _probe(path: str, f: IO[bytes]) -> _Probe:
    """Check the header, VLRs and EVLRs of a LAS/LAZ file against the file size.

    laspy trusts the header's counts: a file cut short silently gives fewer points (or a numpy
    error), and a corrupt VLR count makes it loop for a long time. These checks use only the
    fixed header fields and the record lengths; laspy then reads the file.
    """
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(0)
    head = f.read(375)
    if len(head) < 4 or head[:4] != b"LASF":
        _fail(path, "not a LAS file (no 'LASF' signature)" if head else "empty file, not a LAS file")
    if len(head) < 227:
        _fail(path, f"truncated: the file ends inside the LAS header ({size} bytes)")
    major, minor = head[24], head[25]
    if major != 1 or minor not in _HEADER_SIZE:
        _fail(path, f"unsupported LAS version {major}.{minor} (supported: 1.0 to 1.5)")
    (header_size, offset, n_vlrs, pf, point_size, legacy) = struct.unpack_from("<HIIBHI", head, 94)
    need = _HEADER_SIZE[minor]
    if size < need:
        _fail(path, f"truncated: the file ends inside the LAS {major}.{minor} header ({size} of {need} bytes)")
    if header_size < need:
        _fail(path, f"corrupt LAS header: header size {header_size}, LAS {major}.{minor} needs {need}")
    if offset < header_size:
        _fail(path, f"corrupt LAS header: offset to point data {offset} is inside the header ({header_size} bytes)")
    if offset > size:
        _fail(path, f"truncated: the point data should start at byte {offset}, the file has {size} bytes")
    compressed = bool(pf & 0x80) and not pf & 0x40
    fmt = pf & 0x3F
    if fmt > 10:
        _fail(path, f"unsupported LAS point format {fmt} (supported: 0 to 10)")
    n = legacy
    wdp_start = n_evlrs = evlr_start = 0
    if minor >= 3:
        (wdp_start,) = struct.unpack_from("<Q", head, 227)
    if minor >= 4:
        evlr_start, n_evlrs, n = struct.unpack_from("<QIQ", head, 235)
    probe = _Probe(
        minor,
        header_size,
        offset,
        point_size,
        fmt,
        compressed,
        n,
        struct.unpack_from("<H", head, 6)[0],
        size,
        head[:need],
    )
    # VLRs: 54-byte headers, each followed by its data, between the header and the points.
    f.seek(header_size)
    block = f.read(offset - header_size)
    if n_vlrs * 54 > len(block):
        _fail(path, f"corrupt LAS header: {n_vlrs} VLRs do not fit in the {len(block)} bytes before the points")
    pos = 0
    for i in range(n_vlrs):
        if pos + 54 > len(block):
            _fail(path, f"corrupt VLR {i}: the VLRs run into the point data")
        user, rid, length = struct.unpack_from("<16sHH", block, pos + 2)
        desc = block[pos + 22 : pos + 54]
        if pos + 54 + length > len(block):
            _fail(path, f"corrupt VLR {i}: its {length} bytes of data run into the point data")
        probe.vlrs.append(
            _Record(
                _c_string(user),
                rid,
                _c_string(desc),
                header_size + pos,
                54 + length,
                block[pos : pos + 54 + length],
            )
        )
        pos += 54 + length
    # Point data.
    if not compressed:
        have = (size - offset) // point_size if point_size else 0
        if point_size and have < n:
            _fail(path, f"truncated: the header declares {n} points, the file holds {have}")
    elif n:
        f.seek(offset)
        raw = f.read(8)
        if len(raw) < 8:
            _fail(path, f"truncated: the file ends before the compressed points of its {n} declared points")
        (table,) = struct.unpack("<q", raw)
        if table != -1 and not offset < table <= size - 8:
            _fail(
                path, f"truncated or corrupt LAZ: the chunk table should be at byte {table}, the file has {size} bytes"
            )
    # EVLRs: 60-byte headers, each followed by its data.
    if n_evlrs:
        if evlr_start < offset or evlr_start + 60 * n_evlrs > size:
            _fail(path, f"truncated: {n_evlrs} EVLRs should start at byte {evlr_start}, the file has {size} bytes")
        pos = evlr_start
        for i in range(n_evlrs):
            f.seek(pos)
            rec = f.read(60)
            if len(rec) < 60:
                _fail(path, f"truncated: the file ends inside EVLR {i}")
            user, rid, length = struct.unpack_from("<16sHQ", rec, 2)
            if pos + 60 + length > size:
                _fail(path, f"truncated: EVLR {i} declares {length} bytes of data past the end of the file")
            if pos == wdp_start:
                probe.wdp_evlr = i
            probe.evlrs.append(_Record(_c_string(user), rid, _c_string(rec[28:60]), pos, 60 + length))
            pos += 60 + length
    if probe.global_encoding & _WAVEFORM_INTERNAL and wdp_start:
        if probe.wdp_evlr is not None:
            probe.wdp = probe.evlrs[probe.wdp_evlr]
        elif minor == 3:
            f.seek(wdp_start)
            rec = f.read(60)
            if len(rec) < 60:
                _fail(
                    path,
                    f"truncated: the waveform data packets should start at byte {wdp_start}, the file has {size} bytes",
                )
            (length,) = struct.unpack_from("<Q", rec, 20)
            if wdp_start + 60 + length > size:
                _fail(path, f"truncated: the waveform data packets declare {length} bytes past the end of the file")
            probe.wdp = _Record(
                _c_string(rec[2:18]),
                struct.unpack_from("<H", rec, 18)[0],
                _c_string(rec[28:60]),
                wdp_start,
                60 + length,
            )
    f.seek(0)
    return probe


def _c_string(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1")


def _extras(probe: _Probe, path: str) -> list[str]:
    """What the file holds that a conversion cannot carry."""
    out = []
    if any(not _is_layout_vlr(v) for v in probe.vlrs):
        out.append("LAS VLRs")
    if any(i != probe.wdp_evlr for i in range(len(probe.evlrs))):
        out.append("LAS EVLRs")
    waveform = probe.point_format in _WAVEFORM_FORMATS and (
        probe.wdp is not None or probe.global_encoding & _WAVEFORM_EXTERNAL or os.path.exists(_wdp_path(path))
    )
    if waveform:
        out.append("waveform packets")
    return out


def _is_layout_vlr(v: _Record) -> bool:
    """VLRs that describe the point layout (extra bytes, LAZ compression), carried by the attributes."""
    return (v.user_id, v.record_id) in (("LASF_Spec", 4), ("laszip encoded", 22204))


def _wdp_path(path: str) -> str:
    return os.path.splitext(path)[0] + ".wdp"


# ---------------------------------------------------------------------------------- point values


@dataclass(frozen=True)
class _Layout:
    """How the point dimensions of a file map onto points, normals and attributes."""

    normals: tuple[str, str, str] | None
    groups: dict  # attribute name -> extra-bytes dimensions read as its columns
    dtypes: dict  # attribute name -> numpy dtype


def _layout(point_format: Any) -> _Layout:
    dims = list(point_format.dimensions)
    by_name = {d.name: d for d in dims}
    extra = [d for d in dims if not d.is_standard]

    def plain_float(name: str) -> np.dtype | None:
        d = by_name.get(name)
        if d is None or d.is_standard or d.num_elements != 1 or d.scales is not None or d.offsets is not None:
            return None
        dt = np.dtype(d.dtype)
        return dt if dt in (np.float32, np.float64) else None

    normals = None
    for names in _NORMAL_NAMES:
        kinds = {plain_float(name) for name in names}
        if len(kinds) == 1 and None not in kinds:
            normals = names
            break
    taken = set(normals or ())
    groups: dict[str, list[str]] = {}
    for d in extra:
        m = _COLUMN_RE.fullmatch(d.description or "")
        if not m or d.name in taken or d.num_elements != 1 or d.is_scaled:
            continue
        j, k = int(m.group(1)), int(m.group(2))
        base = d.name[: -len(f"_{j}")] if d.name.endswith(f"_{j}") else None
        if j != 0 or base is None or base in by_name:
            continue
        cols: list[Any] = [by_name.get(f"{base}_{i}") for i in range(k)]
        if all(
            c is not None
            and not c.is_standard
            and c.num_elements == 1
            and not c.is_scaled
            and np.dtype(c.dtype) == np.dtype(d.dtype)
            and c.description == _COLUMN.format(j=i, k=k)
            and c.name not in taken
            for i, c in enumerate(cols)
        ):
            groups[base] = [c.name for c in cols]
            taken.update(groups[base])
    first = {cols[0]: base for base, cols in groups.items()}
    dtypes: dict[str, np.dtype] = {}
    for d in dims:
        if d.name in first:
            dtypes[first[d.name]] = np.dtype(d.dtype)
        elif d.name in ("X", "Y", "Z") or d.name in taken:
            continue
        elif d.kind.name == "BitField":
            dtypes[d.name] = np.dtype(np.uint8)
        elif not d.is_standard and d.is_scaled:
            dtypes[d.name] = np.dtype(np.float64)
        else:
            dtypes[d.name] = np.dtype(d.dtype).base
    return _Layout(normals, {k: tuple(v) for k, v in groups.items()}, dtypes)


def _scaled(array: np.ndarray, scales: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(n, 3) float64 world coordinates of raw X, Y, Z integers (as laspy computes x, y, z)."""
    fields: dict[str, Any] = dict(array.dtype.fields or {})
    if all(name in fields and fields[name][1] == 4 * j for j, name in enumerate("XYZ")) and array.flags.c_contiguous:
        # X, Y, Z are the first 12 bytes of every record: one (n, 3) int32 view, one pass
        xyz = np.ndarray((array.shape[0], 3), dtype=np.dtype("<i4"), buffer=array, strides=(array.dtype.itemsize, 4))
        return xyz * np.asarray(scales, dtype=np.float64) + np.asarray(offsets, dtype=np.float64)
    out = np.empty((array.shape[0], 3), dtype=np.float64)
    for j, name in enumerate("XYZ"):
        out[:, j] = array[name] * scales[j] + offsets[j]
    return out


def _normals(record: Any, layout: _Layout) -> np.ndarray | None:
    """The normals of a laspy point record (extra bytes nx, ny, nz), or None."""
    if layout.normals is None:
        return None
    return np.column_stack([np.asarray(record[name]) for name in layout.normals])


def _values(record: Any, layout: _Layout) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """Normals and attributes of a laspy point record."""
    normals = _normals(record, layout)
    grouped = {c: base for base, cols in layout.groups.items() for c in cols}
    attrs: dict[str, np.ndarray] = {}
    for name in record.point_format.dimension_names:
        if name in ("X", "Y", "Z") or (layout.normals and name in layout.normals):
            continue
        if name in grouped:
            base = grouped[name]
            if base not in attrs:
                attrs[base] = np.column_stack([np.asarray(record[c]) for c in layout.groups[base]])
            continue
        attrs[name] = np.ascontiguousarray(np.asarray(record[name]))
    return normals, attrs


def _quantize(
    new: np.ndarray, old_int: np.ndarray, old: np.ndarray, scale: float, offset: float, start: int, axis: str
) -> np.ndarray:
    """The raw integers of one coordinate: the file's own where unchanged, re-quantized where moved."""
    moved = (new != old) & ~(np.isnan(new) & np.isnan(old))
    if not moved.any():
        return old_int
    with np.errstate(invalid="ignore", over="ignore"):
        q = np.rint((new[moved] - offset) / scale)
    bad = ~((q >= _INT32[0]) & (q <= _INT32[1]))
    if bad.any():
        i = int(np.flatnonzero(moved)[np.flatnonzero(bad)[0]])
        raise InputError(
            f"points[{start + i}]: {axis} = {float(new[i])!r} does not fit the LAS file's int32 "
            f"coordinates (scale {scale!r}, offset {offset!r})"
        )
    out = old_int.copy()
    out[moved] = q.astype(np.int32)
    return out


def _patch(
    array: np.ndarray,
    scales: np.ndarray,
    offsets: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray | None,
    layout: _Layout,
    start: int,
    source: str,
    old: np.ndarray | None = None,
    inplace: bool = False,
) -> np.ndarray:
    """A block of point records with the new positions (and normals): a copy, or ``array`` itself
    with ``inplace``; ``old`` are its scaled coordinates when the caller has them."""
    n = array.shape[0]
    points = np.asarray(points)
    if points.shape != (n, 3):
        raise InputError(
            f"points: expected shape ({n}, 3) for the points {start}..{start + n - 1}, got {tuple(points.shape)}"
        )
    old = _scaled(array, scales, offsets) if old is None else old
    out = array if inplace else array.copy()
    for j, axis in enumerate("xyz"):
        out["XYZ"[j]] = _quantize(
            points[:, j].astype(np.float64),
            array["XYZ"[j]],
            old[:, j],
            float(scales[j]),
            float(offsets[j]),
            start,
            axis,
        )
    if normals is not None:
        if layout.normals is None:
            raise InputError(f"normals: the LAS file {source!r} has no normals (extra bytes nx, ny, nz) to replace")
        normals = np.asarray(normals)
        if normals.shape != (n, 3):
            raise InputError(f"normals: expected shape ({n}, 3), got {tuple(normals.shape)}")
        for j, name in enumerate(layout.normals):
            dt = array.dtype[name]
            with np.errstate(over="ignore", invalid="ignore"):
                cast = normals[:, j].astype(dt)
            bad = np.isfinite(normals[:, j]) & ~np.isfinite(cast)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                value = float(normals[i, j])
                raise InputError(f"normals[{start + i}]: {name} = {value!r} does not fit the file's {dt.name}")
            col = out[name]
            changed = cast.view(f"u{dt.itemsize}") != array[name].view(f"u{dt.itemsize}")
            col[changed] = cast[changed]
    return out


# ----------------------------------------------------------------------------- same-format write


class _RawVlr:
    """A VLR written back exactly as the file stores it (header fields and data)."""

    def __init__(self, rec: _Record):
        assert rec.raw is not None
        self.user_id, self.record_id, self.description = rec.user_id, rec.record_id, rec.description
        self.raw = rec.raw
        self.record_data = rec.raw[54:]

    def record_data_bytes(self) -> bytes:
        return self.record_data


@functools.cache
def _raw_vlr_list() -> type:
    """laspy's VLR list, writing :class:`_RawVlr` items as they are (laspy's own VLRs as laspy does)."""
    base = importlib.import_module("laspy.vlrs.vlrlist").VLRList

    class RawVlrList(base):  # type: ignore[misc, valid-type]
        def write_to(self, stream: IO[bytes], as_extended: bool = False, encoding_errors: str = "strict") -> int:
            n = 0
            for v in self:
                if isinstance(v, _RawVlr):
                    stream.write(v.raw)
                    n += len(v.raw)
                else:
                    n += base([v]).write_to(stream, as_extended, encoding_errors)
            return n

    return RawVlrList


class _RawEvlrs(list):
    """EVLRs for laspy's ``LasWriter.write_evlrs``, copied byte for byte from the source file."""

    def __init__(self, records: list, copy: Callable[[IO[bytes], _Record], None]):
        super().__init__(records)
        self._copy = copy

    def write_to(self, stream: IO[bytes], as_extended: bool = False, encoding_errors: str = "strict") -> int:
        for rec in self:
            self._copy(stream, rec)
        return sum(rec.size for rec in self)


@dataclass
class _Source:
    """What a same-format writer needs of a LAS/LAZ file (the file's laspy header, its layout)."""

    path: str
    header: Any  # laspy.LasHeader as read
    probe: _Probe
    layout: _Layout
    copy: Callable[[IO[bytes], _Record], None]  # writes a record's bytes (EVLRs, waveform packets)


class _Output:
    """A LAS/LAZ file being written from a source's header, block of points by block of points."""

    def __init__(self, src: _Source, path: str):
        laspy = _laspy()
        self.src, self.path = src, path
        self.name = _target_of(path)  # for messages
        header = src.header.copy()
        # Every VLR byte for byte: laspy re-encodes the VLRs it knows from their parsed form and
        # writes ids and descriptions as NUL-terminated ASCII, which is not always what the file
        # holds. The extra-bytes VLR stays laspy's own when the file has normals (laspy then
        # updates its min/max statistics); laspy adds its own LAZ VLR for a LAZ target.
        eb = header.vlrs.get("ExtraBytesVlr")
        vlrs = _raw_vlr_list()()
        for v in src.probe.vlrs:
            key = (v.user_id, v.record_id)
            if key == ("laszip encoded", 22204):
                continue
            vlrs.append(eb[0] if key == ("LASF_Spec", 4) and src.layout.normals is not None and eb else _RawVlr(v))
        header._vlrs = vlrs  # not the ``vlrs`` setter: it would re-make the extra-bytes VLR
        self.minor = src.probe.minor
        if self.minor == 0:  # laspy writes LAS 1.1 (the same header layout); the version byte is restored
            header.version = laspy.header.Version(1, 1 if src.probe.point_format < 2 else 2)
        compress = os.path.splitext(path)[1].lower() == ".laz"
        # lazrs 0.8 mis-encodes the waveform fields of point formats 9 and 10 where the scanner
        # channel changes from one point to the next: such a LAZ target is refused (see write).
        self.channel: int | None = -1 if compress and src.probe.point_format in (9, 10) else None
        try:
            self.writer = laspy.open(path, mode="w", header=header, do_compress=compress)
        except Exception as exc:
            raise InputError(f"{self.name}: cannot write LAS: {_one_line(exc)}") from None
        self.laspy = laspy
        self.written = 0
        self.done = False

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
            array  # deformed in place already (Chunk.records)
            if points is None
            else _patch(
                array, h.scales, h.offsets, points, normals, self.src.layout, self.written, self.src.path, old, inplace
            )
        )
        record = self.laspy.PackedPointRecord(out, self.writer.header.point_format)
        if self.channel is not None and out.shape[0]:
            channels = np.asarray(record["scanner_channel"])
            if self.channel < 0:
                self.channel = int(channels[0])
            if (channels != self.channel).any():
                raise InputError(
                    f"{self.name}: cannot write this point format {self.src.probe.point_format} file as "
                    f"LAZ: its scanner channel changes from point to point, and lazrs (laspy's LAZ "
                    f"backend) then mis-encodes the waveform fields; write a .las file"
                )
        self.writer.write_points(record)
        self.written += out.shape[0]

    def finish(self) -> None:
        probe = self.src.probe
        if self.written != probe.n_points:
            self.abandon()
            raise InputError(
                f"{self.name}: {self.written} of the {probe.n_points} points of "
                f"{self.src.path} were written; a LAS copy needs them all"
            )
        evlr_start = None
        if probe.evlrs:
            self.writer.write_evlrs(_RawEvlrs(probe.evlrs, self.src.copy))
            evlr_start = self.writer.header.start_of_first_evlr
        self.writer.close()
        self.done = True
        with builtins.open(self.path, "r+b") as f:
            wdp_at = None
            if probe.wdp is not None and probe.wdp_evlr is None:  # LAS 1.3: after the points
                f.seek(0, os.SEEK_END)
                wdp_at = f.tell()
                self.src.copy(f, probe.wdp)
            elif probe.wdp is not None and evlr_start is not None:
                wdp_at = evlr_start + sum(r.size for r in probe.evlrs[: probe.wdp_evlr])
            if self.minor == 0:
                f.seek(25)
                f.write(b"\0")
            for name, (a, b) in _KEPT_RANGES.items():
                if b <= len(probe.header) and (name != "counts" or self.minor >= 4):
                    f.seek(a)
                    f.write(probe.header[a:b])
            if wdp_at is not None:
                f.seek(_WDP_OFFSET)
                f.write(struct.pack("<Q", wdp_at))
            sync(f)

    def abandon(self) -> None:
        if not self.done:
            self.done = True
            with contextlib.suppress(Exception):
                self.writer.close()


def _copy_wdp(source: str, target: str) -> None:
    """Copy the external waveform packets (``<source>.wdp``) beside the target."""
    src, dst = _wdp_path(source), _wdp_path(target)
    if not os.path.exists(src) or os.path.realpath(src) == os.path.realpath(dst):
        return
    with atomic_path(dst, suffix=".wdp") as tmp:
        shutil.copyfile(src, tmp)


_ATOMIC_TMP = re.compile(r"\.(?P<base>.+)\.[0-9a-f]{12}\.tmp(\.[^.]*)?")


def _target_of(path: str) -> str:
    """The final target of a write: the path, or the file a temporary name of
    :func:`metadeform.io.atomic_path` stands for."""
    m = _ATOMIC_TMP.fullmatch(os.path.basename(path))
    return os.path.join(os.path.dirname(path), m.group("base")) if m else path


@dataclass(frozen=True)
class _LasState:
    src: _Source
    array: np.ndarray  # the point records as read (raw X, Y, Z)
    blobs: dict  # record start -> its bytes (EVLRs, waveform packets)


def _write_same(state: _LasState, geometry: Geometry, path: str) -> None:
    n = state.array.shape[0]
    if len(geometry) != n:
        raise InputError(f"geometry.points: expected {n} rows (the points of {state.src.path}), got {len(geometry)}")
    normals = geometry.normals
    out = _Output(state.src, path)
    try:
        for a in range(0, max(n, 1), DEFAULT_CHUNK):
            b = min(a + DEFAULT_CHUNK, n)
            out.write(state.array[a:b], geometry.points[a:b], None if normals is None else normals[a:b])
        out.finish()
    finally:
        out.abandon()
    if state.src.probe.point_format in _WAVEFORM_FORMATS:
        _copy_wdp(state.src.path, _target_of(path))


# ------------------------------------------------------------------------------------------ read


def _open_checked(path: str) -> tuple[IO[bytes], _Probe, Any]:
    """The file, its probe and laspy's reader on it (header read, EVLRs left in the file)."""
    laspy = _laspy()
    try:
        f = builtins.open(path, "rb")
    except OSError as exc:
        raise FormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        probe = _probe(path, f)
        reader = laspy.open(f, closefd=False, read_evlrs=False)
    except FormatError:
        f.close()
        raise
    except Exception as exc:
        f.close()
        raise FormatError(f"{path}: corrupt LAS header: {_one_line(exc)}") from None
    return f, probe, reader


def _read_points(path: str, reader: Any, n: int, probe: _Probe) -> Any:
    try:
        return reader.read_points(n)
    except Exception as exc:
        what = "LAZ compressed points" if probe.compressed else "LAS points"
        raise FormatError(f"{path}: truncated or corrupt {what}: {_one_line(exc)}") from None


def _file_copier(f: IO[bytes]) -> Callable[[IO[bytes], _Record], None]:
    def copy(out: IO[bytes], rec: _Record) -> None:
        f.seek(rec.start)
        left = rec.size
        while left:
            block = f.read(min(left, 1 << 20))
            if not block:
                raise FormatError(f"{f.name}: the file changed while it was being copied")
            out.write(block)
            left -= len(block)

    return copy


def read(path: str) -> Geometry:
    """Read a LAS or LAZ file (see :func:`metadeform.io.read`).

    Returns
    -------
    Geometry
        ``points``: (N, 3) float64 scaled coordinates (world units). ``normals``: the extra-bytes
        dimensions ``nx ny nz`` (or ``normal_x normal_y normal_z``) when the file has all three,
        of one float type and unscaled; None otherwise. ``attributes``: every other point
        dimension by its laspy name, in laspy's dtype (bit fields as uint8, scaled extra bytes as
        float64, array extra bytes as (N, k)). ``extras``: ``"LAS VLRs"``, ``"LAS EVLRs"``,
        ``"waveform packets"`` where the file has them (a conversion cannot carry them).
    """
    f, probe, reader = _open_checked(path)
    with f:
        header = reader.header
        record = _read_points(path, reader, -1, probe)
        blobs = {}
        for rec in [*probe.evlrs, *([probe.wdp] if probe.wdp is not None and probe.wdp_evlr is None else [])]:
            f.seek(rec.start)
            blobs[rec.start] = f.read(rec.size)
    layout = _layout(header.point_format)
    array = record.array
    points = _scaled(array, header.scales, header.offsets)
    normals, attrs = _values(record, layout)

    def copy(out: IO[bytes], rec: _Record) -> None:
        out.write(blobs[rec.start])

    src = _Source(path, header, probe, layout, copy)
    return Geometry(
        points,
        normals,
        attributes=attrs,
        extras=_extras(probe, path),
        format="las",
        source=path,
        _state=_LasState(src, array, blobs),
    )


# --------------------------------------------------------------------------------------- stream


class _LasChunkWriter(CommittingWriter):
    """Writes a same-format copy of a LAS/LAZ file chunk by chunk (see :class:`ChunkWriter`)."""

    def __init__(self, reader: _LasReader, path: str):
        self._reader = reader
        self._target = os.fspath(path)
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self._target, suffix=os.path.splitext(self._target)[1]))
        try:
            self._out = _Output(reader._src, tmp)
        except BaseException:
            self._stack.__exit__(*_exc_info())
            raise
        self._closed = False

    def write(self, chunk: Chunk, points: np.ndarray | None, normals: np.ndarray | None = None) -> None:
        if self._closed:
            raise InputError(f"{self._target}: the writer is closed")
        raw = getattr(chunk.raw, "array", None)
        if not isinstance(raw, np.ndarray) or raw.dtype != self._reader._dtype:
            raise InputError(f"chunk: not a chunk of {self._reader.source} (its raw point records are missing)")
        if chunk.start != self._out.written:
            raise InputError(
                f"chunk: expected the chunk starting at point {self._out.written}, got one "
                f"starting at {chunk.start} (chunks are written in order)"
            )
        if points is None:
            check_records(chunk, raw)
        try:
            # the chunk's records are the reader's own copy: patched in place
            self._out.write(raw, points, normals, old=None if points is None else chunk.points, inplace=True)
        except BaseException:
            self.abort()
            raise

    def commit(self) -> None:
        if self._closed:
            return
        try:
            self._out.finish()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        self._stack.close()
        if self._reader._src.probe.point_format in _WAVEFORM_FORMATS:
            _copy_wdp(self._reader.source, self._target)

    def abort(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._out.abandon()
        self._stack.__exit__(*_exc_info())


def _exc_info() -> tuple:
    exc = InputError("the LAS write was aborted")
    return type(exc), exc, None


class _LasReader:
    """A :class:`~metadeform.io.ChunkReader` over a LAS/LAZ file (laspy's chunk iterator)."""

    def __init__(self, path: str):
        self._file, probe, reader = _open_checked(path)
        header = reader.header
        self.format = "las"
        self.source = path
        self.n_points = probe.n_points
        self._layout = _layout(header.point_format)
        self._dtype = header.point_format.dtype()
        self.has_normals = self._layout.normals is not None
        self.attributes = dict(self._layout.dtypes)
        self.extras = tuple(_extras(probe, path))
        self._src = _Source(path, header, probe, self._layout, _file_copier(self._file))

    def chunks(self, size: int = DEFAULT_CHUNK) -> Iterator[Chunk]:
        """Consecutive chunks of at most ``size`` points (laspy's ``chunk_iterator``)."""
        if int(size) < 1:
            raise InputError(f"size: expected a positive number of points, got {size}")
        laspy = _laspy()
        h = self._src.header
        with builtins.open(self.source, "rb") as f:
            a, b = os.fstat(f.fileno()), os.fstat(self._file.fileno())
            if (a.st_dev, a.st_ino) != (b.st_dev, b.st_ino):
                raise FormatError(f"{self.source}: the file was replaced since it was opened")
            try:
                reader = laspy.open(f, closefd=False, read_evlrs=False)
                it = reader.chunk_iterator(int(size))
            except Exception as exc:
                raise FormatError(f"{self.source}: corrupt LAS header: {_one_line(exc)}") from None
            start = 0
            scale = (float(h.scales[0]), float(h.scales[1]), float(h.scales[2]))
            offset = (float(h.offsets[0]), float(h.offsets[1]), float(h.offsets[2]))
            while start < self.n_points:
                try:
                    record = next(it)
                except StopIteration:
                    break
                except Exception as exc:
                    what = "LAZ compressed points" if self._src.probe.compressed else "LAS points"
                    raise FormatError(
                        f"{self.source}: truncated or corrupt {what} after point {start}: {_one_line(exc)}"
                    ) from None
                attrs = LazyAttributes(functools.partial(lambda r: _values(r, self._layout)[1], record))
                arr = record.array
                records = (
                    Records(
                        arr, ("X", "Y", "Z"), self._layout.normals, scale, offset, "the LAS file's int32 coordinates"
                    )
                    if isinstance(arr, np.ndarray) and arr.flags.writeable and arr.flags.c_contiguous
                    else None
                )
                yield Chunk(
                    start,
                    functools.partial(_scaled, arr, h.scales, h.offsets),
                    functools.partial(_normals, record, self._layout),
                    attrs,
                    raw=record,
                    records=records,
                )
                start += len(record)
            if start != self.n_points:
                raise FormatError(
                    f"{self.source}: truncated: the header declares {self.n_points} points, the file holds {start}"
                )

    def writer(self, path: str) -> _LasChunkWriter:
        """A writer of a same-format copy (LAS or LAZ by the extension of ``path``)."""
        return _LasChunkWriter(self, path)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> _LasReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open(path: str) -> _LasReader:
    """Open a LAS/LAZ file for streaming (see :func:`metadeform.io.open`).

    Chunks come from laspy's chunk reader; ``Chunk.raw`` is the laspy point record of the chunk,
    from which the writer copies every dimension other than X, Y, Z bit for bit. Memory holds one
    chunk (its records, float64 positions and attributes) and 1 MB of copy buffer; EVLRs and
    waveform packets are copied from the file at commit.
    """
    return _LasReader(path)


# ---------------------------------------------------------------------------------- fresh write


@dataclass
class _Plan:
    point_format: int = 6
    standard: dict = field(default_factory=dict)  # dimension name -> values (LAS type)
    extra: list = field(default_factory=list)  # (name, values (n,), description)
    lost: list = field(default_factory=list)


def _eb_dtype(values: np.ndarray) -> np.dtype | None:
    dt = values.dtype
    if (dt.kind in "iu" and dt.itemsize in (1, 2, 4, 8)) or (dt.kind == "f" and dt.itemsize in (4, 8)):
        return dt.newbyteorder("=")
    return None


def _fits(values: np.ndarray, dim: Any) -> np.ndarray | None:
    """``values`` in the type of a standard dimension, or None where that would change a value."""
    if values.ndim != 1 or values.dtype.kind not in "biuf":
        return None
    if dim.kind.name == "BitField":
        target, lo, hi = np.dtype(np.uint8), 0, 2**dim.num_bits - 1
    else:
        target = np.dtype(dim.dtype)
        if target.kind == "f":
            cast = values.astype(target)
            back = cast.astype(values.dtype)
            return cast if np.array_equal(back, values, equal_nan=values.dtype.kind == "f") else None
        lo, hi = np.iinfo(target).min, np.iinfo(target).max
    if values.dtype.kind == "f" and (not np.isfinite(values).all() or (values != np.round(values)).any()):
        return None
    if values.size and (values.min() < lo or values.max() > hi):
        return None
    cast = values.astype(target)
    return cast if np.array_equal(cast.astype(values.dtype), values) else None


def _reserved(point_format: Any) -> set:
    laspy = _laspy()
    names = set(point_format.dimension_names) | set(point_format.dtype().names)
    names |= set(getattr(getattr(laspy.point, "dims", None), "OLD_LASPY_NAMES", {}))
    return names | {"x", "y", "z"}


def _plan(geometry: Geometry) -> _Plan:
    laspy = _laspy()
    attrs = dict(geometry.attributes)
    plan = _Plan()
    if geometry.faces is not None:
        plan.lost.append("faces")

    def standard_fit(name: str, pf: int) -> np.ndarray | None:
        fmt = laspy.PointFormat(pf)
        if name not in attrs or name not in fmt.dimension_names or name in ("X", "Y", "Z"):
            return None
        return _fits(np.asarray(attrs[name]), fmt.dimension_by_name(name))

    if standard_fit("nir", 8) is not None:
        plan.point_format = 8
    elif any(standard_fit(c, 7) is not None for c in ("red", "green", "blue")):
        plan.point_format = 7
    fmt = laspy.PointFormat(plan.point_format)
    reserved = _reserved(fmt)
    used = set(reserved)
    pending = []
    if geometry.normals is not None:
        for j, name in enumerate(("nx", "ny", "nz")):
            plan.extra.append((name, geometry.normals[:, j], "normal"))
            used.add(name)
    for name, values in attrs.items():
        cast = standard_fit(name, plan.point_format)
        if cast is not None:
            plan.standard[name] = cast
            continue
        values = np.asarray(values)
        dt = _eb_dtype(values)
        if dt is None or (values.ndim == 2 and values.shape[1] == 0):
            plan.lost.append(name)
            continue
        pending.append((name, values.astype(dt, copy=False)))
    # Names: an attribute keeps its name unless it is a standard dimension (or a name laspy
    # reserves); then it gets the suffix _<dtype> (then _<dtype>_2, ...).
    named: list[tuple[str, str | None, np.ndarray]] = []
    for name, values in pending:
        if name in reserved or name.lower() in ("x", "y", "z") or name in used:
            named.append((name, None, values))
        else:
            used.add(name)
            named.append((name, name, values))
    for name, eb, values in named:
        if eb is None:
            eb = base = f"{name}_{values.dtype.name}"
            i = 2
            while eb in used:
                eb, i = f"{base}_{i}", i + 1
            used.add(eb)
        cols = [eb] if values.ndim == 1 else [f"{eb}_{j}" for j in range(values.shape[1])]
        too_long = any(not c.isascii() or len(c) > _NAME_BYTES for c in cols)
        if too_long or (values.ndim == 2 and any(c in used for c in cols)):
            plan.lost.append(name)
            continue
        desc = "" if eb == name else name
        if values.ndim == 1:
            plan.extra.append((eb, values, desc[:_NAME_BYTES]))
        else:
            k = values.shape[1]
            for j, c in enumerate(cols):
                used.add(c)
                plan.extra.append((c, values[:, j], _COLUMN.format(j=j, k=k)))
    order = {name: i for i, name in enumerate(["faces", *attrs])}
    plan.lost.sort(key=order.__getitem__)
    return plan


def lost(geometry: Geometry) -> list[str]:
    """What a fresh LAS write of ``geometry`` cannot hold: ``"faces"``, and the attributes whose
    dtype LAS extra bytes cannot store (bool other than a standard flag, float16, complex,
    strings, objects) or whose name does not fit the 32 ASCII characters of an extra-bytes name."""
    return _plan(geometry).lost


def _scale_offset(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offset: the floor of each axis' minimum; scale: the finest of 1e-7, 1e-6, ..., 1e-3 (then
    1e-2, 0.1, 1, 10, ... for larger extents) at which the extent from the offset fits int32."""
    if points.shape[0] == 0:
        return np.full(3, 1e-3), np.zeros(3)
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    offsets = np.floor(lo)
    scales = np.empty(3)
    for j in range(3):
        extent = float(hi[j]) - float(offsets[j])
        fit = next((s for s in _SCALES if np.rint(extent / s) <= _INT32[1]), None)
        if fit is None:
            raise InputError(f"points: the extent of axis {'xyz'[j]} ({extent!r}) cannot be stored in a LAS file")
        scales[j] = fit
    return scales, offsets


def _write_fresh(geometry: Geometry, path: str) -> None:
    laspy = _laspy()
    plan = _plan(geometry)
    if plan.lost:
        raise InputError(f"{_target_of(path)}: a LAS file cannot hold {', '.join(plan.lost)}")
    points = geometry.points.astype(np.float64, copy=False)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise InputError(f"points[{i}]: {points[i].tolist()} is not finite; a LAS file stores finite coordinates")
    header = laspy.LasHeader(version="1.4", point_format=plan.point_format)
    header.add_extra_dims(
        [laspy.ExtraBytesParams(name, values.dtype, description=desc) for name, values, desc in plan.extra]
    )
    header.scales, header.offsets = _scale_offset(points)
    header.generating_software = "metadeform"
    header.creation_date = date.today()
    header.global_encoding.wkt = True  # required for point formats 6 to 10
    n = points.shape[0]
    compress = os.path.splitext(path)[1].lower() == ".laz"
    with laspy.open(path, mode="w", header=header, do_compress=compress) as writer:
        for a in range(0, n, DEFAULT_CHUNK):
            b = min(a + DEFAULT_CHUNK, n)
            rec = laspy.ScaleAwarePointRecord.zeros(b - a, header=writer.header)
            for j, axis in enumerate("XYZ"):
                rec[axis] = np.rint((points[a:b, j] - header.offsets[j]) / header.scales[j]).astype(np.int32)
            for name, values in plan.standard.items():
                rec[name] = values[a:b]
            for name, values, _ in plan.extra:
                rec[name] = values[a:b]
            writer.write_points(laspy.PackedPointRecord(rec.array, writer.header.point_format))
    with builtins.open(path, "r+b") as f:
        sync(f)


def write(geometry: Geometry, path: str) -> None:
    """Write ``geometry`` as a LAS (``.las``) or LAZ (``.laz``) file.

    A geometry read from a LAS/LAZ file is written back with everything of the file (see the
    module docstring): X, Y, Z are re-quantized with the file's scale and offset only where a
    coordinate changed (nearest integer); a moved coordinate whose integer does not fit int32 is an
    :class:`~metadeform.errors.InputError` naming the point. Changed normals (extra bytes ``nx ny
    nz``) are stored in the file's float type. Other attributes are the file's.

    Any other geometry is written as LAS 1.4, point format 6 (7 when ``red``/``green``/``blue``
    fit, 8 when ``nir`` fits):

    * an attribute named like a standard dimension of that format (``intensity``,
      ``classification``, ``gps_time``, ``return_number``, ``red``, ...) is stored in it when its
      values convert to the dimension's type without changing (the type becomes the LAS type);
    * every other numeric attribute is an extra-bytes dimension of its own type (int8 to uint64,
      float32, float64), under its name, or under ``<name>_<dtype>`` (e.g. ``intensity_float32``,
      with the name in the description) when the name is a standard dimension whose type cannot
      hold the values; an (N, k) attribute is k dimensions ``<name>_0 .. <name>_<k-1>``
      (description ``column j of k``), read back as one (N, k) attribute;
    * normals are extra bytes ``nx ny nz`` in their float type, read back as normals;
    * the offset of each axis is the floor of its minimum and the scale the finest power of ten
      from 1e-7 up at which the extent fits the int32 coordinates (1e-7 up to an extent of 214
      world units, 1e-3 up to 2 147 483): coordinates are stored within half a scale step;
    * what a LAS file cannot hold (see :func:`lost`) is an error.

    Raises
    ------
    InputError
        A moved coordinate out of the int32 range, a normal out of its float type, a LAZ target
        for a point format 9 or 10 file whose scanner channel varies (lazrs mis-encodes the
        waveform fields of such points: write LAS), non-finite points in a fresh write.
    """
    state = geometry._state if isinstance(geometry._state, _LasState) else None
    if state is not None and geometry.format == "las":
        _write_same(state, geometry, path)
    else:
        _write_fresh(geometry, path)


FORMAT = Format(
    "las",
    (".las", ".laz"),
    read,
    write,
    lost,
    open,
    "LAS/LAZ lidar point clouds, 1.0 to 1.5, every point dimension, VLR and EVLR kept (laspy, lazrs)",
)
