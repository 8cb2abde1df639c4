"""Same-format writes: a LAS/LAZ file written back from its own header, VLRs and EVLRs, with new X, Y, Z."""

from __future__ import annotations

import builtins
import contextlib
import os
import re
import shutil
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from ...errors import InputError
from .._atomic import atomic_path, sync
from .._format import DEFAULT_CHUNK
from .._geometry import Geometry
from ._header import _EXTRA_BYTES, _LASZIP, _WAVEFORM_FORMATS, _laspy, _one_line, _Probe, _Record, _wdp_path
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
    """

    def __init__(self, src: _Source, path: str):
        laspy = _laspy()
        self.src, self.path = src, path
        self.name = _target_of(path)  # for messages
        header = src.header.copy()
        eb = header.vlrs.get("ExtraBytesVlr")
        vlrs: list[Any] = []
        self.raw: list[bytes | None] = []  # per VLR written: the stored record, or None (laspy's own)
        eb_at = None
        for v in src.probe.vlrs:
            if v.key == _LASZIP:
                continue
            if v.key == _EXTRA_BYTES and src.layout.normals is not None and eb:
                eb_at = len(vlrs)
                vlrs.append(eb[0])
                self.raw.append(None)
            else:
                vlrs.append(laspy.VLR("", v.record_id, "", v.raw[54:]))
                self.raw.append(v.raw)
        header.vlrs = vlrs  # laspy makes its own extra-bytes VLR again, last: the file's takes its place
        header.vlrs.extract("ExtraBytesVlr")
        if eb_at is not None:
            header.vlrs.insert(eb_at, eb[0])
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
            self._put_vlrs(f)
            f.seek(0, os.SEEK_END)
            end = f.tell()
            wdp_at = None
            if probe.evlrs:
                for i, rec in enumerate(probe.evlrs):
                    if i == probe.wdp_evlr:
                        wdp_at = f.tell()
                    self.src.copy(f, rec)
                f.seek(_EVLR_FIELDS)
                f.write(struct.pack("<QI", end, len(probe.evlrs)))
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

    def _put_vlrs(self, f: IO[bytes]) -> None:
        """Write the stored VLRs over the ones laspy wrote in their place (same sizes)."""
        f.seek(94)
        (pos,) = struct.unpack("<H", f.read(2))
        for raw in self.raw:
            f.seek(pos + 20)
            (length,) = struct.unpack("<H", f.read(2))
            if raw is not None:
                assert len(raw) == 54 + length, "laspy wrote a VLR of another size"
                f.seek(pos)
                f.write(raw)
            pos += 54 + length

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
