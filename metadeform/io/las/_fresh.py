"""Fresh writes: a LAS/LAZ (or COPC) file made from a geometry's points, normals, attributes and
``las/...`` metadata (a conversion, or a geometry made by hand)."""

from __future__ import annotations

import builtins
import datetime
import io
import json
import os
import struct
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...errors import InputError
from .._atomic import sync
from .._format import DEFAULT_CHUNK
from .._geometry import Geometry
from ._copc import CopcSpec, CopcWriter, _key, converter, copc_point_format, geotiff_wkt, records_of
from ._header import _EXTRA_BYTES, _laspy
from ._layout import _COLUMN, _INT32, _layout
from ._rewrite import _EVLR_FIELDS, _target_of, give_vlrs, put_vlrs

#: Extra-bytes names are at most 32 bytes (LAS 1.4).
_NAME_BYTES = 32
_SCALES = [10.0**e for e in range(-7, 301)]
_HEADER_KEYS = ("version", "point_format", "scales", "offsets", "guid", "global_encoding")


@dataclass
class _Stored:
    """The ``las/...`` metadata of a geometry (see :func:`metadeform.io.las._header._metadata`)."""

    header: dict
    vlrs: list  # whole records
    evlrs: list  # whole records
    extra: list  # laspy ExtraBytesParams of the extra-bytes VLR among ``vlrs``

    @property
    def minor(self) -> int:
        return int(self.header["version"].split(".")[1])


def _stored(geometry: Geometry) -> _Stored | None:
    """The geometry's LAS metadata, checked; None where it has no ``las/header``."""
    raw = geometry.metadata.get("las/header")
    if raw is None:
        return None
    try:
        h = json.loads(raw)
        if not isinstance(h, dict) or any(k not in h for k in _HEADER_KEYS):
            raise ValueError(f"expected an object with {', '.join(_HEADER_KEYS)}")
        major, minor = (int(v) for v in str(h["version"]).split("."))
        if major != 1 or not 0 <= minor <= 5 or int(h["point_format"]) not in range(11):
            raise ValueError(f"version {h['version']}, point format {h['point_format']}")
        if len(h["scales"]) != 3 or len(h["offsets"]) != 3:
            raise ValueError("scales and offsets: expected 3 numbers each")
    except (ValueError, TypeError, AttributeError) as exc:
        raise InputError(f"metadata['las/header']: not a LAS header ({' '.join(str(exc).split())})") from None
    vlrs = [r for _, _, r in records_of(geometry.metadata.get("las/vlrs", b""), extended=False)]
    evlrs = [r for _, _, r in records_of(geometry.metadata.get("las/evlrs", b""), extended=True)]
    extra: list = []
    laspy = _laspy()
    for r in vlrs:
        if _key(r) == _EXTRA_BYTES:
            eb = laspy.vlrs.known.ExtraBytesVlr()
            try:
                eb.parse_record_data(r[54:])
                extra = eb.type_of_extra_dims()
            except Exception as exc:
                raise InputError(f"metadata['las/vlrs']: a corrupt extra-bytes VLR ({exc})") from None
    return _Stored(h, vlrs, evlrs, extra)


@dataclass
class _Plan:
    point_format: int = 6
    version: str = "1.4"
    format: Any = None  # the laspy point format (with the stored extra dimensions)
    standard: dict = field(default_factory=dict)  # standard dimension name -> values (LAS type)
    stored_values: dict = field(default_factory=dict)  # stored extra dimension -> values
    extra: list = field(default_factory=list)  # new extra dimensions: (name, values (n,), description)
    lost: list = field(default_factory=list)
    stored: _Stored | None = None

    @property
    def exact(self) -> bool:
        """Whether the stored extra-bytes VLR describes the points as written (no new dimension)."""
        return self.stored is not None and not self.extra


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


def _exact_cast(values: np.ndarray, dtype: np.dtype) -> np.ndarray | None:
    """``values`` in ``dtype`` where that changes no value, else None."""
    if values.dtype.kind not in "biuf":
        return None
    with np.errstate(invalid="ignore", over="ignore"):
        cast = values.astype(dtype)
        back = cast.astype(values.dtype)
    return cast if np.array_equal(back, values, equal_nan=values.dtype.kind == "f") else None


def _stored_fit(name: str, values: np.ndarray, fmt: Any, layout: Any) -> dict | None:
    """The stored extra dimension(s) an attribute read from one goes back to ({dimension: values}),
    or None where its values do not fit them."""
    if name in layout.groups:  # an (N, k) attribute written as k columns
        cols = layout.groups[name]
        if values.ndim != 2 or values.shape[1] != len(cols):
            return None
        out = {}
        for j, col in enumerate(cols):
            cast = _exact_cast(values[:, j], np.dtype(fmt.dimension_by_name(col).dtype))
            if cast is None:
                return None
            out[col] = cast
        return out
    dim = fmt.dimension_by_name(name)
    k = dim.num_elements
    if values.shape[1:] != ((k,) if k > 1 else ()):
        return None
    if dim.scales is not None or dim.offsets is not None:  # read as scaled float64: laspy scales back
        return {name: values} if values.dtype.kind in "iuf" and np.isfinite(values).all() else None
    cast = _exact_cast(values, np.dtype(dim.dtype).base)
    return None if cast is None else {name: cast}


def _plan(geometry: Geometry) -> _Plan:
    laspy = _laspy()
    attrs = dict(geometry.attributes)
    stored = _stored(geometry)
    plan = _Plan(stored=stored)
    if geometry.faces is not None:
        plan.lost.append("faces")

    def standard_fit(name: str, pf: int) -> np.ndarray | None:
        fmt = laspy.PointFormat(pf)
        if name not in attrs or name not in fmt.dimension_names or name in ("X", "Y", "Z"):
            return None
        if not fmt.dimension_by_name(name).is_standard:
            return None
        return _fits(np.asarray(attrs[name]), fmt.dimension_by_name(name))

    if stored is not None:  # the file's point format and version, its extra dimensions
        plan.point_format, plan.version = int(stored.header["point_format"]), str(stored.header["version"])
    elif standard_fit("nir", 8) is not None:
        plan.point_format = 8
    elif any(standard_fit(c, 7) is not None for c in ("red", "green", "blue")):
        plan.point_format = 7
    fmt = laspy.PointFormat(plan.point_format)
    for params in stored.extra if stored is not None else ():
        fmt.add_extra_dimension(params)
    plan.format = fmt
    layout = _layout(fmt)
    standard = {d.name for d in fmt.dimensions if d.is_standard} - {"X", "Y", "Z"}
    reserved = _reserved(fmt)
    used = set(reserved)
    pending = []
    if geometry.normals is not None:
        into = layout.normals
        casts = (
            []
            if into is None
            else [_exact_cast(geometry.normals[:, j], layout_dtype(fmt, n)) for j, n in enumerate(into)]
        )
        if into is not None and all(c is not None for c in casts):
            plan.stored_values.update(zip(into, casts))
        elif used.isdisjoint(("nx", "ny", "nz")):
            for j, name in enumerate(("nx", "ny", "nz")):
                plan.extra.append((name, geometry.normals[:, j], "normal"))
                used.add(name)
        else:
            plan.lost.append("normals")
    for name, values in attrs.items():
        values = np.asarray(values)
        if name in standard:
            cast = _fits(values, fmt.dimension_by_name(name))
            if cast is not None:
                plan.standard[name] = cast
                continue
        elif stored is not None and name in layout.dtypes:
            fit = _stored_fit(name, values, fmt, layout)
            if fit is not None:
                plan.stored_values.update(fit)
                continue
        dt = _eb_dtype(values)
        if dt is None or (values.ndim == 2 and values.shape[1] == 0):
            plan.lost.append(name)
            continue
        pending.append((name, values.astype(dt, copy=False)))
    # Names: an attribute keeps its name unless it is a dimension of the point format (or a name
    # laspy reserves); then it gets the suffix _<dtype> (then _<dtype>_2, ...).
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
    order = {name: i for i, name in enumerate(["faces", "normals", *attrs])}
    plan.lost.sort(key=order.__getitem__)
    return plan


def layout_dtype(fmt: Any, name: str) -> np.dtype:
    return np.dtype(fmt.dimension_by_name(name).dtype)


def lost(geometry: Geometry) -> list[str]:
    """What a fresh LAS write of ``geometry`` cannot hold: ``"faces"``; the attributes whose
    dtype LAS extra bytes cannot store (bool other than a standard flag, float16, complex,
    strings, objects) or whose name does not fit the 32 ASCII characters of an extra-bytes name;
    the metadata of other formats (LAS holds the ``las/...`` items: header, VLRs, EVLRs), and
    ``las/evlrs`` where the stored version (before 1.4) has no EVLRs."""
    plan = _plan(geometry)
    out = plan.lost + [k for k in geometry.metadata if not k.startswith("las/")]
    if plan.stored is not None and plan.stored.evlrs and plan.stored.minor < 4:
        out.append("las/evlrs")
    return out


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


def _finite(points: np.ndarray) -> np.ndarray:
    points = points.astype(np.float64, copy=False)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise InputError(f"points[{i}]: {points[i].tolist()} is not finite; a LAS file stores finite coordinates")
    return points


def _fits_int32(points: np.ndarray, scales: Any, offsets: Any) -> bool:
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        q = np.rint((points - np.asarray(offsets, dtype=np.float64)) / np.asarray(scales, dtype=np.float64))
    return bool(np.all((q >= _INT32[0]) & (q <= _INT32[1])))


def _identity(h: dict) -> tuple[bytes, bytes]:
    """Bytes 4..24 (file source id, global encoding, GUID) and 26..94 (system identifier,
    generating software, creation date) of a LAS header (every version) from ``las/header``."""
    try:
        guid = uuid.UUID(str(h.get("guid"))).bytes_le
    except ValueError:
        guid = bytes(16)
    first = struct.pack("<HH", int(h.get("file_source_id", 0)) & 0xFFFF, int(h["global_encoding"]) & 0xFFFF) + guid
    day = year = 0
    if h.get("creation_date"):
        with_date = datetime.date.fromisoformat(str(h["creation_date"]))
        day, year = with_date.timetuple().tm_yday, with_date.year

    def text(key: str) -> bytes:
        return str(h.get(key, "")).encode("latin-1", "replace")[:32].ljust(32, b"\0")

    return first, text("system_identifier") + text("generating_software") + struct.pack("<HH", day, year)


def _header(plan: _Plan, points: np.ndarray) -> tuple[Any, list]:
    """laspy's header of the fresh file, and the stored VLRs to write over laspy's (give_vlrs)."""
    laspy = _laspy()
    stored = plan.stored
    version = plan.version if plan.version != "1.0" else ("1.1" if plan.point_format < 2 else "1.2")
    header = laspy.LasHeader(version=version, point_format=plan.format)
    header.add_extra_dims(
        [laspy.ExtraBytesParams(name, values.dtype, description=desc) for name, values, desc in plan.extra]
    )
    if stored is not None and _fits_int32(points, stored.header["scales"], stored.header["offsets"]):
        header.scales = np.asarray(stored.header["scales"], dtype=np.float64)
        header.offsets = np.asarray(stored.header["offsets"], dtype=np.float64)
    else:
        header.scales, header.offsets = _scale_offset(points)
    if stored is None:
        header.generating_software = "metadeform"
        header.creation_date = datetime.date.today()
        header.global_encoding.wkt = True  # required for point formats 6 to 10
        return header, []
    header.global_encoding.value = int(stored.header["global_encoding"]) & 0xFFFF
    return header, give_vlrs(header, stored.vlrs, exact=plan.exact)


def _blocks(plan: _Plan, header: Any, geometry: Geometry, points: np.ndarray) -> Iterator[np.ndarray]:
    """The point records of the fresh file (laspy's dtype of ``header.point_format``), in blocks."""
    laspy = _laspy()
    n = points.shape[0]
    for a in range(0, n, DEFAULT_CHUNK):
        b = min(a + DEFAULT_CHUNK, n)
        rec = laspy.ScaleAwarePointRecord.zeros(b - a, header=header)
        for j, axis in enumerate("XYZ"):
            rec[axis] = np.rint((points[a:b, j] - header.offsets[j]) / header.scales[j]).astype(np.int32)
        for name, values in plan.standard.items():
            rec[name] = values[a:b]
        for name, values in plan.stored_values.items():
            rec[name] = values[a:b]
        for name, values, _ in plan.extra:
            rec[name] = values[a:b]
        yield rec.array


def _checked(geometry: Geometry, path: str) -> tuple[_Plan, np.ndarray]:
    plan = _plan(geometry)
    if plan.lost:
        raise InputError(f"{_target_of(path)}: a LAS file cannot hold {', '.join(plan.lost)}")
    return plan, _finite(geometry.points)


def _write_fresh(geometry: Geometry, path: str) -> None:
    laspy = _laspy()
    plan, points = _checked(geometry, path)
    header, raws = _header(plan, points)
    compress = os.path.splitext(path)[1].lower() == ".laz"
    with laspy.open(path, mode="w", header=header, do_compress=compress) as writer:
        for block in _blocks(plan, header, geometry, points):
            writer.write_points(laspy.PackedPointRecord(block, writer.header.point_format))
    with builtins.open(path, "r+b") as f:
        stored = plan.stored
        if stored is not None:
            put_vlrs(f, raws)
            first, second = _identity(stored.header)
            f.seek(4)
            f.write(first)
            f.seek(26)
            f.write(second)
            if plan.version == "1.0":
                f.seek(25)
                f.write(b"\0")
            if stored.evlrs and stored.minor >= 4:
                f.seek(0, os.SEEK_END)
                start = f.tell()
                for rec in stored.evlrs:
                    f.write(rec)
                f.seek(_EVLR_FIELDS)
                f.write(struct.pack("<QI", start, len(stored.evlrs)))
        sync(f)


def _write_fresh_copc(geometry: Geometry, path: str) -> None:
    """A COPC file of a geometry (see :mod:`._copc`): its LAS fresh write, as COPC."""
    name = _target_of(path)
    plan, points = _checked(geometry, path)
    copc_point_format(plan.point_format, name)
    plan.version = "1.4"
    header, raws = _header(plan, points)
    buf = io.BytesIO()
    header.write_to(buf)
    put_vlrs(buf, raws)
    data = bytearray(buf.getvalue())
    if plan.stored is not None:
        first, second = _identity(plan.stored.header)
        data[4:24], data[26:94] = first, second
    (size,) = struct.unpack_from("<H", data, 94)
    (offset,) = struct.unpack_from("<I", data, 96)
    vlrs = [r for _, _, r in records_of(bytes(data[size:offset]), extended=False)]
    pf, convert = converter(header.point_format)
    evlrs = [] if plan.stored is None else [(len(r), lambda f, r=r: f.write(r)) for r in plan.stored.evlrs]
    spec = CopcSpec(pf, np.asarray(header.scales), np.asarray(header.offsets), bytes(data[:94]), vlrs, evlrs)
    stored_header = _laspy().LasHeader.read_from(io.BytesIO(bytes(data)))  # the VLRs parsed: the CRS
    spec.wkt = geotiff_wkt(stored_header, vlrs, [] if plan.stored is None else [_key(r) for r in plan.stored.evlrs])
    out = CopcWriter(spec, path, name)
    try:
        for block in _blocks(plan, header, geometry, points):
            out.write(convert(block))
        out.finish()
    finally:
        if not out.done:
            out.abandon()
