"""The layout of a LAS/LAZ/COPC file (header, VLRs, EVLRs, waveform packets), checked before laspy
reads it, and the file's ``las/...`` metadata (its header fields, VLR and EVLR bytes)."""

from __future__ import annotations

import builtins
import datetime
import json
import math
import os
import struct
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO, Any, NoReturn

from ...errors import FormatError, InputError, require
from ...errors import one_line as _one_line
from ._copc_check import check_copc
from ._laz import check_laz, is_panic

_INSTALL = "pip install 'metadeform[scans]'"
#: Public header sizes by minor version (LAS 1.0 has the 1.1 layout).
_HEADER_SIZE = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375, 5: 393}
_WAVEFORM_INTERNAL = 2  # global encoding bits
_WAVEFORM_EXTERNAL = 4
_WAVEFORM_FORMATS = (4, 5, 9, 10)
#: The first LAS minor version of each point format, and each format's record size (bytes).
_MIN_MINOR = {0: 0, 1: 0, 2: 2, 3: 2, 4: 3, 5: 3, 6: 4, 7: 4, 8: 4, 9: 4, 10: 4}
_POINT_SIZE = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}
#: (user id, record id) of the VLRs that describe the point layout (extra bytes, LAZ compression)
#: and of the COPC records (the info VLR, the extents VLR, the hierarchy EVLR).
_EXTRA_BYTES = ("LASF_Spec", 4)
_LASZIP = ("laszip encoded", 22204)
_COPC_USER = "copc"
_COPC_INFO = (_COPC_USER, 1)
_COPC_HIERARCHY = (_COPC_USER, 1000)


#: The extension of COPC files (a double one: ``os.path.splitext`` gives ``.laz``).
COPC_EXTENSION = ".copc.laz"


def wants_copc(path: str | os.PathLike, format: str | None = None) -> bool:
    """Whether a write to ``path`` makes COPC: ``format`` ``"copc"``, or no ``format`` and a path
    ending in ``.copc.laz``; ``"las"``: LAS or LAZ whatever the name."""
    if format not in (None, "las", "copc"):
        raise InputError(f"format: expected 'las' or 'copc' for a LAS/LAZ file, got {format!r}")
    return format == "copc" or (format is None and os.fspath(path).lower().endswith(COPC_EXTENSION))


def _laspy() -> Any:
    return require("laspy", "metadeform.io.las", _INSTALL)


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def _library_error(exc: BaseException) -> bool:
    """Whether ``exc``, raised by laspy or lazrs on a file, is about the file (an Exception, or a
    Rust panic, which pyo3 raises as a BaseException) rather than an interrupt."""
    return isinstance(exc, Exception) or is_panic(exc)


@dataclass
class _Record:
    """One VLR or EVLR as stored: its header fields and the byte range of the whole record."""

    user_id: str
    record_id: int
    description: str
    start: int
    size: int  # header + data
    raw: bytes | None = None  # the whole record, VLRs only (EVLRs are copied from the file)

    @property
    def key(self) -> tuple[str, int]:
        return self.user_id, self.record_id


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

    @property
    def copc(self) -> bool:
        """Whether the file is a COPC file (it has the COPC info VLR)."""
        return any(v.key == _COPC_INFO for v in self.vlrs)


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
    if minor < _MIN_MINOR[fmt]:
        _fail(
            path,
            f"corrupt LAS header: point format {fmt} does not exist in LAS {major}.{minor} "
            f"(it needs LAS 1.{_MIN_MINOR[fmt]} or later)",
        )
    if point_size < _POINT_SIZE[fmt]:
        _fail(
            path,
            f"corrupt LAS header: point size {point_size} is smaller than the {_POINT_SIZE[fmt]} bytes "
            f"of point format {fmt}",
        )
    for what, at in (("system identifier", 26), ("generating software", 58)):  # char[32], ASCII
        text = head[at : at + 32]
        if not text.isascii():
            shown = text.split(b"\0", 1)[0].decode("latin-1")
            _fail(path, f"corrupt LAS header: the {what} {shown!r} holds bytes that are not ASCII")
    scales, offsets = struct.unpack_from("<3d", head, 131), struct.unpack_from("<3d", head, 155)
    for what, values in (("scale", scales), ("offset", offsets)):
        for axis, v in zip("xyz", values):
            if not math.isfinite(v) or (what == "scale" and v == 0):
                _fail(
                    path,
                    f"corrupt LAS header: {axis} {what} is {v!r} (a {what} must be finite"
                    f"{' and non-zero' if what == 'scale' else ''})",
                )
    for axis, scale, off in zip("xyz", scales, offsets):
        if abs(off) * 2.0**-52 >= abs(scale):  # float64 has 52 fraction bits
            _fail(
                path,
                f"corrupt LAS header: {axis} offset {off!r} is too large for its scale {scale!r}: one step of the "
                f"scale is below float64's resolution at the offset ({abs(off) * 2.0**-52:.3g})",
            )
    n = legacy
    wdp_start = n_evlrs = evlr_start = 0
    if minor >= 3:
        (wdp_start,) = struct.unpack_from("<Q", head, 227)
    if minor >= 4:
        evlr_start, n_evlrs, n = struct.unpack_from("<QIQ", head, 235)
        if legacy and legacy != n:
            _fail(path, f"corrupt LAS header: the legacy point count {legacy} differs from the 64-bit one {n}")
        # A legacy count of 0 beside a 64-bit one is what laspy writes for point formats 0-5: the
        # 64-bit count is the file's (LAS 1.4 section 2.4).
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
    # Point data: between the point offset and the first EVLR (or the end of the file).
    end = evlr_start if n_evlrs and offset <= evlr_start <= size else size
    chunks = None
    if not compressed:
        if minor == 3 and probe.global_encoding & _WAVEFORM_INTERNAL and offset <= wdp_start <= end:
            end = wdp_start  # LAS 1.3: the waveform packets follow the points
        span = end - offset
        have, rest = divmod(span, point_size)
        where = (
            "the first EVLR"
            if end == evlr_start and n_evlrs
            else "the waveform packets"
            if end == wdp_start
            else "the end of the file"
        )
        if have < n:
            _fail(path, f"truncated: the header declares {n} points, the file holds {have}")
        if have > n or rest:
            extra = f" and {rest} bytes" if rest else ""
            _fail(
                path,
                f"wrong point count: the header declares {n} points of {point_size} bytes, the {span} bytes "
                f"from the point offset to {where} hold {have}{extra}",
            )
    else:
        laszip = next((v.raw[54:] for v in probe.vlrs if v.key == _LASZIP), None)
        chunks = check_laz(path, f, laszip, offset, end, point_size, n, size)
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
        if pos != size:  # the EVLRs end the file (LAS 1.4 section 2.1)
            _fail(
                path,
                f"wrong length: {size - pos} bytes after the last EVLR (EVLR {n_evlrs - 1} ends at byte {pos}, the "
                f"file has {size} bytes)",
            )
    if probe.copc:
        check_copc(
            path,
            f,
            info=next(v.raw[54:] for v in probe.vlrs if v.key == _COPC_INFO),
            first=probe.vlrs[0].key == _COPC_INFO,
            version=f"{major}.{minor}",
            point_format=fmt,
            chunks=chunks,
            n=n,
            hierarchy=[(r.start + 60, r.start + r.size) for r in probe.evlrs if r.key == _COPC_HIERARCHY],
        )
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
    """What the file holds that a conversion cannot carry (its metadata aside)."""
    return ["waveform packets"] if _has_waveform(probe, path) else []


def _creation_date(raw: bytes) -> str | None:
    """The header's creation date (day of year, year) as ``YYYY-MM-DD``; None where it is not a date."""
    day, year = struct.unpack_from("<HH", raw, 90)
    try:
        return (datetime.date(year, 1, 1) + datetime.timedelta(days=day - 1)).isoformat() if day >= 1 else None
    except (ValueError, OverflowError):
        return None


def _metadata(probe: _Probe, header: Any, evlr: Callable[[_Record], bytes]) -> dict[str, bytes]:
    """The file's ``las/...`` items of :attr:`Geometry.metadata` (see :mod:`metadeform.io.las`):
    ``las/header`` (JSON), ``las/vlrs`` and ``las/evlrs`` (the records as stored; the LAZ VLR, the
    waveform packets and a COPC file's own records left out); ``evlr(record)`` gives an EVLR's bytes."""
    head = probe.header
    fields = {
        "version": f"{head[24]}.{probe.minor}",
        "point_format": probe.point_format,
        "point_size": probe.point_size,
        "scales": [float(v) for v in header.scales],
        "offsets": [float(v) for v in header.offsets],
        "guid": str(uuid.UUID(bytes_le=bytes(head[8:24]))),
        "global_encoding": probe.global_encoding,
        "file_source_id": struct.unpack_from("<H", head, 4)[0],
        "system_identifier": _c_string(head[26:58]),
        "generating_software": _c_string(head[58:90]),
        "creation_date": _creation_date(head),
    }
    out = {"las/header": json.dumps(fields).encode()}
    own = (lambda r: r.user_id == _COPC_USER) if probe.copc else (lambda r: False)
    vlrs = b"".join(v.raw for v in probe.vlrs if v.key != _LASZIP and not own(v))
    evlrs = b"".join(evlr(r) for i, r in enumerate(probe.evlrs) if i != probe.wdp_evlr and not own(r))
    if vlrs:
        out["las/vlrs"] = vlrs
    if evlrs:
        out["las/evlrs"] = evlrs
    return out


def _is_layout_vlr(v: _Record) -> bool:
    """VLRs that describe the point layout (extra bytes, LAZ compression), carried by the attributes."""
    return v.key in (_EXTRA_BYTES, _LASZIP)


def _wdp_path(path: str) -> str:
    return os.path.splitext(path)[0] + ".wdp"


def _has_waveform(probe: _Probe, path: str) -> bool:
    """Whether the points refer to waveform packets (in the file or in a ``.wdp`` beside it)."""
    return probe.point_format in _WAVEFORM_FORMATS and bool(
        probe.wdp is not None or probe.global_encoding & _WAVEFORM_EXTERNAL or os.path.exists(_wdp_path(path))
    )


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
    except BaseException as exc:  # a Rust panic in lazrs is a BaseException
        f.close()
        if not _library_error(exc):
            raise
        raise FormatError(f"{path}: corrupt LAS header: {_one_line(exc)}") from None
    return f, probe, reader


def read_header(path: str) -> Any:
    """The laspy header of a LAS/LAZ/COPC file, its VLRs and EVLRs read, after the same checks as
    a read (:func:`_probe`: laspy trusts the header's counts and offsets, and a corrupt one can
    make it loop over billions of records).

    Raises
    ------
    FormatError
        One line naming the file and what is wrong.
    """
    f, _, reader = _open_checked(path)
    try:
        f.seek(0)
        with _laspy().open(f, closefd=False) as full:
            return full.header
    except BaseException as exc:  # a Rust panic in lazrs is a BaseException
        if not _library_error(exc):
            raise
        raise FormatError(f"{path}: corrupt LAS header: {_one_line(exc)}") from None
    finally:
        reader.close()
        f.close()


def _read_points(path: str, reader: Any, n: int, probe: _Probe) -> Any:
    try:
        return reader.read_points(n)
    except BaseException as exc:  # a Rust panic in lazrs is a BaseException
        if not _library_error(exc):
            raise
        what = "LAZ compressed points" if probe.compressed else "LAS points"
        raise FormatError(f"{path}: truncated or corrupt {what}: {_one_line(exc)}") from None


def _file_copier(f: IO[bytes]) -> Callable[[IO[bytes], _Record], None]:
    """A function writing a record's bytes (an EVLR, the waveform packets) from the open file ``f``."""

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
