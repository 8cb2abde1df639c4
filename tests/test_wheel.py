"""The manylinux wheel (``make wheel``: ``dist/metadeform-*-manylinux*.whl``) installed into a fresh
venv with ``pip install`` alone: ``metadeform --version``, a deformation in Python and one by
``metadeform deform`` run, and the installed extension resolves nothing from the system's library
folders but the C/C++ runtime, libm and zlib (the shared libraries it links, OpenVDB, TBB, Boost and
theirs, are grafted into the wheel).

``make test`` builds the wheel first; run ``make wheel`` before running this file alone.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: What the extension may take from the system: glibc's libraries, the C++ runtime, libgcc's
#: unwinder, and zlib (OpenVDB's; the one library beyond the runtime that every manylinux policy
#: assumes present, so auditwheel does not graft it).
RUNTIME = re.compile(
    r"^(libc|libm|libstdc\+\+|libgcc_s|libpthread|libdl|librt|libz|ld-linux-x86-64|ld-linux-aarch64)\.so"
)

SPEC = {
    "constraints": [
        {"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.3, "offset": [0, 0, 0.05]},
        {"kind": "segment", "start": [0.2, 0.2, 0.2], "end": [0.8, 0.8, 0.2], "radius": 0.2, "offset": [0.02, 0, 0]},
    ]
}

# argv: the spec (JSON), the output .npy; prints the extension's path
DEFORM = r"""
import json, sys
import numpy as np, metadeform as md
import metadeform._core._ext as e
P = np.random.default_rng(3).random((2000, 3))
np.save(sys.argv[2], md.Deformer.from_spec(json.loads(sys.argv[1]))(P))
print(e.__file__)
"""


def _wheel() -> pathlib.Path:
    wheels = sorted((ROOT / "dist").glob("metadeform-*-manylinux*.whl"), key=lambda p: p.stat().st_mtime)
    if not wheels:
        pytest.skip("dist/ holds no manylinux wheel: run make wheel (make test builds it)")
    return wheels[-1]


@pytest.mark.slow
def test_the_wheel_installs_alone_and_runs_without_the_system_libraries(tmp_path):
    wheel = _wheel()
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "LD_LIBRARY_PATH", "METADEFORM_SIMD")}
    r = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(wheel)],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    run = dict(capture_output=True, text=True, env=env, cwd=tmp_path)  # not the tree: the installed package

    r = subprocess.run([str(venv / "bin" / "metadeform"), "--version"], **run)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("metadeform 0.") and "kernels: " in r.stdout

    r = subprocess.run([str(py), "-c", DEFORM, json.dumps(SPEC), str(tmp_path / "moved.npy")], **run)
    assert r.returncode == 0, r.stderr
    ext = pathlib.Path(r.stdout.strip().splitlines()[-1])
    assert ext.is_relative_to(venv), ext
    import metadeform as md

    P = np.random.default_rng(3).random((2000, 3))
    want = md.Deformer.from_spec(SPEC)(P)  # the tree's build, in this process
    np.testing.assert_allclose(np.load(tmp_path / "moved.npy"), want, rtol=0, atol=1e-12)

    # the command line on a file
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(SPEC))
    np.save(tmp_path / "in.npy", P)
    r = subprocess.run([str(venv / "bin" / "metadeform"), "deform", str(spec), "in.npy", "-o", "out.npy", "-q"], **run)
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), want, rtol=0, atol=1e-12)

    # ldd: every library the extension needs found, in the venv (the wheel's metadeform.libs/) or,
    # for the runtime alone, in the system
    r = subprocess.run(["ldd", str(ext)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    bad = []
    for line in r.stdout.splitlines():
        line = line.strip()
        if "=>" not in line:  # linux-vdso, the loader by its absolute path
            continue
        name, where = (s.strip() for s in line.split("=>", 1))
        path = where.split(" (")[0].strip()
        found = path not in ("", "not found")
        inside = found and pathlib.Path(path).resolve().is_relative_to(venv.resolve())
        if not found or not (inside or RUNTIME.match(name)):
            bad.append(line)
    assert not bad, "resolved outside the wheel:\n" + "\n".join(bad)
