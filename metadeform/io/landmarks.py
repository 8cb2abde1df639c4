"""Landmark pairs for :func:`metadeform.fit.fit_landmarks`: where measured points are and where
they belong, read and written in the forms people pick them in.

A landmark file holds pairs:

* CSV with named columns in any order: ``name,sx,sy,sz,tx,ty,tz``, or ``x,y,z`` for the source
  with ``tx,ty,tz`` for the target (``name`` optional: the landmarks are then named 1, 2, ...;
  other columns ignored), separated by commas, semicolons or whitespace (the header's separator);
  blank lines and lines starting with ``#`` are skipped;
* JSON ``{"source": [[x, y, z], ...], "target": [[x, y, z], ...], "names": [...]}`` (names
  optional).

A point file holds one side, named points, and two of them pair up by name
(:func:`load_landmarks` with ``target``): a MeshLab PickPoints file (``.pp``, see
:mod:`metadeform.io.pickpoints`; inactive points left out) or a CSV of ``name,x,y,z``.

Every error names the file, the row (1-based line of a CSV, index of a JSON list, line of a
``<point>``) and the problem.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FormatError, InputError

__all__ = [
    "Landmarks",
    "read_landmarks",
    "load_landmarks",
    "read_points",
    "pair_by_name",
    "write_landmarks",
    "write_points",
    "COLUMNS",
]

#: The CSV header of a landmark file (with ``name`` first when the landmarks are named).
COLUMNS = ("sx", "sy", "sz", "tx", "ty", "tz")
_XYZ = ("x", "y", "z")
_TARGET = ("tx", "ty", "tz")
_QUOTES = "\"'"
#: Largest landmark file read, bytes.
MAX_SIZE = 64 * 1024 * 1024


@dataclass(frozen=True)
class Landmarks:
    """Named landmark pairs.

    Attributes
    ----------
    names : tuple of str
        One per landmark, unique.
    source, target : (K, 3) float64 ndarray
        Where each landmark is and where it belongs, world units.
    """

    names: tuple[str, ...]
    source: np.ndarray
    target: np.ndarray

    def __len__(self) -> int:
        return len(self.names)


# -- reading ---------------------------------------------------------------------------------------
def _text(p: str) -> str:
    try:
        if os.path.getsize(p) > MAX_SIZE:
            raise FormatError(f"{p}: larger than {MAX_SIZE} bytes; not a landmark file")
        with open(p, "rb") as fh:
            data = fh.read()
        return data.decode("utf-8-sig")
    except OSError as exc:
        raise FormatError(f"{p}: cannot read landmark file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise FormatError(f"{p}: not a text file (UTF-8)") from None


def _number(p: str, where: str, value: object) -> float:
    if isinstance(value, bool):
        raise FormatError(f"{p}: {where}: expected a number, got {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise FormatError(f"{p}: {where}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise FormatError(f"{p}: {where}: must be finite, got {value!r}")
    return v


def _cells(line: str, sep: str | None) -> list[str]:
    return [c.strip().strip(_QUOTES) for c in (line.split(sep) if sep else line.split())]


def _table(p: str, text: str, want: str) -> tuple[tuple[str, ...], np.ndarray, np.ndarray | None]:
    """(names, source or points, target or None) of a CSV; ``want`` is "pairs" or "points"."""
    sep: str | None = None
    header: list[str] | None = None
    rows: list[list[str]] = []
    line_nos: list[int] = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if header is None:
            sep = ";" if ";" in stripped else "," if "," in stripped else None
            header = [c.lower() for c in _cells(stripped, sep)]
            header_line, header_text = line_no, stripped
            continue
        cells = _cells(stripped, sep)
        if len(cells) != len(header):
            raise FormatError(f"{p}: row {line_no}: expected {len(header)} values, got {len(cells)}")
        rows.append(cells)
        line_nos.append(line_no)
    wanted = "name,sx,sy,sz,tx,ty,tz (or x,y,z with tx,ty,tz)" if want == "pairs" else "name,x,y,z"
    if header is None:
        expected = ",".join(COLUMNS) if want == "pairs" else "name,x,y,z"
        raise FormatError(f"{p}: empty; expected the header {expected} and one row per landmark")
    dupes = sorted({c for c in header if header.count(c) > 1 and c})
    if dupes:
        raise FormatError(f"{p}: row {header_line}: the column {dupes[0]!r} is named twice")
    need: tuple[str, ...]
    if want == "pairs":
        need = (*(COLUMNS[:3] if set(COLUMNS[:3]) <= set(header) else _XYZ), *_TARGET)
    else:
        need = _XYZ if set(_XYZ) <= set(header) else COLUMNS[:3]
    missing = [c for c in need if c not in header]
    if missing:
        raise FormatError(
            f"{p}: row {header_line}: expected the header {wanted}, got {header_text!r} (missing {', '.join(missing)})"
        )
    order = [header.index(c) for c in need]
    values = np.empty((len(rows), len(need)))
    for r, (cells, line_no) in enumerate(zip(rows, line_nos, strict=True)):
        values[r] = [_number(p, f"row {line_no} column {need[k]}", cells[i]) for k, i in enumerate(order)]
    if "name" in header:
        i = header.index("name")
        names = tuple(cells[i] for cells in rows)
        _unique(p, names, [f"row {n}" for n in line_nos])
    else:
        names = tuple(str(k + 1) for k in range(len(rows)))
    target = values[:, 3:6].copy() if want == "pairs" else None
    return names, values[:, :3].copy(), target


def _unique(p: str, names: tuple[str, ...], where: list[str]) -> None:
    seen: dict[str, int] = {}
    for k, n in enumerate(names):
        if n == "":
            raise FormatError(f"{p}: {where[k]}: empty name")
        if n in seen:
            raise FormatError(f"{p}: {where[k]}: the name {n!r} is given twice (first at {where[seen[n]]})")
        seen[n] = k


def _json(p: str, text: str) -> Landmarks:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    if (
        not isinstance(doc, dict)
        or set(doc) - {"source", "target", "names", "description"}
        or not {"source", "target"} <= set(doc)
    ):
        raise FormatError(f'{p}: expected {{"source": [[x, y, z], ...], "target": [[x, y, z], ...]}}')
    out = []
    for key in ("source", "target"):
        items = doc[key]
        if not isinstance(items, list):
            raise FormatError(f"{p}: {key}: expected a list of [x, y, z], got {type(items).__name__}")
        rows = []
        for i, row in enumerate(items):
            if not isinstance(row, list) or len(row) != 3:
                raise FormatError(f"{p}: {key}[{i}]: expected [x, y, z], got {row!r}")
            rows.append([_number(p, f"{key}[{i}]", v) for v in row])
        out.append(np.array(rows, dtype=np.float64).reshape(-1, 3))
    if len(out[0]) != len(out[1]):
        raise FormatError(f"{p}: {len(out[0])} sources but {len(out[1])} targets (one target per source)")
    names = doc.get("names")
    if names is None:
        labels = tuple(str(k + 1) for k in range(len(out[0])))
    else:
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(names) != len(out[0]):
            raise FormatError(f"{p}: names: expected a list of {len(out[0])} strings (one per source)")
        labels = tuple(names)
        _unique(p, labels, [f"names[{k}]" for k in range(len(labels))])
    return Landmarks(labels, out[0], out[1])


def _ext(p: str) -> str:
    return os.path.splitext(p)[1].lower()


def _pairs(p: str) -> Landmarks:
    ext = _ext(p)
    if ext == ".pp":
        raise FormatError(
            f"{p}: a PickPoints file holds one side of the landmarks; give two, paired by name: "
            "metadeform fit source.pp target.pp -o spec.json"
        )
    if ext not in (".csv", ".json"):
        raise FormatError(
            f"{p}: landmark files are .csv (header sx,sy,sz,tx,ty,tz) or .json, not {ext or 'no extension'}"
        )
    text = _text(p)
    if ext == ".json":
        lm = _json(p, text)
    else:
        names, src, dst = _table(p, text, "pairs")
        assert dst is not None
        lm = Landmarks(names, src, dst)
    if len(lm) == 0:
        raise FormatError(f"{p}: no landmarks")
    return lm


def read_points(path: str | os.PathLike) -> tuple[tuple[str, ...], np.ndarray]:
    """Read one side of the landmarks: named points of a ``.pp`` or ``.csv`` (``name,x,y,z``) file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    names : tuple of str
        Unique; the rows of a CSV without a ``name`` column are named 1, 2, ...
    points : (K, 3) float64 ndarray
        World units; the inactive points of a ``.pp`` file are left out.

    Raises
    ------
    FormatError
        Naming the file, the row or element and the problem; a file with no (active) points.
    """
    from .pickpoints import read_pp

    p = os.fspath(path)
    ext = _ext(p)
    if ext == ".pp":
        picked = read_pp(p).only_active()
        names, pts = picked.names, picked.points
    elif ext == ".csv":
        names, pts, _ = _table(p, _text(p), "points")
    else:
        raise FormatError(
            f"{p}: point files are MeshLab PickPoints (.pp) or .csv (header name,x,y,z), not {ext or 'no extension'}"
        )
    if len(names) == 0:
        raise FormatError(f"{p}: no {'active ' if ext == '.pp' else ''}points")
    return names, pts


def pair_by_name(
    source: tuple[tuple[str, ...], np.ndarray],
    target: tuple[tuple[str, ...], np.ndarray],
    where: tuple[str, str] = ("source", "target"),
) -> Landmarks:
    """Pair two sets of named points by name (in the source's order).

    Parameters
    ----------
    source, target : (names, (K, 3) float64 ndarray)
        As :func:`read_points` returns them.
    where : (str, str)
        What the two are called in errors (their files).

    Returns
    -------
    Landmarks

    Raises
    ------
    FormatError
        Listing the names found on one side only.
    """
    sn, sp = source
    tn, tp = target
    index = {n: k for k, n in enumerate(tn)}
    only_s = [n for n in sn if n not in index]
    have = set(sn)
    only_t = [n for n in tn if n not in have]
    if only_s or only_t:
        parts = [f"{', '.join(map(repr, ns))} only in {w}" for ns, w in ((only_s, where[0]), (only_t, where[1])) if ns]
        raise FormatError(f"landmarks are paired by name: {'; '.join(parts)}")
    order = np.array([index[n] for n in sn], dtype=np.int64)
    return Landmarks(tuple(sn), np.asarray(sp, dtype=np.float64), np.asarray(tp, dtype=np.float64)[order])


def load_landmarks(source: str | os.PathLike, target: str | os.PathLike | None = None) -> Landmarks:
    """Read landmark pairs: one landmark file, or two point files paired by name.

    Parameters
    ----------
    source : str or os.PathLike
        A landmark file (``.csv`` of pairs, ``.json``), or with ``target`` a point file (``.pp``,
        ``.csv`` of ``name,x,y,z``).
    target : str or os.PathLike, optional
        The point file of the targets.

    Returns
    -------
    Landmarks
        K >= 1.

    Raises
    ------
    FormatError
        Naming the file, the row and the problem; with two files, the names on one side only.
    """
    if target is None:
        return _pairs(os.fspath(source))
    s, t = os.fspath(source), os.fspath(target)
    return pair_by_name(read_points(s), read_points(t), (s, t))


def read_landmarks(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read landmark pairs from a ``.csv`` or ``.json`` file (see :func:`load_landmarks`).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    source, target : (K, 3) float64 ndarray
        World units; K >= 1.

    Raises
    ------
    FormatError
        Naming the file, the row and the problem (missing header, a value that is not a finite
        number, a wrong count, an unreadable file).
    """
    lm = _pairs(os.fspath(path))
    return lm.source, lm.target


# -- writing ---------------------------------------------------------------------------------------
def _rows(names: Any, *arrays: np.ndarray) -> list[str]:
    """CSV rows: the name, then every value as Python's shortest round-trip repr."""
    values = np.hstack(arrays).tolist()
    return [",".join([_quoted(str(n)), *(repr(float(v)) for v in row)]) for n, row in zip(names, values, strict=True)]


def _quoted(name: str) -> str:
    """A name as a CSV cell (written as it is: the reader strips spaces and quotes around cells)."""
    if any(c in name for c in ",;\"'\r\n") or name != name.strip() or name.startswith("#"):
        raise InputError(
            f"names: {name!r} cannot be written to a CSV (a comma, semicolon, quote or line break, "
            "spaces around it, or a leading #); write a .pp or .json file"
        )
    return name


def write_landmarks(path: str | os.PathLike, landmarks: Landmarks) -> str:
    """Write landmark pairs atomically: ``.csv`` (``name,sx,sy,sz,tx,ty,tz``) or ``.json``.

    Parameters
    ----------
    path : str or os.PathLike
    landmarks : Landmarks

    Returns
    -------
    str
        The path written; :func:`load_landmarks` reads it back to the same values.

    Raises
    ------
    InputError
        Another extension, repeated names, non-finite points.
    """
    from ._atomic import atomic_output
    from .pickpoints import named_points

    p = os.fspath(path)
    labels, (src, dst) = named_points(landmarks.names, (landmarks.source, "source"), (landmarks.target, "target"))
    ext = _ext(p)
    if ext == ".csv":
        text = "\n".join(["name," + ",".join(COLUMNS), *_rows(labels, src, dst)]) + "\n"
    elif ext == ".json":
        text = json.dumps({"names": labels, "source": src.tolist(), "target": dst.tolist()}, indent=1) + "\n"
    else:
        raise InputError(
            f"{p}: landmark pairs are written as .csv or .json, not {ext or 'no extension'} "
            "(write_points writes one side as .pp)"
        )
    with atomic_output(p, "w") as f:
        f.write(text)
    return p


def write_points(path: str | os.PathLike, names: Any, points: Any, *, data_file: str | None = None) -> str:
    """Write one side of the landmarks atomically: ``.pp`` (MeshLab PickPoints) or ``.csv`` (``name,x,y,z``).

    Parameters
    ----------
    path : str or os.PathLike
    names : sequence of str
        One per point, unique.
    points : (K, 3) array_like
        World units.
    data_file : str, optional
        The mesh the points belong to (a ``.pp`` file's ``<DataFileName>``).

    Returns
    -------
    str
        The path written; :func:`read_points` reads it back to the same values.

    Raises
    ------
    InputError
        Another extension, repeated names, non-finite points.
    """
    from ._atomic import atomic_output
    from .pickpoints import named_points, write_pp

    p = os.fspath(path)
    labels, (pts,) = named_points(names, (points, "points"))
    ext = _ext(p)
    if ext == ".pp":
        return write_pp(p, labels, pts, data_file=data_file)
    if ext != ".csv":
        raise InputError(f"{p}: landmark points are written as .pp or .csv, not {ext or 'no extension'}")
    with atomic_output(p, "w") as f:
        f.write("\n".join(["name,x,y,z", *_rows(labels, pts)]) + "\n")
    return p
