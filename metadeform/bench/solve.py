"""Exact-solve section of ``metadeform bench``: the cost of ``"solve": "exact"`` against the number
of landmarks K, and the deformation speed with the solved offsets."""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Sequence

import numpy as np

from ..constraints import Point, Segment
from ..deformer import Deformer
from ..errors import MetadeformWarning
from ..fit import fit_landmarks
from ..solve import solve_exact
from ._timing import interleaved, time_median

__all__ = ["rows", "landmarks"]

#: Landmark counts of the solve rows.
COUNTS = (10, 100, 1_000, 10_000)


def landmarks(k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """K landmarks uniform in the unit cube and their targets: a smooth displacement field
    (amplitude 0.01, a wavelength about twice the cube), world units."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(0.0, 1.0, (k, 3))
    return src, src + 0.01 * np.sin(3.0 * src[:, [1, 2, 0]])


def rows(sizes: Sequence[int] | None = None, repeat: int = 5) -> list[dict]:
    """Rows of the solve section.

    * ``fit``: :func:`metadeform.fit.fit_landmarks` (radius ``"auto"``) for K = 10 to 10,000
      landmarks: the solve's wall time (median of up to ``repeat`` runs within a time budget), its
      method, condition number, nonzeros of A and worst residual at the landmarks (the deformer
      with the solved offsets evaluated there, world units, in a cube of side 1);
    * ``deform``: the deformation of N random points of the cube with those solved offsets, in
      million points per second, and its time against the same constraints with the offsets as
      asked (the paper's sum; timed round robin);
    * ``segments``: least squares for 100 overlapping segments (16 samples each).

    Parameters
    ----------
    sizes : sequence of int, optional
        Point counts of the deformation rows (default 1e6).
    repeat : int
        Timed runs per case (median).
    """
    n_points = tuple(sizes) if sizes else (10**6,)
    out: list[dict] = []
    rng = np.random.default_rng(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)
        for k in COUNTS:
            src, dst = landmarks(k)
            fit = fit_landmarks(src, dst, base="none", leave_one_out=False)  # the local solve alone
            seconds = time_median(
                functools.partial(fit_landmarks, src, dst, base="none", leave_one_out=False),
                repeat=repeat,
                budget_s=20.0,
            )
            d = Deformer(fit.solve.constraints)
            asked = Deformer([Point(center=a, radius=fit.radius, offset=b - a) for a, b in zip(src, dst, strict=True)])
            err = float(np.abs(d(src) - dst).max())
            out.append(
                {
                    "case": "fit",
                    "K": k,
                    "radius": fit.radius,
                    "method": fit.solve.method,
                    "condition": fit.solve.condition,
                    "norm": fit.solve.norm,
                    "nonzeros": fit.solve.nonzeros,
                    "max error": err,
                    "min det J": fit.min_det,
                    "seconds": seconds,
                }
            )
            for n in n_points:
                P = rng.uniform(0.0, 1.0, (n, 3))
                t = interleaved({"solved": functools.partial(d, P), "asked": functools.partial(asked, P)}, repeat)
                out.append(
                    {
                        "case": "deform",
                        "K": k,
                        "points": n,
                        "seconds": t["solved"],
                        "Mpts/s": n / t["solved"] / 1e6,
                        "vs asked offsets": t["solved"] / t["asked"],
                    }
                )
        starts = rng.uniform(0.0, 1.0, (100, 3))
        segs = [
            Segment(start=a, end=a + rng.normal(0.0, 0.1, 3), radius=0.15, offset=rng.normal(0.0, 0.01, 3))
            for a in starts
        ]
        t0 = time.perf_counter()
        rep = solve_exact(segs)
        out.append(
            {
                "case": "segments",
                "K": len(segs),
                "method": rep.method,
                "condition": rep.condition,
                "norm": rep.norm,
                "nonzeros": rep.nonzeros,
                "max error": rep.residual,
                "seconds": time.perf_counter() - t0,
            }
        )
    return out
