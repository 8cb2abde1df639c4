"""PCD files (the Point Cloud Library's format): ``DATA ascii``, ``binary`` and ``binary_compressed``.

The header is parsed with :mod:`pypcd4` (:class:`pypcd4.MetaData`); the data block with numpy:
``binary`` records as a structured array (:func:`numpy.frombuffer`, or read a slice at a time when
streaming), ``binary_compressed`` with :mod:`lzf` (the LZF codec pypcd4 uses) and ``ascii`` with
one vectorized parse of the text (:mod:`metadeform.io._text`).

What a geometry holds
---------------------
* ``points``: the ``x y z`` fields; float32 when all three are ``F 4``, float64 otherwise.
* ``normals``: ``normal_x normal_y normal_z`` (PCL's names) or ``nx ny nz``, typed like points.
* ``attributes``: every other field, in its own type: ``F``/``U``/``I`` of 1, 2, 4 or 8 bytes.
  A field with ``COUNT k > 1`` is an ``(N, k)`` attribute. PCL's packed ``rgb`` (or ``rgba``) stays
  the one float32 (uint32) field it is. Padding fields named ``_`` are not attributes (their bytes
  are kept by a same-format write).
* ``extras``: none (header values such as ``VIEWPOINT``, ``WIDTH``/``HEIGHT`` are header).

Writing back (same format)
--------------------------
The header is written back byte for byte (comments, ``VERSION``, ``VIEWPOINT``, ``WIDTH`` and
``HEIGHT`` of an organized cloud, field order), with the same ``DATA`` encoding; only the values of
``x y z`` (and the normal fields) that changed are replaced, stored in the field's type (a float32
coordinate that overflows, or an integer one out of its range, is an :class:`InputError` naming the
point). ``binary``: every other byte of the file is kept, padding and trailing bytes included.
``binary_compressed``: the data are decompressed, the changed values replaced, and the block
compressed again with LZF (unchanged files are copied verbatim); every other field keeps its
exact bytes. ``ascii``: every token of the file is kept as it is (spacing, line ends, the text of
every other value), and a changed value is replaced by the shortest text that reads back to the
same number in the field's type (``repr`` of the float32 or float64).

Data layout of ``binary_compressed`` fields with ``COUNT k > 1``: PCL stores the field as one
block of ``N`` records of ``k`` values, which this module follows; pypcd4 1.5 stores (and reads)
such a field as ``k`` separate columns, so such files from pypcd4 and from PCL differ. Fields with
``COUNT 1`` (and every ``binary`` or ``ascii`` file) read the same in both.

Writing fresh (a conversion)
----------------------------
A ``binary`` PCD, header composed by pypcd4: ``x y z`` in the points' type, ``normal_x normal_y
normal_z`` when there are normals, then every numeric attribute as a field of its type and count
(an ``(N, k)`` attribute becomes ``COUNT k``; an ``(N, 1)`` one reads back as ``(N,)``), little-endian;
``WIDTH N HEIGHT 1`` and the identity
``VIEWPOINT``. :func:`lost` names what cannot be written: faces, attributes whose type PCD has no
code for (bool, float16, complex, strings, 64-bit values beyond ``I``/``U``/``F`` 8), and
attributes whose names cannot be a PCD field name (whitespace or other characters outside
``A-Z a-z 0-9 _ . - + ? *``, ``_`` alone, or ``x``, ``y``, ``z``, ``normal_x`` ...).

Streaming
---------
:func:`open` reads the data block of a ``binary`` PCD a slice of records at a time
(:class:`metadeform.io._records.RecordFile`, with the record type derived from the header) and yields
chunks of records; its writer writes the header, then
each chunk's records with the new positions, then the file's trailing bytes, to a temporary file
renamed on commit. Memory: one chunk (its records plus float64 copies of its positions, normals and
attributes), whatever the file size. ``ascii`` and ``binary_compressed`` files are read whole and
served as one chunk (:class:`metadeform.io._whole.WholeFileReader`): LZF has no random access, and
text needs the whole-file tokenization to keep the exact text.
"""

from __future__ import annotations

import builtins
import contextlib
import functools
import os
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError, require
from . import _text
from ._atomic import atomic_path, sync
from ._format import (
    DEFAULT_CHUNK,
    Chunk,
    ChunkReader,
    CommittingWriter,
    Format,
    LazyAttributes,
    Records,
    check_records,
    lost_except,
)
from ._geometry import Geometry
from ._records import RecordFile
from ._store import store

__all__ = ["ENCODINGS", "FORMAT", "lost", "open", "read", "write"]

#: The ``DATA`` encodings.
ENCODINGS = ("ascii", "binary", "binary_compressed")
_KEYWORDS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_POSITION = ("x", "y", "z")
_NORMALS = (("normal_x", "normal_y", "normal_z"), ("nx", "ny", "nz"))
_RESERVED = frozenset(_POSITION + _NORMALS[0])
_NAME = re.compile(r"[A-Za-z0-9_.\-+?*]+")
#: Longest header the streaming reader looks for (bytes).
_MAX_HEADER = 1 << 20


def _pypcd4() -> Any:
    return require("pypcd4", "metadeform.io.pcd", "pip install pypcd4")


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


# ------------------------------------------------------------------------------------------ header


@dataclass(frozen=True)
class _Field:
    name: str  # as in the file ("_" for padding)
    key: str  # field name in the record dtype (unique)
    type: str  # "F", "U" or "I"
    size: int
    count: int

    @property
    def code(self) -> str:
        return f"{'f' if self.type == 'F' else self.type.lower()}{self.size}"

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self.code)

    @property
    def padding(self) -> bool:
        return self.name == "_"


@dataclass(frozen=True)
class _Header:
    fields: tuple
    n: int
    width: int
    height: int
    viewpoint: tuple
    encoding: str
    length: int  # bytes up to and including the newline after the DATA line
    n_lines: int  # lines in the header
    meta: Any  # pypcd4.MetaData

    @property
    def record(self) -> np.dtype:
        """Record type of the binary data (little-endian, packed)."""
        return np.dtype(
            [(f.key, "<" + f.code, (f.count,)) if f.count > 1 else (f.key, "<" + f.code) for f in self.fields]
        )

    def by_name(self) -> dict:
        return {f.name: f for f in self.fields if not f.padding}


def _ints(path: str, where: str, key: str, words: list, positive: bool = True) -> list:
    out = []
    for w in words:
        try:
            v = int(w)
        except ValueError:
            v = -1
        if v < (1 if positive else 0):
            _fail(path, f"{where}: {key} value {w!r} is not a {'positive' if positive else 'non-negative'} integer")
        out.append(v)
    return out


def _parse_header(path: str, data: bytes) -> _Header:
    """Locate and check the header at the start of ``data``; parse it with pypcd4."""
    pypcd4 = _pypcd4()
    seen: dict = {}  # keyword -> (header line number, words)
    pos = 0
    line_no = 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            if not seen:
                _fail(path, "not a PCD file (no VERSION/FIELDS header)")
            _fail(path, "truncated: the header ends before its DATA line")
        text = data[pos:end].decode("latin-1").strip()
        pos = end + 1
        line_no += 1
        if not text or text.startswith("#"):
            continue
        words = text.split()
        kw = words[0].upper()
        if kw not in _KEYWORDS:
            if not seen:
                _fail(path, "not a PCD file (no VERSION/FIELDS header)")
            _fail(path, f"header line {line_no}: unknown keyword {words[0]!r}")
        if kw in seen:
            _fail(path, f"header line {line_no}: second {kw} line")
        seen[kw] = (line_no, words[1:])
        if kw == "DATA":
            break
    for kw in ("FIELDS", "SIZE", "TYPE", "POINTS"):
        if kw not in seen:
            _fail(path, f"PCD header has no {kw} line")
    names = seen["FIELDS"][1]
    nf = len(names)
    if nf == 0:
        _fail(path, f"header line {seen['FIELDS'][0]}: FIELDS lists no field")
    for kw in ("SIZE", "TYPE", "COUNT"):
        if kw in seen and len(seen[kw][1]) != nf:
            _fail(
                path,
                f"header line {seen[kw][0]}: {kw} has {len(seen[kw][1])} values for {nf} FIELDS ({' '.join(names)})",
            )
    sizes = _ints(path, f"header line {seen['SIZE'][0]}", "SIZE", seen["SIZE"][1])
    counts = _ints(path, f"header line {seen['COUNT'][0]}", "COUNT", seen["COUNT"][1]) if "COUNT" in seen else [1] * nf
    types = [t.upper() for t in seen["TYPE"][1]]
    for name, t, s in zip(names, types, sizes):
        if t not in "FUI" or len(t) != 1 or (t == "F" and s not in (4, 8)) or s not in (1, 2, 4, 8):
            _fail(
                path,
                f"header line {seen['TYPE'][0]}: field {name!r} has TYPE {t} SIZE {s}, which PCD does not "
                f"define (F 4, F 8, U/I 1, 2, 4, 8)",
            )
    (n,) = _ints(path, f"header line {seen['POINTS'][0]}", "POINTS", seen["POINTS"][1][:1] or ["?"], False)
    width = (
        _ints(path, f"header line {seen['WIDTH'][0]}", "WIDTH", seen["WIDTH"][1][:1] or ["?"], False)[0]
        if "WIDTH" in seen
        else n
    )
    height = (
        _ints(path, f"header line {seen['HEIGHT'][0]}", "HEIGHT", seen["HEIGHT"][1][:1] or ["?"], False)[0]
        if "HEIGHT" in seen
        else 1
    )
    if width * height != n:
        _fail(path, f"wrong counts: WIDTH {width} x HEIGHT {height} = {width * height}, but POINTS is {n}")
    viewpoint: tuple = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    if "VIEWPOINT" in seen:
        vp_line, vp = seen["VIEWPOINT"]
        try:
            viewpoint = tuple(float(v) for v in vp)
        except ValueError:
            viewpoint = ()
        if len(viewpoint) != 7:
            _fail(
                path, f"header line {vp_line}: VIEWPOINT needs 7 numbers (tx ty tz qw qx qy qz), got {' '.join(vp)!r}"
            )
    if "DATA" not in seen or not seen["DATA"][1]:
        _fail(path, "PCD header has no DATA line")
    encoding = seen["DATA"][1][0].lower()
    if encoding not in ENCODINGS:
        _fail(
            path,
            f"header line {seen['DATA'][0]}: unsupported DATA {seen['DATA'][1][0]!r} (expected one of "
            f"{', '.join(ENCODINGS)})",
        )
    keys = []
    for i, name in enumerate(names):
        if name == "_":
            keys.append(f"#pad{i}")
        elif name in keys:
            _fail(path, f"header line {seen['FIELDS'][0]}: field {name!r} is listed twice")
        else:
            keys.append(name)
    fields = tuple(_Field(nm, k, t, s, c) for nm, k, t, s, c in zip(names, keys, types, sizes, counts))
    # The library's own parse of the same header (its validation, its MetaData).
    lines = [
        f"FIELDS {' '.join(names)}",
        f"SIZE {' '.join(map(str, sizes))}",
        f"TYPE {' '.join(types)}",
        f"COUNT {' '.join(map(str, counts))}",
        f"WIDTH {width}",
        f"HEIGHT {height}",
        f"VIEWPOINT {' '.join(repr(v) for v in viewpoint)}",
        f"POINTS {n}",
        f"DATA {encoding}",
    ]
    try:
        meta = pypcd4.MetaData.parse_header(lines)
    except Exception as exc:  # pydantic.ValidationError
        msg = " ".join(str(exc).split())
        _fail(path, f"invalid PCD header ({msg[:200]})")
    return _Header(fields, n, width, height, viewpoint, encoding, pos, line_no, meta)


# ------------------------------------------------------------------------------------------ reading


@dataclass
class _PcdState:
    header: _Header
    head: bytes  # the header, byte for byte
    tail: bytes  # bytes after the data block
    pos_keys: tuple
    nrm_keys: tuple | None
    original: dict  # moved field key -> (N,) values as read (native type)
    records: np.ndarray | None = None  # binary: the records (file byte order)
    block: bytes = b""  # binary_compressed: the block as in the file
    raw: bytes = b""  # binary_compressed: the decompressed data
    offsets: dict = field(default_factory=dict)  # binary_compressed: field key -> offset in raw
    body: np.ndarray | None = None  # ascii: the data text (uint8)
    spans: dict = field(default_factory=dict)  # ascii: moved field key -> (starts, ends) of its tokens


def _roles(path: str, header: _Header) -> tuple:
    """(position field keys, normal field keys or None, attribute fields)."""
    named = header.by_name()
    for name in _POSITION:
        if name not in named:
            have = ", ".join(named) or "none"
            _fail(path, f"PCD file has no field {name!r} (fields: {have})")
        if named[name].count != 1:
            _fail(path, f"field {name!r} has COUNT {named[name].count}; a coordinate must have COUNT 1")
    nrm = next((t for t in _NORMALS if all(k in named and named[k].count == 1 for k in t)), None)
    moved = set(_POSITION) | set(nrm or ())
    attrs = [f for f in header.fields if not f.padding and f.name not in moved]
    return _POSITION, nrm, attrs


def _stack(columns: dict, keys: tuple, header: _Header) -> np.ndarray:
    named = header.by_name()
    dt = np.float32 if all(named[k].type == "F" and named[k].size == 4 for k in keys) else np.float64
    out = np.empty((len(columns[keys[0]]), 3), dtype=dt)
    for j, k in enumerate(keys):
        out[:, j] = columns[k]
    return out


def _binary_records(path: str, data: bytes, header: _Header) -> tuple:
    rec_dt = header.record
    need = header.n * rec_dt.itemsize
    have = len(data) - header.length
    if need > have:
        _fail(
            path,
            f"truncated: the header declares {header.n} points ({need} bytes of binary data), the "
            f"file has {have} bytes of data",
        )
    rec = np.frombuffer(data, dtype=rec_dt, count=header.n, offset=header.length)
    return rec, data[header.length + need :]


def _compressed(path: str, data: bytes, header: _Header) -> tuple:
    """(block bytes, decompressed bytes, field offsets, tail)."""
    import lzf

    off = header.length
    rec_size = header.record.itemsize
    expect = header.n * rec_size
    if header.n == 0 and len(data) - off < 8:
        return data[off:], b"", {}, b""
    if len(data) - off < 8:
        _fail(
            path, f"truncated: the binary_compressed block has no size words ({len(data) - off} bytes after the header)"
        )
    csize, usize = struct.unpack_from("<II", data, off)
    if usize != expect:
        _fail(
            path,
            f"wrong counts: the compressed block holds {usize} bytes of data, the header declares "
            f"{header.n} points of {rec_size} bytes ({expect})",
        )
    have = len(data) - off - 8
    if csize > have:
        _fail(path, f"truncated: the compressed block declares {csize} bytes, the file has {have}")
    try:
        raw = lzf.decompress(data[off + 8 : off + 8 + csize], usize) if usize else b""
    except ValueError as exc:
        _fail(path, f"corrupt compressed block ({exc})")
    if raw is None or len(raw) != usize:
        got = "more" if raw is None else str(len(raw))
        _fail(path, f"corrupt compressed block: it decompresses to {got} bytes, expected {usize}")
    offsets = {}
    pos = 0
    for f in header.fields:
        offsets[f.key] = pos
        pos += header.n * f.size * f.count
    return data[off : off + 8 + csize], raw, offsets, data[off + 8 + csize :]


def _compressed_column(raw: bytes, f: _Field, offset: int, n: int) -> np.ndarray:
    col = np.frombuffer(raw, dtype="<" + f.code, count=n * f.count, offset=offset)
    col = col.astype(f.dtype)
    return col.reshape(n, f.count) if f.count > 1 else col


def _ascii_columns(path: str, data: bytes, header: _Header, moved: tuple) -> tuple:
    """(columns by field key, body, token spans of the moved fields)."""
    n = header.n
    body = np.frombuffer(data, dtype=np.uint8, offset=header.length)
    tok = _text.Tokens(body)
    ncol = sum(f.count for f in header.fields)
    rows = np.flatnonzero(tok.per_line > 0)
    first = header.n_lines + 1  # file line number of body line 0
    bad = np.flatnonzero(tok.per_line[rows[:n]] != ncol)
    if bad.size:
        k = int(bad[0])
        _fail(
            path,
            f"line {first + int(rows[k])}: point {k} has {int(tok.per_line[rows[k]])} values, expected "
            f"{ncol} (do FIELDS and COUNT match the data?)",
        )
    if len(rows) < n:
        _fail(path, f"truncated: the header declares {n} points, the file holds {len(rows)} lines of points")
    if len(rows) > n:
        _fail(path, f"wrong counts: the file holds {len(rows)} lines of points, the header declares {n} (POINTS)")
    col_of = {}
    j = 0
    for f in header.fields:
        col_of[f.key] = j
        j += f.count
    try:
        values = _text.parse_numbers(body, tok.starts, tok.ends).reshape(n, ncol)
    except _text.BadToken as exc:
        k, c = divmod(exc.index, ncol)
        name = next(f.name for f in reversed(header.fields) if col_of[f.key] <= c)
        _fail(
            path,
            f"line {first + int(rows[k])}: point {k} field {name!r} is not a number: {tok.text(body, exc.index)!r}",
        )
    columns = {}
    for f in header.fields:
        c0 = col_of[f.key]
        dt = f.dtype
        if dt.kind != "f" and dt.itemsize == 8:  # beyond float64's exact integers: parse as integers
            idx = (np.arange(n)[:, None] * ncol + c0 + np.arange(f.count)).ravel()
            try:
                v = _text.parse_numbers(body, tok.starts[idx], tok.ends[idx], dtype=dt).reshape(n, f.count)
            except _text.BadToken as exc:
                k = exc.index // f.count
                _fail(
                    path,
                    f"line {first + int(rows[k])}: point {k} field {f.name!r} is not a valid {dt.name}: "
                    f"{tok.text(body, int(idx[exc.index]))!r}",
                )
        else:
            v = values[:, c0 : c0 + f.count]
            if dt.kind != "f":
                info = np.iinfo(dt)
                wrong = ((v != np.round(v)) | (v < info.min) | (v > info.max)).any(axis=1)
                if wrong.any():
                    k = int(np.flatnonzero(wrong)[0])
                    _fail(
                        path,
                        f"line {first + int(rows[k])}: point {k} field {f.name!r} = "
                        f"{v[k].tolist() if f.count > 1 else float(v[k, 0])!r} is not a valid {dt.name}",
                    )
            with np.errstate(over="ignore", invalid="ignore"):
                v = v.astype(dt)
        columns[f.key] = v if f.count > 1 else np.ascontiguousarray(v[:, 0])
    spans = {}
    for key in moved:
        idx = np.arange(n) * ncol + col_of[key]
        spans[key] = (tok.starts[idx], tok.ends[idx])
    return columns, body, spans


def read(path: str) -> Geometry:
    """Read a PCD file (see :func:`metadeform.io.read` and the module docstring)."""
    with builtins.open(path, "rb") as f:
        data = f.read()
    header = _parse_header(path, data)
    pos, nrm, attr_fields = _roles(path, header)
    moved = pos + (nrm or ())
    n = header.n
    state = _PcdState(header=header, head=data[: header.length], tail=b"", pos_keys=pos, nrm_keys=nrm, original={})
    if header.encoding == "binary":
        rec, state.tail = _binary_records(path, data, header)
        state.records = rec

        def column(f: _Field) -> np.ndarray:
            return np.ascontiguousarray(rec[f.key], dtype=f.dtype)
    elif header.encoding == "binary_compressed":
        state.block, state.raw, state.offsets, state.tail = _compressed(path, data, header)

        def column(f: _Field) -> np.ndarray:
            return _compressed_column(state.raw, f, state.offsets[f.key], n)
    else:
        columns, state.body, state.spans = _ascii_columns(path, data, header, moved)

        def column(f: _Field) -> np.ndarray:
            return columns[f.key]

    named = header.by_name()
    state.original = {k: column(named[k]) for k in moved}
    points = _stack(state.original, pos, header)
    normals = _stack(state.original, nrm, header) if nrm else None
    attributes = {f.name: column(f) for f in attr_fields}
    return Geometry(points, normals, attributes=attributes, format="pcd", source=path, _state=state)


# ------------------------------------------------------------------------------------------ writing


def _typed(values: np.ndarray, fields: list, start: int, name: str) -> list:
    """The three columns of ``values`` (N, 3) stored in the fields' types, checked to fit."""
    return [store(values[:, j], f.dtype, start, name, column=f.name) for j, f in enumerate(fields)]


def _updates(
    header: _Header,
    pos: tuple,
    nrm: tuple | None,
    points: np.ndarray,
    normals: np.ndarray | None,
    old: Any,
    start: int = 0,
) -> list:
    """``[(field key, new values, changed mask)]`` of the moved fields; ``old(key)`` gives the file's values."""
    named = header.by_name()
    out = []
    parts = [(pos, points, "points")]
    if nrm is not None and normals is not None:
        parts.append((nrm, normals, "normals"))
    for keys, arr, label in parts:
        cols = _typed(np.asarray(arr), [named[k] for k in keys], start, label)
        for key, new in zip(keys, cols):
            mask = _text.changed(new, np.asarray(old(key), dtype=new.dtype))
            if mask.any():
                out.append((key, new, mask))
    return out


def _check_rows(state: _PcdState, geometry: Geometry) -> None:
    n = state.header.n
    if geometry.points.shape[0] != n:
        raise InputError(f"geometry.points: expected {n} rows (the file's points), got {geometry.points.shape[0]}")
    if geometry.normals is not None and geometry.normals.shape[0] != n:
        raise InputError(f"geometry.normals: expected {n} rows (the file's points), got {geometry.normals.shape[0]}")


def _patch(rec: np.ndarray, updates: list) -> None:
    for key, new, mask in updates:
        col = rec[key]
        col[mask] = new[mask]


def _write_same(geometry: Geometry, state: _PcdState, f: IO[bytes]) -> None:
    import lzf

    _check_rows(state, geometry)
    header = state.header
    ups = _updates(header, state.pos_keys, state.nrm_keys, geometry.points, geometry.normals, state.original.get)
    f.write(state.head)
    if header.encoding == "binary":
        assert state.records is not None
        if ups:
            rec = state.records.copy()
            _patch(rec, ups)
            f.write(rec.tobytes())
        else:
            f.write(state.records.tobytes())
    elif header.encoding == "binary_compressed":
        if ups:
            raw = bytearray(state.raw)
            named = header.by_name()
            for key, new, mask in ups:
                col = np.frombuffer(raw, dtype="<" + named[key].code, count=header.n, offset=state.offsets[key])
                col[mask] = new[mask]
            comp = lzf.compress(bytes(raw), len(raw) + len(raw) // 16 + 64)
            if comp is None:  # pragma: no cover - LZF never grows data by more than 1/32
                raise FormatError(f"{geometry.source}: LZF could not compress the data block")
            f.write(struct.pack("<II", len(comp), len(raw)))
            f.write(comp)
        else:
            f.write(state.block)
    else:
        assert state.body is not None
        if ups:
            start_parts, end_parts, text_parts = [], [], []
            for key, new, mask in ups:
                rows = np.flatnonzero(mask)
                starts, ends = state.spans[key]
                start_parts.append(starts[rows])
                end_parts.append(ends[rows])
                text_parts.append(_text.format_values(new[rows]))
            starts_all = np.concatenate(start_parts)
            order = np.argsort(starts_all, kind="stable")
            body = _text.splice(
                state.body, starts_all[order], np.concatenate(end_parts)[order], np.concatenate(text_parts)[order]
            )
            f.write(body.tobytes())
        else:
            f.write(state.body.tobytes())
    f.write(state.tail)


def _fresh_fields(geometry: Geometry) -> list:
    """``[(name, (N, k) or (N,) values, numpy code)]`` of a fresh write."""
    out = [(k, geometry.points[:, j], geometry.points.dtype.str[1:]) for j, k in enumerate(_POSITION)]
    if geometry.normals is not None:
        out += [(k, geometry.normals[:, j], geometry.normals.dtype.str[1:]) for j, k in enumerate(_NORMALS[0])]
    for name, values in geometry.attributes.items():
        if _holds(name, values):
            out.append((name, values, values.dtype.str[1:]))
    return out


def _write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    pypcd4 = _pypcd4()
    n = len(geometry)
    cols = _fresh_fields(geometry)
    counts = [1 if np.ndim(v) == 1 else int(np.shape(v)[1]) for _, v, _ in cols]
    meta = pypcd4.MetaData.model_validate(
        {
            "fields": tuple(name for name, _, _ in cols),
            "size": tuple(int(code[1:]) for _, _, code in cols),
            "type": tuple("F" if code[0] == "f" else code[0].upper() for _, _, code in cols),
            "count": tuple(counts),
            "points": n,
            "width": n,
            "height": 1,
            "data": pypcd4.Encoding.BINARY,
        }
    )
    rec = np.empty(
        n,
        dtype=[
            (f"f{i}", "<" + code, (k,)) if k > 1 else (f"f{i}", "<" + code)
            for i, ((_, _, code), k) in enumerate(zip(cols, counts))
        ],
    )
    for i, (_, values, _) in enumerate(cols):
        rec[f"f{i}"] = values
    f.write(meta.compose_header(pypcd4.Encoding.BINARY).encode("ascii"))
    f.write(rec.tobytes())


def write(geometry: Geometry, path: str) -> None:
    """Write ``geometry`` to a PCD file at ``path`` (see the module docstring).

    A geometry read from a PCD file is written in the file's own encoding with its header and every
    field kept; other geometries are written fresh as ``DATA binary``.

    Raises
    ------
    InputError
        A moved coordinate (or normal) that does not fit its field's type, or rows that do not
        match the file the geometry was read from.
    """
    state = geometry._state if isinstance(geometry._state, _PcdState) else None
    with builtins.open(path, "wb") as f:
        if state is None:
            _write_fresh(geometry, f)
        else:
            _write_same(geometry, state, f)
        sync(f)


def _holds(name: str, values: np.ndarray) -> bool:
    dt = values.dtype
    if name in _RESERVED or name == "_" or not _NAME.fullmatch(name):
        return False
    if dt.kind not in "iuf" or dt.itemsize not in (1, 2, 4, 8) or (dt.kind == "f" and dt.itemsize < 4):
        return False
    return values.ndim == 1 or (values.ndim == 2 and values.shape[1] >= 1)


def lost(geometry: Geometry) -> list[str]:
    """What a fresh PCD write of ``geometry`` cannot hold: faces, and attributes of a type PCD has
    no code for or with a name that cannot be a PCD field."""
    return lost_except(geometry, normals=True, faces=False, attributes=_holds)


# ---------------------------------------------------------------------------------------- streaming


class _Abort(Exception):
    pass


class _PcdWriter(CommittingWriter):
    """Writes a binary PCD chunk by chunk: header, records with new positions, trailing bytes."""

    def __init__(self, reader: _PcdReader, path: str):
        self._reader = reader
        self._path = os.fspath(path)
        self._next = 0
        self._done = False
        self._stack = contextlib.ExitStack()
        try:
            tmp = self._stack.enter_context(atomic_path(self._path, suffix=".pcd"))
            self._f = self._stack.enter_context(builtins.open(tmp, "wb"))
            self._f.write(reader._head)
        except BaseException:
            self._stack.close()
            raise

    def write(self, chunk: Chunk, points: np.ndarray | None, normals: np.ndarray | None = None) -> None:
        """Write the records of ``chunk`` (from this writer's reader, in order) with new positions
        (``points=None``: its records were deformed in place)."""
        if self._done:
            raise InputError(f"{self._path}: the writer is closed")
        rec = chunk.raw
        if not isinstance(rec, np.ndarray) or rec.dtype != self._reader._header.record:
            raise InputError(f"chunk: not a chunk of {self._reader.source}")
        if chunk.start != self._next:
            raise InputError(
                f"chunk: starts at point {chunk.start}, expected {self._next} (chunks must be written in order)"
            )
        if points is None:
            check_records(chunk, rec)
            self._f.write(rec.data)
            self._next += len(rec)
            return
        pts = np.asarray(points)
        if pts.shape != (len(rec), 3):
            raise InputError(f"points: expected shape ({len(rec)}, 3) for the chunk, got {tuple(pts.shape)}")
        nrm = None if normals is None else np.asarray(normals)
        if nrm is not None and nrm.shape != (len(rec), 3):
            raise InputError(f"normals: expected shape ({len(rec)}, 3) for the chunk, got {tuple(nrm.shape)}")
        r = self._reader
        ups = _updates(r._header, r._pos, r._nrm, pts, nrm, lambda key: rec[key], chunk.start)
        if ups:
            rec = np.array(rec)
            _patch(rec, ups)
        self._f.write(rec.tobytes())
        self._next += len(rec)

    def commit(self) -> None:
        """Write the trailing bytes and rename the file onto the target."""
        if self._done:
            return
        n = self._reader.n_points
        if self._next != n:
            self.abort()
            raise InputError(f"{self._path}: only {self._next} of the {n} points were written; nothing was written")
        try:
            with builtins.open(self._reader.source, "rb") as src:
                src.seek(self._reader._data_end)
                while block := src.read(1 << 20):
                    self._f.write(block)
            sync(self._f)
        except BaseException:
            self.abort()
            raise
        self._done = True
        self._stack.close()

    def abort(self) -> None:
        """Remove the temporary file; the target is not touched."""
        if self._done:
            return
        self._done = True
        with contextlib.suppress(_Abort):
            self._stack.__exit__(_Abort, _Abort(), None)


class _PcdReader:
    """A :class:`~metadeform.io.ChunkReader` over the memory-mapped records of a binary PCD."""

    def __init__(self, path: str, header: _Header, head: bytes, size: int):
        pos, nrm, attrs = _roles(path, header)
        rec_dt = header.record
        need = header.n * rec_dt.itemsize
        if need > size - header.length:
            _fail(
                path,
                f"truncated: the header declares {header.n} points ({need} bytes of binary data), the "
                f"file has {size - header.length} bytes of data",
            )
        self.format = "pcd"
        self.source = path
        self.n_points = header.n
        self.has_normals = nrm is not None
        self.attributes = {f.name: f.dtype for f in attrs}
        self._header, self._head, self._pos, self._nrm, self._attrs = header, head, pos, nrm, attrs
        self._data_end = header.length + need
        self._rec: np.ndarray | None = (
            RecordFile(path, rec_dt, header.length, header.n)  # type: ignore[assignment]
            if header.n
            else np.empty(0, rec_dt)
        )

    def chunks(self, size: int = DEFAULT_CHUNK) -> Iterator[Chunk]:
        """Consecutive chunks of at most ``size`` points."""
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise InputError(f"size: expected a positive number of points, got {size!r}")
        if self._rec is None:
            raise InputError(f"{self.source}: the reader is closed")
        rec_all = self._rec

        def stack(keys: tuple, rec: np.ndarray) -> np.ndarray:
            return _stack({k: rec[k] for k in keys}, keys, self._header)

        def attributes(rec: np.ndarray) -> dict[str, np.ndarray]:
            return {f.name: np.ascontiguousarray(rec[f.key], dtype=f.dtype) for f in self._attrs}

        for start in range(0, self.n_points, int(size)):
            rec = rec_all[start : start + int(size)]
            writable = isinstance(rec, np.ndarray) and rec.flags.writeable and rec.flags.c_contiguous
            yield Chunk(
                start,
                functools.partial(stack, self._pos, rec),
                functools.partial(stack, self._nrm, rec) if self._nrm else None,
                LazyAttributes(functools.partial(attributes, rec)),
                raw=rec,
                records=Records(rec, self._pos, self._nrm) if writable else None,
            )

    def writer(self, path: str) -> _PcdWriter:
        """A writer of a binary PCD like this one, with new positions (see :class:`_PcdWriter`)."""
        return _PcdWriter(self, path)

    def close(self) -> None:
        if isinstance(self._rec, RecordFile):
            self._rec.close()
        self._rec = None

    def __enter__(self) -> _PcdReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open(path: str) -> ChunkReader:
    """Open a PCD file for streaming (see the module docstring): binary files are memory-mapped
    and read chunk by chunk; ascii and binary_compressed files are read whole (one chunk)."""
    from ._whole import WholeFileReader

    size = os.path.getsize(path)
    with builtins.open(path, "rb") as f:
        prefix = f.read(_MAX_HEADER)
    try:
        header = _parse_header(path, prefix)
    except FormatError:
        if size > len(prefix) and b"DATA" not in prefix:
            _fail(path, f"no DATA line in the first {_MAX_HEADER} bytes (not a PCD file?)")
        raise
    if header.encoding != "binary":
        return WholeFileReader(read(path), FORMAT)
    return _PcdReader(path, header, prefix[: header.length], size)


FORMAT = Format(
    "pcd",
    (".pcd",),
    read,
    write,
    lost,
    open,
    "PCL point cloud data: ascii, binary, binary_compressed; every field kept; binary streamed",
)
