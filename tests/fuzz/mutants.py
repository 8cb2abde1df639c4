"""Mutants of the seed files: what a broken disk, a cut download or a careless tool makes of them.

:func:`make_mutants` gives ``n`` mutants of a format's seeds, the same ones for the same ``rng``:
first the structural ones (up to half of ``n``, sampled when there are more), then random ones.

* structural: a cut at every boundary of the file's structure and one byte either side (end of the
  header, of each VLR/EVLR, element, LAZ chunk, E57 page, zip member; the middle of a record) and
  every header field edited to values that no longer fit the bytes (PLY element counts and types,
  LAS point counts, offsets, sizes, scales, LAZ chunk tables, COPC hierarchy entries, PCD POINTS,
  WIDTH, HEIGHT, SIZE, TYPE and DATA, E57 ``recordCount``, poses and prototypes with the page
  checksums made right again, npy shapes and dtypes, npz members, OBJ/OFF indices, STL counts);
* random: byte flips (more of them in the header), deletions and insertions (one byte deleted in a
  LAZ chunk is the case that made lazrs allocate 32 GB), cuts at random offsets, bytes appended or
  overwritten, spans duplicated, numbers of text files replaced by edge values (0, -1, nan, inf,
  1e309, 10^12, words), E57 pages flipped with their checksums fixed.

Each :class:`Mutant` says in words what was done (offsets named by the structure they fall in), so
that a failure can be read without the harness.
"""

from __future__ import annotations

import io
import re
import struct
import warnings
import zipfile
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .seeds import Seed
from .strict import _ply_header, crc32c, e57_logical, e57_xml, las_layout, npy_layout

TEXT_FORMATS = {"ply-ascii", "pcd-ascii", "obj", "off", "xyz"}


@dataclass
class Mutant:
    fmt: str
    seed: str
    family: str  # cut, edit, flip, delete, insert, append, overwrite, duplicate, token, page
    desc: str
    data: bytes


@dataclass
class Anatomy:
    """What :func:`make_mutants` knows of a seed: labelled offsets, header edits (label, bytes)
    and where the header ends."""

    marks: list
    edits: list
    header_end: int

    def where(self, offset: int) -> str:
        """``offset`` named by the last mark at or before it."""
        marks = sorted(self.marks)
        k = bisect_right([m[0] for m in marks], offset) - 1
        if k < 0:
            return f"{offset}"
        at, label = marks[k]
        return f"{offset} ({label})" if at == offset else f"{offset} ({label} + {offset - at})"


def _counts(n: int) -> list:
    """Edge values of a declared count ``n``."""
    out = [n - 1, n + 1, 0, 2 * n, 10**12, 2**31, 2**64]
    return [v for v in dict.fromkeys(out) if v >= 0 and v != n]


def _sub(data: bytes, start: int, end: int, new: bytes) -> bytes:
    return data[:start] + new + data[end:]


def _pack(data: bytes, fmt: str, at: int, value) -> bytes:
    b = bytearray(data)
    try:
        struct.pack_into(fmt, b, at, value)
    except struct.error:
        return data
    return bytes(b)


# ----------------------------------------------------------------------------------------- PLY


def _ply(seed: Seed) -> Anatomy:
    data = seed.data
    fmt, elements, at = _ply_header(data)
    header = data[:at].decode()
    marks = [(at, "end of header")]
    edits: list = []
    # the elements' byte ranges, record by record
    e = "<" if fmt == "binary_little_endian" else ">"
    nverts = next(n for name, n, _ in elements if name == "vertex")
    first_face = None
    if fmt == "ascii":
        lines = data[at:].split(b"\n")
        offs = np.concatenate([[0], np.cumsum([len(ln) + 1 for ln in lines])]) + at
        li = 0
        for name, n, _ in elements:
            start, end = int(offs[li]), int(offs[li + n]) - 1
            mid = int(offs[li + n // 2])
            marks += [(start + max(1, (int(offs[li + 1]) - start) // 2), f"middle of the first {name} record")]
            marks += [(mid, f"start of {name} record {n // 2}"), (end, f"end of element {name}")]
            marks += [(mid + len(lines[li + n // 2]) // 2, f"middle of {name} record {n // 2}")]
            if name == "face":
                first_face = li
            li += n
    else:
        pos = at
        for name, n, props in elements:
            start = pos
            rec_starts = []
            for _ in range(n):
                rec_starts.append(pos)
                for _pname, ctype, itype in props:
                    if itype is None:
                        pos += np.dtype(ctype).itemsize
                    else:
                        c = np.dtype(e + ctype)
                        cnt = int(np.frombuffer(data, c, 1, pos)[0])
                        pos += c.itemsize + cnt * np.dtype(itype).itemsize
            rec_starts.append(pos)
            marks += [(start + max(1, (rec_starts[1] - start) // 2), f"middle of the first {name} record")]
            marks += [(rec_starts[n // 2], f"start of {name} record {n // 2}"), (pos, f"end of element {name}")]
            if name == "face":
                first_face = start
    # header edits
    for name, n, _ in elements:
        line = f"element {name} {n}\n"
        for v in [*_counts(n), "-1", "x", "1e3"]:
            edits.append((f"header: element {name} {n} -> {v}", header.replace(line, f"element {name} {v}\n")))
        edits.append((f"header: element {name} renamed", header.replace(line, f"element {name}X {n}\n")))
    for other in ("ascii", "binary_little_endian", "binary_big_endian"):
        if other != fmt:
            edits.append(
                (f"header: format {fmt} -> {other}", header.replace(f"format {fmt} 1.0", f"format {other} 1.0"))
            )
    swaps = [
        ("property float x\n", "property double x\n"),
        ("property float x\n", "property uchar x\n"),
        ("property uchar red\n", "property int red\n"),
        ("property list uchar int vertex_indices\n", "property list int int vertex_indices\n"),
        ("property list uchar int vertex_indices\n", "property list uchar short vertex_indices\n"),
        ("property list uchar int vertex_indices\n", "property list uchar float vertex_indices\n"),
        ("property list uchar int vertex_indices\n", "property list float int vertex_indices\n"),
        ("property int label\n", ""),
        ("property int label\n", "property int label\nproperty int label2\n"),
        ("property int flags\n", ""),
        ("end_header\n", "end_headers\n"),
        ("format ", "formats "),
        ("ply\n", "plyx\n"),
        ("element edge 30\nproperty int vertex1\nproperty int vertex2\n", ""),
        ("element vertex", "comment inserted\nelement vertex"),
    ]
    for old, new in swaps:
        if old in header:
            edits.append((f"header: {old.strip()!r} -> {new.strip()!r}", header.replace(old, new, 1)))
    edits = [(label, h.encode() + data[at:]) for label, h in edits if h != header]
    # face lists: length and indices
    if first_face is not None and fmt == "ascii":
        lines = data[at:].split(b"\n")
        w = lines[first_face].split()
        for k, v in [
            (0, b"0"),
            (0, b"2"),
            (0, b"4"),
            (0, b"255"),
            (1, str(nverts).encode()),
            (1, b"-1"),
            (2, b"1.5"),
            (1, b"x"),
        ]:
            new = list(w)
            new[k] = v
            edited = lines[:first_face] + [b" ".join(new)] + lines[first_face + 1 :]
            edits.append(
                (
                    f"first face record {b' '.join(w).decode()!r} -> {b' '.join(new).decode()!r}",
                    data[:at] + b"\n".join(edited),
                )
            )
    elif first_face is not None:
        for v in (0, 2, 4, 255):
            edits.append((f"first face's list length -> {v}", _pack(data, "B", first_face, v)))
        for v in (nverts, -1, 2**31 - 1):
            edits.append((f"first face's first index -> {v}", _pack(data, e + "i", first_face + 1, v)))
    if fmt == "ascii":
        lines = data[at:].split(b"\n")
        vfirst = sum(n for name, n, _ in elements[: [x[0] for x in elements].index("vertex")])
        w = lines[vfirst].split()
        for v in (b"nan", b"abc", b"1e39", b"0x10"):
            edited = lines[:vfirst] + [b" ".join([v, *w[1:]])] + lines[vfirst + 1 :]
            edits.append((f"first vertex's x -> {v.decode()}", data[:at] + b"\n".join(edited)))
    return Anatomy(marks, edits, at)


# ------------------------------------------------------------------------------ LAS, LAZ, COPC


def _las(seed: Seed) -> Anatomy:
    data = seed.data
    d = las_layout(data)
    n, hs, off, rl = d["count"], d["header_size"], d["offset"], d["record_length"]
    marks = [(4, "after the signature"), (hs, "end of the header"), (off, "start of the point data")]
    edits: list = []
    at = hs
    vlrs = []
    for k in range(d["n_vlrs"]):
        (size,) = struct.unpack_from("<H", data, at + 20)
        user, rid = data[at + 2 : at + 18].rstrip(b"\0"), struct.unpack_from("<H", data, at + 18)[0]
        vlrs.append((at, size, user, rid))
        marks += [(at + 54, f"end of VLR {k} header"), (at + 54 + size // 2, f"middle of VLR {k}")]
        at += 54 + size
    end = d["evlr_start"] if d["n_evlrs"] else len(data)
    compressed = d["compressed"]
    if not compressed:
        marks += [(off + rl // 2, "middle of the first record"), (off + rl * (n // 2) + 3, "inside the middle record")]
        marks += [(end - rl // 2, "middle of the last record"), (end, "end of the point records")]
    else:
        marks += [(off + 8, "after the chunk table offset")]
        (table,) = struct.unpack_from("<q", data, off)
        marks += [(table, "start of the chunk table"), (table + 8, "after the chunk table's header")]
        marks += list(seed.marks)
    if d["n_evlrs"]:
        at = d["evlr_start"]
        for k in range(d["n_evlrs"]):
            (size,) = struct.unpack_from("<Q", data, at + 20)
            marks += [(at + 60, f"end of EVLR {k} header"), (at + 60 + size // 2, f"middle of EVLR {k}")]
            edits += [
                (f"EVLR {k} record length {size} -> {v}", _pack(data, "<Q", at + 20, v))
                for v in (size + 1, size - 1, 2**63)
            ]
            at += 60 + size
    marks += [(len(data) - 1, "one byte before the end")]

    def field(label, fmt, pos, values):
        (old,) = struct.unpack_from(fmt, data, pos)
        for v in values:
            if v != old:
                edits.append((f"header {label} {old} -> {v}", _pack(data, fmt, pos, v)))

    edits.append(("signature LASF -> LASG", _sub(data, 0, 4, b"LASG")))
    field("version minor", "B", 25, [2 if d["minor"] == 4 else 4, 9])
    field("header size", "<H", 94, [hs - 1, hs + 1, hs + 2, 0, 65535])
    field("offset to point data", "<I", 96, [off - 1, off + 1, off - rl, off + rl, 0, len(data) + 10, 2**32 - 1])
    field("number of VLRs", "<I", 100, [d["n_vlrs"] + 1, max(d["n_vlrs"] - 1, 0), 0, 2**31])
    pf = data[104]
    field("point format byte", "B", 104, [pf ^ 1, (pf & 0x80) | 10, (pf & 0x80) | 11, pf ^ 0x80])
    field("record length", "<H", 105, [rl - 1, rl + 1, 0, rl + 100])
    field("legacy point count", "<I", 107, [d["legacy_count"] + 1, max(d["legacy_count"] - 1, 0), 0, 2**32 - 1])
    if d["minor"] >= 4:
        field("64-bit point count", "<Q", 247, [n + 1, n - 1, 0, 1000, 2**63, n * 50])
        field("start of first EVLR", "<Q", 235, [d["evlr_start"] + 1, d["evlr_start"] - 1, 0, len(data) + 100, 2**63])
        field("number of EVLRs", "<I", 243, [d["n_evlrs"] + 1, 0, 2**31])
    for axis, k in (("x", 0), ("y", 1), ("z", 2)):
        values = [float("inf"), float("nan"), 0.0, 1e-300, 1e300] if axis == "x" else [float("nan"), 0.0]
        field(f"{axis} scale", "<d", 131 + 8 * k, values)
    field("x offset", "<d", 155, [float("inf"), float("nan"), 1e308])
    field("min x", "<d", 187, [float("nan")])
    if vlrs:
        vat, size, _, _ = vlrs[0]
        field("VLR 0 record length", "<H", vat + 20, [size + 1, size - 1, 65535])
    if compressed:
        (table,) = struct.unpack_from("<q", data, off)
        field("chunk table offset", "<q", off, [0, -1, table + 1, table - 1, len(data) + 100, off + 8, 2**62])
        field("chunk table version", "<I", table, [1])
        (nch,) = struct.unpack_from("<I", data, table + 4)
        field("chunk table: number of chunks", "<I", table + 4, [nch + 1, nch - 1, 0, 2**31])
        lz = next(v for v in vlrs if v[2] == b"laszip encoded")
        body = lz[0] + 54
        (chunk,) = struct.unpack_from("<I", data, body + 12)
        field("laszip chunk size", "<I", body + 12, [0, 1, 2**31, chunk + 1, chunk - 1])
        field("laszip compressor", "<H", body, [0, 3, 9])
        (items,) = struct.unpack_from("<H", data, body + 32)
        field("laszip number of items", "<H", body + 32, [items + 1, items - 1, 0])
        field("laszip first item size", "<H", body + 36, [0, 1, 255])
        for at, label in seed.marks:  # inside a chunk: one byte gone, one byte more
            if "middle" in label:
                edits.append((f"one byte deleted at {at} ({label})", data[:at] + data[at + 1 :]))
                edits.append((f"one byte inserted at {at} ({label})", data[:at] + b"\x5a" + data[at:]))
                edits.append((f"8 bytes zeroed at {at} ({label})", _sub(data, at, at + 8, bytes(8))))
    if seed.fmt == "copc":
        copc_at = next(v for v in vlrs if v[2] == b"copc" and v[3] == 1)[0] + 54
        for name, pos, values in [
            ("center x", 0, [float("nan"), 1e300]),
            ("halfsize", 24, [0.0, -1.0, float("nan")]),
            ("spacing", 32, [0.0, float("inf")]),
        ]:
            field(f"COPC info {name}", "<d", copc_at + pos, values)
        (hoff, hsize) = struct.unpack_from("<QQ", data, copc_at + 40)
        field("COPC root hierarchy offset", "<Q", copc_at + 40, [hoff + 1, hoff - 32, 0, len(data) + 100])
        field("COPC root hierarchy size", "<Q", copc_at + 48, [hsize + 32, hsize - 32, 0, 2**40])
        marks += [(hoff, "start of the COPC hierarchy"), (hoff + 16, "inside the first hierarchy entry")]
        for k in (0, hsize // 32 - 1):
            e = hoff + 32 * k
            field(f"hierarchy entry {k} depth", "<i", e, [7, -1])
            field(f"hierarchy entry {k} offset", "<Q", e + 16, [0, 1, len(data) + 100])
            (bsize, count) = struct.unpack_from("<ii", data, e + 24)
            field(f"hierarchy entry {k} byte size", "<i", e + 24, [bsize + 1, bsize - 1, 0, -1, 2**31 - 1])
            field(f"hierarchy entry {k} point count", "<i", e + 28, [count + 1, count - 1, 0, -1, 2**31 - 1])
    return Anatomy(marks, edits, off + (8 if compressed else 0))


# ----------------------------------------------------------------------------------------- PCD


def _pcd(seed: Seed) -> Anatomy:
    data = seed.data
    at = data.index(b"DATA ")
    at = data.index(b"\n", at) + 1
    header = data[:at].decode()
    marks = [(at, "end of header")]
    for m in re.finditer(r"\n", header):
        marks.append((m.end(), f"end of header line {header[: m.start()].count(chr(10)) + 1}"))
    body = data[at:]
    n = int(re.search(r"POINTS (\d+)", header).group(1))
    w = int(re.search(r"WIDTH (\d+)", header).group(1))
    binary = "DATA binary" in header
    if binary:
        row = len(body) // n
        marks += [(at + row // 2, "middle of the first record"), (at + row * (n // 2) + 5, "inside the middle record")]
        marks += [(len(data) - row // 2, "middle of the last record")]
    else:
        offs = np.cumsum([len(x) + 1 for x in body.split(b"\n")]) + at
        marks += [
            (at + (int(offs[0]) - at) // 2, "middle of the first line"),
            (int(offs[n // 2]), f"end of line {n // 2}"),
        ]
        marks += [(int(offs[n // 2]) + 7, f"inside line {n // 2 + 1}"), (len(data) - 3, "inside the last line")]
    marks += [(len(data) - 1, "one byte before the end")]
    edits = []

    def sub(old, new):
        if old in header:
            edits.append((f"header: {old.strip()!r} -> {new.strip()!r}", (header.replace(old, new, 1)).encode() + body))

    for v in [*_counts(n), -1, "x"]:
        sub(f"POINTS {n}\n", f"POINTS {v}\n")
    for v in (w - 1, w + 1, 0):
        sub(f"WIDTH {w}\n", f"WIDTH {v}\n")
    for v in (0, 2, 10**12):
        sub(re.search(r"HEIGHT \d+\n", header).group(0), f"HEIGHT {v}\n")
    sub("SIZE 4 4 4 4 4\n", "SIZE 8 4 4 4 4\n")
    sub("SIZE 4 4 4 4 4\n", "SIZE 4 4 4 4 2\n")
    sub("SIZE 4 4 4 4 4\n", "SIZE 4 4 4 4\n")
    sub("TYPE F F F F U\n", "TYPE U F F F U\n")
    sub("TYPE F F F F U\n", "TYPE F F F F F\n")
    sub("TYPE F F F F U\n", "TYPE F F F F X\n")
    sub("COUNT 1 1 1 1 1\n", "COUNT 2 1 1 1 1\n")
    sub("COUNT 1 1 1 1 1\n", "COUNT 1 1 1 1 0\n")
    for enc in ("ascii", "binary", "binary_compressed", "foo"):
        sub(re.search(r"DATA \w+\n", header).group(0), f"DATA {enc}\n")
    sub("FIELDS x y z intensity label\n", "FIELDS x y z intensity\n")
    sub("FIELDS x y z intensity label\n", "FIELDS x y z intensity label extra\n")
    sub("FIELDS x y z intensity label\n", "FIELDS y z intensity label w\n")
    sub("VIEWPOINT 0 0 0 1 0 0 0\n", "VIEWPOINT 0 0 0 1 0 0\n")
    sub("VIEWPOINT 0 0 0 1 0 0 0\n", "VIEWPOINT nan 0 0 1 0 0 0\n")
    sub("VERSION 0.7\n", "VERSION .5\n")
    for line in header.split("\n")[1:-1]:
        sub(line + "\n", "")
    if not binary:
        first = body.split(b"\n", 1)[0].split()
        for k, v in [(0, b"abc"), (0, b"nan"), (0, b"1e99"), (4, b"-1"), (4, b"4294967296"), (4, b"1.5")]:
            new = list(first)
            new[k] = v
            edits.append(
                (f"first line value {k} -> {v.decode()}", data[:at] + b" ".join(new) + body[body.index(b"\n") :])
            )
        edits.append(("a line with one value more", data[:at] + b" ".join(first) + b" 7" + body[body.index(b"\n") :]))
        edits.append(("a line with one value less", data[:at] + b" ".join(first[:-1]) + body[body.index(b"\n") :]))
    else:
        edits.append(("first x -> NaN bytes", _pack(data, "<f", at, float("nan"))))
    return Anatomy(marks, edits, at)


# ----------------------------------------------------------------------------------------- E57


def e57_pages(logical: bytes) -> bytes:
    """Physical E57 bytes (1024-byte pages, CRC-32C of each page's 1020 bytes, big-endian) of a
    logical byte stream, zero-padded to whole pages."""
    logical = logical + bytes(-len(logical) % 1020)
    out = bytearray()
    for i in range(0, len(logical), 1020):
        page = logical[i : i + 1020]
        out += page + crc32c(page).to_bytes(4, "big")
    return bytes(out)


def e57_with_xml(data: bytes, xml: bytes) -> bytes:
    """``data`` with its XML section (the file's last) replaced, header and checksums made right."""
    lo, _ = e57_xml(data)
    logical = bytearray(e57_logical(data)[:lo] + xml)
    pages = -(-len(logical) // 1020)
    struct.pack_into("<Q", logical, 16, pages * 1024)  # filePhysicalLength
    struct.pack_into("<Q", logical, 32, len(xml))  # xmlLogicalLength
    return e57_pages(bytes(logical))


def e57_fixed(data: bytes, edit: Callable[[bytearray], None]) -> bytes:
    """``data`` with its logical bytes edited in place and every page checksum recomputed."""
    logical = bytearray(e57_logical(data))
    edit(logical)
    return e57_pages(bytes(logical))


def _nth(pattern: str, text: str, k: int):
    ms = list(re.finditer(pattern, text, re.S))
    return ms[k] if k < len(ms) else None


def _e57(seed: Seed) -> Anatomy:
    data = seed.data
    _, _, _, xoff, xlen, _ = struct.unpack_from("<IIQQQQ", data, 8)
    marks = [(48, "end of the E57 header"), (xoff, "start of the XML"), (xoff + 400, "inside the XML")]
    marks += [(p, f"start of page {p // 1024}") for p in range(1024, len(data), 1024)]
    marks += [(1020, "checksum of page 0"), (len(data) - 1, "one byte before the end")]
    _, xml_b = e57_xml(data)
    xml = xml_b.decode()
    edits = []

    def x(label, new_xml):
        if new_xml != xml:
            edits.append((label + " (checksums fixed)", e57_with_xml(data, new_xml.encode())))

    scans = len(re.findall(r'recordCount="', xml))
    for k in range(scans):
        m = _nth(r'recordCount="(\d+)"', xml, k)
        n = int(m.group(1))
        for v in [n - 1, n + 1, 0, 10**12, "x", "-5", ""]:
            x(f"scan {k} recordCount {n} -> {v!r}", xml[: m.start(1)] + str(v) + xml[m.end(1) :])
        m = _nth(r'fileOffset="(\d+)"', xml, k)
        fo = int(m.group(1))
        for v in [fo + 1, 0, 10**9]:
            x(f"scan {k} fileOffset {fo} -> {v}", xml[: m.start(1)] + str(v) + xml[m.end(1) :])
        rot = _nth(r'<rotation type="Structure">.*?</rotation>', xml, k)
        if rot:
            block = rot.group(0)
            for v in ("nan", "0", "2"):
                w = re.sub(r'<w type="Float"(/>|>[^<]*</w>)', f'<w type="Float">{v}</w>', block)
                x(f"scan {k} pose rotation w -> {v}", xml[: rot.start()] + w + xml[rot.end() :])
            zero = re.sub(r'<([wxyz]) type="Float"(/>|>[^<]*</\1>)', r'<\1 type="Float">0</\1>', block)
            x(f"scan {k} pose rotation -> zero quaternion", xml[: rot.start()] + zero + xml[rot.end() :])
        tr = _nth(r'<translation type="Structure">.*?</translation>', xml, k)
        if tr:
            for v in ("inf", "nan", "1e308"):
                t = re.sub(r'<x type="Float"(/>|>[^<]*</x>)', f'<x type="Float">{v}</x>', tr.group(0), count=1)
                x(f"scan {k} pose translation x -> {v}", xml[: tr.start()] + t + xml[tr.end() :])
        proto = _nth(r'<cartesianX type="Float" precision="single"', xml, k)
        if proto:
            x(
                f"scan {k} cartesianX precision single -> double",
                xml[: proto.start()] + proto.group(0).replace("single", "double") + xml[proto.end() :],
            )
        inten = _nth(r'<intensity type="Float" precision="single"', xml, k)
        if inten:
            x(
                f"scan {k} intensity Float -> Integer",
                xml[: inten.start()] + '<intensity type="Integer"' + xml[inten.end() :],
            )
        b = _nth(r"<xMinimum type=\"Float\">[^<]*</xMinimum>", xml, k)
        if b:
            x(
                f"scan {k} cartesianBounds xMinimum -> nan",
                xml[: b.start()] + '<xMinimum type="Float">nan</xMinimum>' + xml[b.end() :],
            )
    x("XML: data3D renamed", xml.replace("<data3D ", "<dataThreeD ", 1).replace("</data3D>", "</dataThreeD>", 1))
    x("XML: cut after 80% of its text", xml[: len(xml) * 4 // 5])
    x("XML: a stray '<'", xml.replace("<points ", "< points ", 1))

    def header(label, pos, fmt, values):
        (old,) = struct.unpack_from(fmt, data, pos)
        for v in values:
            edits.append(
                (
                    f"E57 header {label} {old} -> {v} (checksums fixed)",
                    e57_fixed(data, lambda b, v=v: struct.pack_into(fmt, b, pos, v)),
                )
            )

    header("filePhysicalLength", 16, "<Q", [len(data) + 1024, len(data) - 1024, 0])
    header("xmlPhysicalOffset", 24, "<Q", [xoff + 1, 0, len(data) + 10])
    header("xmlLogicalLength", 32, "<Q", [xlen + 1, xlen - 100, 0, 2**40])
    header("pageSize", 40, "<Q", [512, 0])
    header("versionMajor", 8, "<I", [2])
    edits.append(("page 1's checksum zeroed", _sub(data, 2044, 2048, bytes(4))))
    return Anatomy(marks, edits, 48)


# -------------------------------------------------------------------------------- npy and npz


def npy_with_header(data: bytes, text: str) -> bytes:
    """An .npy file (version 1) with the header text ``text`` over the data of ``data``."""
    _, at = npy_layout(data)
    h = text.encode("latin1")
    pad = -(10 + len(h) + 1) % 64
    h = h + b" " * pad + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h + data[at:]


def _npy_edits(data: bytes) -> list:
    h, _at = npy_layout(data)
    n = h["shape"][0]
    d, f = h["descr"], h["fortran_order"]

    def hdr(descr=d, fortran=f, shape=h["shape"]):
        return f"{{'descr': {descr!r}, 'fortran_order': {fortran}, 'shape': {shape!r}, }}"

    out = []
    for s in [
        (n - 1, 3),
        (n + 1, 3),
        (0, 3),
        (10**12, 3),
        (n, 2),
        (n, 4),
        (n * 3,),
        (n, 3, 1),
        (3, n),
        (-1, 3),
        (2**62, 2**62),
    ]:
        out.append((f"npy shape {h['shape']} -> {s}", npy_with_header(data, hdr(shape=s))))
    alt = "<f4" if d == "<f8" else "<f8"
    for dt in (alt, ">" + d[1:], "<i8", "|O", "<c16", "garbage", "<U4"):
        out.append((f"npy dtype {d} -> {dt}", npy_with_header(data, hdr(descr=dt))))
    out.append(("npy fortran_order -> True", npy_with_header(data, hdr(fortran=True))))
    out.append(("npy header without its closing brace", npy_with_header(data, hdr().replace("}", ""))))
    out.append(("npy header: an unknown key", npy_with_header(data, hdr().replace("}", "'extra': 1, }"))))
    (hl,) = struct.unpack_from("<H", data, 8)
    for v in (hl - 1, hl + 1, 0, 65535):
        out.append((f"npy header length {hl} -> {v}", _pack(data, "<H", 8, v)))
    out.append(("npy version 1 -> 2", _sub(data, 6, 7, b"\x02")))
    out.append(("npy version 1 -> 9", _sub(data, 6, 7, b"\x09")))
    out.append(("npy magic broken", _sub(data, 1, 6, b"NUMPX")))
    return out


def _npy(seed: Seed) -> Anatomy:
    h, at = npy_layout(seed.data)
    marks = [
        (6, "after the magic"),
        (10, "after the header length"),
        (at - 1, "inside the header"),
        (at, "end of the header"),
    ]
    item = np.dtype(h["descr"]).itemsize
    marks += [(at + item + 1, "inside the first point"), (at + (len(seed.data) - at) // 2, "middle of the data")]
    marks += [(len(seed.data) - 1, "one byte before the end")]
    return Anatomy(marks, _npy_edits(seed.data), at)


def _zip(members: list) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings(), zipfile.ZipFile(buf, "w") as z:
        warnings.simplefilter("ignore")  # a member twice is what some mutants are
        for name, data, method in members:
            z.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data, compress_type=method)
    return buf.getvalue()


def _npz(seed: Seed) -> Anatomy:
    data = seed.data
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        infos = z.infolist()
        members = [(i.filename, z.read(i), i.compress_type) for i in infos]
    marks = list(seed.marks)
    eocd = data.rindex(b"PK\x05\x06")
    (cd_size, cd_off) = struct.unpack_from("<II", data, eocd + 12)
    marks += [(cd_off, "start of the central directory"), (eocd, "end-of-central-directory record")]
    marks += [(i.header_offset + 30 + len(i.filename) + 5, f"inside member {i.filename}") for i in infos]
    marks += [(len(data) - 1, "one byte before the end")]
    edits = []
    p = {m[0]: m[1] for m in members}
    method = members[0][2]

    def rebuilt(label, new):
        edits.append((label + " (a valid zip)", _zip(new)))

    for label, npy in _npy_edits(p["points.npy"])[:11] + _npy_edits(p["points.npy"])[11:14]:
        rebuilt(f"points.npy: {label}", [(nm, npy if nm == "points.npy" else d, m) for nm, d, m in members])
    n = np.load(io.BytesIO(p["points.npy"])).shape[0]

    def arr(a):
        b = io.BytesIO()
        np.save(b, a)
        return b.getvalue()

    nrm = np.load(io.BytesIO(p["normals.npy"]))
    rebuilt("normals.npy one row short", [(nm, arr(nrm[:-1]) if nm == "normals.npy" else d, m) for nm, d, m in members])
    inten = np.load(io.BytesIO(p["attributes/intensity.npy"]))
    rebuilt(
        "attributes/intensity.npy one row more",
        [(nm, arr(np.append(inten, inten[:1])) if nm == "attributes/intensity.npy" else d, m) for nm, d, m in members],
    )
    rebuilt("points.npy dropped", [mm for mm in members if mm[0] != "points.npy"])
    rebuilt(
        "points.npy renamed Points.npy", [("Points.npy" if nm == "points.npy" else nm, d, m) for nm, d, m in members]
    )
    faces = np.arange(30, dtype=np.int32).reshape(10, 3)
    rebuilt("faces.npy added, an index = n", members + [("faces.npy", arr(np.where(faces == 7, n, faces)), method)])
    rebuilt("faces.npy added, an index = -1", members + [("faces.npy", arr(np.where(faces == 7, -1, faces)), method)])
    rebuilt("faces.npy added as float", members + [("faces.npy", arr(faces.astype(float)), method)])
    rebuilt("points.npy twice", members + [("points.npy", p["points.npy"], method)])
    rebuilt("a text member added", members + [("readme.txt", b"not an array\n", method)])
    rebuilt(
        "points.npy as an object array",
        [(nm, arr(np.array([None] * 3, dtype=object)) if nm == "points.npy" else d, m) for nm, d, m in members],
    )
    edits.append(("central directory offset + 1", _pack(data, "<I", eocd + 16, cd_off + 1)))
    edits.append(("central directory: number of entries 0", _pack(data, "<H", eocd + 10, 0)))
    edits.append(("central directory size - 1", _pack(data, "<I", eocd + 12, cd_size - 1)))
    first = infos[0]
    edits.append(("first member's compression method -> 99", _pack(data, "<H", first.header_offset + 8, 99)))
    edits.append(
        ("first member's compressed size - 10", _pack(data, "<I", first.header_offset + 18, first.compress_size - 10))
    )
    edits.append(("first member's CRC flipped", _pack(data, "<I", first.header_offset + 14, first.CRC ^ 1)))
    return Anatomy(marks, edits, infos[0].header_offset + 30 + 128)


# -------------------------------------------------------------------------------- text formats


def _line_marks(data: bytes, picks: dict) -> list:
    """Marks at the start, middle and end of the lines named in ``picks`` (index -> label)."""
    lines = data.split(b"\n")
    offs = np.concatenate([[0], np.cumsum([len(x) + 1 for x in lines])])
    out = []
    for i, label in picks.items():
        if 0 <= i < len(lines):
            s, e = int(offs[i]), int(offs[i]) + len(lines[i])
            out += [
                (s, f"start of {label}"),
                (s + max(1, len(lines[i]) // 2), f"middle of {label}"),
                (e, f"end of {label}"),
            ]
    return out


def _replace_line(data: bytes, i: int, new: bytes) -> bytes:
    lines = data.split(b"\n")
    lines[i] = new
    return b"\n".join(lines)


def _insert_line(data: bytes, i: int, new: bytes) -> bytes:
    lines = data.split(b"\n")
    return b"\n".join(lines[:i] + [new] + lines[i:])


def _lines_of(data: bytes, prefix: bytes) -> list:
    return [i for i, ln in enumerate(data.split(b"\n")) if ln.startswith(prefix)]


def _obj(seed: Seed) -> Anatomy:
    data = seed.data
    v, vn, f = _lines_of(data, b"v "), _lines_of(data, b"vn "), _lines_of(data, b"f ")
    nv, nvn = len(v), len(vn)
    picks = {
        v[0]: "the first v line",
        v[-1]: "the last v line",
        f[0]: "the first f line",
        f[len(f) // 2]: "a middle f line",
        f[-1]: "the last f line",
    }
    marks = _line_marks(data, picks)
    last = data.split(b"\n")[f[-1]]
    marks.append((data.rindex(last) + len(b"f ") + len(last.split()[1]), "after the first index of the last f line"))
    marks += [(len(data) - 1, "before the final newline")]
    edits = []
    lines = data.split(b"\n")
    for k, new in [
        (f[0], b"f %d %d %d" % (nv + 1, 1, 2)),
        (f[0], b"f 0 1 2"),
        (f[0], b"f %d 1 2" % -(nv + 1)),
        (f[0], b"f x 1 2"),
        (f[0], b"f 1.5 1 2"),
        (f[0], b"f 1 2"),
        (f[0], b"f"),
        (f[0], b"f 1/1/%d 2/2/2 3/3/3" % (nvn + 1)),
        (f[0], b"f 1/%d/1 2/2/2 3/3/3" % (nv + 5)),
        (f[0], b"f 1/1/1/1 2 3"),
        (f[-1], b"f 1 2 3 4 5 6 7 8 9"),
        (v[0], b"v 1.0 2.0"),
        (v[0], b"v nan 0 0"),
        (v[0], b"v 1e999 0 0"),
        (v[0], b"v abc 0 0"),
        (v[0], b"v 1 2 3 4 5"),
        (vn[0], b"vn 1 2"),
    ]:
        edits.append((f"line {k + 1} {lines[k][:40].decode()!r} -> {new.decode()!r}", _replace_line(data, k, new)))
    edits.append(("final newline removed", data[:-1]))
    edits.append(("CRLF line endings", data.replace(b"\n", b"\r\n")))
    edits.append(("a line 'v 1 2' inserted before the faces", _insert_line(data, f[0], b"v 1 2")))
    edits.append(("the last v line removed (faces may point past the vertices)", _replace_line(data, v[-1], b"")))
    return Anatomy(marks, edits, 0)


def _off(seed: Seed) -> Anatomy:
    data = seed.data
    lines = data.split(b"\n")
    ci = 2
    nv, nf, _ = (int(x) for x in lines[ci].split())
    picks = {
        0: "the OFF line",
        ci: "the counts line",
        ci + 1: "the first vertex",
        ci + nv: "the last vertex",
        ci + nv + 1: "the first face",
        ci + nv + nf: "the last face",
    }
    marks = _line_marks(data, picks) + [(len(data) - 1, "before the final newline")]
    edits = []
    for v in [*_counts(nv), "x", "-1"]:
        edits.append((f"vertex count {nv} -> {v}", _replace_line(data, ci, f"{v} {nf} 0".encode())))
    for v in [*_counts(nf), "x"]:
        edits.append((f"face count {nf} -> {v}", _replace_line(data, ci, f"{nv} {v} 0".encode())))
    head = lines[0]
    for new in (b"0FF", b"OFF" if head == b"COFF" else b"COFF", b"NOFF"):
        edits.append((f"{head.decode()} -> {new.decode()}", _replace_line(data, 0, new)))
    f0 = ci + nv + 1
    w = lines[f0].split()
    for new in (
        b"2 " + b" ".join(w[1:3]),
        b"4 " + b" ".join(w[1:]),
        b"3 %d %s %s" % (nv, w[2], w[3]),
        b"3 -1 " + b" ".join(w[2:]),
        b"3 x 1 2",
        b"3 0 1",
    ):
        edits.append((f"first face {lines[f0].decode()!r} -> {new.decode()!r}", _replace_line(data, f0, new)))
    edits.append(("first vertex x -> nan", _replace_line(data, ci + 1, b"nan " + b" ".join(lines[ci + 1].split()[1:]))))
    edits.append(("first vertex x -> abc", _replace_line(data, ci + 1, b"abc " + b" ".join(lines[ci + 1].split()[1:]))))
    edits.append(("a vertex line with 2 values", _replace_line(data, ci + 1, b" ".join(lines[ci + 1].split()[:2]))))
    return Anatomy(marks, edits, len(b"\n".join(lines[: ci + 1])) + 1)


def _stl(seed: Seed) -> Anatomy:
    data = seed.data
    edits = []
    if not data.startswith(b"solid"):
        (n,) = struct.unpack_from("<I", data, 80)
        marks = [
            (80, "end of the 80-byte header"),
            (84, "end of the facet count"),
            (84 + 25, "middle of the first facet"),
        ]
        marks += [(84 + 50 * (n // 2), f"start of facet {n // 2}"), (84 + 50 * (n // 2) + 37, f"inside facet {n // 2}")]
        marks += [(len(data) - 2, "inside the last facet's attribute")]
        for v in _counts(n):
            edits.append((f"facet count {n} -> {v}", _pack(data, "<I", 80, v % 2**32)))
        edits.append(("header starts with 'solid'", _sub(data, 0, 6, b"solid ")))
        edits.append(("first vertex x -> NaN", _pack(data, "<f", 84 + 12, float("nan"))))
        edits.append(("first normal -> inf", _pack(data, "<f", 84, float("inf"))))
        edits.append(("first attribute byte count -> 65535", _pack(data, "<H", 84 + 48, 65535)))
        return Anatomy(marks, edits, 84)
    lines = data.split(b"\n")
    endloop, vert = _lines_of(data, b"    endloop"), _lines_of(data, b"      vertex")
    facet = _lines_of(data, b"  facet")
    picks = {
        1: "the first facet line",
        vert[0]: "the first vertex",
        endloop[0]: "the first endloop",
        vert[len(vert) // 2]: "a middle vertex",
        len(lines) - 2: "endsolid",
    }
    marks = _line_marks(data, picks)
    for k, new in [
        (endloop[0], b""),
        (vert[0], b""),
        (vert[0], b"      vertex 1 2"),
        (vert[0], b"      vertex abc 0 0"),
        (vert[0], b"      vertex nan 0 0"),
        (facet[0], b"  facet normal 0 0"),
        (facet[0], b"  facet"),
        (len(lines) - 2, b""),
        (0, b"solidseed"),
        (vert[0], lines[vert[0]] + b"\n" + lines[vert[0]]),
    ]:
        edits.append(
            (
                f"line {k + 1} {lines[k].strip()[:30].decode()!r} -> {new.strip()[:30].decode()!r}",
                _replace_line(data, k, new),
            )
        )
    return Anatomy(marks, edits, len(lines[0]) + 1)


def _xyz(seed: Seed) -> Anatomy:
    data = seed.data
    lines = data.split(b"\n")
    n = len(lines) - 2
    sep = b"," if b"," in lines[1] else b" "
    picks = {0: "the first line", 1: "the first data line", n // 2: f"line {n // 2 + 1}", n: "the last data line"}
    marks = _line_marks(data, picks) + [(len(data) - 1, "before the final newline")]
    edits = []
    w = lines[3].split(sep)
    for new in (
        w[:3],
        w + [b"9"],
        w[:2],
        [b"abc"] + w[1:],
        [b"nan"] + w[1:],
        [b"1e999"] + w[1:],
        [b"1" * 500] + w[1:],
        [b""] * 4,
    ):
        edits.append(
            (f"line 4 {lines[3].decode()!r} -> {sep.join(new)[:40].decode()!r}", _replace_line(data, 3, sep.join(new)))
        )
    if lines[0].startswith(b"#"):
        edits += [("'# columns: x y z' (one name short)", _replace_line(data, 0, b"# columns: x y z"))]
        edits += [("'# columns: x y' (two names)", _replace_line(data, 0, b"# columns: x y"))]
        edits += [("'# columns: x y z x' (a name twice)", _replace_line(data, 0, b"# columns: x y z x"))]
    else:
        edits += [("header 'X,Y' (two names)", _replace_line(data, 0, b"X,Y"))]
        edits += [("header 'X,Y,Z,Intensity,Extra'", _replace_line(data, 0, b"X,Y,Z,Intensity,Extra"))]
        edits += [("header removed", _replace_line(data, 0, b""))]
    edits.append(("blank lines inserted", _insert_line(data, 5, b"\n\n")))
    edits.append(("a line of only '#'", _insert_line(data, 5, b"#")))
    edits.append(("final newline removed", data[:-1]))
    return Anatomy(marks, edits, len(lines[0]) + 1)


ANATOMY = {
    "ply": _ply, "las": _las, "laz": _las, "copc": _las, "pcd": _pcd, "e57": _e57, "npy": _npy,
    "npz": _npz, "obj": _obj, "off": _off, "stl": _stl, "xyz": _xyz,
}  # fmt: skip


def anatomy(seed: Seed) -> Anatomy:
    return ANATOMY[seed.fmt.split("-")[0]](seed)


# ---------------------------------------------------------------------------------- generation


def structural(seed: Seed, an: Anatomy) -> list[Mutant]:
    """Cuts at every mark (and one byte either side), then every header edit."""
    data = seed.data
    out, seen = [], {data}
    for at, label in sorted(an.marks):
        for delta in (0, -1, 1):
            k = at + delta
            if 0 <= k < len(data) and data[:k] not in seen:
                seen.add(data[:k])
                side = "" if delta == 0 else f" {delta:+d}"
                out.append(
                    Mutant(seed.fmt, seed.name, "cut", f"cut to {k} bytes (at {label}{side}) of {len(data)}", data[:k])
                )
    for label, new in an.edits:
        if new not in seen:
            seen.add(new)
            out.append(Mutant(seed.fmt, seed.name, "edit", label, new))
    return out


_EDGE_TOKENS = [
    b"0",
    b"-1",
    b"nan",
    b"inf",
    b"-inf",
    b"1e309",
    b"999999999999",
    b"x",
    b"",
    b"1.5",
    b"-0",
    b"1e-320",
    b"0x1F",
    b"++1",
    b"1,5",
    b"18446744073709551616",
]
_NUMBER = re.compile(rb"[-+]?\d+(\.\d*)?([eE][-+]?\d+)?")


def random_mutant(seed: Seed, an: Anatomy, rng: np.random.Generator) -> Mutant:
    """One random mutant of ``seed`` (never the seed itself)."""
    data = seed.data
    size = len(data)
    text = seed.fmt in TEXT_FORMATS or (seed.fmt == "stl" and data.startswith(b"solid")) or seed.fmt == "xyz"
    ops = ["flip", "delete", "insert", "cut", "append", "overwrite", "duplicate"]
    weights = [35, 12, 10, 12, 10, 11, 10]
    if text:
        ops.append("token")
        weights.append(45)
    if seed.fmt == "e57":
        ops.append("page")
        weights.append(60)
    p = np.array(weights, float) / sum(weights)
    for _ in range(100):
        op = ops[rng.choice(len(ops), p=p)]

        def pos():
            if rng.random() < 0.4:
                return int(rng.integers(0, min(size, an.header_end + 16)))
            return int(rng.integers(0, size))

        if op == "flip":
            k = int(rng.choice([1, 1, 1, 2, 4, 8]))
            at = sorted(pos() for _ in range(k))
            b = bytearray(data)
            for a in at:
                b[a] ^= (
                    int(rng.integers(1, 256))
                    if not text or rng.random() < 0.5
                    else (b[a] ^ int(rng.choice(list(b"0123456789.-e xn\n"))))
                )
            new, desc = bytes(b), f"{k} byte(s) changed at " + ", ".join(an.where(a) for a in at)
        elif op == "delete":
            at, k = pos(), int(rng.choice([1, 1, 2, 7, 64]))
            new, desc = data[:at] + data[at + k :], f"{k} byte(s) deleted at {an.where(at)}"
        elif op == "insert":
            at, k = pos(), int(rng.choice([1, 1, 3, 16]))
            new, desc = data[:at] + rng.bytes(k) + data[at:], f"{k} random byte(s) inserted at {an.where(at)}"
        elif op == "cut":
            at = int(rng.integers(0, size))
            new, desc = data[:at], f"cut to {at} bytes of {size} (at {an.where(at)})"
        elif op == "append":
            kind = int(rng.integers(0, 5))
            extra = [
                rng.bytes(int(rng.integers(1, 100))),
                bytes(int(rng.integers(1, 5000))),
                data[-int(rng.integers(1, 200)) :],
                b"1 2 3\n",
                b"\ngarbage after the end\n",
            ][kind]
            what = ["random", "zeros", "a copy of the last bytes", "a text line", "a text line"][kind]
            new, desc = data + extra, f"{len(extra)} bytes appended ({what})"
        elif op == "overwrite":
            at, k = pos(), int(rng.integers(1, 33))
            fill = [b"\xff" * k, b"\0" * k, rng.bytes(k)][int(rng.integers(0, 3))]
            new, desc = (
                _sub(data, at, at + k, fill[: max(0, min(k, size - at))]),
                f"{k} bytes overwritten at {an.where(at)} with {fill[:1].hex()}...",
            )
        elif op == "duplicate":
            at, k = pos(), int(rng.integers(1, 200))
            new, desc = data[: at + k] + data[at : at + k] + data[at + k :], f"{k} bytes at {an.where(at)} duplicated"
        elif op == "token":
            nums = list(_NUMBER.finditer(data, an.header_end if rng.random() < 0.7 else 0))
            if not nums:
                continue
            m = nums[int(rng.integers(0, len(nums)))]
            tok = _EDGE_TOKENS[int(rng.integers(0, len(_EDGE_TOKENS)))]
            new, desc = (
                _sub(data, m.start(), m.end(), tok),
                f"number {m.group(0)[:20].decode()!r} at {an.where(m.start())} -> {tok.decode()!r}",
            )
        else:  # page: a flip in the logical bytes, the checksums fixed
            at = int(rng.integers(0, size - size // 1024 * 4))
            x = int(rng.integers(1, 256))

            def flip(b, at=at, x=x):
                b[at] ^= x

            new, desc = e57_fixed(data, flip), f"logical byte {at} changed (^{x:#04x}), checksums fixed"
        if new != data:
            return Mutant(seed.fmt, seed.name, op, desc, new)
    raise RuntimeError(f"no mutant of {seed.name}")


def make_mutants(seeds: list[Seed], n: int, rng: np.random.Generator) -> list[Mutant]:
    """``n`` mutants of the seeds of one format: the structural ones (all, or a sample of half of
    ``n``), then random ones, the seeds taken in turn."""
    anatomies = [anatomy(s) for s in seeds]
    fixed = [m for s, a in zip(seeds, anatomies) for m in structural(s, a)]
    if len(fixed) > n // 2:
        pick = np.sort(rng.choice(len(fixed), n // 2, replace=False))
        fixed = [fixed[i] for i in pick]
    out = list(fixed)
    k = 0
    while len(out) < n:
        s, a = seeds[k % len(seeds)], anatomies[k % len(seeds)]
        out.append(random_mutant(s, a, rng))
        k += 1
    return out
