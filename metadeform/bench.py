"""The benchmark table (``metadeform bench``): timings measured in one run, medians and ratios.

Core section: for N points (uniform in the unit cube) and K point constraints (Wyvill potential),
metadeform against a vectorized numpy implementation of the same formula and against a numpy copy
of the points (the memory floor: reading and writing every coordinate once).

* K = 1: one constraint reaching half of the points (R = 0.5).
* K = 16: sixteen random constraints of radius 0.25.
* K = 1000: small scattered constraints (R = 0.02), the case the spatial index is for.

The numpy implementation loops over constraints (vectorized over points); where it would take
minutes (K = 1000), it is timed on 1e5 points and scaled linearly in N, marked ``~``.
Other sections (OpenVDB, MeshLab, Open3D) come from the modules that own them, through
``bench_rows()``.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import time
from typing import Callable, TextIO

import numpy as np

__all__ = ["run_bench", "numpy_point_deform", "time_median"]

# (section name, module providing bench_rows(sizes) -> list of row dicts)
_SECTIONS = (("vdb", "metadeform.vdb"), ("meshlab", "metadeform_meshlab"), ("open3d", "metadeform.open3d"))


def time_median(fn: Callable[[], object], repeat: int = 5, budget_s: float = 20.0) -> float:
    """Median wall time of ``fn()`` in seconds over up to ``repeat`` runs (after one warm-up run,
    skipped when a single run already takes over a second); stops early past ``budget_s``."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = [] if first < 1.0 else [first]
    spent = first
    while len(times) < repeat and spent < budget_s:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        times.append(dt)
        spent += dt
    return float(np.median(times))


def numpy_point_deform(points: np.ndarray, centers: np.ndarray, radius: float, offsets: np.ndarray) -> np.ndarray:
    """Paper eq. 3 for point constraints and Wyvill's potential, vectorized over points in numpy."""
    out = points.copy()
    R2 = radius * radius
    for c, off in zip(centers, offsets):
        t2 = ((points - c) ** 2).sum(axis=1) / R2
        f = np.where(t2 < 1.0, 1 + t2 * (-22 / 9 + t2 * (17 / 9 - t2 * (4 / 9))), 0.0)
        out += f[:, None] * off
    return out


def _cases(rng):
    yield 1, rng.uniform(0.5, 0.5, (1, 3)), 0.5
    yield 16, rng.uniform(0.1, 0.9, (16, 3)), 0.25
    yield 1000, rng.uniform(0.0, 1.0, (1000, 3)), 0.02


def core_rows(sizes, repeat=5):
    from . import Deformer, Point

    rng = np.random.default_rng(12345)
    rows = []
    for n in sizes:
        pts = rng.random((int(n), 3))
        floor = time_median(lambda: pts.copy(), repeat)
        for k, centers, radius in _cases(np.random.default_rng(7)):
            offsets = np.random.default_rng(k + 1).uniform(-0.1, 0.1, (k, 3)) * radius
            d = Deformer([Point(center=c, radius=radius, offset=o) for c, o in zip(centers, offsets)])
            ours = time_median(lambda: d(pts), repeat)
            sub = pts if (k < 1000 and n <= 10**7) else pts[: 10**5]
            approx = sub is not pts
            t_np = time_median(lambda: numpy_point_deform(sub, centers, radius, offsets), 3 if not approx else 1)
            if approx:
                t_np *= n / len(sub)
            else:  # same results (checked on the run's own data)
                ref = numpy_point_deform(pts[:1000], centers, radius, offsets)
                assert np.allclose(d(pts[:1000]), ref, atol=1e-12)
            rows.append(dict(N=n, K=k, ours=ours, numpy=t_np, approx=approx, floor=floor))
    return rows


def _fmt_t(s: float) -> str:
    return f"{s * 1e3:9.1f} ms" if s < 10 else f"{s:9.1f} s "


def _print_core(rows, out: TextIO):
    out.write("\n## Core: metadeform vs numpy (same formula) vs numpy copy (memory floor)\n\n")
    out.write("|        N |    K | metadeform |      numpy | copy floor | numpy / metadeform | metadeform / copy |\n")
    out.write("|---------:|-----:|-----------:|-----------:|-----------:|-------------------:|------------------:|\n")
    by_n = {}
    for r in rows:
        npy = ("~" if r["approx"] else " ") + _fmt_t(r["numpy"])
        out.write(f"| {r['N']:8.0e} | {r['K']:4d} | {_fmt_t(r['ours'])} | {npy} | {_fmt_t(r['floor'])} |"
                  f" {r['numpy'] / r['ours']:17.1f}x | {r['ours'] / r['floor']:16.2f}x |\n")
        by_n.setdefault(r["N"], {})[r["K"]] = r["ours"]
    for n, ks in by_n.items():
        if 1 in ks and 1000 in ks:
            out.write(f"\nN = {n:.0e}: K = 1000 small scattered constraints cost {ks[1000] / ks[1]:.2f}x K = 1")
    out.write("\n")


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


def run_bench(sizes=(10**6, 10**7), repeat: int = 5, sections=None, out: TextIO = sys.stdout) -> dict:
    """Run the benchmark table and print it as Markdown.

    Parameters
    ----------
    sizes : sequence of int
        Point counts N for the core section.
    repeat : int
        Timed runs per case; the median is reported.
    sections : sequence of str, optional
        Subset of ``core``, ``vdb``, ``meshlab``, ``open3d``; all by default.
    out : file
        Where to print.

    Returns
    -------
    dict
        Section name -> rows.
    """
    import platform

    want = set(sections or ["core"] + [s for s, _ in _SECTIONS])
    out.write(f"metadeform bench: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"numpy {np.__version__}; medians of up to {repeat} runs\n")
    result = {}
    if "core" in want:
        result["core"] = core_rows(sizes, repeat)
        _print_core(result["core"], out)
        out.flush()
    for name, module in _SECTIONS:
        if name not in want:
            continue
        if importlib.util.find_spec(module) is None:
            out.write(f"\n## {name}: skipped ({module} is not installed)\n")
            continue
        mod = importlib.import_module(module)
        if not hasattr(mod, "bench_rows"):
            continue
        try:
            rows = mod.bench_rows()
        except Exception as exc:  # a section that cannot run here (missing data, dependency)
            out.write(f"\n## {name}: skipped ({type(exc).__name__}: {exc})\n")
            continue
        result[name] = rows
        _print_rows(name, rows, out)
        out.flush()
    return result
