"""Constraint kinds backed by an OpenVDB distance grid: any triangle mesh (``mesh``), any point set
(``points``) and any level set made elsewhere (``vdb``).

The distance from a point to an arbitrary shape is baked once into a narrow-band grid
(:mod:`metadeform.vdb`) and sampled per point by the core (trilinear interpolation). Paths in a
spec are resolved against the spec file's directory. Radii and voxel sizes are world units.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .._arrays import as_faces, as_points64, fmt
from ..errors import FormatError, InputError, SpecError
from ..io._regular import check_regular
from ..io.shapes import load_mesh
from ..vdb.bake import bake_mesh, bake_mesh_file, bake_points, bake_points_file
from ..vdb.files import read_grid
from ..vdb.grid import Grid
from . import Constraint, register, spec_base_dir_now
from .exact import ExactMeshDistance

__all__ = ["Mesh", "Points", "Vdb", "GRID_KINDS"]

#: The kinds of this module (those ``metadeform bake`` bakes are ``mesh`` and ``points``).
GRID_KINDS = ("mesh", "points", "vdb")


@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class _GridConstraint(Constraint):
    """Common part of the grid kinds: a file path resolved against the spec, a voxel size, and
    the grid, baked (or read) once."""

    _fields_: ClassVar[tuple[str, ...]] = ()
    path: str | os.PathLike | None = None
    voxel_size: float | None = None

    def _make_grid(self) -> Grid:  # each kind
        raise NotImplementedError

    @classmethod
    def _required(cls, key: str) -> bool:
        return False

    @classmethod
    def _extra_keys(cls) -> tuple[str, ...]:
        return cls._fields_

    def _resolve(self, p: str) -> str:
        if self.path is None:  # pragma: no cover - only called for path constraints
            raise SpecError(f"{p}.path: is required")
        f = os.fspath(self.path)
        base = getattr(self, "_base", None)
        return f if os.path.isabs(f) or not base else os.path.join(base, f)

    def _check_geometry(self, p: str) -> None:
        self._set("_base", spec_base_dir_now())
        if getattr(self, "voxel_size", None) is not None:
            v = self.voxel_size
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v > 0):
                raise SpecError(f"{p}.voxel_size: must be > 0, got {fmt(v)}")
            self._set("voxel_size", float(v))

    def grid(self, _path: str | None = None) -> Grid:
        """The baked (or read) grid of this constraint; baked once per process."""
        g = self.__dict__.get("_grid")
        if g is None:
            p = _path or self._path
            try:
                g = self._make_grid()
            except (InputError, SpecError) as exc:
                raise SpecError(f"{p}: {exc}") from None
            except FormatError as exc:
                raise FormatError(f"{p}: {exc}") from None
            self._set("_grid", g)
        return g

    def _add_to(self, evaluator, path: str) -> None:
        g = self.grid(f"{path} ({self.kind})")
        pot_id, coeffs = self.potential._core()
        evaluator.add_grid(g.handle, self._radius(), float(self.plateau), self.offset.tolist(), pot_id, coeffs)

    def to_dict(self) -> dict:
        d = super().to_dict()
        return {k: v for k, v in d.items() if not k.startswith("_")}


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Mesh(_GridConstraint):
    """Any triangle mesh as a constraint, through a baked distance grid.

    Parameters
    ----------
    path : str, optional
        Mesh file (anything Open3D or pymeshlab reads); relative to the spec's directory.
    vertices : (V, 3) array_like, optional
        Instead of ``path``: vertex positions, world units.
    faces : (F, 3) array_like of int, optional
        With ``vertices``: triangles.
    mode : {"surface", "volume"}, default "surface"
        ``"surface"``: r = distance to the triangles. ``"volume"``: r = 0 inside the (closed)
        mesh, the distance to it outside.
    voxel_size : float, optional
        World units; default :func:`~metadeform.vdb.default_voxel_size` (from the radius and the mesh size).
        Not used with ``exact=True``.
    exact : bool, default False
        Exact distances by Open3D's ``RaycastingScene`` (``compute_distance``, or
        ``compute_signed_distance`` in volume mode; float32 geometry) instead of a baked grid:
        nothing is baked, and the constraint is evaluated in vectorized numpy outside the core
        (slower per point than the grid, see ``metadeform bench``). Needs open3d.
    radius, offset, potential, plateau
        As for every kind.
    """

    kind: ClassVar[str] = "mesh"
    geometry: ClassVar[tuple[str, ...]] = ()
    _fields_: ClassVar[tuple[str, ...]] = ("path", "vertices", "faces", "mode", "voxel_size", "exact")
    vertices: Any = None
    faces: Any = None
    mode: str = "surface"
    exact: Any = False

    def _check_geometry(self, p: str) -> None:
        super()._check_geometry(p)
        if not isinstance(self.exact, (bool, np.bool_)):
            raise SpecError(f"{p}.exact: expected true or false, got {fmt(self.exact)}")
        self._set("exact", bool(self.exact))
        if self.mode not in ("surface", "volume"):
            raise SpecError(f"{p}.mode: must be 'surface' or 'volume', got {fmt(self.mode)}")
        if (self.path is None) == (self.vertices is None):
            raise SpecError(f"{p}: give either path or vertices and faces")
        if self.vertices is not None:
            if self.faces is None:
                raise SpecError(f"{p}.faces: is required with vertices")
            try:
                self._set("vertices", as_points64(self.vertices, f"{p}.vertices"))
                self._set("faces", as_faces(self.faces))
            except InputError as exc:
                raise SpecError(str(exc)) from None
        elif not isinstance(self.path, (str, os.PathLike)):
            raise SpecError(f"{p}.path: expected a file path, got {fmt(self.path)}")
        if self.exact:
            self._set("_spec_path", p)
            if self.path is not None:
                try:
                    check_regular(self._resolve(p))  # missing, a directory, a FIFO
                except FormatError as exc:
                    raise FormatError(f"{p}: {exc}") from None

    def _make_grid(self) -> Grid:
        if self.vertices is not None:
            return bake_mesh(
                self.vertices, self.faces, radius=self._radius(), mode=self.mode, voxel_size=self.voxel_size
            )
        return bake_mesh_file(
            self._resolve(self._path), radius=self._radius(), mode=self.mode, voxel_size=self.voxel_size
        )

    def to_dict(self) -> dict:
        d = super().to_dict()
        if not d.get("exact"):
            d.pop("exact", None)
        return d

    # -- exact distances (constraints/exact.py), evaluated outside the core ----------------------
    @property
    def external(self) -> bool:
        """True with ``exact=True``: the deformer evaluates this constraint through
        :meth:`_external_displacement` and :meth:`_external_jacobian` (nothing is baked)."""
        return bool(self.exact)

    def _exact(self) -> ExactMeshDistance:
        """The exact distance field, built once, on first use."""
        field = self.__dict__.get("_exact_field")
        if field is None:
            p = self.__dict__.get("_spec_path") or self._path
            try:
                V, F = (self.vertices, self.faces) if self.vertices is not None else load_mesh(self._resolve(p))
                field = ExactMeshDistance(V, F, mode=self.mode, radius=self._radius())
            except InputError as exc:
                raise SpecError(f"{p}: {exc}") from None
            except FormatError as exc:
                raise FormatError(f"{p}: {exc}") from None
            self._set("_exact_field", field)
        return field

    def _external_bounds(self) -> np.ndarray:
        """(2, 3) influence bounds [lo, hi], world units."""
        return self._exact().bounds

    def _external_displacement(self, points: np.ndarray) -> np.ndarray:
        """Displacement offset * f(r) of each point, (N, 3) float64 ndarray, world units."""
        return self._exact().displacement(points, self)

    def _external_jacobian(self, points: np.ndarray) -> np.ndarray:
        """This constraint's term offset grad f^T of the Jacobian, (N, 3, 3) float64 ndarray."""
        return self._exact().jacobian(points, self)


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Points(_GridConstraint):
    """A point set (e.g. a scan fragment) as a constraint: r = distance to the nearest point.

    Parameters
    ----------
    points : (N, 3) array_like, optional
        The points, world units.
    path : str, optional
        Instead of ``points``: a point file (.npy, .xyz, .ply, .pcd, ...), see :func:`~metadeform.io.load_points`.
    voxel_size : float, optional
        World units; default :func:`~metadeform.vdb.default_voxel_size`.
    radius, offset, potential, plateau
        As for every kind.
    """

    kind: ClassVar[str] = "points"
    geometry: ClassVar[tuple[str, ...]] = ()
    _fields_: ClassVar[tuple[str, ...]] = ("path", "points", "voxel_size")
    points: Any = None

    def _check_geometry(self, p: str) -> None:
        super()._check_geometry(p)
        if (self.path is None) == (self.points is None):
            raise SpecError(f"{p}: give either path or points")
        if self.points is not None:
            try:
                self._set("points", as_points64(self.points, f"{p}.points"))
            except InputError as exc:
                raise SpecError(str(exc)) from None

    def _make_grid(self) -> Grid:
        if self.points is not None:
            return bake_points(self.points, radius=self._radius(), voxel_size=self.voxel_size)
        return bake_points_file(self._resolve(self._path), radius=self._radius(), voxel_size=self.voxel_size)


@register
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Vdb(_GridConstraint):
    """A level set made elsewhere (Houdini, Blender, OpenVDB tools, ``metadeform bake``) as a
    constraint. Foreign level sets are volume constraints (r = 0 inside); grids baked by
    metadeform keep their mode.

    Parameters
    ----------
    path : str
        The .vdb file; relative to the spec's directory.
    grid : str, optional
        Grid name; the file's only grid by default.
    radius, offset, potential, plateau
        As for every kind.
    """

    kind: ClassVar[str] = "vdb"
    geometry: ClassVar[tuple[str, ...]] = ()
    _fields_: ClassVar[tuple[str, ...]] = ("path", "grid")
    grid_name: Any = field(default=None)

    def __init__(
        self, *, path=None, grid=None, radius=None, offset=None, potential="wyvill", plateau=0.0, metric="euclidean"
    ):
        for k, v in (
            ("path", path),
            ("grid_name", grid),
            ("radius", radius),
            ("offset", offset),
            ("potential", potential),
            ("plateau", plateau),
            ("metric", metric),
        ):
            object.__setattr__(self, k, v)
        self.__post_init__()

    def _check_geometry(self, p: str) -> None:
        super()._check_geometry(p)
        if not isinstance(self.path, (str, os.PathLike)):
            raise SpecError(f"{p}.path: expected a .vdb file path, got {fmt(self.path)}")
        if self.grid_name is not None and not isinstance(self.grid_name, str):
            raise SpecError(f"{p}.grid: expected a grid name, got {fmt(self.grid_name)}")

    def _make_grid(self) -> Grid:
        return read_grid(self._resolve(self._path), self.grid_name, radius=self.radius)

    def to_dict(self) -> dict:
        d = super().to_dict()
        d.pop("grid_name", None)
        d["grid"] = self.grid_name
        if d["grid"] is None:
            del d["grid"]
        return d
