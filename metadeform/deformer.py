"""The deformer (paper eq. 3): Deform(P) = P + sum_i dD_i f(r(P, C_i), R_i).

Evaluated by the C++ core in one parallel pass over the points, with the GIL released; each point
looks only at the constraints whose influence bounds contain it (a uniform grid over the bounds
when there are many constraints).

With a global base B(P) = A P + t (a spec's ``"base"``, docs/paper.md section 11.8) the warp is
Deform(P) = B(P) + sum_i dD_i f(r(P, C_i), R_i), the local terms evaluated at the original P and
the affine part applied over whole arrays in numpy; its Jacobian is A + sum_i dD_i grad f_i^T.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _core
from ._arrays import as_out, as_points, as_weights
from .constraints import Constraint
from .errors import InputError, MetadeformWarning
from .mask import Mask, parse_mask
from .spec import load_spec, parse_constraints, spec_base, spec_dir
from .transform import parse_base

__all__ = ["Deformer", "CheckReport", "FoldWarning", "as_deformer", "as_constraints"]


class FoldWarning(MetadeformWarning):
    """A constraint is strong enough (|dD| times the potential's largest slope reaches the
    potential's width) that the deformation can fold space (det J <= 0)."""


@dataclass(frozen=True)
class CheckReport:
    """Result of :meth:`Deformer.check`.

    Attributes
    ----------
    min_det : float
        Smallest det J over the points (1.0 for no points).
    folded : (M,) int64 ndarray
        Indices of the points where det J <= 0 (the map folds there).
    """

    min_det: float
    folded: np.ndarray

    @property
    def ok(self) -> bool:
        """True when the map is locally invertible at every point (det J > 0)."""
        return self.folded.size == 0


#: Points per block of the base's affine part (:meth:`Deformer._run_base`).
_BLOCK = 1 << 15


def _report(det: np.ndarray) -> CheckReport:
    """The fold check of det J at each point, an ``(N,) float64 ndarray``."""
    return CheckReport(float(det.min()) if det.size else 1.0, np.flatnonzero(det <= 0))


def _threads(value: Any) -> int:
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"threads: expected None (all cores) or an integer >= 1, got {value!r}")
    return int(value)


class Deformer:
    """A constrained deformation of space by generalized metaballs.

    Parameters
    ----------
    constraints : iterable of Constraint
        Constraint objects (:class:`~metadeform.Point`, :class:`~metadeform.Segment`, ...).
    threads : int, optional
        Number of worker threads; all cores by default.
    mask : dict or Mask, optional
        The spec's ``mask`` (:mod:`metadeform.mask`): which points of a file
        :func:`metadeform.process.deform_file` and ``batch`` deform; the array methods take
        ``weights`` instead.
    precision : {"float64", "float32"}
        The arithmetic on float32 points: float64 by default; "float32" lets the vectorized block
        kernel (up to 16 euclidean point or segment constraints, isotropic) compute in float32,
        twice the lanes. Measured on a million
        points in the unit cube: every coordinate within 2 ulp of the float64 result in ulp of
        the cloud's largest coordinate, and 99.99% within 2 ulp of their own (coordinates near
        0 at the edge of a constraint's reach, where f is small and its float32 value
        inexact, differ by more ulp of their own). Other
        constraints, and float64 points, always use float64.
    base : (4, 4) array_like or dict, optional
        The global affine part B(P) = A P + t of the warp (a spec's ``"base"``: a 4x4 matrix
        ``[[A, t], [0, 0, 0, 1]]`` or its spec value, :func:`metadeform.transform.parse_base`):
        every point moves to B(P) plus the constraints' displacement at P. An identity base is no
        base (the same results bit for bit).

    Examples
    --------
    >>> import numpy as np, metadeform as md
    >>> d = md.Deformer([md.Point(center=[0, 0, 0], radius=1.0, offset=[0, 0, 0.5])])
    >>> d(np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    array([[0. , 0. , 0.5],
           [2. , 0. , 0. ]])
    """

    def __init__(
        self,
        constraints: Iterable[Constraint],
        threads: int | None = None,
        mask: Any = None,
        precision: str = "float64",
        base: Any = None,
    ):
        if isinstance(constraints, Constraint):
            constraints = [constraints]
        try:
            items = tuple(constraints)
        except TypeError:
            raise InputError(
                f"constraints: expected a list of constraint objects, got {type(constraints).__name__}"
            ) from None
        for i, c in enumerate(items):
            if not isinstance(c, Constraint):
                raise InputError(
                    f"constraints[{i}]: expected a constraint object (metadeform.Point, ...), got {type(c).__name__}"
                )
        self._threads = _threads(threads)
        if precision not in ("float64", "float32"):
            raise InputError(f"precision: expected 'float64' or 'float32', got {precision!r}")
        self._f32 = precision == "float32"
        self._constraints = items
        self._ev = _core.Evaluator()
        # Constraints the core evaluates go into the evaluator; the others (an "external" distance
        # from another library, e.g. an exact mesh distance by Open3D, or a transform constraint,
        # metadeform.transform) add their own vectorized terms in _run and jacobian.
        self._external = tuple(c for c in items if c.outside_core)
        for i, c in enumerate(items):
            if not c.outside_core:
                c._add_to(self._ev, f"constraints[{i}]")
        self._mask = parse_mask(mask)
        M = parse_base(base, "base")
        #: the base's 4x4 matrix, None without one or for the identity (then nothing is added)
        self._base = None if M is None or np.array_equal(M, np.eye(4)) else M
        if self._base is not None and np.linalg.det(self._base[:3, :3]) < 0:
            warnings.warn(
                "base: the linear part has a negative determinant (a mirror): det J <= 0 wherever the "
                "constraints do not turn it back, and Deformer.check reports those points as folded",
                FoldWarning,
                stacklevel=2,
            )
        for i, c in enumerate(items):
            with np.errstate(over="ignore"):  # an offset near the float64 limit: the slope is inf
                slope = c.max_slope() * c._reach()
            if slope >= 1.0:
                warnings.warn(
                    f"constraints[{i}] ({c.kind}): {'|T(P) - P|' if c.transform is not None else '|offset|'} "
                    f"x max slope of the potential = {slope:.3g} >= 1: "
                    "the deformation can fold space (det J <= 0); use a larger radius or a smaller offset, "
                    "and see Deformer.check",
                    FoldWarning,
                    stacklevel=2,
                )

    @classmethod
    def from_spec(cls, spec: dict | str | os.PathLike, threads: int | None = None) -> Deformer:
        """Build a deformer from a spec dict or a ``.json`` / ``.toml`` spec file.

        Parameters
        ----------
        spec : dict or path
            See :mod:`metadeform.spec` for the format. A spec with keyed (animated) values is
            checked at every key time and built at its first one, t0; pick another time with
            :func:`metadeform.spec.spec_at`.
        threads : int, optional
            Number of worker threads; all cores by default.
        """
        doc = load_spec(spec)
        constraints = parse_constraints(doc, base_dir=spec_dir(spec))
        return cls(constraints, threads=threads, mask=doc.get("mask"), base=spec_base(doc))

    # -- properties ------------------------------------------------------------------------------
    @property
    def constraints(self) -> tuple[Constraint, ...]:
        """The constraints, in order."""
        return self._constraints

    @property
    def mask(self) -> Mask | None:
        """The spec's mask: which points of a file are deformed (None: all)."""
        return self._mask

    @property
    def base(self) -> np.ndarray | None:
        """The global base's 4x4 matrix ``[[A, t], [0, 0, 0, 1]]`` (read-only float64; B(P) =
        A P + t, world units), or None (no base, or the identity)."""
        return self._base

    @property
    def threads(self) -> int | None:
        """Worker threads (None: all cores)."""
        return self._threads or None

    def __len__(self) -> int:
        return len(self._constraints)

    def __repr__(self) -> str:
        kinds = ", ".join(c.kind for c in self._constraints[:8]) + (", ..." if len(self) > 8 else "")
        return f"Deformer({len(self)} constraints: {kinds}{', and a base' if self._base is not None else ''})"

    def to_spec(self) -> dict:
        """The spec of this deformer (round-trips through :meth:`from_spec`)."""
        spec: dict[str, Any] = {"constraints": [c.to_dict() for c in self._constraints]}
        if self._mask is not None:
            spec["mask"] = self._mask.to_spec()
        if self._base is not None:
            from .transform import base_spec

            spec["base"] = base_spec(self._base)
        return spec

    def bounds(self) -> np.ndarray:
        """Influence bounds of each constraint, ``(K, 2, 3) float64`` [lo, hi], world units.

        Points outside every box do not move, but for the base (:attr:`base`), which moves every
        point.
        """
        core = iter(np.asarray(self._ev.bounds(), dtype=np.float64).reshape(-1, 2, 3))
        rows = [c._bounds_box() if c.outside_core else next(core) for c in self._constraints]
        return np.array(rows, dtype=np.float64).reshape(-1, 2, 3)

    # -- evaluation ------------------------------------------------------------------------------
    def _run(
        self, points: Any, deformed: bool, weights: Any = None, out: Any = None, with_base: bool = True
    ) -> np.ndarray:
        pts = as_points(points)
        w = None if weights is None else as_weights(weights, pts.shape[0])
        res = np.empty(pts.shape, dtype=pts.dtype) if out is None else as_out(out, pts.shape, pts.dtype)
        if with_base and self._base is not None:
            return self._run_base(pts, deformed, w, res)
        if self._external and np.shares_memory(res, pts):
            pts = pts.copy()  # the external terms read the points after the core wrote res
        self._ev.displace(pts, res, deformed and not self._external, self._threads, w, self._f32)
        if self._external:
            ext = np.zeros(pts.shape, dtype=np.float64)
            for c in self._external:
                ext += c._outside_displacement(pts, self._threads)
            if w is not None:
                ext = ext * w[:, None]
            res += ext.astype(res.dtype, copy=False)
            if deformed:
                res += pts
                if w is not None:
                    still = w == 0
                    res[still] = pts[still]
        return res

    def _run_base(self, pts: np.ndarray, deformed: bool, w: np.ndarray | None, res: np.ndarray) -> np.ndarray:
        """:meth:`_run` with the base: B(P) + the constraints' displacement at P, in float64, into
        ``res``; non-finite points and points of weight 0 stay as they were.

        The sum term comes from the core (at the original P) into the float64 result; the affine
        part is added block by block (:data:`_BLOCK` points, so that its temporaries stay in
        cache), each coordinate as ``(a_k0 x + a_k1 y) + a_k2 z + t_k``: the same bits whatever
        the blocks or the chunks of a file."""
        assert self._base is not None
        A, t = self._base[:3, :3], self._base[:3, 3]
        P = pts if pts.dtype == np.float64 and not np.shares_memory(res, pts) else pts.astype(np.float64)
        out = res if res.dtype == np.float64 else np.empty(pts.shape, dtype=np.float64)
        self._run(P, False, out=out, with_base=False)  # the sum term at the original P
        with np.errstate(invalid="ignore", over="ignore"):  # non-finite points: put back below
            for s in range(0, len(P), _BLOCK):  # a loop over blocks of points, whole arrays each
                p, o = P[s : s + _BLOCK], out[s : s + _BLOCK]
                x, y, z = p[:, 0], p[:, 1], p[:, 2]
                for k in range(3):  # the three coordinates of B(P)
                    o[:, k] += A[k, 0] * x + A[k, 1] * y + A[k, 2] * z + t[k]
                if w is not None:  # P + w (Deform(P) - P)
                    o -= p
                    o *= w[s : s + _BLOCK, None]
                    o += p
                fin = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
                still = ~fin if w is None else ~fin | (w[s : s + _BLOCK] == 0)
                if still.any():
                    o[still] = p[still]
                if not deformed:
                    o -= p
        if out is not res:
            res[...] = out
        return res

    def __call__(self, points: Any, *, weights: Any = None, out: Any = None) -> np.ndarray:
        """Deform points.

        Parameters
        ----------
        points : (N, 3) float64 or float32 array_like
            Points in world units, any memory order; never modified (unless given as ``out``).
            Non-finite points pass through unchanged.
        weights : (N,) array_like, optional
            Per-point weights in [0, 1] (dimensionless): a point moves by its weight times its
            displacement; a point of weight 0 comes back bit-identical.
        out : (N, 3) ndarray, optional
            Where to write the result: C-contiguous, of the points' dtype (it may be ``points``
            itself, deforming them in place). Reusing it saves the allocation and the first touch
            of new memory.

        Returns
        -------
        (N, 3) ndarray
            The deformed points (``out`` when given, else a new C-contiguous array) of the input's
            dtype (float32 stays float32; the arithmetic is float64).
        """
        return self._run(points, True, weights, out)

    def displacement(self, points: Any, *, weights: Any = None, out: Any = None) -> np.ndarray:
        """Displacement sum_i dD_i f(r(P, C_i), R_i) of each point (f_i(P) (T_i(P) - P) for a
        transform constraint, :mod:`metadeform.transform`); with a base, Deform(P) - P = B(P) - P
        plus that sum.

        Parameters
        ----------
        points : (N, 3) float64 or float32 array_like
            Points in world units; never modified (unless given as ``out``).
        weights : (N,) array_like, optional
            Per-point weights in [0, 1] multiplying the displacement.
        out : (N, 3) ndarray, optional
            Where to write the result (C-contiguous, of the points' dtype).

        Returns
        -------
        (N, 3) ndarray
            Displacements in world units, of the input's dtype; 0 for non-finite points.
        """
        return self._run(points, False, weights, out)

    def deform_with_normals(
        self,
        points: Any,
        normals: Any,
        *,
        weights: Any = None,
        out: Any = None,
        out_normals: Any = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Deform points and carry their normals (n' = J^-T n, re-normalized) in one pass.

        The same as ``(self(points), self.transform_normals(points, normals))`` without building
        the ``(N, 3, 3)`` Jacobian: the points bit for bit, the normals to rounding (the cofactors
        are summed in another order; about 1e-14 on unit normals).

        Parameters
        ----------
        points : (N, 3) float64 or float32 array_like
            Points in world units; never modified (unless given as ``out``).
        normals : (N, 3) float64 or float32 array_like
            Normals at the points (any length: each keeps its length; zero normals stay zero).
        weights : (N,) array_like, optional
            Per-point weights in [0, 1]: the deformation at a point is P + w d(P), and its
            Jacobian I + w (J - I).
        out, out_normals : (N, 3) ndarray, optional
            Where to write the points (of the points' dtype) and the normals (of the normals'
            dtype); C-contiguous. Either may be its input, updated in place.

        Returns
        -------
        points : (N, 3) ndarray
            The deformed points, of the points' dtype.
        normals : (N, 3) ndarray
            The carried normals, of the normals' dtype; unchanged (bit-identical) where the
            deformation is locally a translation or the identity.
        """
        pts = as_points(points)
        nrm = as_points(normals, name="normals")
        if nrm.shape != pts.shape:
            raise InputError(f"normals: expected shape {pts.shape} (one per point), got {nrm.shape}")
        w = None if weights is None else as_weights(weights, pts.shape[0])
        res = np.empty(pts.shape, dtype=pts.dtype) if out is None else as_out(out, pts.shape, pts.dtype)
        nout = (
            np.empty(nrm.shape, dtype=nrm.dtype)
            if out_normals is None
            else as_out(out_normals, nrm.shape, nrm.dtype, "out_normals")
        )
        if self._external or self._base is not None:  # n' = J^-T n from the whole Jacobian
            if np.shares_memory(res, pts) or np.shares_memory(nout, pts):
                pts = pts.copy()
            if np.shares_memory(nout, nrm):
                nrm = nrm.copy()
            normals_out = self._normals(pts, nrm, self._jacobian(pts, w))
            self._run(pts, True, w, res)
            nout[...] = normals_out
            return res, nout
        if nrm.dtype != pts.dtype:  # the core pass reads both in the points' type
            tmp = np.empty(nrm.shape, dtype=pts.dtype)
            self._ev.deform_normals(pts, nrm.astype(pts.dtype), res, tmp, w, self._threads)
            nout[...] = tmp
        else:
            self._ev.deform_normals(pts, nrm, res, nout, w, self._threads)
        return res, nout

    def _deform_records(
        self, records: Any, *, start: int = 0, weights: Any = None, normals: bool = True
    ) -> tuple[int, int] | None:
        """Deform a chunk's fixed-size records in place (:class:`metadeform.io.Records`): the
        positions, and the normals carried by J^-T unless ``normals`` is false, written back in
        their fields' types where they changed; every other byte stays as it was.

        Returns ``(moved, nonfinite)``, or None (nothing done) where the core cannot do it alone
        (terms outside the core, fields of other types): the caller then deforms arrays. A value
        that does not fit its field is an :class:`~metadeform.errors.InputError` naming the point
        (``start`` is the index of the first record in the file).
        """
        arr = records.array
        if (
            self._external
            or self._base is not None
            or not (arr.ndim == 1 and arr.flags.c_contiguous and arr.flags.writeable)
        ):
            return None
        fields: dict[str, Any] = dict(arr.dtype.fields or {})

        def layout(names: tuple[str, ...] | None, allowed: tuple[str, ...]) -> tuple[list[int], str] | None:
            if names is None:
                return [], "f8"
            types = {np.dtype(fields[k][0]) for k in names if k in fields}
            if len(types) != 1 or len(names) != 3 or not all(k in fields for k in names):
                return None
            t = types.pop()
            code = f"{t.kind}{t.itemsize}"
            if not t.isnative or code not in allowed:
                return None
            return [int(fields[k][1]) for k in names], code

        pos = layout(records.position, ("f4", "f8", "i4") if records.scale is not None else ("f4", "f8"))
        nrm = layout(records.normals if normals else None, ("f4", "f8"))
        if pos is None or nrm is None:
            return None
        w = None if weights is None else as_weights(weights, arr.shape[0])
        scale = list(records.scale) if records.scale is not None else [1.0, 1.0, 1.0]
        offset = list(records.offset) if records.offset is not None else [0.0, 0.0, 0.0]
        moved, nonfinite, bad, axis, is_normal, value = _core.records.deform(
            self._ev,
            arr.view(np.uint8).reshape(-1),
            arr.dtype.itemsize,
            pos[0],
            pos[1],
            scale,
            offset,
            nrm[0],
            nrm[1],
            w,
            self._threads,
            self._f32,
        )
        if bad >= 0:
            raise InputError(records.overflow(start + int(bad), int(axis), bool(is_normal), float(value)))
        return int(moved), int(nonfinite)

    def _jacobian(self, pts: np.ndarray, w: np.ndarray | None) -> np.ndarray:
        out = np.empty((pts.shape[0], 3, 3), dtype=np.float64)
        self._ev.jacobian(pts, out, self._threads)
        for c in self._external:
            out += c._outside_jacobian(pts, self._threads)
        if self._base is not None:  # J = A + sum_i dD_i grad f_i^T (the identity of the core's J replaced by A)
            out -= np.eye(3)
            out += self._base[:3, :3]
            fin = np.isfinite(pts)
            bad = ~(fin[:, 0] & fin[:, 1] & fin[:, 2])
            if bad.any():  # non-finite points do not move: the identity
                out[bad] = np.eye(3)
        if w is not None:
            eye = np.eye(3)
            out -= eye
            out *= w[:, None, None]
            out += eye
        return out

    def jacobian(self, points: Any, *, weights: Any = None) -> np.ndarray:
        """Jacobian of the deformation, J = I + sum_i dD_i grad f_i^T, computed analytically (a
        transform constraint adds (T_i - P) grad f_i^T + f_i (dT_i/dP - I); a base's linear part
        A replaces I).

        Parameters
        ----------
        points : (N, 3) float64 or float32 array_like
            Points in world units.
        weights : (N,) array_like, optional
            Per-point weights in [0, 1]: the Jacobian of P + w d(P) (w held fixed), I + w (J - I).

        Returns
        -------
        (N, 3, 3) float64 ndarray
            ``J[n, a, b] = d Deform(P_n)_a / d P_b`` (dimensionless); the identity for
            non-finite points.
        """
        pts = as_points(points)
        return self._jacobian(pts, None if weights is None else as_weights(weights, pts.shape[0]))

    def transform_normals(self, points: Any, normals: Any, *, weights: Any = None) -> np.ndarray:
        """Carry normals through the deformation: n' = J^-T n, re-normalized.

        Parameters
        ----------
        points : (N, 3) array_like
            Points in world units where the normals are attached.
        normals : (N, 3) array_like
            Normals (any length; zero normals stay zero).
        weights : (N,) array_like, optional
            Per-point weights in [0, 1] (see :meth:`jacobian`).

        Returns
        -------
        (N, 3) ndarray
            Unit normals of the deformed surface, of ``normals``' dtype (float32 or float64).
        """
        pts = as_points(points)
        nrm = as_points(normals, name="normals")
        if nrm.shape != pts.shape:
            raise InputError(f"normals: expected shape {pts.shape} (one per point), got {nrm.shape}")
        w = None if weights is None else as_weights(weights, pts.shape[0])
        return self._normals(pts, nrm, self._jacobian(pts, w))

    @staticmethod
    def _normals(pts: np.ndarray, nrm: np.ndarray, jac: np.ndarray) -> np.ndarray:
        """n' = J^-T n at each point, re-normalized to n's length; n itself where J = I."""
        moved = np.flatnonzero(np.abs(jac - np.eye(3)).max(axis=(1, 2)) > 0)
        out = np.array(nrm, dtype=nrm.dtype, order="C", copy=True)
        if moved.size:
            n = nrm[moved].astype(np.float64)
            length = np.linalg.norm(n, axis=1)
            # J^-T = cof(J) / det(J); with J's columns a, b, c, cof(J)'s are b x c, c x a, a x b.
            a, b, c = jac[moved, :, 0], jac[moved, :, 1], jac[moved, :, 2]
            t = np.cross(b, c) * n[:, :1] + np.cross(c, a) * n[:, 1:2] + np.cross(a, b) * n[:, 2:]
            t *= np.sign(np.einsum("ij,ij->i", a, np.cross(b, c)))[:, None]  # / det J, up to a positive scale
            tl = np.linalg.norm(t, axis=1)
            scale = np.divide(length, tl, out=np.zeros_like(tl), where=tl > 0)
            out[moved] = (t * scale[:, None]).astype(nrm.dtype)
        return out

    def _deform_grid(self, handle: Any, tol_voxels: float, max_iter: int) -> tuple:
        """Resample a core grid through the inverse deformation (:func:`metadeform.vdb.deform_grid`).

        Without external constraints the core evaluates everything in C++ with the GIL released;
        with them (e.g. ``"exact": true`` meshes) Newton's method calls back into
        :meth:`displacement` and :meth:`jacobian`, so every constraint is part of the result.
        """
        if not self._external and self._base is None:
            return self._ev.deform_grid(handle, tol_voxels, max_iter, self._threads)
        return _core.vdb.deform_grid(handle, self._displacement_and_jacobian, tol_voxels, max_iter)

    def _displacement_and_jacobian(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ascontiguousarray(self.displacement(points), dtype=np.float64), self._jacobian(points, None)

    def check(self, points: Any, *, weights: Any = None) -> CheckReport:
        """Report where the deformation folds (det J <= 0) at the given points.

        Parameters
        ----------
        points : (N, 3) array_like
            Points in world units.
        weights : (N,) array_like, optional
            Per-point weights in [0, 1] (see :meth:`jacobian`).

        Returns
        -------
        CheckReport
        """
        pts = as_points(points)
        w = None if weights is None else as_weights(weights, len(pts))
        if self._external or self._base is not None:  # the terms outside the core added in numpy
            return _report(np.linalg.det(self._jacobian(pts, w)) if len(pts) else np.ones(0))
        det = np.empty(len(pts), dtype=np.float64)
        self._ev.det(pts, det, w, self._threads)  # one pass, no (N, 3, 3) array
        return _report(det)


def as_constraints(obj: Any, name: str = "deformer") -> tuple[Constraint, ...]:
    """The constraints of a Deformer, a constraint, a list of constraints, or a spec (dict or
    ``.json`` / ``.toml`` path), checked but not baked: grid kinds are read or baked only when a
    :class:`Deformer` is built from them.

    Parameters
    ----------
    obj : Deformer, Constraint, list of Constraint, dict, str or os.PathLike
    name : str
        The argument name that errors name.

    Raises
    ------
    InputError
        If ``obj`` is none of these.
    SpecError, FormatError
        If the spec is invalid or cannot be read.
    """
    if isinstance(obj, Deformer):
        return obj.constraints
    if isinstance(obj, Constraint):
        return (obj,)
    if isinstance(obj, (dict, str, os.PathLike)):
        return tuple(parse_constraints(load_spec(obj), base_dir=spec_dir(obj)))
    if isinstance(obj, (list, tuple)) and all(isinstance(c, Constraint) for c in obj):
        return tuple(obj)
    raise InputError(
        f"{name}: expected a metadeform.Deformer, a list of constraints, a spec dict or "
        f"the path of a .json or .toml spec, got {type(obj).__name__}"
    )


def as_deformer(obj: Any, name: str = "deformer", threads: int | None = None) -> Deformer:
    """``obj`` itself if it is a :class:`Deformer`, else a Deformer of :func:`as_constraints`
    (with the spec's ``mask`` and ``base`` when ``obj`` is a spec)."""
    if isinstance(obj, Deformer):
        return obj
    if isinstance(obj, (dict, str, os.PathLike)):
        doc = load_spec(obj)
        return Deformer(as_constraints(obj, name), threads=threads, mask=doc.get("mask"), base=spec_base(doc))
    return Deformer(as_constraints(obj, name), threads=threads)
