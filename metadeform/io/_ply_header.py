"""The PLY header: its parse, the vertex element's roles, and property values checked against
their declared types. One module that :mod:`metadeform.io.ply` (whole files) and
:mod:`metadeform.io._ply_stream` (chunks) both use, so neither imports the other.

A header is ``ply``, one ``format`` line (``ascii``, ``binary_little_endian`` or
``binary_big_endian``), ``element NAME COUNT`` lines each followed by its ``property TYPE NAME``
or ``property list COUNT_TYPE ITEM_TYPE NAME`` lines, any ``comment`` and ``obj_info`` lines, and
``end_header``.
"""

from __future__ import annotations

import builtins
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np

from ..errors import FormatError
from . import _text

__all__ = [
    "ENCODINGS",
    "TYPES",
    "POSITION",
    "NORMALS",
    "FACE_LISTS",
    "Prop",
    "Element",
    "Header",
    "Vertex",
    "parse_header",
    "read_header",
    "vertex_roles",
    "pick",
    "typed_columns",
]

#: PLY type names (both spellings) -> numpy type codes.
TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
    # Not in the PLY specification, but in real files: trimesh's exporter writes them for 64-bit and
    # half-precision vertex attributes (and reads them back).
    "int64": "i8",
    "uint64": "u8",
    "float16": "f2",
}
ENCODINGS = ("ascii", "binary_little_endian", "binary_big_endian")
POSITION = ("x", "y", "z")
NORMALS = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
FACE_LISTS = ("vertex_indices", "vertex_index")
#: A PLY header longer than this (bytes) is not a header.
HEADER_MAX = 1 << 24


@dataclass
class Prop:
    name: str
    type: str  # numpy code of the value (list: of the items)
    count_type: str | None = None  # numpy code of a list's count; None for a scalar

    @property
    def is_list(self) -> bool:
        return self.count_type is not None


@dataclass
class Element:
    name: str
    count: int
    line: int
    props: list = field(default_factory=list)

    @property
    def fixed(self) -> bool:
        return not any(p.is_list for p in self.props)

    @property
    def itemsize(self) -> int:
        return sum(np.dtype(p.type).itemsize for p in self.props)

    def min_itemsize(self) -> int:
        return sum(np.dtype(p.count_type or p.type).itemsize for p in self.props)


@dataclass
class Header:
    format: str
    elements: list
    length: int  # bytes, up to and including the newline after end_header
    n_lines: int
    version: str = "1.0"

    @property
    def endian(self) -> str:
        """numpy's byte order character of a binary file (``"<"`` for ascii too)."""
        return ">" if self.format == "binary_big_endian" else "<"


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def parse_header(path: str, data: bytes) -> Header:
    """Parse the header at the start of ``data`` (bytes of the file, at least up to ``end_header``)."""
    first = data.find(b"\n")
    if first < 0 or data[:first].strip() != b"ply":
        _fail(path, "not a PLY file (the first line is not 'ply')")
    fmt = None
    version = "1.0"
    elements: list = []
    pos = 0
    line_no = 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            _fail(path, "PLY header has no 'end_header' line (truncated or not a PLY file)")
        words = data[pos:end].decode("latin-1").split()
        pos = end + 1
        line_no += 1
        if line_no == 1 or not words:
            continue
        kw = words[0]
        where = f"PLY header line {line_no}"
        if kw == "end_header":
            break
        if kw in ("comment", "obj_info"):
            continue
        if kw == "format":
            if len(words) != 3 or words[1] not in ENCODINGS:
                _fail(
                    path,
                    f"{where}: unsupported format line {' '.join(words)!r} (expected one of {', '.join(ENCODINGS)})",
                )
            if fmt is not None:
                _fail(path, f"{where}: second 'format' line")
            fmt, version = words[1], words[2]
        elif kw == "element":
            if len(words) != 3:
                _fail(path, f"{where}: expected 'element NAME COUNT', got {' '.join(words)!r}")
            try:
                count = int(words[2])
            except ValueError:
                count = -1
            if count < 0:
                _fail(path, f"{where}: element '{words[1]}' has an invalid count {words[2]!r}")
            if any(e.name == words[1] for e in elements):
                _fail(path, f"{where}: element '{words[1]}' is declared twice")
            elements.append(Element(words[1], count, line_no))
        elif kw == "property":
            if not elements:
                _fail(path, f"{where}: 'property' before any 'element'")
            el = elements[-1]
            if len(words) == 5 and words[1] == "list":
                ctype, itype, name = words[2], words[3], words[4]
                for t in (ctype, itype):
                    if t not in TYPES:
                        _fail(path, f"{where}: unknown property type {t!r}")
                if TYPES[ctype][0] == "f":
                    _fail(path, f"{where}: list count type must be an integer type, got {ctype!r}")
                prop = Prop(name, TYPES[itype], TYPES[ctype])
            elif len(words) == 3 and words[1] != "list":
                if words[1] not in TYPES:
                    _fail(path, f"{where}: unknown property type {words[1]!r}")
                prop = Prop(words[2], TYPES[words[1]])
            else:
                _fail(
                    path,
                    f"{where}: expected 'property TYPE NAME' or 'property list COUNT_TYPE "
                    f"ITEM_TYPE NAME', got {' '.join(words)!r}",
                )
            if any(p.name == prop.name for p in el.props):
                _fail(path, f"{where}: property '{prop.name}' of element '{el.name}' is declared twice")
            el.props.append(prop)
        else:
            _fail(path, f"{where}: unknown keyword {kw!r}")
    if fmt is None:
        _fail(path, "PLY header has no 'format' line")
    return Header(fmt, elements, pos, line_no, version)


def read_header(path: str) -> tuple[Header, bytes]:
    """The header of the PLY file at ``path`` (read in growing blocks, at most :data:`HEADER_MAX`
    bytes) and the bytes read."""
    with builtins.open(path, "rb") as f:
        head = f.read(1 << 16)
        while b"end_header" not in head and len(head) < HEADER_MAX:
            more = f.read(len(head))
            if not more:
                break
            head += more
    # the header ends at the newline after end_header
    end = head.find(b"end_header")
    nl = head.find(b"\n", end) if end >= 0 else -1
    return parse_header(path, head if nl < 0 else head[: nl + 1]), head


@dataclass(frozen=True)
class Vertex:
    """The vertex element of a header and the roles of its properties."""

    index: int  # of the vertex element in Header.elements
    element: Element
    normals: tuple[str, str, str] | None  # the normal properties' names, where there are normals
    types: dict  # property name -> native numpy dtype, in the file's order


def vertex_roles(path: str, header: Header) -> Vertex:
    """The vertex element, checked: it exists, has ``x y z`` and no list property."""
    elements = header.elements
    vi = next((i for i, e in enumerate(elements) if e.name == "vertex"), None)
    if vi is None:
        names = ", ".join(e.name for e in elements) or "none"
        _fail(path, f"PLY file has no 'vertex' element (elements: {names})")
    vertex = elements[vi]
    props = {p.name: p for p in vertex.props}
    for name in POSITION:
        if name not in props:
            have = ", ".join(props) or "none"
            _fail(path, f"PLY vertex element has no property '{name}' (properties: {have})")
    listed = [p.name for p in vertex.props if p.is_list]
    if listed:
        _fail(path, f"PLY vertex element has list properties ({', '.join(listed)}); not supported")
    nrm = next((t for t in NORMALS if all(name in props for name in t)), None)
    return Vertex(vi, vertex, nrm, {p.name: np.dtype(p.type) for p in vertex.props})


def pick(names: tuple, dtypes: list) -> np.dtype:
    """dtype of points/normals: float32 when all three are float32, else float64."""
    return np.dtype(np.float32) if all(d == np.float32 for d in dtypes) else np.dtype(np.float64)


def typed_columns(
    path: str,
    block: np.ndarray,
    tok: _text.Tokens,
    values: np.ndarray,
    cols: dict[str, int],
    types: dict[str, np.dtype],
    first_line: int,
    first_vertex: int,
) -> dict[str, np.ndarray]:
    """The ASCII vertex lines' columns in their properties' types, every value checked: an integer
    property's values whole and in range (8-byte ones parsed from their text: float64 is not exact
    beyond 2**53), a float property's finite values finite in its type. ``values``: the lines'
    numbers as float64 (row k is vertex ``first_vertex + k``, on line ``first_line + k``)."""
    out = {}
    for name, dt in types.items():
        v = values[:, cols[name]]
        if dt.kind != "f" and dt.itemsize == 8:  # the text is the check: an integer in range
            span = np.arange(len(v)) * values.shape[1] + cols[name]
            try:
                out[name] = _text.parse_numbers(block, tok.starts[span], tok.ends[span], dtype=dt)
            except _text.BadToken as exc:
                k = exc.index
                _fail(
                    path,
                    f"line {first_line + k}: vertex {first_vertex + k} property '{name}' = "
                    f"{tok.text(block, int(span[k]))} is not a valid {dt.name}",
                )
            continue
        if dt.kind != "f":
            info = np.iinfo(dt)
            bad = np.flatnonzero((v != np.round(v)) | (v < info.min) | (v > info.max))
            if bad.size:
                k = int(bad[0])
                _fail(
                    path,
                    f"line {first_line + k}: vertex {first_vertex + k} property '{name}' = "
                    f"{tok.text(block, k * values.shape[1] + cols[name])} is not a valid {dt.name}",
                )
        with np.errstate(over="ignore"):
            out[name] = v.astype(dt)
        over = np.flatnonzero(np.isfinite(v) & ~np.isfinite(out[name]))
        if over.size:
            k = int(over[0])
            _fail(
                path,
                f"line {first_line + k}: vertex {first_vertex + k} property '{name}' = "
                f"{float(v[k])!r} overflows {dt.name}",
            )
    return out
