"""metadeform.io.shapes: the shapes of mesh and points constraints, read from files."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from metadeform import io
from metadeform.errors import FormatError


def _tetra():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return V, F


def test_ply_mesh_is_read_as_written_without_open3d(tmp_path):
    V, F = _tetra()
    path = tmp_path / "t.ply"
    io.write(io.Geometry(V, faces=F), path)
    got_v, got_f = io.load_mesh(path)
    assert got_v.dtype == np.float64 and got_f.dtype == np.int64
    assert np.array_equal(got_v, V) and np.array_equal(got_f, F)
    code = f"import sys; from metadeform.io import load_mesh; load_mesh({str(path)!r}); print('open3d' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"  # the bake of a batch does not pay Open3D's import


def test_obj_mesh_and_missing_file(tmp_path):
    pytest.importorskip("open3d")
    V, F = _tetra()
    path = tmp_path / "t.obj"
    io.write(io.Geometry(V, faces=F), path)
    got_v, got_f = io.load_mesh(path)
    assert np.array_equal(got_v[got_f], V[F])  # Open3D may renumber the vertices of an OBJ
    with pytest.raises(FormatError, match="no such file"):
        io.load_mesh(tmp_path / "missing.ply")
