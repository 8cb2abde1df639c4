"""The experiment scripts of ``experiments/`` (MeshLab 2021.10 and later) in pymeshlab, on the sample meshes.

Each script is applied by pymeshlab (MeshLab 2025.07, double precision) to its sample mesh (the
cow, or the teapot stand-in of ``generate.py``) given as a double PLY file, the result is saved as
PLY and compared with ``metadeform deform`` (:func:`metadeform.process.deform_file`) of the same
file: they agree to the precision of the file written (a few units in the last place of a double).
The scripts of ``experiments/meshlab-2020.09/`` run in Debian's meshlabserver in the core's
``tests/test_meshlabserver.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

import metadeform as md
from metadeform import io, mlx
from metadeform.process import deform_file

pymeshlab = pytest.importorskip("pymeshlab")
pytestmark = pytest.mark.meshlab

from metadeform_meshlab.bench import _quiet  # noqa: E402  (see conftest.py)

#: Agreement bound, in float64 units (eps64 = 2**-52) of the mesh's largest coordinate.
FLOAT64_UNITS = 8.0


def test_experiment_scripts_agree_with_metadeform_deform(generator, sample_plys, tmp_path):
    worst = 0.0
    for name, spec in generator.experiments().items():
        inp = sample_plys[generator.model(spec)]
        script = generator.HERE / f"{name}.mlx"
        assert script.read_text() == mlx.mlx_text(spec), f"{name}: run {generator.HERE / 'generate.py'}"
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(inp))
        with _quiet():
            ms.load_filter_script(str(script))
            ms.apply_filter_script()
        out = tmp_path / f"{name}.ply"
        ms.save_current_mesh(str(out))
        got = io.read(str(out)).points
        assert got.dtype == np.float64  # pymeshlab writes doubles
        ref = io.read(str(deform_file(spec, inp, tmp_path / f"{name}_ref.ply").output)).points
        bound = FLOAT64_UNITS * np.finfo(np.float64).eps * np.abs(ref).max()
        err = float(np.abs(got - ref).max())
        assert err <= bound, f"{name}: pymeshlab and metadeform deform differ by {err:.3g}"
        worst = max(worst, err)
    print(f"MeshLab {mlx.NEWEST} (pymeshlab): experiments agree with metadeform deform to {worst:.3g}")


def test_the_teapot_stand_in_is_reached_by_both_constraints_of_fig4(generator, sample_plys):
    spec = generator.experiments()["fig4_teapot_polygons"]
    points = io.read(str(sample_plys["teapot"])).points
    moved = np.linalg.norm(md.Deformer.from_spec(spec)(points) - points, axis=1) > 1e-3
    lid = points[:, 1] > 2.4
    handle = points[:, 0] < -2.3
    assert moved[lid].any() and moved[handle].any()
