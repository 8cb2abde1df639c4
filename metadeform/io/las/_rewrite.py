"""Same-format writes: a LAS/LAZ file written back from its own header, VLRs and EVLRs, with new X, Y, Z."""

from __future__ import annotations

import builtins
import contextlib
import os
import shutil
import struct
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from ...errors import InputError, MetadeformWarning
from .._atomic import atomic_path, sync, target_of
from .._format import DEFAULT_CHUNK
from .._geometry import Geometry
from ._header import (
    _COPC_USER,
    _EXTRA_BYTES,
    _LASZIP,
    _WAVEFORM_FORMATS,
    _c_string,
    _laspy,
    _one_line,
    _Probe,
    _Record,
    _wdp_path,
)
from ._layout import _Layout, _patch

#: Byte ranges of the header kept from the source after laspy wrote it: the creation date and the
#: point counts (legacy fields; LAS 1.4: the 64-bit ones), which a same-format write never changes.
_KEPT_RANGES = {"date": (90, 94), "legacy counts": (107, 131), "counts": (247, 375)}
_WDP_OFFSET = 227  # "start of waveform data packet record" (LAS >= 1.3)
_EVLR_FIELDS = 235  # "start of first EVLR" (uint64) and "number of EVLRs" (uint32), LAS >= 1.4


@dataclass
class _Source:
    """What a same-format writer needs of a LAS/LAZ file (the file's laspy header, its layout)."""

    path: str
    header: Any  # laspy.LasHeader as read
    probe: _Probe
    layout: _Layout
    copy: Callable[[IO[bytes], _Record], None]  # writes a record's bytes (EVLRs, waveform packets)


class _Output:
    """A LAS/LAZ file being written from a source's header, block of points by block of points.

    Every VLR and EVLR is written byte for byte. laspy writes a VLR's user id and description as
    NUL-terminated ASCII, which is not always what the file holds: each VLR goes to laspy as a
    plain :class:`laspy.VLR` with the file's data (so of the file's size, at the file's place),
    and the stored record is written over laspy's when laspy has closed the file. The
    extra-bytes VLR stays laspy's own when the file has normals (laspy then updates its
    statistics); laspy adds its own LAZ VLR, last, for a LAZ target. The EVLRs are copied from
    the source after the points (as laspy places them) and the header pointed to them.

    A COPC source is written without its COPC records (its info VLR and hierarchy EVLR describe
    its own octree, which a LAS/LAZ copy does not have), with a warning.
    """

    def __init__(self, src: _Source, path: str):
        laspy = _laspy()
        self.src, self.path = src, path
        self.name = _target_of(path)  # for messages
        header = src.header.copy()
        if src.probe.copc:
            warnings.warn(
                f"{self.name}: written as plain LAS/LAZ, without the COPC records of {src.path} "
                f"(name the output .copc.laz to keep it COPC)",
                MetadeformWarning,
                stacklevel=4,
            )
        copc = src.probe.copc
        self.evlrs = [(i, rec) for i, rec in enumerate(src.probe.evlrs) if not (copc and rec.user_id == _COPC_USER)]
        eb = header.vlrs.get("ExtraBytesVlr")
        self.raw = give_vlrs(
            header,
            [v.raw for v in src.probe.vlrs if not (copc and v.user_id == _COPC_USER)],
            eb[0] if src.layout.normals is not None and eb else None,
        )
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
        self.writer.close()
        self.done = True
        with builtins.open(self.path, "r+b") as f:
            put_vlrs(f, self.raw)
            f.seek(0, os.SEEK_END)
            end = f.tell()
            wdp_at = None
            if probe.evlrs:
                for i, rec in self.evlrs:
                    if i == probe.wdp_evlr:
                        wdp_at = f.tell()
                    self.src.copy(f, rec)
                f.seek(_EVLR_FIELDS)
                f.write(struct.pack("<QI", end if self.evlrs else 0, len(self.evlrs)))
            if probe.wdp is not None and probe.wdp_evlr is None:  # LAS 1.3: after the points
                f.seek(0, os.SEEK_END)
                wdp_at = f.tell()
                self.src.copy(f, probe.wdp)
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


def give_vlrs(header: Any, records: list[bytes], eb: Any = None, exact: bool = True) -> list[bytes | None]:
    """Give laspy's ``header`` the VLRs ``records`` (whole records, as stored; a LAZ VLR among them
    is left out, laspy adds its own), and return, per VLR laspy will write, the record to write over
    it when the file is closed (:func:`put_vlrs`), or None for laspy's own.

    Each record goes to laspy as a plain :class:`laspy.VLR` with the record's data (the stored
    size, at the stored place); laspy writes ids and descriptions as NUL-terminated ASCII, which
    is not always what a file holds. ``eb``: a laspy extra-bytes VLR to write in place of the
    stored one (laspy keeps its statistics). ``exact=False``: the stored extra-bytes VLR is left
    out, laspy's own (made from the point format's extra dimensions) is written, last.
    """
    laspy = _laspy()
    vlrs: list[Any] = []
    raws: list[bytes | None] = []
    eb_at = None
    for raw in records:
        user, rid = _c_string(raw[2:18]), struct.unpack_from("<H", raw, 18)[0]
        if (user, rid) == _LASZIP:
            continue
        if (user, rid) == _EXTRA_BYTES and (eb is not None or not exact):
            if eb is not None:
                eb_at = len(vlrs)
                vlrs.append(eb)
                raws.append(None)
            continue
        vlrs.append(laspy.VLR("", rid, "", raw[54:]))
        raws.append(raw)
    header.vlrs = vlrs  # laspy makes its own extra-bytes VLR again, last
    if exact:
        header.vlrs.extract("ExtraBytesVlr")
        if eb_at is not None:
            header.vlrs.insert(eb_at, eb)
    else:
        raws += [None] * (len(header.vlrs) - len(raws))
    return raws


def put_vlrs(f: IO[bytes], raws: list[bytes | None]) -> None:
    """Write the stored VLRs over the ones laspy wrote in their place (see :func:`give_vlrs`)."""
    f.seek(94)
    (pos,) = struct.unpack("<H", f.read(2))
    for raw in raws:
        f.seek(pos + 20)
        (length,) = struct.unpack("<H", f.read(2))
        if raw is not None:
            assert len(raw) == 54 + length, "laspy wrote a VLR of another size"
            f.seek(pos)
            f.write(raw)
        pos += 54 + length


def _copy_wdp(source: str, target: str) -> None:
    """Copy the external waveform packets (``<source>.wdp``) beside the target."""
    src, dst = _wdp_path(source), _wdp_path(target)
    if not os.path.exists(src) or os.path.realpath(src) == os.path.realpath(dst):
        return
    with atomic_path(dst, suffix=".wdp") as tmp:
        shutil.copyfile(src, tmp)


def _target_of(path: str) -> str:
    """The final target of a write: the file a temporary name of :func:`metadeform.io.atomic_path`
    stands for, or the path itself (for messages)."""
    return target_of(path) or path


@dataclass(frozen=True)
class _LasState:
    src: _Source
    array: np.ndarray  # the point records as read (raw X, Y, Z)
    blobs: dict  # record start -> its bytes (EVLRs, waveform packets)


def _write_same(state: _LasState, geometry: Geometry, path: str, output: Callable[..., Any] | None = None) -> None:
    """Write a geometry read from a LAS/LAZ file back (``output``: the class of the file written,
    :class:`_Output` by default, the COPC one for a COPC target)."""
    n = state.array.shape[0]
    if len(geometry) != n:
        raise InputError(f"geometry.points: expected {n} rows (the points of {state.src.path}), got {len(geometry)}")
    normals = geometry.normals
    out = (output or _Output)(state.src, path)
    try:
        for a in range(0, max(n, 1), DEFAULT_CHUNK):
            b = min(a + DEFAULT_CHUNK, n)
            out.write(state.array[a:b], geometry.points[a:b], None if normals is None else normals[a:b])
        out.finish()
    finally:
        out.abandon()
    if state.src.probe.point_format in _WAVEFORM_FORMATS:
        _copy_wdp(state.src.path, _target_of(path))
