"""Fresh writes: a LAS 1.4 file made from a geometry's points, normals and attributes (a conversion)."""

from __future__ import annotations

import builtins
import os
from dataclasses import dataclass, field
from datetime import date
from typing import Any

import numpy as np

from ...errors import InputError
from .._atomic import sync
from .._format import DEFAULT_CHUNK
from .._geometry import Geometry
from ._header import _laspy
from ._layout import _COLUMN, _INT32
from ._rewrite import _target_of

#: Extra-bytes names are at most 32 bytes (LAS 1.4).
_NAME_BYTES = 32
_SCALES = [10.0**e for e in range(-7, 301)]


@dataclass
class _Plan:
    point_format: int = 6
    standard: dict = field(default_factory=dict)  # dimension name -> values (LAS type)
    extra: list = field(default_factory=list)  # (name, values (n,), description)
    lost: list = field(default_factory=list)


def _eb_dtype(values: np.ndarray) -> np.dtype | None:
    dt = values.dtype
    if (dt.kind in "iu" and dt.itemsize in (1, 2, 4, 8)) or (dt.kind == "f" and dt.itemsize in (4, 8)):
        return dt.newbyteorder("=")
    return None


def _fits(values: np.ndarray, dim: Any) -> np.ndarray | None:
    """``values`` in the type of a standard dimension, or None where that would change a value."""
    if values.ndim != 1 or values.dtype.kind not in "biuf":
        return None
    if dim.kind.name == "BitField":
        target, lo, hi = np.dtype(np.uint8), 0, 2**dim.num_bits - 1
    else:
        target = np.dtype(dim.dtype)
        if target.kind == "f":
            cast = values.astype(target)
            back = cast.astype(values.dtype)
            return cast if np.array_equal(back, values, equal_nan=values.dtype.kind == "f") else None
        lo, hi = np.iinfo(target).min, np.iinfo(target).max
    if values.dtype.kind == "f" and (not np.isfinite(values).all() or (values != np.round(values)).any()):
        return None
    if values.size and (values.min() < lo or values.max() > hi):
        return None
    cast = values.astype(target)
    return cast if np.array_equal(cast.astype(values.dtype), values) else None


def _reserved(point_format: Any) -> set:
    laspy = _laspy()
    names = set(point_format.dimension_names) | set(point_format.dtype().names)
    names |= set(getattr(getattr(laspy.point, "dims", None), "OLD_LASPY_NAMES", {}))
    return names | {"x", "y", "z"}


def _plan(geometry: Geometry) -> _Plan:
    laspy = _laspy()
    attrs = dict(geometry.attributes)
    plan = _Plan()
    if geometry.faces is not None:
        plan.lost.append("faces")

    def standard_fit(name: str, pf: int) -> np.ndarray | None:
        fmt = laspy.PointFormat(pf)
        if name not in attrs or name not in fmt.dimension_names or name in ("X", "Y", "Z"):
            return None
        return _fits(np.asarray(attrs[name]), fmt.dimension_by_name(name))

    if standard_fit("nir", 8) is not None:
        plan.point_format = 8
    elif any(standard_fit(c, 7) is not None for c in ("red", "green", "blue")):
        plan.point_format = 7
    fmt = laspy.PointFormat(plan.point_format)
    reserved = _reserved(fmt)
    used = set(reserved)
    pending = []
    if geometry.normals is not None:
        for j, name in enumerate(("nx", "ny", "nz")):
            plan.extra.append((name, geometry.normals[:, j], "normal"))
            used.add(name)
    for name, values in attrs.items():
        cast = standard_fit(name, plan.point_format)
        if cast is not None:
            plan.standard[name] = cast
            continue
        values = np.asarray(values)
        dt = _eb_dtype(values)
        if dt is None or (values.ndim == 2 and values.shape[1] == 0):
            plan.lost.append(name)
            continue
        pending.append((name, values.astype(dt, copy=False)))
    # Names: an attribute keeps its name unless it is a standard dimension (or a name laspy
    # reserves); then it gets the suffix _<dtype> (then _<dtype>_2, ...).
    named: list[tuple[str, str | None, np.ndarray]] = []
    for name, values in pending:
        if name in reserved or name.lower() in ("x", "y", "z") or name in used:
            named.append((name, None, values))
        else:
            used.add(name)
            named.append((name, name, values))
    for name, eb, values in named:
        if eb is None:
            eb = base = f"{name}_{values.dtype.name}"
            i = 2
            while eb in used:
                eb, i = f"{base}_{i}", i + 1
            used.add(eb)
        cols = [eb] if values.ndim == 1 else [f"{eb}_{j}" for j in range(values.shape[1])]
        too_long = any(not c.isascii() or len(c) > _NAME_BYTES for c in cols)
        if too_long or (values.ndim == 2 and any(c in used for c in cols)):
            plan.lost.append(name)
            continue
        desc = "" if eb == name else name
        if values.ndim == 1:
            plan.extra.append((eb, values, desc[:_NAME_BYTES]))
        else:
            k = values.shape[1]
            for j, c in enumerate(cols):
                used.add(c)
                plan.extra.append((c, values[:, j], _COLUMN.format(j=j, k=k)))
    order = {name: i for i, name in enumerate(["faces", *attrs])}
    plan.lost.sort(key=order.__getitem__)
    return plan


def lost(geometry: Geometry) -> list[str]:
    """What a fresh LAS write of ``geometry`` cannot hold: ``"faces"``, and the attributes whose
    dtype LAS extra bytes cannot store (bool other than a standard flag, float16, complex,
    strings, objects) or whose name does not fit the 32 ASCII characters of an extra-bytes name."""
    return _plan(geometry).lost


def _scale_offset(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offset: the floor of each axis' minimum; scale: the finest of 1e-7, 1e-6, ..., 1e-3 (then
    1e-2, 0.1, 1, 10, ... for larger extents) at which the extent from the offset fits int32."""
    if points.shape[0] == 0:
        return np.full(3, 1e-3), np.zeros(3)
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    offsets = np.floor(lo)
    scales = np.empty(3)
    for j in range(3):
        extent = float(hi[j]) - float(offsets[j])
        fit = next((s for s in _SCALES if np.rint(extent / s) <= _INT32[1]), None)
        if fit is None:
            raise InputError(f"points: the extent of axis {'xyz'[j]} ({extent!r}) cannot be stored in a LAS file")
        scales[j] = fit
    return scales, offsets


def _write_fresh(geometry: Geometry, path: str) -> None:
    laspy = _laspy()
    plan = _plan(geometry)
    if plan.lost:
        raise InputError(f"{_target_of(path)}: a LAS file cannot hold {', '.join(plan.lost)}")
    points = geometry.points.astype(np.float64, copy=False)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise InputError(f"points[{i}]: {points[i].tolist()} is not finite; a LAS file stores finite coordinates")
    header = laspy.LasHeader(version="1.4", point_format=plan.point_format)
    header.add_extra_dims(
        [laspy.ExtraBytesParams(name, values.dtype, description=desc) for name, values, desc in plan.extra]
    )
    header.scales, header.offsets = _scale_offset(points)
    header.generating_software = "metadeform"
    header.creation_date = date.today()
    header.global_encoding.wkt = True  # required for point formats 6 to 10
    n = points.shape[0]
    compress = os.path.splitext(path)[1].lower() == ".laz"
    with laspy.open(path, mode="w", header=header, do_compress=compress) as writer:
        for a in range(0, n, DEFAULT_CHUNK):
            b = min(a + DEFAULT_CHUNK, n)
            rec = laspy.ScaleAwarePointRecord.zeros(b - a, header=writer.header)
            for j, axis in enumerate("XYZ"):
                rec[axis] = np.rint((points[a:b, j] - header.offsets[j]) / header.scales[j]).astype(np.int32)
            for name, values in plan.standard.items():
                rec[name] = values[a:b]
            for name, values, _ in plan.extra:
                rec[name] = values[a:b]
            writer.write_points(laspy.PackedPointRecord(rec.array, writer.header.point_format))
    with builtins.open(path, "r+b") as f:
        sync(f)
