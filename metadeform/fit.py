"""Landmark fitting (beyond the paper; ``metadeform fit``): a warp that moves measured points onto
where they belong.

One point constraint per landmark pair, offset = target - source, solved by
:func:`metadeform.solve.solve_exact` (docs/paper.md, sections 11.5 and 11.6): each source moves
exactly onto its target.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._arrays import as_points64, fmt
from .errors import InputError, MetadeformWarning, SpecError, require
from .potentials import parse_potential
from .solve import MAX_CONDITION, SolveReport, solve_exact

__all__ = [
    "FitReport",
    "FoldedFitWarning",
    "auto_radius",
    "fit_landmarks",
    "landmarks_crs",
    "AUTO_SPACING",
    "AUTO_FOLD_MARGIN",
]

#: Multiple of the median nearest-neighbour spacing of the landmarks that ``radius="auto"`` uses.
AUTO_SPACING = 2.0
#: Multiple of (largest landmark displacement x the potential's largest slope) under which
#: ``radius="auto"`` never goes (a single constraint of that radius cannot fold).
AUTO_FOLD_MARGIN = 2.0


class FoldedFitWarning(MetadeformWarning):
    """The fitted warp folds space (det J <= 0) at some landmarks or check points."""


@dataclass(frozen=True)
class FitReport:
    """What :func:`fit_landmarks` made.

    Attributes
    ----------
    spec : dict
        A plain spec (point constraints with the solved offsets, no ``"solve"`` key).
    solve : SolveReport
    radius : float
        The influence radius of every landmark, world units.
    min_det : float
        Smallest det J at the landmarks and check points.
    folded_landmarks : (M,) int64 ndarray
        Indices of the landmarks where det J <= 0.
    folded_points : int
        Check points where det J <= 0.
    """

    spec: dict
    solve: SolveReport
    radius: float
    min_det: float
    folded_landmarks: np.ndarray
    folded_points: int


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


def fit_landmarks(
    source: Any,
    target: Any,
    *,
    radius: float | str = "auto",
    potential: Any = "wyvill",
    check_on: Any = None,
    max_condition: float = MAX_CONDITION,
    threads: int | None = None,
) -> FitReport:
    """Point constraints whose solved offsets move each source landmark exactly onto its target.

    Parameters
    ----------
    source, target : (K, 3) array_like
        Landmark positions, world units; the rows pair up.
    radius : float or "auto"
        Influence radius of every landmark, world units; ``"auto"``: :func:`auto_radius`.
    potential : str or dict
        Potential of the landmarks (``"wyvill"`` by default).
    check_on : (N, 3) array_like, optional
        More points where the fold check (det J <= 0) is made, e.g. the scan's vertices.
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
        Mismatched shapes, non-finite landmarks, a bad radius.
    SpecError
        Two landmarks with the same source, or an ill-conditioned system.
    """
    from .constraints import Point
    from .deformer import Deformer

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
    if isinstance(radius, str):
        if radius != "auto":
            raise InputError(f"radius: expected a number > 0 or 'auto', got {radius!r}")
        R = auto_radius(src, dst, potential)
    else:
        R = float(radius)
        if isinstance(radius, bool) or not (math.isfinite(R) and R > 0):
            raise InputError(f"radius: must be > 0, got {fmt(radius)}")
    _, first, inverse = np.unique(src, axis=0, return_index=True, return_inverse=True)
    dup = np.flatnonzero(first[inverse.reshape(-1)] != np.arange(len(src)))
    if dup.size:
        i = int(first[inverse.reshape(-1)][dup[0]])
        raise SpecError(f"source[{dup[0]}]: the same point as source[{i}] ({fmt(src[i])}); remove one of them")
    items = [Point(center=s, radius=R, offset=t - s, potential=potential) for s, t in zip(src, dst, strict=True)]
    report = solve_exact(items, max_condition=max_condition, threads=threads)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)  # the fold check below says it plainly
        d = Deformer(report.constraints, threads=threads)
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
    spec = {
        "description": f"landmark fit: {len(src)} landmarks, radius {R:.6g}, solved offsets (exact at the landmarks)",
        "constraints": [c.to_dict() for c in report.constraints],
    }
    return FitReport(spec, report, R, float(min_det), at.folded, folded_pts)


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
