"""PCD files (the Point Cloud Library's format): ``DATA ascii``, ``binary`` and ``binary_compressed``.

The header's values are held in pypcd4's header model (:class:`pypcd4.MetaData`, which validates
them; this module checks the header line by line first, so that every message names its line)
and fresh headers are composed by it (``MetaData.compose_header``); the data block with numpy:
``binary`` records as a structured array (:func:`numpy.frombuffer`, or read a slice at a time when
streaming), ``binary_compressed`` with :mod:`lzf` (the LZF codec pypcd4 uses) and ``ascii`` with
one vectorized parse of the text (:mod:`metadeform.io._text`).

What a geometry holds
---------------------
* ``points``: the ``x y z`` fields, in any letter case (PDAL's writers.pcd names them ``X Y Z``;
  a field of the exact name wins over another spelling); float32 when all three are ``F 4``,
  float64 otherwise.
* ``normals``: ``normal_x normal_y normal_z`` (PCL's names) or ``nx ny nz``, in any letter case
  (``Normal_X``), typed like points.
* ``attributes``: every other field, in its own type: ``F``/``U``/``I`` of 1, 2, 4 or 8 bytes.
  A field with ``COUNT k > 1`` is an ``(N, k)`` attribute. PCL's packed ``rgb`` (or ``rgba``) stays
  the one float32 (uint32) field it is. Padding fields named ``_`` are not attributes (their bytes
  are kept by a same-format write).
* ``metadata``: ``pcd/layout``, JSON of ``VERSION``, ``FIELDS`` as spelled, ``SIZE``, ``TYPE``,
  ``COUNT``, ``DATA`` and the header's lines as in the file (how the file is laid out: no other
  format reports it lost); ``pcd/header``, JSON of ``WIDTH``, ``HEIGHT`` and ``VIEWPOINT`` where
  the cloud is organized (``HEIGHT > 1``) or the viewpoint is not the identity: content that a
  conversion to another format lists as lost. npz holds both, so PCD -> npz -> PCD keeps them.

The header against the data
----------------------------
Before anything is read into a geometry (and before a streaming writer exists), the header's
counts are checked against the bytes: ``WIDTH x HEIGHT`` is ``POINTS``; ``binary``: the data after
the header are exactly ``POINTS`` records of the declared fields (fewer bytes: truncated; more:
refused, naming how many bytes lie past the last point); ``binary_compressed``: the uncompressed
size word is ``POINTS`` times the record size, the compressed one the bytes that follow the size
words (the block ends the file), and the block decompresses to exactly that size; ``ascii``: one
line of ``sum(COUNT)`` values per point, ``POINTS`` lines (blank lines aside). Each mismatch is one
:class:`~metadeform.errors.FormatError` line naming the file, the element and what was found.

Writing back (same format)
--------------------------
The header is written back byte for byte (comments, ``VERSION``, ``VIEWPOINT``, ``WIDTH`` and
``HEIGHT`` of an organized cloud, field order), with the same ``DATA`` encoding; only the values of
``x y z`` (and the normal fields) that changed are replaced, stored in the field's type (a float32
coordinate that overflows, or an integer one out of its range, is an :class:`InputError` naming the
point). ``binary``: every other byte of the file is kept, padding fields included.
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
``WIDTH N HEIGHT 1`` and the identity ``VIEWPOINT``. A geometry with a ``pcd/layout`` item (a
PCD's, carried through npz) is written as that PCD was: its ``DATA`` encoding, positions and
normals spelled as there, ``WIDTH``/``HEIGHT`` and ``VIEWPOINT`` from ``pcd/header`` (while
``WIDTH x HEIGHT`` still counts the points); where the geometry has exactly the layout's fields
(each attribute of its declared type), in their order, padding included (zeros), and with the
header's lines byte for byte when every header value is the file's. PCD -> npz -> PCD gives back
``binary`` files byte for byte, ``binary_compressed`` ones too where the file's LZF block came from
the same codec (pypcd4's), ``ascii`` ones value for value (each value in its shortest text).

:func:`lost` names what cannot be written: faces, attributes whose type PCD has no code for
(bool, float16, complex, strings, 64-bit values beyond ``I``/``U``/``F`` 8), attributes whose
names cannot be a PCD field name (whitespace or other characters outside
``A-Z a-z 0-9 _ . - + ? *``, ``_`` alone, or ``x``, ``y``, ``z``, ``normal_x`` ...), and metadata
other than the PCD items.

Streaming
---------
:func:`open` reads the data block of a ``binary`` PCD a slice of records at a time
(:class:`metadeform.io._records.RecordFile`, with the record type derived from the header) and yields
chunks of records; its writer writes the header, then
each chunk's records with the new positions, to a temporary file
renamed on commit. Memory: one chunk (its records plus float64 copies of its positions, normals and
attributes), whatever the file size. ``ascii`` and ``binary_compressed`` files are read whole and
served as one chunk (:class:`metadeform.io._whole.WholeFileReader`): LZF has no random access, and
text needs the whole-file tokenization to keep the exact text.
"""

from __future__ import annotations

import builtins
import contextlib
import functools
import json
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

__all__ = ["ENCODINGS", "FORMAT", "lost", "open", "read", "write_same", "write_fresh"]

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
    return require("pypcd4", "metadeform.io.pcd", "pip install 'metadeform[scans]'")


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
    """A PCD header: its values in pypcd4's header model, and where the fields lie."""

    meta: Any  # pypcd4.MetaData: FIELDS (as spelled, "_" for padding), SIZE, TYPE, COUNT, WIDTH, HEIGHT, ...
    fields: tuple  # one _Field per FIELDS entry (the record keys: padding fields numbered)
    length: int  # bytes up to and including the newline after the DATA line
    n_lines: int  # lines in the header
    version: str  # VERSION as spelled ("" without one); pypcd4's model holds only ".7" and "0.7"

    @property
    def n(self) -> int:
        return int(self.meta.points)

    @property
    def width(self) -> int:
        return int(self.meta.width)

    @property
    def height(self) -> int:
        return int(self.meta.height)

    @property
    def viewpoint(self) -> tuple:
        return tuple(self.meta.viewpoint)

    @property
    def encoding(self) -> str:
        return str(self.meta.data.value)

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
    """Locate and check the header at the start of ``data`` (line by line: every message names the
    line) and hold its values in pypcd4's header model (:func:`_metadata_model`)."""
    seen: dict = {}  # keyword -> (header line number, words)
    pos = 0
    line_no = 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            if not seen:
                _fail(path, "not a PCD file (no VERSION/FIELDS header)")
            _fail(path, "truncated: the header ends before its DATA line")
        raw = data[pos:end]
        text = raw.decode("latin-1").strip()
        pos = end + 1
        line_no += 1
        if text.startswith("#"):  # a comment: free text, in UTF-8 (as pypcd4 reads the header)
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError:
                _fail(path, f"header line {line_no}: a comment that is not UTF-8 text: {text[:60]!a}")
        if not text or text.startswith("#"):
            continue
        words = text.split()
        kw = words[0].upper()
        if kw not in _KEYWORDS:
            if not seen:
                _fail(path, "not a PCD file (no VERSION/FIELDS header)")
            _fail(path, f"header line {line_no}: unknown keyword {words[0]!r}")
        if not raw.isascii():
            _fail(path, f"header line {line_no}: a byte that is not ASCII in {text[:60]!r}")
        if kw in seen:
            _fail(path, f"header line {line_no}: second {kw} line")
        # PCD 0.7: the entries in this order, VIEWPOINT optional (it defaults to the identity)
        at = _KEYWORDS.index(kw)
        missing = [k for k in _KEYWORDS[:at] if k not in seen and k != "VIEWPOINT"]
        later = [k for k in seen if _KEYWORDS.index(k) > at]
        if missing or later:
            where = f"where {missing[0]} belongs" if missing else f"after {later[0]}"
            _fail(path, f"header line {line_no}: {kw} {where} (PCD 0.7: {' '.join(_KEYWORDS)}, in this order)")
        if kw == "VERSION" and words[1:] not in (["0.7"], [".7"]):
            _fail(path, f"header line {line_no}: VERSION {' '.join(words[1:])!r}, expected 0.7 (or .7)")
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
        if len(viewpoint) != 7 or not all(np.isfinite(viewpoint)):
            _fail(
                path,
                f"header line {vp_line}: VIEWPOINT needs 7 finite numbers (tx ty tz qw qx qy qz), got {' '.join(vp)!r}",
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
    version = seen["VERSION"][1][0] if seen.get("VERSION", (0, []))[1] else ""
    try:
        meta = _metadata_model(names, sizes, types, counts, n, width, height, viewpoint, encoding, version)
    except Exception as exc:  # pydantic.ValidationError
        msg = " ".join(str(exc).split())
        _fail(path, f"invalid PCD header ({msg[:200]})")
    return _Header(meta, fields, pos, line_no, version)


def _metadata_model(
    names: Any,
    sizes: Any,
    types: Any,
    counts: Any,
    n: int,
    width: int,
    height: int,
    viewpoint: Any,
    encoding: str,
    version: str = "",
) -> Any:
    """The header's values as pypcd4's header model (:class:`pypcd4.MetaData`), validated by it;
    a VERSION it does not model (0.5, 0.6) is left at its default."""
    pypcd4 = _pypcd4()
    values = {
        "fields": tuple(names),
        "size": tuple(int(v) for v in sizes),
        "type": tuple(types),
        "count": tuple(int(v) for v in counts),
        "points": n,
        "width": width,
        "height": height,
        "viewpoint": tuple(float(v) for v in viewpoint),
        "data": pypcd4.Encoding(encoding),
    }
    if version in (".7", "0.7"):
        values["version"] = version
    return pypcd4.MetaData.model_validate(values)


# ------------------------------------------------------------------------------------------ reading


@dataclass
class _PcdState:
    header: _Header
    head: bytes  # the header, byte for byte
    pos_keys: tuple
    nrm_keys: tuple | None
    original: dict  # moved field key -> (N,) values as read (native type)
    records: np.ndarray | None = None  # binary: the records (file byte order)
    block: bytes = b""  # binary_compressed: the block as in the file
    raw: bytes = b""  # binary_compressed: the decompressed data
    offsets: dict = field(default_factory=dict)  # binary_compressed: field key -> offset in raw
    body: np.ndarray | None = None  # ascii: the data text (uint8)
    spans: dict = field(default_factory=dict)  # ascii: moved field key -> (starts, ends) of its tokens


def _spelled(named: dict, name: str) -> str | None:
    """The field that is ``name`` in any letter case (PDAL writes ``X Y Z``; ``Normal_X``...): the
    field of that exact name, else the one field whose name folds to it; None where there is none
    or several."""
    if name in named:
        return name
    found = [k for k in named if k.lower() == name]
    return found[0] if len(found) == 1 else None


def _roles(path: str, header: _Header) -> tuple:
    """(position field keys, normal field keys or None, attribute fields); the keys as the file
    spells them."""
    named = header.by_name()
    pos = []
    for name in _POSITION:
        key = _spelled(named, name)
        if key is None:  # (one letter has two cases: never two candidates)
            have = ", ".join(named) or "none"
            _fail(path, f"PCD file has no field {name!r} (fields: {have})")
        if named[key].count != 1:
            _fail(path, f"field {key!r} has COUNT {named[key].count}; a coordinate must have COUNT 1")
        pos.append(key)
    nrm = None
    for triple in _NORMALS:
        keys = tuple(_spelled(named, k) for k in triple)
        if all(k is not None and named[k].count == 1 for k in keys):
            nrm = keys
            break
    moved = set(pos) | set(nrm or ())
    attrs = [f for f in header.fields if not f.padding and f.name not in moved]
    return tuple(pos), nrm, attrs


def _stack(columns: dict, keys: tuple, header: _Header) -> np.ndarray:
    named = header.by_name()
    dt = np.float32 if all(named[k].type == "F" and named[k].size == 4 for k in keys) else np.float64
    out = np.empty((len(columns[keys[0]]), 3), dtype=dt)
    for j, k in enumerate(keys):
        out[:, j] = columns[k]
    return out


def _check_binary_size(path: str, header: _Header, have: int) -> None:
    """The bytes after the header of a binary PCD are exactly POINTS records."""
    size = header.record.itemsize
    need = header.n * size
    if need > have:
        _fail(
            path,
            f"truncated: the header declares {header.n} points ({need} bytes of binary data), the "
            f"file has {have} bytes of data",
        )
    if have > need:
        more = have - need
        whole = f", {more // size} more records" if size and more >= size else ""
        _fail(
            path,
            f"wrong counts: the header declares {header.n} points (POINTS, {need} bytes of binary data), the "
            f"file has {have} bytes of data ({more} bytes past the last point{whole})",
        )


def _binary_records(path: str, data: bytes, header: _Header) -> np.ndarray:
    _check_binary_size(path, header, len(data) - header.length)
    return np.frombuffer(data, dtype=header.record, count=header.n, offset=header.length)


def _compressed(path: str, data: bytes, header: _Header) -> tuple:
    """(block bytes, decompressed bytes, field offsets): the size words checked against the file
    (the block ends the file) and the declared layout."""
    import lzf

    off = header.length
    rec_size = header.record.itemsize
    expect = header.n * rec_size
    if header.n == 0 and len(data) == off:
        return b"", b"", {}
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
    if csize < have:
        _fail(
            path,
            f"wrong length: the compressed block declares {csize} bytes, the file has {have} after its "
            f"size words ({have - csize} bytes past the block)",
        )
    if usize and not csize:
        _fail(path, f"corrupt compressed block: 0 bytes for {usize} bytes of data")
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
    return data[off : off + 8 + csize], raw, offsets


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
        if dt.kind != "f":  # integer fields: plain integers of the field's type (no '1.0', no '-0' unsigned)
            idx = (np.arange(n)[:, None] * ncol + c0 + np.arange(f.count)).ravel()
            wide = np.uint64 if dt == np.uint64 else np.int64
            try:
                v = _text.parse_numbers(body, tok.starts[idx], tok.ends[idx], dtype=wide).reshape(n, f.count)
                wrong = np.zeros(n, dtype=bool)
                if dt.kind == "u":
                    wrong |= (body[tok.starts[idx]] == ord("-")).reshape(n, f.count).any(axis=1)
                if dt.itemsize < 8:
                    info = np.iinfo(dt)
                    wrong |= ((v < info.min) | (v > info.max)).any(axis=1)
            except _text.BadToken as exc:
                wrong = np.zeros(n, dtype=bool)
                wrong[exc.index // f.count] = True
            if wrong.any():
                k = int(np.flatnonzero(wrong)[0])
                text = " ".join(tok.text(body, int(t)) for t in idx[k * f.count : (k + 1) * f.count])
                _fail(
                    path, f"line {first + int(rows[k])}: point {k} field {f.name!r} = {text!r} is not a valid {dt.name}"
                )
            v = v.astype(dt)
        else:
            v = values[:, c0 : c0 + f.count]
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
    state = _PcdState(header=header, head=data[: header.length], pos_keys=pos, nrm_keys=nrm, original={})
    if header.encoding == "binary":
        rec = _binary_records(path, data, header)
        state.records = rec

        def column(f: _Field) -> np.ndarray:
            return np.ascontiguousarray(rec[f.key], dtype=f.dtype)
    elif header.encoding == "binary_compressed":
        state.block, state.raw, state.offsets = _compressed(path, data, header)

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
    return Geometry(
        points,
        normals,
        attributes=attributes,
        metadata=_metadata(data, header),
        format="pcd",
        source=path,
        _state=state,
    )


# ----------------------------------------------------------------------------------------- metadata

#: The metadata items of a PCD file (:attr:`Geometry.metadata`): its header's layout, and the
#: header values that are content (an organized cloud's WIDTH x HEIGHT, the sensor's VIEWPOINT).
LAYOUT, HEADER = "pcd/layout", "pcd/header"
_IDENTITY = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _metadata(data: bytes, header: _Header) -> dict[str, bytes]:
    """``pcd/layout``: JSON of VERSION, FIELDS as spelled, SIZE, TYPE, COUNT, DATA and the header's
    lines as in the file (comments included): how a fresh PCD write gives back this file.
    ``pcd/header``: JSON of WIDTH, HEIGHT and VIEWPOINT, where the cloud is organized
    (HEIGHT > 1) or the viewpoint is not the identity (what another format would lose)."""
    fields = header.fields
    layout = {
        "VERSION": header.version or None,
        "FIELDS": [f.name for f in fields],
        "SIZE": [f.size for f in fields],
        "TYPE": [f.type for f in fields],
        "COUNT": [f.count for f in fields],
        "DATA": header.encoding,
        "lines": data[: header.length].decode("latin-1").split("\n")[:-1],
    }
    out = {LAYOUT: json.dumps(layout).encode()}
    if header.height != 1 or header.viewpoint != _IDENTITY:
        content = {"WIDTH": header.width, "HEIGHT": header.height, "VIEWPOINT": list(header.viewpoint)}
        out[HEADER] = json.dumps(content).encode()
    return out


def _metadata_json(geometry: Geometry, key: str) -> Any:
    raw = geometry.metadata.get(key)
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except ValueError as exc:
        raise InputError(f"metadata[{key!r}]: not JSON ({exc})") from None


def _layout(geometry: Geometry) -> _Header | None:
    """The header of the geometry's ``pcd/layout`` item, parsed; None without one."""
    spec = _metadata_json(geometry, LAYOUT)
    if spec is None:
        return None
    where = f"metadata[{LAYOUT!r}]"
    lines = spec.get("lines") if isinstance(spec, dict) else None
    if not isinstance(lines, list) or not all(isinstance(v, str) and "\n" not in v for v in lines):
        raise InputError(f"{where}: expected a JSON object with the header's 'lines'")
    try:
        return _parse_header(where, ("\n".join(lines) + "\n").encode("latin-1"))
    except UnicodeEncodeError:
        raise InputError(f"{where}: a header line has characters beyond latin-1") from None
    except FormatError as exc:
        raise InputError(str(exc)) from None


def _organization(geometry: Geometry, n: int) -> tuple[int, int, tuple]:
    """WIDTH, HEIGHT and VIEWPOINT of a fresh write: the ``pcd/header`` item's (its WIDTH x
    HEIGHT where it still counts the points), else ``n`` x 1 and the identity."""
    content = _metadata_json(geometry, HEADER)
    if content is None:
        return n, 1, _IDENTITY
    where = f"metadata[{HEADER!r}]"
    try:
        width, height = int(content["WIDTH"]), int(content["HEIGHT"])
        viewpoint = tuple(float(v) for v in content["VIEWPOINT"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: expected a JSON object with WIDTH, HEIGHT and VIEWPOINT") from None
    if len(viewpoint) != 7:
        raise InputError(f"{where}: VIEWPOINT needs 7 numbers (tx ty tz qw qx qy qz)")
    if width * height != n or width < 0 or height < 0:
        width, height = n, 1  # the cloud was cut or grown: no longer that grid
    return width, height, viewpoint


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


def _fresh_columns(geometry: Geometry, layout: _Header | None) -> list[tuple[_Field, np.ndarray | None]]:
    """The fields of a fresh write and their (N,) or (N, k) values (None: padding).

    ``x y z`` in the points' type, ``normal_x normal_y normal_z`` when there are normals, then
    every attribute PCD can hold (:func:`_holds`), as a field of its type and count. With a
    ``layout`` (a PCD's header): positions and normals spelled as there (``X Y Z``), and where the
    geometry has exactly its fields, each attribute of its declared type and count, the layout's
    fields in its order, padding included, positions and normals stored in their declared types."""
    points, normals = geometry.points, geometry.normals
    pos_names, nrm_names = _POSITION, _NORMALS[0]
    if layout is not None:
        pos_names, nrm, _ = _roles(f"metadata[{LAYOUT!r}]", layout)
        nrm_names = nrm or nrm_names
    cols: dict[str, tuple[np.ndarray, str]] = {k: (points[:, j], "points") for j, k in enumerate(pos_names)}
    if normals is not None:
        cols.update({k: (normals[:, j], "normals") for j, k in enumerate(nrm_names)})
    for name, values in geometry.attributes.items():
        if _holds(name, values) and name not in cols:
            cols[name] = (values, "")
    if layout is not None:
        named = layout.by_name()

        def fits(f: _Field, values: np.ndarray, role: str) -> bool:
            count = 1 if values.ndim == 1 else values.shape[1]
            return bool(role) or (f.dtype == values.dtype.newbyteorder("=") and f.count == count)

        if set(named) == set(cols) and all(fits(named[k], v, role) for k, (v, role) in cols.items()):
            out: list[tuple[_Field, np.ndarray | None]] = []
            for f in layout.fields:
                if f.padding:
                    out.append((f, None))
                    continue
                values, role = cols[f.name]
                out.append((f, store(values, f.dtype, name=role, column=f.name) if role else values))
            return out
    out = []
    for i, (name, (values, _)) in enumerate(cols.items()):
        dt = values.dtype.newbyteorder("=")
        kind = "F" if dt.kind == "f" else dt.kind.upper()
        out.append((_Field(name, f"c{i}", kind, dt.itemsize, 1 if values.ndim == 1 else values.shape[1]), values))
    return out


def _texts(values: np.ndarray) -> np.ndarray:
    """ASCII text of values: floats the shortest that reads back to the same value of their type,
    integers their decimal digits (64-bit ones too)."""
    return _text.format_values(values) if values.dtype.kind == "f" else np.asarray(values).astype("S")


def _data(columns: list[tuple[_Field, np.ndarray | None]], n: int, encoding: str) -> bytes:
    """The data block of ``columns`` in ``encoding`` (padding zeros)."""
    import lzf

    def block(f: _Field, values: np.ndarray | None) -> np.ndarray:
        shape = (n, f.count) if f.count > 1 else (n,)
        if values is None:
            return np.zeros(shape, dtype="<" + f.code)
        return np.ascontiguousarray(np.asarray(values).reshape(shape), dtype="<" + f.code)

    if encoding == "ascii":
        pieces: list = []
        for f, values in columns:
            v = block(f, values).reshape(n, f.count)
            for j in range(f.count):  # a field's COUNT columns (a few), never the points
                pieces += [b" "] if pieces else []
                pieces.append(_texts(v[:, j]))
        return _text.rows_to_bytes(pieces + [b"\n"], n)
    if encoding == "binary":
        rec = np.empty(
            n, dtype=[(f.key, "<" + f.code, (f.count,)) if f.count > 1 else (f.key, "<" + f.code) for f, _ in columns]
        )
        for f, values in columns:
            rec[f.key] = block(f, values)
        return rec.tobytes()
    # binary_compressed: each field's block of N records of COUNT values (PCL's layout), LZF
    raw = b"".join(block(f, values).tobytes() for f, values in columns)
    comp = lzf.compress(raw, len(raw) + len(raw) // 16 + 64) if raw else b""
    if comp is None:  # pragma: no cover - LZF never grows data by more than 1/32
        raise InputError("LZF could not compress the data block")
    return struct.pack("<II", len(comp), len(raw)) + comp


def _fresh(geometry: Geometry, f: IO[bytes]) -> None:
    layout = _layout(geometry)
    n = len(geometry)
    columns = _fresh_columns(geometry, layout)
    width, height, viewpoint = _organization(geometry, n)
    encoding = layout.encoding if layout is not None else "binary"
    fields = [c for c, _ in columns]
    same_header = (
        layout is not None
        and [(c.name, c.type, c.size, c.count) for c in fields]
        == [(c.name, c.type, c.size, c.count) for c in layout.fields]
        and (n, width, height, viewpoint) == (layout.n, layout.width, layout.height, layout.viewpoint)
    )
    if same_header:
        assert layout is not None
        lines = json.loads(geometry.metadata[LAYOUT])["lines"]
        head = "\n".join(lines) + "\n"
    else:
        meta = _metadata_model(
            [c.name for c in fields],
            [c.size for c in fields],
            [c.type for c in fields],
            [c.count for c in fields],
            n,
            width,
            height,
            viewpoint,
            encoding,
            layout.version if layout is not None else "",
        )
        comments = (
            []
            if layout is None
            else [ln for ln in json.loads(geometry.metadata[LAYOUT])["lines"] if ln.startswith("#")]
        )
        head = "".join(c + "\n" for c in comments) + meta.compose_header()
    f.write(head.encode("latin-1"))
    f.write(_data(columns, n, encoding))


def write_same(geometry: Geometry, path: str) -> None:
    """Write a geometry read from a PCD file to ``path``, in the file's own encoding with its
    header and every field kept (see the module docstring).

    Raises
    ------
    InputError
        A moved coordinate (or normal) that does not fit its field's type, or rows that do not
        match the file the geometry was read from.
    """
    state = geometry._state
    assert isinstance(state, _PcdState)  # io.write calls this for a geometry read from a PCD file
    with builtins.open(path, "wb") as f:
        _write_same(geometry, state, f)
        sync(f)


def write_fresh(geometry: Geometry, path: str) -> None:
    """Write a geometry that was not read from a PCD file to ``path`` (see the module docstring):
    with the ``pcd/layout`` (and ``pcd/header``) items of a PCD's geometry, carried through npz,
    as that PCD was; else ``DATA binary``, ``WIDTH N HEIGHT 1``, the identity ``VIEWPOINT``.

    Raises
    ------
    InputError
        A coordinate that does not fit the declared type of its field, or a broken metadata item.
    """
    with builtins.open(path, "wb") as f:
        _fresh(geometry, f)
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
    return lost_except(geometry, normals=True, faces=False, attributes=_holds, metadata=("pcd/",))


# ---------------------------------------------------------------------------------------- streaming


class _Abort(Exception):
    pass


class _PcdWriter(CommittingWriter):
    """Writes a binary PCD chunk by chunk: header, records with new positions."""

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
        """Rename the file onto the target (every point written)."""
        if self._done:
            return
        n = self._reader.n_points
        if self._next != n:
            self.abort()
            raise InputError(f"{self._path}: only {self._next} of the {n} points were written; nothing was written")
        try:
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
        _check_binary_size(path, header, size - header.length)
        self.format = "pcd"
        self.source = path
        self.n_points = header.n
        self.has_normals = nrm is not None
        self.attributes = {f.name: f.dtype for f in attrs}
        self._header, self._head, self._pos, self._nrm, self._attrs = header, head, pos, nrm, attrs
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
    None,
    lost,
    open,
    "PCL point cloud data: ascii, binary, binary_compressed; every field kept; binary streamed",
    write_same=write_same,
    write_fresh=write_fresh,
)
