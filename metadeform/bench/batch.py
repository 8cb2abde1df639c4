"""Batch section of ``metadeform bench``: ``metadeform.batch.run`` over 10 range scans with the local
pool (jobs=1, jobs=2) and a local Dask cluster, and the bake done once per batch.

The scans are binary PLY files of float32 positions, normals and intensity (like range scans), the
spec one mesh constraint (a UV sphere of 39,600 triangles, radius of influence 0.1 for a unit-sized
scan), so each file is streamed, its points sampled in the baked grid and its normals carried by the
Jacobian. Every timed batch is a whole ``run`` (worker start-up included) after one warm-up run.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import require
from . import _scratch
from ._timing import interleaved

__all__ = ["rows", "sphere_mesh", "write_scans"]

_FILES = 10
_RADIUS = 0.1


def sphere_mesh(center: Sequence[float], radius: float, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere: ``n`` rings of ``2 n`` vertices between the poles.

    Returns
    -------
    vertices : ((n - 1) * 2 n + 2, 3) float64 ndarray
        World units.
    faces : (4 n (n - 1), 3) int64 ndarray
        Triangles, outward.
    """
    m = 2 * n
    theta = np.linspace(0, np.pi, n + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, m, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1], ring, [0, 0, -1]]) * radius + np.asarray(center, dtype=np.float64)
    idx = 1 + np.arange((n - 1) * m).reshape(n - 1, m)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    quads = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    top = np.stack([np.zeros(m, np.int64), idx[0], np.roll(idx[0], -1)], -1)
    south = len(V) - 1
    bottom = np.stack([np.full(m, south), np.roll(idx[-1], -1), idx[-1]], -1)
    return V, np.concatenate([top, quads, bottom]).astype(np.int64)


def write_scans(folder: str, files: int, n: int, seed: int = 0) -> list[str]:
    """Write ``files`` binary PLY scans of ``n`` points each (float32 x, y, z, normals, intensity),
    uniform in the unit cube; returns their paths."""
    from .. import io

    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    paths = []
    for i in range(files):
        pts = rng.random((n, 3), dtype=np.float32)
        nrm = rng.normal(size=(n, 3)).astype(np.float32)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        g = io.Geometry(pts, nrm, attributes={"intensity": rng.random(n, dtype=np.float32)})
        p = os.path.join(folder, f"scan{i:02d}.ply")
        io.write(g, p)
        paths.append(p)
    return paths


#: Seconds after which a group of methods starts no new round (every round runs in practice).
_BUDGET = 900.0


def rows(sizes: Sequence[int] | None = None, repeat: int = 5, work_dir: str | None = None) -> list[dict]:
    """Benchmarks of ``metadeform batch``, as rows for ``metadeform bench``.

    * ``jobs=1``, ``jobs=2``: the local pool; ``speedup`` is jobs=1's time over the row's (target:
      jobs=2 at least 1.7 on 2 cores).
    * ``dask``: a ``LocalCluster`` of 2 worker processes of 1 thread, started and warmed by the same
      batch before each of its runs and closed after, untimed, so that it does not share
      the cores with the local pool's runs; ``vs jobs=2`` is its time over jobs=2's (target:
      at most 1.15).
    * ``bake once``: the same batch (jobs=2) with the mesh constraint and an empty cache (so it
      bakes), with the grid baked beforehand (a ``vdb`` constraint), and one bake alone;
      ``extra bakes`` = (mesh - vdb) / bake (target: at most 1, the bake is never repeated per
      file; a loop of ``metadeform deform`` calls bakes once per file, 10 here).

    The local pool's and Dask's runs are one round-robin group, the bake-once runs another
    (:func:`metadeform.bench._timing.interleaved`: medians, each method warmed up once).

    Parameters
    ----------
    sizes : sequence of int, optional
        Points per file (default 1e6); one set of rows per size.
    repeat : int
        Timed rounds of each group (medians).
    work_dir : path, optional
        Where the scans, outputs and cache are written (None: :func:`._scratch.resolve`'s default,
        a RAM file system when it has room).

    Returns
    -------
    list of dict
    """
    require("distributed", "metadeform bench (batch section)", "pip install 'metadeform[batch]'")
    from distributed import Client, LocalCluster

    from .. import batch, io
    from ..vdb import bake_mesh, write_grids

    out: list[dict] = []
    for n in tuple(int(s) for s in sizes) if sizes else (10**6,):
        root = tempfile.mkdtemp(prefix="metadeform-bench-batch-", dir=_scratch.resolve(work_dir))
        try:
            scans = os.path.join(root, "scans")
            write_scans(scans, _FILES, n)
            V, F = sphere_mesh([0.5, 0.5, 0.5], 0.3)
            mesh = os.path.join(root, "sphere.ply")
            io.write(io.Geometry(V, faces=F), mesh)
            common = {"radius": _RADIUS, "offset": [0.0, 0.0, 0.03]}
            spec_mesh = {"constraints": [{"kind": "mesh", "path": mesh, **common}]}
            grid = bake_mesh(V, F, radius=_RADIUS, cache=False)
            grid.name = "sphere"
            vdb = os.path.join(root, "sphere.vdb")
            write_grids(vdb, [grid])
            spec_vdb = {"constraints": [{"kind": "vdb", "path": vdb, **common}]}
            total = _FILES * n
            base = {"files": _FILES, "points/file": n}

            def batch_run(spec: dict, out_dir: str, **kw: Any) -> None:
                rows = batch.run(spec, [scans], out_dir, progress=False, **kw)
                bad = [r for r in rows if r["status"] != "ok"]
                if bad:
                    raise RuntimeError(f"bench batch: {bad[0]['error']}")

            shared = os.path.join(root, "out")  # the grid is baked by the warm-up run, then reused
            cold = os.path.join(root, "cold")

            def empty() -> None:  # an OUTDIR without a grid cache for each run, removed untimed
                shutil.rmtree(cold, ignore_errors=True)

            # The Dask cluster runs only around its own runs: started and warmed before each of them
            # (the same batch once, untimed: its workers have imported metadeform and hold the
            # deformer, as those of a cluster that has been up a while do), and closed before the
            # local pool's, whose two workers would otherwise share the 2 cores with its idle
            # scheduler and workers.
            live: dict[str, Any] = {}

            def open_cluster() -> None:
                close_cluster()
                live["cluster"] = LocalCluster(
                    n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
                )
                live["client"] = Client(live["cluster"], set_as_default=False)
                # warm, as a cluster that has run this batch before, then quiet
                batch.run(spec_mesh, [scans], shared, scheduler=live["client"], progress=False)
                time.sleep(0.5)

            def close_cluster() -> None:
                if not live:
                    return
                for k in ("client", "cluster"):
                    obj = live.pop(k, None)
                    if obj is not None:
                        obj.close()
                time.sleep(1.0)  # the workers' processes gone and the machine quiet again

            # untimed: the local pool's fork server started, the shared cache baked
            batch_run(spec_mesh, shared, jobs=2)
            try:
                t = interleaved(
                    {
                        "jobs=1": lambda: batch_run(spec_mesh, shared, jobs=1),
                        "jobs=2": lambda: batch_run(spec_mesh, shared, jobs=2),
                        "dask": lambda: batch_run(spec_mesh, shared, scheduler=live["client"]),
                    },
                    repeat,
                    budget_s=_BUDGET,
                    prepare={"jobs=1": close_cluster, "jobs=2": close_cluster, "dask": open_cluster},
                )
            finally:
                close_cluster()
            t1, t2, td = t["jobs=1"], t["jobs=2"], t["dask"]
            for case, tt, extra in (
                ("jobs=1", t1, {"speedup": 1.0}),
                ("jobs=2", t2, {"speedup": t1 / t2, "target": ">= 1.7 x jobs=1"}),
                ("dask, 2 workers", td, {"speedup": t1 / td, "vs jobs=2": td / t2, "target": "<= 1.15 x jobs=2"}),
            ):
                out.append(
                    {"case": case, **base, "runs": repeat, "seconds": tt, "Mpoints/s": total / tt / 1e6, **extra}
                )

            b = interleaved(
                {
                    "mesh": lambda: batch_run(spec_mesh, cold, jobs=2),
                    "vdb": lambda: batch_run(spec_vdb, cold, jobs=2),
                    "bake": lambda: bake_mesh(V, F, radius=_RADIUS, cache=False),
                },
                repeat,
                budget_s=_BUDGET,
                prepare={"mesh": empty, "vdb": empty},
            )
            tm, tv, tb = b["mesh"], b["vdb"], b["bake"]
            out.append({"case": "bake once: mesh, empty cache", **base, "runs": repeat, "seconds": tm})
            out.append({"case": "bake once: pre-baked vdb", **base, "runs": repeat, "seconds": tv})
            out.append(
                {
                    "case": "bake once: one bake",
                    "runs": repeat,
                    "seconds": tb,
                    "extra bakes": (tm - tv) / tb,
                    "target": "<= 1 (a deform loop: 10)",
                }
            )
        finally:
            shutil.rmtree(root, ignore_errors=True)
    return out
