"""The filter scripts in Debian's real MeshLab 2020.09, run headless: ``xvfb-run -a meshlabserver``.

This is the MeshLab that Debian 11 and 12 and Ubuntu 22.04 install (``apt-get install meshlab``;
the Makefile's ``APT_PACKAGES`` installs it with ``xvfb``). Its filter names differ from
pymeshlab's, so the scripts are written with ``meshlab="2020.09"``; it computes in single
precision (float coordinates and custom attributes) and writes float PLY files, so the results are
compared with ``metadeform deform`` (:func:`metadeform.process.deform_file`) on the same float PLY
input to the precision of the file written: a few float32 units in the last place of the mesh's
size. Its OBJ importer aborts on pymeshlab's ``cow.obj``, so the meshes are given as PLY.

The tests are skipped only where the ``meshlabserver`` binary is absent.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import metadeform as md
from metadeform import io, mlx
from metadeform._meshlab_versions import installed_versions
from metadeform.process import deform_file

EXPERIMENTS = Path(__file__).resolve().parent.parent / "plugins" / "meshlab" / "experiments"
VERSION = "2020.09"

#: Agreement bound, in float32 units (eps32 = 2**-23) of the mesh's largest coordinate.
FLOAT32_UNITS = 2.0

pytestmark = [
    pytest.mark.meshlab,
    pytest.mark.skipif(
        shutil.which("meshlabserver") is None,
        reason="Debian's meshlabserver is not installed (apt-get install meshlab xvfb, as the Makefile does)",
    ),
]


def _generator():
    spec = importlib.util.spec_from_file_location("meshlab_experiments_generate", EXPERIMENTS / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GEN = _generator()


def _command() -> list[str]:
    if shutil.which("xvfb-run"):
        return ["xvfb-run", "-a", "meshlabserver"]
    if os.environ.get("DISPLAY"):
        return ["meshlabserver"]
    pytest.fail("meshlabserver needs a display: install xvfb (xvfb-run), as the Makefile's APT_PACKAGES does")


def meshlabserver(inp: Path, out: Path, script: Path) -> subprocess.CompletedProcess:
    """``xvfb-run -a meshlabserver -i inp -o out -s script``."""
    return subprocess.run(
        [*_command(), "-i", str(inp), "-o", str(out), "-s", str(script)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def _apply(inp: Path, script_text: str, tmp_path: Path, name: str) -> np.ndarray:
    script = tmp_path / f"{name}.mlx"
    script.write_text(script_text)
    out = tmp_path / f"{name}_out.ply"
    run = meshlabserver(inp, out, script)
    assert run.returncode == 0 and out.exists(), f"{name}: meshlabserver failed:\n{run.stdout[-3000:]}{run.stderr}"
    return io.read(str(out)).points


def _bound(points: np.ndarray) -> float:
    return FLOAT32_UNITS * float(np.finfo(np.float32).eps) * float(np.abs(points).max())


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    """The sample meshes as float PLY files: ``{"cow": path, "teapot": path}``."""
    pytest.importorskip("pymeshlab")  # the cow is pymeshlab's sample mesh
    folder = tmp_path_factory.mktemp("meshes")
    return {name: GEN.write_sample_mesh(name, folder / f"{name}.ply", np.float32) for name in ("cow", "teapot")}


def test_meshlabserver_reports_its_version():
    assert installed_versions().get("meshlabserver") == VERSION


def test_scripts_for_newer_meshlab_are_refused(samples, tmp_path):
    # why the version table exists: 2020.09 does not know the newer name of the attribute filter
    script = tmp_path / "newest.mlx"
    script.write_text(mlx.mlx_text(md.examples.path("fig3_cow_segment")))
    run = meshlabserver(samples["cow"], tmp_path / "out.ply", script)
    assert run.returncode != 0
    assert "filter Define New Per Vertex Custom Scalar Attribute not found" in run.stdout + run.stderr


def _golden(c: dict) -> bool:
    """A segment or polyline in a non-Euclidean metric: 240 filters a segment (the golden-section search)."""
    return c["kind"] in ("segment", "polyline") and c.get("metric", "euclidean") != "euclidean"


def _spec_cases():
    from test_mlx import ALL_KINDS

    closed = [c for c in ALL_KINDS["constraints"] if not _golden(c)]
    searched = next(c for c in ALL_KINDS["constraints"] if _golden(c) and c["kind"] == "segment")
    # every kind, potential, plateau and point metric in one script; one golden-section search
    # (MeshLab 2020.09 spends ~9 ms a filter whatever the mesh, so the searches are not all run)
    return {"closed_forms": {"constraints": closed}, "searched_segment": {"constraints": [searched]}}


@pytest.mark.parametrize("case", ["closed_forms", "searched_segment"])
def test_every_kind_agrees_with_metadeform_deform(samples, tmp_path, case):
    spec_dict = _spec_cases()[case]
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(spec_dict))
    got = _apply(samples["cow"], mlx.mlx_text(spec_dict, meshlab=VERSION), tmp_path, case)
    ref = io.read(str(deform_file(spec, samples["cow"], tmp_path / "ref.ply").output)).points
    src = io.read(str(samples["cow"])).points
    assert np.abs(ref - src).max() > 0.01
    assert np.abs(got - ref).max() <= _bound(ref)


def test_selected_only_moves_only_the_selection(samples, tmp_path):
    spec = md.examples.path("fig3_cow_segment")
    text = mlx.mlx_text(spec, meshlab=VERSION, selected_only=True)
    root = ET.fromstring(text.split("\n", 1)[1])
    assert {p.get("name"): p.get("value") for p in root[-1]}["onselected"] == "true"
    # select first, in the same script: Conditional Vertex Selection (parameter condSelect)
    select = (
        ' <filter name="Conditional Vertex Selection">\n'
        '  <Param type="RichString" name="condSelect" value="z &lt; 0" description="boolean function" '
        'tooltip="type a boolean function that will be evaluated in order to select a subset of vertices"/>\n'
        " </filter>\n"
    )
    head, body = text.split("<FilterScript>\n", 1)
    got = _apply(samples["cow"], f"{head}<FilterScript>\n{select}{body}", tmp_path, "selected")
    src = io.read(str(samples["cow"])).points
    ref = md.Deformer.from_spec(spec)(src)
    chosen = src[:, 2] < 0
    assert chosen.any() and not chosen.all()
    np.testing.assert_array_equal(got[~chosen], src[~chosen])  # the others, bit for bit
    assert np.abs(ref[chosen] - src[chosen]).max() > 0.05
    assert np.abs(got[chosen] - ref[chosen]).max() <= _bound(ref)

    # with no selection at all MeshLab refuses the script
    script = tmp_path / "nothing.mlx"
    script.write_text(text)
    run = meshlabserver(samples["cow"], tmp_path / "nothing.ply", script)
    assert run.returncode != 0 and "Cannot apply only on selection" in run.stdout + run.stderr


def test_experiment_scripts_agree_with_metadeform_deform(samples, tmp_path):
    """Every script of ``experiments/meshlab-2020.09/`` on its sample mesh (the figures per version)."""
    worst = 0.0
    for name, spec in GEN.experiments().items():
        inp = samples[GEN.model(spec)]
        script = EXPERIMENTS / "meshlab-2020.09" / f"{name}.mlx"
        assert script.read_text() == mlx.mlx_text(spec, meshlab=VERSION), f"{name}: run {EXPERIMENTS / 'generate.py'}"
        out = tmp_path / f"{name}.ply"
        run = meshlabserver(inp, out, script)
        assert run.returncode == 0, f"{name}: meshlabserver failed:\n{run.stdout[-3000:]}{run.stderr}"
        got = io.read(str(out)).points
        assert got.dtype == np.float32  # what MeshLab 2020.09 writes
        ref = io.read(str(deform_file(spec, inp, tmp_path / f"{name}_ref.ply").output)).points
        err = float(np.abs(got.astype(np.float64) - ref).max())
        assert err <= _bound(ref), f"{name}: meshlabserver and metadeform deform differ by {err:.3g}"
        worst = max(worst, err)
    print(f"MeshLab {VERSION} (meshlabserver): experiments agree with metadeform deform to {worst:.3g}")


@pytest.mark.parametrize("selected", [False, True])
def test_a_base_agrees_with_metadeform_deform(samples, tmp_path, selected):
    """A spec's base: MeshLab 2020.09's matrix filter after the coordinate pass (with
    ``selected_only``, in the coordinate functions instead: the others stay bit for bit)."""
    spec_dict = {
        "constraints": md.load_spec(md.examples.path("fig3_cow_segment"))["constraints"],
        "base": {
            "rotate": {"axis": [0.2, 1, 0.3], "degrees": 17},
            "scale": [1.1, 0.9, 1.05],
            "translate": [0.3, -0.1, 0.2],
        },
    }
    text = mlx.mlx_text(spec_dict, meshlab=VERSION, selected_only=selected)
    assert (mlx.MATRIX_FILTER in text) is not selected
    if selected:
        select = (
            ' <filter name="Conditional Vertex Selection">\n'
            '  <Param type="RichString" name="condSelect" value="z &lt; 0" description="boolean function" '
            'tooltip="type a boolean function that will be evaluated in order to select a subset of vertices"/>\n'
            " </filter>\n"
        )
        head, body = text.split("<FilterScript>\n", 1)
        text = f"{head}<FilterScript>\n{select}{body}"
    got = _apply(samples["cow"], text, tmp_path, "base")
    src = io.read(str(samples["cow"])).points
    chosen = src[:, 2] < 0 if selected else np.ones(len(src), dtype=bool)
    ref = md.Deformer.from_spec(spec_dict)(src, weights=chosen.astype(np.float64))
    np.testing.assert_array_equal(got[~chosen], src[~chosen])
    assert np.abs(ref[chosen] - src[chosen]).max() > 0.05
    assert np.abs(got - ref).max() <= _bound(ref)
