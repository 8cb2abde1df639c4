"""The core benchmark section: its baselines compute what the deformer computes, every case has
every method, and the table comes out as text and as JSON."""

import json
import subprocess
import sys

import numpy as np
import pytest

import metadeform as md
from metadeform._core import _ext
from metadeform.bench import core


def test_plain_loop_baseline_and_culled_numpy_agree_with_the_deformer(rng):
    pts = rng.random((20000, 3))
    for _, k, radius in core.CASES:
        centers, offsets = core._case(np.random.default_rng(k), k, radius)
        d = md.Deformer([md.Point(center=c, radius=radius, offset=o) for c, o in zip(centers, offsets)])
        plain = np.empty_like(pts)
        _ext.baseline.points(pts, plain, centers, radius, offsets)
        np.testing.assert_allclose(d(pts), plain, rtol=0, atol=1e-13)
        np.testing.assert_allclose(core.culled_numpy(pts, centers, radius, offsets)(), plain, rtol=0, atol=1e-13)
    dst = np.empty_like(pts)
    _ext.baseline.copyto(pts, dst)
    assert np.array_equal(dst, pts)


@pytest.mark.slow
def test_bench_core_json(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "metadeform",
            "bench",
            "--only",
            "core",
            "--sizes",
            "3000",
            "--repeat",
            "1",
            "--json",
            out,
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    rows = data["sections"]["core"]
    kernel = [x for x in rows if x["section"] == "kernel"]
    assert [x["case"] for x in kernel] == [c[0] for c in core.CASES]
    for x in kernel:
        assert {"metadeform", "plain C++", "floor", "numpy", "x plain", "x floor"} <= set(x)
        assert x["metadeform"] > 0 and x["x plain"] == x["metadeform"] / x["plain C++"]
    assert {x["section"] for x in rows} == {"kernel", "potential", "curve", "normals", "float32", "fixed cost"}
    assert "| K=16 medium" in r.stdout and "plain C++" in r.stdout
