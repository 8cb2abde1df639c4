"""Streaming section of ``metadeform bench`` (``--only io``): ``metadeform deform`` on large files,
peak memory and time against a plain read and write of the same file.

Cases (N points each, sizes from ``--sizes``, default 2e6 and 2e7):

* binary PLY (float32 x y z, uchar red green blue): metadeform against a plain numpy memmap copy of
  the vertex records; the same with float32 normals (nx ny nz, carried by J^-T in the same pass),
  also against the file without normals (``x without normals``, that file's runs interleaved with
  these);
* LAS 1.4 point format 7 and the same as LAZ (``laspy[lazrs]``): metadeform against laspy's chunked
  read and write;
* ASCII PLY at the largest size divided by 2 (default 1e7): metadeform against a plain read of the
  text in blocks, parsed by numpy, and written back.

Every run is a separate process, so its peak RSS (``VmHWM``; ``ru_maxrss`` is inherited from the
parent on Linux) is its own, timed from after its imports, and starts with its output removed and
the dirty pages of earlier runs written out (``os.sync``), after one untimed run of each method;
the deformation is 16
small point constraints (about 2 % of the points move). Timings are medians of ``repeat`` runs (at most 5)
(each run after the files are in the page cache); RSS is the largest of the runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence

import numpy as np

from ..errors import require
from . import _scratch

__all__ = ["rows"]

_SPEC = {
    "constraints": [
        {"kind": "point", "center": [float(x), float(y), 0.5], "radius": 0.08, "offset": [0.0, 0.0, 0.01]}
        for x, y in np.random.default_rng(5).uniform(0.1, 0.9, (16, 2))
    ]
}

# Child programs: each prints {"seconds": ..., "rss_mib": ...} of its own run. The clock starts
# after the imports (numpy, laspy, metadeform: interpreter start-up is not the work measured).
_PRELUDE = """
import json, resource, sys, time
import numpy, laspy
import metadeform.process
t = time.perf_counter()
"""
_EPILOGUE = """
seconds = time.perf_counter() - t
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM:")]
rss = int(hwm[0].split()[1]) / 1024 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"seconds": seconds, "rss_mib": rss}))
"""
_OURS = """
from metadeform.process import deform_file
r = deform_file(sys.argv[1], sys.argv[2], sys.argv[3])
assert r.streamed, "not streamed"
"""
_PLY_FLOOR = """
import numpy as np, shutil
with open(sys.argv[2], "rb") as src:
    head = src.read(1 << 16)
start = head.index(b"end_header\\n") + len(b"end_header\\n")
n = int(head.split(b"element vertex ")[1].split()[0])
types = {b"float": "<f4", b"uchar": "u1"}
rec = np.dtype([(w[2].decode(), types[w[1]]) for w in (l.split() for l in head[:start].splitlines())
                if w[:1] == [b"property"]])
m = np.memmap(sys.argv[2], dtype=rec, mode="r", offset=start, shape=(n,))
with open(sys.argv[3], "wb") as dst:
    dst.write(head[:start])
    for s in range(0, n, 1 << 20):
        dst.write(np.array(m[s: s + (1 << 20)]).tobytes())
"""
_ASCII_FLOOR = """
import numpy as np
with open(sys.argv[2], "rb") as src, open(sys.argv[3], "wb") as dst:
    while True:
        block = src.read(1 << 24)
        if not block:
            break
        np.fromstring(block.split(b"end_header", 1)[-1], sep=" ")
        dst.write(block)
"""
_LAS_FLOOR = """
import laspy
with laspy.open(sys.argv[2]) as src, laspy.open(sys.argv[3], mode="w", header=src.header,
                                                do_compress=sys.argv[3].endswith(".laz")) as dst:
    for points in src.chunk_iterator(1 << 20):
        dst.write_points(points)
"""


def _child(body: str, spec: str, src: str, dst: str) -> dict:
    # Each run starts on a quiet disk: the previous output removed and every dirty page written
    # out, so that no run pays for another's writeback.
    if os.path.exists(dst):
        os.remove(dst)
    os.sync()
    out = subprocess.run(
        [sys.executable, "-c", _PRELUDE + body + _EPILOGUE, spec, src, dst], capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise RuntimeError(f"benchmark child failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _make_ply(path: str, n: int, ascii: bool, normals: bool = False) -> None:
    from ..io import Geometry, write

    rng = np.random.default_rng(1)
    chunk = 1 << 21
    if not ascii:
        extra = ["nx", "ny", "nz"] if normals else []
        header = (
            f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
            "property float z\n"
            + "".join(f"property float {k}\n" for k in extra)
            + "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
        )
        rec = np.dtype([(k, "<f4") for k in ["x", "y", "z", *extra]] + [("red", "u1"), ("green", "u1"), ("blue", "u1")])
        with open(path, "wb") as f:
            f.write(header.encode())
            for s in range(0, n, chunk):
                m = min(chunk, n - s)
                r = np.empty(m, dtype=rec)
                for k in "xyz":  # the same positions with and without normals
                    r[k] = rng.random(m, dtype=np.float32)
                if normals:
                    nrm = np.random.default_rng(s).normal(size=(m, 3)).astype(np.float32)
                    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
                    r["nx"], r["ny"], r["nz"] = nrm.T
                for k in ("red", "green", "blue"):
                    r[k] = rng.integers(0, 256, m)
                f.write(r.tobytes())
        return
    with open(path, "wb") as f:
        f.write(
            (
                f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
                "end_header\n"
            ).encode()
        )
        for s in range(0, n, chunk):
            m = min(chunk, n - s)
            p = rng.random((m, 3), dtype=np.float32)
            f.write("".join(f"{a} {b} {c}\n" for a, b, c in p.tolist()).encode())
    del Geometry, write


def _make_las(path: str, n: int) -> None:
    laspy = require("laspy", "metadeform bench (io section)", "pip install 'metadeform[scans]'")
    header = laspy.LasHeader(point_format=7, version="1.4")
    header.scales = np.array([1e-6, 1e-6, 1e-6])
    header.offsets = np.zeros(3)
    rng = np.random.default_rng(2)
    chunk = 1 << 21
    with laspy.open(path, mode="w", header=header, do_compress=path.endswith(".laz")) as w:
        for s in range(0, n, chunk):
            m = min(chunk, n - s)
            pts = laspy.ScaleAwarePointRecord.zeros(m, header=header)
            pts.x, pts.y, pts.z = (rng.random(m) for _ in range(3))
            pts.intensity = rng.integers(0, 65535, m)
            pts.gps_time = np.arange(s, s + m, dtype=np.float64)
            pts.red = rng.integers(0, 65535, m)
            w.write_points(pts)


def rows(sizes: Sequence[int] | None = None, repeat: int = 3, work_dir: str | None = None) -> list[dict]:
    """One row per (case, N): metadeform's time and peak RSS, the floor's, and their ratios.

    ``work_dir``: the directory the files are written in (None: :func:`._scratch.resolve`'s
    default, a RAM file system when it has room)."""
    sizes = tuple(int(n) for n in sizes) if sizes else (2 * 10**6, 2 * 10**7)
    repeat = max(1, min(int(repeat), 5))
    out: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="metadeform-bench-io-", dir=_scratch.resolve(work_dir)) as tmp:
        spec = os.path.join(tmp, "spec.json")
        with open(spec, "w") as f:
            json.dump(_SPEC, f)
        cases: list[tuple[str, int, str, str]] = []
        for n in sizes:
            cases += [
                ("binary PLY", n, ".ply", _PLY_FLOOR),
                ("binary PLY + normals", n, ".ply", _PLY_FLOOR),
                ("LAS 1.4 pf 7", n, ".las", _LAS_FLOOR),
                ("LAZ 1.4 pf 7", n, ".laz", _LAS_FLOOR),
            ]
        cases.append(("ASCII PLY", max(sizes) // 2, ".ply", _ASCII_FLOOR))
        for name, n, ext, floor in cases:
            src = os.path.join(tmp, f"in{ext}")
            if name.startswith("LA"):
                _make_las(src, n)
            else:
                _make_ply(src, n, ascii=name.startswith("ASCII"), normals=name.endswith("normals"))
            ours, base, without = [], [], []
            # the file with normals against the same points without them (kept from the case
            # before), timed round robin with the others
            plain_src = os.path.join(tmp, "plain.ply") if name == "binary PLY + normals" else None
            if plain_src is not None and not os.path.exists(plain_src):
                plain_src = None
            # one untimed run of each first: on this machine's thin-provisioned disk the first
            # write of an output's blocks costs 3-5x the later ones, for either method
            _child(floor, spec, src, os.path.join(tmp, f"floor{ext}"))
            _child(_OURS, spec, src, os.path.join(tmp, f"out{ext}"))
            if plain_src is not None:
                _child(_OURS, spec, plain_src, os.path.join(tmp, "out-plain.ply"))
            for _ in range(repeat):  # interleaved
                base.append(_child(floor, spec, src, os.path.join(tmp, f"floor{ext}")))
                ours.append(_child(_OURS, spec, src, os.path.join(tmp, f"out{ext}")))
                if plain_src is not None:
                    without.append(_child(_OURS, spec, plain_src, os.path.join(tmp, "out-plain.ply")))
            t_ours = float(np.median([r["seconds"] for r in ours]))
            t_base = float(np.median([r["seconds"] for r in base]))
            rss = max(r["rss_mib"] for r in ours)
            out.append(
                {
                    "case": name,
                    "N": n,
                    "file_mib": round(os.path.getsize(src) / 2**20, 1),
                    "metadeform_s": round(t_ours, 3),
                    "floor_s": round(t_base, 3),
                    "x floor": round(t_ours / t_base, 2),
                    "metadeform_rss_mib": round(rss, 1),
                    "floor_rss_mib": round(max(r["rss_mib"] for r in base), 1),
                }
            )
            if without:  # normals carried in the pass: the same positions without them
                out[-1]["x without normals"] = round(t_ours / float(np.median([r["seconds"] for r in without])), 2)
            if name == "binary PLY":
                os.replace(src, os.path.join(tmp, "plain.ply"))
            else:
                os.remove(src)
                if plain_src is not None:
                    os.remove(plain_src)
    # RSS growth with N: the same case at the largest size against the smallest
    by = {(r["case"], r["N"]): r["metadeform_rss_mib"] for r in out}
    lo, hi = min(sizes), max(sizes)
    for r in out:
        if r["N"] == hi and hi != lo and (r["case"], lo) in by:
            r["rss x smallest N"] = round(r["metadeform_rss_mib"] / by[(r["case"], lo)], 2)
    return out
