"""Core section of ``metadeform bench``: the deformer against a plain C++ loop, culled numpy and the
memory floor, every method of a case timed round robin (medians).

The cases (points uniform in the unit cube, point constraints, Wyvill's potential):

* K = 1, R = 0.5: one constraint reaching half of the points;
* K = 2 to 10,000 "small" constraints (R = 0.02) scattered in [0.1, 0.9]^3;
* K = 16 "medium" constraints (R = 0.25), overlapping.

The methods:

* ``metadeform``: ``Deformer.__call__`` writing into a caller's array (``out=``);
* ``plain C++``: ``_ext.baseline.points``, a hand-written per-point loop over a uniform grid of
  constraint lists (same compiler flags, same formula);
* ``numpy``: paper eq. 3 vectorized over points, each constraint looking only at the points in its
  bounds (points sorted by x once, a binary search per constraint);
* ``floor``: ``_ext.baseline.copyto``, one read and one write of every coordinate into memory
  already touched (no allocation).

Further rows: the fixed cost of a call (1 and 1e3 points), the Bezier potential against Wyvill's, a
Bezier curve constraint against a segment, the normals carried in the same pass against the bare
call, and float32 arithmetic (``precision="float32"``) against float64 arithmetic on float32
points (that row's ratio is the speed-up).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TextIO

import numpy as np

from ._timing import SHORT_S, interleaved

__all__ = ["rows", "print_rows", "numpy_point_deform", "culled_numpy", "DEFAULT_SIZES", "CASES"]

DEFAULT_SIZES = (10**6, 10**7)

#: (label, K, R): the kernel cases.
CASES = (
    ("K=1", 1, 0.5),
    ("K=2 small", 2, 0.02),
    ("K=4 small", 4, 0.02),
    ("K=8 small", 8, 0.02),
    ("K=16 small", 16, 0.02),
    ("K=64 small", 64, 0.02),
    ("K=1000 small", 1000, 0.02),
    ("K=10000 small", 10000, 0.02),
    ("K=16 medium", 16, 0.25),
)


def numpy_point_deform(points: np.ndarray, centers: np.ndarray, radius: float, offsets: np.ndarray) -> np.ndarray:
    """Paper eq. 3 for point constraints and Wyvill's potential, vectorized over points in numpy."""
    out = points.copy()
    R2 = radius * radius
    for c, off in zip(centers, offsets):
        t2 = ((points - c) ** 2).sum(axis=1) / R2
        f = np.where(t2 < 1.0, 1 + t2 * (-22 / 9 + t2 * (17 / 9 - t2 * (4 / 9))), 0.0)
        out += f[:, None] * off
    return out


def culled_numpy(
    points: np.ndarray, centers: np.ndarray, radius: float, offsets: np.ndarray
) -> Callable[[], np.ndarray]:
    """Paper eq. 3 as above, each constraint evaluated only on the points whose x lies within its
    radius (points sorted by x once, outside the timed call). Returns the timed call."""
    order = np.argsort(points[:, 0], kind="stable")
    xs = points[order, 0]
    lo = np.searchsorted(xs, centers[:, 0] - radius, "left")
    hi = np.searchsorted(xs, centers[:, 0] + radius, "right")
    R2 = radius * radius

    def run() -> np.ndarray:
        out = points.copy()
        for c, off, a, b in zip(centers, offsets, lo, hi):
            idx = order[a:b]
            t2 = ((points[idx] - c) ** 2).sum(axis=1) / R2
            m = t2 < 1.0
            t2 = t2[m]
            f = 1 + t2 * (-22 / 9 + t2 * (17 / 9 - t2 * (4 / 9)))
            out[idx[m]] += f[:, None] * off
        return out

    return run


def _case(rng: np.random.Generator, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    centers = np.full((1, 3), 0.5) if k == 1 else rng.uniform(0.1, 0.9, (k, 3))
    offsets = rng.uniform(-0.1, 0.1, (k, 3)) * radius
    return centers, offsets


def rows(sizes: Sequence[int] | None = None, repeat: int = 5) -> list[dict]:
    """One row per (N, case): median seconds of each method, and the extra rows."""
    from .._core import _ext
    from ..constraints import Bezier, Point, Segment
    from ..deformer import Deformer

    base = _ext.baseline
    sizes = DEFAULT_SIZES if sizes is None else sizes
    out: list[dict] = []
    for n in sizes:
        n = int(n)
        pts = np.random.default_rng(12345).random((n, 3))
        dst = np.empty_like(pts)
        for label, k, radius in CASES:
            centers, offsets = _case(np.random.default_rng(k), k, radius)
            d = Deformer([Point(center=c, radius=radius, offset=o) for c, o in zip(centers, offsets)])
            ours, plain = np.empty_like(pts), np.empty_like(pts)
            fns: dict[str, Callable[[], object]] = {
                "metadeform": lambda: d(pts, out=ours),
                "plain C++": lambda: base.points(pts, plain, centers, radius, offsets),
                "floor": lambda: base.copyto(pts, dst),
            }
            if n <= 10**6 or k <= 1000:
                fns["numpy"] = culled_numpy(pts, centers, radius, offsets)
            t = interleaved(fns, repeat, short_s=SHORT_S)
            # same results (checked on the run's own data)
            np.testing.assert_allclose(ours, plain, rtol=0, atol=1e-13)
            np.testing.assert_allclose(
                ours[:2000], numpy_point_deform(pts[:2000], centers, radius, offsets), atol=1e-13
            )
            row = dict(section="kernel", N=n, case=label, K=k, R=radius, **{m: t[m] for m in t})
            row["x plain"] = t["metadeform"] / t["plain C++"]
            row["x floor"] = t["metadeform"] / t["floor"]
            out.append(row)
        out += _extra_rows(n, pts, repeat, Deformer, Point, Segment, Bezier)
    out += _fixed_cost_rows(repeat, Deformer, Point)
    return out


def _extra_rows(n: int, pts: np.ndarray, repeat: int, Deformer, Point, Segment, Bezier) -> list[dict]:
    rng = np.random.default_rng(5)
    centers = rng.uniform(0.2, 0.8, (8, 3))
    res = np.empty_like(pts)
    nrm = rng.normal(size=pts.shape)
    nres = np.empty_like(nrm)
    wyv = Deformer([Point(center=c, radius=0.25, offset=[0, 0, 0.02]) for c in centers])
    bez = Deformer(
        [Point(center=c, radius=0.25, offset=[0, 0, 0.02], potential={"bezier": [1, 1, 0, 0]}) for c in centers]
    )
    seg = Deformer([Segment(start=[0.2, 0.5, 0.5], end=[0.8, 0.5, 0.5], radius=0.2, offset=[0, 0, 0.02])])
    cur = Deformer(
        [
            Bezier(
                control_points=[[0.2, 0.5, 0.5], [0.4, 0.7, 0.5], [0.6, 0.3, 0.5], [0.8, 0.5, 0.5]],
                radius=0.2,
                offset=[0, 0, 0.02],
            )
        ]
    )
    p32, r32 = pts.astype(np.float32), np.empty(pts.shape, dtype=np.float32)
    wyv32 = Deformer(wyv.constraints, precision="float32")
    t = interleaved(
        {
            "float64 on float32": lambda: wyv(p32, out=r32),
            "float32": lambda: wyv32(p32, out=r32),
            "wyvill": lambda: wyv(pts, out=res),
            "bezier potential": lambda: bez(pts, out=res),
            "segment": lambda: seg(pts, out=res),
            "bezier curve": lambda: cur(pts, out=res),
            "bare call": lambda: wyv(pts, out=res),
            "with normals": lambda: wyv.deform_with_normals(pts, nrm, out=res, out_normals=nres),
        },
        repeat,
        short_s=SHORT_S,
    )
    return [
        dict(section="potential", N=n, case="Bezier [1, 1, 0, 0] vs Wyvill (K=8, R=0.25)",
             seconds=t["bezier potential"], ratio=t["bezier potential"] / t["wyvill"]),
        dict(section="curve", N=n, case="Bezier curve (cubic) vs segment (R=0.2)",
             seconds=t["bezier curve"], ratio=t["bezier curve"] / t["segment"]),
        dict(section="normals", N=n, case="deform_with_normals vs bare call (K=8, R=0.25)",
             seconds=t["with normals"], ratio=t["with normals"] / t["bare call"]),
        dict(section="float32", N=n, case="float64 arithmetic / precision=\"float32\" on float32 points (K=8, R=0.25)",
             seconds=t["float32"], ratio=t["float64 on float32"] / t["float32"]),
    ]  # fmt: skip


def _fixed_cost_rows(repeat: int, Deformer, Point) -> list[dict]:
    d = Deformer([Point(center=[0.5, 0.5, 0.5], radius=0.5, offset=[0.01, 0, 0])])
    rows = []
    for n in (1, 1000):
        p = np.random.default_rng(1).random((n, 3))
        o = np.empty_like(p)

        def many(p=p, o=o) -> None:
            for _ in range(1000):
                d(p, out=o)

        t = interleaved({"call": many}, repeat, short_s=SHORT_S)["call"] / 1000
        rows.append(dict(section="fixed cost", N=n, case=f"one call on {n} point{'s' if n > 1 else ''}", seconds=t))
    return rows


def _fmt_t(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:8.2f} us"
    return f"{s * 1e3:8.2f} ms" if s < 10 else f"{s:8.2f} s "


def print_rows(rows: list[dict], out: TextIO) -> None:
    out.write("\n## Core: metadeform vs a plain C++ loop, culled numpy and the memory floor (medians, round robin)\n\n")
    out.write("|        N | case          | metadeform |  plain C++ |      numpy |      floor | / plain | / floor |\n")
    out.write("|---------:|:--------------|-----------:|-----------:|-----------:|-----------:|--------:|--------:|\n")
    for r in rows:
        if r["section"] != "kernel":
            continue
        npy = _fmt_t(r["numpy"]) if "numpy" in r else "         -"
        out.write(
            f"| {r['N']:8.0e} | {r['case']:13s} | {_fmt_t(r['metadeform'])} | {_fmt_t(r['plain C++'])} | {npy} |"
            f" {_fmt_t(r['floor'])} | {r['x plain']:6.2f}x | {r['x floor']:6.2f}x |\n"
        )
    out.write("\n|        N | other rows | seconds | ratio |\n|---:|:---|---:|---:|\n")
    for r in rows:
        if r["section"] == "kernel":
            continue
        ratio = f"{r['ratio']:.2f}x" if "ratio" in r else "-"
        out.write(f"| {r['N']:8.0e} | {r['case']} | {_fmt_t(r['seconds'])} | {ratio} |\n")
