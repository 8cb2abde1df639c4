"""PLY files: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``.

The header is parsed by :mod:`metadeform.io._ply_header` (format, elements, properties including
lists; ``comment`` and ``obj_info`` lines are kept with the rest of the header, which a
same-format write writes back byte for byte). The vertex element is read into a numpy structured
array (binary: :func:`numpy.frombuffer` with the file's byte order; ASCII: one vectorized parse of
the vertex lines). Elements before the vertex element are skipped by size (binary; fixed-size
properties only) or by line count (ASCII); elements after it (faces with list properties, edges,
range grids, anything custom) are kept as raw bytes and written back verbatim. Triangles are
decoded for :attr:`Geometry.faces` when every record of a ``face`` element has the same layout
with 3 vertex indices.

What a conversion carries (:attr:`Geometry.metadata`): ``ply/layout`` (the format, the element
and property declarations and every header line in order: how the file is laid out, never
reported lost by another format), ``ply/comments`` and ``ply/obj_info`` (the header's ``comment``
and ``obj_info`` lines: a scanner's calibration), and ``ply/element/<name>`` (each element other
than the vertex element, its bytes as in the file; a ``face`` element that is nothing but the
triangles of ``faces`` is not kept twice). npz holds them all, and :func:`write_fresh` lays a PLY
out from them: PLY -> npz -> PLY gives back the same file.

Before any value is read the file is checked against its header, here and in the streaming
reader alike (:func:`~metadeform.io._ply_header.check_binary`,
:func:`~metadeform.io._ply_header.check_ascii`): every element has the records it declares (a
binary file's length is exactly the header's plus every element's, lists walked; an ASCII file
has the lines, each with the values its properties and list lengths call for, and nothing but
whitespace after them, its last line ended), every list length is one its type holds, and every
vertex index of a ``face`` element names a vertex. A mismatch is one line naming the file, the
element and what was found.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError
from . import _text
from ._format import bytes_format, lost_except, lost_metadata
from ._geometry import Geometry
from ._ply_header import (
    ENCODINGS,
    FACE_LISTS,
    POSITION,
    TYPES,
    Element,
    Header,
    Prop,
    UnsupportedPly,
    bytes_reader,
    check_ascii,
    check_binary,
    check_final_newline,
    parse_header,
    pick,
    typed_columns,
    vertex_cut,
    vertex_roles,
)
from ._store import store

__all__ = ["FORMAT", "ENCODINGS", "read", "write_same", "write_fresh"]


@dataclass(frozen=True)
class _PlyState:
    data: bytes
    header: Header
    n: int
    vstart: int  # vertex data: data[vstart:vend]
    vend: int
    pos_names: tuple
    nrm_names: tuple | None
    types: dict  # property name -> native numpy dtype
    original: dict  # property name -> (N,) values as read (native dtype)
    vdtype: np.dtype | None  # binary: record dtype with the file's byte order
    columns: dict  # ascii: property name -> column index
    n_columns: int


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def _check_faces(path: str, faces: np.ndarray, n: int) -> np.ndarray:
    faces = faces.astype(np.int64)
    if faces.size:
        bad = (faces < 0) | (faces >= n)
        if bad.any():
            i = int(np.flatnonzero(bad.any(axis=1))[0])
            _fail(path, f"face {i} refers to vertex {faces[i][bad[i]][0]}, but there are {n} vertices")
    return faces


def read(path: str, data: bytes) -> Geometry:
    """Parse the bytes of a PLY file (see :func:`metadeform.io.read`)."""
    header = parse_header(path, data)
    roles = vertex_roles(path, header)
    vi, vertex, nrm_names, types = roles.index, roles.element, roles.normals, roles.types
    wanted = tuple(types)
    n = vertex.count
    if header.format == "ascii":
        original, vstart, vend, faces, extents = _read_ascii(path, data, header, vi, wanted)
        vdtype = None
    else:
        original, vstart, vend, faces, vdtype, extents = _read_binary(path, data, header, vi, wanted)
    if faces is not None:
        faces = _check_faces(path, faces, n)

    def stack(names):
        out = np.empty((n, 3), dtype=pick(names, [types[k] for k in names]))
        for j, name in enumerate(names):
            out[:, j] = original[name]
        return out

    points = stack(POSITION)
    normals = stack(nrm_names) if nrm_names else None
    attributes = {k: v for k, v in original.items() if k not in POSITION + (nrm_names or ())}
    metadata = _metadata(data, header, extents, faces)
    state = _PlyState(
        data=data,
        header=header,
        n=n,
        vstart=vstart,
        vend=vend,
        pos_names=POSITION,
        nrm_names=nrm_names,
        types=types,
        original=original,
        vdtype=vdtype,
        columns={p.name: j for j, p in enumerate(vertex.props)},
        n_columns=len(vertex.props),
    )
    return Geometry(
        points, normals, faces, attributes=attributes, metadata=metadata, format="ply", source=path, _state=state
    )


# ------------------------------------------------------------------------------------- metadata

#: The metadata items of a PLY file (:attr:`Geometry.metadata`): the header's layout, its
#: ``comment`` and ``obj_info`` lines, and each element other than the vertex element.
LAYOUT, COMMENTS, OBJ_INFO, ELEMENT = "ply/layout", "ply/comments", "ply/obj_info", "ply/element/"
_LINE_KINDS = {"comment": COMMENTS, "obj_info": OBJ_INFO}
#: The comment of a PLY file that metadeform wrote fresh: layout (kept with the header's lines),
#: not content a conversion would lose.
_OWN_COMMENT = "comment written by metadeform"


def _metadata(data: bytes, header: Header, extents: dict, faces: np.ndarray | None) -> dict[str, bytes]:
    """What a fresh PLY write needs to give back this file: the header's lines (``ply/layout``:
    JSON of the format, the element and property declarations in order, and every line, with
    the ``comment`` and ``obj_info`` lines in their own items, ``ply/comments`` and
    ``ply/obj_info``, JSON lists of the lines as in the file), and each element other than the
    vertex element, its bytes as in the file (``ply/element/<name>``). metadeform's own comment of
    a file it wrote is a line of the layout. A ``face`` element that is
    nothing but the triangles of :attr:`Geometry.faces`, in the bytes a fresh write gives them,
    is not kept twice."""
    lines: list = []
    kept: dict[str, list[str]] = {COMMENTS: [], OBJ_INFO: []}
    elements: list[dict] = []
    for line in data[: header.length].decode("latin-1").split("\n")[:-1]:
        words = line.split()
        key = _LINE_KINDS.get(words[0]) if words and line != _OWN_COMMENT else None
        if key is not None:
            lines.append({key.split("/")[1]: len(kept[key])})
            kept[key].append(line)
            continue
        lines.append(line)
        if words and words[0] == "element" and len(words) == 3:
            elements.append({"name": words[1], "count": int(words[2]), "properties": []})
        elif words and words[0] == "property" and elements:
            elements[-1]["properties"].append(words[1:])
    layout = {"format": header.format, "version": header.version, "elements": elements, "lines": lines}
    out = {LAYOUT: json.dumps(layout).encode()}
    out.update({key: json.dumps(v).encode() for key, v in kept.items() if v})
    endian = header.endian
    for el in header.elements:
        if el.name == "vertex":
            continue
        start, end = extents[el.name]
        raw = data[start:end]
        if (
            el.name == "face"
            and faces is not None
            and _face_decl(el) is not None
            and raw == _face_bytes(faces, el, header.format, endian)
        ):
            continue
        out[ELEMENT + el.name] = raw
    return out


def _face_decl(el: Any) -> Any:
    """The list property of a face element that has nothing else, else None."""
    if len(el.props) == 1 and el.props[0].is_list and el.props[0].name in FACE_LISTS:
        return el.props[0]
    return None


def _face_bytes(faces: np.ndarray, el: Any, fmt: str, endian: str) -> bytes:
    """The records of a face element (one list property, see :func:`_face_decl`) holding the
    triangles ``faces``, in the element's types: ``3 a b c`` lines for ascii."""
    prop = _face_decl(el)
    faces = np.asarray(faces)
    info = np.iinfo(prop.type) if np.dtype(prop.type).kind in "iu" else None
    if info is not None and faces.size and (faces.min() < info.min or faces.max() > info.max):
        raise InputError(f"faces: vertex indices up to {faces.max()} do not fit the face element's {prop.type}")
    if fmt == "ascii":
        cols = [_text.format_values(faces[:, j].astype(np.dtype(prop.type))) for j in range(3)]
        return _text.rows_to_bytes([b"3 ", cols[0], b" ", cols[1], b" ", cols[2], b"\n"], len(faces))
    rec = np.empty(len(faces), dtype=[("n", endian + prop.count_type), ("v", endian + prop.type, (3,))])
    rec["n"] = 3
    rec["v"] = faces
    return rec.tobytes()


# --------------------------------------------------------------------------------------- binary


def _read_binary(path, data, header, vi, wanted):
    endian = header.endian
    elements = header.elements
    for el in elements[:vi]:
        if not el.fixed:
            raise UnsupportedPly(
                f"{path}: binary PLY element '{el.name}' before the vertex element has list properties; not supported"
            )
    extents = check_binary(path, header, len(data), bytes_reader(data))
    vertex = elements[vi]
    vdtype = np.dtype([(p.name, endian + p.type) for p in vertex.props])
    off, end = extents[vertex.name]
    rec = np.frombuffer(data, dtype=vdtype, count=vertex.count, offset=off)
    original = {name: rec[name].astype(rec.dtype[name].newbyteorder("=")) for name in wanted}
    faces = None
    face = next((e for e in elements[vi + 1 :] if e.name == "face"), None)
    if face is not None and face.count and not face.fixed:
        start = extents[face.name][0]
        rec_dt, lists = _first_record(path, data, start, face, endian)
        uniform = _uniform(data, start, face, rec_dt, lists)
        faces = None if uniform is None else _triangles(uniform, face, lists)
    return original, off, end, faces, vdtype, extents


def _first_record(path, data, pos, el, endian):
    """The record type of the first record of the list element ``el`` at ``pos`` (its lists'
    lengths as that record has them) and ``[(property index, list length)]``."""
    fields, lists, p = [], [], pos
    for j, prop in enumerate(el.props):
        if not prop.is_list:
            fields.append((f"v{j}", endian + prop.type))
            p += np.dtype(prop.type).itemsize
            continue
        csize = np.dtype(prop.count_type).itemsize
        if p + csize > len(data):
            _fail(path, f"truncated: the file ends inside element '{el.name}'")
        k = int(np.frombuffer(data, dtype=endian + prop.count_type, count=1, offset=p)[0])
        if k < 0:
            _fail(path, f"element '{el.name}' record 0: negative list length {k} for '{prop.name}'")
        fields.append((f"c{j}", endian + prop.count_type))
        fields.append((f"v{j}", endian + prop.type, (k,)))
        lists.append((j, k))
        p += csize + k * np.dtype(prop.type).itemsize
        if p > len(data):
            _fail(
                path,
                f"truncated or corrupt: element '{el.name}' record 0 has a list "
                f"'{prop.name}' of {k} items, past the end of the file",
            )
    return np.dtype(fields), lists


def _uniform(data, pos, el, rec_dt, lists):
    """The element's records as one structured array when every record has the first one's
    layout (``rec_dt``), else None."""
    if el.count * rec_dt.itemsize > len(data) - pos:
        return None
    rec = np.frombuffer(data, dtype=rec_dt, count=el.count, offset=pos)
    return rec if all(bool((rec[f"c{j}"] == k).all()) for j, k in lists) else None


def _triangles(rec, el, lists):
    """The (F, 3) vertex indices of uniform face records with 3-vertex lists, else None."""
    for j, k in lists:
        if el.props[j].name in FACE_LISTS and k == 3:
            return rec[f"v{j}"]
    return None


# ---------------------------------------------------------------------------------------- ascii


def _read_ascii(path, data, header, vi, wanted):
    elements = header.elements
    body = np.frombuffer(data, dtype=np.uint8, offset=header.length)
    ls = _text.line_starts(body)
    n_lines = len(ls) - 1
    skip = sum(e.count for e in elements[:vi])
    vertex = elements[vi]
    n = vertex.count
    first_line = header.n_lines + 1  # file line number of body line 0
    read = bytes_reader(data)
    whole = n_lines - int(len(body) > 0 and body[-1] != 10)  # lines that end with a newline
    if whole < skip:
        check_ascii(path, elements[:vi], read, header.length, len(data), first_line, n, tail=False)
    if whole < skip + n:
        vertex_cut(path, n, max(whole - skip, 0), first_line + whole - 1, n_lines - whole)
    vs, ve = int(ls[skip]), int(ls[skip + n])
    spans = check_ascii(path, elements[:vi], read, header.length, header.length + vs, first_line, n, tail=False)
    # The elements after the vertices (every line checked, nothing but whitespace after them),
    # before the vertex lines' values, as the streaming reader checks them when it opens the file.
    after = elements[vi + 1 :]
    start = header.length + ve
    spans.update(check_ascii(path, after, read, start, len(data), first_line + skip + n, n, tail=True))
    check_final_newline(path, read, header.length, len(data))
    block = body[vs:ve]
    tok = _text.Tokens(block)
    ncol = len(vertex.props)
    bad = np.flatnonzero(tok.per_line != ncol)
    if bad.size:
        k = int(bad[0])
        _fail(
            path,
            f"line {first_line + skip + k}: vertex {k} has {tok.per_line[k]} values, expected "
            f"{ncol} (is the vertex count in the header right?)",
        )
    try:
        values = _text.parse_numbers(block, tok.starts, tok.ends).reshape(n, ncol)
    except _text.BadToken as exc:
        k, c = divmod(exc.index, ncol)
        _fail(
            path,
            f"line {first_line + skip + k}: vertex {k} property '{vertex.props[c].name}' is "
            f"not a number: {tok.text(block, exc.index)!r}",
        )
    cols = {p.name: j for j, p in enumerate(vertex.props)}
    props = {p.name: p for p in vertex.props}
    types = {name: np.dtype(props[name].type) for name in wanted}
    original = typed_columns(path, block, tok, values, cols, types, first_line + skip, 0)
    del values, tok
    spans[vertex.name] = (header.length + vs, header.length + ve)
    faces = None
    face = next((e for e in after if e.name == "face"), None)
    if face is not None and face.count:
        a, b = spans[face.name]
        faces = _ascii_triangles(np.frombuffer(data, dtype=np.uint8, count=b - a, offset=a), face)
    # the last element's lines run to the end of the file
    last = elements[-1].name
    spans[last] = (spans[last][0], len(data))
    return original, header.length + vs, header.length + ve, faces, spans


def _ascii_triangles(block, el):
    """Triangles of an ASCII face element whose every line is ``[fixed...] 3 a b c [fixed...]``."""
    lists = [j for j, p in enumerate(el.props) if p.is_list]
    if len(lists) != 1 or el.props[lists[0]].name not in FACE_LISTS:
        return None
    j = lists[0]
    tok = _text.Tokens(block)
    if len(tok.per_line) != el.count or (tok.per_line != len(el.props) + 3).any():
        return None
    idx = tok.first[:, None] + j + np.arange(4)
    try:
        vals = _text.parse_numbers(block, tok.starts[idx.ravel()], tok.ends[idx.ravel()], dtype=np.int64).reshape(-1, 4)
    except _text.BadToken:
        return None
    if (vals[:, 0] != 3).any():
        return None
    return vals[:, 1:]


# ---------------------------------------------------------------------------------------- write


def write_same(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from a PLY file back to the open binary file ``f``, in the file's own
    format with its header and every element and property kept: vertex positions (and normals)
    are stored in the file's property types, and values that did not change keep their exact
    bytes (ASCII: their exact text; changed values get the shortest text that reads back to the
    same number)."""
    state = geometry._state
    assert isinstance(state, _PlyState)  # io.write calls this for a geometry read from a PLY file
    points = geometry.points
    if points.shape[0] != state.n:
        raise InputError(f"geometry.points: expected {state.n} rows (the file's vertices), got {points.shape[0]}")
    updates = []  # (property name, new values in the property type, changed mask)
    sources = [(state.pos_names, points)]
    if state.nrm_names and geometry.normals is not None:
        if geometry.normals.shape[0] != state.n:
            raise InputError(
                f"geometry.normals: expected {state.n} rows (the file's vertices), got {geometry.normals.shape[0]}"
            )
        sources.append((state.nrm_names, geometry.normals))
    for names, arr in sources:
        for j, name in enumerate(names):
            new = store(
                arr[:, j], state.types[name], name="points" if names is state.pos_names else "normals", column=name
            )
            mask = _text.changed(new, state.original[name])
            if mask.any():
                updates.append((name, new, mask))
    data = state.data
    if not updates:
        f.write(data)
        return
    view = memoryview(data)
    block: bytes | memoryview
    if state.vdtype is not None:
        rec = np.frombuffer(data, dtype=state.vdtype, count=state.n, offset=state.vstart).copy()
        for name, new, mask in updates:
            col = rec[name]
            col[mask] = new[mask]
        block = rec.tobytes()
    else:
        buf = np.frombuffer(data, dtype=np.uint8)[state.vstart : state.vend]
        tok = _text.Tokens(buf)
        index_parts, text_parts = [], []
        for name, new, mask in updates:
            rows = np.flatnonzero(mask)
            index_parts.append(rows * state.n_columns + state.columns[name])
            text_parts.append(_text.format_values(new[rows]))
        index = np.concatenate(index_parts)
        texts = np.concatenate(text_parts)
        order = np.argsort(index, kind="stable")
        index = index[order]
        block = _text.splice(buf, tok.starts[index], tok.ends[index], texts[order]).data
    f.write(view[: state.vstart])
    f.write(block)
    f.write(view[state.vend :])


#: numpy type code -> PLY type name, for fresh files.
_PLY_NAMES = {
    "i1": "char",
    "u1": "uchar",
    "i2": "short",
    "u2": "ushort",
    "i4": "int",
    "u4": "uint",
    "f4": "float",
    "f8": "double",
}


def _ply_type(dtype: np.dtype) -> str | None:
    """The PLY type name of a numpy dtype, or None where PLY has none (64-bit integers, bool, ...)."""
    return _PLY_NAMES.get(np.dtype(dtype).newbyteorder("=").str[1:])


def _columns(name: str, values: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """One vertex property per column: ``name`` for an (N,) attribute, ``name_0``... for (N, k)."""
    if values.ndim == 1:
        return [(name, values)]
    return [(f"{name}_{j}", values[:, j]) for j in range(values.shape[1])]


def _texts(values: np.ndarray) -> np.ndarray:
    """The ASCII PLY text of values: floats the shortest that reads back to the same value of their
    type, integers their decimal digits (64-bit ones too)."""
    return _text.format_values(values) if values.dtype.kind == "f" else np.asarray(values).astype("S")


def _metadata_json(geometry: Geometry, key: str) -> Any:
    raw = geometry.metadata.get(key)
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except ValueError as exc:
        raise InputError(f"metadata[{key!r}]: not JSON ({exc})") from None


def _metadata_lines(geometry: Geometry, key: str) -> list[str] | None:
    """A JSON list of header lines (``ply/comments``, ``ply/obj_info``), checked."""
    value = _metadata_json(geometry, key)
    if value is None:
        return None
    if not isinstance(value, list) or not all(isinstance(v, str) and "\n" not in v for v in value):
        raise InputError(f"metadata[{key!r}]: expected a JSON list of header lines")
    return value


@dataclass(frozen=True)
class _Layout:
    """The header a fresh write reproduces (``ply/layout`` with its comments and obj_info)."""

    lines: list  # every header line, "ply" to "end_header"
    header: Header
    props: dict  # element name -> the words after "property" of each of its property lines


def _layout(geometry: Geometry) -> _Layout | None:
    """The ``ply/layout`` item of ``geometry`` with the comment and obj_info lines it still has
    merged in, parsed; None where it has none."""
    spec = _metadata_json(geometry, LAYOUT)
    if spec is None:
        return None
    where = f"metadata[{LAYOUT!r}]"
    if not isinstance(spec, dict) or not isinstance(spec.get("lines"), list):
        raise InputError(f"{where}: expected a JSON object with the header's 'lines'")
    kept = {k.split("/")[1]: _metadata_lines(geometry, k) for k in (COMMENTS, OBJ_INFO)}
    lines: list[str] = []
    for entry in spec["lines"]:
        if isinstance(entry, str) and "\n" not in entry:
            lines.append(entry)
            continue
        if not (isinstance(entry, dict) and len(entry) == 1):
            raise InputError(f"{where}: a line is {entry!r}, expected a string or {{'comments': index}}")
        ((kind, k),) = entry.items()
        if kind not in kept or isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise InputError(f"{where}: a line is {entry!r}, expected {{'comments' or 'obj_info': index}}")
        source = kept[kind]
        if source is not None and k < len(source):  # None: the item was dropped
            lines.append(source[k])
    try:
        data = ("\n".join(lines) + "\n").encode("latin-1")
        header = parse_header(where, data)
        vertex_roles(where, header)
    except UnicodeEncodeError:
        raise InputError(f"{where}: a header line has characters beyond latin-1") from None
    except FormatError as exc:
        raise InputError(str(exc)) from None
    props: dict[str, list[list[str]]] = {}
    current = None
    for line in lines:
        words = line.split()
        if words[:1] == ["element"]:
            current = words[1]
            props[current] = []
        elif words[:1] == ["property"] and current is not None:
            props[current].append(words[1:])
    return _Layout(lines, header, props)


def _raw_triangles(raw: bytes, el: Any, fmt: str, endian: str) -> np.ndarray | None:
    """The triangles of a face element's bytes (as :func:`read` decodes them), or None."""
    if el.count == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if fmt == "ascii":
        return _ascii_triangles(np.frombuffer(raw.rstrip(), dtype=np.uint8), el)
    try:
        rec_dt, lists = _first_record("face", raw, 0, el, endian)
    except FormatError:
        return None
    rec = _uniform(raw, 0, el, rec_dt, lists)
    return None if rec is None else _triangles(rec, el, lists)


def _vertex_columns(geometry: Geometry, layout: _Layout) -> tuple[bool, list[tuple[str, str, np.ndarray]]]:
    """The vertex properties a fresh write gives ``geometry`` under ``layout``: ``(True,
    columns)`` where the geometry has exactly the declared properties (positions, normals and
    every attribute, each attribute of its declared type: the declaration is kept and the
    positions stored in their declared types), else ``(False, columns)`` for a new declaration
    (declared names and spellings where they fit). ``columns``: ``[(PLY type name, property
    name, (N,) values)]``."""
    roles = vertex_roles("", layout.header)
    declared = {words[1]: words[0] for words in layout.props["vertex"]}
    triple = roles.normals
    attrs = [name for name in declared if name not in POSITION + (triple or ())]
    points, normals = geometry.points, geometry.normals
    same = (
        (normals is not None) == (triple is not None)
        and sorted(geometry.attributes) == sorted(attrs)
        and all(
            v.ndim == 1 and v.dtype.newbyteorder("=") == np.dtype(TYPES[declared[k]])
            for k, v in geometry.attributes.items()
        )
    )
    if same:
        sources = {k: ("points", points[:, j]) for j, k in enumerate(POSITION)}
        if triple is not None and normals is not None:
            sources.update({k: ("normals", normals[:, j]) for j, k in enumerate(triple)})
        out = []
        for name, t in declared.items():
            if name in sources:
                what, values = sources[name]
                out.append((t, name, store(values, np.dtype(TYPES[t]), name=what, column=name)))
            else:
                out.append((t, name, geometry.attributes[name]))
        return True, out

    def spell(name: str, dtype: np.dtype) -> str:
        t = declared.get(name)
        if t is not None and np.dtype(TYPES[t]) == dtype.newbyteorder("="):
            return t
        ptype = _ply_type(dtype)
        if ptype is None:  # pragma: no cover - refused by _lost before writing
            raise InputError(f"attributes[{name!r}]: PLY has no type for {dtype}")
        return ptype

    cols = [(spell(k, points.dtype), k, points[:, j]) for j, k in enumerate(POSITION)]
    if normals is not None:
        cols += [(spell(k, normals.dtype), k, normals[:, j]) for j, k in enumerate(triple or ("nx", "ny", "nz"))]
    for name, values in geometry.attributes.items():
        cols += [(spell(k, v.dtype), k, v) for k, v in _columns(name, values)]
    return False, cols


def _vertex_bytes(cols: list[tuple[str, str, np.ndarray]], n: int, fmt: str, endian: str) -> bytes:
    if fmt == "ascii":
        pieces: list = []
        for i, (_, _, values) in enumerate(cols):
            pieces += [b" "] if i else []
            pieces.append(_texts(values))
        return _text.rows_to_bytes(pieces + [b"\n"], n)
    rec = np.empty(n, dtype=[(f"c{i}", endian + TYPES[t]) for i, (t, _, _) in enumerate(cols)])
    for i, (_, _, values) in enumerate(cols):
        rec[f"c{i}"] = values
    return rec.tobytes()


_STANDARD_FACE = "property list uchar int vertex_indices"


def _write_laid_out(geometry: Geometry, layout: _Layout, f: IO[bytes]) -> None:
    """A fresh PLY with the header of ``layout``: its format, comments, obj_info and element
    declarations in order; the vertex element from the geometry; every other element from its
    ``ply/element/<name>`` item (an element without one is left out), the face element from
    :attr:`Geometry.faces` where the item's triangles are not those faces."""
    header, fmt, endian = layout.header, layout.header.format, layout.header.endian
    n = len(geometry)
    faces = geometry.faces
    # per element: None (declaration kept), [] (left out), or its new declaration lines
    decl: dict[str, list[str] | None] = {}
    body: dict[str, bytes] = {}
    same, cols = _vertex_columns(geometry, layout)
    vertex = next(e for e in header.elements if e.name == "vertex")
    if not same:
        decl["vertex"] = [f"element vertex {n}"] + [f"property {t} {name}" for t, name, _ in cols]
    elif n != vertex.count:
        decl["vertex"] = [f"element vertex {n}"] + [f"property {' '.join(w)}" for w in layout.props["vertex"]]
    else:
        decl["vertex"] = None
    body["vertex"] = _vertex_bytes(cols, n, fmt, endian)
    appended: list[str] = []
    for el in header.elements:
        if el.name == "vertex":
            continue
        raw = geometry.metadata.get(ELEMENT + el.name)
        if el.name != "face":
            decl[el.name] = None if raw is not None else []
            body[el.name] = raw or b""
            continue
        tris = None if raw is None else _raw_triangles(raw, el, fmt, endian)
        if raw is not None and (np.array_equal(tris, faces) if tris is not None else faces is None):
            decl[el.name], body[el.name] = None, raw  # the element as it was (other properties too)
        elif faces is None:
            decl[el.name] = []
        elif _face_decl(el) is not None:  # the declaration holds the new faces
            decl[el.name] = None if len(faces) == el.count else [f"element face {len(faces)}", *_prop_lines(layout)]
            body[el.name] = _face_bytes(faces, el, fmt, endian)
        else:
            decl[el.name] = [f"element face {len(faces)}", _STANDARD_FACE]
            body[el.name] = _standard_faces(faces, fmt, endian)
    if faces is not None and "face" not in decl:
        appended = [f"element face {len(faces)}", _STANDARD_FACE]
        body["face"] = _standard_faces(faces, fmt, endian)
    out: list[str] = []
    current = None
    for line in layout.lines:
        words = line.split()
        if words[:1] == ["element"]:
            current = words[1]
            new = decl[current]
            out += [line] if new is None else new
        elif words[:1] == ["property"]:
            if decl[current] is None:  # type: ignore[index]
                out.append(line)
        elif words[:1] == ["end_header"]:
            out += appended + [line]
        else:
            out.append(line)
    f.write(("\n".join(out) + "\n").encode("latin-1"))
    for el in header.elements:
        if decl[el.name] != []:
            f.write(body[el.name])
    if appended:
        f.write(body["face"])


def _prop_lines(layout: _Layout) -> list[str]:
    return [f"property {' '.join(w)}" for w in layout.props["face"]]


def _standard_faces(faces: np.ndarray, fmt: str, endian: str) -> bytes:
    """``faces`` as the records of :data:`_STANDARD_FACE`."""
    el = Element("face", len(faces), 0, [Prop("vertex_indices", "i4", "u1")])
    return _face_bytes(faces, el, fmt, endian)


def _write_plain(geometry: Geometry, f: IO[bytes]) -> None:
    """``binary_little_endian`` with x y z, nx ny nz, every attribute as a vertex property of its
    type, and a face element; the geometry's ``ply/comments`` and ``ply/obj_info`` lines, if any,
    in the header."""
    points = geometry.points
    n = points.shape[0]
    cols: list[tuple[str, np.ndarray]] = [
        (k, store(points[:, j], points.dtype, name="points", column=k)) for j, k in enumerate("xyz")
    ]
    if geometry.normals is not None:
        cols += [(k, geometry.normals[:, j]) for j, k in enumerate(("nx", "ny", "nz"))]
    for name, values in geometry.attributes.items():
        cols += _columns(name, values)
    carried = (_metadata_lines(geometry, COMMENTS) or []) + (_metadata_lines(geometry, OBJ_INFO) or [])
    lines = ["ply", "format binary_little_endian 1.0", *carried, _OWN_COMMENT, f"element vertex {n}"]
    fields = []
    for name, values in cols:
        ptype = _ply_type(values.dtype)
        if ptype is None:  # pragma: no cover - refused by _lost before writing
            raise InputError(f"attributes[{name!r}]: PLY has no type for {values.dtype}")
        lines.append(f"property {ptype} {name}")
        fields.append((name, "<" + values.dtype.newbyteorder("=").str[1:]))
    faces = geometry.faces
    if faces is not None:
        lines += [f"element face {len(faces)}", _STANDARD_FACE]
    lines.append("end_header")
    rec = np.empty(n, dtype=np.dtype(fields))
    for name, values in cols:
        rec[name] = values
    f.write(("\n".join(lines) + "\n").encode("latin-1"))
    f.write(rec.tobytes())
    if faces is not None:
        f.write(_standard_faces(faces, "binary_little_endian", "<"))


def write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry that was not read from a PLY file (a conversion, or one made by hand) to
    the open binary file ``f``.

    With a ``ply/layout`` item in :attr:`Geometry.metadata` (a PLY file's, carried through npz),
    the file is laid out as that PLY was: its format, its header lines in order (``comment`` and
    ``obj_info`` lines from ``ply/comments`` and ``ply/obj_info``), the vertex element with the
    declared properties and types where the geometry has exactly those, and every other element
    from its ``ply/element/<name>`` bytes; PLY -> npz -> PLY gives back the same bytes where the
    vertex values' text is their shortest (ASCII) and always for binary files. Without one:
    ``binary_little_endian`` with ``x y z`` (``nx ny nz``), every attribute as a property of its
    type and, when present, a ``face`` element.
    """
    layout = _layout(geometry)
    if layout is None:
        _write_plain(geometry, f)
    else:
        _write_laid_out(geometry, layout, f)


def _lost(geometry: Geometry) -> list[str]:
    """What a fresh PLY write of ``geometry`` cannot hold: attributes of a type PLY has no name for
    (64-bit integers, float16 and others are held where the geometry's ``ply/layout`` declares
    them so), and metadata other than the PLY items it can write."""
    layout = _layout(geometry)
    declared, elements = {}, set()
    if layout is not None:
        declared = {words[1]: np.dtype(TYPES[words[0]]) for words in layout.props["vertex"]}
        elements = {e.name for e in layout.header.elements if e.name != "vertex"}

    def holds(name: str, values: np.ndarray) -> bool:
        return _ply_type(values.dtype) is not None or (
            values.ndim == 1 and declared.get(name) == values.dtype.newbyteorder("=")
        )

    def held(key: str) -> bool:
        return key in (LAYOUT, COMMENTS, OBJ_INFO) or (key.startswith(ELEMENT) and key[len(ELEMENT) :] in elements)

    lost = lost_except(geometry, normals=True, faces=True, attributes=holds, metadata=("",))
    return lost + [k for k in lost_metadata(geometry) if not held(k)]


def _open(path: str) -> Any:
    from ._ply_stream import open_ply

    return open_ply(path)


FORMAT = bytes_format(
    "ply",
    (".ply",),
    read,
    None,
    _lost,
    _open,
    "ascii, binary_little_endian, binary_big_endian; any elements and properties",
    dump_same=write_same,
    dump_fresh=write_fresh,
)
