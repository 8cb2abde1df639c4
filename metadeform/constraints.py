"""Constraint kinds: one small frozen class per kind (its fields, its checks, its packing).

Every kind takes the common fields ``radius`` (influence radius R > 0, world units), ``offset``
(the displacement dD of the constraint, world units), ``potential`` (default ``"wyvill"``) and
``plateau`` (R_U, 0 <= R_U < R, world units). Point, segment and polyline constraints also take a
``metric``. The distance r(P, C) of each kind is computed exactly by the C++ core
(``metadeform/_core/src/kinds/<kind>.h``); geometric degeneracy (a zero-length segment, collinear
polygon vertices, ...) is reported by it as a :class:`~metadeform.errors.SpecError` naming the
constraint.

Spec keys are the field names; ``Kind.from_dict(d, path)`` reads one spec entry and
``to_dict()`` writes it back.
"""

from __future__ import annotations

import contextlib
import contextvars
import difflib
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ._arrays import as_matrix3, as_rows, as_scalar, as_vec3, fmt
from .errors import SpecError
from .metrics import EUCLIDEAN, parse_metric
from .potentials import parse_potential

__all__ = [
    "Constraint", "Point", "Segment", "Polyline", "Bezier", "Polygon", "Triangle", "Sphere", "Box",
    "Capsule", "KINDS", "register",
]

#: Kind name -> class. Filled by :func:`register`.
KINDS: dict[str, type[Constraint]] = {}

# The path that error messages name; "Point" etc. in the API, "constraints[2]" in a spec.
_PATH: contextvars.ContextVar[str | None] = contextvars.ContextVar("metadeform_path", default=None)


@contextlib.contextmanager
def spec_path(path: str):
    """Name ``path`` (e.g. ``"constraints[2]"``) in the errors of constraints built inside."""
    token = _PATH.set(path)
    try:
        yield
    finally:
        _PATH.reset(token)


# The directory that relative file paths of constraints (mesh, points, vdb) are resolved against:
# the spec file's directory while a spec file is parsed, else the current directory.
_BASE_DIR: contextvars.ContextVar[str | None] = contextvars.ContextVar("metadeform_base_dir", default=None)


@contextlib.contextmanager
def spec_base_dir(directory: str | None):
    """Resolve relative file paths of constraints built inside against ``directory``."""
    token = _BASE_DIR.set(directory)
    try:
        yield
    finally:
        _BASE_DIR.reset(token)


def spec_base_dir_now() -> str | None:
    """The directory relative constraint paths are resolved against (None: the current one)."""
    return _BASE_DIR.get()


def register(cls):
    """Class decorator: make a constraint kind known to specs by its ``kind`` name."""
    KINDS[cls.kind] = cls
    return cls


_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)


@dataclass(frozen=True, kw_only=True, eq=False)
class Constraint:
    """Base class of every constraint kind (not used directly).

    Parameters
    ----------
    radius : float
        Influence radius R, world units; points farther than R from the constraint do not move.
    offset : (3,) array_like
        Offset dD, world units: points on the constraint move by exactly dD.
    potential : str or dict or Potential, default "wyvill"
        See :mod:`metadeform.potentials`.
    plateau : float, default 0
        Plateau radius R_U, world units, 0 <= R_U < R: points within R_U move by dD.
    """

    kind: ClassVar[str] = ""
    supports_metric: ClassVar[bool] = False
    #: Geometry fields of the kind, in spec order (the common fields follow).
    geometry: ClassVar[tuple[str, ...]] = ()

    radius: float | None = None
    offset: Any = None
    potential: Any = "wyvill"
    plateau: float = 0.0
    metric: Any = "euclidean"

    # -- construction and checks ------------------------------------------------------------
    @property
    def _path(self) -> str:
        return _PATH.get() or type(self).__name__

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)

    def __post_init__(self):
        p = self._path
        self._check_geometry(p)
        if self.offset is None:
            raise SpecError(f"{p}.offset: is required")
        self._set("offset", as_vec3(self.offset, f"{p}.offset"))
        self._set("potential", parse_potential(self.potential, f"{p}.potential"))
        self._set("metric", parse_metric(self.metric, f"{p}.metric"))
        if not self.supports_metric and self.metric != EUCLIDEAN:
            kinds = ", ".join(k for k, c in KINDS.items() if c.supports_metric)
            raise SpecError(f"{p}.metric: kind '{self.kind}' supports only the euclidean metric "
                            f"(metrics are available for {kinds})")
        self._check_radius(p)

    def _check_radius(self, p: str) -> None:
        if self.radius is None:
            raise SpecError(f"{p}.radius: is required")
        self._set("radius", as_scalar(self.radius, f"{p}.radius", gt=0.0))
        self._set("plateau", as_scalar(self.plateau, f"{p}.plateau", ge=0.0))
        if not self.plateau < self.radius:
            raise SpecError(f"{p}.plateau: must be < radius ({fmt(self.radius)}), got {fmt(self.plateau)}")

    def _check_geometry(self, p: str) -> None:  # overridden by each kind
        pass

    # -- core interface --------------------------------------------------------------------------
    def _params(self) -> list[float]:
        """The kind's geometry packed for the core, see ``kinds/<kind>.h``."""
        return np.concatenate([np.ravel(getattr(self, f)) for f in self.geometry]).tolist()

    def _profile_radius(self) -> float:
        return self.radius

    #: True for a kind evaluated outside the core (it then implements _external_displacement and
    #: _external_jacobian, vectorized over the points).
    @property
    def external(self) -> bool:
        return False

    def _external_displacement(self, points: np.ndarray) -> np.ndarray:  # (N, 3)
        raise NotImplementedError

    def _external_jacobian(self, points: np.ndarray) -> np.ndarray:  # (N, 3, 3): dD grad f^T
        raise NotImplementedError

    def _external_bounds(self) -> np.ndarray:  # (2, 3) influence bounds [lo, hi]
        raise NotImplementedError

    def _add_to(self, evaluator, path: str) -> None:
        """Add this constraint to a core ``Evaluator``; core errors are prefixed with ``path``."""
        pot_id, coeffs = self.potential._core()
        met_id, met_param = self.metric._core()
        try:
            evaluator.add(self.kind, self._params(), float(self._profile_radius()), float(self.plateau),
                          self.offset.tolist(), pot_id, coeffs, met_id, float(met_param))
        except SpecError as exc:
            msg = str(exc)
            msg = msg[len(self.kind) + 2:] if msg.startswith(self.kind + ": ") else msg
            raise SpecError(f"{path} ({self.kind}): {msg}") from None

    def max_slope(self) -> float:
        """Largest |grad f| of this constraint's potential field, per world unit."""
        return self.potential.max_slope() * self.metric.max_gradient() / (self.radius - self.plateau)

    # -- spec round trip ----------------------------------------------------------------------
    @classmethod
    def spec_keys(cls) -> tuple[str, ...]:
        keys = ("kind",) + cls.geometry + ("radius", "offset", "potential", "plateau")
        return keys + (("metric",) if cls.supports_metric else ()) + cls._extra_keys()

    @classmethod
    def _extra_keys(cls) -> tuple[str, ...]:
        return ()

    @classmethod
    def from_dict(cls, d: dict, path: str) -> Constraint:
        """Build a constraint from one spec entry; errors name ``path`` and the key."""
        allowed = cls.spec_keys()
        for key in d:
            if key == "metric" and not cls.supports_metric:
                kinds = ", ".join(k for k, c in KINDS.items() if c.supports_metric)
                raise SpecError(f"{path}.metric: kind '{cls.kind}' supports only the euclidean metric "
                                f"(metrics are available for {kinds})")
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise SpecError(f"{path}: unknown key '{key}' for kind '{cls.kind}'{hint}; "
                                f"allowed: {', '.join(allowed)}")
        for key in cls.geometry:
            if key not in d and cls._required(key):
                raise SpecError(f"{path}.{key}: is required for kind '{cls.kind}'")
        kwargs = {k: v for k, v in d.items() if k != "kind"}
        with spec_path(path):
            return cls(**kwargs)

    @classmethod
    def _required(cls, key: str) -> bool:
        return True

    def to_dict(self) -> dict:
        """The spec entry of this constraint (plain lists and numbers)."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in self.geometry + self._extra_keys():
            v = getattr(self, f)
            if v is not None:
                out[f] = v.tolist() if isinstance(v, np.ndarray) else v
        if self.radius is not None:
            out["radius"] = self.radius
        out["offset"] = self.offset.tolist()
        out["potential"] = self.potential.to_spec()
        out["plateau"] = self.plateau
        if self.supports_metric:
            out["metric"] = self.metric.to_spec()
        return out

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items() if k != "kind")
        return f"{type(self).__name__}({items})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.to_dict() == other.to_dict()

    __hash__ = None  # numpy fields


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Point(Constraint):
    """Point constraint: r = ||P - center|| in the metric.

    Anisotropic form (paper section 2): give ``radii`` (Rx, Ry, Rz) instead of ``radius``, and
    optionally a ``rotation`` whose columns are the axes of the radii in world coordinates; then
    t = ||rotation^T (P - center) / radii|| and the potential is applied to t directly, so the
    ``plateau`` is a fraction of it (0 <= plateau < 1, dimensionless).

    Parameters
    ----------
    center : (3,) array_like
        World units.
    radii : (3,) array_like, optional
        Per-axis influence radii, world units, each > 0.
    rotation : (3, 3) array_like, optional
        Rotation of the radii's frame (only with ``radii``); identity by default.
    """

    kind: ClassVar[str] = "point"
    supports_metric: ClassVar[bool] = True
    geometry: ClassVar[tuple[str, ...]] = ("center",)
    center: Any = None
    radii: Any = None
    rotation: Any = None

    @classmethod
    def _extra_keys(cls):
        return ("radii", "rotation")

    def _check_geometry(self, p):
        if self.center is None:
            raise SpecError(f"{p}.center: is required")
        self._set("center", as_vec3(self.center, f"{p}.center"))
        if self.radii is not None:
            radii = as_vec3(self.radii, f"{p}.radii")
            if not (radii > 0).all():
                raise SpecError(f"{p}.radii: each must be > 0, got {fmt(radii)}")
            self._set("radii", radii)
            self._set("rotation", _IDENTITY if self.rotation is None else as_matrix3(self.rotation, f"{p}.rotation"))
        elif self.rotation is not None:
            raise SpecError(f"{p}.rotation: only allowed with 'radii' (anisotropic point)")

    def _check_radius(self, p):
        if self.radii is None:
            return super()._check_radius(p)
        if self.radius is not None:
            raise SpecError(f"{p}: give either 'radius' or 'radii', not both")
        self._set("plateau", as_scalar(self.plateau, f"{p}.plateau", ge=0.0, lt=1.0))

    def _params(self):
        if self.radii is None:
            return self.center.tolist()
        return self.center.tolist() + self.radii.tolist() + self.rotation.ravel().tolist()

    def _profile_radius(self):
        return 1.0 if self.radii is not None else self.radius

    def max_slope(self):
        if self.radii is None:
            return super().max_slope()
        return (self.potential.max_slope() * self.metric.max_gradient()
                / ((1.0 - self.plateau) * float(self.radii.min())))

    @classmethod
    def _required(cls, key):
        return key == "center"


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Segment(Constraint):
    """Line segment constraint (paper eq. 4): r = distance to the segment [start, end].

    Parameters
    ----------
    start, end : (3,) array_like
        End points, world units; they must differ.
    """

    kind: ClassVar[str] = "segment"
    supports_metric: ClassVar[bool] = True
    geometry: ClassVar[tuple[str, ...]] = ("start", "end")
    start: Any = None
    end: Any = None

    def _check_geometry(self, p):
        for f in self.geometry:
            if getattr(self, f) is None:
                raise SpecError(f"{p}.{f}: is required")
            self._set(f, as_vec3(getattr(self, f), f"{p}.{f}"))


class _RowsConstraint(Constraint):
    """A kind whose geometry is one (M, 3) array of points."""

    min_rows: ClassVar[int] = 2
    max_rows: ClassVar[int | None] = None

    def _check_geometry(self, p):
        (f,) = self.geometry
        value = getattr(self, f)
        if value is None:
            raise SpecError(f"{p}.{f}: is required")
        rows = as_rows(value, f"{p}.{f}", self.min_rows)
        if self.max_rows is not None and rows.shape[0] > self.max_rows:
            raise SpecError(f"{p}.{f}: expected {self.max_rows} points, got {rows.shape[0]}")
        self._set(f, rows)


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Polyline(_RowsConstraint):
    """Polyline constraint: r = distance to the nearest of its segments.

    Parameters
    ----------
    points : (M, 3) array_like
        M >= 2 vertices, world units; consecutive vertices must differ.
    """

    kind: ClassVar[str] = "polyline"
    supports_metric: ClassVar[bool] = True
    geometry: ClassVar[tuple[str, ...]] = ("points",)
    points: Any = None


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Bezier(_RowsConstraint):
    """Bezier curve constraint of degree n = M - 1 >= 1 (at most 31).

    The distance is exact: the nearest point is an end point or a root of
    (P - B(u)) . B'(u) = 0, found by Bernstein subdivision (no sampling).

    Parameters
    ----------
    control_points : (M, 3) array_like
        M >= 2 control points, world units, not all equal.
    """

    kind: ClassVar[str] = "bezier"
    geometry: ClassVar[tuple[str, ...]] = ("control_points",)
    max_rows: ClassVar[int] = 32
    control_points: Any = None


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Polygon(_RowsConstraint):
    """Planar polygon constraint, convex or not (filled; even-odd rule).

    r is the distance to the plane where the foot of the perpendicular falls inside the polygon,
    else the distance to its boundary (ERRATA 2).

    Parameters
    ----------
    vertices : (M, 3) array_like
        M >= 3 coplanar vertices, world units, not all collinear.
    """

    kind: ClassVar[str] = "polygon"
    geometry: ClassVar[tuple[str, ...]] = ("vertices",)
    min_rows: ClassVar[int] = 3
    vertices: Any = None


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Triangle(_RowsConstraint):
    """Triangle constraint: r = distance to the filled triangle.

    Parameters
    ----------
    vertices : (3, 3) array_like
        The three vertices, world units, not collinear.
    """

    kind: ClassVar[str] = "triangle"
    geometry: ClassVar[tuple[str, ...]] = ("vertices",)
    min_rows: ClassVar[int] = 3
    max_rows: ClassVar[int] = 3
    vertices: Any = None


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Sphere(Constraint):
    """Sphere volume constraint (paper section 1): r = 0 inside, |P - center| - sphere_radius outside.

    Parameters
    ----------
    center : (3,) array_like
        World units.
    sphere_radius : float
        Radius of the solid sphere, world units, >= 0 (not the influence radius).
    """

    kind: ClassVar[str] = "sphere"
    geometry: ClassVar[tuple[str, ...]] = ("center", "sphere_radius")
    center: Any = None
    sphere_radius: Any = None

    def _check_geometry(self, p):
        if self.center is None or self.sphere_radius is None:
            raise SpecError(f"{p}.{'center' if self.center is None else 'sphere_radius'}: is required")
        self._set("center", as_vec3(self.center, f"{p}.center"))
        self._set("sphere_radius", as_scalar(self.sphere_radius, f"{p}.sphere_radius", ge=0.0))


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Box(Constraint):
    """Oriented box volume constraint: r = 0 inside, else the distance to the box.

    Parameters
    ----------
    center : (3,) array_like
        World units.
    half_extents : (3,) array_like
        Half sizes along the box's axes, world units, each >= 0.
    rotation : (3, 3) array_like, optional
        Its columns are the box's axes in world coordinates; identity by default.
    """

    kind: ClassVar[str] = "box"
    geometry: ClassVar[tuple[str, ...]] = ("center", "half_extents", "rotation")
    center: Any = None
    half_extents: Any = None
    rotation: Any = None

    @classmethod
    def _required(cls, key):
        return key != "rotation"

    def _check_geometry(self, p):
        for f in ("center", "half_extents"):
            if getattr(self, f) is None:
                raise SpecError(f"{p}.{f}: is required")
            self._set(f, as_vec3(getattr(self, f), f"{p}.{f}"))
        if not (self.half_extents >= 0).all():
            raise SpecError(f"{p}.half_extents: each must be >= 0, got {fmt(self.half_extents)}")
        self._set("rotation", _IDENTITY if self.rotation is None else as_matrix3(self.rotation, f"{p}.rotation"))


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Capsule(Constraint):
    """Capsule volume constraint: the points within ``capsule_radius`` of the segment [start, end].

    Parameters
    ----------
    start, end : (3,) array_like
        Axis end points, world units; they must differ.
    capsule_radius : float
        Radius of the solid capsule, world units, >= 0.
    """

    kind: ClassVar[str] = "capsule"
    geometry: ClassVar[tuple[str, ...]] = ("start", "end", "capsule_radius")
    start: Any = None
    end: Any = None
    capsule_radius: Any = None

    def _check_geometry(self, p):
        for f in ("start", "end"):
            if getattr(self, f) is None:
                raise SpecError(f"{p}.{f}: is required")
            self._set(f, as_vec3(getattr(self, f), f"{p}.{f}"))
        if self.capsule_radius is None:
            raise SpecError(f"{p}.capsule_radius: is required")
        self._set("capsule_radius", as_scalar(self.capsule_radius, f"{p}.capsule_radius", ge=0.0))
