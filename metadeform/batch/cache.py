"""Baking once per batch: the content-addressed grid cache in ``OUTDIR/.metadeform/``.

Every ``mesh`` and ``points`` constraint of the spec is baked (:mod:`metadeform.vdb`) in the
parent process, once, into ``OUTDIR/.metadeform/<key>.vdb``, where ``key`` is the sha256 of

* the source: the sha256 of the shape file's bytes, or of the inline arrays (shape and bytes);
* the voxel size (world units; the constraint's, or the default one derived from the radius and
  the shape's size), the band (voxels), the mode (``surface`` / ``volume``) and the radius
  (world units).

A later batch with the same shape and parameters finds the file and bakes nothing. The spec the
workers get (:attr:`Prepared.spec`) replaces each baked constraint by a ``vdb`` constraint on its
file with the same radius, offset, potential and plateau, so workers only read the grid (once per
worker process). Relative file paths of the other constraints are made absolute (workers may run
in another folder or on another machine of a shared file system).

``"exact": true`` mesh constraints are not baked: their distances come from Open3D's
``RaycastingScene``, which each worker process builds once, on its first file, from the mesh file
(path made absolute) or the inline arrays.

Nothing is written before the whole spec is checked and every bake has succeeded
(:func:`prepare` bakes in memory, :func:`write` writes the files).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constraints.grid import Mesh, Points, Vdb
from ..deformer import Deformer, FoldWarning
from ..errors import FormatError, InputError, SpecError
from ..io.shapes import load_mesh, load_points
from ..spec import load_spec, parse_constraints, spec_base, spec_dir
from ..transform import base_spec
from ..vdb.bake import bake_mesh, bake_points, band_voxels, default_voxel_size, extent, hash_arrays
from ..vdb.files import read_grid, write_grids
from ..vdb.grid import Grid
from . import storage

__all__ = ["CACHE_DIR", "Baked", "Prepared", "prepare", "write", "spec_sha256"]

#: The cache folder inside OUTDIR.
CACHE_DIR = ".metadeform"


@dataclass
class Baked:
    """One baked constraint.

    Attributes
    ----------
    index : int
        Its index in the spec's ``constraints``.
    kind : str
        ``"mesh"`` or ``"points"``.
    path : str
        The cache file (``OUTDIR/.metadeform/<key>.vdb``).
    cached : bool
        True when the file was there already (nothing baked).
    seconds : float
        Bake time (0 when cached).
    voxel_size : float
        World units.
    band : float
        Voxels.
    """

    index: int
    kind: str
    path: str
    cached: bool
    seconds: float
    voxel_size: float
    band: float
    grid: Grid | None = field(default=None, repr=False)


@dataclass
class Prepared:
    """A spec ready for the workers.

    Attributes
    ----------
    spec : dict
        The workers' spec: plain JSON values, baked constraints as ``vdb`` constraints on their
        cache files, every file path absolute.
    baked : list of Baked
    identity : dict
        What the outputs depend on, for :func:`spec_sha256`: the workers' spec with every file
        named by its content (cache key or sha256) instead of its path.
    """

    spec: dict
    baked: list[Baked]
    identity: dict


def _file_sha(path: str, where: str | None = None) -> str:
    try:
        return storage.sha256(path)  # a local file that is not a regular file is refused by its stat
    except FormatError as exc:
        raise FormatError(f"{where}: {exc}" if where else str(exc)) from None


def _key(kind: str, source: str, voxel_size: float, band: float, mode: str, radius: float) -> str:
    doc = {"kind": kind, "source": source, "voxel_size": voxel_size, "band": band, "mode": mode, "radius": radius}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _read_cached(path: str, radius: float) -> Grid | None:
    """The grid of an existing cache file, or None when there is none (or it cannot be read)."""
    if not storage.exists(path):
        return None
    with storage.local_input(path) as local:
        try:
            return read_grid(local, radius=radius)
        except Exception:  # a damaged cache file is baked again
            return None


def _bake_one(i: int, c: Any, cache_dir: str) -> tuple[Baked, dict]:
    """Bake (or find) one mesh/points constraint; returns it and its workers' spec entry."""
    where = f"constraints[{i}] ({c.kind})"
    R = c._radius()
    try:
        if isinstance(c, Mesh):
            mode = c.mode
            if c.vertices is not None:
                V, F = c.vertices, c.faces
                source = hash_arrays(V, F)
            else:
                path = c._resolve(where)
                source = _file_sha(path)
                V, F = load_mesh(path)
            shape = V
        else:
            mode = "surface"
            if c.points is not None:
                shape = c.points
                source = hash_arrays(shape)
            else:
                path = c._resolve(where)
                source = _file_sha(path)
                shape = load_points(path)
        if len(shape) == 0:
            raise InputError("empty shape")
        v = float(c.voxel_size) if c.voxel_size is not None else default_voxel_size(R, extent(shape))
        band = band_voxels(R, v)
        key = _key(c.kind, source, v, band, mode, R)
        target = storage.join(cache_dir, f"{key}.vdb")
        grid = _read_cached(target, R)
        cached, seconds = grid is not None, 0.0
        if grid is None:
            t = time.perf_counter()
            if isinstance(c, Mesh):
                grid = bake_mesh(V, F, radius=R, mode=mode, voxel_size=v, source_hash=source, cache=False)
            else:
                grid = bake_points(shape, radius=R, voxel_size=v, source_hash=source, cache=False)
            seconds = time.perf_counter() - t
            grid.name = "distance"
    except (InputError, SpecError) as exc:
        raise SpecError(f"{where}: {exc}") from None
    except FormatError as exc:
        raise FormatError(f"{where}: {exc}") from None
    d = c.to_dict()
    entry = {"kind": "vdb", "path": target, **{k: d[k] for k in ("radius", "offset", "potential", "plateau") if k in d}}
    baked = Baked(i, c.kind, target, cached, seconds, v, band, None if cached else grid)
    return baked, entry


def prepare(
    spec: dict | str | os.PathLike, cache_dir: str, *, on_baked: Callable[[Baked], None] | None = None
) -> Prepared:
    """Check a spec and bake its mesh and points constraints (in memory; nothing is written).

    Parameters
    ----------
    spec : dict, str or os.PathLike
        A spec, or the path of a ``.json`` / ``.toml`` spec file (relative paths inside are
        resolved against its folder).
    cache_dir : str
        ``OUTDIR/.metadeform`` (a folder or a URL); existing cache files are reused.
    on_baked : callable, optional
        Called with each :class:`Baked` as soon as it is ready.

    Returns
    -------
    Prepared

    Raises
    ------
    SpecError, FormatError, ResourceError
        An invalid spec, a shape file that cannot be read, a bake over the memory limit.
    """
    doc = load_spec(spec)
    base = spec_dir(spec)
    constraints = parse_constraints(doc, base_dir=base)
    # The constraints that are not baked are checked now, by the core (degenerate geometry),
    # Open3D (exact meshes) or OpenVDB (vdb files); fold warnings come once, from the workers'
    # spec (see metadeform.batch.run).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FoldWarning)
        Deformer([c for c in constraints if not _baked(c)]).bounds()
    entries: list[dict] = []
    identity: list[dict] = []
    baked: list[Baked] = []
    for i, c in enumerate(constraints):
        if _baked(c):
            b, entry = _bake_one(i, c, cache_dir)
            baked.append(b)
            if on_baked is not None:
                on_baked(b)
            entries.append(entry)
            identity.append(dict(entry, path="cache:" + os.path.basename(b.path)[: -len(".vdb")]))
            continue
        entry = c.to_dict()
        ident = dict(entry)
        if isinstance(c, (Mesh, Vdb)) and c.path is not None:
            where = f"constraints[{i}] ({c.kind})"
            entry["path"] = os.path.abspath(c._resolve(where))
            ident["path"] = "sha256:" + _file_sha(entry["path"], where)
        entries.append(entry)
        identity.append(ident)
    # the spec's mask (metadeform.mask) travels to the workers and is part of the spec's identity
    # and so does its crs (metadeform.crs), and its base as the matrix it stands for (a keyed
    # base taken at the spec's first key time, as the constraints are)
    top = {k: doc[k] for k in ("mask", "crs") if doc.get(k) is not None}
    base_matrix = spec_base(doc)
    if base_matrix is not None:
        top["base"] = base_spec(base_matrix)
    return Prepared({"constraints": entries, **top}, baked, {"constraints": identity, **top})


def _baked(c: Any) -> bool:
    return isinstance(c, Points) or (isinstance(c, Mesh) and not c.exact)


def write(prepared: Prepared) -> None:
    """Write the grids :func:`prepare` baked into their cache files (atomically; folders made)."""
    for b in prepared.baked:
        if b.grid is None:
            continue
        meta = {"metadeform_cache": "metadeform batch", "metadeform_constraint": f"constraints[{b.index}]"}
        if storage.is_url(b.path):
            with tempfile.TemporaryDirectory(prefix="metadeform-bake-") as d:
                local = os.path.join(d, "grid.vdb")
                write_grids(local, [b.grid], meta)
                with open(local, "rb") as f:
                    storage.write_bytes(b.path, f.read())
        else:
            folder = os.path.dirname(b.path)
            try:
                os.makedirs(folder, exist_ok=True)
            except OSError as exc:
                raise InputError(f"{folder}: cannot create: {exc.strerror or exc}") from None
            write_grids(b.path, [b.grid], meta)
        b.grid = None


def spec_sha256(prepared: Prepared, options: dict[str, Any]) -> str:
    """sha256 of what a batch's outputs depend on: the spec as the workers run it (files by
    content) and the options that change outputs (``options``, plain JSON values)."""
    doc = {"spec": prepared.identity, "options": options}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=_plain).encode()).hexdigest()


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")
