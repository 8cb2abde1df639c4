"""Benchmark of the MeshLab routes (``metadeform bench --only meshlab``): the bare deformer, the
MeshSet adapter and the ``.mlx`` filter script, on the same mesh, timed in the same run."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from typing import Any

import numpy as np

from ._adapter import _pymeshlab, deform_meshset

__all__ = ["bench_rows"]


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence MeshLab's chatter: its C++ prints on stdout, and on stderr the names of a filter
    script's filters as pymeshlab reads them (``FilterScript``, ``Reading filter with name ...``)."""
    streams = (sys.stdout, sys.stderr)
    try:
        fds = [s.fileno() for s in streams]
    except (AttributeError, OSError, ValueError):  # pragma: no cover - redirected streams
        yield
        return
    for s in streams:
        s.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as devnull:
            for fd in fds:
                os.dup2(devnull.fileno(), fd)
        yield
    finally:
        for s in streams:
            s.flush()  # what Python buffered meanwhile goes to /dev/null too
        _flush_c_stdio()  # MeshLab writes through C stdio; flush it into /dev/null
        for fd, old in zip(fds, saved):
            os.dup2(old, fd)
            os.close(old)


def _flush_c_stdio() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - non-POSIX
        pass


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
    return {
        "constraints": [
            {"kind": "point", "center": [-0.5, -0.5, 0.0], "radius": 0.4, "offset": [0.0, 0.0, 0.2]},
            {
                "kind": "point",
                "center": [0.5, 0.5, 0.0],
                "radius": 0.3,
                "offset": [0.05, 0.0, 0.1],
                "potential": "murakami",
            },
            {
                "kind": "segment",
                "start": [-0.8, 0.6, 0.0],
                "end": [0.2, 0.8, 0.0],
                "radius": 0.25,
                "offset": [0.0, 0.0, 0.15],
            },
            {
                "kind": "polyline",
                "points": [[0.6, -0.8, 0.0], [0.7, -0.2, 0.05], [0.9, 0.1, 0.0]],
                "radius": 0.2,
                "offset": [0.0, 0.05, -0.1],
            },
            {
                "kind": "triangle",
                "vertices": [[-0.2, -0.9, 0.1], [0.3, -0.9, 0.1], [0.0, -0.5, 0.1]],
                "radius": 0.25,
                "offset": [0.0, 0.0, 0.1],
            },
            {
                "kind": "sphere",
                "center": [0.0, 0.0, 0.0],
                "sphere_radius": 0.15,
                "radius": 0.4,
                "offset": [0.0, 0.0, 0.2],
                "plateau": 0.05,
            },
            {
                "kind": "box",
                "center": [-0.6, 0.0, 0.0],
                "half_extents": [0.1, 0.2, 0.1],
                "radius": 0.3,
                "offset": [0.0, 0.0, -0.15],
            },
            {
                "kind": "capsule",
                "start": [0.2, 0.3, 0.0],
                "end": [0.6, 0.0, 0.0],
                "capsule_radius": 0.05,
                "radius": 0.2,
                "offset": [0.0, 0.0, 0.1],
                "potential": "nishimura",
            },
        ]
    }


def _meshset(V: np.ndarray, F: np.ndarray) -> Any:
    """A fresh MeshSet holding the mesh (V, F), MeshLab's chatter silenced."""
    pymeshlab = _pymeshlab()
    ms = pymeshlab.MeshSet()
    with _quiet():
        ms.add_mesh(pymeshlab.Mesh(V, F))
    return ms


#: The environment of the adapter's route in a child process: glibc's transparent huge pages for
#: malloc, a setting of the whole process that only its start can make (glibc reads its tunables
#: then).
HUGE_PAGES = "glibc.malloc.hugetlb=1"


class _Child:
    """The adapter on the bench's mesh in a Python process of its own started with ``env``, driven
    line by line over its stdin (``prepare``: a fresh MeshSet; ``run``: :func:`deform_meshset` on
    it; ``save PATH``: its positions and normals to an ``.npz``), each answered by a line, so that
    the parent times the child's runs round robin with its own routes."""

    def __init__(self, n_side: int, env: dict[str, str]):
        code = "from metadeform_meshlab.bench import _child_main; _child_main()"
        # the child's stderr, for the error if it fails; open as long as the child (closed by close)
        self.err = tempfile.TemporaryFile("w+")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code, str(n_side)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.err,
            text=True,
            env={**os.environ, **env},
        )
        try:
            self.ask("ready")
        except BaseException:
            self.close()
            raise

    def ask(self, line: str) -> None:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline().strip()
        if answer != "ok":
            said = answer or "nothing (it ended)"
            self.err.seek(0)
            last = [t for t in self.err.read().splitlines() if t.strip()][-1:]
            why = f": {last[0].strip()}" if last else ""
            raise RuntimeError(f"meshlab bench: the adapter's child process answered {said} to {line!r}{why}")

    def prepare(self) -> None:
        self.ask("prepare")

    def run(self) -> None:
        self.ask("run")

    def close(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.err.close()


def _child_main() -> None:
    """The child of :class:`_Child`: MeshLab's chatter silenced, one line answered per command."""
    import metadeform

    V, F = _grid_mesh(int(sys.argv[1]))
    d = metadeform.Deformer.from_spec(_bench_spec())
    out = sys.stdout
    ms = None
    for line in sys.stdin:
        cmd, _, arg = line.strip().partition(" ")
        if cmd == "prepare":
            ms = _meshset(V, F)
        elif cmd == "run" and ms is not None:
            with _quiet():
                deform_meshset(ms, d)
        elif cmd == "save" and ms is not None:
            m = ms.current_mesh()
            np.savez(arg, positions=m.vertex_matrix(), normals=m.vertex_normal_matrix())
        elif cmd != "ready":
            out.write(f"unknown command {line.strip()!r}\n")
            out.flush()
            continue
        out.write("ok\n")
        out.flush()


def bench_rows(n_vertices: int = 1_000_000, repeat: int = 3) -> list[dict]:
    """Time the MeshSet adapter and the ``.mlx`` filter-script route against the bare deformer,
    every route round robin on a fresh mesh (set-up untimed).

    A wavy grid surface of about ``n_vertices`` vertices is deformed by 8 constraints (point x2,
    segment, polyline, triangle, sphere, box, capsule). The routes do not all give the same
    output, so each row names its output and the bare call that gives the same one:

    * ``Deformer.deform_with_normals``: positions and normals ``J^-T n`` (the arrays only);
    * :func:`deform_meshset`: the same positions and unit normals, written into the MeshSet;
    * the same in a Python process of its own started with glibc's huge pages for malloc
      (``GLIBC_TUNABLES=glibc.malloc.hugetlb=1``, :data:`HUGE_PAGES`; driven by :class:`_Child`);
    * ``Deformer(points)``: positions only;
    * ``deform_meshset(normals=False)``: the same positions, MeshLab's angle-weighted normals;
    * the ``.mlx`` script of :func:`metadeform.mlx.write_mlx`: positions by muparser (agreeing to
      ``max_abs_diff``), MeshLab's area-weighted normals.

    Parameters
    ----------
    n_vertices : int
        Approximate vertex count (rounded to a square grid).
    repeat : int
        Rounds; each time is the median over them (:func:`metadeform.bench._timing.interleaved`).

    Returns
    -------
    list of dict
        One row per route: ``benchmark``, ``method``, ``output``, ``n_points``, ``n_constraints``,
        ``seconds``, ``points_per_second``, ``x bare`` (seconds over those of the bare call with
        the same positions), ``max_abs_diff`` (largest coordinate difference from the deformer's
        positions, world units) and ``normals_max_diff`` (from the deformer's unit normals
        ``J^-T n``; None where the route recomputes them).
    """
    import metadeform
    from metadeform.bench._timing import interleaved
    from metadeform.mlx import mlx_passes, write_mlx

    _pymeshlab()  # without pymeshlab, the error with the command that installs it, before any work
    side = max(2, int(round(np.sqrt(n_vertices))))
    V, F = _grid_mesh(side)
    spec = _bench_spec()
    d = metadeform.Deformer.from_spec(spec)
    n = len(V)
    sets: dict[str, Any] = {}  # route -> the fresh MeshSet its next run deforms
    got: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}  # route -> (positions, normals)
    start = _meshset(V, F)
    normals0 = start.current_mesh().vertex_normal_matrix()

    def fresh(route):
        def make():
            sets[route] = _meshset(V, F)

        return make

    def adapter(route, normals):
        def run():
            with _quiet():
                m = deform_meshset(sets[route], d, normals=normals)
            got[route] = (m.vertex_matrix(), m.vertex_normal_matrix() if normals else None)

        return run

    def bare_normals():  # renormalized to unit length as the adapter does
        p, nrm = d.deform_with_normals(V, normals0)
        nrm /= np.sqrt(np.einsum("ij,ij->i", nrm, nrm))[:, None]
        got[DWN] = (p, nrm)

    DWN, BARE, ADAPT, HUGE, POS, MLX = (
        "Deformer.deform_with_normals (arrays)",
        "Deformer(points) (array)",
        "deform_meshset (adapter)",
        f"deform_meshset, GLIBC_TUNABLES={HUGE_PAGES} (its own process)",
        "deform_meshset(normals=False)",
        ".mlx filter script",
    )
    tunables = os.environ.get("GLIBC_TUNABLES")
    child = _Child(side, {"GLIBC_TUNABLES": f"{tunables}:{HUGE_PAGES}" if tunables else HUGE_PAGES})
    with tempfile.TemporaryDirectory() as tmp, contextlib.closing(child):
        path = os.path.join(tmp, "bench.mlx")
        write_mlx(d, path)
        n_filters = len(mlx_passes(d)[0]) + 1

        def script():
            ms = sets[MLX]
            with _quiet():
                ms.load_filter_script(path)
                ms.apply_filter_script()
            got[MLX] = (ms.current_mesh().vertex_matrix(), None)

        # route: (what it gives, the bare call giving the same positions, run, untimed set-up)
        routes = {
            DWN: ("positions + J^-T n (arrays)", DWN, bare_normals, None),
            ADAPT: ("positions + unit J^-T n, in the MeshSet", DWN, adapter(ADAPT, True), fresh(ADAPT)),
            HUGE: ("positions + unit J^-T n, in the MeshSet", DWN, child.run, child.prepare),
            BARE: ("positions (array)", BARE, lambda: got.__setitem__(BARE, (d(V), None)), None),
            POS: ("positions, MeshLab's angle-weighted normals", BARE, adapter(POS, False), fresh(POS)),
            MLX: ("positions by muparser, MeshLab's area-weighted normals", BARE, script, fresh(MLX)),
        }
        seconds = interleaved(
            {k: r[2] for k, r in routes.items()},
            repeat,
            prepare={k: r[3] for k, r in routes.items() if r[3] is not None},
        )
        saved = os.path.join(tmp, "child.npz")
        child.ask(f"save {saved}")
        with np.load(saved) as z:
            got[HUGE] = (z["positions"], z["normals"])

    ref, unit = got[BARE][0], got[DWN][1]
    rows: list[dict] = []
    for route, (output, base, _, _) in routes.items():
        positions, normals = got[route]
        t = seconds[route]
        rows.append(
            {
                "benchmark": "meshlab",
                "method": route,
                "output": output,
                "n_points": n,
                "n_constraints": len(spec["constraints"]),
                "seconds": t,
                "points_per_second": n / t if t > 0 else float("inf"),
                "x bare": t / seconds[base],
                "max_abs_diff": float(np.abs(positions - ref).max()),
                "normals_max_diff": None if normals is None else float(np.abs(normals - unit).max()),
                **({"n_filters": n_filters} if route == MLX else {}),
            }
        )
    return rows
