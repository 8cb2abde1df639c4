"""Landmark fitting (beyond the paper; ``metadeform fit``): a warp that moves measured points onto
where they belong, and holds between them.

The fitted warp is a global base plus local constraints (docs/paper.md, section 11.8):

    Deform(P) = B(P) + sum_i dD_i f(r(P, s_i), R)

1. The base B(P) = A P + t is fitted to the landmark pairs (s_i, t_i) by least squares:
   ``none`` (B = identity), ``translate`` (the mean shift), ``rigid`` (rotation and shift) and
   ``similarity`` (with a uniform scale) by Umeyama's closed form (Umeyama 1991, "Least-squares
   estimation of transformation parameters between two point patterns"; Kabsch/Procrustes),
   ``affine`` (any A) by linear least squares. ``"auto"`` takes the simplest base that the
   landmarks determine well: the one with the smallest leave-one-out error of the base alone
   (each landmark predicted by the base fitted to the others), a simpler one preferred while its
   error is within :data:`AUTO_TOLERANCE` of the best (with one landmark: none).
2. One point constraint per landmark, its offset solved (:func:`metadeform.solve.solve_exact`,
   sections 11.5 and 11.6) so that B(s_i) + sum_j f_j(s_i) X_j = t_i: every landmark lands exactly
   on its target, and a constant shift or a pure affine change (the base) is reproduced
   everywhere, not only at the landmarks.

``axes="z"`` corrects heights only: the base changes z alone (``translate``: a constant dz;
``affine``: dz = a x + b y + c, a tilted plane) and so do the local offsets; the horizontal stays
bit for bit.

Leave-one-out errors (:attr:`FitReport.leave_one_out`): each landmark predicted by the whole fit
(base and local part, the same radius) made from the others, which says how well the warp holds
between landmarks.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._arrays import as_points64, fmt
from .errors import InputError, MetadeformWarning, SpecError, require
from .potentials import parse_potential
from .solve import MAX_CONDITION, SolveReport, solve_exact

__all__ = [
    "FitReport",
    "FoldedFitWarning",
    "BASES",
    "AXES",
    "auto_radius",
    "fit_base",
    "base_determined",
    "fit_landmarks",
    "landmarks_crs",
    "check_bounds",
    "AUTO_SPACING",
    "AUTO_FOLD_MARGIN",
    "AUTO_TOLERANCE",
    "MAX_LEAVE_ONE_OUT",
    "LEAVE_ONE_OUT_WORK",
]

#: The bases of a fit, simplest first.
BASES = ("none", "translate", "rigid", "similarity", "affine")
#: What a fit corrects: every coordinate, or heights only.
AXES = ("xyz", "z")
#: Multiple of the median nearest-neighbour spacing of the landmarks that ``radius="auto"`` uses.
AUTO_SPACING = 2.0
#: Multiple of (largest landmark displacement x the potential's largest slope) under which
#: ``radius="auto"`` never goes (a single constraint of that radius cannot fold).
AUTO_FOLD_MARGIN = 2.0
#: ``base="auto"``: a simpler base is taken while its leave-one-out RMS error is at most this
#: fraction above the best base's (plus 1e-9 of the landmarks' extent, for exact data).
AUTO_TOLERANCE = 0.1
#: Most landmarks whose leave-one-out error is computed (one solve each; evenly chosen beyond),
#: fewer for many landmarks: at most ``LEAVE_ONE_OUT_WORK / K`` (and at least 10).
MAX_LEAVE_ONE_OUT = 200
LEAVE_ONE_OUT_WORK = 40_000
#: Relative size of the smallest singular value of the centred sources (of the largest) under
#: which a base is not determined (collinear landmarks for a rotation, coplanar for an affine map).
_DEGENERATE = 1e-9


class FoldedFitWarning(MetadeformWarning):
    """The fitted warp folds space (det J <= 0) at some landmarks or check points."""


@dataclass(frozen=True)
class FitReport:
    """What :func:`fit_landmarks` made.

    Attributes
    ----------
    spec : dict
        A plain spec: ``"base"`` (when not the identity) and point constraints with the solved
        offsets (no ``"solve"`` key).
    solve : SolveReport
    radius : float
        The influence radius of every landmark, world units.
    min_det : float
        Smallest det J at the landmarks and check points.
    folded_landmarks : (M,) int64 ndarray
        Indices of the landmarks where det J <= 0.
    folded_points : int
        Check points where det J <= 0.
    base : str
        The base fitted (one of :data:`BASES`).
    base_matrix : (4, 4) float64 ndarray
        B(P) = A P + t as ``[[A, t], [0, 0, 0, 1]]``.
    base_errors : dict of str to float
        ``base="auto"``: the leave-one-out RMS error of each base the landmarks determine (world
        units); empty otherwise.
    before, after : (K, 3) float64 ndarray
        Per landmark, where it is minus where it belongs: before the warp (s - t) and after it
        (Deform(s) - t).
    leave_one_out : (K, 3) float64 ndarray or None
        Deform_without_i(s_i) - t_i; NaN rows for the landmarks not left out (beyond
        :data:`MAX_LEAVE_ONE_OUT`, or ``LEAVE_ONE_OUT_WORK / K``, evenly chosen) or whose others
        do not determine the fit; None with one landmark.
    axes : str
    """

    spec: dict
    solve: SolveReport
    radius: float
    min_det: float
    folded_landmarks: np.ndarray
    folded_points: int
    base: str = "none"
    base_matrix: np.ndarray = field(default_factory=lambda: np.eye(4))
    base_errors: dict | None = None
    before: np.ndarray | None = None
    after: np.ndarray | None = None
    leave_one_out: np.ndarray | None = None
    axes: str = "xyz"

    def deformer(self, threads: int | None = None) -> Any:
        """The fitted warp as a :class:`metadeform.Deformer` (the spec's base and constraints)."""
        return _warp(self.solve, self.base_matrix, threads)


# -- the base ----------------------------------------------------------------------------------
def _spread(src: np.ndarray, axes: str) -> np.ndarray:
    """Singular values of the centred sources (their horizontal part for heights only)."""
    X = src[:, :2] if axes == "z" else src
    if len(X) < 2:
        return np.zeros(X.shape[1])
    return np.linalg.svd(X - X.mean(axis=0), compute_uv=False)


def _need(kind: str, axes: str) -> tuple[int, int]:
    """(fewest landmarks, how many independent directions their spread needs) of a base."""
    if kind in ("none", "translate"):
        return (0 if kind == "none" else 1), 0
    if axes == "z":  # affine heights: a plane over x, y
        return 3, 2
    return (3, 2) if kind in ("rigid", "similarity") else (4, 3)


def base_determined(source: Any, kind: str, axes: str = "xyz") -> bool:
    """Whether the landmarks determine a base: enough of them, not all on one line (rigid,
    similarity, heights' plane) or plane (affine).

    Parameters
    ----------
    source : (K, 3) array_like
        World units.
    kind : str
        One of :data:`BASES`.
    axes : str
        One of :data:`AXES`.

    Returns
    -------
    bool
    """
    src = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    count, rank = _need(kind, axes)
    if len(src) < count:
        return False
    if rank == 0:
        return True
    sv = _spread(src, axes)
    return bool(sv[0] > 0 and sv[rank - 1] > _DEGENERATE * sv[0])


def _umeyama(src: np.ndarray, dst: np.ndarray, scale: bool) -> np.ndarray:
    """Umeyama (1991), eqs. 40-42: the rotation (and scale) and shift minimising sum |t - B(s)|^2."""
    mx, my = src.mean(axis=0), dst.mean(axis=0)
    Xc, Yc = src - mx, dst - my
    U, D, Vt = np.linalg.svd(Yc.T @ Xc / len(src))
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2] = -1.0
    R = (U * S) @ Vt
    c = float((D * S).sum() / (Xc**2).sum(axis=1).mean()) if scale else 1.0
    M = np.eye(4)
    M[:3, :3] = c * R
    M[:3, 3] = my - c * R @ mx
    return M


def fit_base(source: Any, target: Any, kind: str, axes: str = "xyz") -> np.ndarray:
    """The least-squares base B(P) = A P + t of landmark pairs.

    Parameters
    ----------
    source, target : (K, 3) array_like
        World units.
    kind : str
        One of :data:`BASES`.
    axes : str
        ``"xyz"``, or ``"z"``: heights only (``translate``: dz; ``affine``: dz = a x + b y + c;
        ``rigid`` and ``similarity`` are refused).

    Returns
    -------
    (4, 4) float64 ndarray
        ``[[A, t], [0, 0, 0, 1]]``.

    Raises
    ------
    InputError
        An unknown kind or axes, a rigid or similarity base of heights only, landmarks that do not
        determine the base (too few, on one line or plane).
    """
    if kind not in BASES:
        raise InputError(f"base: expected one of {', '.join(BASES)} or auto, got {kind!r}")
    if axes not in AXES:
        raise InputError(f"axes: expected one of {', '.join(AXES)}, got {axes!r}")
    if axes == "z" and kind in ("rigid", "similarity"):
        raise InputError(f"base: {kind} moves the horizontal too; with axes z: none, translate or affine")
    src, dst = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if not base_determined(src, kind, axes):
        count, rank = _need(kind, axes)
        shape = {2: "not all on one line", 3: "not all in one plane"}.get(rank, "")
        where = " (horizontally)" if axes == "z" else ""
        raise InputError(
            f"base: {kind} needs {count} landmarks{', ' + shape + where if shape else ''}; "
            f"these {len(src)} do not determine it"
        )
    M = np.eye(4)
    d = dst - src
    if kind == "translate":
        M[:3, 3] = d.mean(axis=0) if axes == "xyz" else [0.0, 0.0, d[:, 2].mean()]
    elif kind in ("rigid", "similarity"):
        M = _umeyama(src, dst, kind == "similarity")
    elif kind == "affine" and axes == "z":  # dz = a x + b y + c, centred for conditioning
        mu = src[:, :2].mean(axis=0)
        G = np.column_stack([src[:, :2] - mu, np.ones(len(src))])
        (a, b, c), *_ = np.linalg.lstsq(G, d[:, 2], rcond=None)
        M[2, :2] = a, b
        M[2, 3] = c - a * mu[0] - b * mu[1]
    elif kind == "affine":
        mx, my = src.mean(axis=0), dst.mean(axis=0)
        At, *_ = np.linalg.lstsq(src - mx, dst - my, rcond=None)
        M[:3, :3] = At.T
        M[:3, 3] = my - At.T @ mx
    return M


def _apply(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ M[:3, :3].T + M[:3, 3]


def _left_out(K: int) -> np.ndarray:
    """The landmarks whose leave-one-out error is computed (evenly spread)."""
    n = min(K, MAX_LEAVE_ONE_OUT, max(10, LEAVE_ONE_OUT_WORK // max(K, 1)))
    return np.unique(np.linspace(0, K - 1, n).round().astype(np.int64))


def _base_leave_one_out(src: np.ndarray, dst: np.ndarray, kind: str, axes: str) -> float:
    """RMS over the landmarks of |B_without_i(s_i) - t_i| (the base alone), inf if undetermined."""
    K = len(src)
    keep = np.ones(K, dtype=bool)
    which = _left_out(K)
    err = np.empty(len(which))
    for n, i in enumerate(which):  # one small fit per landmark left out (landmarks, not points)
        keep[i] = False
        if not base_determined(src[keep], kind, axes):
            return math.inf
        M = fit_base(src[keep], dst[keep], kind, axes)
        keep[i] = True
        e = _apply(M, src[i : i + 1])[0] - dst[i]
        err[n] = abs(e[2]) if axes == "z" else float(np.linalg.norm(e))
    return float(np.sqrt(np.mean(err**2)))


def _choose_base(src: np.ndarray, dst: np.ndarray, axes: str) -> tuple[str, dict]:
    kinds = ("none", "translate", "affine") if axes == "z" else BASES
    if len(src) < 2:
        return "none", {}
    errors = {k: _base_leave_one_out(src, dst, k, axes) for k in kinds if base_determined(src, k, axes)}
    errors = {k: e for k, e in errors.items() if math.isfinite(e)}
    best = min(errors.values())
    extent = float(np.ptp(np.vstack([src, dst]), axis=0).max())
    limit = best * (1 + AUTO_TOLERANCE) + 1e-9 * extent
    return next(k for k in kinds if k in errors and errors[k] <= limit), errors


# -- the fit -----------------------------------------------------------------------------------
def auto_radius(source: Any, target: Any, potential: Any = "wyvill") -> float:
    """The landmark radius of ``radius="auto"``.

    R = max(AUTO_SPACING x the median nearest-neighbour distance of the sources,
    AUTO_FOLD_MARGIN x the largest |target - source| x the potential's largest slope): wide
    enough for neighbouring landmarks' regions to overlap (a smooth warp between them), and wide
    enough that no single landmark can fold space (|dD| max|f'| / R < 1 / AUTO_FOLD_MARGIN).

    Parameters
    ----------
    source, target : (K, 3) array_like
        World units.
    potential : str or dict
        The landmarks' potential.

    Returns
    -------
    float
        World units.

    Raises
    ------
    InputError
        When neither rule gives a length (one landmark that does not move).
    """
    src, dst = as_points64(source, "source"), as_points64(target, "target")
    spacing = 0.0
    if len(src) > 1:
        tree = require("scipy.spatial", "radius='auto'", "pip install 'metadeform[solve]'").cKDTree(src)
        d, _ = tree.query(src, k=2)
        spacing = float(np.median(d[:, 1]))
    slope = parse_potential(potential, "potential").max_slope()
    reach = float(np.linalg.norm(dst - src, axis=1).max()) if len(src) else 0.0
    radius = max(AUTO_SPACING * spacing, AUTO_FOLD_MARGIN * slope * reach)
    if not radius > 0:
        raise InputError("radius: 'auto' needs two distinct landmarks or one that moves; give --radius")
    return radius


def _local(
    src: np.ndarray,
    dst: np.ndarray,
    M: np.ndarray,
    R: float,
    potential: Any,
    axes: str,
    max_condition: float,
    threads: int | None,
) -> SolveReport:
    """The local part: point constraints at the sources whose solved offsets land B(s_i) on t_i."""
    from .constraints import Point

    residual = dst - _apply(M, src)
    if axes == "z":
        residual[:, :2] = 0.0
    items = [Point(center=s, radius=R, offset=r, potential=potential) for s, r in zip(src, residual, strict=True)]
    return solve_exact(items, max_condition=max_condition, threads=threads)


def _warp(rep: SolveReport, M: np.ndarray, threads: int | None) -> Any:
    from .deformer import Deformer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)  # the fold check says it plainly
        return Deformer(rep.constraints, threads=threads, base=M)


def fit_landmarks(
    source: Any,
    target: Any,
    *,
    radius: float | str = "auto",
    potential: Any = "wyvill",
    base: str = "auto",
    axes: str = "xyz",
    check_on: Any = None,
    leave_one_out: bool = True,
    max_condition: float = MAX_CONDITION,
    threads: int | None = None,
) -> FitReport:
    """A base and point constraints whose solved offsets move each source landmark exactly onto
    its target (see the module docstring).

    Parameters
    ----------
    source, target : (K, 3) array_like
        Landmark positions, world units; the rows pair up.
    radius : float or "auto"
        Influence radius of every landmark, world units; ``"auto"``: :func:`auto_radius` of the
        residuals the base leaves.
    potential : str or dict
        Potential of the landmarks (``"wyvill"`` by default).
    base : str
        One of :data:`BASES`, or ``"auto"``: the simplest that the landmarks determine well
        (:attr:`FitReport.base` says which).
    axes : str
        ``"xyz"`` or ``"z"`` (heights only; the horizontal never moves).
    check_on : (N, 3) array_like, optional
        More points where the fold check (det J <= 0) is made, e.g. the scan's vertices.
    leave_one_out : bool
        Compute :attr:`FitReport.leave_one_out` (one more solve per landmark, at most
        :data:`MAX_LEAVE_ONE_OUT`, fewer for many landmarks).
    max_condition : float
        Largest condition number accepted (see :func:`solve_exact`).
    threads : int, optional
        Worker threads (all cores by default).

    Returns
    -------
    FitReport
        Its ``spec`` works with ``metadeform deform`` and ``batch`` as it is.

    Warns
    -----
    FoldedFitWarning
        When det J <= 0 at a landmark or check point (the warp folds space there).

    Raises
    ------
    InputError
        Mismatched shapes, non-finite landmarks, a bad radius, base or axes; a base the
        landmarks do not determine.
    SpecError
        Two landmarks with the same source, or an ill-conditioned system.
    """
    src = as_points64(source, "source")
    dst = as_points64(target, "target")
    if src.shape != dst.shape:
        raise InputError(f"target: expected shape {src.shape} (one per source), got {dst.shape}")
    for name, arr in (("source", src), ("target", dst)):
        if not np.isfinite(arr).all():
            bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
            raise InputError(f"{name}[{bad}]: not finite ({fmt(arr[bad])})")
    if len(src) == 0:
        raise InputError("source: no landmarks")
    if axes not in AXES:
        raise InputError(f"axes: expected one of {', '.join(AXES)}, got {axes!r}")
    if base != "auto" and base not in BASES:
        raise InputError(f"base: expected one of {', '.join(BASES)} or auto, got {base!r}")
    _, first, inverse = np.unique(src, axis=0, return_index=True, return_inverse=True)
    dup = np.flatnonzero(first[inverse.reshape(-1)] != np.arange(len(src)))
    if dup.size:
        i = int(first[inverse.reshape(-1)][dup[0]])
        raise SpecError(f"source[{dup[0]}]: the same point as source[{i}] ({fmt(src[i])}); remove one of them")
    errors: dict = {}
    kind = base
    if base == "auto":
        kind, errors = _choose_base(src, dst, axes)
    M = fit_base(src, dst, kind, axes)
    residual = dst - _apply(M, src)
    if axes == "z":
        residual[:, :2] = 0.0
    if isinstance(radius, str):
        if radius != "auto":
            raise InputError(f"radius: expected a number > 0 or 'auto', got {radius!r}")
        R = _auto_radius_or_spread(src, residual, potential)
    else:
        R = float(radius)
        if isinstance(radius, bool) or not (math.isfinite(R) and R > 0):
            raise InputError(f"radius: must be > 0, got {fmt(radius)}")
    report = _local(src, dst, M, R, potential, axes, max_condition, threads)
    d = _warp(report, M, threads)
    at = d.check(src)
    min_det, folded_pts = at.min_det, 0
    if check_on is not None:
        extra = d.check(as_points64(check_on, "check_on"))
        min_det, folded_pts = min(min_det, extra.min_det), int(extra.folded.size)
    if at.folded.size or folded_pts:
        where = (
            [f"{at.folded.size} of {len(src)} landmarks (first: source[{int(at.folded[0])}])"] if at.folded.size else []
        )
        where += [f"{folded_pts} check points"] if folded_pts else []
        warnings.warn(
            f"the fitted warp folds space (det J <= 0, min {min_det:.3g}) at {' and '.join(where)}; "
            f"use a larger radius than {R:.6g}",
            FoldedFitWarning,
            stacklevel=2,
        )
    after = d(src) - dst
    loo = _leave_one_out(src, dst, kind, axes, R, potential, max_condition, threads) if leave_one_out else None
    spec: dict = {
        "description": (
            f"landmark fit: {len(src)} landmarks, base {kind}{' (heights only)' if axes == 'z' else ''}, "
            f"radius {R:.6g}, solved offsets (exact at the landmarks)"
        ),
    }
    if not np.array_equal(M, np.eye(4)):
        from .transform import base_spec

        spec["base"] = base_spec(M)
    spec["constraints"] = [c.to_dict() for c in report.constraints]
    return FitReport(
        spec,
        report,
        R,
        float(min_det),
        at.folded,
        folded_pts,
        base=kind,
        base_matrix=M,
        base_errors=errors,
        before=src - dst,
        after=after,
        leave_one_out=loo,
        axes=axes,
    )


def _auto_radius_or_spread(src: np.ndarray, residual: np.ndarray, potential: Any) -> float:
    """:func:`auto_radius` of the residuals; when the base leaves none (one landmark, met exactly),
    the landmarks' spacing alone or, for one landmark, 1 (its constraint then moves nothing)."""
    try:
        return auto_radius(src, src + residual, potential)
    except InputError:
        return 1.0


def _leave_one_out(
    src: np.ndarray,
    dst: np.ndarray,
    kind: str,
    axes: str,
    R: float,
    potential: Any,
    max_condition: float,
    threads: int | None,
) -> np.ndarray | None:
    """Deform_without_i(s_i) - t_i: the whole fit (base and local part, radius R) made from the
    other landmarks, at each landmark left out (see :func:`_left_out`; NaN for the others)."""
    K = len(src)
    if K < 2:
        return None
    out = np.full((K, 3), np.nan)
    keep = np.ones(K, dtype=bool)
    for i in _left_out(K):  # one solve per landmark left out
        keep[i] = False
        s, t = src[keep], dst[keep]
        try:
            M = fit_base(s, t, kind, axes)
            rep = _local(s, t, M, R, potential, axes, max_condition, threads)
        except (InputError, SpecError):  # the others do not determine the base or the system
            keep[i] = True
            continue
        keep[i] = True
        out[i] = _warp(rep, M, threads)(src[i : i + 1])[0] - dst[i]
    return out


def check_bounds(source: Any, points: Any, radius: float, what: str) -> None:
    """Refuse a fit whose landmarks all lie outside the bounds of the points it is for.

    Parameters
    ----------
    source : (K, 3) array_like
        The landmarks' sources, world units.
    points : (N, 3) array_like
        The scan's points (non-finite ones ignored).
    radius : float
        How far outside the points' box a landmark may lie and still reach them.
    what : str
        The points' name in the error (their file).

    Raises
    ------
    InputError
        Naming both bounds, when no landmark lies within ``radius`` of the points' box.
    """
    src = np.asarray(source, dtype=np.float64)
    P = np.asarray(points, dtype=np.float64)
    P = P[np.isfinite(P).all(axis=1)]
    if not len(P):
        raise InputError(f"{what}: no finite points to check the fit on")
    lo, hi = P.min(axis=0), P.max(axis=0)
    inside = np.all((src >= lo - radius) & (src <= hi + radius), axis=1)
    if not inside.any():
        slo, shi = src.min(axis=0), src.max(axis=0)
        raise InputError(
            f"landmarks: all {len(src)} lie outside {what}'s bounds: landmarks {fmt(slo)} .. {fmt(shi)}, "
            f"{what} {fmt(lo)} .. {fmt(hi)} (grown by the radius {radius:.6g}); are they in another CRS (--crs)?"
        )


def landmarks_crs(landmarks: Any, crs: Any = None, scan: Any = None) -> tuple[Any, str | None]:
    """Landmarks given in another CRS than the scan, in the scan's coordinates.

    Parameters
    ----------
    landmarks : Landmarks
        See :mod:`metadeform.io.landmarks`.
    crs : str, optional
        The CRS of the landmarks (any pyproj input; ``--crs``). None: the scan's own coordinates.
    scan : str or os.PathLike, optional
        The scan (``--check-on``): when it records its CRS (LAS/LAZ/COPC), the landmarks are
        converted into it (:func:`metadeform.crs.transform`, heights by the ratio of the vertical
        units).

    Returns
    -------
    landmarks : Landmarks
        In the scan's CRS where it is known, else as given.
    spec_crs : str or None
        The spec's ``"crs"``: the scan's CRS (its EPSG code, else its WKT) after a conversion,
        ``crs`` itself when the scan records none (``metadeform deform`` then converts the scan's
        coordinates), None without ``crs``.

    Raises
    ------
    SpecError
        ``--crs`` that is not a CRS.
    InputError
        Longitude/latitude landmarks with no projected scan CRS to convert them into; what
        cannot be converted.
    """
    if crs is None:
        return landmarks, None
    from . import crs as mdcrs
    from .io.landmarks import Landmarks

    given = mdcrs.parse_crs(crs, "--crs", "--crs")
    to = mdcrs.read_crs(scan) if scan is not None else None
    if to is None:
        if given.geographic:
            raise InputError(
                f"--crs: {given.label} is longitude/latitude in degrees, which the fit's radius and offsets would be "
                "too; give --check-on a scan that records its projected CRS (the landmarks are converted into it)"
            )
        return landmarks, str(crs)
    t = mdcrs.transform(given, to)
    out = Landmarks(landmarks.names, t.to_spec(landmarks.source), t.to_spec(landmarks.target))
    return out, to.code or to.crs.to_wkt()
