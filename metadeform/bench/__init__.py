"""The benchmark table (``metadeform bench``): timings measured in one run, medians and ratios.

One module per section, each with ``rows(sizes, repeat) -> list of dict``:

==========  ==================================================================================
``core``     the deformer against numpy (same formula) and the numpy copy floor
``vdb``      OpenVDB baking (time, memory) and grid sampling against Open3D's exact distances
``open3d``   Open3D round trips (tensor and legacy point clouds, normals by the Jacobian)
``meshlab``  the pymeshlab MeshSet adapter and the ``.mlx`` filter script (metadeform-meshlab)
``io``       streaming large files (PLY, LAS, LAZ): peak RSS and time against a plain read and write
``batch``    metadeform batch: jobs=1, jobs=2, a local Dask cluster, and the bake shared by a batch
``solve``    the exact solve against K (10 to 10,000 landmarks) and the deformation with solved offsets
``blender``  Blender's Hook and Warp modifiers (bpy, SMOOTH falloff) against the equal point constraints
``edit``     ``metadeform edit``: an edit to the new positions sent (1e6 preview points) against the deformer call
==========  ==================================================================================

``sizes`` (``--sizes``) and ``repeat`` (``--repeat``) reach every section; ``sizes=None`` lets each
section use its own default point counts. The sections that write files (``io``, ``batch``) also take
``work_dir``, the directory they write in (:func:`metadeform.bench._scratch.resolve`).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence
from typing import TextIO

import numpy as np

from ._timing import SHORT_ROUNDS, SHORT_S, time_median
from .core import numpy_point_deform

__all__ = ["run_bench", "numpy_point_deform", "time_median", "SECTIONS"]

#: Section names, in the order they run.
SECTIONS = ("core", "vdb", "meshlab", "open3d", "io", "batch", "solve", "blender", "edit")
#: The sections that write their files in ``work_dir``.
_FILE_SECTIONS = ("io", "batch")


def _print_rows(title: str, rows: list[dict], out: TextIO):
    out.write(f"\n## {title}\n\n")
    if not rows:
        out.write("(no rows)\n")
        return
    cols = list(dict.fromkeys(k for r in rows for k in r))
    out.write("| " + " | ".join(cols) + " |\n|" + "|".join("---" for _ in cols) + "|\n")
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        out.write("| " + " | ".join(cells) + " |\n")


def _write_json(path: str | os.PathLike, machine: str, result: dict) -> None:
    import json

    from ..io import atomic_path

    with atomic_path(os.fspath(path)) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump({"machine": machine, "sections": result}, fh, indent=1, default=float)


def run_bench(
    sizes: Sequence[int] | None = None,
    repeat: int = 5,
    sections: Sequence[str] | None = None,
    out: TextIO = sys.stdout,
    json_path: str | os.PathLike | None = None,
    work_dir: str | os.PathLike | None = None,
) -> dict:
    """Run the benchmark table and print it as Markdown.

    Parameters
    ----------
    sizes : sequence of int, optional
        Point counts for every section; None: each section's default (1e6 and 1e7 for the core).
    repeat : int
        Timed runs per case; the median is reported.
    sections : sequence of str, optional
        Subset of :data:`SECTIONS`; all by default.
    out : file
        Where to print.
    json_path : path, optional
        Also write ``{"machine": ..., "sections": {name: rows}}`` there as JSON (atomically),
        rewritten after each section.
    work_dir : path, optional
        Where the ``io`` and ``batch`` sections write their files; None: ``/dev/shm`` when it has
        room, else the temporary directory (see :mod:`metadeform.bench._scratch`). The directory
        and its file system are printed in the table's first line.

    Returns
    -------
    dict
        Section name -> rows.
    """
    import platform

    from ..errors import InputError, MissingDependencyError
    from . import _scratch

    want = list(sections or SECTIONS)
    unknown = [s for s in want if s not in SECTIONS]
    if unknown:
        raise InputError(f"sections: unknown {', '.join(map(repr, unknown))}; one of {', '.join(SECTIONS)}")
    if int(repeat) < 1:
        raise InputError(f"repeat: must be >= 1, got {repeat}")
    machine = (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, numpy {np.__version__}; "
        f"medians of up to {repeat} runs ({SHORT_ROUNDS * repeat} of a core, Open3D, Blender or OpenVDB sampling "
        f"run under {SHORT_S * 1e3:g} ms)"
    )
    files = None
    if any(s in _FILE_SECTIONS for s in want):
        files = _scratch.resolve(work_dir)
        machine += f"; files in {_scratch.describe(files)}"
    out.write(f"metadeform bench: {machine}\n")
    result = {}
    for name in SECTIONS:
        if name not in want:
            continue
        mod = importlib.import_module(f"{__name__}.{name}")
        try:
            kw = {"work_dir": files} if name in _FILE_SECTIONS else {}
            rows = mod.rows(sizes, int(repeat), **kw)
        except MissingDependencyError as exc:  # a section whose dependency is not installed here
            out.write(f"\n## {name}: skipped ({exc})\n")
            continue
        result[name] = rows
        if json_path is not None:
            _write_json(json_path, machine, result)
        if name == "core":
            mod.print_rows(rows, out)
        else:
            _print_rows(name, rows, out)
        out.flush()
    return result
