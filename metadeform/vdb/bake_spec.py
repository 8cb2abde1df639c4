"""Bake every mesh and points constraint of a spec: ``metadeform bake`` (a spec-level tool over
:mod:`metadeform.vdb.bake`, which knows grids and shapes, not specs)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from .._arrays import as_positive
from ..constraints.grid import Mesh, Points
from ..errors import SpecError
from ..spec import load_spec, parse_constraints, spec_dir
from .grid import Grid

__all__ = ["bake_spec"]


def bake_spec(
    spec: Any, *, voxel_size: float | None = None, on_baked: Callable[[int, Any, Grid, float], None] | None = None
) -> list[Grid]:
    """Bake every mesh and points constraint of a spec (``metadeform bake``).

    The whole spec is checked first (the constraint classes), so a typo in the last constraint is
    reported before a long bake of the first.

    Parameters
    ----------
    spec : dict, str or os.PathLike
        A spec, or the path of a ``.json`` / ``.toml`` spec file.
    voxel_size : float or None
        World units, for the constraints that give none; None: :func:`default_voxel_size`.
    on_baked : callable, optional
        Called as ``on_baked(index, constraint, grid, seconds)`` after each bake.

    Returns
    -------
    list of Grid
        Named ``constraints[i]`` after their spec entries.

    Raises
    ------
    SpecError
        An invalid spec, or one without mesh or points constraints.
    """
    doc = load_spec(spec)
    if voxel_size is not None:
        v = as_positive(voxel_size, "voxel_size")
        items = doc.get("constraints")
        if isinstance(items, list):
            doc = dict(
                doc,
                constraints=[
                    dict(c, voxel_size=v)
                    if isinstance(c, dict) and c.get("kind") in ("mesh", "points") and "voxel_size" not in c
                    else c
                    for c in items
                ],
            )
    constraints = parse_constraints(doc, base_dir=spec_dir(spec))
    grids = []
    for i, c in enumerate(constraints):
        if not isinstance(c, (Mesh, Points)):
            continue
        t = time.perf_counter()
        g = c.grid(f"constraints[{i}]")
        g.name = f"constraints[{i}]"
        grids.append(g)
        if on_baked is not None:
            on_baked(i, c, g, time.perf_counter() - t)
    if not grids:
        where = os.fspath(spec) if isinstance(spec, (str, os.PathLike)) else "spec"
        raise SpecError(f"{where}: no mesh or points constraints to bake")
    return grids
