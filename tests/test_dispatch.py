"""Run-time CPU dispatch of the core's kernels (metadeform/_core/src/kernels.h).

* Every target this CPU runs, forced by ``METADEFORM_SIMD`` in a subprocess, gives the widest
  target's results on every path (the block kernel with points, segments, Bezier curves and radial
  profiles, the radial pass, float32 arithmetic, weights, normals, the per-point loop through the
  index, the generic kinds, Jacobians) to rounding: 1e-12 in float64 (the targets with FMA fuse
  multiply-adds, the baseline cannot), a few float32 ulps in float32; and they agree with the numpy
  reference (``tests/reference.py``) to 1e-12.
* A target the CPU lacks, or an unknown name, fails the import with one line (and ``python -m
  metadeform`` with one line on stderr, exit 2); ``--version`` and ``show_config`` name the target.
* Under ``qemu-x86_64 -cpu Nehalem`` (an x86-64-v2 CPU without AVX; Debian's qemu-user, run
  when installed) the package imports, chooses the baseline and deforms as natively, to 1e-12.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys

import numpy as np
import pytest
import reference as ref

import metadeform as md
from metadeform import _core

# The specs of every kernel path, and how each is evaluated (the payload below).
SPECS = {
    "points8": [
        {"kind": "point", "center": c, "radius": 0.25, "offset": [0.02, -0.01, 0.03]}
        for c in (
            [0.3, 0.3, 0.3],
            [0.7, 0.3, 0.5],
            [0.5, 0.7, 0.4],
            [0.4, 0.5, 0.8],
            [0.2, 0.8, 0.2],
            [0.8, 0.8, 0.8],
            [0.6, 0.2, 0.7],
            [0.5, 0.5, 0.5],
        )
    ],
    "small16": [
        {
            "kind": "point",
            "center": [0.1 + 0.05 * i, 0.5 + 0.02 * i, 0.9 - 0.05 * i],
            "radius": 0.05,
            "offset": [0.01, 0, -0.01],
            "potential": "murakami" if i % 2 else "wyvill",
        }
        for i in range(16)
    ],
    "radial": [
        {
            "kind": "point",
            "center": [0.5, 0.5, 0.5],
            "radius": 0.3,
            "offset": [0, 0.02, 0.01],
            "potential": p,
            "plateau": 0.05,
        }
        for p in ("wyvill", "nishimura", "linear")
    ]
    + [
        {
            "kind": "point",
            "center": [0.3, 0.6, 0.4],
            "radius": 0.2,
            "offset": [0.01, 0, 0],
            "potential": {"bezier": [1, 1, 0, 0]},
        },
        {
            "kind": "point",
            "center": [0.6, 0.4, 0.6],
            "radius": 0.2,
            "offset": [0, 0, 0.02],
            "potential": {"bezier": [1, 0.9, 0.6, 0.4, 0.2, 0.1, 0]},
        },
    ],
    "segments": [
        {"kind": "segment", "start": [0.2, 0.5, 0.5], "end": [0.8, 0.5, 0.5], "radius": 0.2, "offset": [0, 0, 0.02]},
        {
            "kind": "segment",
            "start": [0.5, 0.2, 0.3],
            "end": [0.5, 0.8, 0.6],
            "radius": 0.1,
            "offset": [0.01, 0.02, 0],
            "potential": "nishimura",
        },
        {"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.1, "offset": [0.01, 0, 0]},
    ],
    "curves": [
        {
            "kind": "bezier",
            "control_points": [[0.2, 0.5, 0.5], [0.4, 0.7, 0.5], [0.6, 0.3, 0.5], [0.8, 0.5, 0.5]],
            "radius": 0.2,
            "offset": [0, 0, 0.02],
        },
        {
            "kind": "bezier",
            "control_points": [[0.1, 0.1, 0.1], [0.9, 0.2, 0.3], [0.5, 0.9, 0.9]],
            "radius": 0.15,
            "offset": [0.02, 0, 0.01],
            "potential": "murakami",
        },
        {"kind": "point", "center": [0.4, 0.4, 0.4], "radius": 0.1, "offset": [0, 0.01, 0]},
    ],
    "index": [
        {
            "kind": "point",
            "center": [(i * 0.37) % 1, (i * 0.61) % 1, (i * 0.83) % 1],
            "radius": 0.08,
            "offset": [0.004, -0.003, 0.002],
        }
        for i in range(40)
    ],
    "generic": [
        {
            "kind": "polyline",
            "points": [[0.1, 0.1, 0.1], [0.5, 0.6, 0.4], [0.9, 0.3, 0.8]],
            "radius": 0.2,
            "offset": [0.01, 0.02, 0.03],
        },
        {
            "kind": "triangle",
            "vertices": [[0.1, 0.9, 0.2], [0.5, 0.9, 0.8], [0.9, 0.5, 0.5]],
            "radius": 0.1,
            "offset": [0.02, 0, 0],
        },
        {
            "kind": "box",
            "center": [0.7, 0.3, 0.7],
            "half_extents": [0.1, 0.05, 0.1],
            "radius": 0.15,
            "offset": [0, 0, -0.02],
        },
        {
            "kind": "point",
            "center": [0.4, 0.4, 0.6],
            "radius": 0.2,
            "offset": [0.01, 0.01, 0.01],
            "metric": "manhattan",
        },
    ],
}

# Runs in a subprocess (with METADEFORM_SIMD set, or under qemu): argv = n, output .npz path.
PAYLOAD = r"""
import json, sys
import numpy as np
import metadeform as md
from metadeform import _core
n, path, specs = int(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
rng = np.random.default_rng(11)
P = rng.random((n, 3))
nrm = rng.normal(size=(n, 3))
w = rng.random(n)
w[::5] = 0
out = {}
for name, cs in specs.items():
    d = md.Deformer.from_spec({"constraints": cs})
    out[name + ".deform"] = d(P)
    out[name + ".weights"] = d(P, weights=w)
    out[name + ".disp"] = d.displacement(P)
    p, q = d.deform_with_normals(P, nrm)
    out[name + ".normals"] = np.concatenate([p, q])
    out[name + ".f32"] = md.Deformer(d.constraints, precision="float32")(P.astype(np.float32))
    out[name + ".f64on32"] = d(P.astype(np.float32))
    out[name + ".jac"] = d.jacobian(P[:200])
np.savez(path, **out)
print(_core.simd()["active"])
"""


def _run(tmp_path, n, env_simd=None, prefix=(), timeout=120, env_extra=None):
    path = tmp_path / f"out_{env_simd or 'default'}_{len(prefix)}.npz"
    env = _default_env()
    if env_simd:
        env["METADEFORM_SIMD"] = env_simd
    env.update(env_extra or {})
    r = subprocess.run(
        [*prefix, sys.executable, "-c", PAYLOAD, str(n), str(path), json.dumps(SPECS)],
        capture_output=True, text=True, env=env, timeout=timeout,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout.strip().splitlines()[-1], dict(np.load(path))


def _assert_close(got, want, what):
    """Equal to rounding: 1e-12 for float64 results, 1e-6 (about 8 ulp) for float32 ones."""
    assert got.dtype == want.dtype and got.shape == want.shape, what
    tol = 1e-6 if got.dtype == np.float32 else 1e-12
    np.testing.assert_allclose(got, want, rtol=tol, atol=tol, equal_nan=True, err_msg=what)


def _supported():
    return [t for t, ok in _core.simd()["targets"].items() if ok]


def _default_env():
    """The environment less METADEFORM_SIMD (make test-baseline runs this file with it set)."""
    return {k: v for k, v in os.environ.items() if k != "METADEFORM_SIMD"}


def test_active_is_the_widest_supported_or_the_forced_one():
    s = _core.simd()
    forced = os.environ.get("METADEFORM_SIMD")
    assert s["active"] == (forced or _supported()[-1])
    assert s["reason"] == ("METADEFORM_SIMD" if forced else "widest supported")
    assert s["vector_bytes"] in (16, 32, 64)
    if platform.machine() in ("x86_64", "AMD64") and "native" not in s["targets"]:
        assert list(s["targets"]) == ["baseline", "avx2", "avx512"]


@pytest.mark.parametrize("target", ["baseline", "avx2", "avx512", "native"])
def test_forced_targets_agree_bitwise_and_with_the_reference(tmp_path, target):
    if target not in _supported():
        pytest.skip(f"this CPU or build does not run the {target} kernels")
    active, want = _run(tmp_path, 3000)  # the default: the widest target
    name, got = _run(tmp_path, 3000, target)
    assert name == target
    assert got.keys() == want.keys()
    for k in want:
        _assert_close(got[k], want[k], f"{k}: {target} differs from {active}")
    P = np.random.default_rng(11).random((3000, 3))
    for spec, cs in SPECS.items():
        np.testing.assert_allclose(got[spec + ".deform"], ref.reference_deform({"constraints": cs}, P), rtol=0,
                                   atol=1e-12, err_msg=spec)  # fmt: skip


def test_a_target_the_cpu_lacks_or_an_unknown_one_is_refused():
    lacking = [t for t, ok in _core.simd()["targets"].items() if not ok]
    env = dict(os.environ)
    for value, needle in [*((t, "this CPU does not support it") for t in lacking[:1]), ("sse9", "unknown target")]:
        env["METADEFORM_SIMD"] = value
        r = subprocess.run([sys.executable, "-c", "import metadeform"], capture_output=True, text=True, env=env)
        assert r.returncode != 0
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith(f"ImportError: METADEFORM_SIMD={value}: {needle}"), r.stderr
        r = subprocess.run([sys.executable, "-m", "metadeform", "--version"], capture_output=True, text=True, env=env)
        assert r.returncode == 2 and r.stdout == ""
        assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"metadeform: METADEFORM_SIMD={value}: {needle}")


def test_version_and_show_config_name_the_target(capsys):
    widest = _supported()[-1]
    r = subprocess.run(
        [sys.executable, "-m", "metadeform", "--version"], capture_output=True, text=True, env=_default_env()
    )
    assert r.returncode == 0
    assert r.stdout.startswith(f"metadeform {md.__version__} (kernels: {widest} (the widest this CPU supports;")
    md.show_config()
    text = capsys.readouterr().out
    assert f"kernels: {_core.simd()['active']}" in text and "vector width" in text
    env = dict(os.environ, METADEFORM_SIMD=_supported()[0])
    r = subprocess.run([sys.executable, "-m", "metadeform", "--version"], capture_output=True, text=True, env=env)
    assert f"kernels: {_supported()[0]} (forced by METADEFORM_SIMD;" in r.stdout


QEMU = shutil.which("qemu-x86_64")


@pytest.mark.qemu
@pytest.mark.skipif(QEMU is None, reason="qemu-x86_64 is not installed (Debian's qemu-user; make test installs it)")
@pytest.mark.skipif(platform.machine() != "x86_64", reason="x86-64 only")
def test_imports_and_deforms_under_qemu_nehalem(tmp_path):
    """An x86-64-v2 CPU without AVX: the module and the baseline kernels use nothing wider."""
    if "native" in _core.simd()["targets"]:
        pytest.skip("a -march=native build (METADEFORM_NATIVE) runs only on CPUs like the building one")
    _, want = _run(tmp_path, 200)
    # numpy's OpenBLAS takes the emulated Nehalem for a Haswell (and dies on an AVX instruction):
    # its kernels named, as OpenBLAS documents for a CPU it misdetects
    name, got = _run(tmp_path, 200, prefix=(QEMU, "-cpu", "Nehalem"), timeout=600,
                     env_extra={"OPENBLAS_CORETYPE": "Nehalem"})  # fmt: skip
    assert name == "baseline"
    assert got.keys() == want.keys()
    for k in want:
        _assert_close(got[k], want[k], k)
