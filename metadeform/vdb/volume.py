"""Volume deformation (``metadeform deform-volume``): resample float grids (level sets, fog
volumes) through the inverse of a deformation.

The output value at X is the input's trilinear sample at P, where P + d(P) = X is solved by
Newton's method from ``X - d(X)`` (the Jacobian J = I + sum_i dD_i grad f_i^T of paper eq. 3 is
analytic; with a spec's base, d(P) = B(P) - P + the sum and J = A + sum_i dD_i grad f_i^T,
docs/paper.md section 11.8). Tolerances are in voxels.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from .._arrays import as_positive, fmt
from .._core import vdb as _cvdb
from ..errors import InputError
from .files import read_grids, write_grids
from .grid import Grid

__all__ = ["DeformReport", "deform_grid", "deform_vdb"]


class DeformReport(dict):
    """Result of :func:`deform_grid`: ``voxels`` (output voxels solved), ``folded`` (voxels where
    the inverse map failed: no convergence or det J <= 0), ``max_iterations``, ``seconds``."""


def _deform_callable(deformer: Any) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    if callable(getattr(deformer, "displacement", None)) and callable(getattr(deformer, "jacobian", None)):

        def fn(P: np.ndarray):
            return (
                np.ascontiguousarray(deformer.displacement(P), dtype=np.float64),
                np.ascontiguousarray(deformer.jacobian(P), dtype=np.float64),
            )

        return fn
    if callable(deformer):
        return deformer
    raise InputError("deformer: expected a metadeform.Deformer (or a callable P -> (displacement, jacobian))")


def deform_grid(
    grid: Grid, deformer: Any, *, tol: float = 1e-3, max_iter: int = 30, on_fold: str = "count"
) -> tuple[Grid, DeformReport]:
    """Deform a grid (level set or fog volume) by resampling it through the inverse deformation.

    The output value at X is the input's trilinear sample at P, where P + d(P) = X is solved by
    Newton's method from ``X - d(X)``. Grid class, name, transform and metadata are kept; level
    sets are re-normalized (signed distance restored, band resized to the input's half-width).

    Parameters
    ----------
    grid : Grid
    deformer : metadeform.Deformer or callable
        Anything with ``displacement(P)`` -> (N, 3) and ``jacobian(P)`` -> (N, 3, 3)
        (the deformation's Jacobian I + dd/dP), or a callable ``P -> (displacement, jacobian)``.
    tol : float
        Newton tolerance on |P + d(P) - X|, voxels.
    max_iter : int
        Newton steps per voxel at most.
    on_fold : {"count", "error"}
        Where the map folds (Newton fails or det J <= 0), count the voxels (report["folded"]),
        or raise InputError.

    Returns
    -------
    grid : Grid
    report : DeformReport
    """
    if not isinstance(grid, Grid):
        raise InputError(f"grid: expected a metadeform.vdb.Grid, got {type(grid).__name__}")
    if on_fold not in ("count", "error"):
        raise InputError(f"on_fold: must be 'count' or 'error', got {fmt(on_fold)}")
    tol = as_positive(tol, "tol")
    if int(max_iter) < 1:
        raise InputError(f"max_iter: must be >= 1, got {fmt(max_iter)}")
    from ..deformer import Deformer

    t = time.perf_counter()
    if isinstance(deformer, Deformer):
        h, n, folded, iters = deformer._deform_grid(grid.handle, tol, int(max_iter))
    else:
        h, n, folded, iters = _cvdb.deform_grid(grid.handle, _deform_callable(deformer), tol, int(max_iter))
    report = DeformReport(voxels=int(n), folded=int(folded), max_iterations=int(iters), seconds=time.perf_counter() - t)
    if folded and on_fold == "error":
        raise InputError(
            f"deformer: the deformation folds over grid '{grid.name}': the inverse map failed at {folded} of {n} voxels"
        )
    return Grid(h), report


def deform_vdb(
    deformer: Any,
    in_path: str | os.PathLike,
    out_path: str | os.PathLike,
    *,
    tol: float = 1e-3,
    max_iter: int = 30,
    on_fold: str = "count",
) -> list[DeformReport]:
    """Deform every grid of a .vdb file and write the result (atomically); file metadata is kept.

    Parameters
    ----------
    deformer : metadeform.Deformer, spec dict or spec path
    in_path, out_path : str or os.PathLike
    tol, max_iter, on_fold
        As for :func:`deform_grid`.

    Returns
    -------
    list of DeformReport
        One per grid, with ``name`` added.
    """
    from ..deformer import as_deformer

    deformer = as_deformer(deformer)
    grids, meta = read_grids(in_path)
    out, reports = [], []
    for g in grids:
        ng, rep = deform_grid(g, deformer, tol=tol, max_iter=max_iter, on_fold=on_fold)
        rep["name"] = g.name
        out.append(ng)
        reports.append(rep)
    write_grids(out_path, out, meta)
    return reports
