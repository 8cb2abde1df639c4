"""The PLY header: its parse, the vertex element's roles, property values checked against their
declared types, and the file's bytes checked against the header (every element's records counted,
every list's length read, a ``face`` element's vertex indices in range, nothing after the last
element: :func:`check_binary`, :func:`check_ascii`). One module that :mod:`metadeform.io.ply` (whole files) and
:mod:`metadeform.io._ply_stream` (chunks) both use, so neither imports the other.

A header is ``ply``, one ``format`` line (``ascii``, ``binary_little_endian`` or
``binary_big_endian``), ``element NAME COUNT`` lines each followed by its ``property TYPE NAME``
or ``property list COUNT_TYPE ITEM_TYPE NAME`` lines, any ``comment`` and ``obj_info`` lines, and
``end_header``.
"""

from __future__ import annotations

import builtins
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NoReturn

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
    "UnsupportedPly",
    "parse_header",
    "read_header",
    "vertex_roles",
    "pick",
    "typed_columns",
    "bytes_reader",
    "file_reader",
    "values_at",
    "check_binary",
    "check_ascii",
    "check_final_newline",
    "vertex_cut",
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


class UnsupportedPly(FormatError):
    """A PLY file laid out in a way metadeform does not read (not a broken one): list properties
    in the vertex element, or (binary) in an element before it. Readers of shapes may try
    another library."""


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
        raw = data[pos:end]
        words = raw.decode("latin-1").split()
        pos = end + 1
        line_no += 1
        if line_no == 1 or not words:
            continue
        kw = words[0]
        where = f"PLY header line {line_no}"
        if kw == "end_header":
            break
        if kw in ("comment", "obj_info"):
            continue  # free text (UTF-8 names of scanners and people)
        if not raw.isascii():
            _fail(path, f"{where}: a byte that is not ASCII in {' '.join(words)[:60]!r}")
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
        raise UnsupportedPly(f"{path}: PLY vertex element has list properties ({', '.join(listed)}); not supported")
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


# ------------------------------------------------------------------ the bytes against the header
#: Bytes of a file read at a time while its elements are walked (the streaming path's memory bound).
WINDOW = 1 << 23
#: Bytes of variable-size records located by one pointer-jumping pass (:func:`_chain`): its work
#: arrays hold one integer per byte (small enough to stay in the processor's cache).
CHAIN = 1 << 20
#: Records compared at first by the uniform-layout probe of a list element (doubled while they match).
_PROBE = 4096

Reader = Callable[[int, int], np.ndarray]


def bytes_reader(data: bytes) -> Reader:
    """``read(pos, n)``: ``n`` bytes of ``data`` from ``pos`` as a uint8 view (no copy)."""

    def read(pos: int, n: int) -> np.ndarray:
        return np.frombuffer(data, dtype=np.uint8, count=n, offset=pos) if n > 0 else np.zeros(0, dtype=np.uint8)

    return read


def file_reader(f: Any) -> Reader:
    """``read(pos, n)``: ``n`` bytes of the open binary file ``f`` from ``pos`` (a fresh array)."""

    def read(pos: int, n: int) -> np.ndarray:
        f.seek(pos)
        return np.frombuffer(f.read(n), dtype=np.uint8)

    return read


def _mismatch(path: str, el: Element, done: int, where: str, detail: str = "") -> NoReturn:
    _fail(path, f"element '{el.name}' declares {el.count} records, the file ends after {done} ({where}){detail}")


def vertex_cut(path: str, n: int, found: int, last: int, partial: int) -> NoReturn:
    """Raise for an ASCII vertex element of ``n`` lines of which the file holds ``found`` whole
    ones, its last whole line ``last`` (``partial``: 1 where an unended line follows)."""
    _mismatch(path, Element("vertex", n, 0), found, f"line {last} of {last + partial}")


def values_at(buf: np.ndarray, at: np.ndarray, code: str, endian: str) -> np.ndarray:
    """The values of numpy type ``code`` (byte order ``endian``) at the byte offsets ``at`` of the
    uint8 array ``buf`` (every ``at + itemsize <= len(buf)``), in the native byte order."""
    dt = np.dtype(endian + code)
    raw = buf[np.asarray(at, dtype=np.int64)[:, None] + np.arange(dt.itemsize)]
    return np.ascontiguousarray(raw).view(dt)[:, 0].astype(dt.newbyteorder("="))


def _index_prop(el: Element, n_vertices: int | None) -> int | None:
    """The position in ``el.props`` of the vertex-index list of a ``face`` element, else None."""
    if el.name != "face" or n_vertices is None:
        return None
    return next((j for j, p in enumerate(el.props) if p.is_list and p.name in FACE_LISTS), None)


def _check_indices(path: str, el: Element, values: np.ndarray, offsets: Any, first: int, n: int) -> None:
    """Every face corner's vertex index in ``[0, n)``. ``values``: the indices of the records
    ``first..`` one after the other; ``offsets``: where each record's start in ``values`` (an
    array), or the length of every record's list (an int)."""
    if not values.size:
        return
    bad = (values < 0) | (values >= n)
    if values.dtype.kind == "f":
        bad |= values != np.floor(values)
    if bad.any():
        i = int(np.argmax(bad))
        r = i // offsets if isinstance(offsets, int) else int(np.searchsorted(offsets, i, side="right")) - 1
        v = values[i].item()
        _fail(path, f"element '{el.name}' record {first + r} refers to vertex {v}, but there are {n} vertices")


def looks_like_text(head: np.ndarray) -> bool:
    """Whether the first bytes of a binary PLY's data are plainly the numbers of an ASCII PLY
    (digits, signs, points, exponents, spaces and newlines, and at least one newline)."""
    if len(head) < 8 or not (head == 10).any():
        return False
    return bool(_NUMBER_TEXT[head].all())


_NUMBER_TEXT = np.zeros(256, dtype=bool)
_NUMBER_TEXT[np.frombuffer(b"0123456789+-.eE \t\r\n", dtype=np.uint8)] = True


def check_binary(path: str, header: Header, size: int, read: Reader) -> dict[str, tuple[int, int]]:
    """Check a binary PLY's bytes against its header and give each element's byte range.

    Fixed-size elements are checked by arithmetic; the records of an element with list properties
    are walked (their list lengths read, every record within the file, a ``face`` element's vertex
    indices in ``[0, vertex count)``) a bounded window of bytes at a time, in numpy passes (no
    Python loop over records). The file must end exactly after the last element.

    Parameters
    ----------
    size : int
        The file's length in bytes.
    read : callable
        ``read(pos, n)``: ``n`` bytes of the file from ``pos`` (:func:`bytes_reader`,
        :func:`file_reader`).

    Returns
    -------
    dict
        Element name -> ``(start, end)`` byte offsets of its records.

    Raises
    ------
    FormatError
        One line naming the file, the element and what was found.
    """
    start = header.length
    if looks_like_text(read(start, min(1 << 12, size - start))):
        _fail(path, f"the header says {header.format}, but the data after it is text (an ASCII PLY?)")
    n_vertices = next((e.count for e in header.elements if e.name == "vertex"), None)
    pos, extents = start, {}
    for el in header.elements:
        if el.fixed:
            record = el.itemsize
            need = el.count * record
            if need > size - pos:
                done = (size - pos) // record
                _mismatch(path, el, done, f"byte {pos + done * record} of {size}")
            end = pos + need
        else:
            end = _walk_lists(path, el, pos, size, read, header.endian, n_vertices)
        extents[el.name] = (pos, end)
        pos = end
    if pos != size:
        last = f"element '{header.elements[-1].name}'" if header.elements else "the header"
        _fail(
            path,
            f"{size - pos} unexpected bytes after {last} (byte {pos} of {size}): the header's counts "
            f"do not match the data",
        )
    return extents


def _first_layout(view: np.ndarray, el: Element, endian: str) -> tuple[list, int, str]:
    """The first record of ``view``: its numpy fields (list counts ``c<j>``, values ``v<j>``), its
    length in bytes (past ``len(view)`` where it does not fit; -1 for a negative list length), and
    a description of its last list for messages."""
    fields: list = []
    p, last = 0, ""
    for j, prop in enumerate(el.props):
        if not prop.is_list:
            fields.append((f"v{j}", endian + prop.type))
            p += np.dtype(prop.type).itemsize
            continue
        csize = np.dtype(prop.count_type).itemsize
        if p + csize > len(view):
            return fields, p + csize, last
        k = int(values_at(view, np.array([p]), prop.count_type, endian)[0])
        last = f": record has a list '{prop.name}' of {k} items"
        if k < 0:
            return fields, -1, f"a negative list length {k} for '{prop.name}'"
        fields += [(f"c{j}", endian + prop.count_type), (f"v{j}", endian + prop.type, (k,))]
        p += csize + k * np.dtype(prop.type).itemsize
    return fields, p, last


def _next_starts(view: np.ndarray, el: Element, endian: str) -> np.ndarray:
    """For a record of ``el`` starting at every offset ``0..len(view)`` of ``view``: the offset
    just past it, or ``len(view) + 1`` where it does not fit in ``view`` (or has a negative list
    length); one more entry, ``len(view) + 1`` itself."""
    size = len(view)
    past = size + 1
    nxt: np.ndarray | int = 0  # an int while every record's cursor is its start plus this
    for prop in el.props:
        if not prop.is_list:
            nxt += np.dtype(prop.type).itemsize
            continue
        csize, isize = np.dtype(prop.count_type).itemsize, np.dtype(prop.type).itemsize
        if isinstance(nxt, int):  # the counts of all records at one offset: a slice, no gather
            at = np.arange(nxt, nxt + size + 2, dtype=np.int64)
            ok = at <= size - csize
            if csize == 1:
                k = np.zeros(size + 2, dtype=np.int64)
                k[: max(size - nxt, 0)] = view[nxt:].view(prop.count_type)
            else:
                k = values_at(view, np.where(ok, at, 0), prop.count_type, endian).astype(np.int64, copy=False)
        else:
            at = nxt
            ok = at <= size - csize
            k = values_at(view, np.where(ok, at, 0), prop.count_type, endian).astype(np.int64, copy=False)
        ok &= (k >= 0) & (k <= size)  # an 8-byte count beyond int64 reads negative
        k *= isize
        k += at + csize
        nxt = np.where(ok, k, past)
        np.minimum(nxt, past, out=nxt)
    if isinstance(nxt, int):  # pragma: no cover - only elements with lists are walked
        nxt = np.arange(size + 2, dtype=np.int64) + nxt
    np.minimum(nxt, past, out=nxt)  # also past fixed properties after a list
    nxt[past] = past
    return nxt


#: Bytes between the starts of the lanes of :func:`_chain`.
_LANE = 1024


def _chain(view: np.ndarray, el: Element, endian: str, limit: int, typical: int, longest: int) -> np.ndarray:
    """The start offsets of consecutive variable-size records of ``el`` from offset 0 of
    ``view``, all whole in it (at most ``limit``), and the end of the last as the final entry.

    Where a record starts depends on every record before it, so no array operation finds the
    starts at once. The start of the next record is computed for a record at every byte offset
    (:func:`_next_starts`). Lanes, one every ``_LANE`` bytes, follow their successors in step
    (one gather per step for all lanes, a few hundred steps for the whole view): lane 0 from the
    first record, the others from inside records. A lane on a byte where no plausible record
    starts (it would not fit, or be longer than twice ``longest``) moves to the next byte, so
    that lanes soon land on true starts (length prefixes resynchronize) and then
    follow the true records: the positions they visit hold nearly every record start. The chain
    of successors of 0 among those positions is then found by pointer jumping (``log2(records)``
    gathers over the visited positions; step ``i`` doubles both the chain found and the jump):
    exact whatever the lanes did. Where it stops short (a start no lane visited), lanes are
    started again from there. ``typical``, ``longest``: record lengths seen, to size the steps."""
    nxt = _next_starts(view, el, endian)
    size = len(view)
    past = size + 1
    offsets = np.arange(size + 2, dtype=np.int64)
    plausible = (nxt != past) & (nxt - offsets <= 2 * max(longest, typical))
    offsets += 1
    step = np.where(plausible, nxt, offsets)
    step[size:] = past
    del offsets, plausible
    steps = 3 * -(-min(size, _LANE) // max(typical, 1)) + 64
    seen = np.zeros(size + 2, dtype=bool)
    pieces, total, origin = [], 0, 0
    for _ in range(8):
        lanes = max(1, -(-(size - origin) // _LANE))
        path = origin + np.arange(lanes, dtype=np.int64) * _LANE
        seen[path] = True
        for _ in range(steps):
            path = step[path]
            seen[path] = True
        seen[size:] = False
        where = np.flatnonzero(seen[origin:]) + origin  # the visited positions from origin: node i is where[i]
        node = np.cumsum(seen[origin:]) - 1  # position origin + j -> its node (where seen)
        after = nxt[where]
        last = len(where)
        jump = np.append(np.where(seen[after], node[np.minimum(after, size) - origin], last), last)
        chain = np.zeros(1, dtype=np.int64)
        want = limit - total
        while chain[-1] != last and len(chain) < want:
            chain = np.concatenate((chain, jump[chain]))
            if chain[-1] != last and len(chain) < want:
                jump = jump[jump]
        whole = int(np.searchsorted(chain, last))  # the chain rises until it leaves the nodes
        starts = where[chain[: min(whole, want)]]
        pieces.append(starts)
        total += len(starts)
        end = int(nxt[starts[-1]])
        if total >= limit or end >= size:
            break
        origin = end  # a record start that no lane visited: lanes again from there
    found = np.concatenate(pieces)
    return np.append(found, end) if end <= size else found


def _walk_lists(path: str, el: Element, pos: int, size: int, read: Reader, endian: str, n_vertices: int | None) -> int:
    """Walk the ``el.count`` records of an element with list properties from byte ``pos``; the
    offset just past them. Records of the first record's layout are compared in one pass (the
    common case: every face a triangle); a run of variable records is located by :func:`_chain`."""
    index = _index_prop(el, n_vertices)
    done, count = 0, el.count
    buf, boff = np.zeros(0, dtype=np.uint8), pos
    probe, want = _PROBE, WINDOW
    longest = 0  # the longest record seen, bytes
    while done < count:
        if pos >= size:
            _mismatch(path, el, done, f"byte {pos} of {size}")
        view = buf[pos - boff :]
        if len(view) < min(want, WINDOW // 4) and boff + len(buf) < size:
            buf, boff = read(pos, min(max(want, WINDOW), size - pos)), pos
            view = buf
        fields, length, last = _first_layout(view, el, endian)
        if length < 0:
            _fail(path, f"element '{el.name}' record {done} has {last}")
        if length > len(view):
            if pos + length > size or boff + len(buf) >= size:
                _mismatch(path, el, done, f"byte {pos} of {size}", last.replace("record", f"record {done}", 1))
            want = length  # one record longer than the window: read it whole
            buf = buf[:0]
            continue
        want = WINDOW
        dt = np.dtype(fields)
        room = min(count - done, len(view) // dt.itemsize)
        rec = np.frombuffer(view, dtype=dt, count=min(room, probe))
        same = np.ones(len(rec), dtype=bool)
        for j, prop in enumerate(el.props):
            if prop.is_list:
                same &= rec[f"c{j}"] == dt[f"v{j}"].shape[0]
        run = len(rec) if same.all() else int(np.argmin(same))
        if run == len(rec) or run >= 256:
            probe = min(probe * 2, 1 << 22) if run == len(rec) else _PROBE
            if index is not None and n_vertices is not None:
                values = rec[f"v{index}"][:run]
                _check_indices(path, el, values.ravel(), values.shape[1], done, n_vertices)
            used = run * dt.itemsize
        else:
            probe = _PROBE
            starts = _chain(view[: max(CHAIN, length)], el, endian, count - done, length, longest)
            if len(starts) > 2:
                longest = max(longest, int(np.diff(starts).max()))
            run, used = len(starts) - 1, int(starts[-1])
            if index is not None and n_vertices is not None:
                _chain_indices(path, el, view, starts[:-1], endian, index, done, n_vertices)
        done += run
        pos += used
    return pos


def _chain_indices(
    path: str, el: Element, view: np.ndarray, starts: np.ndarray, endian: str, index: int, first: int, n: int
) -> None:
    """Check the vertex indices of the variable-size face records at ``starts`` of ``view``."""
    cur = starts.copy()
    for j, prop in enumerate(el.props):
        if not prop.is_list:
            cur += np.dtype(prop.type).itemsize
            continue
        csize, isize = np.dtype(prop.count_type).itemsize, np.dtype(prop.type).itemsize
        k = values_at(view, cur, prop.count_type, endian).astype(np.int64)
        if j == index:
            total = int(k.sum())
            begin = np.cumsum(k) - k
            at = np.repeat(cur + csize - begin * isize, k) + np.arange(total, dtype=np.int64) * isize
            values = values_at(view, at, prop.type, endian)
            _check_indices(path, el, values, begin, first, n)
            return
        cur += csize + k * isize


def check_ascii(
    path: str,
    elements: list,
    read: Reader,
    pos: int,
    end: int,
    line: int,
    n_vertices: int | None,
    *,
    tail: bool,
) -> dict[str, tuple[int, int]]:
    """Check the lines of the ASCII records of ``elements`` (in order) from byte ``pos`` to
    ``end``: as many lines as each element declares, each with the values its properties declare
    (every list's length read from its line, a whole number in its type's range), every value a
    number, a ``face`` element's vertex indices whole and in ``[0, vertex count)``. Read a bounded
    window at a time, each window in numpy passes.

    Parameters
    ----------
    line : int
        The file's line number (1-based) of the line at ``pos``.
    tail : bool
        The region runs to the end of the file: after the last record only whitespace may follow.

    Returns
    -------
    dict
        Element name -> ``(start, end)`` byte offsets of its lines.
    """
    todo = list(elements)
    ei, done = 0, 0
    extents: dict[str, tuple[int, int]] = {}
    mark = pos  # the start of the current element's lines
    carry = np.zeros(0, dtype=np.uint8)
    while ei < len(todo) and todo[ei].count == 0:
        extents[todo[ei].name] = (pos, pos)
        ei += 1
    while True:
        more = read(pos, min(WINDOW, end - pos))
        at_end = pos + len(more) >= end
        buf = np.concatenate((carry, more)) if len(carry) else more
        base = pos - len(carry)  # file offset of buf[0]
        pos += len(more)
        newlines = np.flatnonzero(buf == 10)
        if not at_end:
            if not len(newlines):
                carry = buf
                continue
            cut = int(newlines[-1]) + 1
            block, carry = buf[:cut], buf[cut:]
        else:
            block, carry = buf, buf[:0]
        tok = _text.Tokens(block)
        li, n_lines = 0, tok.n_lines
        while li < n_lines and ei < len(todo):
            el = todo[ei]
            m = min(el.count - done, n_lines - li)
            _check_lines(path, el, block, tok, li, m, line + li, done, n_vertices)
            li += m
            done += m
            if done == el.count:
                stop = base + (int(newlines[li - 1]) + 1 if li - 1 < len(newlines) else len(block))
                extents[el.name] = (mark, stop)
                mark, ei, done = stop, ei + 1, 0
                while ei < len(todo) and todo[ei].count == 0:
                    extents[todo[ei].name] = (mark, mark)
                    ei += 1
        if li < n_lines:
            extra = np.flatnonzero(tok.per_line[li:] > 0)
            if extra.size or not tail:
                _fail(
                    path,
                    f"line {line + li + (int(extra[0]) if extra.size else 0)}: unexpected data after "
                    f"the last element (do the element counts in the header match the data?)",
                )
        line += n_lines
        if at_end:
            break
    if ei < len(todo):
        _mismatch(path, todo[ei], done, f"line {line - 1} of {line - 1}")
    return extents


def _check_lines(
    path: str,
    el: Element,
    block: np.ndarray,
    tok: _text.Tokens,
    li: int,
    m: int,
    line: int,
    first: int,
    n_vertices: int | None,
) -> None:
    """Check the lines ``li..li+m-1`` of ``block`` (file line ``line`` onwards) as the records
    ``first..`` of ``el``."""
    rows = np.arange(li, li + m)
    begin, per = tok.first[rows], tok.per_line[rows]
    stop = begin + per
    cur = begin.copy()
    bad = np.zeros(m, dtype=bool)
    missing = np.zeros(m, dtype=bool)  # a list's length is not on the line
    index = _index_prop(el, n_vertices)
    spans = None
    ints: list = []  # (property, first token of each record's value(s), list lengths or None)
    for j, prop in enumerate(el.props):
        whole = np.issubdtype(np.dtype(prop.type), np.integer)
        if not prop.is_list:
            if whole:
                ints.append((prop, cur.copy(), None))
            cur += 1
            continue
        ok = ~bad & (cur < stop)
        missing |= ~bad & ~ok
        bad |= ~ok
        k = np.zeros(m, dtype=np.int64)
        at = cur[ok]
        try:
            k[ok] = _text.parse_numbers(block, tok.starts[at], tok.ends[at], dtype=np.int64)
        except _text.BadToken as exc:
            r = int(np.flatnonzero(ok)[exc.index])
            _fail(
                path,
                f"line {line + r}: element '{el.name}' record {first + r}: the length of list "
                f"'{prop.name}' is {tok.text(block, int(at[exc.index]))!r}, not a whole number",
            )
        info = np.iinfo(prop.count_type)
        wrong = ok & ((k < max(info.min, 0)) | (k > min(info.max, 1 << 62)))
        if wrong.any():
            r = int(np.argmax(wrong))
            _fail(
                path,
                f"line {line + r}: element '{el.name}' record {first + r}: list '{prop.name}' has length {int(k[r])}",
            )
        if j == index:
            spans = (cur + 1, k)
        elif whole:
            ints.append((prop, cur + 1, k))
        cur = np.where(ok, cur + 1 + k, cur)
    bad |= cur != stop
    if bad.any():
        r = int(np.argmax(bad))
        _fail(
            path,
            f"line {line + r}: element '{el.name}' record {first + r} has {int(per[r])} values, "
            f"expected {int(cur[r] - begin[r]) + int(missing[r])}{' or more' if missing[r] else ''} (do the "
            f"element counts in the header match the data?)",
        )
    if not m or not per.any():
        return
    a, b = int(begin[0]), int(stop[-1])
    try:
        _text.parse_numbers(block, tok.starts[a:b], tok.ends[a:b])
    except _text.BadToken as exc:
        t = a + exc.index
        r = int(tok.line[t]) - li
        _fail(
            path,
            f"line {line + r}: element '{el.name}' record {first + r} has a value that is not a number: "
            f"{tok.text(block, t)!r}",
        )

    def parse_whole(at: np.ndarray, said: Any) -> np.ndarray:
        """The tokens at ``at`` as int64; one that is not a whole number is refused, ``said(text)``
        naming it after its line and record."""
        try:
            return _text.parse_numbers(block, tok.starts[at], tok.ends[at], dtype=np.int64)
        except _text.BadToken as exc:
            r = int(tok.line[at[exc.index]]) - li
            _fail(
                path,
                f"line {line + r}: element '{el.name}' record {first + r}: {said(tok.text(block, int(at[exc.index])))}",
            )

    for prop, at0, k in ints:  # integer properties: whole numbers in their type's range
        at = at0 if k is None else _list_items(at0, k)
        kind = np.dtype(prop.type).name
        values = parse_whole(at, lambda text: f"property '{prop.name}' ({kind}) is {text!r}, not a whole number")  # noqa: B023
        info = np.iinfo(prop.type)
        out = (values < info.min) | (values > info.max)
        if out.any():
            t = int(np.argmax(out))
            r = int(tok.line[at[t]]) - li
            _fail(
                path,
                f"line {line + r}: element '{el.name}' record {first + r}: property '{prop.name}' is "
                f"{int(values[t])}, outside its type {np.dtype(prop.type).name} [{info.min}, {info.max}]",
            )
    if spans is not None and n_vertices is not None:
        at0, k = spans
        offsets = np.cumsum(k) - k
        values = parse_whole(_list_items(at0, k), lambda text: f"vertex index {text!r} is not a whole number")
        _check_indices(path, el, values, offsets, first, n_vertices)


def _list_items(first: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Token positions of list items: record r's ``k[r]`` items from ``first[r]`` on."""
    offsets = np.cumsum(k) - k
    return np.repeat(first - offsets, k) + np.arange(int(k.sum()), dtype=np.int64)


def check_final_newline(path: str, read: Reader, start: int, size: int) -> None:
    """An ASCII PLY's last record line ends with a newline (what follows it is whitespace only):
    a file cut inside its last value is refused. ``start``: the end of the header."""
    pos = size
    while pos > start:
        n = min(1 << 16, pos - start)
        tail = read(pos - n, n)
        text = np.flatnonzero(~_text.WHITESPACE[tail])
        if text.size:
            last = pos - n + int(text[-1])
            if not (tail[int(text[-1]) :] == 10).any() and not _ends_in_newline(read, pos, size):
                _fail(path, f"the file ends inside its last line (byte {last + 1} of {size}, no newline after it)")
            return
        pos -= n


def _ends_in_newline(read: Reader, pos: int, size: int) -> bool:
    """Whether the whitespace bytes ``pos..size`` of the file hold a newline."""
    while pos < size:
        n = min(1 << 16, size - pos)
        if (read(pos, n) == 10).any():
            return True
        pos += n
    return False
