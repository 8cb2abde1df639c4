"""Exact satisfaction of the constraints and landmark fitting (beyond the paper).

In the paper's model (eq. 3) a constraint's own points move by its offset dD_i only where no other
constraint reaches them: two point constraints 0.2 apart, each of radius 0.5, move each other's
centre too. ``"solve": "exact"`` (at the top of a spec) finds the *effective* offsets X_j such
that every constraint's own points move by exactly what it asks (docs/paper.md, sections 11.5
and 11.6):

    sum_j f_j(s) X_j + sum_j f_j(s) h_j(s) = dD_i + h_i(s)      for the samples s of constraint i

where h_j(s) is what constraint j's transform adds besides its translation (0 without a
transform, see :mod:`metadeform.transform`).

* Point constraints (one sample each, the centre) give a K x K system, A_ij = f_j(c_i) (Scodef,
  Borrel and Rappoport 1994): solved exactly.
* Segments, polylines, Bezier curves, polygons, triangles, spheres, boxes, capsules, meshes and
  point sets are sampled (``samples`` per edge or axis) and the system is solved in the
  least-squares sense; the worst residual over the samples is reported.

A_ij is computed by the same code as the deformation (:meth:`Constraint.field`); only constraints
whose influence bounds contain a sample couple, so A is sparse. Up to ``DENSE_MAX`` unknowns the
system is solved densely (LU, or least squares by SVD); above, by a sparse LU factorization
(SciPy; of A^T A for least squares). Condition numbers are in the 1-norm, exact for a dense square
system and estimated (Hager-Higham) for a sparse one, or for least squares in the 2-norm: the
ratio of A's extreme singular values, estimated as sqrt of the 1-norm condition of A^T A when
sparse. A system whose condition number exceeds ``max_condition`` is rank deficient: constraints
that overlap and agree (two segments sharing a stretch with the same offset, two points on one
centre asking the same move) are solved by the minimum-norm least-squares solution (the SVD with
the singular values under sigma_max / max_condition dropped, or LSMR from zero when sparse), and
only requests that contradict each other are errors, naming the constraints and the point: two
constraints asking one point different moves, an exact (point) system that the minimum-norm
solution does not meet, or requests along the directions the SVD dropped (what only offsets of
unbounded size could give).

Landmark fitting (:mod:`metadeform.fit`) and solved specs (:mod:`metadeform.solved`) are built
on :func:`solve_exact`; this module depends on the constraints alone.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ._arrays import fmt
from .errors import InputError, SpecError, require

if TYPE_CHECKING:
    from .constraints import Constraint

__all__ = [
    "SolveReport",
    "solve_exact",
    "constraint_samples",
    "DENSE_MAX",
    "MAX_CONDITION",
    "DEFAULT_SAMPLES",
]

#: Largest number of unknowns solved densely (with an exact condition number).
DENSE_MAX = 1000
#: Default largest condition number accepted.
MAX_CONDITION = 1e12
#: Relative size (of the largest request) above which two requests contradict each other.
CONTRADICTION = 1e-9
#: Default samples per edge or axis of a sampled constraint.
DEFAULT_SAMPLES = 16
_SAMPLED = ("segment", "polyline", "bezier", "polygon", "triangle", "sphere", "box", "capsule", "mesh", "points")


@dataclass(frozen=True)
class SolveReport:
    """What :func:`solve_exact` found.

    Attributes
    ----------
    constraints : tuple of Constraint
        The constraints with their solved offsets (a transform's translation is kept; its offset
        is solved).
    offsets : (K, 3) float64 ndarray
        The solved offsets, world units.
    condition : float
        Condition number of the system (see ``norm``).
    norm : str
        ``"1-norm"`` (dense square), ``"2-norm"`` (dense least squares) or ``"1-norm estimate"``
        (sparse; for least squares the square root of A^T A's).
    residual : float
        Worst |moved - asked| over every sample, world units.
    worst : int
        Index of the constraint with the worst residual.
    samples : int
        Rows of the system (samples over all constraints).
    nonzeros : int
        Nonzero entries of A.
    method : str
        ``"dense solve"``, ``"dense least squares"``, ``"sparse LU"`` or ``"sparse least squares"``.
    seconds : float
        Wall time of the solve (sampling, assembly, factorization).
    """

    constraints: tuple[Constraint, ...]
    offsets: np.ndarray
    condition: float
    norm: str
    residual: float
    worst: int
    samples: int
    nonzeros: int
    method: str
    seconds: float

    def summary(self) -> str:
        """One line: unknowns, method, condition number, worst residual, time."""
        return (
            f"{len(self.constraints)} constraints, {self.samples} samples, {self.method}: "
            f"condition number {self.condition:.3g} ({self.norm}), worst residual {self.residual:.3g} "
            f"(constraints[{self.worst}]), {self.seconds:.3g} s"
        )


# -- samples ------------------------------------------------------------------------------------
def _plane_fill(c: Any, V: np.ndarray, n: int) -> np.ndarray:
    """Points of a grid over a planar polygon's plane that lie on the (filled) polygon."""
    centroid = V.mean(axis=0)
    _, _, vt = np.linalg.svd(V - centroid)
    e1, e2 = vt[0], vt[1]
    uv = (V - centroid) @ np.stack([e1, e2]).T
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    g = np.linspace(0.0, 1.0, n)
    gu, gv = np.meshgrid(lo[0] + g * (hi[0] - lo[0]), lo[1] + g * (hi[1] - lo[1]))
    P = centroid + gu.reshape(-1, 1) * e1 + gv.reshape(-1, 1) * e2
    f, _ = c.field(P)
    return P[f >= 1.0 - 1e-9]


def _polyline(V: np.ndarray, n: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:-1, None]
    return np.vstack([V[j] + t * (V[j + 1] - V[j]) for j in range(len(V) - 1)] + [V[-1:]])


def _sphere_dirs(m: int) -> np.ndarray:
    i = np.arange(m) + 0.5
    z = 1 - 2 * i / m
    phi = math.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def constraint_samples(c: Any, n: int = DEFAULT_SAMPLES, path: str | None = None) -> np.ndarray:
    """The points of a constraint that the exact solve asks to move by its offset.

    Parameters
    ----------
    c : Constraint
        A point, segment, polyline, bezier, polygon, triangle, sphere, box or capsule.
    n : int
        Samples per edge or axis (>= 2).
    path : str, optional
        The constraint's name in errors (``constraints[3]``).

    Returns
    -------
    (M, 3) float64 ndarray
        World units: the centre of a point; ``n`` points per segment or polyline edge,
        ``n (degree)`` curve points of a Bezier curve; the vertices, edges and an ``n x n`` grid
        of a polygon or triangle; the centre and surface of a sphere, box or capsule; at most
        ``n^2`` of the vertices of a mesh or the points of a point set (evenly spaced in their
        order).

    Raises
    ------
    SpecError
        For a kind the solve does not sample (vdb: a level set has no points of its own).
    """
    from .transform import bezier_points

    k = c.kind
    if k == "point":
        return np.asarray(c.center, dtype=np.float64).reshape(1, 3)
    if k == "segment":
        return _polyline(np.stack([c.start, c.end]), n)
    if k == "polyline":
        return _polyline(np.asarray(c.points), n)
    if k == "bezier":
        return bezier_points(c.control_points, np.linspace(0.0, 1.0, n * (len(c.control_points) - 1)))
    if k in ("polygon", "triangle"):
        V = np.asarray(c.vertices, dtype=np.float64)
        return np.vstack([_polyline(np.vstack([V, V[:1]]), n), _plane_fill(c, V, n)])
    if k == "sphere":
        return np.vstack([c.center, c.center + c.sphere_radius * _sphere_dirs(n * n)])
    if k == "box":
        g = np.linspace(-1.0, 1.0, max(2, min(n, 8)))
        cube = np.stack(np.meshgrid(g, g, g), axis=-1).reshape(-1, 3)
        cube = cube[np.abs(cube).max(axis=1) == 1.0]  # the surface (r = 0 inside as on it)
        return np.vstack([c.center, c.center + (cube * c.half_extents) @ np.asarray(c.rotation).T])
    if k == "capsule":
        axis = _polyline(np.stack([c.start, c.end]), n)
        d = c.end - c.start
        d = d / np.linalg.norm(d)
        u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(d, u)
        a = np.linspace(0, 2 * math.pi, 8, endpoint=False)
        ring = c.capsule_radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * w)
        caps = c.capsule_radius * _sphere_dirs(n)
        return np.vstack([axis, (axis[:, None, :] + ring[None]).reshape(-1, 3), c.start + caps, c.end + caps])
    if k in ("mesh", "points"):  # the shape's own vertices or points, at most n^2 of them
        from .io.shapes import load_mesh, load_points

        arr = c.vertices if k == "mesh" else c.points
        if arr is None:
            where = path or type(c).__name__
            arr = load_mesh(c._resolve(where))[0] if k == "mesh" else load_points(c._resolve(where))
        arr = np.unique(np.asarray(arr, dtype=np.float64), axis=0)
        return arr[np.unique(np.linspace(0, len(arr) - 1, min(len(arr), n * n)).astype(np.int64))]
    raise SpecError(
        f"{path or type(c).__name__} ({k}): the exact solve samples point, {', '.join(_SAMPLED)} constraints, not {k}"
    )


# -- the solve ------------------------------------------------------------------------------
def _with_offset(c: Constraint, offset: np.ndarray) -> Constraint:
    out = copy.copy(c)
    off = np.array(offset, dtype=np.float64)
    off.setflags(write=False)
    out._set("offset", off)
    return out


def solve_exact(
    constraints: Sequence[Constraint],
    *,
    samples: int = DEFAULT_SAMPLES,
    max_condition: float = MAX_CONDITION,
    threads: int | None = None,
) -> SolveReport:
    """Find the offsets with which every constraint's own points move by exactly its offset.

    Parameters
    ----------
    constraints : sequence of Constraint
        As asked: each constraint's ``offset`` (and transform) is what its own points should do.
    samples : int
        Samples per edge or axis of the sampled kinds (see :func:`constraint_samples`).
    max_condition : float
        Largest condition number accepted.
    threads : int, optional
        Worker threads of the field evaluations (all cores by default).

    Returns
    -------
    SolveReport

    Raises
    ------
    SpecError
        ``solve: ...`` for a singular or ill-conditioned system (its condition number named, and
        the two constraints whose samples coincide when some do), or a kind that is not sampled.
    """
    t0 = time.perf_counter()
    items = tuple(constraints)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 2:
        raise InputError(f"samples: expected an integer >= 2, got {fmt(samples)}")
    th = 0 if threads is None else int(threads)
    K = len(items)
    if K == 0:
        return SolveReport((), np.zeros((0, 3)), 1.0, "2-norm", 0.0, 0, 0, 0, "dense solve", 0.0)
    S_list = [constraint_samples(c, samples, f"constraints[{i}]") for i, c in enumerate(items)]
    owner = np.concatenate([np.full(len(s), i) for i, s in enumerate(S_list)])
    S = np.ascontiguousarray(np.vstack(S_list))
    # right-hand side: what each sample asks (its constraint's translation and transform part)
    ask = np.array([_translation(c) for c in items])[owner]
    fixed = np.zeros_like(S)  # sum_j f_j(s) h_j(s)
    order = np.argsort(S[:, 0], kind="stable")
    xs = S[order, 0]
    rows, cols, vals = [], [], []
    for j, c in enumerate(items):  # loop over the constraints: which samples each one reaches
        lo, hi = c._bounds_box()
        cand = order[np.searchsorted(xs, lo[0], side="left") : np.searchsorted(xs, hi[0], side="right")]
        P = S[cand]
        cand = cand[np.all((lo <= P) & (hi >= P), axis=1)]
        if cand.size == 0:
            continue
        f, _ = c.field(S[cand], threads=th)
        keep = f != 0
        idx, f = cand[keep], f[keep]
        rows.append(idx)
        cols.append(np.full(len(idx), j))
        vals.append(f)
        if c.transform is not None:
            fixed[idx] += f[:, None] * c.transform.fixed(c, S[idx])
    for i, c in enumerate(items):
        if c.transform is not None:
            own = owner == i
            ask[own] += c.transform.fixed(c, S[own])
    r = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    cc = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    v = np.concatenate(vals) if vals else np.zeros(0)
    B = ask - fixed
    _coincident(S, owner, ask)
    square = len(S) == K
    X, cond, norm, method = (_dense if K <= DENSE_MAX else _sparse)(r, cc, v, len(S), K, B, square)
    if not cond <= max_condition:  # rank deficient: the minimum-norm least-squares solution
        X, lost, method = (_dense_min_norm if K <= DENSE_MAX else _sparse_min_norm)(
            r, cc, v, len(S), K, B, max_condition
        )
        scale = max(float(np.abs(B).max()), np.finfo(np.float64).tiny)
        moved = np.zeros_like(B)
        np.add.at(moved, r, v[:, None] * X[cc])
        miss = np.linalg.norm(moved - B, axis=1)
        # contradicting requests: an exact (square) system not met, or requests lost with the
        # directions that the constraints cannot tell apart
        bad = miss if square else lost
        if bad.size and float(bad.max()) > CONTRADICTION * scale:
            row = int(np.argmax(bad))
            raise SpecError(
                f"solve: the system is singular or ill-conditioned (condition number {cond:.3g} ({norm}) > "
                f"{max_condition:.3g}){_culprits(r, cc, v, len(S), K)}, and the requests contradict each other: "
                f"the point {fmt(S[row])} of constraints[{int(owner[row])}] moves by {fmt(moved[row])} at best, "
                f"asked {fmt(B[row])}; constraints whose own points lie in each other's plateau or are too close "
                "for their radii cannot all be satisfied; use smaller radii or merge them"
            )
    moved = np.zeros_like(B)
    np.add.at(moved, r, v[:, None] * X[cc])
    res = np.linalg.norm(moved - B, axis=1)
    worst_row = int(np.argmax(res)) if len(res) else 0
    offsets = X - np.array([_translate(c) for c in items])
    solved = tuple(_with_offset(c, offsets[i]) for i, c in enumerate(items))
    return SolveReport(
        solved,
        offsets,
        float(cond),
        norm,
        float(res.max()) if len(res) else 0.0,
        int(owner[worst_row]),
        len(S),
        len(v),
        method,
        time.perf_counter() - t0,
    )


def _translate(c: Constraint) -> np.ndarray:
    return np.zeros(3) if c.transform is None else np.asarray(c.transform.translate)


def _translation(c: Constraint) -> np.ndarray:
    return np.asarray(c.offset, dtype=np.float64) + _translate(c)


def _coincident(S: np.ndarray, owner: np.ndarray, ask: np.ndarray) -> None:
    """Two constraints that ask the same point to move differently: name them (no solution
    satisfies both). Asking it the same move is fine (the system is then rank deficient)."""
    _, first, inverse = np.unique(S, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    lead = first[inverse]
    scale = max(float(np.abs(ask).max()) if ask.size else 0.0, np.finfo(np.float64).tiny)
    differ = np.linalg.norm(ask - ask[lead], axis=1) > CONTRADICTION * scale
    clash = np.flatnonzero((owner != owner[lead]) & differ)
    if clash.size:
        k = int(clash[0])
        i, j = sorted((int(owner[lead[k]]), int(owner[k])))
        a, b = (ask[lead[k]], ask[k]) if owner[lead[k]] == i else (ask[k], ask[lead[k]])
        raise SpecError(
            f"solve: constraints[{i}] and constraints[{j}] both constrain the point {fmt(S[k])} and ask it to "
            f"move differently ({fmt(a)} and {fmt(b)}): no offsets satisfy both; remove or merge one of them"
        )


def _culprits(r, c, v, m, K) -> str:
    """The two constraints that weigh most in A's near null space (dense systems only)."""
    if K > DENSE_MAX or K < 2:
        return ""
    A = np.zeros((m, K))
    np.add.at(A, (r, c), v)
    null = np.abs(np.linalg.svd(A)[2][-1])
    i, j = sorted(int(x) for x in np.argsort(null)[-2:])
    return f", mostly constraints[{i}] and constraints[{j}]"


def _dense(r, c, v, m, K, B, square):
    A = np.zeros((m, K))
    np.add.at(A, (r, c), v)
    if square:
        with np.errstate(all="ignore"):
            cond = float(np.linalg.cond(A, 1)) if np.isfinite(A).all() else math.inf
        if not math.isfinite(cond):
            return np.zeros((K, 3)), math.inf, "1-norm", "dense solve"
        return np.linalg.solve(A, B), cond, "1-norm", "dense solve"
    X, _, _, sv = np.linalg.lstsq(A, B, rcond=None)
    cond = float(sv[0] / sv[-1]) if len(sv) == K and sv[-1] > 0 else math.inf
    return X, cond, "2-norm", "dense least squares"


def _sparse(r, c, v, m, K, B, square):
    sp = require(
        "scipy.sparse", "metadeform's exact solve of more than 1000 constraints", "pip install 'metadeform[solve]'"
    )
    spla = require("scipy.sparse.linalg", "metadeform's exact solve", "pip install 'metadeform[solve]'")
    A = sp.csc_matrix((v, (r, c)), shape=(m, K))
    method = "sparse LU"
    M, rhs = A, B
    if not square:
        M, rhs, method = (A.T @ A).tocsc(), A.T @ B, "sparse least squares"
    try:
        lu = spla.splu(M)
    except RuntimeError:  # "Factor is exactly singular"
        return np.zeros((K, 3)), math.inf, "1-norm estimate", method
    inv = spla.LinearOperator(M.shape, matvec=lu.solve, rmatvec=lambda x: lu.solve(x, trans="T"), dtype=np.float64)
    cond = float(spla.onenormest(M) * spla.onenormest(inv))
    if not square:
        cond = math.sqrt(cond)  # cond(A) ~ sqrt(cond(A^T A))
    X = lu.solve(np.asarray(rhs, dtype=np.float64))
    if not np.isfinite(X).all():
        cond = math.inf
    return X, cond, "1-norm estimate", method


def _dense_min_norm(r, c, v, m, K, B, max_condition):
    """Minimum-norm least squares by the SVD, singular values under sigma_max / max_condition
    dropped; ``lost``: per sample, the part of the request along the dropped directions (what
    only offsets of unbounded size could give)."""
    A = np.zeros((m, K))
    np.add.at(A, (r, c), v)
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    keep = sv > sv[0] / max_condition if len(sv) and sv[0] > 0 else np.zeros(len(sv), dtype=bool)
    X = Vt[keep].T @ ((U[:, keep].T @ B) / sv[keep, None])
    # dropped directions with a singular value > 0 carry requests the constraints could only meet
    # with huge offsets; those with none are no direction of A's range (their u is arbitrary)
    tiny = sv > sv[0] * np.finfo(np.float64).eps * max(m, K) if len(sv) else keep
    drop = ~keep & tiny
    lost = np.linalg.norm(U[:, drop] @ (U[:, drop].T @ B), axis=1)
    return X, lost, f"dense minimum-norm least squares (rank {int(keep.sum())} of {K})"


def _sparse_min_norm(r, c, v, m, K, B, max_condition):
    """Minimum-norm least squares by LSMR (Fong and Saunders 2011: from x0 = 0 it converges to the
    minimum-norm solution), iterations stopped when A's condition estimate exceeds max_condition."""
    sp = require(
        "scipy.sparse", "metadeform's exact solve of more than 1000 constraints", "pip install 'metadeform[solve]'"
    )
    spla = require("scipy.sparse.linalg", "metadeform's exact solve", "pip install 'metadeform[solve]'")
    A = sp.csc_matrix((v, (r, c)), shape=(m, K))
    cols = [spla.lsmr(A, B[:, k], atol=1e-14, btol=1e-14, conlim=max_condition, maxiter=10 * K)[0] for k in range(3)]
    X = np.stack(cols, axis=1)
    return X, np.zeros(m), "sparse minimum-norm least squares (LSMR)"
