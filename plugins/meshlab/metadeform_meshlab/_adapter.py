"""Deform the current mesh of a pymeshlab MeshSet, in place, keeping everything else."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from typing import Any

import numpy as np

from metadeform.errors import InputError, require

__all__ = ["deform_meshset", "bench_rows"]

#: Custom per-vertex attributes used to hand the new coordinates and normals to MeshLab's filters.
_POS = ("md_px", "md_py", "md_pz")
_NRM = ("md_nx", "md_ny", "md_nz")


def _pymeshlab():
    return require("pymeshlab", "metadeform_meshlab", "pip install pymeshlab")


def _as_deformer(deformer: Any):
    import metadeform

    if isinstance(deformer, metadeform.Deformer):
        return deformer
    if callable(deformer) and hasattr(deformer, "jacobian"):
        return deformer
    return metadeform.Deformer.from_spec(deformer)


@contextlib.contextmanager
def _quiet():
    """Silence MeshLab's C++ chatter on stdout (``Reading filter with name ...``)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # pragma: no cover - redirected streams
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
        yield
    finally:
        _flush_c_stdio()  # MeshLab writes through C stdio; flush it into /dev/null
        os.dup2(saved, fd)
        os.close(saved)


def _flush_c_stdio() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - non-POSIX
        pass


def transformed_normals(deformer: Any, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Normals carried through the deformation: ``J^-T n``, renormalized.

    Parameters
    ----------
    deformer : Deformer
        The deformation.
    points : (N, 3) float64 ndarray
        Undeformed positions, world units.
    normals : (N, 3) float64 ndarray
        Normals at ``points``.

    Returns
    -------
    (N, 3) float64 ndarray
        Unit normals of the deformed surface (zero where the input normal was zero).
    """
    jac = np.asarray(deformer.jacobian(points), dtype=np.float64)
    # J^-T n solves J^T y = n
    y = np.linalg.solve(np.transpose(jac, (0, 2, 1)), normals[:, :, None])[:, :, 0]
    length = np.linalg.norm(y, axis=1)
    ok = length > 0
    y[ok] /= length[ok, None]
    y[~ok] = 0.0
    return y


def deform_meshset(ms: Any, deformer: Any, *, mesh_id: int | None = None, normals: bool = True):
    """Deform a mesh of a :class:`pymeshlab.MeshSet` in place.

    Only the vertex positions (and, with ``normals=True``, the vertex normals) change: faces,
    vertex and face colors, quality, selections, texture coordinates, textures and custom
    attributes are kept, because the new positions are applied with MeshLab's own
    ``compute_coord_by_function`` filter instead of rebuilding the mesh. This makes the call
    usable between MeshLab filters in a script.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
        The mesh set; its current mesh (or ``mesh_id``) is deformed.
    deformer : Deformer, dict, str or os.PathLike
        A :class:`metadeform.Deformer`, or a spec (dict, ``.json`` or ``.toml`` path).
    mesh_id : int, optional
        Mesh to deform; it becomes the current mesh. Default: the current mesh.
    normals : bool
        If True (default) the vertex normals are transformed by the inverse transpose of the
        deformation's Jacobian and renormalized; if False MeshLab's recomputed (area-weighted)
        normals are kept. Face normals are always recomputed from the deformed geometry.

    Returns
    -------
    pymeshlab.Mesh
        The deformed mesh.

    Notes
    -----
    Six double-precision custom vertex attributes, ``md_px, md_py, md_pz, md_nx, md_ny, md_nz``,
    carry the new positions and normals into MeshLab and stay on the mesh (MeshLab has no filter
    that removes a custom attribute); they hold the deformed positions and normals.
    """
    pymeshlab = _pymeshlab()
    if not isinstance(ms, pymeshlab.MeshSet):
        raise InputError(f"ms: expected a pymeshlab.MeshSet, got {type(ms).__name__}")
    d = _as_deformer(deformer)
    if mesh_id is not None:
        if not ms.mesh_id_exists(int(mesh_id)):
            raise InputError(f"mesh_id: no mesh with id {mesh_id} in the MeshSet")
        ms.set_current_mesh(int(mesh_id))
    if ms.mesh_number() == 0:
        raise InputError("ms: the MeshSet holds no mesh")
    m = ms.current_mesh()
    if m.vertex_number() == 0:
        return m
    if not m.is_compact():
        m.compact()
    points = np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64)
    new = np.asarray(d(points), dtype=np.float64)
    for k, name in enumerate(_POS):
        m.add_vertex_custom_scalar_attribute(np.ascontiguousarray(new[:, k]), name)
    if normals:
        nrm = transformed_normals(d, points, np.asarray(m.vertex_normal_matrix(), dtype=np.float64))
        for k, name in enumerate(_NRM):
            m.add_vertex_custom_scalar_attribute(np.ascontiguousarray(nrm[:, k]), name)
    ms.compute_coord_by_function(x=_POS[0], y=_POS[1], z=_POS[2], onselected=False)
    if normals:
        ms.compute_normal_by_function_per_vertex(x=_NRM[0], y=_NRM[1], z=_NRM[2], onselected=False)
    return ms.current_mesh()


# --------------------------------------------------------------------------------------------
# benchmark
# --------------------------------------------------------------------------------------------
def _grid_mesh(n_side: int):
    """A wavy (n_side x n_side)-vertex grid surface in [-1, 1]^2, as (V, F)."""
    u = np.linspace(-1.0, 1.0, n_side)
    X, Y = np.meshgrid(u, u, indexing="ij")
    Z = 0.1 * np.sin(3.0 * X) * np.cos(2.0 * Y)
    V = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange(n_side * n_side, dtype=np.int32).reshape(n_side, n_side)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, e], 1)])
    return V, F


def _bench_spec() -> dict:
    return {"constraints": [
        {"kind": "point", "center": [-0.5, -0.5, 0.0], "radius": 0.4, "offset": [0.0, 0.0, 0.2]},
        {"kind": "point", "center": [0.5, 0.5, 0.0], "radius": 0.3, "offset": [0.05, 0.0, 0.1],
         "potential": "murakami"},
        {"kind": "segment", "start": [-0.8, 0.6, 0.0], "end": [0.2, 0.8, 0.0], "radius": 0.25,
         "offset": [0.0, 0.0, 0.15]},
        {"kind": "polyline", "points": [[0.6, -0.8, 0.0], [0.7, -0.2, 0.05], [0.9, 0.1, 0.0]],
         "radius": 0.2, "offset": [0.0, 0.05, -0.1]},
        {"kind": "triangle", "vertices": [[-0.2, -0.9, 0.1], [0.3, -0.9, 0.1], [0.0, -0.5, 0.1]],
         "radius": 0.25, "offset": [0.0, 0.0, 0.1]},
        {"kind": "sphere", "center": [0.0, 0.0, 0.0], "sphere_radius": 0.15, "radius": 0.4,
         "offset": [0.0, 0.0, 0.2], "plateau": 0.05},
        {"kind": "box", "center": [-0.6, 0.0, 0.0], "half_extents": [0.1, 0.2, 0.1], "radius": 0.3,
         "offset": [0.0, 0.0, -0.15]},
        {"kind": "capsule", "start": [0.2, 0.3, 0.0], "end": [0.6, 0.0, 0.0], "capsule_radius": 0.05,
         "radius": 0.2, "offset": [0.0, 0.0, 0.1], "potential": "nishimura"},
    ]}


def bench_rows(n_vertices: int = 1_000_000, repeat: int = 3) -> list[dict]:
    """Time the MeshSet adapter against the ``.mlx`` filter-script route.

    A wavy grid surface of about ``n_vertices`` vertices is deformed by 8 constraints (point x2,
    segment, polyline, triangle, sphere, box, capsule) three ways: the bare
    :class:`metadeform.Deformer` call on the vertex array, :func:`deform_meshset` (deformer plus
    Jacobian normals plus the MeshLab filters that apply them), and the MeshLab filter script
    written by :func:`metadeform.mlx.write_mlx` applied with ``apply_filter_script``.

    Parameters
    ----------
    n_vertices : int
        Approximate vertex count (rounded to a square grid).
    repeat : int
        Timings are the median of ``repeat`` runs (set-up, such as building the MeshSet, not timed).

    Returns
    -------
    list of dict
        One row per route: ``benchmark``, ``method``, ``n_points``, ``n_constraints``,
        ``seconds``, ``points_per_second`` and ``max_abs_diff`` (largest coordinate difference
        from the bare Deformer result, world units).
    """
    import metadeform
    from metadeform.mlx import mlx_passes, write_mlx

    pymeshlab = _pymeshlab()
    side = max(2, int(round(np.sqrt(n_vertices))))
    V, F = _grid_mesh(side)
    spec = _bench_spec()
    d = metadeform.Deformer.from_spec(spec)
    n = len(V)
    rows: list[dict] = []

    def row(method: str, seconds: float, result: np.ndarray, ref: np.ndarray, **extra) -> None:
        rows.append({"benchmark": "meshlab", "method": method, "n_points": n,
                     "n_constraints": len(spec["constraints"]), "seconds": seconds,
                     "points_per_second": n / seconds if seconds > 0 else float("inf"),
                     "max_abs_diff": float(np.abs(result - ref).max()), **extra})

    def timed(run, setup=lambda: None):
        """Median seconds of run(setup()) over `repeat` runs (set-up not timed), and its last result."""
        times, result = [], None
        for _ in range(repeat):
            state = setup()
            t = time.perf_counter()
            with _quiet():
                result = run(state)
            times.append(time.perf_counter() - t)
        return float(np.median(times)), result

    def fresh_meshset():
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(V, F))
        return ms

    seconds, ref = timed(lambda _: d(V))
    row("Deformer(points)", seconds, ref, ref)

    def adapter(ms):
        deform_meshset(ms, d)
        return ms.current_mesh().vertex_matrix()

    seconds, out = timed(adapter, fresh_meshset)
    row("deform_meshset (adapter)", seconds, out, ref)

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mlx")
        write_mlx(d, path)
        n_filters = len(mlx_passes(d)[0]) + 1

        def script(ms):
            ms.load_filter_script(path)
            ms.apply_filter_script()
            return ms.current_mesh().vertex_matrix()

        seconds, out = timed(script, fresh_meshset)
    row(".mlx filter script", seconds, out, ref, n_filters=n_filters)
    return rows
