"""How the point records of a LAS/LAZ file map onto points, normals and attributes, and back."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import InputError

_INT32 = (-(2**31), 2**31 - 1)
_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
#: Column j of an (N, k) attribute written fresh: extra-bytes dimension ``<name>_<j>`` with this
#: description; the reader puts such dimensions back together.
_COLUMN = "column {j} of {k}"
_COLUMN_RE = re.compile(r"column (\d+) of (\d+)")


@dataclass(frozen=True)
class _Layout:
    """How the point dimensions of a file map onto points, normals and attributes."""

    normals: tuple[str, str, str] | None
    groups: dict  # attribute name -> extra-bytes dimensions read as its columns
    dtypes: dict  # attribute name -> numpy dtype


def _layout(point_format: Any) -> _Layout:
    dims = list(point_format.dimensions)
    by_name = {d.name: d for d in dims}
    extra = [d for d in dims if not d.is_standard]

    def plain_float(name: str) -> np.dtype | None:
        d = by_name.get(name)
        if d is None or d.is_standard or d.num_elements != 1 or d.scales is not None or d.offsets is not None:
            return None
        dt = np.dtype(d.dtype)
        return dt if dt in (np.float32, np.float64) else None

    normals = None
    for names in _NORMAL_NAMES:
        kinds = {plain_float(name) for name in names}
        if len(kinds) == 1 and None not in kinds:
            normals = names
            break
    taken = set(normals or ())
    groups: dict[str, list[str]] = {}
    for d in extra:
        m = _COLUMN_RE.fullmatch(d.description or "")
        if not m or d.name in taken or d.num_elements != 1 or d.is_scaled:
            continue
        j, k = int(m.group(1)), int(m.group(2))
        base = d.name[: -len(f"_{j}")] if d.name.endswith(f"_{j}") else None
        if j != 0 or base is None or base in by_name:
            continue
        cols: list[Any] = [by_name.get(f"{base}_{i}") for i in range(k)]
        if all(
            c is not None
            and not c.is_standard
            and c.num_elements == 1
            and not c.is_scaled
            and np.dtype(c.dtype) == np.dtype(d.dtype)
            and c.description == _COLUMN.format(j=i, k=k)
            and c.name not in taken
            for i, c in enumerate(cols)
        ):
            groups[base] = [c.name for c in cols]
            taken.update(groups[base])
    first = {cols[0]: base for base, cols in groups.items()}
    dtypes: dict[str, np.dtype] = {}
    for d in dims:
        if d.name in first:
            dtypes[first[d.name]] = np.dtype(d.dtype)
        elif d.name in ("X", "Y", "Z") or d.name in taken:
            continue
        elif d.kind.name == "BitField":
            dtypes[d.name] = np.dtype(np.uint8)
        elif not d.is_standard and d.is_scaled:
            dtypes[d.name] = np.dtype(np.float64)
        else:
            dtypes[d.name] = np.dtype(d.dtype).base
    return _Layout(normals, {k: tuple(v) for k, v in groups.items()}, dtypes)


def _scaled(array: np.ndarray, scales: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(n, 3) float64 world coordinates of raw X, Y, Z integers (as laspy computes x, y, z)."""
    fields: dict[str, Any] = dict(array.dtype.fields or {})
    if all(name in fields and fields[name][1] == 4 * j for j, name in enumerate("XYZ")) and array.flags.c_contiguous:
        # X, Y, Z are the first 12 bytes of every record: one (n, 3) int32 view, one pass
        xyz = np.ndarray((array.shape[0], 3), dtype=np.dtype("<i4"), buffer=array, strides=(array.dtype.itemsize, 4))
        return xyz * np.asarray(scales, dtype=np.float64) + np.asarray(offsets, dtype=np.float64)
    out = np.empty((array.shape[0], 3), dtype=np.float64)
    for j, name in enumerate("XYZ"):
        out[:, j] = array[name] * scales[j] + offsets[j]
    return out


def _normals(record: Any, layout: _Layout) -> np.ndarray | None:
    """The normals of a laspy point record (extra bytes nx, ny, nz), or None."""
    if layout.normals is None:
        return None
    return np.column_stack([np.asarray(record[name]) for name in layout.normals])


def _values(record: Any, layout: _Layout) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """Normals and attributes of a laspy point record."""
    normals = _normals(record, layout)
    grouped = {c: base for base, cols in layout.groups.items() for c in cols}
    attrs: dict[str, np.ndarray] = {}
    for name in record.point_format.dimension_names:
        if name in ("X", "Y", "Z") or (layout.normals and name in layout.normals):
            continue
        if name in grouped:
            base = grouped[name]
            if base not in attrs:
                attrs[base] = np.column_stack([np.asarray(record[c]) for c in layout.groups[base]])
            continue
        attrs[name] = np.ascontiguousarray(np.asarray(record[name]))
    return normals, attrs


def _quantize(
    new: np.ndarray, old_int: np.ndarray, old: np.ndarray, scale: float, offset: float, start: int, axis: str
) -> np.ndarray:
    """The raw integers of one coordinate: the file's own where unchanged, re-quantized where moved."""
    moved = (new != old) & ~(np.isnan(new) & np.isnan(old))
    if not moved.any():
        return old_int
    with np.errstate(invalid="ignore", over="ignore"):
        q = np.rint((new[moved] - offset) / scale)
    bad = ~((q >= _INT32[0]) & (q <= _INT32[1]))
    if bad.any():
        i = int(np.flatnonzero(moved)[np.flatnonzero(bad)[0]])
        raise InputError(
            f"points[{start + i}]: {axis} = {float(new[i])!r} does not fit the LAS file's int32 "
            f"coordinates (scale {scale!r}, offset {offset!r})"
        )
    out = old_int.copy()
    out[moved] = q.astype(np.int32)
    return out


def _patch(
    array: np.ndarray,
    scales: np.ndarray,
    offsets: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray | None,
    layout: _Layout,
    start: int,
    source: str,
    old: np.ndarray | None = None,
    inplace: bool = False,
) -> np.ndarray:
    """A block of point records with the new positions (and normals): a copy, or ``array`` itself
    with ``inplace``; ``old`` are its scaled coordinates when the caller has them."""
    n = array.shape[0]
    points = np.asarray(points)
    if points.shape != (n, 3):
        raise InputError(
            f"points: expected shape ({n}, 3) for the points {start}..{start + n - 1}, got {tuple(points.shape)}"
        )
    old = _scaled(array, scales, offsets) if old is None else old
    out = array if inplace else array.copy()
    for j, axis in enumerate("xyz"):
        out["XYZ"[j]] = _quantize(
            points[:, j].astype(np.float64),
            array["XYZ"[j]],
            old[:, j],
            float(scales[j]),
            float(offsets[j]),
            start,
            axis,
        )
    if normals is not None:
        if layout.normals is None:
            raise InputError(f"normals: the LAS file {source!r} has no normals (extra bytes nx, ny, nz) to replace")
        normals = np.asarray(normals)
        if normals.shape != (n, 3):
            raise InputError(f"normals: expected shape ({n}, 3), got {tuple(normals.shape)}")
        for j, name in enumerate(layout.normals):
            dt = array.dtype[name]
            with np.errstate(over="ignore", invalid="ignore"):
                cast = normals[:, j].astype(dt)
            bad = np.isfinite(normals[:, j]) & ~np.isfinite(cast)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                value = float(normals[i, j])
                raise InputError(f"normals[{start + i}]: {name} = {value!r} does not fit the file's {dt.name}")
            col = out[name]
            changed = cast.view(f"u{dt.itemsize}") != array[name].view(f"u{dt.itemsize}")
            col[changed] = cast[changed]
    return out
