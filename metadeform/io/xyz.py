"""Point columns in text: ``.xyz``, ``.txt``, ``.pts``, ``.csv``.

Every data line starts with ``x y z``; further columns (colors, normals, intensity, ...) are kept
as their original text. Columns are separated by whitespace, and also by commas or semicolons where
the first data line has one (PDAL's text writer, ``X,Y,Z,Intensity,...``; CloudCompare's ASCII
export with ``,`` or ``;``). Lines whose first token starts with ``#`` or ``//`` are comments,
blank lines are allowed, and the first other line is a header when it holds a single integer (the
point count of Leica-style ``.pts`` files) or starts with a word; all of these are kept verbatim.

Columns. What the columns are is declared, never guessed: by ``columns=["x", "y", "z", "nx", "ny",
"nz", "intensity"]`` (``metadeform deform --columns x,y,z,nx,ny,nz,intensity``), by a comment line
``# columns: x y z nx ny nz intensity`` (the fresh writer emits one), by a header line of names
(``X Y Z R G B``; PDAL's quoted ``"X","Y","Z","Intensity",...``) or a first comment line of names
(CloudCompare's ``//X,Y,Z,R,G,B``) starting with x, y, z. The names ``x y z`` and ``nx ny nz`` are
matched in any case; every other column is an attribute named as the file spells it
(``Intensity``). Declared ``nx ny nz`` are the normals (carried through the deformation by the
Jacobian). Without a declaration, the extra columns of a file whose lines all have the same count
become attributes ``column_4``, ``column_5``, ... (1-based), and six columns whose last three look
like unit vectors give a :class:`~metadeform.errors.MetadeformWarning` (they would not turn with the
surface). Values are float64; changed values are written as their shortest round-trip text (float32
attributes in their float32 shortest form), every other byte (separators, quotes, header) as read.
A fresh write is ``# columns:`` and space-separated lines, or for a ``.csv`` target a header line
and comma-separated lines.

:func:`looks_like_points` tells a file of point columns from other text (a README, notes), cheaply.
"""

from __future__ import annotations

import builtins
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from ..errors import FormatError, InputError, MetadeformWarning
from . import _text, expe
from ._format import DEFAULT_CHUNK, Chunk, bytes_format, lost_except
from ._geometry import Geometry
from ._staged import StagedWriter

__all__ = ["FORMAT", "read", "write_same", "write_fresh", "looks_like_points", "delimiter_of"]


@dataclass(frozen=True)
class _XyzState:
    data: bytes
    starts: np.ndarray  # (N, 3) byte offsets of the x, y, z tokens
    ends: np.ndarray  # (N, 3)
    original: np.ndarray  # (N, 3) float64 values as read
    normal_starts: np.ndarray | None = None  # (N, 3) spans of the declared nx ny nz
    normal_ends: np.ndarray | None = None
    original_normals: np.ndarray | None = None
    names: tuple[str, ...] | None = None  # the column names, declared or numbered
    delimiter: str | None = None  # the field separator besides whitespace ("," or ";")


_NORMAL_NAMES = ("nx", "ny", "nz")
_DECLARED = b"# columns:"
#: Field separators other than whitespace: ``;`` first (a file that uses it may write decimal commas).
_DELIMITERS = (b";", b",")
#: Lines looked at for the separator and a CloudCompare ``//X,Y,Z`` header (the start of the file).
_HEAD_LINES = 1000
_QUOTES = "\"'"


def _split_names(text: str) -> list[str]:
    """Column names separated by whitespace, commas or semicolons, quotes removed."""
    return [w.strip(_QUOTES) for w in text.replace(",", " ").replace(";", " ").split() if w.strip(_QUOTES)]


def _normalise(names: list[str]) -> list[str]:
    """x, y, z and nx, ny, nz in any case as those names; every other name as it is spelled."""
    return [n.lower() if n.lower() in ("x", "y", "z", *_NORMAL_NAMES) else n for n in names]


def _head(data: bytes) -> tuple[bytes | None, str | None, list[str] | None]:
    """(first data line, separator, names of a leading ``//X,Y,Z,...`` comment) from the file's
    first lines: the separator is ``;`` or ``,`` when the first line that is not blank or a
    comment has one (PDAL's and CloudCompare's CSV), None for whitespace."""
    pos = 0
    slashes = None
    for _ in range(_HEAD_LINES):
        end = data.find(b"\n", pos)
        line = data[pos : len(data) if end < 0 else end].strip()
        if line.startswith(b"//") and slashes is None and pos == 0:
            slashes = _split_names(line[2:].decode("latin-1"))
        elif line and not line.startswith((b"#", b"//")):
            sep = next((d.decode() for d in _DELIMITERS if d in line), None)
            return line, sep, slashes
        if end < 0:
            break
        pos = end + 1
    return None, None, slashes


def _declared(buf: np.ndarray, tok: _text.Tokens, comment_lines: np.ndarray) -> list[str] | None:
    """Column names of a ``# columns: x y z ...`` comment, if the file has one."""
    for k in comment_lines:
        t = tok.first[k]
        line = buf[tok.starts[t] : tok.ends[t + tok.per_line[k] - 1]].tobytes()
        if line.lower().startswith(_DECLARED):
            return _split_names(line[len(_DECLARED) :].decode("ascii", "replace"))
    return None


def _check_columns(path: str, names: Any) -> list[str]:
    names = _normalise([str(c).strip() for c in (names.split(",") if isinstance(names, str) else names)])
    if names[:3] != ["x", "y", "z"]:
        raise InputError(f"columns: must start with x,y,z, got {','.join(names)}")
    if len(set(names)) != len(names):
        raise InputError(f"columns: names must be unique, got {','.join(names)}")
    nrm = [c for c in names if c in _NORMAL_NAMES]
    if nrm and names[3:6] != list(_NORMAL_NAMES):
        raise InputError(f"columns: normals must be the columns nx,ny,nz after x,y,z, got {','.join(names)}")
    return names


def _header_names(words: list[str]) -> list[str] | None:
    """The names of a header line (``X Y Z Intensity``, PDAL's ``"X","Y","Z",...``) when they
    start with x, y, z (in any case) and are unique."""
    names = _normalise([w.strip(_QUOTES) for w in words])
    return names if names[:3] == ["x", "y", "z"] and len(set(names)) == len(names) and all(names) else None


def _tokens(buf: np.ndarray, sep: str | None) -> tuple[_text.Tokens, np.ndarray, np.ndarray]:
    """(tokens, indices of the non-blank lines, which of those are comments) of a text buffer whose
    fields are separated by whitespace and ``sep``."""
    if sep is None:
        tok = _text.Tokens(buf)
    else:  # the separators tokenized as blanks; every span is the same in the file's bytes
        blanked = buf.copy()
        blanked[blanked == ord(sep)] = 32
        tok = _text.Tokens(blanked)
    nonblank = np.flatnonzero(tok.per_line > 0)
    first_start = tok.starts[tok.first[nonblank]]
    second = buf[np.minimum(first_start + 1, len(buf) - 1)] if len(buf) else first_start
    comment = (buf[first_start] == ord("#")) | ((buf[first_start] == ord("/")) & (second == ord("/")))
    return tok, nonblank, comment


def _check_empty_fields(
    path: str, buf: np.ndarray, tok: _text.Tokens, sep: str, comment_lines: np.ndarray, first_line: int
) -> None:
    """Every line but comments has one separator fewer than values: a separator with nothing
    before it, after it or between it and the next (``1,,3``, ``,,,``, ``1,2,3,``) is an empty
    field, which the tokens alone would not show."""
    at = np.flatnonzero(buf == ord(sep))
    if not at.size:
        return
    line_of = np.searchsorted(_text.line_starts(buf), at, side="right") - 1
    seps = np.bincount(line_of, minlength=tok.n_lines)[: tok.n_lines]
    expect = np.maximum(tok.per_line - 1, 0)
    wrong = seps != expect
    wrong[comment_lines] = False
    if wrong.any():
        k = int(np.flatnonzero(wrong)[0])
        raise FormatError(
            f"{path}: line {first_line + k + 1}: an empty field ({seps[k]} {sep!r} separators for "
            f"{tok.per_line[k]} values)"
        )


def _numeric_columns(data: bytes, sep: str | None, first: bool) -> int | None:
    """The column count shared by every data line of ``data`` when each has at least 3 columns
    and all of them are numbers (a header line allowed at the start of the file: ``first``);
    0 when there is no data line; None otherwise."""
    buf = np.frombuffer(data, dtype=np.uint8)
    tok, nonblank, comment = _tokens(buf, sep)
    lines = nonblank[~comment]
    if first and len(lines):
        k = lines[0]
        words = [tok.text(buf, tok.first[k] + j, 1 << 30) for j in range(tok.per_line[k])]
        try:
            float(words[0])
        except ValueError:
            if not (len(words) == 1 and words[0].isdigit()) and _header_names(words) is None:
                return None  # a first line of words that do not name x, y, z: prose
            lines = lines[1:]
        else:
            if len(words) == 1 and words[0].isdigit():  # a Leica point count
                lines = lines[1:]
    counts = tok.per_line[lines]
    if not len(counts):
        return 0
    width = int(counts[0])
    if width < 3 or (counts != width).any():
        return None
    idx = (tok.first[lines][:, None] + np.arange(width)).ravel()
    try:
        _text.parse_numbers(buf, tok.starts[idx], tok.ends[idx])
    except _text.BadToken:
        return None
    return width


def looks_like_points(
    path: str, columns: Any = None, head_bytes: int = 1 << 16, samples: int = 4, sample_bytes: int = 1 << 14
) -> bool:
    """Whether a text file is point columns by its content, cheaply: what a batch takes from a folder.

    True when ``columns`` are given, when the file declares its columns (a ``# columns:`` line in
    its first ``head_bytes``), is an Expe binary point set, or when every data line of its first
    ``head_bytes`` and of ``samples`` blocks of ``sample_bytes`` spread over the rest has the same
    number (at least 3) of numeric columns; a first line of names must name x, y, z first (a header)
    and lines starting with ``#`` or ``//`` are comments. False for prose (a README), notes with
    words among their numbers, binary data, and files with no data line and no header.

    Raises
    ------
    OSError
        The file cannot be read.
    """
    if columns is not None:
        return True
    size = os.path.getsize(path)
    with builtins.open(path, "rb") as f:
        head = f.read(head_bytes)
        if head.startswith((expe.MAGIC, b"[Expe/")):
            return True
        if b"\0" in head:
            return False
        regions = [head if len(head) == size else head[: head.rfind(b"\n") + 1]]
        rest = size - len(head)
        for k in range(samples if rest > 0 else 0):  # from just after the head to the file's end
            f.seek(len(head) + max(0, rest - sample_bytes) * k // max(1, samples - 1))
            block = f.read(sample_bytes)
            if b"\0" in block:
                return False
            start = block.find(b"\n") + 1  # whole lines only
            end = len(block) if f.tell() == size else block.rfind(b"\n") + 1
            if 0 < start < end:
                regions.append(block[start:end])
    if any(ln.strip().lower().startswith(_DECLARED) for ln in head.splitlines()):
        return True
    sep = _head(head)[1]
    try:
        counts = [_numeric_columns(r, sep, first=(i == 0)) for i, r in enumerate(regions)]
    except FormatError:  # pragma: no cover - the tokenizer takes any bytes
        return False
    if any(c is None for c in counts):
        return False
    widths = {c for c in counts if c}
    if len(widths) > 1:
        return False
    if widths:
        return True
    first, _, _ = _head(head)  # no data line: a header of x, y, z names alone is an empty cloud
    return first is not None and _header_names(_split_names(first.decode("latin-1"))) is not None


def delimiter_of(data: bytes) -> str | None:
    """The field separator of a text point file from its first data line: ``";"``, ``","`` or
    None (whitespace)."""
    return _head(data)[1]


def read(
    path: str, data: bytes, columns: Any = None, first_line: int = 0, delimiter: str | bool | None = True
) -> Geometry:
    """Parse the bytes of a text point file (see :func:`metadeform.io.read`).

    Parameters
    ----------
    path : str
    data : bytes
    columns : sequence of str or str, optional
        The column names (``"x,y,z,nx,ny,nz,intensity"``); see the module docstring.
    first_line : int
        Line number (0-based) of ``data``'s first line in the file, when ``data`` is a block of a
        streamed file; a header line is looked for only at line 0.
    delimiter : {True, None, ",", ";"}
        The field separator besides whitespace: True (default) finds it from the first data line
        (``,`` or ``;`` where it has one), None for whitespace only.
    """
    extras: list[str] = []
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size and (buf == 0).any():
        raise FormatError(f"{path}: not a text point file (it contains NUL bytes; binary data?)")
    if buf.size and not (buf == 10).any() and (buf == 13).any():
        raise FormatError(f"{path}: lines end with CR only (classic Mac OS); convert to LF or CRLF")
    _, found, slashes = _head(data) if first_line == 0 or delimiter is True else (None, None, None)
    slashes = slashes if first_line == 0 else None
    sep = found if delimiter is True else delimiter
    if sep not in (None, ",", ";"):
        raise InputError(f"delimiter: expected ',', ';' or None (whitespace), got {sep!r}")
    tok, nonblank, comment = _tokens(buf, sep)
    lines = nonblank[~comment]
    if sep is not None:
        _check_empty_fields(path, buf, tok, sep, comment_lines=nonblank[comment], first_line=first_line)
    names = _check_columns(path, columns) if columns is not None else None
    if names is None:
        declared = _declared(buf, tok, nonblank[comment])
        names = _check_columns(path, declared) if declared else None
    # The first non-comment line may be a header: a single integer (the point count of
    # Leica-style .pts files) or column names ("X Y Z R G B", PDAL's "X","Y","Z",...). It is kept
    # verbatim.
    if len(lines) and first_line == 0:
        k = lines[0]
        word = tok.text(buf, tok.first[k], limit=1 << 30).strip(_QUOTES)
        if tok.per_line[k] == 1 and word.isdigit():
            lines = lines[1:]
        else:
            try:
                float(word)
            except ValueError:
                if word[:1].isalpha():
                    if names is None and tok.per_line[k] >= 3:
                        names = _header_names(
                            [tok.text(buf, tok.first[k] + j, 1 << 30) for j in range(tok.per_line[k])]
                        )
                    lines = lines[1:]
    counts = tok.per_line[lines]
    if names is None and slashes is not None and len(counts) and (counts == len(slashes)).all():
        names = _header_names(slashes)  # CloudCompare's "//X,Y,Z,R,G,B" first line
    short = np.flatnonzero(counts < 3)
    if short.size:
        k = lines[short[0]]
        raise FormatError(
            f"{path}: line {first_line + k + 1}: expected at least 3 columns (x y z), got {counts[short[0]]}"
        )
    ncol = int(counts.min()) if len(counts) else 3
    regular = bool(len(counts) == 0 or (counts == ncol).all())
    if names is not None:
        if not regular or (len(counts) and ncol != len(names)):
            k = lines[np.flatnonzero(counts != len(names))[0]]
            raise FormatError(
                f"{path}: line {first_line + k + 1}: {tok.per_line[k]} columns, but {len(names)} are declared "
                f"({' '.join(names)})"
            )
    elif regular and ncol > 3:
        names = ["x", "y", "z"] + [f"column_{j + 1}" for j in range(3, ncol)]
    width = len(names) if names is not None else 3
    idx = tok.first[lines][:, None] + np.arange(width)
    starts = tok.starts[idx]
    ends = tok.ends[idx]
    try:
        values = _text.parse_numbers(buf, starts.ravel(), ends.ravel()).reshape(-1, width)
    except _text.BadToken as bad:
        row, col = divmod(bad.index, width)
        t = idx[row, col]
        what = names[col] if names is not None else "xyz"[col]
        text = tok.text(buf, t)
        hint = " (decimal commas are not supported)" if sep == ";" and "," in text else ""
        raise FormatError(
            f"{path}: line {first_line + lines[row] + 1}: column {col + 1} ({what}) is not a number: {text!r}{hint}"
        ) from None
    points = np.ascontiguousarray(values[:, :3])
    normals = None
    extra: dict[str, np.ndarray] = {}
    nrm_cols = None
    if names is not None:
        if names[3:6] == list(_NORMAL_NAMES):
            nrm_cols = slice(3, 6)
            normals = np.ascontiguousarray(values[:, 3:6])
        extra = {
            name: np.ascontiguousarray(values[:, j])
            for j, name in enumerate(names)
            if j >= 3 and not (nrm_cols and j < 6)
        }
        if columns is None and names[3:6] == [f"column_{j + 1}" for j in range(3, 6)] and len(values):
            length = np.linalg.norm(values[:, 3:6], axis=1)
            if np.median(np.abs(length - 1.0)) < 1e-3:
                warnings.warn(
                    f"{path}: columns 4-6 look like normals; declare them with --columns x,y,z,nx,ny,nz "
                    f"(or a '# columns: x y z nx ny nz' line) so that they turn with the surface; "
                    f"they are carried as plain values",
                    MetadeformWarning,
                    stacklevel=2,
                )
    elif len(counts) and counts.max() > 3:
        extras = ["text columns after x y z (lines differ in their column count)"]
    state = _XyzState(
        data=data,
        starts=starts[:, :3],
        ends=ends[:, :3],
        original=points.copy(),
        normal_starts=starts[:, 3:6] if nrm_cols else None,
        normal_ends=ends[:, 3:6] if nrm_cols else None,
        original_normals=normals.copy() if normals is not None else None,
        names=tuple(names) if names is not None else None,
        delimiter=sep,
    )
    return Geometry(
        points,
        normals,
        attributes=extra,
        extras=extras if names is None else (),
        format="xyz",
        source=path,
        _state=state,
    )


def write_same(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from a text point file to the open binary file ``f``: every byte of
    the original except the x, y, z values that changed, which get their shortest round-trip text
    (17 significant digits at most)."""
    state = geometry._state
    assert isinstance(state, _XyzState)  # io.write calls this for a geometry read from text columns
    points = geometry.points
    n = state.original.shape[0]
    if points.shape[0] != n:
        raise InputError(f"geometry.points: expected {n} rows (the file's points), got {points.shape[0]}")
    parts: list[tuple[np.ndarray, Any, Any, Any]] = [
        (np.asarray(points, dtype=np.float64), state.original, state.starts, state.ends)
    ]
    if state.original_normals is not None and geometry.normals is not None:
        parts.append(
            (
                np.asarray(geometry.normals, dtype=np.float64),
                state.original_normals,
                state.normal_starts,
                state.normal_ends,
            )
        )
    _text.write_changed(f, state.data, parts)


def write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry`` to the open binary file ``f`` as ``# columns: ...`` and one line per
    point: x y z [nx ny nz] [attributes...]; a ``.csv`` file as a header line of the names and
    comma-separated lines (the layout of PDAL's text writer)."""
    csv = str(getattr(f, "name", "")).lower().endswith(".csv")
    cols: list[tuple[str, np.ndarray]] = [(k, geometry.points[:, j]) for j, k in enumerate("xyz")]
    if geometry.normals is not None:
        cols += [(k, geometry.normals[:, j]) for j, k in enumerate(_NORMAL_NAMES)]
    for name, values in geometry.attributes.items():
        if values.ndim == 1:
            cols.append((name, values))
        else:
            cols += [(f"{name}_{j}", values[:, j]) for j in range(values.shape[1])]
    names = (",".join if csv else " ".join)(name for name, _ in cols).encode("ascii", "replace")
    f.write(names + b"\n" if csv else b"# columns: " + names + b"\n")
    pieces: list[Any] = []
    for j, (_, c) in enumerate(cols):
        pieces.append(_text.format_values(c if c.dtype in (np.float32, np.float64) else c.astype(np.float64)))
        pieces.append(b"\n" if j == len(cols) - 1 else b"," if csv else b" ")
    f.write(_text.rows_to_bytes(pieces, len(geometry.points)))


def _read_any(path: str, data: bytes, **options: Any) -> Geometry:
    """A text point file, or an Expe binary point set (``.pts`` files starting with its magic)."""
    if data.startswith(expe.MAGIC):
        return expe.read(path, data)
    if data.startswith(b"[Expe/"):
        raise FormatError(
            f"{path}: only binary Expe point sets ({expe.MAGIC.decode()}...) are "
            f"supported, this one starts with {data[:40].splitlines()[0]!r}"
        )
    return read(path, data, **options)


def _write_same_any(geometry: Geometry, f: IO[bytes]) -> None:
    """Write back a text point file, or an Expe binary point set (the format's variant)."""
    (expe.write_same if geometry.format == "expe" else write_same)(geometry, f)


class _XyzWriter(StagedWriter):
    def __init__(self, reader: XyzStreamReader, path: str):
        super().__init__(path, os.path.splitext(path)[1], None)
        self._reader = reader

    def _write(self, chunk: Chunk, points: np.ndarray, normals: np.ndarray | None) -> None:
        geometry = chunk.raw
        write_same(geometry.with_points(points, normals if geometry.normals is not None else None), self.f)

    def done(self) -> bool:
        return self._reader._exhausted and self.next == self._reader._yielded


class XyzStreamReader:
    """Streams a text point file in blocks of whole lines (:func:`metadeform.io.open`).

    Each block is parsed and written back by the whole-file code (a text file is a sequence of
    independent lines), so a streamed file is byte for byte what :func:`write` gives; the column
    names and their separator are fixed by the first block (or ``columns``, ``delimiter``). Memory
    is bounded by one block.

    Attributes
    ----------
    columns : tuple of str or None
        The column names (declared, from a header line, or numbered); None when the lines differ
        in their column count.
    delimiter : str or None
        The field separator besides whitespace (``","``, ``";"``), or None.
    """

    format = "xyz"

    def __init__(self, path: str, columns: Any = None, block_bytes: int = 1 << 26, delimiter: str | bool | None = True):
        self.source = path
        self._block = block_bytes
        self._columns = columns
        self._delimiter = delimiter
        self._count: int | None = None
        self._yielded = 0
        self._exhausted = False
        self._first: Geometry | None = None
        first = next((g for _, g in self._blocks()), None)  # the first block fixes the columns
        self._first = first  # and is not parsed again by the next pass
        self.has_normals = bool(first is not None and first.normals is not None)
        self.attributes = {k: v.dtype for k, v in (first.attributes.items() if first else ())}
        state = first._state if first is not None else None
        self.columns: tuple[str, ...] | None = state.names if isinstance(state, _XyzState) else None
        self.delimiter: str | None = state.delimiter if isinstance(state, _XyzState) else None

    @property
    def n_points(self) -> int:
        """The number of points (counted by one pass over the file, on first use)."""
        if self._count is None:
            self._count = sum(len(g) for _, g in self._blocks())
        return self._count

    def _blocks(self) -> Iterator[tuple[int, Geometry]]:
        line = 0
        with builtins.open(self.source, "rb") as f:
            carry = b""
            while True:
                buf = f.read(self._block)
                data = carry + buf
                if not buf:
                    if data:
                        yield line, self._parse(data, line)
                    return
                cut = data.rfind(b"\n") + 1
                if cut == 0:
                    carry = data
                    continue
                block, carry = data[:cut], data[cut:]
                yield line, self._parse(block, line)
                line += block.count(b"\n")

    def _parse(self, block: bytes, line: int) -> Geometry:
        if line == 0 and self._first is not None:
            g, self._first = self._first, None
            return g
        g = read(self.source, block, columns=self._columns, first_line=line, delimiter=self._delimiter)
        if line == 0 and self._columns is None and g._state.names is not None:
            self._columns = list(g._state.names)
        if line == 0 and self._delimiter is True and len(g):
            self._delimiter = g._state.delimiter
        return g

    def chunks(self, size: int = DEFAULT_CHUNK) -> Iterator[Chunk]:
        start = 0
        self._exhausted = False
        for _, g in self._blocks():
            yield Chunk(start, g.points, g.normals, dict(g.attributes), g)
            start += len(g)
        self._yielded, self._exhausted, self._count = start, True, start

    def writer(self, path: str) -> _XyzWriter:
        return _XyzWriter(self, path)

    def close(self) -> None:
        pass

    def __enter__(self) -> XyzStreamReader:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()


def _open(path: str, **options: Any) -> Any:
    with builtins.open(path, "rb") as f:
        magic = f.read(len(expe.MAGIC))
    if magic.startswith(b"[Expe/"):
        from ._whole import WholeFileReader

        return WholeFileReader(_read_path(path), FORMAT)
    return XyzStreamReader(path, **options)


def _read_path(path: str) -> Geometry:
    with builtins.open(path, "rb") as f:
        return _read_any(path, f.read())


def _lost(geometry: Geometry) -> list[str]:
    return lost_except(
        geometry, normals=True, attributes=lambda name, v: v.dtype.kind in "biuf" and name.isidentifier()
    )


FORMAT = bytes_format(
    "xyz",
    (".xyz", ".txt", ".pts", ".csv"),
    _read_any,
    None,
    _lost,
    _open,
    "columns x y z [more columns], by whitespace, commas or semicolons; # comments; Expe binary .pts",
    ("expe",),
    dump_same=_write_same_any,
    dump_fresh=write_fresh,
)
