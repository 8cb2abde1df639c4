"""Triangle meshes: STL (binary and ASCII) and OFF (``OFF``, ``COFF``, ``NOFF``, ``STOFF`` and their combinations).

STL
    Parsed by trimesh (:func:`trimesh.exchange.stl.load_stl_binary` and ``load_stl_ascii``). STL
    stores every facet with its own three vertex copies; they are kept as they are, in file order,
    never merged (the vertices ``trimesh.load(path, process=False)`` builds; ``process=True`` would
    merge them): ``points`` is ``(3F, 3)``, float32 for binary files and float64 for ASCII ones,
    and ``faces`` is ``[[0, 1, 2], [3, 4, 5], ...]``. A deformation moves the copies of a shared
    corner to the same place, since it maps equal positions to equal positions. Facet normals are
    not per-vertex normals (``normals`` is None): every write recomputes them from the triangles
    written. The two attribute bytes of every binary facet (colour, for some writers) are the
    attribute ``"facet_attribute"`` ((N,) uint16, each point carrying its facet's value) when one
    of them is not zero.

    A same-format write keeps the file: binary stays binary, with its 80-byte header and every
    facet's attribute bytes; ASCII stays ASCII, with its solid names, keywords and layout. Only the
    facets with a moved vertex change: their vertices are stored (binary: float32; ASCII: the
    shortest text that reads back to the float64), and their normal is recomputed as the unit
    normal of ``(b - a) x (c - a)``, computed in float64 from the stored vertices (zero for a
    degenerate triangle; a component equal to the file's keeps its bytes). Unchanged facets keep
    their exact bytes (normals included), so an unchanged geometry is written back byte for byte. The
    records are written with numpy (50-byte records) rather than trimesh's exporter, which writes a
    zero header and zero attribute bytes. A fresh write is a binary STL of the geometry's triangles.

OFF
    Parsed with the vectorized text helpers of :mod:`metadeform.io._text` (trimesh's OFF reader
    drops vertex colours, normals and polygons, so it cannot be the reader of a file that must be
    written back whole). Vertex lines are ``x y z [nx ny nz] [r g b [a]] [s t]`` as the keyword's
    prefixes ``N``, ``C``, ``ST`` say; comments (``#`` to the end of the line) are allowed
    anywhere. ``points`` and ``normals`` are float64; vertex colours are the attribute
    ``"colors"`` ((N, 3) or (N, 4): uint8 when every colour is written as an integer from 0 to
    255, float64 otherwise), texture coordinates ``"texcoords"`` ((N, 2) float64). ``faces`` holds
    the triangles of the face list (None if there are none); a file with other polygons lists
    ``"polygon faces"`` in ``extras`` (and ``"face colors"`` when faces carry colours).

    A same-format write keeps the file's text: header keyword, comments, face list and every value
    that did not change keep their exact bytes; changed coordinates (and normals) get the shortest
    text that reads back to the same float64. A fresh write is ``OFF`` (``COFF`` with vertex
    colours) with the geometry's triangles.

Neither format is streamed (``open`` is None): the dispatcher reads them whole.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError, require
from . import _text
from ._format import bytes_format, lost_metadata
from ._geometry import Geometry
from ._store import store

__all__ = ["FORMATS", "STL", "OFF", "FACET_ATTRIBUTE"]

#: Name of the attribute holding the binary STL facet attribute bytes (one value per point).
FACET_ATTRIBUTE = "facet_attribute"

#: One binary STL facet: normal, three vertices, attribute bytes (50 bytes, little-endian).
_RECORD = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
_HEADER = 84
_FRESH_HEADER = b"binary STL written by metadeform".ljust(80, b" ")


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def _trimesh_stl() -> Any:
    return require("trimesh.exchange.stl", "metadeform.io.mesh (STL files)", "pip install 'metadeform[scans]'")


def _unit_normals(triangles: np.ndarray) -> np.ndarray:
    """Unit normals of ``(b - a) x (c - a)`` of ``(k, 3, 3)`` triangles, in float64; zero where degenerate."""
    t = np.asarray(triangles, dtype=np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    length = np.linalg.norm(n, axis=1)
    ok = np.isfinite(length) & (length > 0)
    out = np.zeros_like(n)
    out[ok] = n[ok] / length[ok, None]
    return out


def _check_faces(faces: np.ndarray, n: int) -> None:
    """A fresh write's faces refer to existing points (InputError naming the face)."""
    if faces.size:
        bad = (faces < 0) | (faces >= n)
        if bad.any():
            i = int(np.flatnonzero(bad.any(axis=1))[0])
            raise InputError(f"faces[{i}]: vertex index {int(faces[i][bad[i]][0])} is out of range for {n} points")


def _unused(geometry: Geometry) -> bool:
    """True when some point of ``geometry`` is in no face."""
    if geometry.faces is None or len(geometry) == 0:
        return False
    used = np.zeros(len(geometry), dtype=bool)
    f = geometry.faces.ravel()
    used[f[(f >= 0) & (f < len(geometry))]] = True
    return not bool(used.all())


# ------------------------------------------------------------------------------------------- STL


@dataclass(frozen=True)
class _StlState:
    data: bytes
    binary: bool
    points: np.ndarray  # (3F, 3) as read: float32 (binary) or float64 (ASCII)


def _keyword(buf: np.ndarray, tok: _text.Tokens, word: bytes) -> np.ndarray:
    """Indices of the tokens equal to ``word`` (lowercase letters; matched case-insensitively)."""
    size = len(word)
    cand = np.flatnonzero((tok.ends - tok.starts) == size)
    cand = cand[(buf[tok.starts[cand]] | 0x20) == word[0]]
    if cand.size == 0:
        return cand
    chars = buf[tok.starts[cand][:, None] + np.arange(size)] | 0x20
    return cand[(chars == np.frombuffer(word, dtype=np.uint8)).all(axis=1)]


def _ascii_layout(path: str, buf: np.ndarray) -> tuple[_text.Tokens, np.ndarray, np.ndarray | None]:
    """Tokens of an ASCII STL, the token indices of its vertex coordinates ``(3F, 3)`` and of its
    facet normals ``(F, 3)`` (None when the facets have no ``normal``); checks the structure."""
    tok = _text.Tokens(buf)
    kw = {w: _keyword(buf, tok, w) for w in (b"solid", b"endsolid", b"facet", b"endfacet", b"vertex", b"normal")}
    n_facet, n_end = len(kw[b"facet"]), len(kw[b"endfacet"])
    if n_end < n_facet:
        _fail(path, f"truncated: the ASCII STL ends inside facet {n_end} (after {n_end} complete facets)")
    if len(kw[b"endsolid"]) < len(kw[b"solid"]):
        _fail(path, f"truncated: the ASCII STL has no 'endsolid' after its last facet ({n_facet} facets)")
    total = len(tok.starts)
    vertex, normal = kw[b"vertex"], kw[b"normal"]
    if len(vertex) != 3 * n_facet or (len(vertex) and vertex[-1] + 3 >= total):
        _fail(path, f"not a valid ASCII STL: {len(vertex)} 'vertex' lines for {n_facet} facets")
    if len(normal) not in (0, n_facet) or (len(normal) and normal[-1] + 3 >= total):
        _fail(path, f"not a valid ASCII STL: {len(normal)} facet normals for {n_facet} facets")
    _check_facets(path, buf, tok, kw, with_normal=len(normal) > 0)
    vtok = vertex[:, None] + np.arange(1, 4)
    ntok = normal[:, None] + np.arange(1, 4) if len(normal) else None
    return tok, vtok, ntok


#: The tokens of an ASCII STL facet (None: a number), with and without its ``normal``.
_FACET: tuple[bytes | None, ...] = (b"facet", b"normal", None, None, None, b"outer", b"loop")
_FACET += (b"vertex", None, None, None) * 3 + (b"endloop", b"endfacet")
_BARE_FACET: tuple[bytes | None, ...] = (b"facet",) + _FACET[5:]


def _check_facets(path: str, buf: np.ndarray, tok: _text.Tokens, kw: dict, with_normal: bool) -> None:
    """Every token of an ASCII STL in its place: each facet is exactly ``facet normal n n n outer
    loop`` (``normal`` and its numbers where the file has them), three ``vertex x y z``, ``endloop
    endfacet``, every number a number; every other token on a ``solid`` or ``endsolid`` line (their
    names), and the last line an ``endsolid`` line. Anything else (a byte flipped into a keyword or
    a number, a line appended after ``endsolid``) is refused: the bytes of an unchanged facet are
    written back as they are."""
    layout = _FACET if with_normal else _BARE_FACET
    total, facets = len(tok.starts), kw[b"facet"]
    if facets.size and facets[-1] + len(layout) > total:
        _fail(path, f"truncated: the ASCII STL ends inside facet {len(facets) - 1}")
    at = facets[:, None] + np.arange(len(layout))
    words = {w: np.zeros(total, dtype=bool) for w in layout if w is not None}
    for w in words:
        words[w][kw[w] if w in kw else _keyword(buf, tok, w)] = True
    for j, word in enumerate(layout):
        if word is None:
            continue
        wrong = np.flatnonzero(~words[word][at[:, j]])
        if wrong.size:
            i = int(wrong[0])
            t = int(at[i, j])
            _fail(
                path,
                f"line {tok.line[t] + 1}: facet {i}: expected '{word.decode()}', found {tok.text(buf, t)!r}",
            )
    numbers = at[:, [j for j, w in enumerate(layout) if w is None]].ravel()
    try:
        _text.parse_numbers(buf, tok.starts[numbers], tok.ends[numbers])
    except _text.BadToken as exc:
        t = int(numbers[exc.index])
        _fail(
            path,
            f"line {tok.line[t] + 1}: facet {exc.index // 12 if with_normal else exc.index // 9}: "
            f"{tok.text(buf, t)!r} is not a number",
        )
    covered = np.zeros(total, dtype=bool)
    covered[at.ravel()] = True
    head = np.zeros(total, dtype=bool)
    head[kw[b"solid"]] = True
    head[kw[b"endsolid"]] = True
    rest = np.flatnonzero(~covered)
    stray = rest[~head[tok.first[tok.line[rest]]]]
    if stray.size:
        t = int(stray[0])
        _fail(
            path,
            f"line {tok.line[t] + 1}: unexpected {tok.text(buf, t)!r} (not part of a facet, a 'solid' or an "
            f"'endsolid' line)",
        )
    last = int(tok.first[tok.line[total - 1]]) if total else -1
    if last < 0 or not np.isin(last, kw[b"endsolid"]):
        _fail(path, f"truncated: the ASCII STL has no 'endsolid' after its last facet ({len(facets)} facets)")


def _looks_ascii(data: bytes) -> bool:
    return data.lstrip()[:5].lower() == b"solid" and not bool((np.frombuffer(data, dtype=np.uint8) < 9).any())


def _read_stl(path: str, data: bytes) -> Geometry:
    """Parse the bytes of an STL file (see :func:`metadeform.io.read`)."""
    declared = int.from_bytes(data[80:84], "little") if len(data) >= _HEADER else -1
    if declared >= 0 and _HEADER + _RECORD.itemsize * declared == len(data):
        return _read_binary_stl(path, data, declared)
    if _looks_ascii(data):
        return _read_ascii_stl(path, data)
    if not data:
        _fail(path, "empty file, not an STL file")
    if declared < 0:
        _fail(
            path,
            f"truncated: {len(data)} bytes, less than the {_HEADER}-byte header of a binary STL "
            f"(and not an ASCII STL: it does not start with 'solid')",
        )
    _fail(
        path,
        f"truncated or corrupt binary STL: the header declares {declared} facets "
        f"({_HEADER + _RECORD.itemsize * declared} bytes), the file has {len(data)} bytes",
    )


def _read_binary_stl(path: str, data: bytes, n_facets: int) -> Geometry:
    stl = _trimesh_stl()
    try:
        loaded = stl.load_stl_binary(io.BytesIO(data))
    except Exception as exc:  # trimesh's HeaderError, numpy's ValueError
        _fail(path, f"not a valid binary STL ({' '.join(str(exc).split()) or type(exc).__name__})")
    if n_facets == 0:
        points = np.zeros((0, 3), dtype=np.float32)
        attribute = np.zeros(0, dtype=np.uint16)
    else:
        points = np.array(loaded["vertices"], dtype=np.float32).reshape(-1, 3)
        attribute = np.asarray(loaded["face_attributes"]["stl"], dtype=np.uint16)
    attributes = {FACET_ATTRIBUTE: np.repeat(attribute, 3)} if attribute.any() else {}
    faces = np.arange(3 * n_facets, dtype=np.int64).reshape(-1, 3)
    state = _StlState(data=data, binary=True, points=points.copy())
    return Geometry(points, None, faces, attributes=attributes, format="stl", source=path, _state=state)


def _read_ascii_stl(path: str, data: bytes) -> Geometry:
    buf = np.frombuffer(data, dtype=np.uint8)
    _, vtok, _ = _ascii_layout(path, buf)
    stl = _trimesh_stl()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # numpy.fromstring on unparsable text
            loaded = stl.load_stl_ascii(io.BytesIO(data))
    except Exception as exc:
        _fail(path, f"not a valid ASCII STL ({' '.join(str(exc).split()) or type(exc).__name__})")
    solids = [loaded] if "vertices" in loaded else list(loaded.get("geometry", {}).values())
    parts = [np.asarray(s["vertices"], dtype=np.float64).reshape(-1, 3) for s in solids]
    points = np.concatenate(parts) if parts else np.zeros((0, 3))
    if len(points) != len(vtok):
        _fail(
            path,
            f"not a valid ASCII STL: {len(vtok)} 'vertex' lines, {len(points)} vertices read "
            f"(a vertex line without 3 numbers?)",
        )
    faces = np.arange(len(points), dtype=np.int64).reshape(-1, 3)
    state = _StlState(data=data, binary=False, points=points.copy())
    return Geometry(points, None, faces, format="stl", source=path, _state=state)


def _write_same_stl(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from an STL file back to the open binary file ``f`` (see the module
    docstring)."""
    state = geometry._state
    assert isinstance(state, _StlState)  # io.write calls this for a geometry read from an STL
    n = len(state.points)
    if len(geometry) != n:
        raise InputError(f"geometry.points: expected {n} rows (3 per facet of {geometry.source}), got {len(geometry)}")
    new = store(geometry.points, state.points.dtype)
    moved = _text.changed(new, state.points)
    facets = np.flatnonzero(moved.reshape(-1, 9).any(axis=1))
    if facets.size == 0:
        f.write(state.data)
        return
    triangles = new.reshape(-1, 3, 3)[facets]
    if state.binary:
        rec = np.frombuffer(state.data, dtype=_RECORD, count=n // 3, offset=_HEADER).copy()
        rec["vertices"][facets] = triangles
        normals = _unit_normals(triangles).astype(np.float32)
        old = rec["normal"][facets]
        rec["normal"][facets] = np.where(normals == old, old, normals)  # an equal value keeps its bytes (-0.0)
        f.write(state.data[:_HEADER])
        f.write(rec.tobytes())
        return
    buf = np.frombuffer(state.data, dtype=np.uint8)
    tok, vtok, ntok = _ascii_layout(geometry.source or "STL", buf)
    index = [vtok[moved]]
    texts = [_text.format_values(new[moved])]
    if ntok is not None:
        spans = ntok[facets].ravel()
        normals = _unit_normals(triangles).ravel()
        try:  # the file's normals: a component of equal value keeps its text ("0" for 0.0 or -0.0)
            differ = normals != _text.parse_numbers(buf, tok.starts[spans], tok.ends[spans])
        except _text.BadToken:
            differ = np.ones(len(spans), dtype=bool)
        index.append(spans[differ])
        texts.append(_text.format_values(normals[differ]))
    idx = np.concatenate(index)
    order = np.argsort(idx, kind="stable")
    idx = idx[order]
    f.write(_text.splice(buf, tok.starts[idx], tok.ends[idx], np.concatenate(texts)[order]).tobytes())


def _write_fresh_stl(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry``'s triangles as a binary STL to the open binary file ``f``."""
    faces = geometry.faces
    if faces is None:
        raise InputError(
            "geometry: an STL file holds triangles, and this geometry has no faces; write a point "
            "format (ply, npz, xyz)"
        )
    _check_faces(faces, len(geometry))
    if len(faces) >= 1 << 32:
        raise InputError(f"geometry.faces: {len(faces)} triangles, more than a binary STL can count")
    points = store(geometry.points, np.float32)
    triangles = points[faces]
    rec = np.zeros(len(faces), dtype=_RECORD)
    rec["vertices"] = triangles
    rec["normal"] = _unit_normals(triangles)
    attribute = geometry.attributes.get(FACET_ATTRIBUTE)
    if attribute is not None and _holds_facet_attribute(attribute, faces):
        rec["attribute"] = attribute[faces[:, 0]]
    f.write(_FRESH_HEADER + np.uint32(len(faces)).astype("<u4").tobytes())
    f.write(rec.tobytes())


def _holds_facet_attribute(values: np.ndarray, faces: np.ndarray) -> bool:
    """A uint16 per-point value that is the same at the three corners of every face."""
    if values.ndim != 1 or values.dtype.newbyteorder("=") != np.uint16:
        return False
    per = values[faces]
    return bool((per == per[:, :1]).all())


def _lost_stl(geometry: Geometry) -> list[str]:
    out = [] if geometry.normals is None else ["normals"]
    faces = geometry.faces
    for name, values in geometry.attributes.items():
        if not (name == FACET_ATTRIBUTE and faces is not None and _holds_facet_attribute(values, faces)):
            out.append(name)
    if _unused(geometry):
        out.append("vertices in no face")
    return out + lost_metadata(geometry)


# ------------------------------------------------------------------------------------------- OFF


@dataclass(frozen=True)
class _OffState:
    data: bytes
    vstart: int  # the vertex lines: data[vstart:vend]
    vend: int
    k: int  # values per vertex line
    points: np.ndarray  # (N, 3) float64 as read
    normals: np.ndarray | None


def _blank_comments(buf: np.ndarray) -> np.ndarray:
    """``buf`` with every ``#`` comment (to the end of its line) replaced by spaces."""
    hashes = np.flatnonzero(buf == 35)
    if hashes.size == 0:
        return buf
    newlines = np.flatnonzero(buf == 10)
    line = np.searchsorted(newlines, hashes)
    line, first = np.unique(line, return_index=True)
    starts = hashes[first]
    ends = np.where(line < len(newlines), newlines[np.minimum(line, len(newlines) - 1)], len(buf))
    delta = np.zeros(len(buf) + 1, dtype=np.int8)
    delta[starts] = 1
    delta[ends] -= 1
    out = buf.copy()
    out[np.cumsum(delta[:-1], dtype=np.int8) > 0] = 32
    return out


def _off_keyword(path: str, word: bytes) -> tuple[bool, bool, bool]:
    """(texture coordinates, colours, normals) of an OFF header keyword."""
    shown = word[:40].decode("latin-1")
    if not word.endswith(b"OFF"):
        _fail(path, f"not an OFF file (the first word is {shown!r}, expected OFF, COFF, NOFF, CNOFF, STOFF, ...)")
    prefix = word[:-3].decode("latin-1")
    st = prefix.startswith("ST")
    letters = prefix[2:] if st else prefix
    if len(set(letters)) != len(letters) or not set(letters) <= set("CN4n"):
        _fail(path, f"not an OFF file (unknown header keyword {shown!r})")
    if "4" in letters or "n" in letters:
        _fail(path, f"{shown}: 4-D and n-D OFF files are not supported")
    return st, "C" in letters, "N" in letters


def _token_has(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, chars: bytes) -> np.ndarray:
    """For every token, whether it contains one of ``chars``."""
    if len(starts) == 0:
        return np.zeros(0, dtype=bool)
    lengths = ends - starts
    width = int(lengths.max())
    pos = np.minimum(starts[:, None] + np.arange(width), len(buf) - 1)
    hit = np.isin(buf[pos], np.frombuffer(chars, dtype=np.uint8)) & (np.arange(width) < lengths[:, None])
    return hit.any(axis=1)


def _read_off(path: str, data: bytes) -> Geometry:
    """Parse the bytes of an OFF file (see :func:`metadeform.io.read`)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    clean = _blank_comments(buf)
    tok = _text.Tokens(clean)
    if len(tok.starts) == 0:
        _fail(path, "empty file, not an OFF file")

    def text(i: int) -> str:
        return tok.text(clean, i)

    st, has_color, has_normals = _off_keyword(path, bytes(clean[tok.starts[0] : tok.ends[0]]))
    lines = np.flatnonzero(tok.per_line > 0)  # the lines with words, in order
    at = 0 if tok.per_line[lines[0]] > 1 else 1  # the counts follow the keyword, or are on the next line
    if at >= len(lines):
        _fail(path, "truncated: no vertex/face count line after the OFF keyword")
    first = 1 if at == 0 else int(tok.first[lines[at]])
    words = [text(i) for i in range(first, int(tok.first[lines[at]] + tok.per_line[lines[at]]))]
    if words and words[0].upper() == "BINARY":
        _fail(path, "binary OFF files are not supported")
    if len(words) not in (2, 3) or not all(w.isdigit() for w in words):
        _fail(path, f"line {lines[at] + 1}: expected the counts 'VERTICES FACES EDGES', got {' '.join(words)!r}")
    nv, nf = int(words[0]), int(words[1])
    vlines = lines[at + 1 : at + 1 + nv]
    if len(vlines) < nv:
        _fail(path, f"truncated: the header declares {nv} vertices, the file has {len(vlines)} vertex lines")
    flines = lines[at + 1 + nv : at + 1 + nv + nf]
    if len(flines) < nf:
        _fail(path, f"truncated: the header declares {nf} faces, the file has {len(flines)} face lines")
    if len(lines) > at + 1 + nv + nf:
        _fail(
            path,
            f"line {lines[at + 1 + nv + nf] + 1}: unexpected data after the {nf} faces (do the counts in "
            f"the header match the data?)",
        )

    # Vertices: x y z [nx ny nz] [colour] [s t], the same number of values on every line.
    base = 3 + 3 * has_normals + 2 * st
    layout = "x y z" + " nx ny nz" * has_normals + " r g b [a]" * has_color + " s t" * st
    per = tok.per_line[vlines]
    k = int(per[0]) if (has_color and nv) else base
    if has_color and nv and k - base not in (3, 4):
        _fail(path, f"line {vlines[0] + 1}: vertex 0 has {k} values, expected {base + 3} or {base + 4} ({layout})")
    bad = np.flatnonzero(per != k)
    if bad.size:
        i = int(bad[0])
        _fail(
            path,
            f"line {vlines[i] + 1}: vertex {i} has {per[i]} values, expected {k} ({layout}; is the vertex "
            f"count in the header right?)",
        )
    t0 = int(tok.first[vlines[0]]) if nv else 0
    vs, ve = (tok.starts[t0 : t0 + nv * k], tok.ends[t0 : t0 + nv * k])
    try:
        values = _text.parse_numbers(clean, vs, ve).reshape(nv, k)
    except _text.BadToken as exc:
        i, c = divmod(exc.index, k)
        _fail(path, f"line {vlines[i] + 1}: vertex {i} value {c + 1} is not a number: {text(t0 + exc.index)!r}")
    points = np.ascontiguousarray(values[:, :3])
    normals = np.ascontiguousarray(values[:, 3:6]) if has_normals else None
    attributes: dict[str, np.ndarray] = {}
    if has_color:
        c0, c1 = 3 + 3 * has_normals, k - 2 * st
        colors = np.ascontiguousarray(values[:, c0:c1])
        sel = (np.arange(nv)[:, None] * k + np.arange(c0, c1)).ravel()
        as_float = _token_has(clean, vs[sel], ve[sel], b".eEnNiI").any()
        if not as_float and ((colors >= 0) & (colors <= 255) & (colors == np.round(colors))).all():
            attributes["colors"] = colors.astype(np.uint8)
        else:
            attributes["colors"] = colors
    if st:
        attributes["texcoords"] = np.ascontiguousarray(values[:, k - 2 :])

    faces, extras = _off_faces(path, clean, tok, flines, nv)
    state = _OffState(
        data=data,
        vstart=int(vs[0]) if nv else 0,
        vend=int(ve[-1]) if nv else 0,
        k=k,
        points=points.copy(),
        normals=None if normals is None else normals.copy(),
    )
    return Geometry(
        points, normals, faces, attributes=attributes, extras=extras, format="off", source=path, _state=state
    )


def _off_faces(
    path: str, clean: np.ndarray, tok: _text.Tokens, flines: np.ndarray, nv: int
) -> tuple[np.ndarray | None, list[str]]:
    """The triangles of the face lines ``k v1 ... vk [colour]``, and the extras of the face list."""
    nf = len(flines)
    if nf == 0:
        return None, []
    first = tok.first[flines]
    per = tok.per_line[flines]
    try:
        count = _text.parse_numbers(clean, tok.starts[first], tok.ends[first], dtype=np.int64)
    except _text.BadToken as exc:
        i = exc.index
        _fail(
            path,
            f"line {flines[i] + 1}: face {i} does not start with its vertex count: {tok.text(clean, int(first[i]))!r}",
        )
    few = np.flatnonzero(count < 3)
    if few.size:
        i = int(few[0])
        _fail(path, f"line {flines[i] + 1}: face {i} declares {count[i]} vertices (a polygon has 3 or more)")
    bad = np.flatnonzero(per < count + 1)
    if bad.size:
        i = int(bad[0])
        _fail(path, f"line {flines[i] + 1}: face {i} declares {count[i]} vertices, the line has {per[i] - 1} values")
    ends = np.cumsum(count)
    offsets = np.repeat(first + 1, count) + (np.arange(int(ends[-1])) - np.repeat(ends - count, count))
    try:
        index = _text.parse_numbers(clean, tok.starts[offsets], tok.ends[offsets], dtype=np.int64)
    except _text.BadToken as exc:
        i = int(np.searchsorted(ends, exc.index, side="right"))
        _fail(
            path,
            f"line {flines[i] + 1}: face {i} has a vertex index that is not an integer: "
            f"{tok.text(clean, int(offsets[exc.index]))!r}",
        )
    out = np.flatnonzero((index < 0) | (index >= nv))
    if out.size:
        j = int(out[0])
        i = int(np.searchsorted(ends, j, side="right"))
        _fail(path, f"line {flines[i] + 1}: face {i} refers to vertex {index[j]}, but there are {nv} vertices")
    extras = []
    triangle = count == 3
    if not triangle.all():
        extras.append("polygon faces")
    if (per > count + 1).any():
        extras.append("face colors")
    if not triangle.any():
        return None, extras
    sel = (ends - count)[triangle][:, None] + np.arange(3)
    return index[sel], extras


def _write_same_off(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from an OFF file back to the open binary file ``f`` (see the module
    docstring)."""
    state = geometry._state
    assert isinstance(state, _OffState)  # io.write calls this for a geometry read from an OFF
    n = len(state.points)
    if len(geometry) != n:
        raise InputError(f"geometry.points: expected {n} rows (the vertices of {geometry.source}), got {len(geometry)}")
    updates = [(0, store(geometry.points, np.float64), state.points)]
    if state.normals is not None and geometry.normals is not None:
        if len(geometry.normals) != n:
            raise InputError(f"geometry.normals: expected {n} rows, got {len(geometry.normals)}")
        updates.append((3, store(geometry.normals, np.float64, name="normals"), state.normals))
    index, texts = [], []
    for col, new, old in updates:
        moved = _text.changed(new, old)
        rows, cols = np.nonzero(moved)
        index.append(rows * state.k + col + cols)
        texts.append(_text.format_values(new[moved]))
    idx = np.concatenate(index)
    if idx.size == 0:
        f.write(state.data)
        return
    order = np.argsort(idx, kind="stable")
    idx = idx[order]
    block = np.frombuffer(state.data, dtype=np.uint8)[state.vstart : state.vend]
    tok = _text.Tokens(_blank_comments(block))
    view = memoryview(state.data)
    f.write(view[: state.vstart])
    f.write(_text.splice(block, tok.starts[idx], tok.ends[idx], np.concatenate(texts)[order]).tobytes())
    f.write(view[state.vend :])


def _off_colors(geometry: Geometry) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """The vertex colours a fresh OFF file holds, and the attributes they come from: ``colors``
    ((N, 3) or (N, 4), uint8 or float), or uint8 ``red green blue [alpha]`` (PLY's names)."""
    attrs = geometry.attributes
    colors = attrs.get("colors")
    if (
        colors is not None
        and colors.ndim == 2
        and colors.shape[1] in (3, 4)
        and (colors.dtype == np.uint8 or colors.dtype.kind == "f")
    ):
        return colors, ("colors",)
    names = ("red", "green", "blue", "alpha") if "alpha" in attrs else ("red", "green", "blue")
    if all(k in attrs and attrs[k].ndim == 1 and attrs[k].dtype == np.uint8 for k in names):
        return np.stack([attrs[k] for k in names], axis=1), names
    return None, ()


def _write_fresh_off(geometry: Geometry, f: IO[bytes]) -> None:
    points = geometry.points
    n = len(points)
    faces = geometry.faces if geometry.faces is not None else np.zeros((0, 3), dtype=np.int64)
    _check_faces(faces, n)
    colors, _ = _off_colors(geometry)
    f.write(b"COFF\n" if colors is not None else b"OFF\n")
    f.write(f"{n} {len(faces)} 0\n".encode("ascii"))
    fv = _text.format_values
    pieces: list = [fv(points[:, 0]), b" ", fv(points[:, 1]), b" ", fv(points[:, 2])]
    if colors is not None:
        for j in range(colors.shape[1]):
            pieces += [b" ", fv(colors[:, j])]
    f.write(_text.rows_to_bytes([*pieces, b"\n"], n))
    f.write(
        _text.rows_to_bytes([b"3 ", fv(faces[:, 0]), b" ", fv(faces[:, 1]), b" ", fv(faces[:, 2]), b"\n"], len(faces))
    )


def _lost_off(geometry: Geometry) -> list[str]:
    _, used = _off_colors(geometry)
    out = [] if geometry.normals is None else ["normals"]
    return out + [k for k in geometry.attributes if k not in used] + lost_metadata(geometry)


STL = bytes_format(
    "stl",
    (".stl",),
    _read_stl,
    None,
    _lost_stl,
    None,
    "binary and ASCII; header, solid names and facet attribute bytes kept; normals recomputed",
    dump_same=_write_same_stl,
    dump_fresh=_write_fresh_stl,
)
OFF = bytes_format(
    "off",
    (".off",),
    _read_off,
    None,
    _lost_off,
    None,
    "OFF, COFF, NOFF, STOFF; vertex colours, comments and the face list kept",
    dump_same=_write_same_off,
    dump_fresh=_write_fresh_off,
)
#: The formats of this module, for the loader table of :mod:`metadeform.io`.
FORMATS = [STL, OFF]
