"""PLY files: ``ascii``, ``binary_little_endian`` and ``binary_big_endian``.

The header is parsed (format, elements, properties including lists; ``comment`` and ``obj_info``
lines are kept with the rest of the header, which is written back byte for byte). The vertex
element is read into a numpy structured array (binary: :func:`numpy.frombuffer` with the file's
byte order; ASCII: one vectorized parse of the vertex lines). Elements before the vertex element
are skipped by size (binary; fixed-size properties only) or by line count (ASCII); elements after
it (faces with list properties, edges, anything custom) are kept as raw bytes and written back
verbatim. Triangles are decoded for :attr:`Geometry.faces` when every record of a ``face``
element has the same layout with 3 vertex indices.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError
from . import _text
from ._format import bytes_format, lost_except
from ._geometry import Geometry
from ._ply_header import ENCODINGS, FACE_LISTS, POSITION, Header, parse_header, pick, typed_columns, vertex_roles
from ._store import store

__all__ = ["FORMAT", "ENCODINGS", "read", "write"]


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
    elements = header.elements
    roles = vertex_roles(path, header)
    vi, vertex, nrm_names, types = roles.index, roles.element, roles.normals, roles.types
    wanted = tuple(types)
    n = vertex.count
    if header.format == "ascii":
        original, vstart, vend, faces = _read_ascii(path, data, header, vi, wanted)
        vdtype = None
    else:
        original, vstart, vend, faces, vdtype = _read_binary(path, data, header, vi, wanted)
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
    extras = [
        f"PLY element '{e.name}'"
        for e in elements
        if e.name != "vertex" and not (e.name == "face" and faces is not None)
    ]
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
        points, normals, faces, attributes=attributes, extras=extras, format="ply", source=path, _state=state
    )


# --------------------------------------------------------------------------------------- binary


def _read_binary(path, data, header, vi, wanted):
    endian = "<" if header.format == "binary_little_endian" else ">"
    elements = header.elements
    off = header.length
    for el in elements[:vi]:
        if not el.fixed:
            _fail(path, f"binary PLY element '{el.name}' before the vertex element has list properties; not supported")
        off += el.count * el.itemsize
        if off > len(data):
            _fail(path, f"truncated: the file ends inside element '{el.name}' (before the vertices)")
    vertex = elements[vi]
    vdtype = np.dtype([(p.name, endian + p.type) for p in vertex.props])
    need = vertex.count * vdtype.itemsize
    avail = len(data) - off
    if need > avail:
        _fail(
            path,
            f"truncated: {vertex.count} vertices need {need} bytes, the file has {max(avail, 0)} bytes of vertex data",
        )
    rec = np.frombuffer(data, dtype=vdtype, count=vertex.count, offset=off)
    original = {name: rec[name].astype(rec.dtype[name].newbyteorder("=")) for name in wanted}
    faces = _walk_binary_tail(path, data, off + need, elements[vi + 1 :], endian)
    return original, off, off + need, faces, vdtype


def _walk_binary_tail(path, data, pos, after, endian):
    """Check the elements after the vertices (sizes) and decode triangles where possible."""
    faces = None
    for i, el in enumerate(after):
        remaining = len(data) - pos
        if el.fixed:
            size = el.count * el.itemsize
            if size > remaining:
                _fail(path, f"truncated: element '{el.name}' needs {size} bytes, the file has {remaining} left")
            pos += size
            continue
        if el.count == 0:
            continue
        # Layout of the first record; the element is "uniform" if every record has it.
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
        size = el.count * (p - pos)
        uniform = size <= remaining
        if uniform:
            rec = np.frombuffer(data, dtype=np.dtype(fields), count=el.count, offset=pos)
            uniform = all(bool((rec[f"c{j}"] == k).all()) for j, k in lists)
        if not uniform:
            # Variable-length records: keep them raw; only a lower bound on the size is checked.
            least = sum(e.count * e.min_itemsize() for e in after[i:])
            if least > remaining:
                _fail(
                    path,
                    f"truncated: elements {', '.join(repr(e.name) for e in after[i:])} need at "
                    f"least {least} bytes, the file has {remaining} left",
                )
            return faces
        if el.name == "face" and faces is None:
            for j, k in lists:
                if el.props[j].name in FACE_LISTS and k == 3:
                    faces = rec[f"v{j}"]
        pos += size
    trailing = data[pos:]
    if trailing.strip(b" \t\r\n\0"):
        last = f"element '{after[-1].name}'" if after else "the vertex element"
        _fail(
            path, f"{len(trailing)} unexpected bytes after {last} (do the element counts in the header match the data?)"
        )
    return faces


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
    if n_lines < skip + n:
        _fail(
            path,
            f"truncated: expected {n} vertex lines after line {first_line + skip - 1}, found {max(n_lines - skip, 0)}",
        )
    vs, ve = int(ls[skip]), int(ls[skip + n])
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
    # The elements after the vertices: line counts, trailing data, triangles.
    line = skip + n
    faces = None
    for el in elements[vi + 1 :]:
        if n_lines - line < el.count:
            _fail(path, f"truncated: element '{el.name}' needs {el.count} lines, found {n_lines - line}")
        if el.name == "face" and faces is None and el.count:
            faces = _ascii_triangles(body[ls[line] : ls[line + el.count]], el)
        line += el.count
    rest = body[ls[line] :]
    if (~_text.WHITESPACE[rest]).any():
        _fail(
            path,
            f"line {first_line + line}: unexpected data after the last element (do the "
            f"element counts in the header match the data?)",
        )
    return original, header.length + vs, header.length + ve, faces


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


def write(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry`` to the open binary file ``f``.

    A geometry read from a PLY file is written in the file's own format with its header and every
    element and property kept; vertex positions (and normals) are stored in the file's property
    types, and values that did not change keep their exact bytes (ASCII: their exact text; changed
    values get the shortest text that reads back to the same number). Other geometries are written
    as ``binary_little_endian`` with ``x y z`` (``nx ny nz``) and, when present, a ``face``
    element.
    """
    state = geometry._state if isinstance(geometry._state, _PlyState) else None
    if state is None:
        _write_fresh(geometry, f)
        return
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


def _write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    """``binary_little_endian`` with x y z, nx ny nz, every attribute as a vertex property of its
    type, and a face element."""
    points = geometry.points
    n = points.shape[0]
    cols: list[tuple[str, np.ndarray]] = [
        (k, store(points[:, j], points.dtype, name="points", column=k)) for j, k in enumerate("xyz")
    ]
    if geometry.normals is not None:
        cols += [(k, geometry.normals[:, j]) for j, k in enumerate(("nx", "ny", "nz"))]
    for name, values in geometry.attributes.items():
        cols += _columns(name, values)
    lines = ["ply", "format binary_little_endian 1.0", "comment written by metadeform", f"element vertex {n}"]
    fields = []
    for name, values in cols:
        ptype = _ply_type(values.dtype)
        if ptype is None:  # pragma: no cover - refused by _lost before writing
            raise InputError(f"attributes[{name!r}]: PLY has no type for {values.dtype}")
        lines.append(f"property {ptype} {name}")
        fields.append((name, "<" + values.dtype.newbyteorder("=").str[1:]))
    faces = geometry.faces
    if faces is not None:
        lines += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    rec = np.empty(n, dtype=np.dtype(fields))
    for name, values in cols:
        rec[name] = values
    f.write(("\n".join(lines) + "\n").encode("ascii"))
    f.write(rec.tobytes())
    if faces is not None:
        frec = np.empty(len(faces), dtype=np.dtype([("n", "u1"), ("v", "<i4", (3,))]))
        frec["n"] = 3
        frec["v"] = faces
        f.write(frec.tobytes())


def _lost(geometry: Geometry) -> list[str]:
    return lost_except(geometry, normals=True, faces=True, attributes=lambda name, v: _ply_type(v.dtype) is not None)


def _open(path: str) -> Any:
    from ._ply_stream import open_ply

    return open_ply(path)


FORMAT = bytes_format(
    "ply",
    (".ply",),
    read,
    write,
    _lost,
    _open,
    "ascii, binary_little_endian, binary_big_endian; any elements and properties",
)
