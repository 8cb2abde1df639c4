"""Coordinate reference systems: a file's CRS and the transforms between a file's coordinates and a spec's.

A LAS/LAZ/COPC file records its CRS in its header's VLRs/EVLRs, as OGC WKT (LAS 1.4) or GeoTIFF
keys (LAS 1.0-1.3); :func:`read_crs` reads it (laspy's ``LasHeader.parse_crs``, and the GeoTIFF
vertical keys, which laspy leaves out). Other formats record none: the user names it (``--crs``).

A spec with ``"crs"`` gives its coordinates, radii and offsets in that CRS and its units.
:func:`transform` is the way between a file's coordinates and the spec's: the horizontal
coordinates through one pyproj :class:`~pyproj.Transformer` call over the whole array
(``always_xy``: x is easting or longitude, y northing or latitude, as LAS stores them), the heights
by the ratio of the vertical units.

Vertical units. A compound CRS (``EPSG:6588+6360``, a WKT ``COMPOUNDCRS``) or a 3D CRS names the
unit of its heights; GeoTIFF keys may name a vertical CRS (``VerticalCSTypeGeoKey``) or only a
vertical unit (``VerticalUnitsGeoKey``). A CRS that says nothing of heights (a 2D projected CRS) has
them in its horizontal unit; a 2D geographic CRS (degrees) has them in metres. Heights are scaled
from the file's unit to the spec's, never shifted: two different vertical datums (NAVD88 and EGM96
heights) are refused, since converting between them needs a geoid model.

pyproj is imported on first use (``pip install 'metadeform[scans]'``).

>>> from metadeform.crs import read_crs, transform                       # doctest: +SKIP
>>> fc = read_crs("tile.laz"); fc.name, fc.units                         # doctest: +SKIP
('NAD83 / Texas Central (ftUS)', ('US survey foot', 'US survey foot', 'US survey foot'))
>>> t = transform(fc, "EPSG:32614"); spec_xyz = t.to_spec(file_xyz)      # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import FormatError, InputError, SpecError, require
from .errors import one_line as _one_line

__all__ = [
    "FileCrs",
    "CrsTransform",
    "Coordinates",
    "read_crs",
    "file_crs",
    "file_bounds",
    "parse_crs",
    "transform",
    "coordinates",
    "LAS_EXTENSIONS",
]

_INSTALL = "pip install 'metadeform[scans]'"
#: Extensions of the files whose CRS :func:`read_crs` reads (``.copc.laz`` is a ``.laz``).
LAS_EXTENSIONS = (".las", ".laz")
#: GeoTIFF keys (GeoTIFF 1.1, OGC 19-008r4) that laspy's parse_crs does not read.
_VERTICAL_CRS_KEY, _VERTICAL_UNITS_KEY = 4096, 4099
#: EPSG linear units: code -> (name, metres); the US survey foot exactly 1200/3937 m.
_EPSG_UNITS = {9001: ("metre", 1.0), 9002: ("foot", 0.3048), 9003: ("US survey foot", 1200.0 / 3937.0)}
#: Geographic coordinates are [-180, 360] x [-90, 90] degrees (0..360 longitudes included);
#: beyond by this much, they are not degrees.
_GEOGRAPHIC_SLACK = 1e-6


def _pyproj() -> Any:
    return require("pyproj", "coordinate reference systems (metadeform.crs)", _INSTALL)


def _epsg(crs: Any) -> int | None:
    try:
        code = crs.to_epsg()
    except Exception:  # pyproj raises on some custom CRSs
        return None
    return None if code is None else int(code)


def _code(crs: Any) -> str | None:
    """``EPSG:n`` or ``EPSG:h+v`` (a compound of two EPSG CRSs), else None."""
    code = _epsg(crs)
    if code is not None:
        return f"EPSG:{code}"
    if crs.is_compound:
        subs = [_epsg(s) for s in crs.sub_crs_list]
        if all(s is not None for s in subs):
            return "EPSG:" + "+".join(str(s) for s in subs)
    return None


def _split(crs: Any) -> tuple[Any, Any]:
    """(horizontal CRS, vertical CRS or None) of a CRS; a 3D geographic or projected CRS gives its
    2D part and itself (its third axis is the height)."""
    if crs.is_compound:
        subs = list(crs.sub_crs_list)
        horizontal = next((s for s in subs if not s.is_vertical), None)
        vertical = next((s for s in subs if s.is_vertical), None)
        if horizontal is None:
            raise InputError(f"CRS {crs.name!r}: a compound CRS without a horizontal part")
        return horizontal, vertical
    if crs.is_vertical:
        return None, crs
    if len(crs.axis_info) == 3 and not crs.is_geocentric:
        return crs.to_2d(), crs
    return crs, None


def _axis_units(crs: Any) -> tuple[tuple[str, float], tuple[str, float]]:
    """(name, metres or radians) of the x (east/longitude) and y (north/latitude) axes."""
    axes = list(crs.axis_info)
    if len(axes) < 2:
        raise InputError(f"CRS {crs.name!r}: expected two horizontal axes, got {len(axes)}")
    x = next((a for a in axes if a.direction in ("east", "west")), axes[0])
    y = next((a for a in axes if a.direction in ("north", "south") and a is not x), axes[1])
    return (x.unit_name, x.unit_conversion_factor), (y.unit_name, y.unit_conversion_factor)


def _height_unit(vertical: Any) -> tuple[str, float] | None:
    if vertical is None:
        return None
    up = [a for a in vertical.axis_info if a.direction in ("up", "down")]
    if not up:
        return None
    return up[0].unit_name, up[0].unit_conversion_factor


@dataclass(frozen=True)
class FileCrs:
    """A file's coordinate reference system and the units of its x, y, z.

    Attributes
    ----------
    crs : pyproj.CRS
        As recorded (a compound CRS when a vertical CRS is known).
    name : str
        The CRS's name (``"NAD83 / Texas Central (ftUS)"``).
    epsg : int or None
        Its EPSG code, where it has one (a compound of two EPSG CRSs has none; see :attr:`code`).
    units : tuple of 3 str
        Unit of x, y and z (``("US survey foot", "US survey foot", "metre")``; ``"degree"`` for
        longitude and latitude).
    geographic : bool
        x, y are longitude and latitude (degrees).
    source : str
        Where it comes from: ``"WKT"``, ``"GeoTIFF keys"``, ``"--crs"`` (the user) or ``"spec"``.
    vertical : str
        Where the unit of z comes from: ``"vertical CRS"``, ``"GeoTIFF vertical units"`` or
        ``"assumed"`` (no vertical CRS: the horizontal unit, metres for degrees).
    code : str or None
        ``"EPSG:n"`` or ``"EPSG:h+v"``, where there is one.
    horizontal : pyproj.CRS
        The horizontal part.
    height_datum : str or None
        The vertical datum's name, where a vertical CRS is known.
    """

    crs: Any = field(repr=False)
    name: str
    epsg: int | None
    units: tuple[str, str, str]
    geographic: bool
    source: str
    vertical: str = "assumed"
    code: str | None = None
    horizontal: Any = field(default=None, repr=False, compare=False)
    height_datum: str | None = None
    #: metres (radians for degrees) per unit of x, y, z
    factors: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @classmethod
    def from_crs(cls, crs: Any, source: str, height_unit: tuple[str, float] | None = None) -> FileCrs:
        """The :class:`FileCrs` of a pyproj CRS; ``height_unit`` (name, metres) where GeoTIFF keys
        give only the unit of heights."""
        horizontal, vertical = _split(crs)
        if horizontal is None:
            raise InputError(f"CRS {crs.name!r} is vertical only: x and y need a horizontal CRS")
        (xu, xf), (yu, yf) = _axis_units(horizontal)
        geographic = bool(horizontal.is_geographic)
        if crs.is_geocentric:
            zu, zf, how = xu, xf, "vertical CRS"
        elif (h := _height_unit(vertical)) is not None:
            (zu, zf), how = h, "vertical CRS"
        elif height_unit is not None:
            (zu, zf), how = height_unit, "GeoTIFF vertical units"
        elif geographic:
            zu, zf, how = "metre", 1.0, "assumed"
        else:
            zu, zf, how = xu, xf, "assumed"
        datum = None
        if vertical is not None and vertical is not crs and vertical.datum is not None:
            datum = vertical.datum.name
        return cls(
            crs=crs,
            name=str(crs.name),
            epsg=_epsg(crs),
            units=(xu, yu, zu),
            geographic=geographic,
            source=source,
            vertical=how,
            code=_code(crs),
            horizontal=horizontal,
            height_datum=datum,
            factors=(float(xf), float(yf), float(zf)),
        )

    @property
    def origin(self) -> str:
        """Where it comes from, for messages: ``its WKT``, ``its GeoTIFF keys``, ``--crs``, ``the spec``."""
        return {"WKT": "its WKT", "GeoTIFF keys": "its GeoTIFF keys", "spec": "the spec"}.get(self.source, self.source)

    @property
    def label(self) -> str:
        """``EPSG:code name`` (the name alone without a code), for messages."""
        return f"{self.code} {self.name}" if self.code else self.name

    def warning(self, points_bounds: Any) -> str | None:
        """The inconsistency of the CRS with the coordinates, or None: a geographic CRS
        (longitude/latitude) on coordinates outside [-180, 360] x [-90, 90].

        Parameters
        ----------
        points_bounds : array_like, shape (2, 3)
            [lo, hi] of the file's x, y, z (a LAS header's mins and maxs).
        """
        if not self.geographic:
            return None
        b = np.asarray(points_bounds, dtype=np.float64).reshape(2, -1)
        if not np.isfinite(b[:, :2]).all():
            return None
        s = _GEOGRAPHIC_SLACK
        lon_ok = b[0, 0] >= -180.0 - s and b[1, 0] <= 360.0 + s
        lat_ok = b[0, 1] >= -90.0 - s and b[1, 1] <= 90.0 + s
        if lon_ok and lat_ok:
            return None
        return (
            f"its CRS ({self.label}, from {self.origin}) is longitude/latitude in degrees, but its "
            f"coordinates reach x {b[0, 0]:.6g}..{b[1, 0]:.6g}, y {b[0, 1]:.6g}..{b[1, 1]:.6g}, far outside "
            "that range: the CRS record is probably wrong; taken in the file's own coordinates"
        )

    def to_dict(self) -> dict[str, Any]:
        """What a report line says of it (JSON types)."""
        return {
            "name": self.name,
            "epsg": self.epsg,
            "code": self.code,
            "units": list(self.units),
            "geographic": self.geographic,
            "source": self.source,
            "vertical": self.vertical,
        }


def parse_crs(value: Any, where: str = "crs", source: str = "spec") -> FileCrs:
    """A CRS given by the user (any pyproj input: ``"EPSG:32615"``, ``"EPSG:6588+6360"``, WKT,
    a PROJ string, an EPSG code, PROJJSON).

    Raises
    ------
    SpecError
        (``where`` names the spec key or option) pyproj does not understand it, or it is only
        vertical.
    """
    pyproj = _pyproj()
    if isinstance(value, bool) or not isinstance(value, (str, int, dict)) or value == "":
        raise SpecError(
            f"{where}: expected a CRS (e.g. 'EPSG:32615', WKT or a PROJ string), got {type(value).__name__} {value!r}"
        )
    try:
        crs = pyproj.CRS.from_user_input(value)
        return FileCrs.from_crs(crs, source)
    except (pyproj.exceptions.CRSError, InputError) as exc:
        shown = value if not isinstance(value, str) or len(value) <= 60 else value[:57] + "..."
        raise SpecError(f"{where}: not a CRS pyproj understands ({shown!r}): {_one_line(exc)}") from None


def _vertical_keys(header: Any) -> tuple[int | None, int | None]:
    """(VerticalCSTypeGeoKey, VerticalUnitsGeoKey) values of the GeoTIFF key directory, or None."""
    vcs = units = None
    for vlr in header.vlrs.get("GeoKeyDirectoryVlr"):
        for key in getattr(vlr, "geo_keys", ()):
            if key.id == _VERTICAL_CRS_KEY and 1024 <= key.value_offset <= 32766:
                vcs = int(key.value_offset)
            elif key.id == _VERTICAL_UNITS_KEY:
                units = int(key.value_offset)
    return vcs, units


def _has_wkt(header: Any) -> bool:
    lists = [header.vlrs] + ([header.evlrs] if header.evlrs is not None else [])
    return any(v.get("WktCoordinateSystemVlr") for v in lists)


def _header(path: str) -> Any:
    """The laspy header of a LAS/LAZ/COPC file (its VLRs and EVLRs read), or None for another file.

    Raises
    ------
    FormatError
        The header cannot be read.
    """
    if not path.lower().endswith(LAS_EXTENSIONS):
        return None
    from .io.las import read_header

    return read_header(path)


def _recorded(header: Any, path: str) -> FileCrs | None:
    """The CRS a LAS header records (see :func:`read_crs`)."""
    pyproj = _pyproj()
    try:
        crs = header.parse_crs()
    except Exception as exc:
        raise FormatError(f"{path}: its CRS record is not a CRS pyproj understands: {_one_line(exc)}") from None
    if crs is None:
        return None
    if _has_wkt(header):
        return FileCrs.from_crs(crs, "WKT")
    vcs, vunits = _vertical_keys(header)
    if vcs is not None and not crs.is_compound:
        try:
            vertical = pyproj.CRS.from_epsg(vcs)
            if vertical.is_vertical:
                crs = pyproj.crs.CompoundCRS(f"{crs.name} + {vertical.name}", [crs, vertical])
        except pyproj.exceptions.CRSError:
            pass  # an unknown vertical CRS code: the units key, or the horizontal unit
    return FileCrs.from_crs(crs, "GeoTIFF keys", height_unit=_EPSG_UNITS.get(vunits) if vunits else None)


def read_crs(path: str | os.PathLike) -> FileCrs | None:
    """The CRS a LAS/LAZ/COPC file records (WKT preferred over GeoTIFF keys; GeoTIFF vertical keys
    included), or None when it records none or is not a LAS file.

    Raises
    ------
    FormatError
        The header cannot be read, or its CRS record is not a CRS pyproj understands.
    """
    p = os.fspath(path)
    header = _header(p)
    return None if header is None else _recorded(header, p)


def _bounds(header: Any) -> np.ndarray:
    return np.array([header.mins, header.maxs], dtype=np.float64)


def file_bounds(path: str | os.PathLike) -> np.ndarray | None:
    """(2, 3) [mins, maxs] of a LAS file's header, or None for another file."""
    p = os.fspath(path)
    header = _header(p)
    return None if header is None else _bounds(header)


def file_crs(path: str | os.PathLike, given: Any = None) -> FileCrs | None:
    """The CRS of a file's coordinates: ``given`` (``--crs``, which overrides what a file records),
    else what the file records (:func:`read_crs`), else None."""
    if given is not None:
        return given if isinstance(given, FileCrs) else parse_crs(given, "--crs", "--crs")
    return read_crs(path)


@dataclass(frozen=True)
class CrsTransform:
    """The way between a file's coordinates and a spec's (see :func:`transform`).

    Attributes
    ----------
    file, spec : FileCrs
    """

    file: FileCrs
    spec: FileCrs
    _forward: Any = field(repr=False, compare=False)  # pyproj Transformer file -> spec (None: identity)
    _inverse: Any = field(repr=False, compare=False)
    _z: float = 1.0  # spec height units per file height unit
    #: threads of a transform over many points (None: all cores)
    threads: int | None = None

    def with_threads(self, threads: int | None) -> CrsTransform:
        """The same transform run on ``threads`` threads (None: all cores)."""
        return dataclasses.replace(self, threads=threads)

    @property
    def identity(self) -> bool:
        """True when the two agree (the coordinates need no transform)."""
        return self._forward is None and self._z == 1.0

    def _apply(self, points: Any, tr: Any, z: float, what: str) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"points: expected shape (N, 3), got {tuple(p.shape)}")
        out = np.empty_like(p)
        if tr is None:
            out[:, :2] = p[:, :2]
        else:
            units = self.spec if tr is self._forward else self.file  # of the output
            fit = _affine(tr, p, _TOLERANCE / _metres(units)) if len(p) >= _AFFINE else None
            if fit is not None:
                lo, a, q0 = fit
                dx, dy = p[:, 0] - lo[0], p[:, 1] - lo[1]
                out[:, 0] = a[0, 0] * dx + a[0, 1] * dy + q0[0]
                out[:, 1] = a[1, 0] * dx + a[1, 1] * dy + q0[1]
            else:
                out[:, 0], out[:, 1] = _transform(tr, p[:, 0], p[:, 1], self.threads)
            bad = np.isfinite(p[:, :2]).all(axis=1) & ~np.isfinite(out[:, :2]).all(axis=1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputError(
                    f"points[{i}]: ({p[i, 0]!r}, {p[i, 1]!r}) cannot be converted {what} "
                    f"({self.file.label} -> {self.spec.label}): outside the CRS's area"
                )
        out[:, 2] = p[:, 2] * z if z != 1.0 else p[:, 2]
        return out

    def to_spec(self, points: Any) -> np.ndarray:
        """The file's points in the spec's CRS: ``(N, 3) float64`` (x, y in its axis units, z in
        its height unit)."""
        return self._apply(points, self._forward, self._z, "into the spec's CRS")

    def to_file(self, points: Any) -> np.ndarray:
        """Points in the spec's CRS back in the file's: ``(N, 3) float64``."""
        return self._apply(points, self._inverse, 1.0 / self._z, "back into the file's CRS")

    def back(self, old_file: np.ndarray, old_spec: np.ndarray, new_spec: np.ndarray) -> np.ndarray:
        """The deformed points in the file's CRS: the file's own values (bit for bit) where the
        deformation left a point where it was, the moved ones transformed back.

        Parameters
        ----------
        old_file : (N, 3) float32 or float64 ndarray
            The points as the file has them.
        old_spec, new_spec : (N, 3) float64 ndarray
            The points in the spec's CRS, before and after the deformation.

        Returns
        -------
        (N, 3) ndarray
            Of ``old_file``'s dtype.
        """
        ne = new_spec != old_spec
        moved = ne[:, 0] | ne[:, 1] | ne[:, 2]
        moved &= np.isfinite(old_spec).all(axis=1)
        out = np.array(old_file, copy=True)  # of the file's dtype
        if moved.any():
            out[moved] = self.to_file(new_spec[moved])
        return out

    def jacobian(self, points: Any) -> np.ndarray:
        """d(spec coordinates) / d(file coordinates) at the points: ``(N, 3, 3) float64``.

        The horizontal block by central differences of the transform (whole arrays, a step of
        about a metre: 1 unit of a projected CRS, 1e-5 degree), the vertical the unit ratio.
        """
        p = np.asarray(points, dtype=np.float64)
        jac = np.zeros((len(p), 3, 3))
        jac[:, 2, 2] = self._z
        if self._forward is None:
            jac[:, 0, 0] = jac[:, 1, 1] = 1.0
            return jac
        h = 1e-5 if self.file.geographic else 1.0
        x, y = p[:, 0], p[:, 1]
        for j, (dx, dy) in enumerate(((h, 0.0), (0.0, h))):
            xa, ya = self._forward.transform(x + dx, y + dy, errcheck=False)
            xb, yb = self._forward.transform(x - dx, y - dy, errcheck=False)
            jac[:, 0, j] = (np.asarray(xa) - xb) / (2 * h)
            jac[:, 1, j] = (np.asarray(ya) - yb) / (2 * h)
        return jac

    def normals_to_spec(self, points: Any, normals: Any) -> np.ndarray:
        """Normals at the file's points carried into the spec's CRS (n' = J^-T n, each keeping its
        length): ``(N, 3) float64``."""
        jac = self.jacobian(points)
        return _keep_length(np.linalg.solve(np.swapaxes(jac, 1, 2), _vectors(normals))[..., 0], normals)

    def normals_to_file(self, points: Any, normals: Any) -> np.ndarray:
        """Normals in the spec's CRS carried back to the file's points (n = J^T n', each keeping
        its length): ``(N, 3) float64``."""
        jac = self.jacobian(points)
        return _keep_length(np.matmul(np.swapaxes(jac, 1, 2), _vectors(normals))[..., 0], normals)

    def bounds_to_spec(self, bounds: Any) -> np.ndarray:
        """A box containing the image in the spec's CRS of a box in the file's: ``(2, 3)`` [lo, hi]
        (see :meth:`bounds_to_file`)."""
        return _image(bounds, self.to_spec)

    def bounds_to_file(self, bounds: Any) -> np.ndarray:
        """A box containing the image in the file's CRS of a box in the spec's: ``(2, 3)`` [lo, hi];
        infinite where the box is, or cannot be converted.

        The transforms are smooth and one-to-one, so the image of a box is bounded by the image
        of its boundary: its four sides are sampled at 64 intervals each, and the box of their
        images widened by 1% of its size on every side (far more than the image of a side
        bends between two samples).
        """
        return _image(bounds, self.to_file)


def _image(bounds: Any, fn: Any) -> np.ndarray:
    b = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
    everywhere = np.array([[-np.inf] * 3, [np.inf] * 3])
    if not np.isfinite(b).all():
        return everywhere
    s = np.linspace(0.0, 1.0, 65)
    x = b[0, 0] + s * (b[1, 0] - b[0, 0])
    y = b[0, 1] + s * (b[1, 1] - b[0, 1])
    xy = np.concatenate(
        [np.column_stack([x, np.full_like(x, b[k, 1])]) for k in (0, 1)]
        + [np.column_stack([np.full_like(y, b[k, 0]), y]) for k in (0, 1)]
    )
    pts = np.concatenate([np.column_stack([xy, np.full(len(xy), z)]) for z in b[:, 2]])
    try:
        q = fn(pts)
    except InputError:  # a side beyond the CRS's area
        return everywhere
    lo, hi = q.min(axis=0), q.max(axis=0)
    pad = 0.01 * (hi - lo) + 1e-9 * np.maximum(np.abs(lo), np.abs(hi))
    return np.stack([lo - pad, hi + pad])


#: Points below which a transform runs on one thread.
_PARALLEL = 1 << 16
#: Points from which a transform is tried as an affine map over their bounds (see _affine).
_AFFINE = 1 << 12
#: Largest difference (metres) between pyproj and the affine map for that map to be used: about
#: the rounding of pyproj's own arithmetic on projected coordinates (1e7 m * 2.2e-16 * a few).
_TOLERANCE = 1e-8


def _metres(crs: FileCrs) -> float:
    """Metres per horizontal unit (a degree of latitude for degrees)."""
    return crs.factors[0] * (6_371_000.0 if crs.geographic else 1.0)


def _affine(tr: Any, p: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The transform over the bounds of ``p``'s x, y as an affine map, (lo, A, q0) with
    ``q = A (p - lo) + q0``, where it is one to ``tol`` (output units), else None.

    Over a tile, a change of units or of projection differs from an affine map by far less than
    the rounding of the coordinates; where it does (longitude/latitude, continents), pyproj
    transforms every point. The map is fitted at the 9 x 9 nodes of a grid over the bounds and
    checked there and at the 8 x 8 cell centres against pyproj (the deviation of a smooth map
    from its affine fit is largest at the corners, edges and centres of the cells).
    """
    x, y = p[:, 0], p[:, 1]
    lo = np.array([np.fmin.reduce(x), np.fmin.reduce(y)])
    hi = np.array([np.fmax.reduce(x), np.fmax.reduce(y)])
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return None
    s = np.linspace(0.0, 1.0, 9)
    c = (s[:-1] + s[1:]) / 2
    gx, gy = np.meshgrid(s, s)
    cx, cy = np.meshgrid(c, c)
    u = np.concatenate([gx.ravel(), cx.ravel()]) * (hi[0] - lo[0])
    v = np.concatenate([gy.ravel(), cy.ravel()]) * (hi[1] - lo[1])
    qx, qy = tr.transform(u + lo[0], v + lo[1], errcheck=False)
    q = np.column_stack([qx, qy])
    if not np.isfinite(q).all():
        return None
    nodes = slice(0, 81)
    m = np.column_stack([u, v, np.ones_like(u)])
    coef, *_ = np.linalg.lstsq(m[nodes], q[nodes] - q[0], rcond=None)
    if np.abs(m @ coef + q[0] - q).max() > tol:
        return None
    return lo, coef[:2].T.copy(), coef[2] + q[0]


def _transform(tr: Any, x: np.ndarray, y: np.ndarray, threads: int | None) -> tuple[np.ndarray, np.ndarray]:
    """``tr.transform`` of whole arrays, in contiguous slices on several threads (pyproj's
    Transformer is thread-safe and releases the GIL)."""
    ox, oy = np.array(x, dtype=np.float64), np.array(y, dtype=np.float64)  # contiguous copies
    n = len(ox)
    if threads is None:
        threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    k = max(1, min(int(threads), n // _PARALLEL))
    if k == 1:
        tr.transform(ox, oy, errcheck=False, inplace=True)
        return ox, oy
    from concurrent.futures import ThreadPoolExecutor

    cuts = np.linspace(0, n, k + 1).astype(np.int64)

    def part(i: int) -> None:
        a, b = int(cuts[i]), int(cuts[i + 1])
        tr.transform(ox[a:b], oy[a:b], errcheck=False, inplace=True)

    with ThreadPoolExecutor(k) as pool:
        list(pool.map(part, range(k)))
    return ox, oy


def _vectors(normals: Any) -> np.ndarray:
    return np.asarray(normals, dtype=np.float64).reshape(-1, 3, 1)


def _keep_length(new: np.ndarray, old: Any) -> np.ndarray:
    o = np.asarray(old, dtype=np.float64)
    n_new, n_old = np.linalg.norm(new, axis=1), np.linalg.norm(o, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(n_new > 0, n_old / n_new, 0.0)
    return new * f[:, None]


def transform(file: FileCrs, spec: Any) -> CrsTransform:
    """The transform from a file's CRS to a spec's.

    Parameters
    ----------
    file : FileCrs
    spec : FileCrs or any pyproj input

    Raises
    ------
    InputError
        What cannot be converted (one line): no transformation between the horizontal CRSs, or
        heights on two different vertical datums.
    """
    pyproj = _pyproj()
    to = spec if isinstance(spec, FileCrs) else parse_crs(spec)
    fh, sh = file.horizontal, to.horizontal
    what = f"{file.label} -> {to.label}"
    if file.crs.is_geocentric or to.crs.is_geocentric:
        if not file.crs.equals(to.crs):
            raise InputError(f"cannot convert {what}: geocentric coordinates (x, y, z from the Earth's centre)")
        return CrsTransform(file, to, None, None, 1.0)
    if file.height_datum and to.height_datum and file.height_datum != to.height_datum:
        raise InputError(
            f"cannot convert heights {what}: different vertical datums ({file.height_datum} and "
            f"{to.height_datum}) need a geoid model; give the spec in the file's vertical CRS or "
            "convert the file's heights first"
        )
    forward = inverse = None
    if not fh.equals(sh, ignore_axis_order=True):
        try:
            forward = pyproj.Transformer.from_crs(fh, sh, always_xy=True)
            inverse = pyproj.Transformer.from_crs(sh, fh, always_xy=True)
        except pyproj.exceptions.ProjError as exc:
            raise InputError(f"cannot convert {what}: {_one_line(exc)}") from None
    z = 1.0 if file.factors[2] == to.factors[2] else file.factors[2] / to.factors[2]
    return CrsTransform(file, to, forward, inverse, float(z))


@dataclass(frozen=True)
class Coordinates:
    """How one file's coordinates meet a spec's (see :func:`coordinates`).

    Attributes
    ----------
    file : FileCrs or None
        The CRS of the file's coordinates (None: unknown, or a record contradicting them).
    spec : FileCrs or None
        The spec's ``"crs"``.
    transform : CrsTransform or None
        From the file's coordinates to the spec's; None: they are used as they are.
    report : str or None
        What a report line says: the CRS used and where it comes from.
    """

    file: FileCrs | None
    spec: FileCrs | None
    transform: CrsTransform | None
    report: str | None


def coordinates(path: str | os.PathLike, spec: Any = None, given: Any = None) -> Coordinates:
    """How a file's coordinates meet a spec's, warning (one line) where the file's CRS record
    contradicts its coordinates or the file has none.

    Parameters
    ----------
    path : str or os.PathLike
        The file (its CRS is read from a LAS/LAZ/COPC header).
    spec : FileCrs, any pyproj input or None
        The spec's ``"crs"``.
    given : FileCrs, any pyproj input or None
        ``--crs``: the CRS of the file's coordinates, overriding what the file records.

    Raises
    ------
    InputError
        A file in longitude/latitude with a spec without ``"crs"``; what cannot be converted.
    SpecError
        ``--crs`` that is not a CRS.
    """
    import warnings

    from .errors import MetadeformWarning

    p = os.fspath(path)
    to = None if spec is None else spec if isinstance(spec, FileCrs) else parse_crs(spec)
    fc = None if given is None else given if isinstance(given, FileCrs) else parse_crs(given, "--crs", "--crs")
    try:
        header = _header(p)
    except FormatError:  # the file's reader says what is wrong with it, in its own words
        return Coordinates(fc, to, None, None)
    if fc is None and header is not None:
        try:
            fc = _recorded(header, p)
        except FormatError as exc:
            if to is not None:
                raise FormatError(f"{exc}; pass --crs with the CRS of its coordinates") from None
            warnings.warn(f"{exc}; taken in the file's own coordinates", MetadeformWarning, stacklevel=2)
    if fc is not None:
        w = None if header is None else fc.warning(_bounds(header))
        if w is not None:
            warnings.warn(f"{p}: {w}", MetadeformWarning, stacklevel=2)
            ignored = f"{fc.label} from {fc.origin}, ignored (the coordinates are not degrees)"
            return Coordinates(None, to, None, ignored)
    if to is None:
        if fc is not None and fc.geographic:
            raise InputError(
                f"{p}: its coordinates are longitude/latitude in degrees ({fc.label}, from {fc.origin}), which the "
                'spec\'s radii and offsets would be too; add "crs" to the spec (the projected CRS they are in, e.g. '
                '"EPSG:32615") or reproject the file'
            )
        return Coordinates(fc, None, None, None if fc is None else f"{fc.label} from {fc.origin}")
    if fc is None:
        warnings.warn(
            f"{p}: records no CRS; its coordinates are taken to be in the spec's ({to.label}); pass --crs if "
            "they are not",
            MetadeformWarning,
            stacklevel=2,
        )
        return Coordinates(None, to, None, f"{to.label} (the spec's; the file records none)")
    try:
        t = transform(fc, to)
    except InputError as exc:
        raise InputError(f"{p}: {exc}") from None
    if t.identity:
        return Coordinates(fc, to, None, f"{fc.label} from {fc.origin} (the spec's)")
    return Coordinates(fc, to, t, f"{fc.label} from {fc.origin} -> {to.label} (the spec's)")
