"""OpenVDB distance grids: arbitrary surfaces, volumes and point sets as constraints; deformed volumes.

The distance from a point to an arbitrary shape (a triangle mesh, a point set, a level set made in
Houdini or Blender) is baked once into a narrow-band OpenVDB float grid and then sampled per point
(trilinear interpolation, in C++, one accessor per thread).

=================  ====================================================================
``grid``           :class:`Grid`, the handle of one float grid, and its sampling
``bake``           voxel size, band, memory estimate, cache; :func:`bake_mesh`, :func:`bake_points`
``files``          ``.vdb`` files: :func:`list_grids`, :func:`read_grid`, :func:`read_grids`,
                   :func:`write_grids`
``volume``         :func:`deform_grid`, :func:`deform_vdb` (``metadeform deform-volume``)
=================  ====================================================================

The constraint kinds that use these grids (``mesh``, ``points``, ``vdb``) are
:class:`metadeform.Mesh`, :class:`metadeform.Points` and :class:`metadeform.Vdb`
(:mod:`metadeform.constraints.grid`); they are also importable from here.

Units: voxel sizes, radii, distances and grid values are in world units; band half-widths are in
voxels (one voxel = ``voxel_size`` world units).

Command line::

    metadeform bake SPEC -o baked.vdb          # every mesh/points constraint of SPEC, baked
    metadeform deform-volume SPEC in.vdb -o out.vdb
"""

from __future__ import annotations

from typing import Any

from ..io.shapes import load_mesh, load_points
from .bake import (
    DEFAULT_MEMORY_LIMIT,
    bake_mesh,
    bake_mesh_file,
    bake_points,
    bake_points_file,
    band_voxels,
    default_voxel_size,
    estimate_mesh_memory,
    estimate_points_memory,
    memory_limit,
)
from .files import list_grids, read_grid, read_grids, write_grids
from .grid import Grid
from .volume import DeformReport, deform_grid, deform_vdb

__all__ = [
    "Mesh",
    "Points",
    "Vdb",
    "Grid",
    "DeformReport",
    "DEFAULT_MEMORY_LIMIT",
    "default_voxel_size",
    "band_voxels",
    "memory_limit",
    "estimate_mesh_memory",
    "estimate_points_memory",
    "bake_mesh",
    "bake_points",
    "bake_mesh_file",
    "bake_points_file",
    "load_mesh",
    "load_points",
    "list_grids",
    "read_grid",
    "read_grids",
    "write_grids",
    "deform_grid",
    "deform_vdb",
]


def __getattr__(name: str) -> Any:
    # The grid constraint kinds live in metadeform.constraints.grid, which imports this package;
    # they are looked up on first use here to keep the import order one way.
    if name in ("Mesh", "Points", "Vdb", "GRID_KINDS"):
        from ..constraints import grid

        return getattr(grid, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
