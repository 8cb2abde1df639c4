"""Independent judges of a file: is it whole, and what does it declare?

:func:`check` reads a file with the format's own library (laspy and its ``CopcReader``, pye57,
pypcd4, trimesh, numpy) and with a strict parse written here that sets every count of the header
against the bytes (PLY elements and lists, face indices in range; LAS point counts between the
point offset and the EVLRs or the end; PCD POINTS, WIDTH x HEIGHT and the exact data length; E57
page checksums, record counts and poses; OBJ, OFF, STL and text line by line). It never uses
metadeform. It returns a :class:`Verdict`: ``ok`` and the counts the file declares (``points``, and
``faces``/``facets``/PLY elements where the format has them), or the first problem found.

The library readers may themselves crash on a broken file (lazrs aborts on some LAZ chunks), so
:mod:`fuzz.driver` runs :func:`check` in a forked child.
"""

from __future__ import annotations

import ast
import io
import logging
import math
import re
import struct
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field

import numpy as np

logging.getLogger("trimesh").setLevel(logging.CRITICAL)  # its loaders log a traceback for each refusal


@dataclass
class Verdict:
    ok: bool
    why: str = ""
    counts: dict = field(default_factory=dict)


class Bad(Exception):
    """A problem of the file; its text is the verdict's ``why``."""


def check(kind: str, path: str) -> Verdict:
    """The verdict on ``path`` read as ``kind`` (a key of :data:`CHECKERS`)."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        counts = CHECKERS[kind](data, path)
    except Bad as exc:
        return Verdict(False, str(exc))
    except MemoryError:
        return Verdict(False, "the independent reader ran out of memory")
    except RecursionError:
        return Verdict(False, "the independent reader recursed too deep")
    except Exception as exc:  # the library reader refused it
        msg = " ".join(str(exc).split())[:200]
        return Verdict(False, f"{type(exc).__name__}: {msg}")
    return Verdict(True, "", counts)


def _need(cond: bool, why: str) -> None:
    if not cond:
        raise Bad(why)


# ---------------------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _ply_header(data: bytes):
    end = data.find(b"end_header")
    _need(data.startswith(b"ply\n") or data.startswith(b"ply\r\n"), "PLY: does not start with 'ply'")
    _need(end >= 0, "PLY: no end_header")
    nl = data.find(b"\n", end)
    _need(nl >= 0 and data[end:nl].rstrip(b"\r") == b"end_header", "PLY: end_header line not ended")
    text = data[:nl].decode("latin-1")
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    for ln in lines:  # ASCII but in comments (where software writes names in its own encoding)
        _need(ln.isascii() or ln.startswith(("comment", "obj_info")), f"PLY: non-ASCII header line {ln[:40]!r}")
    fmt, elements = None, []
    for ln in lines[1:-1]:
        w = ln.split()
        if not w or w[0] in ("comment", "obj_info"):
            _need(bool(w) or ln == "", f"PLY: bad header line {ln!r}")
            continue
        if w[0] == "format":
            _need(fmt is None and len(w) == 3 and w[2] == "1.0", f"PLY: bad format line {ln!r}")
            _need(w[1] in ("ascii", "binary_little_endian", "binary_big_endian"), f"PLY: unknown format {w[1]!r}")
            fmt = w[1]
        elif w[0] == "element":
            _need(len(w) == 3 and w[2].isdigit(), f"PLY: bad element line {ln!r}")
            elements.append([w[1], int(w[2]), []])
        elif w[0] == "property":
            _need(bool(elements), "PLY: property before any element")
            if len(w) == 5 and w[1] == "list":
                _need(w[2] in _PLY_TYPES and w[3] in _PLY_TYPES, f"PLY: bad list types {ln!r}")
                _need(_PLY_TYPES[w[2]][0] == "u" or _PLY_TYPES[w[2]][0] == "i", f"PLY: float list count {ln!r}")
                elements[-1][2].append((w[4], _PLY_TYPES[w[2]], _PLY_TYPES[w[3]]))
            else:
                _need(len(w) == 3 and w[1] in _PLY_TYPES, f"PLY: bad property line {ln!r}")
                elements[-1][2].append((w[2], _PLY_TYPES[w[1]], None))
        else:
            raise Bad(f"PLY: unknown header line {ln!r}")
    _need(fmt is not None, "PLY: no format line")
    names = [e[0] for e in elements]
    _need(len(set(names)) == len(names), "PLY: an element declared twice")
    return fmt, elements, nl + 1


def _ply_binary(data, at, fmt, elements):
    e = "<" if fmt == "binary_little_endian" else ">"
    counts, faces = {}, None
    for name, n, props in elements:
        if all(p[2] is None for p in props):
            dt = np.dtype([(p[0], e + p[1]) for p in props])
            size = dt.itemsize * n
            _need(at + size <= len(data), f"PLY: element {name} needs {size} bytes, {len(data) - at} left")
            at += size
        else:
            lists: dict = {}
            recs = 0
            while recs < n:  # one record at a time: bounded by the bytes left (a record is >= 1 byte)
                for pname, ctype, itype in props:
                    if itype is None:
                        k = np.dtype(ctype).itemsize
                        _need(at + k <= len(data), f"PLY: element {name} cut in record {recs}")
                        at += k
                        continue
                    c = np.dtype(e + ctype)
                    _need(at + c.itemsize <= len(data), f"PLY: element {name} cut in record {recs}")
                    cnt = int(np.frombuffer(data, c, 1, at)[0])
                    _need(cnt >= 0, f"PLY: element {name} record {recs}: list length {cnt}")
                    at += c.itemsize
                    it = np.dtype(e + itype)
                    _need(at + cnt * it.itemsize <= len(data), f"PLY: element {name} cut in record {recs}")
                    lists.setdefault(pname, []).append(np.frombuffer(data, it, cnt, at))
                    at += cnt * it.itemsize
                recs += 1
            for pname, vals in lists.items():
                if name == "face" and pname in ("vertex_indices", "vertex_index"):
                    faces = np.concatenate(vals) if vals else np.zeros(0, int)
        counts[name] = n
    _need(at == len(data), f"PLY: {len(data) - at} bytes after the last element")
    return counts, faces


def _ply_ascii(data, at, elements):
    lines = data[at:].split(b"\n")
    li = 0
    counts, faces = {}, []
    for name, n, props in elements:
        _need(li + n <= len(lines), f"PLY: element {name} declares {n} records, {len(lines) - li} lines left")
        for r in range(n):
            w = lines[li + r].split()
            pos = 0
            for pname, ctype, itype in props:
                if itype is None:
                    _need(pos < len(w), f"PLY: element {name} record {r}: too few values")
                    _value(w[pos], ctype, name, r)
                    pos += 1
                    continue
                _need(pos < len(w), f"PLY: element {name} record {r}: no list length")
                cnt = _value(w[pos], ctype, name, r)
                _need(cnt >= 0 and pos + 1 + cnt <= len(w), f"PLY: element {name} record {r}: list of {cnt} cut")
                vals = [_value(t, itype, name, r) for t in w[pos + 1 : pos + 1 + cnt]]
                if name == "face" and pname in ("vertex_indices", "vertex_index"):
                    faces += vals
                pos += 1 + cnt
            _need(pos == len(w), f"PLY: element {name} record {r}: {len(w) - pos} values too many")
        li += n
        counts[name] = n
    rest = b"".join(lines[li:])
    _need(rest.strip() == b"", f"PLY: {len(rest.strip())} bytes of text after the last element")
    return counts, np.asarray(faces, dtype=np.int64)


def _value(tok: bytes, t: str, element: str, r: int):
    try:
        if t[0] == "f":
            return float(tok)
        v = int(tok)
    except ValueError:
        raise Bad(f"PLY: element {element} record {r}: {tok[:20]!r} is not a {t}") from None
    info = np.iinfo(t)
    _need(info.min <= v <= info.max, f"PLY: element {element} record {r}: {v} out of {t}'s range")
    return v


def check_ply(data: bytes, path: str) -> dict:
    fmt, elements, at = _ply_header(data)
    if fmt == "ascii":
        counts, faces = _ply_ascii(data, at, elements)
    else:
        counts, faces = _ply_binary(data, at, fmt, elements)
    _need("vertex" in counts, "PLY: no vertex element")
    nv = counts["vertex"]
    vprops = {p[0] for e in elements if e[0] == "vertex" for p in e[2]}
    _need({"x", "y", "z"} <= vprops, "PLY: vertex without x y z")
    if faces is not None and len(faces):
        _need(int(faces.min()) >= 0 and int(faces.max()) < nv, f"PLY: face index out of 0..{nv - 1}")
    return {"points": nv, **{f"element {k}": v for k, v in counts.items()}}


# ---------------------------------------------------------------------------------------- LAS


def las_layout(data: bytes) -> dict:
    """The fields of a LAS header that say where things are (a strict parse of its bytes)."""
    _need(len(data) >= 227 and data[:4] == b"LASF", "LAS: no LASF header")
    major, minor = data[24], data[25]
    _need(major == 1 and minor <= 4, f"LAS: version {major}.{minor}")
    (hsize, offset, nvlr, pfid, reclen, legacy) = struct.unpack_from("<HIIBHI", data, 94)
    d = {
        "minor": minor, "header_size": hsize, "offset": offset, "n_vlrs": nvlr, "format": pfid & 0x3F,
        "compressed": bool(pfid & 0x80), "record_length": reclen, "legacy_count": legacy,
        "scales": struct.unpack_from("<3d", data, 131), "offsets": struct.unpack_from("<3d", data, 155),
        "count": legacy, "evlr_start": 0, "n_evlrs": 0,
    }  # fmt: skip
    need_size = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375}[minor]
    _need(hsize >= need_size and hsize <= len(data), f"LAS: header size {hsize}")
    if minor >= 4:
        d["evlr_start"], d["n_evlrs"], d["count"] = struct.unpack_from("<QIQ", data, 235)
        _need(legacy in (0, d["count"]), f"LAS: legacy point count {legacy}, 64-bit count {d['count']}")
    return d


_PF_SIZE = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}


def _las_vlrs(data, d):
    at, vlrs = d["header_size"], []
    for k in range(d["n_vlrs"]):
        _need(at + 54 <= d["offset"], f"LAS: VLR {k} header past the point data offset")
        (size,) = struct.unpack_from("<H", data, at + 20)
        user, rid = data[at + 2 : at + 18].rstrip(b"\0"), struct.unpack_from("<H", data, at + 18)[0]
        _need(at + 54 + size <= d["offset"], f"LAS: VLR {k} ({size} bytes) past the point data offset")
        vlrs.append((user, rid, data[at + 54 : at + 54 + size]))
        at += 54 + size
    return vlrs


def _las_common(data: bytes, compressed: bool) -> tuple[dict, list, int]:
    d = las_layout(data)
    _need(d["compressed"] == compressed, "LAS: compression bit " + ("clear" if compressed else "set"))
    _need(d["format"] in _PF_SIZE, f"LAS: point format {d['format']}")
    _need(d["record_length"] >= _PF_SIZE[d["format"]], f"LAS: record length {d['record_length']}")
    _need(d["offset"] >= d["header_size"] and d["offset"] <= len(data), f"LAS: point data offset {d['offset']}")
    for v, what in ((d["scales"], "scale"), (d["offsets"], "offset")):
        _need(all(math.isfinite(x) for x in v), f"LAS: {what} {v}")
    _need(all(x != 0 for x in d["scales"]), f"LAS: scale {d['scales']}")
    vlrs = _las_vlrs(data, d)
    end = len(data)
    if d["n_evlrs"]:
        at = d["evlr_start"]
        _need(d["offset"] <= at <= len(data), f"LAS: first EVLR at {at}")
        end = at
        for k in range(d["n_evlrs"]):
            _need(at + 60 <= len(data), f"LAS: EVLR {k} past the end")
            (size,) = struct.unpack_from("<Q", data, at + 20)
            _need(at + 60 + size <= len(data), f"LAS: EVLR {k} ({size} bytes) past the end")
            at += 60 + size
        _need(at == len(data), f"LAS: {len(data) - at} bytes after the last EVLR")
    return d, vlrs, end


def _laspy_count(path: str) -> int:
    import laspy

    las = laspy.read(path)
    return len(las.points)


def check_las(data: bytes, path: str) -> dict:
    d, _, end = _las_common(data, compressed=False)
    size = d["count"] * d["record_length"]
    _need(
        d["offset"] + size == end,
        f"LAS: {d['count']} records of {d['record_length']} bytes need {size} bytes, {end - d['offset']} found",
    )
    n = _laspy_count(path)
    _need(n == d["count"], f"LAS: laspy read {n} points, the header says {d['count']}")
    return {"points": d["count"]}


def check_laz(data: bytes, path: str, copc: bool = False) -> dict:
    d, vlrs, end = _las_common(data, compressed=True)
    laszip = [v for v in vlrs if v[0] == b"laszip encoded" and v[1] == 22204]
    _need(len(laszip) == 1, "LAZ: no laszip VLR")
    body = laszip[0][2]
    _need(len(body) >= 34, "LAZ: laszip VLR cut")
    (chunk_size,) = struct.unpack_from("<I", body, 12)
    _need(d["offset"] + 8 <= end, "LAZ: no chunk table offset")
    (table,) = struct.unpack_from("<q", data, d["offset"])
    _need(d["offset"] + 8 <= table and table + 8 <= end, f"LAZ: chunk table at {table}, the points end at {end}")
    version, n_chunks = struct.unpack_from("<II", data, table)
    _need(version == 0, f"LAZ: chunk table version {version}")
    if chunk_size != 0xFFFFFFFF and d["count"]:
        want = -(-d["count"] // chunk_size)
        _need(n_chunks == want, f"LAZ: {n_chunks} chunks for {d['count']} points in chunks of {chunk_size}")
    if copc and any(v[:2] == (b"copc", 1) for v in vlrs):  # without its COPC info it is a LAZ file
        _need(vlrs[0][:2] == (b"copc", 1), "COPC: the first VLR is not the COPC info")
        _copc_hierarchy(data, d, vlrs[0][2], table)
        import laspy

        with laspy.CopcReader.open(path) as r:
            got = len(r.query())
        _need(got == d["count"], f"COPC: the octree's nodes hold {got} points, the header says {d['count']}")
    n = _laspy_count(path)
    _need(n == d["count"], f"LAZ: laspy read {n} points, the header says {d['count']}")
    return {"points": d["count"]}


def _copc_hierarchy(data: bytes, d: dict, info: bytes, table: int) -> None:
    """The COPC hierarchy, page by page from the root page the COPC info names: every entry a node
    whose chunk lies in the point data (its point count >= 0) or a page inside the file (-1), no
    page twice; the nodes' points add up to the header's count."""
    _need(len(info) == 160, f"COPC: info VLR of {len(info)} bytes")
    cx, cy, cz, half, spacing, root, root_size = struct.unpack_from("<5dQQ", info)
    _need(
        all(math.isfinite(v) for v in (cx, cy, cz, half, spacing)) and half > 0,
        "COPC: info center, halfsize or spacing",
    )
    pages, seen, total = [(root, root_size)], set(), 0
    while pages:
        at, size = pages.pop()
        _need((at, size) not in seen, f"COPC: hierarchy page at {at} twice")
        seen.add((at, size))
        _need(size % 32 == 0 and at + size <= len(data) and at >= d["offset"], f"COPC: hierarchy page {at}+{size}")
        for e in range(at, at + size, 32):
            depth, _x, _y, _z, off, nbytes, count = struct.unpack_from("<4iQii", data, e)
            _need(0 <= depth < 32, f"COPC: hierarchy entry depth {depth}")
            if count == -1:
                pages.append((off, nbytes))
                continue
            _need(count >= 0 and nbytes >= 0, f"COPC: hierarchy entry of {count} points, {nbytes} bytes")
            _need(count == 0 or (d["offset"] + 8 <= off and off + nbytes <= table), f"COPC: node chunk {off}+{nbytes}")
            total += count
    _need(total == d["count"], f"COPC: the hierarchy's nodes hold {total} points, the header says {d['count']}")


def check_copc(data: bytes, path: str) -> dict:
    return check_laz(data, path, copc=True)


# ---------------------------------------------------------------------------------------- PCD

_PCD_KEYS = ["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"]


_PCD_OPTIONAL = {"VERSION": None, "COUNT": None, "VIEWPOINT": ["0", "0", "0", "1", "0", "0", "0"]}


def check_pcd(data: bytes, path: str) -> dict:
    at, head, order = 0, {}, list(_PCD_KEYS)
    while "DATA" not in head:
        nl = data.find(b"\n", at)
        _need(nl >= 0, "PCD: header not ended")
        line = data[at:nl].decode("latin-1").strip()
        at = nl + 1
        if line.startswith("#") or not line:
            continue
        _need(line.isascii(), f"PCD: non-ASCII header line {line[:40]!r}")
        w = line.split()
        while order and order[0] != w[0] and order[0] in _PCD_OPTIONAL:  # VERSION, COUNT, VIEWPOINT may be left out
            order.pop(0)
        _need(bool(order) and w[0] == order[0], f"PCD: {w[0]!r} where {order[0] if order else 'data'} belongs")
        head[order.pop(0)] = w[1:]
    if head.get("COUNT") is None:
        head["COUNT"] = ["1"] * len(head["FIELDS"])
    if head.get("VIEWPOINT") is None:
        head["VIEWPOINT"] = _PCD_OPTIONAL["VIEWPOINT"]
    f, size, typ, cnt = head["FIELDS"], head["SIZE"], head["TYPE"], head["COUNT"]
    _need(len(f) == len(size) == len(typ) == len(cnt) and f, "PCD: FIELDS/SIZE/TYPE/COUNT lengths differ")
    size, cnt = [int(s) for s in size], [int(c) for c in cnt]
    for s, t, c in zip(size, typ, cnt):
        _need((t == "F" and s in (4, 8)) or (t in "IU" and s in (1, 2, 4, 8)), f"PCD: TYPE {t} SIZE {s}")
        _need(c >= 1, f"PCD: COUNT {c}")
    width, height, points = int(head["WIDTH"][0]), int(head["HEIGHT"][0]), int(head["POINTS"][0])
    _need(
        width >= 0 and height >= 1 and width * height == points,
        f"PCD: WIDTH {width} x HEIGHT {height}, POINTS {points}",
    )
    vp = [float(v) for v in head["VIEWPOINT"]]
    _need(len(vp) == 7 and all(map(math.isfinite, vp)), "PCD: VIEWPOINT")
    row = sum(s * c for s, c in zip(size, cnt))
    enc = head["DATA"][0] if head["DATA"] else ""
    body = data[at:]
    if enc == "binary":
        _need(
            len(body) == points * row,
            f"PCD: {points} points of {row} bytes need {points * row} bytes, {len(body)} found",
        )
    elif enc == "binary_compressed":
        _need(len(body) >= 8, "PCD: compressed sizes cut")
        comp, raw = struct.unpack_from("<II", body)
        _need(raw == points * row and len(body) == 8 + comp, "PCD: compressed sizes")
    elif enc == "ascii":
        lines = list(body.split(b"\n"))
        while lines and not lines[-1].strip():
            lines.pop()
        _need(len(lines) == points, f"PCD: POINTS {points}, {len(lines)} lines")
        k = sum(cnt)
        kinds = [t for t, c in zip(typ, cnt) for _ in range(c)]
        sizes = [s for s, c in zip(size, cnt) for _ in range(c)]
        for i, ln in enumerate(lines):
            w = ln.split()
            _need(len(w) == k, f"PCD: line {i} has {len(w)} values, {k} declared")
            for tok, t, s in zip(w, kinds, sizes):
                try:
                    v = float(tok) if t == "F" else int(tok)
                except ValueError:
                    raise Bad(f"PCD: line {i}: {tok[:20]!r} is not a {t}{s}") from None
                if t != "F":
                    info = np.iinfo(f"{t.lower() if t == 'U' else 'i'}{s}")
                    _need(info.min <= v <= info.max, f"PCD: line {i}: {v} out of {t}{s}")
    else:
        raise Bad(f"PCD: DATA {enc!r}")
    import pypcd4

    pc = pypcd4.PointCloud.from_path(path)
    _need(pc.points == points, f"PCD: pypcd4 read {pc.points} points, POINTS {points}")
    return {"points": points}


# ---------------------------------------------------------------------------------------- E57

_CRC_TABLE = []
for _i in range(256):
    _c = _i
    for _ in range(8):
        _c = (_c >> 1) ^ 0x82F63B78 if _c & 1 else _c >> 1
    _CRC_TABLE.append(_c)


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), the checksum of an E57 page."""
    c, t = 0xFFFFFFFF, _CRC_TABLE
    for b in data:
        c = t[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def e57_logical(data: bytes) -> bytes:
    """The bytes of an E57 file without its page checksums."""
    return b"".join(data[i : i + 1020] for i in range(0, len(data), 1024))


def e57_xml(data: bytes) -> tuple[int, bytes]:
    """(logical offset, text) of the XML section."""
    _, _, _, xoff, xlen, _ = struct.unpack_from("<IIQQQQ", data, 8)
    lo = (xoff // 1024) * 1020 + xoff % 1024
    return lo, e57_logical(data)[lo : lo + xlen]


def _ns(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def check_e57(data: bytes, path: str) -> dict:
    _need(len(data) >= 1024 and data[:8] == b"ASTM-E57", "E57: no ASTM-E57 signature")
    _need(len(data) % 1024 == 0, f"E57: {len(data)} bytes, not whole pages")
    _major, _minor, plen, xoff, xlen, psize = struct.unpack_from("<IIQQQQ", data, 8)
    _need(psize == 1024 and plen == len(data), f"E57: physical length {plen}, file {len(data)} bytes")
    for p in range(0, len(data), 1024):
        _need(
            crc32c(data[p : p + 1020]) == int.from_bytes(data[p + 1020 : p + 1024], "big"),
            f"E57: page {p // 1024} checksum",
        )
    _need(xoff + xlen <= len(data), "E57: XML section past the end")
    _, xml = e57_xml(data)
    root = ET.fromstring(xml)
    declared = []
    for scan in root.iter():
        if _ns(scan.tag) != "vectorChild" or not any(_ns(c.tag) == "points" for c in scan):
            continue
        pts = next(c for c in scan if _ns(c.tag) == "points")
        rc = pts.get("recordCount", "")
        _need(rc.isdigit(), f"E57: recordCount {rc!r}")
        declared.append(int(rc))
        for c in pts.iter():
            if c.get("type") == "ScaledInteger":
                s = float(c.get("scale", "1"))
                _need(math.isfinite(s) and s != 0, f"E57: scale {s} of {_ns(c.tag)}")
        pose = next((c for c in scan if _ns(c.tag) == "pose"), None)
        if pose is not None:
            vals = {}
            for part in pose:
                for comp in part:
                    vals[f"{_ns(part.tag)}.{_ns(comp.tag)}"] = float(comp.text or 0)
            _need(all(math.isfinite(v) for v in vals.values()), f"E57: pose {vals}")
            q = [vals.get(f"rotation.{k}", 0.0) for k in "wxyz"]
            if any(_ns(p.tag) == "rotation" for p in pose):
                _need(abs(math.sqrt(sum(x * x for x in q)) - 1) < 1e-6, f"E57: rotation quaternion {q} not unit")
    import pye57

    total = 0
    with pye57.E57(path) as e:
        _need(e.scan_count == len(declared), f"E57: {e.scan_count} scans, {len(declared)} in the XML")
        for k in range(e.scan_count):
            raw = e.read_scan_raw(k)
            for name, arr in raw.items():
                _need(len(arr) == declared[k], f"E57: scan {k} {name}: {len(arr)} values, recordCount {declared[k]}")
            total += declared[k]
    return {"points": total}


# ------------------------------------------------------------------------------------- arrays


def npy_layout(data: bytes) -> tuple[dict, int]:
    """(header dict, data offset) of an .npy file, strictly."""
    _need(data[:6] == b"\x93NUMPY", "npy: no magic")
    _need(len(data) >= 10, "npy: header cut")
    major = data[6]
    if major == 1:
        (hl,), start = struct.unpack_from("<H", data, 8), 10
    elif major in (2, 3):
        _need(len(data) >= 12, "npy: header cut")
        (hl,), start = struct.unpack_from("<I", data, 8), 12
    else:
        raise Bad(f"npy: version {major}")
    _need(start + hl <= len(data), "npy: header cut")
    text = data[start : start + hl].decode("latin1" if major < 3 else "utf8")
    try:
        h = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        raise Bad(f"npy: header {text[:60]!r}") from None
    _need(isinstance(h, dict) and set(h) == {"descr", "fortran_order", "shape"}, f"npy: header {h!r}"[:120])
    _need(isinstance(h["shape"], tuple) and all(isinstance(s, int) and s >= 0 for s in h["shape"]), "npy: shape")
    return h, start + hl


def _npy_array(data: bytes, what: str = "npy") -> np.ndarray:
    h, at = npy_layout(data)
    try:
        dt = np.lib.format.descr_to_dtype(h["descr"])
    except (TypeError, ValueError):
        raise Bad(f"{what}: dtype {h['descr']!r}") from None
    _need(not dt.hasobject, f"{what}: object dtype")
    need = math.prod(h["shape"]) * dt.itemsize
    _need(len(data) - at == need, f"{what}: shape {h['shape']} of {dt} needs {need} bytes, {len(data) - at} found")
    arr = np.load(io.BytesIO(data), allow_pickle=False)
    _need(arr.shape == h["shape"], f"{what}: numpy read shape {arr.shape}")
    return arr


def check_npy(data: bytes, path: str) -> dict:
    arr = _npy_array(data)
    _need(arr.ndim == 2 and arr.shape[1] >= 3, f"npy: shape {arr.shape}, not (n, >=3)")
    return {"points": arr.shape[0], "shape": list(arr.shape)}


def check_npz(data: bytes, path: str) -> dict:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        bad = z.testzip()
        _need(bad is None, f"npz: member {bad} fails its CRC")
        arrays = {}
        for name in z.namelist():
            if name.endswith(".npy"):
                arrays[name[:-4]] = _npy_array(z.read(name), f"npz member {name}")
    _need("points" in arrays, "npz: no points")
    p = arrays["points"]
    _need(p.ndim == 2 and p.shape[1] == 3, f"npz: points of shape {p.shape}")
    n = p.shape[0]
    for k, a in arrays.items():
        if k == "normals" or k.startswith("attributes/"):
            _need(a.ndim >= 1 and a.shape[0] == n, f"npz: {k} has {a.shape[0] if a.ndim else 0} rows, points {n}")
    if "normals" in arrays:
        _need(arrays["normals"].shape == p.shape, "npz: normals' shape")
    counts = {"points": n}
    if "faces" in arrays:
        f = arrays["faces"]
        _need(f.ndim == 2 and f.dtype.kind in "iu", f"npz: faces of shape {f.shape}, {f.dtype}")
        _need(f.size == 0 or (int(f.min()) >= 0 and int(f.max()) < n), "npz: face index out of range")
        counts["npz faces"] = f.shape[0]
    return counts


# --------------------------------------------------------------------------------- text meshes


def _floats(words, k, where):
    _need(len(words) >= k, f"{where}: {len(words)} values, {k} needed")
    try:
        return [float(w) for w in words]
    except ValueError:
        raise Bad(f"{where}: not numbers {b' '.join(words)[:40]!r}") from None


def check_obj(data: bytes, path: str) -> dict:
    bad = re.search(rb"[\x00-\x08\x0e-\x1f\x7f]", data)
    _need(bad is None, f"OBJ: a control byte at {bad.start() if bad else 0}: not text")
    lines = data.split(b"\n")  # a last line without its newline is judged as the others: whole or not
    nv = nvn = nvt = 0
    refs = []
    nf = 0
    for i, ln in enumerate(lines):
        w = ln.split()
        if not w or w[0].startswith(b"#"):
            continue
        key, where = w[0], f"OBJ: line {i + 1}"
        if key == b"v":
            _need(len(w) - 1 in (3, 4, 6, 7), f"{where}: v with {len(w) - 1} values")
            _floats(w[1:], 3, where)
            nv += 1
        elif key == b"vn":
            _need(len(w) == 4, f"{where}: vn with {len(w) - 1} values")
            _floats(w[1:], 3, where)
            nvn += 1
        elif key == b"vt":
            _need(2 <= len(w) <= 4, f"{where}: vt with {len(w) - 1} values")
            _floats(w[1:], 1, where)
            nvt += 1
        elif key in (b"f", b"l"):
            least = 3 if key == b"f" else 2
            _need(len(w) - 1 >= least, f"{where}: {key.decode()} with {len(w) - 1} corners")
            for corner in w[1:]:
                parts = corner.split(b"/")
                _need(len(parts) <= 3 and parts[0] != b"", f"{where}: corner {corner[:20]!r}")
                for j, p in enumerate(parts):
                    if p == b"" and j > 0:
                        continue
                    try:
                        refs.append((i + 1, j, int(p)))
                    except ValueError:
                        raise Bad(f"{where}: corner {corner[:20]!r}") from None
            nf += key == b"f"
    for line, j, r in refs:
        limit = (nv, nvt, nvn)[j]
        _need(r != 0 and -limit <= r <= limit, f"OBJ: line {line}: index {r} of {limit} {('v', 'vt', 'vn')[j]}")
    return {"points": nv, "faces": nf}


def _data_lines(data: bytes):
    for i, ln in enumerate(data.split(b"\n")):
        s = ln.split(b"#", 1)[0].strip()
        if s:
            yield i + 1, s.split()


def check_off(data: bytes, path: str) -> dict:
    it = _data_lines(data)
    try:
        _, first = next(it)
        _need(first[0] in (b"OFF", b"COFF"), f"OFF: first word {first[0][:10]!r}")
        colour = first[0] == b"COFF"
        counts = first[1:] or next(it)[1]
    except StopIteration:
        raise Bad("OFF: no counts") from None
    _need(len(counts) == 3 and all(c.isdigit() for c in counts), f"OFF: counts {b' '.join(counts)[:40]!r}")
    nv, nf, _ = (int(c) for c in counts)
    for k in range(nv):
        try:
            line, w = next(it)
        except StopIteration:
            raise Bad(f"OFF: {nv} vertices declared, {k} found") from None
        _need(len(w) in ((6, 7) if colour else (3,)), f"OFF: line {line}: {len(w)} values")
        _floats(w, 3, f"OFF: line {line}")
    for k in range(nf):
        try:
            line, w = next(it)
        except StopIteration:
            raise Bad(f"OFF: {nf} faces declared, {k} found") from None
        _need(w[0].isdigit(), f"OFF: line {line}: face size {w[0][:10]!r}")
        m = int(w[0])
        _need(m >= 3 and len(w) - 1 - m in (0, 3, 4), f"OFF: line {line}: face of {m} with {len(w) - 1} values")
        try:
            idx = [int(x) for x in w[1 : 1 + m]]
        except ValueError:
            raise Bad(f"OFF: line {line}: face indices") from None
        _need(all(0 <= x < nv for x in idx), f"OFF: line {line}: index out of 0..{nv - 1}")
    rest = next(it, None)
    _need(rest is None, f"OFF: text after the {nf} faces (line {rest[0] if rest else 0})")
    import trimesh

    m = trimesh.load(io.BytesIO(data), file_type="off", process=False)
    _need(len(m.vertices) == nv, f"OFF: trimesh read {len(m.vertices)} vertices, {nv} declared")
    return {"points": nv, "faces": nf}


def check_stl(data: bytes, path: str) -> dict:
    binary = len(data) >= 84 and len(data) == 84 + 50 * struct.unpack_from("<I", data, 80)[0]
    if binary:
        n = struct.unpack_from("<I", data, 80)[0]
    else:
        _need(data.lstrip().startswith(b"solid"), "STL: neither binary (size) nor ASCII (solid)")
        words = data.split()
        _need(words[-2:-1] == [b"endsolid"] or words[-1:] == [b"endsolid"], "STL: no endsolid")
        text = data.decode("ascii")
        pat = re.compile(
            r"facet\s+normal(\s+\S+){3}\s+outer\s+loop(\s+vertex(\s+\S+){3}){3}\s+endloop\s+endfacet", re.S
        )
        n = len(pat.findall(text))
        _need(n == text.count("endfacet") and n == len(re.findall(r"\bfacet normal\b", text)), "STL: a cut facet")
        for f in re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text):
            _floats([s.encode() for s in f], 3, "STL vertex")
    import trimesh

    m = trimesh.load(io.BytesIO(data), file_type="stl", process=False)
    _need(len(m.faces) == n, f"STL: trimesh read {len(m.faces)} facets, {n} declared")
    return {"facets": n, "points": 3 * n}


def check_xyz(data: bytes, path: str) -> dict:
    rows = 0
    width = None
    sep = re.compile(rb"[\s,;]+")
    first = True
    for i, ln in enumerate(data.split(b"\n")):
        s = ln.strip()
        if s.lower().startswith(b"# columns:"):
            width = len(s[10:].replace(b",", b" ").split())
        if not s or s.startswith(b"#") or s.startswith(b"//"):
            continue
        w = [t for t in sep.split(s) if t]
        if first and not re.match(rb"^[-+.\d]", w[0].strip(b'"')):
            first = False  # a header line of names
            continue
        first = False
        _floats(w, 3, f"text: line {i + 1}")
        if width is None:
            width = len(w)
        _need(len(w) == width, f"text: line {i + 1} has {len(w)} columns, {width} before")
        rows += 1
    return {"points": rows}


CHECKERS = {
    "ply": check_ply, "las": check_las, "laz": check_laz, "copc": check_copc, "pcd": check_pcd,
    "e57": check_e57, "npy": check_npy, "npz": check_npz, "obj": check_obj, "off": check_off,
    "stl": check_stl, "xyz": check_xyz,
}  # fmt: skip
