"""MeshLab PickPoints files (``.pp``): named points picked on a mesh (Edit > PickPoints).

The file is XML::

    <!DOCTYPE PickedPoints>
    <PickedPoints>
     <DocumentData> ... </DocumentData>
     <point x="0.1" y="0.2" z="0.3" name="1" active="1"/>
     ...
    </PickedPoints>

Each ``<point>`` has its coordinates, a name and whether it is active (``active="0"``: unchecked
in MeshLab's list). The file is read with the expat parser of the standard library under the rules
of defusedxml: a document type declaration without an internal subset (MeshLab writes
``<!DOCTYPE PickedPoints>``) is accepted, entity declarations, internal subsets and external
references are refused, and so is a file larger than :data:`MAX_SIZE`. Every error is one line
naming the file and the element (its line) and the problem.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any
from xml.parsers import expat
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import FormatError

__all__ = ["PickedPoints", "read_pp", "write_pp", "named_points", "MAX_SIZE"]

#: Largest ``.pp`` file read, bytes (a file of a million points is about 80 MB).
MAX_SIZE = 256 * 1024 * 1024


@dataclass(frozen=True)
class PickedPoints:
    """The points of a ``.pp`` file.

    Attributes
    ----------
    names : tuple of str
        One per point, in the file's order.
    points : (K, 3) float64 ndarray
        World units of the mesh the points were picked on.
    active : (K,) bool ndarray
        False for the points unchecked in MeshLab (``active="0"``).
    """

    names: tuple[str, ...]
    points: np.ndarray
    active: np.ndarray

    def only_active(self) -> PickedPoints:
        """The active points alone."""
        keep = np.asarray(self.active, dtype=bool)
        return PickedPoints(tuple(n for n, a in zip(self.names, keep, strict=True) if a), self.points[keep], keep[keep])


class _Refused(Exception):
    pass


def read_pp(path: str | os.PathLike) -> PickedPoints:
    """Read a MeshLab PickPoints file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    PickedPoints
        Every point, inactive ones included (see :meth:`PickedPoints.only_active`).

    Raises
    ------
    FormatError
        One line naming the file, the element and its line: not well-formed XML, entity
        declarations, another root than ``<PickedPoints>``, a ``<point>`` without x, y or z, a
        coordinate that is not a finite number, an ``active`` other than 0 or 1, two points of
        one name, no points.
    """
    p = os.fspath(path)
    try:
        size = os.path.getsize(p)
        if size > MAX_SIZE:
            raise FormatError(f"{p}: {size} bytes; a PickPoints file is at most {MAX_SIZE} bytes")
        with open(p, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise FormatError(f"{p}: cannot read PickPoints file ({exc.strerror or exc})") from None
    names: list[str] = []
    coords: list[tuple[str, str, str]] = []
    lines: list[int] = []
    active: list[bool] = []
    depth = [0]
    parser = expat.ParserCreate()

    def where() -> str:
        return f"line {parser.CurrentLineNumber}"

    def start(tag: str, attrs: dict[str, str]) -> None:
        depth[0] += 1
        if depth[0] == 1 and tag != "PickedPoints":
            raise _Refused(f"<{tag}> ({where()}): expected the root element <PickedPoints>")
        if tag != "point":
            return
        if depth[0] != 2:
            raise _Refused(f"<point> ({where()}): expected directly inside <PickedPoints>")
        missing = [k for k in ("x", "y", "z") if k not in attrs]
        if missing:
            raise _Refused(f"<point> ({where()}): no {', '.join(missing)} attribute")
        flag = attrs.get("active", "1").strip()
        if flag not in ("0", "1"):
            raise _Refused(f"<point> ({where()}): active must be 0 or 1, got {flag!r}")
        names.append(attrs.get("name", str(len(names) + 1)))
        coords.append((attrs["x"], attrs["y"], attrs["z"]))
        lines.append(parser.CurrentLineNumber)
        active.append(flag == "1")

    def end(tag: str) -> None:
        depth[0] -= 1

    def doctype(name: str, system_id: Any, public_id: Any, internal: int) -> None:
        if internal or system_id or public_id:
            raise _Refused(f"<!DOCTYPE {name}> ({where()}): internal subsets and external DTDs are not read")

    def entity(name: str, *_: Any) -> None:
        raise _Refused(f"<!ENTITY {name}> ({where()}): entity declarations are not read")

    def external(*_: Any) -> int:
        raise _Refused(f"external entity ({where()}): not read")

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.StartDoctypeDeclHandler = doctype
    parser.EntityDeclHandler = entity
    parser.UnparsedEntityDeclHandler = entity
    parser.ExternalEntityRefHandler = external
    try:
        parser.Parse(data, True)
    except _Refused as exc:
        raise FormatError(f"{p}: {exc}") from None
    except expat.ExpatError as exc:
        raise FormatError(
            f"{p}: not well-formed XML at line {exc.lineno} column {exc.offset + 1}: {expat.ErrorString(exc.code)}"
        ) from None
    if not coords:
        raise FormatError(f"{p}: no <point> elements (a MeshLab PickPoints file lists <point x= y= z= name=/>)")
    try:
        pts = np.array(coords, dtype=np.float64)
    except ValueError:
        pts = None
    if pts is None or not np.isfinite(pts).all():
        for k, row in enumerate(coords):
            for axis, text in zip("xyz", row, strict=True):
                try:
                    ok = math.isfinite(float(text))
                except ValueError:
                    ok = False
                if not ok:
                    at = f"<point name={names[k]!r}> (line {lines[k]})"
                    raise FormatError(f"{p}: {at}: {axis} must be a finite number, got {text!r}")
    seen: dict[str, int] = {}
    for k, n in enumerate(names):
        if n in seen:
            raise FormatError(
                f"{p}: <point name={n!r}> (line {lines[k]}): the same name as the point of line {lines[seen[n]]}"
            )
        seen[n] = k
    assert pts is not None
    return PickedPoints(tuple(names), pts, np.array(active, dtype=bool))


def named_points(names: Any, *arrays: tuple[Any, str]) -> tuple[list[str], list[np.ndarray]]:
    """Check named points before they are written: names unique and not empty, one finite point
    per name in each array.

    Parameters
    ----------
    names : sequence of str
    *arrays : ((K, 3) array_like, str)
        The points and their name in errors.

    Returns
    -------
    names : list of str
    arrays : list of (K, 3) float64 ndarray

    Raises
    ------
    InputError
        Naming the array or the name.
    """
    from .._arrays import as_points64
    from ..errors import InputError

    labels = [str(n) for n in names]
    out = []
    for a, what in arrays:
        pts = as_points64(a, what)
        if len(pts) != len(labels):
            raise InputError(f"{what}: expected one point per name ({len(labels)}), got {len(pts)}")
        if not np.isfinite(pts).all():
            raise InputError(f"{what}[{int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])}]: not finite")
        out.append(pts)
    if len(set(labels)) != len(labels) or "" in labels:
        bad = next(n for n in labels if labels.count(n) > 1 or n == "")
        raise InputError(f"names: {bad!r} is {'empty' if bad == '' else 'given twice'}")
    return labels, out


def write_pp(
    path: str | os.PathLike,
    names: Any,
    points: Any,
    active: Any = None,
    *,
    data_file: str | None = None,
) -> str:
    """Write points as a MeshLab PickPoints file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    names : sequence of str
        One per point, unique.
    points : (K, 3) array_like
        World units.
    active : (K,) array_like of bool, optional
        Default: every point active.
    data_file : str, optional
        The mesh the points belong to (``<DataFileName name=...>``).

    Returns
    -------
    str
        The path written.

    Raises
    ------
    InputError
        Mismatched lengths, non-finite points, repeated names.
    """
    from ..errors import InputError
    from ._atomic import atomic_output

    labels, (pts,) = named_points(names, (points, "points"))
    flags = np.ones(len(pts), dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(-1)
    if len(flags) != len(pts):
        raise InputError(f"active: expected one per point ({len(pts)}), got {len(flags)}")
    rows = [
        f" <point x={quoteattr(repr(float(x)))} y={quoteattr(repr(float(y)))} z={quoteattr(repr(float(z)))}"
        f' name={quoteattr(n)} active="{int(a)}"/>\n'
        for n, (x, y, z), a in zip(labels, pts.tolist(), flags.tolist(), strict=True)
    ]
    doc = (
        "<!DOCTYPE PickedPoints>\n<PickedPoints>\n <DocumentData>\n"
        f'  <DataFileName name={quoteattr(data_file or "")}/>\n  <templateName name=""/>\n </DocumentData>\n'
        + "".join(rows)
        + "</PickedPoints>\n"
    )
    p = os.fspath(path)
    with atomic_output(p, "w") as f:
        f.write(doc)
    return p
