"""The MeshLab filter-script writer (metadeform.mlx) and its table of MeshLab versions.

The scripts are applied by pymeshlab (MeshLab 2025.07) to the cow of pymeshlab's sample meshes and
must agree with the native Deformer to 1e-6 (they agree to ~1e-15: MeshLab stores coordinates and
custom attributes in double precision and muparser computes in double). Debian's MeshLab 2020.09
runs the scripts written for it in ``test_meshlabserver.py``.
"""

from __future__ import annotations

import contextlib
import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import metadeform as md
from metadeform import mlx
from metadeform.errors import SpecError

TOL = 1e-6


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return (np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k).tolist()


# every expressible kind, every potential, plateaus, every metric, anisotropic points
ALL_KINDS = {
    "constraints": [
        {"kind": "point", "center": [0.0, 0.2, 0.7], "radius": 0.35, "offset": [0.05, 0.1, 0.02]},
        {
            "kind": "point",
            "center": [0.1, 0.0, -0.5],
            "radius": 0.3,
            "offset": [0.0, 0.08, 0.0],
            "potential": "murakami",
            "metric": "manhattan",
        },
        {
            "kind": "point",
            "center": [-0.1, 0.1, -0.2],
            "radius": 0.3,
            "offset": [0.03, 0, 0.05],
            "potential": "nishimura",
            "metric": "chebyshev",
            "plateau": 0.1,
        },
        {
            "kind": "point",
            "center": [0.0, -0.3, 0.0],
            "radius": 0.4,
            "offset": [0.0, -0.05, 0.04],
            "potential": "linear",
            "metric": {"p": 3.0},
        },
        {
            "kind": "point",
            "center": [0.0, 0.3, 0.2],
            "radius": 0.4,
            "offset": [0.04, 0.0, 0.0],
            "potential": {"bezier": [1, 0.9, 0.3, 0.1, 0]},
            "metric": {"blend": 0.4},
        },
        {
            "kind": "point",
            "center": [0.1, 0.1, 0.4],
            "radii": [0.2, 0.3, 0.5],
            "rotation": _rot([1, 2, 3], 0.7),
            "offset": [0.0, 0.05, 0.05],
            "plateau": 0.2,
            "metric": {"p": 1.5},
        },
        {"kind": "point", "center": [0.0, -0.2, -0.6], "radii": [0.3, 0.2, 0.25], "offset": [0.02, 0.0, 0.03]},
        {"kind": "segment", "start": [0, 0.3, -0.6], "end": [0, 0.35, 0.5], "radius": 0.2, "offset": [0, 0.1, 0]},
        {
            "kind": "segment",
            "start": [0.2, -0.4, -0.6],
            "end": [-0.1, -0.3, 0.5],
            "radius": 0.25,
            "offset": [0.05, 0, 0],
            "metric": "manhattan",
            "potential": "murakami",
        },
        {
            "kind": "segment",
            "start": [-0.2, 0.0, -0.6],
            "end": [0.1, 0.2, 0.4],
            "radius": 0.2,
            "offset": [0.0, 0.0, 0.03],
            "metric": "chebyshev",
        },
        {
            "kind": "polyline",
            "points": [[0.2, 0, -0.8], [0, 0.1, -0.3], [-0.2, 0, 0.2], [0.1, -0.2, 0.8]],
            "radius": 0.2,
            "offset": [0.0, 0.0, 0.06],
            "plateau": 0.05,
        },
        {
            "kind": "polyline",
            "points": [[-0.3, -0.5, -0.5], [0.3, -0.5, 0.0], [0, -0.4, 0.6]],
            "radius": 0.2,
            "offset": [0.03, 0.03, 0],
            "metric": {"blend": 0.5},
            "potential": "linear",
        },
        {
            "kind": "polyline",
            "points": [[0.3, 0.0, -0.3], [0.3, 0.2, 0.3]],
            "radius": 0.2,
            "offset": [0.02, 0.0, 0.0],
            "metric": {"p": 4.0},
            "potential": {"bezier": [1, 0.5, 0]},
        },
        {
            "kind": "polygon",
            "vertices": [
                [-0.3, 0.45, -0.3],
                [0.3, 0.45, -0.35],
                [0.0, 0.45, 0.0],
                [0.3, 0.45, 0.35],
                [-0.3, 0.45, 0.3],
            ],
            "radius": 0.25,
            "offset": [0, 0.08, 0],
        },
        {
            "kind": "triangle",
            "vertices": [[0.3, -0.6, 0.6], [0.3, 0.3, 0.9], [0.3, 0.3, 0.3]],
            "radius": 0.2,
            "offset": [0.1, 0, 0],
            "potential": "nishimura",
        },
        {"kind": "sphere", "center": [0, 0.1, 0.8], "sphere_radius": 0.1, "radius": 0.3, "offset": [0, 0.05, 0.1]},
        {
            "kind": "box",
            "center": [0, -0.5, -0.6],
            "half_extents": [0.1, 0.05, 0.1],
            "rotation": _rot([0, 1, 1], 0.5),
            "radius": 0.3,
            "offset": [0, -0.05, 0],
            "plateau": 0.05,
        },
        {
            "kind": "box",
            "center": [0.2, 0.2, 0.0],
            "half_extents": [0.05, 0.1, 0.2],
            "radius": 0.15,
            "offset": [0.02, 0.02, 0.0],
            "potential": "murakami",
        },
        {
            "kind": "capsule",
            "start": [0, 0, -0.3],
            "end": [0, 0, 0.3],
            "capsule_radius": 0.1,
            "radius": 0.3,
            "offset": [0.02, 0.0, 0.0],
            "potential": {"bezier": [1, 1, 0, 0]},
        },
    ]
}


def _many_segments(n, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "constraints": [
            {
                "kind": "segment",
                "start": (rng.random(3) - 0.5).tolist(),
                "end": (rng.random(3) - 0.5).tolist(),
                "radius": float(0.1 + 0.2 * rng.random()),
                "offset": (0.05 * (rng.random(3) - 0.5)).tolist(),
                "potential": ["wyvill", "murakami", "nishimura", "linear"][i % 4],
            }
            for i in range(n)
        ]
    }


def _long_polygon_and_polyline(n=120):
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rad = 0.3 + 0.15 * np.cos(5 * ang)  # non-convex star
    poly = np.stack([rad * np.cos(ang), np.full(n, 0.1), 0.8 * rad * np.sin(ang) / 0.3], 1)
    line = np.stack([0.2 * np.cos(ang), np.full(n, -0.2), 0.8 * np.sin(ang)], 1)
    return {
        "constraints": [
            {"kind": "polygon", "vertices": poly.tolist(), "radius": 0.3, "offset": [0, 0.1, 0]},
            {"kind": "polyline", "points": line.tolist(), "radius": 0.15, "offset": [0.05, 0, 0]},
        ]
    }


@contextlib.contextmanager
def _quiet_fd1():
    """pymeshlab prints 'Reading filter with name ...' on the C stdout for each filter."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _apply_mlx(mesh_path, script):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(mesh_path))
    before = ms.current_mesh().vertex_matrix().copy()
    with _quiet_fd1():
        ms.load_filter_script(str(script))
        ms.apply_filter_script()
    return before, ms.current_mesh().vertex_matrix().copy()


def _check_against_native(spec, cow, tmp_path, name):
    script = mlx.write_mlx(spec, tmp_path / f"{name}.mlx")
    before, after = _apply_mlx(cow, script)
    native = md.Deformer.from_spec(spec)(before)
    moved = np.abs(native - before).max()
    assert moved > 1e-3, "the test spec should move the cow"
    err = np.abs(after - native).max()
    assert err < TOL, f"{name}: .mlx and Deformer differ by {err}"
    return err


@pytest.mark.meshlab
def test_every_kind_potential_metric_agrees_with_deformer(cow_obj, tmp_path):
    _check_against_native(ALL_KINDS, cow_obj, tmp_path, "all")


@pytest.mark.parametrize("index", range(len(ALL_KINDS["constraints"])))
@pytest.mark.meshlab
def test_each_constraint_alone_agrees(cow_obj, tmp_path, index):
    # one constraint at a time: an error in one kind cannot hide behind the others
    c = ALL_KINDS["constraints"][index]
    _check_against_native({"constraints": [c]}, cow_obj, tmp_path, f"c{index}")


@pytest.mark.meshlab
def test_64_constraints_split_across_passes(cow_obj, tmp_path):
    spec = _many_segments(64)
    passes, coords = mlx.mlx_passes(spec)
    longest = max(len(e) for _, e in passes + [("", c) for c in coords])
    assert longest < mlx.MAX_EXPRESSION < 20000
    # the displacement is accumulated in several passes (8 weight registers per pass)
    assert sum(1 for reg, _ in passes if reg == "md_dx") == 8
    _check_against_native(spec, cow_obj, tmp_path, "many64")


@pytest.mark.meshlab
def test_long_polygon_and_polyline_are_chunked(cow_obj, tmp_path):
    spec = _long_polygon_and_polyline(120)
    passes, _ = mlx.mlx_passes(spec)
    assert max(len(e) for _, e in passes) < mlx.MAX_EXPRESSION
    # the crossing product and the boundary minimum need more than one pass each
    assert sum(1 for reg, _ in passes if reg == "md_s") > 1
    assert sum(1 for reg, e in passes if reg == "md_r" and e.startswith("min(md_r,")) > 1
    _check_against_native(spec, cow_obj, tmp_path, "longpoly")


def test_unsupported_kind_names_the_constraint():
    spec = {
        "constraints": [dict(ALL_KINDS["constraints"][0]) for _ in range(3)]
        + [
            {
                "kind": "bezier",
                "control_points": [[0, 0, 0], [0.1, 0.2, 0], [0.3, 0.1, 0.1]],
                "radius": 0.2,
                "offset": [0, 0.1, 0],
            }
        ]
    }
    with pytest.raises(SpecError, match=r"constraints\[3\] \(bezier\): cannot be expressed as a MeshLab filter script"):
        mlx.mlx_text(spec)


def test_invalid_spec_is_a_spec_error(tmp_path):
    with pytest.raises(SpecError, match=r"constraints\[0\]\.radius"):
        mlx.write_mlx(
            {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": -1, "offset": [0, 0, 1]}]},
            tmp_path / "x.mlx",
        )
    assert not list(tmp_path.iterdir())


def test_script_is_wellformed_xml_with_meshlab_filter_names(tmp_path):
    out = mlx.write_mlx(ALL_KINDS, tmp_path / "s.mlx")
    assert [p.name for p in tmp_path.iterdir()] == ["s.mlx"]  # no temporary file left
    root = ET.parse(out).getroot()
    assert root.tag == "FilterScript"
    names = [f.get("name") for f in root]
    assert names[-1] == "Per Vertex Geometric Function"
    assert set(names[:-1]) == {"Define New Per Vertex Custom Scalar Attribute"}
    params = {p.get("name"): p.get("value") for p in root[-1]}
    assert params == {"x": "x+md_dx", "y": "y+md_dy", "z": "z+md_dz", "onselected": "false"}
    # the text round-trips the expressions (XML escaping of <, >, &&)
    passes, _ = mlx.mlx_passes(ALL_KINDS)
    assert [(f[0].get("value"), f[1].get("value")) for f in root[:-1]] == passes


def test_deformer_spec_and_file_inputs_give_the_same_script(tmp_path):
    import json

    path = tmp_path / "spec.json"
    path.write_text(json.dumps(ALL_KINDS))
    d = md.Deformer.from_spec(ALL_KINDS)
    assert mlx.mlx_text(d) == mlx.mlx_text(ALL_KINDS) == mlx.mlx_text(path)


def test_zero_offset_constraints_leave_coordinates_alone():
    spec = {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 0]}]}
    passes, coords = mlx.mlx_passes(spec)
    assert passes == [] and coords == ("x", "y", "z")
    spec["constraints"][0]["offset"] = [0, 0.5, 0]
    passes, coords = mlx.mlx_passes(spec)
    assert coords == ("x", "y+md_dy", "z")


def test_cli_subcommand(tmp_path, capsys):
    import json

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(ALL_KINDS))
    from metadeform.cli import main

    assert main(["mlx", str(spec), "-o", str(tmp_path / "out.mlx")]) == 0
    assert (tmp_path / "out.mlx").read_text() == mlx.mlx_text(ALL_KINDS)
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "constraints": [
                    {"kind": "bezier", "control_points": [[0, 0, 0], [1, 0, 0]], "radius": 1, "offset": [0, 0, 1]}
                ]
            }
        )
    )
    assert main(["mlx", str(bad), "-o", str(tmp_path / "bad.mlx")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("metadeform: error: constraints[0] (bezier): cannot be expressed") and err.count("\n") == 1
    assert not (tmp_path / "bad.mlx").exists()


def test_grid_kinds_are_refused_before_anything_is_baked(tmp_path):
    # a mesh constraint naming a file that does not exist: the kind is refused first, so the
    # error is about the script, not about the missing file (nothing was read or baked)
    spec = {
        "constraints": [
            ALL_KINDS["constraints"][0],
            {"kind": "mesh", "path": str(tmp_path / "missing.obj"), "radius": 0.1, "offset": [0, 0, 0.1]},
        ]
    }
    with pytest.raises(md.SpecError, match=r"^constraints\[1\] \(mesh\): cannot be expressed as a MeshLab"):
        mlx.mlx_text(spec)


def _generator():
    import importlib.util

    exp = Path(__file__).resolve().parent.parent / "plugins" / "meshlab" / "experiments"
    spec = importlib.util.spec_from_file_location("meshlab_experiments_generate", exp / "generate.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    return exp, gen


def test_experiment_scripts_are_up_to_date():
    # plugins/meshlab/experiments/**.mlx are generated from the specs in data/ (generate.py), for
    # each MeshLab dialect: the folder itself (newest) and meshlab-2020.09/
    exp, gen = _generator()
    names = gen.experiments()
    assert len(names) >= 9, names
    assert gen.FOLDERS == {".": mlx.NEWEST, "meshlab-2020.09": "2020.09"}
    wanted = gen.scripts()
    assert len(wanted) == len(names) * len(gen.FOLDERS)
    for rel, text in wanted.items():
        path = exp / rel
        assert path.exists() and path.read_text() == text, f"{rel}: run {exp / 'generate.py'}"
    for name, s in names.items():
        assert wanted[Path(".") / f"{name}.mlx"] == mlx.mlx_text(s)
        assert wanted[Path("meshlab-2020.09") / f"{name}.mlx"] == mlx.mlx_text(s, meshlab="2020.09")
    stale = [p for folder in gen.FOLDERS for p in (exp / folder).glob("*.mlx") if p.relative_to(exp) not in wanted]
    assert not stale, f"scripts no spec produces: {stale}; run {exp / 'generate.py'}"


# --------------------------------------------------------------------------------------------
# MeshLab versions: one table of the names that differ, a test per version
# --------------------------------------------------------------------------------------------
SMALL = {"constraints": [ALL_KINDS["constraints"][0], ALL_KINDS["constraints"][13]]}


@pytest.mark.parametrize("row", mlx.RELEASES, ids=[r.version for r in mlx.RELEASES])
def test_each_version_gets_its_filter_names_and_parameters(row, tmp_path):
    text = mlx.mlx_text(SMALL, meshlab=row.version)
    assert mlx.write_mlx(SMALL, tmp_path / "s.mlx", meshlab=row.version).read_text() == text
    root = ET.fromstring(text.split("\n", 1)[1])
    passes, coords = mlx.mlx_passes(SMALL)
    assert [f.get("name") for f in root] == [row.attribute_filter] * len(passes) + [row.coord_filter]
    for f, (reg, expr) in zip(root, passes):
        params = [(p.get("name"), p.get("type"), p.get("description"), p.get("tooltip")) for p in f]
        assert params == [(q.name, q.type, q.description, q.tooltip) for q in row.attribute_params]
        assert [p.get("value") for p in f] == [reg, expr]
    expected = [*row.coord_params, row.selection_param]
    assert [p.get("name") for p in root[-1]] == [q.name for q in expected]
    assert [p.get("value") for p in root[-1]] == [*coords, "false"]
    # the names the table holds for that version
    year = int(row.version[:4])
    if row.version == "2020.09":
        assert row.attribute_filter == "Define New Per Vertex Attribute" and row.registers == "float"
        assert row.attribute_params[1].description == "Function ="
    else:
        assert year >= 2021 and row.attribute_filter == "Define New Per Vertex Custom Scalar Attribute"
        assert row.attribute_params[1].description == "Scalar function ="
    assert row.coord_filter == "Per Vertex Geometric Function"
    assert [q.name for q in row.coord_params] == ["x", "y", "z"] and row.selection_param.name == "onselected"
    assert mlx.release(row.version) is row


def test_default_is_the_newest_and_versions_between_rows_use_the_older_row():
    assert mlx.NEWEST == mlx.RELEASES[-1].version == "2025.07"
    assert mlx.mlx_text(SMALL) == mlx.mlx_text(SMALL, meshlab=mlx.NEWEST) == mlx.mlx_text(SMALL, meshlab="newest")
    # 2021.10 and later read the same scripts; 2020.09 needs its own
    assert len({mlx.mlx_text(SMALL, meshlab=r.version) for r in mlx.RELEASES[1:]}) == 1
    assert mlx.mlx_text(SMALL, meshlab="2020.09") != mlx.mlx_text(SMALL)
    for given, row in [
        ("2022.2", "2022.02"),
        ("2025.07d", "2025.07"),
        ("2025.7.post1", "2025.07"),
        ("2021.07", "2020.09"),  # before the rename of October 2021
        ("2020.12", "2020.09"),
        ("2024.05", "2023.12"),
        ("2031.01", "2025.07"),  # newer than the table: its newest row
    ]:
        assert mlx.release(given).version == row, given


@pytest.mark.parametrize(
    ("given", "message"),
    [
        ("2016.12", r"^meshlab: MeshLab 2016\.12 is older than the oldest version .* \(2020\.09\)"),
        ("1.3.4BETA", r"^meshlab: MeshLab 1\.3\.4BETA is older than"),
        ("banana", r"^meshlab: 'banana' is not a MeshLab version"),
        ("2020.13", r"^meshlab: '2020\.13' is not a MeshLab version"),
    ],
)
def test_unknown_versions_are_refused_naming_them(given, message):
    with pytest.raises(md.InputError, match=message):
        mlx.mlx_text(SMALL, meshlab=given)


def test_a_version_that_cannot_express_selection_is_named():
    import dataclasses

    from metadeform._meshlab_versions import require_selection

    row = dataclasses.replace(mlx.RELEASES[0], selection_param=None)
    with pytest.raises(SpecError, match=r"^selected_only: MeshLab 2020\.09 cannot express it: its 'Per Vertex"):
        require_selection(row, "2020.09")


@pytest.mark.meshlab  # runs meshlabserver for its version
def test_auto_reads_the_installed_versions(monkeypatch):
    from metadeform import _meshlab_versions as versions

    # the real programs: pymeshlab is installed here (and meshlabserver where Debian's MeshLab is)
    found = versions.installed_versions()
    assert mlx.release(found["pymeshlab"]).dialect == mlx.RELEASES[-1].dialect
    for program, version in found.items():
        assert program in ("pymeshlab", "meshlabserver") and mlx.release(version)
    monkeypatch.setattr(versions, "installed_versions", lambda: {"pymeshlab": "2025.07"})
    assert mlx.mlx_text(SMALL, meshlab="auto") == mlx.mlx_text(SMALL)
    monkeypatch.setattr(versions, "installed_versions", lambda: {"meshlabserver": "2020.09"})
    assert mlx.mlx_text(SMALL, meshlab="auto") == mlx.mlx_text(SMALL, meshlab="2020.09")
    monkeypatch.setattr(versions, "installed_versions", lambda: {"pymeshlab": "2023.12", "meshlabserver": "2022.02"})
    assert mlx.mlx_text(SMALL, meshlab="auto") == mlx.mlx_text(SMALL)  # the same scripts
    monkeypatch.setattr(versions, "installed_versions", lambda: {"pymeshlab": "2025.07", "meshlabserver": "2020.09"})
    with pytest.raises(md.InputError, match=r"pymeshlab \(MeshLab 2025\.07\) and meshlabserver \(MeshLab 2020\.09\)"):
        mlx.mlx_text(SMALL, meshlab="auto")
    monkeypatch.setattr(versions, "installed_versions", dict)
    with pytest.raises(md.InputError, match="neither pymeshlab nor meshlabserver is installed"):
        mlx.mlx_text(SMALL, meshlab="auto")


def _pymeshlab_apply_in_subprocess(mesh, script):
    """Apply a script in a fresh interpreter: after a script fails, pymeshlab 2025.7 may crash the
    interpreter at a later ``load_new_mesh`` (the next test's), so a failing script runs apart."""
    import subprocess
    import sys

    code = (
        "import sys, pymeshlab\n"
        "ms = pymeshlab.MeshSet()\n"
        "ms.load_new_mesh(sys.argv[1])\n"
        "try:\n"
        "    ms.load_filter_script(sys.argv[2])\n"
        "    ms.apply_filter_script()\n"
        "except pymeshlab.PyMeshLabException as exc:\n"
        "    print('REFUSED:', exc, file=sys.stderr, flush=True)\n"
        "    import os; os._exit(3)\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code, str(mesh), str(script)], capture_output=True, text=True, timeout=300, check=False
    )


@pytest.mark.meshlab
def test_pymeshlab_refuses_the_2020_09_script(cow_obj, tmp_path):
    script = mlx.write_mlx(SMALL, tmp_path / "old.mlx", meshlab="2020.09")
    run = _pymeshlab_apply_in_subprocess(cow_obj, script)
    assert run.returncode == 3 and "REFUSED:" in run.stderr, run.stderr[-2000:]


# --------------------------------------------------------------------------------------------
# selected_only (--selected-only), in pymeshlab
# --------------------------------------------------------------------------------------------
def _selected_run(cow_obj, tmp_path, condition):
    import pymeshlab

    spec = md.examples.path("fig3_cow_segment")
    script = mlx.write_mlx(spec, tmp_path / "sel.mlx", selected_only=True)
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(cow_obj))
    before = ms.current_mesh().vertex_matrix().copy()
    ms.compute_selection_by_condition_per_vertex(condselect=condition)
    with _quiet_fd1():
        ms.load_filter_script(str(script))
        ms.apply_filter_script()
    m = ms.current_mesh()
    return spec, before, m.vertex_matrix().copy(), m.vertex_selection_array().copy()


@pytest.mark.meshlab
def test_selected_only_moves_only_the_selected_vertices(cow_obj, tmp_path):
    root = ET.parse(mlx.write_mlx(SMALL, tmp_path / "s.mlx", selected_only=True)).getroot()
    assert {p.get("name"): p.get("value") for p in root[-1]}["onselected"] == "true"
    spec, before, after, selected = _selected_run(cow_obj, tmp_path, "z < 0")
    chosen = before[:, 2] < 0
    np.testing.assert_array_equal(selected, chosen)
    native = md.Deformer.from_spec(spec)(before)
    assert np.abs(native[chosen] - before[chosen]).max() > 0.05 and not chosen.all()
    np.testing.assert_array_equal(after[~chosen], before[~chosen])
    assert np.abs(after[chosen] - native[chosen]).max() < TOL


@pytest.mark.meshlab
def test_selected_only_without_a_selection_is_refused(cow_obj, tmp_path):
    script = mlx.write_mlx(md.examples.path("fig3_cow_segment"), tmp_path / "sel.mlx", selected_only=True)
    run = _pymeshlab_apply_in_subprocess(cow_obj, script)
    assert run.returncode == 3 and "Cannot apply only on selection" in run.stderr, run.stderr[-2000:]


def test_cli_meshlab_and_selected_only(tmp_path, capsys, monkeypatch):
    import json

    from metadeform import _meshlab_versions as versions
    from metadeform.cli import main

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(SMALL))
    out = tmp_path / "out.mlx"
    assert main(["mlx", str(spec), "-o", str(out), "--meshlab", "2020.09", "--selected-only"]) == 0
    assert out.read_text() == mlx.mlx_text(SMALL, meshlab="2020.09", selected_only=True)
    assert "for MeshLab 2020.09, selected vertices only" in capsys.readouterr().out
    assert main(["mlx", str(spec), "-o", str(out), "--meshlab", "2022.2"]) == 0
    assert out.read_text() == mlx.mlx_text(SMALL, meshlab="2022.02")
    monkeypatch.setattr(versions, "installed_versions", lambda: {"meshlabserver": "2020.09"})
    assert main(["mlx", str(spec), "-o", str(out), "--meshlab", "auto"]) == 0
    assert out.read_text() == mlx.mlx_text(SMALL, meshlab="2020.09")
    assert "for MeshLab 2020.09" in capsys.readouterr().out
    bad = tmp_path / "bad.mlx"
    assert main(["mlx", str(spec), "-o", str(bad), "--meshlab", "2016.12"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("metadeform: error: meshlab: MeshLab 2016.12 is older") and err.count("\n") == 1
    assert not bad.exists()


# ------------------------------------------------------------------------------ the spec's base
BASE = {"rotate": {"axis": [0.3, 1, 0.2], "degrees": 21}, "scale": [1.2, 0.9, 1.05], "translate": [0.4, -0.3, 0.25]}


@pytest.mark.meshlab
@pytest.mark.parametrize(
    "base",
    [
        BASE,
        {"translate": [123456.789012345, -0.1, 3e-7]},  # not a float32 value: the rest in double
        {"matrix": [[0, -1, 0, 2.5], [1, 0, 0, 0], [0, 0, 1, -1], [0, 0, 0, 1]]},  # float32 exact
    ],
)
def test_a_base_is_meshlabs_matrix_filter(cow_obj, tmp_path, base):
    """A spec's base: the matrix filter (single-precision values) after the coordinate pass, whose
    coordinate functions make up the rest in double; read back by pymeshlab it equals deform."""
    spec = {"constraints": ALL_KINDS["constraints"][:6], "base": base}
    text = mlx.mlx_text(spec)
    root = ET.fromstring(text.split("\n", 1)[1])
    assert [f.get("name") for f in root][-2:] == ["Per Vertex Geometric Function", mlx.MATRIX_FILTER]
    M = mlx.mlx_matrix(spec)
    assert np.array_equal(M, M.astype(np.float32)) and np.abs(M - md.spec.spec_base(spec)).max() < 1e-2
    _check_against_native(spec, cow_obj, tmp_path, "base")
    # alone: the affine map, to rounding
    _check_against_native({"constraints": [], "base": base}, cow_obj, tmp_path, "base_alone")


@pytest.mark.meshlab
def test_a_base_with_a_mask_or_a_selection_is_in_the_coordinate_functions(cow_obj, tmp_path):
    import pymeshlab

    spec = {"constraints": ALL_KINDS["constraints"][:3], "base": BASE, "mask": {"attribute": "quality", "min": 0.5}}
    assert mlx.mlx_matrix(spec) is None and mlx.MATRIX_FILTER not in mlx.mlx_text(spec)
    plain = {"constraints": spec["constraints"], "base": BASE}
    assert mlx.mlx_matrix(plain, selected_only=True) is None
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(cow_obj))
    V = ms.current_mesh().vertex_matrix().copy()
    q = (V[:, 2] > 0).astype(np.float64)
    ms.add_mesh(pymeshlab.Mesh(V, ms.current_mesh().face_matrix(), v_scalar_array=q))
    mlx.write_mlx(spec, tmp_path / "masked.mlx")
    with _quiet_fd1():
        ms.load_filter_script(str(tmp_path / "masked.mlx"))
        ms.apply_filter_script()
    got = ms.current_mesh().vertex_matrix()
    want = md.Deformer.from_spec(spec)(V, weights=q)
    assert got[q == 0].tobytes() == V[q == 0].tobytes()  # the others: exact coordinates
    assert np.abs(got - want).max() < TOL and np.abs(want - V).max() > 0.1


def test_a_base_from_a_deformer_or_a_spec_writes_the_same_script():
    spec = {"constraints": ALL_KINDS["constraints"][:2], "base": BASE}
    assert mlx.mlx_text(md.Deformer.from_spec(spec)) == mlx.mlx_text(spec)
    assert mlx.mlx_text(spec, meshlab="2020.09").count(mlx.MATRIX_FILTER) == 1
    # an identity base is no base
    assert mlx.mlx_text({"constraints": spec["constraints"], "base": {"scale": 1}}) == mlx.mlx_text(
        {"constraints": spec["constraints"]}
    )
