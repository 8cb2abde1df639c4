"""Transform constraints (beyond the paper): rotate, scale and twist a region, not only translate it.

A constraint may carry a ``transform`` besides (or instead of) its ``offset``; every point then
moves by ``f_i(P) (T_i(P) - P)`` instead of ``f_i(P) dD_i`` (docs/paper.md, section 11.4),
with the constraint's own potential field f_i (paper eq. 3) and

    T(P) = pivot + R (S (W(P) - pivot)) + translate + offset

where S = diag(scale), R the rotation by ``rotate.degrees`` about ``rotate.axis`` and W the twist
(the identity without one). The twist, for segment, polyline and Bezier constraints, turns a
point about the constraint's tangent axis by an angle that grows linearly along the constraint,
from 0 at its start to ``twist.degrees`` at its end, by the parameter of the closest point (the
arclength fraction for a polyline, the curve parameter for a Bezier curve, whose closest point is
taken on 128 chords of the curve). Inside a plateau (f = 1) the region moves rigidly by T.

Spec form (every part optional)::

    "transform": {"pivot": [x, y, z], "scale": [sx, sy, sz] | s,
                  "rotate": {"axis": [ax, ay, az], "degrees": a},
                  "translate": [tx, ty, tz], "twist": {"degrees": a}}

The pivot defaults to the centroid of the constraint's positions (its centre, end points or
vertices; the origin for a kind without positions).

The spec's global base (docs/paper.md, section 11.8) uses the same vocabulary: the whole warp is
``Deform(P) = B(P) + sum_i dD_i f(r(P, C_i), R_i)``, the local terms evaluated at the original P,
with the affine ``B(P) = A P + t`` written as a top-level ``"base"``::

    "base": {"pivot": [x, y, z], "scale": [sx, sy, sz] | s,
             "rotate": {"axis": [ax, ay, az], "degrees": a}, "translate": [tx, ty, tz]}
    "base": {"matrix": [[a00, a01, a02, t0], [a10, a11, a12, t1], [a20, a21, a22, t2], [0, 0, 0, 1]]}

(the first: B(P) = pivot + R S (P - pivot) + translate, the pivot the origin by default; no
twist). :func:`parse_base` reads either into a 4x4 matrix, :func:`base_spec` writes one back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._arrays import as_scalar, as_vec3, fmt
from .errors import SpecError

__all__ = [
    "Transform",
    "parse_transform",
    "parse_base",
    "base_spec",
    "rotation_matrix",
    "bezier_points",
    "TWIST_KINDS",
    "BASE_KEYS",
    "MAX_BASE_CONDITION",
]

#: Constraint kinds that accept a twist (a constraint with a tangent axis).
TWIST_KINDS = ("segment", "polyline", "bezier")
#: Chords of a Bezier curve on which the twist parameter of a point is found.
BEZIER_CHORDS = 128
_KEYS = ("pivot", "scale", "rotate", "translate", "twist")
#: Keys of a spec's ``"base"``: the transform's (less the twist), or ``matrix`` alone.
BASE_KEYS = ("pivot", "scale", "rotate", "translate", "matrix")
#: A base whose linear part has a larger condition number (2-norm) is refused as not invertible.
MAX_BASE_CONDITION = 1e12


def rotation_matrix(axis: Any, radians: Any) -> np.ndarray:
    """Rotation matrices about unit axes (Rodrigues' formula).

    Parameters
    ----------
    axis : (3,) or (N, 3) array_like
        Unit axes.
    radians : float or (N,) array_like
        Angles, counter-clockwise about the axis.

    Returns
    -------
    (3, 3) or (N, 3, 3) float64 ndarray
    """
    k = np.asarray(axis, dtype=np.float64)
    a = np.asarray(radians, dtype=np.float64)
    single = k.ndim == 1
    k = k.reshape(-1, 3)
    a = np.broadcast_to(a, (k.shape[0],)) if a.ndim == 0 else a.reshape(-1)
    K = np.zeros((len(a), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    R = np.eye(3) + np.sin(a)[:, None, None] * K + (1 - np.cos(a))[:, None, None] * (K @ K)
    return R[0] if single else R


@dataclass(frozen=True)
class Transform:
    """The transform T of one constraint (see the module docstring).

    Attributes
    ----------
    pivot : (3,) float64 ndarray or None
        World units; None: the centroid of the constraint's positions.
    scale : (3,) float64 ndarray
        Per-axis factors (> 0) in world axes, about the pivot.
    axis : (3,) float64 ndarray
        Unit rotation axis.
    degrees : float
        Rotation angle about ``axis`` through the pivot.
    translate : (3,) float64 ndarray
        World units (the constraint's offset is added to it).
    twist : float or None
        Twist angle at the constraint's end, degrees (0 at its start).
    """

    pivot: np.ndarray | None
    scale: np.ndarray
    axis: np.ndarray
    degrees: float
    translate: np.ndarray
    twist: float | None = None

    def linear(self) -> np.ndarray:
        """A = R S, ``(3, 3) float64``: the linear part of T (without the twist)."""
        return rotation_matrix(self.axis, math.radians(self.degrees)) * self.scale[None, :]

    def to_spec(self) -> dict:
        """The spec value (plain lists and numbers)."""
        out: dict[str, Any] = {}
        if self.pivot is not None:
            out["pivot"] = self.pivot.tolist()
        if not (self.scale == 1).all():
            out["scale"] = self.scale.tolist()
        if self.degrees != 0:
            out["rotate"] = {"axis": self.axis.tolist(), "degrees": self.degrees}
        if (self.translate != 0).any():
            out["translate"] = self.translate.tolist()
        if self.twist is not None:
            out["twist"] = {"degrees": self.twist}
        return out

    # -- evaluation --------------------------------------------------------------------------
    def pivot_of(self, constraint: Any) -> np.ndarray:
        """The pivot, world units (the centroid of ``constraint``'s positions by default)."""
        if self.pivot is not None:
            return self.pivot
        rows = [np.asarray(getattr(constraint, k), dtype=np.float64).reshape(-1, 3) for k in constraint.positions]
        return np.vstack(rows).mean(axis=0) if rows else np.zeros(3)

    def moved(self, constraint: Any, points: np.ndarray, jacobian: bool = False):
        """T(P) - P, and with ``jacobian`` dT/dP, for ``(N, 3)`` points (float64).

        Returns
        -------
        delta : (N, 3) float64 ndarray
            T(P) - P, world units.
        jac : (N, 3, 3) float64 ndarray or None
            ``jac[n, a, b] = dT_a / dP_b`` (with ``jacobian``).
        """
        P = np.asarray(points, dtype=np.float64)
        W, JW = _twist(self.twist, constraint, P, jacobian) if self.twist is not None else (P, None)
        A = self.linear()
        c = self.pivot_of(constraint)
        T = c + (W - c) @ A.T + (self.translate + constraint.offset)
        if not jacobian:
            return T - P, None
        J = np.broadcast_to(A, (len(P), 3, 3)).copy() if JW is None else A @ JW
        return T - P, J

    def fixed(self, constraint: Any, points: np.ndarray) -> np.ndarray:
        """T(P) - P minus its constant part (translate + offset), ``(N, 3) float64``: what the
        rotation, scale and twist move a point by."""
        delta, _ = self.moved(constraint, points)
        return delta - (self.translate + constraint.offset)


def _twist_path(constraint: Any) -> tuple[np.ndarray, np.ndarray]:
    """The twist's axis as a polyline: vertices ``(M, 3)`` and their parameters s in [0, 1]."""
    if constraint.kind == "segment":
        return np.stack([constraint.start, constraint.end]), np.array([0.0, 1.0])
    if constraint.kind == "polyline":
        V = np.asarray(constraint.points, dtype=np.float64)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(V, axis=0), axis=1))])
        return V, s / s[-1]
    u = np.linspace(0.0, 1.0, BEZIER_CHORDS + 1)  # bezier
    return bezier_points(constraint.control_points, u), u


def bezier_points(control_points: Any, u: Any) -> np.ndarray:
    """Points B(u) of a Bezier curve, ``(M, 3) float64``, world units.

    Parameters
    ----------
    control_points : (n + 1, 3) array_like
        World units.
    u : (M,) array_like
        Curve parameters in [0, 1].
    """
    ctrl = np.asarray(control_points, dtype=np.float64)
    t = np.asarray(u, dtype=np.float64)
    n = len(ctrl) - 1
    out = np.zeros((len(t), 3))
    for j in range(n + 1):  # loop over the degree
        out += math.comb(n, j) * (t**j * (1 - t) ** (n - j))[:, None] * ctrl[j]
    return out


def _twist(degrees: float, constraint: Any, P: np.ndarray, jacobian: bool):
    """W(P) and dW/dP: the rotation about the closest chord's axis by degrees * s(P)."""
    V, s = _twist_path(constraint)
    best = np.full(len(P), np.inf)
    seg = np.zeros(len(P), dtype=np.int64)
    uu = np.zeros(len(P))
    for j in range(len(V) - 1):  # loop over the chords of the constraint
        d = V[j + 1] - V[j]
        L2 = float(d @ d)
        if L2 == 0:
            continue
        u = np.clip((P - V[j]) @ d / L2, 0.0, 1.0)
        dist = np.einsum("ij,ij->i", P - V[j] - u[:, None] * d, P - V[j] - u[:, None] * d)
        take = dist < best
        best[take], seg[take], uu[take] = dist[take], j, u[take]
    a, d = V[seg], V[seg + 1] - V[seg]
    L2 = np.einsum("ij,ij->i", d, d)
    k = d / np.sqrt(L2)[:, None]
    ds = s[seg + 1] - s[seg]
    alpha = math.radians(degrees)
    R = rotation_matrix(k, alpha * (s[seg] + uu * ds))
    v = np.einsum("nab,nb->na", R, P - a)
    W = a + v
    if not jacobian:
        return W, None
    grad_s = np.where(((uu > 0) & (uu < 1))[:, None], (ds / L2)[:, None] * d, 0.0)
    # d/dP [R(theta(P)) (P - a)] = R + (dR/dtheta (P - a)) grad theta^T, dR/dtheta v = k x (R v)
    return W, R + np.cross(k, v)[:, :, None] * (alpha * grad_s)[:, None, :]


def parse_transform(value: Any, path: str, kind: str) -> Transform | None:
    """Read a ``transform`` spec value; ``path`` names it in errors, ``kind`` is the constraint's."""
    if value is None or isinstance(value, Transform):
        if isinstance(value, Transform) and value.twist is not None and kind not in TWIST_KINDS:
            raise SpecError(f"{path}.twist: only for {', '.join(TWIST_KINDS)} constraints, not {kind}")
        return value
    if not isinstance(value, dict):
        raise SpecError(f"{path}: expected an object with keys among {', '.join(_KEYS)}, got {fmt(value)}")
    for key in value:
        if key not in _KEYS:
            raise SpecError(f"{path}: unknown key '{key}'; allowed: {', '.join(_KEYS)}")
    pivot = None if value.get("pivot") is None else as_vec3(value["pivot"], f"{path}.pivot")
    scale = value.get("scale", 1.0)
    if isinstance(scale, (int, float)) and not isinstance(scale, bool):
        scale = [scale] * 3
    scale = as_vec3(scale, f"{path}.scale")
    if not (scale > 0).all():
        raise SpecError(f"{path}.scale: each factor must be > 0, got {fmt(scale)}")
    axis, degrees = np.array([0.0, 0.0, 1.0]), 0.0
    rot = value.get("rotate")
    if rot is not None:
        if not isinstance(rot, dict) or set(rot) - {"axis", "degrees"} or "degrees" not in rot:
            raise SpecError(f'{path}.rotate: expected {{"axis": [ax, ay, az], "degrees": a}}, got {fmt(rot)}')
        degrees = as_scalar(rot["degrees"], f"{path}.rotate.degrees")
        if "axis" not in rot:
            raise SpecError(f"{path}.rotate.axis: is required")
        axis = as_vec3(rot["axis"], f"{path}.rotate.axis")
        n = float(np.linalg.norm(axis))
        if n == 0:
            raise SpecError(f"{path}.rotate.axis: must not be zero")
        axis = axis / n
    translate = as_vec3(value.get("translate", [0.0, 0.0, 0.0]), f"{path}.translate")
    twist = value.get("twist")
    if twist is not None:
        if kind not in TWIST_KINDS:
            raise SpecError(f"{path}.twist: only for {', '.join(TWIST_KINDS)} constraints, not {kind}")
        if not isinstance(twist, dict) or set(twist) != {"degrees"}:
            raise SpecError(f'{path}.twist: expected {{"degrees": a}}, got {fmt(twist)}')
        twist = as_scalar(twist["degrees"], f"{path}.twist.degrees")
    for arr in (scale, axis, translate):
        arr.setflags(write=False)
    return Transform(pivot, scale, axis, float(degrees), translate, twist)


def _base_matrix(value: Any, path: str) -> np.ndarray:
    """A base's ``matrix``: 4 rows of 4 finite numbers, the last ``[0, 0, 0, 1]``."""
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 4:
        raise SpecError(f"{path}: expected a 4x4 matrix (4 rows of 4 numbers), got {fmt(value)}")
    M = np.empty((4, 4), dtype=np.float64)
    for i, row in enumerate(value):  # a loop over the 16 entries (errors name each one)
        if not isinstance(row, (list, tuple, np.ndarray)) or len(row) != 4:
            raise SpecError(f"{path}[{i}]: expected a row of 4 numbers, got {fmt(row)}")
        for j, x in enumerate(row):
            M[i, j] = as_scalar(x.item() if isinstance(x, np.generic) else x, f"{path}[{i}][{j}]")
    if not (M[3] == [0.0, 0.0, 0.0, 1.0]).all():
        raise SpecError(f"{path}[3]: the last row of an affine matrix must be [0, 0, 0, 1], got {fmt(M[3])}")
    return M


def parse_base(value: Any, path: str = "base") -> np.ndarray | None:
    """Read a spec's ``"base"`` (see the module docstring) into its 4x4 matrix.

    Parameters
    ----------
    value : dict or (4, 4) array_like or None
        The spec value (``{"translate": [...]}``, ``{"rotate": ...}``, ``{"scale": ...}``,
        ``{"matrix": 4x4}``, or the pivot, scale, rotate and translate together), or a 4x4
        matrix itself; None: no base.
    path : str
        Its spec path, for errors.

    Returns
    -------
    (4, 4) float64 ndarray or None
        ``[[A, t], [0, 0, 0, 1]]``, read-only: B(P) = A P + t (world units); None for None.

    Raises
    ------
    SpecError
        Naming the spec path and the problem (``base.matrix[3]: the last row of an affine matrix
        must be [0, 0, 0, 1], got [0, 0, 1, 1]``); a linear part that is not invertible
        (condition number over :data:`MAX_BASE_CONDITION`).
    """
    if value is None:
        return None
    if isinstance(value, (list, tuple, np.ndarray)):
        M = _base_matrix(value, path)
        where = path
    elif isinstance(value, dict):
        for key in value:
            if key not in BASE_KEYS:
                hint = " (a base is global: no twist)" if key == "twist" else ""
                raise SpecError(f"{path}: unknown key '{key}'{hint}; allowed: {', '.join(BASE_KEYS)}")
        if "matrix" in value:
            others = [k for k in value if k != "matrix"]
            if others:
                raise SpecError(f"{path}: 'matrix' stands alone; give {', '.join(others)} in it, not beside it")
            where = f"{path}.matrix"
            M = _base_matrix(value["matrix"], where)
        else:
            tr = parse_transform(value, path, "base")
            assert tr is not None
            A = tr.linear()
            c = np.zeros(3) if tr.pivot is None else tr.pivot
            M = np.eye(4)
            M[:3, :3] = A
            M[:3, 3] = c - A @ c + tr.translate
            where = path
    else:
        raise SpecError(
            f"{path}: expected an object with keys among {', '.join(BASE_KEYS)} (or a 4x4 matrix), got {fmt(value)}"
        )
    cond = float(np.linalg.cond(M[:3, :3]))
    if not cond <= MAX_BASE_CONDITION:
        raise SpecError(
            f"{where}: the linear part (the first 3 rows and columns) must be invertible, "
            f"got det = {float(np.linalg.det(M[:3, :3])):.3g} (condition number {cond:.3g})"
        )
    M.setflags(write=False)
    return M


def base_spec(matrix: Any) -> dict:
    """The spec value of a base given as its 4x4 matrix (the inverse of :func:`parse_base`).

    Parameters
    ----------
    matrix : (4, 4) array_like
        ``[[A, t], [0, 0, 0, 1]]``; checked as :func:`parse_base` checks a spec's.

    Returns
    -------
    dict
        ``{"translate": t}`` where A is the identity, else ``{"matrix": rows}`` (plain lists of
        floats): :func:`parse_base` of it gives ``matrix`` back bit for bit.
    """
    M = parse_base(np.asarray(matrix, dtype=np.float64), "base")
    assert M is not None
    if (M[:3, :3] == np.eye(3)).all():
        return {"translate": M[:3, 3].tolist()}
    return {"matrix": M.tolist()}
