"""Wavefront OBJ files.

``v x y z [w | r g b]`` lines give the points (float64), ``vn`` lines the normals when they map
one-to-one onto the vertices (as many ``vn`` as ``v`` and every face corner that names a normal
names the one with its vertex's index), else :attr:`Geometry.loose_normals` (each ``vn`` at the
mean position of the vertices whose face corners use it, so that it is carried by the Jacobian
there and written back); ``f`` lines give :attr:`Geometry.faces` when every face is
a triangle. Everything else (comments, ``vt``, groups, materials, ``l``/``p`` elements, extra
``v`` columns such as vertex colors, the exact spacing and line endings) is kept verbatim: only the
changed coordinates are rewritten.

What is read is checked first (one line naming the file and the line, nothing written): ``v`` and
``vn`` lines have 3 numbers, ``vt`` lines 1 to 3; a face has at least 3 corners, all of one form
(``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``, no part left empty), and every vertex, texture
coordinate and normal index it names (1-based, or negative: counted back from the line) is one
the file has. A last line without a newline (a file cut there?) must be a whole statement: a
cut that leaves a shorter but valid statement (``f 1 2 30`` of ``f 1 2 306``) cannot be told
from one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError
from . import _text
from ._format import bytes_format, lost_except
from ._geometry import Geometry

__all__ = ["FORMAT", "read", "write_same", "write_fresh"]


@dataclass(frozen=True)
class _ObjState:
    data: bytes
    v_starts: np.ndarray  # (N, 3) spans of the v coordinates
    v_ends: np.ndarray
    original: np.ndarray  # (N, 3) float64
    vn_starts: np.ndarray | None  # (N, 3) spans of the vn coordinates, when they map 1:1
    vn_ends: np.ndarray | None
    original_normals: np.ndarray | None
    loose_starts: np.ndarray | None = None  # (M, 3) spans of every vn, when they do not
    loose_ends: np.ndarray | None = None
    original_loose: np.ndarray | None = None


#: How many numbers a line of each keyword holds: ``v x y z [w]``, or with a colour
#: ``v x y z r g b [a]`` (the vertex-colour extension MeshLab, Meshroom and others write), ``vn x y z``.
_VALUES = {"v": (3, 4, 6, 7), "vn": (3,)}


def _coords(path, buf, tok, lines, keyword):
    """Parse tokens 1..3 of each of ``lines`` (an ``(L,)`` array of line indices); the line holds
    one of the counts of :data:`_VALUES`, all numbers."""
    count = tok.per_line[lines] - 1
    short = np.flatnonzero(~np.isin(count, _VALUES[keyword]))
    if short.size:
        k = int(lines[short[0]])
        also = " (x y z, with w: 4 numbers, with r g b [a]: 6 or 7)" if keyword == "v" else ""
        _fail(path, f"line {k + 1}: '{keyword}' needs 3 coordinates{also}, got {tok.per_line[k] - 1}")
    more = count > 3
    if more.any():  # the w or colour values: numbers too
        rest = count[more] - 3
        at = np.repeat(tok.first[lines[more]] + 4 - (np.cumsum(rest) - rest), rest) + np.arange(int(rest.sum()))
        try:
            _text.parse_numbers(buf, tok.starts[at], tok.ends[at])
        except _text.BadToken as bad:
            t = int(at[bad.index])
            _fail(path, f"line {tok.line[t] + 1}: '{keyword}' value {tok.text(buf, t)!r} is not a number")
    idx = tok.first[lines][:, None] + 1 + np.arange(3)
    starts, ends = tok.starts[idx], tok.ends[idx]
    try:
        values = _text.parse_numbers(buf, starts.ravel(), ends.ravel()).reshape(-1, 3)
    except _text.BadToken as bad:
        row, col = divmod(bad.index, 3)
        _fail(
            path,
            f"line {lines[row] + 1}: '{keyword}' coordinate {col + 1} is not a number: "
            f"{tok.text(buf, idx[row, col])!r}",
        )
    return values, starts, ends


def _texture_coords(path, buf, tok, lines):
    """Check the ``vt u [v [w]]`` lines: one to three numbers each."""
    count = tok.per_line[lines] - 1
    wrong = (count < 1) | (count > 3)
    if wrong.any():
        k = int(lines[np.flatnonzero(wrong)[0]])
        _fail(path, f"line {k + 1}: 'vt' needs 1 to 3 coordinates, got {tok.per_line[k] - 1}")
    at = np.repeat(tok.first[lines] + 1 - (np.cumsum(count) - count), count) + np.arange(int(count.sum()))
    try:
        _text.parse_numbers(buf, tok.starts[at], tok.ends[at])
    except _text.BadToken as bad:
        t = int(at[bad.index])
        _fail(path, f"line {int(tok.line[t]) + 1}: 'vt' coordinate is not a number: {tok.text(buf, t)!r}")


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


_PLURAL = {"vertex": "vertices", "normal": "normals", "texture coordinate": "texture coordinates"}


def _resolve(path, kind, raw, before, total, line_of, text_of):
    """0-based indices from OBJ references (1-based, or negative: relative to the ``before``
    elements of the kind defined above the line), each checked against the ``total`` in the file."""
    bad = raw == 0
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        _fail(path, f"line {line_of[i] + 1}: invalid {kind} index {text_of(i)!r} in a face")
    idx = np.where(raw > 0, raw - 1, before + raw)
    bad = (idx < 0) | (idx >= total)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        if raw[i] < 0:
            _fail(
                path,
                f"line {line_of[i] + 1}: face refers to {kind} {raw[i]} (counted back), but "
                f"{int(before[i])} {_PLURAL[kind]} come before it",
            )
        _fail(path, f"line {line_of[i] + 1}: face refers to {kind} {raw[i]}, but the file has {total} {_PLURAL[kind]}")
    return idx


#: Keywords of OBJ statements (with ``#`` comments, the lines an OBJ file holds): a last line
#: without a newline must start with one of them.
_KEYWORDS = frozenset(
    b"v vt vn vp f l p o g s usemtl mtllib maplib usemap cstype deg bmat step curv curv2 surf parm "
    b"trim hole scrv sp end con mg bevel c_interp d_interp lod shadow_obj trace_obj ctech stech".split()
)


def _last_line(path: str, buf: np.ndarray, tok: _text.Tokens) -> None:
    """A file that does not end with a newline was maybe cut: its last line must be a statement
    (its own checks, for ``v``, ``vn``, ``vt`` and ``f``, see that it is whole) or a comment."""
    if not len(buf) or buf[-1] == 10 or not tok.per_line[-1]:
        return
    first = int(tok.first[-1])
    word = buf[tok.starts[first] : tok.ends[first]].tobytes()
    if word not in _KEYWORDS and not word.startswith(b"#"):
        _fail(
            path,
            f"line {tok.n_lines}: the file ends inside a line ({tok.text(buf, first)!r} is no OBJ "
            f"statement, and no newline follows)",
        )


def read(path: str, data: bytes) -> Geometry:
    """Parse the bytes of an OBJ file (see :func:`metadeform.io.read`)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size and (buf == 0).any():
        _fail(path, "not a text OBJ file (it contains NUL bytes)")
    control = np.flatnonzero((buf < 9) | ((buf > 13) & (buf < 32)) | (buf == 127))
    if control.size:  # comments included: the file is written back byte for byte
        at = int(control[0])
        line = int(np.count_nonzero(buf[:at] == 10)) + 1
        _fail(path, f"line {line}: a control byte (0x{int(buf[at]):02x}) at byte {at}: not a text OBJ file")
    tok = _text.Tokens(buf)
    lines = np.flatnonzero(tok.per_line > 0)
    ft = tok.first[lines]
    s = tok.starts[ft]
    width = tok.ends[ft] - s
    b0 = buf[s]
    b1 = buf[np.minimum(s + 1, max(len(buf) - 1, 0))]
    v_lines = lines[(width == 1) & (b0 == ord("v"))]
    vn_lines = lines[(width == 2) & (b0 == ord("v")) & (b1 == ord("n"))]
    vt_lines = lines[(width == 2) & (b0 == ord("v")) & (b1 == ord("t"))]
    f_lines = lines[(width == 1) & (b0 == ord("f"))]
    del ft, s, width, b0, b1, lines
    _last_line(path, buf, tok)

    points, v_starts, v_ends = _coords(path, buf, tok, v_lines, "v")
    vn, vn_starts, vn_ends = _coords(path, buf, tok, vn_lines, "vn")
    _texture_coords(path, buf, tok, vt_lines)
    n, n_vn, n_vt = len(points), len(vn), len(vt_lines)

    # Face corners: tokens 1.. of every f line, each "v", "v/vt", "v//vn" or "v/vt/vn".
    per_face = tok.per_line[f_lines] - 1
    if (per_face < 3).any():
        k = int(f_lines[np.flatnonzero(per_face < 3)[0]])
        _fail(path, f"line {k + 1}: 'f' needs at least 3 vertices, got {tok.per_line[k] - 1}")
    total = int(per_face.sum())
    offsets = np.cumsum(per_face) - per_face
    corner = np.repeat(tok.first[f_lines] + 1 - offsets, per_face) + np.arange(total)
    line_of = np.repeat(f_lines, per_face)
    cs, ce = tok.starts[corner], tok.ends[corner]
    slashes = np.flatnonzero(buf == ord("/"))
    k1 = np.searchsorted(slashes, cs)
    pad = np.concatenate((slashes, [len(buf), len(buf)]))
    s1 = np.minimum(pad[k1], ce)
    has1 = s1 < ce
    s2 = np.where(has1, np.minimum(pad[k1 + 1], ce), ce)
    has2 = has1 & (s2 < ce)
    has_t = has1 & (s2 > s1 + 1)
    has_n = has2 & (s2 + 1 < ce)

    def corner_text(i):
        return buf[cs[i] : ce[i]].tobytes().decode("utf-8", "replace")

    if (s1 == cs).any():
        i = int(np.flatnonzero(s1 == cs)[0])
        _fail(path, f"line {line_of[i] + 1}: face corner {corner_text(i)!r} has no vertex index")
    empty = (has1 & ~has2 & ~has_t) | (has2 & ~has_n)  # "1/", "1//", "1/2/": a part is missing
    if empty.any():
        i = int(np.flatnonzero(empty)[0])
        _fail(
            path,
            f"line {line_of[i] + 1}: face corner {corner_text(i)!r} is cut (expected v, v/vt, v//vn or v/vt/vn)",
        )
    try:
        raw_v = _text.parse_numbers(buf, cs, s1, dtype=np.int64)
    except _text.BadToken as bad:
        _fail(path, f"line {line_of[bad.index] + 1}: invalid vertex index in face corner {corner_text(bad.index)!r}")
    form = has_t.astype(np.int8) + 2 * has_n  # v, v/vt, v//vn, v/vt/vn: one form for every corner of a face
    mixed = form != np.repeat(form[offsets], per_face)
    if mixed.any():
        i = int(np.flatnonzero(mixed)[0])
        j = int(offsets[np.searchsorted(offsets, i, side="right") - 1])
        _fail(
            path,
            f"line {line_of[i] + 1}: face corners {corner_text(j)!r} and {corner_text(i)!r} differ in form "
            f"(a face's corners are all v, v/vt, v//vn or v/vt/vn)",
        )
    vidx = _resolve(path, "vertex", raw_v, np.searchsorted(v_lines, line_of), n, line_of, corner_text)
    faces = vidx.reshape(-1, 3) if total and (per_face == 3).all() else None

    with_t = np.flatnonzero(has_t)
    try:
        raw_t = _text.parse_numbers(buf, s1[with_t] + 1, s2[with_t], dtype=np.int64)
    except _text.BadToken as bad:
        i = int(with_t[bad.index])
        _fail(path, f"line {line_of[i] + 1}: invalid texture coordinate index in face corner {corner_text(i)!r}")
    _resolve(
        path,
        "texture coordinate",
        raw_t,
        np.searchsorted(vt_lines, line_of[with_t]),
        n_vt,
        line_of[with_t],
        lambda i: corner_text(with_t[i]),
    )

    normals = None
    loose = None
    with_n = np.flatnonzero(has_n)
    if n_vn or with_n.size:
        try:
            raw_n = _text.parse_numbers(buf, s2[with_n] + 1, ce[with_n], dtype=np.int64)
        except _text.BadToken as bad:
            i = int(with_n[bad.index])
            _fail(path, f"line {line_of[i] + 1}: invalid normal index in face corner {corner_text(i)!r}")
        nidx = _resolve(
            path,
            "normal",
            raw_n,
            np.searchsorted(vn_lines, line_of[with_n]),
            n_vn,
            line_of[with_n],
            lambda i: corner_text(with_n[i]),
        )
        if n_vn == n and (nidx == vidx[with_n]).all():
            normals = vn
    if normals is None and n_vn:
        # vn shared by face corners: each one sits at the mean of the vertices whose corners use it
        sums = np.zeros((n_vn, 3))
        np.add.at(sums, nidx, points[vidx[with_n]])
        counts = np.bincount(nidx, minlength=n_vn)
        sites = np.full((n_vn, 3), np.nan)  # an unused vn has no site: it stays as it is
        used = counts > 0
        sites[used] = sums[used] / counts[used, None]
        loose = (sites, vn)
    state = _ObjState(
        data=data,
        v_starts=v_starts,
        v_ends=v_ends,
        original=points.copy(),
        vn_starts=vn_starts if normals is not None else None,
        vn_ends=vn_ends if normals is not None else None,
        original_normals=normals.copy() if normals is not None else None,
        loose_starts=vn_starts if loose is not None else None,
        loose_ends=vn_ends if loose is not None else None,
        original_loose=vn.copy() if loose is not None else None,
    )
    extras = ["OBJ vn normals shared by face corners"] if loose is not None else []
    return Geometry(points, normals, faces, loose_normals=loose, extras=extras, format="obj", source=path, _state=state)


def write_same(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from an OBJ file to the open binary file ``f``, byte for byte except
    the ``v`` (and mapped ``vn``) coordinates that changed, which get their shortest round-trip
    text."""
    state = geometry._state
    assert isinstance(state, _ObjState)  # io.write calls this for a geometry read from an OBJ
    points = geometry.points
    n = state.original.shape[0]
    if points.shape[0] != n:
        raise InputError(f"geometry.points: expected {n} rows (the file's vertices), got {points.shape[0]}")
    parts: list[tuple[np.ndarray, Any, Any, Any]] = [
        (np.asarray(points, dtype=np.float64), state.original, state.v_starts, state.v_ends)
    ]
    if state.original_normals is not None and geometry.normals is not None:
        if geometry.normals.shape[0] != n:
            raise InputError(f"geometry.normals: expected {n} rows, got {geometry.normals.shape[0]}")
        parts.append(
            (np.asarray(geometry.normals, dtype=np.float64), state.original_normals, state.vn_starts, state.vn_ends)
        )
    if state.original_loose is not None and geometry.loose_normals is not None:
        parts.append(
            (
                np.asarray(geometry.loose_normals[1], dtype=np.float64),
                state.original_loose,
                state.loose_starts,
                state.loose_ends,
            )
        )
    _text.write_changed(f, state.data, parts)


def write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry`` to the open binary file ``f`` as ``v``, ``vn`` and ``f`` lines."""
    points = np.asarray(geometry.points, dtype=np.float64)
    n = len(points)
    f.write(b"# written by metadeform\n")

    def rows(prefix: bytes, arr: np.ndarray) -> bytes:
        pieces: list[Any] = [prefix]
        for j in range(3):
            pieces += [_text.format_values(arr[:, j]), b" " if j < 2 else b"\n"]
        return _text.rows_to_bytes(pieces, len(arr))

    f.write(rows(b"v ", points))
    if geometry.normals is not None:
        f.write(rows(b"vn ", np.asarray(geometry.normals, dtype=np.float64)))
    if geometry.faces is not None and len(geometry.faces):
        faces = np.asarray(geometry.faces, dtype=np.int64)
        if faces.min() < 0 or faces.max() >= n:
            raise InputError(f"geometry.faces: indices must be in [0, {n}), got {faces.min()}..{faces.max()}")
        one = (faces + 1).astype("S")
        pieces: list[Any] = [b"f "]
        for j in range(3):
            pieces.append(one[:, j])
            if geometry.normals is not None:
                pieces += [b"//", one[:, j]]
            pieces.append(b" " if j < 2 else b"\n")
        f.write(_text.rows_to_bytes(pieces, len(faces)))


def _lost(geometry: Geometry) -> list[str]:
    return lost_except(geometry, normals=True, faces=True)


FORMAT = bytes_format(
    "obj",
    (".obj",),
    read,
    None,
    _lost,
    None,
    "v, vn, f; everything else kept",
    dump_same=write_same,
    dump_fresh=write_fresh,
)
