""".vdb files: list, read and write float grids, with their metadata.

Writes are atomic (a temporary file in the target directory, renamed). Radii, voxel sizes and band
distances are world units.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from .._arrays import as_positive
from .._core import vdb as _cvdb
from ..errors import InputError
from ..io._atomic import atomic_path
from ..io._regular import check_regular
from .grid import Grid

__all__ = ["list_grids", "read_grid", "read_grids", "write_grids", "BAND_RTOL"]

#: Relative tolerance of the band check in :func:`read_grid`: band distances are stored in float32
#: (about 6e-8 relative), so a grid baked for radius R (band ``(ceil(R / v) + 1) v``) must be
#: accepted for that same R.
BAND_RTOL = 1e-6


def list_grids(path: str | os.PathLike) -> list[dict]:
    """Grids of a .vdb file: list of dicts with ``name``, ``type`` and ``class``."""
    return [{"name": n, "type": t, "class": c} for n, t, c in _cvdb.list_vdb(os.fspath(path))]


def read_grid(path: str | os.PathLike, grid: str | None = None, *, radius: float | None = None) -> Grid:
    """Read one float grid of a .vdb file as a constraint shape.

    Parameters
    ----------
    path : str or os.PathLike
        The .vdb file.
    grid : str or None
        Grid name; None: the file's only grid.
    radius : float or None
        Influence radius R (world units) the grid will serve. A foreign level set whose band is
        narrower than R + 1 voxel is rebuilt with a wider band; a grid baked by metadeform with a
        narrower band is an error.

    Returns
    -------
    Grid
        Grids baked by metadeform keep their mode (metadata ``metadeform_mode``); any other grid
        must be a level set and is read in volume mode.

    Raises
    ------
    FormatError
        Missing or corrupt file, a grid that is not a float grid or not a level set.
    InputError
        No grid of that name (the message lists the file's grids), or several grids and no name.
    """
    p = os.fspath(path)
    check_regular(p)  # a directory, a FIFO, a device: said so (the VDB library would block on a FIFO)
    h = _cvdb.read_vdb(p, grid or "", 0.0)
    if radius is not None:
        # every point within R must be inside the band, plus one voxel for the interpolation
        need = as_positive(radius, "radius") + h.voxel_size
        if h.band_distance < need * (1.0 - BAND_RTOL):
            h = _cvdb.read_vdb(p, grid or "", need)
    return Grid(h)


def read_grids(path: str | os.PathLike) -> tuple[list[Grid], dict]:
    """Read every grid of a .vdb file (float grids only).

    Returns
    -------
    grids : list of Grid
    metadata : dict
        The file's metadata.
    """
    hs, meta = _cvdb.read_vdb_all(os.fspath(path))
    return [Grid(h) for h in hs], dict(meta)


def write_grids(path: str | os.PathLike, grids: Sequence[Grid], metadata: dict | None = None) -> None:
    """Write grids to a .vdb file (atomically: a temporary file in the target directory, renamed).

    Parameters
    ----------
    path : str or os.PathLike
    grids : sequence of Grid
    metadata : dict or None
        File-level metadata (str, int, float or bool values).
    """
    p = os.fspath(path)
    hs = [g.handle for g in grids]
    if not hs:
        raise InputError("grids: nothing to write")
    names = [h.name for h in hs]
    if len(set(names)) != len(names):
        raise InputError(f"grids: names must be unique, got {names}")
    with atomic_path(p) as tmp:
        _cvdb.write_vdb(tmp, hs, dict(metadata or {}))
