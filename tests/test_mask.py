"""Masks (metadeform.mask): only the points whose attribute passes move; the others stay bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from io_files import make_mesh, ply_bytes
from reference import reference_deform

import metadeform as md
from metadeform.cli import main
from metadeform.errors import InputError, SpecError
from metadeform.mask import Mask, parse_mask
from metadeform.process import deform_file

MOVE = {"kind": "point", "center": [0, 0, 0], "radius": 100.0, "offset": [1.5, -0.5, 2.0]}


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def write_spec(tmp_path, mask, name="spec.json"):
    p = tmp_path / name
    p.write_text(json.dumps({"constraints": [MOVE], "mask": mask}))
    return p


# -- parsing and selection ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("value", "message"),
    [
        ({"attribute": "c", "in": [1], "max": 2, "above": 3}, r"mask: unknown key 'above'"),
        ({"in": [1]}, r"mask\.attribute: is required"),
        ({"attribute": "c"}, r"mask: give 'in' \(a list of values\), 'min' or 'max'"),
        ({"attribute": "c", "in": []}, r"mask\.in: expected a non-empty list of numbers"),
        ({"attribute": "c", "in": [1, "a"]}, r"mask\.in\[1\]: expected a number"),
        ({"attribute": "c", "min": 2, "max": 1}, r"mask: min \(2\) is greater than max \(1\)"),
        ([2, 6], r"mask: expected \{\"attribute\""),
    ],
)
def test_parse_errors_name_the_key(value, message):
    with pytest.raises(SpecError, match=message):
        parse_mask(value)
    with pytest.raises(SpecError, match=message):
        md.Deformer.from_spec({"constraints": [MOVE], "mask": value})


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(
    values=st.one_of(st.none(), st.lists(st.integers(0, 9), min_size=1, max_size=4)),
    lo=st.one_of(st.none(), st.floats(0, 9)),
    hi=st.one_of(st.none(), st.floats(0, 9)),
    seed=st.integers(0, 2**16),
)
def test_select_against_numpy(values, lo, hi, seed):
    assume(not (values is None and lo is None and hi is None))
    assume(lo is None or hi is None or lo <= hi)
    spec = {"attribute": "a", "in": values, "min": lo, "max": hi}
    mask = parse_mask({k: v for k, v in spec.items() if v is not None})
    a = np.random.default_rng(seed).integers(0, 10, 500).astype(np.uint8)
    want = np.ones(500, bool)
    if values:
        want &= np.array([v in values for v in a.tolist()])
    if lo is not None:
        want &= a >= lo
    if hi is not None:
        want &= a <= hi
    np.testing.assert_array_equal(mask.select({"a": a}), want)


def test_unknown_attribute_lists_what_the_file_has():
    with pytest.raises(InputError, match=r"mask\.attribute: f\.ply has no attribute 'clas'; it has: label, quality"):
        Mask("clas", (2.0,)).select({"label": np.zeros(3), "quality": np.zeros(3)}, "f.ply")
    with pytest.raises(InputError, match=r"mask\.attribute: 'rgb' of f\.ply has shape \(3,\) per point"):
        Mask("rgb", (2.0,)).select({"rgb": np.zeros((4, 3))}, "f.ply")


def test_round_trip_through_the_deformer():
    d = md.Deformer.from_spec({"constraints": [MOVE], "mask": {"attribute": "label", "in": [1, 2], "min": 0}})
    assert d.mask == Mask("label", (1.0, 2.0), 0.0, None)
    assert md.Deformer.from_spec(d.to_spec()).mask == d.mask


# -- files ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("chunk", [7, 1 << 20])
def test_ply_masked_out_points_are_bit_identical(tmp_path, rng, chunk):
    mesh = make_mesh(rng, n=300)
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes("binary_little_endian", mesh))
    spec = {"constraints": [MOVE], "mask": {"attribute": "quality", "min": 0.0}}
    out = tmp_path / "out.ply"
    rep = deform_file(md.Deformer.from_spec(spec), src, out, chunk=chunk)
    before, after = md.io.read(src), md.io.read(out)
    keep = mesh["verts"]["quality"] >= 0
    assert 0 < keep.sum() < len(keep) and rep.moved == int(keep.sum())
    # masked out: position and normal bit for bit
    assert before.points[~keep].tobytes() == after.points[~keep].tobytes()
    assert before.normals[~keep].tobytes() == after.normals[~keep].tobytes()
    # masked in: the deformation (float32 file, float64 arithmetic)
    want = reference_deform({"constraints": [MOVE]}, before.points[keep].astype(np.float64))
    np.testing.assert_allclose(after.points[keep], want.astype(np.float32), rtol=0, atol=1e-5)
    for name in ("label", "quality", "red"):
        np.testing.assert_array_equal(after.attributes[name], before.attributes[name])


def test_las_classification_mask_through_the_cli(tmp_path, rng, capsys):
    laspy = pytest.importorskip("laspy")
    n = 2000
    header = laspy.LasHeader(version="1.4", point_format=6)
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = (rng.uniform(-10, 10, n) for _ in range(3))
    las.classification = rng.integers(0, 10, n).astype(np.uint8)
    las.intensity = rng.integers(0, 65536, n).astype(np.uint16)
    src = tmp_path / "tile.las"
    las.write(str(src))
    spec = write_spec(tmp_path, {"attribute": "classification", "in": [2, 6]})
    out = tmp_path / "out.las"
    code, stdout, err = run(["deform", spec, src, "-o", out], capsys)
    assert code == 0, err
    a, b = laspy.read(str(src)), laspy.read(str(out))
    keep = np.isin(np.asarray(a.classification), [2, 6])
    for dim in ("X", "Y", "Z"):
        assert np.array_equal(np.asarray(a[dim])[~keep], np.asarray(b[dim])[~keep])
    moved = np.stack([np.asarray(b.x), np.asarray(b.y), np.asarray(b.z)], axis=1)[keep]
    orig = np.stack([np.asarray(a.x), np.asarray(a.y), np.asarray(a.z)], axis=1)[keep]
    np.testing.assert_allclose(moved, reference_deform({"constraints": [MOVE]}, orig), atol=1e-3)
    np.testing.assert_array_equal(np.asarray(b.intensity), np.asarray(a.intensity))
    assert f"{int(keep.sum())} moved" in stdout


def test_pcd_field_threshold(tmp_path, rng):
    pytest.importorskip("pypcd4")
    n = 500
    pts = rng.uniform(-5, 5, (n, 3))
    conf = rng.uniform(0, 1, n).astype(np.float32)
    src = tmp_path / "in.pcd"
    md.io.write(md.io.Geometry(pts, attributes={"confidence": conf}), src)
    out = tmp_path / "out.pcd"
    deform_file({"constraints": [MOVE], "mask": {"attribute": "confidence", "max": 0.5}}, src, out)
    before, after = md.io.read(src), md.io.read(out)
    keep = before.attributes["confidence"] <= 0.5
    assert before.points[~keep].tobytes() == after.points[~keep].tobytes()
    assert np.abs(after.points[keep] - before.points[keep]).min() > 0


def test_unknown_attribute_is_one_line_and_writes_nothing(tmp_path, rng, capsys):
    mesh = make_mesh(rng, n=50)
    src = tmp_path / "in.ply"
    src.write_bytes(ply_bytes("binary_little_endian", mesh))
    spec = write_spec(tmp_path, {"attribute": "classification", "in": [2]})
    out = tmp_path / "out.ply"
    code, _, err = run(["deform", spec, src, "-o", out], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "mask.attribute:" in err and "has no attribute 'classification'; it has: " in err and "quality" in err
    assert not out.exists()
    conv = tmp_path / "out.xyz"  # the converting (whole-file) path too
    assert run(["deform", spec, src, "-o", conv, "--drop-attributes"], capsys)[0] == 2
    assert not conv.exists()


def test_batch_honours_the_mask(tmp_path, rng, capsys):
    folder = tmp_path / "scans"
    folder.mkdir()
    meshes = []
    for i in range(2):
        mesh = make_mesh(rng, n=120)
        (folder / f"s{i}.ply").write_bytes(ply_bytes("binary_little_endian", mesh))
        meshes.append(mesh)
    spec = write_spec(tmp_path, {"attribute": "label", "min": 0})
    out = tmp_path / "out"
    code, _, err = run(["batch", spec, folder, "-o", out, "-q"], capsys)
    assert code == 0, err
    for i, mesh in enumerate(meshes):
        before, after = md.io.read(folder / f"s{i}.ply"), md.io.read(out / f"s{i}.ply")
        keep = mesh["verts"]["label"] >= 0
        assert 0 < keep.sum() < len(keep)
        assert before.points[~keep].tobytes() == after.points[~keep].tobytes()
        assert np.abs(after.points[keep] - before.points[keep]).max() > 0.1


# -- the MeshLab script ---------------------------------------------------------------------------
@pytest.mark.meshlab
def test_mlx_mask_on_quality_matches_the_weighted_deformer(cow_obj, tmp_path, rng):
    pymeshlab = pytest.importorskip("pymeshlab")
    from metadeform import mlx

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(cow_obj))
    V = ms.current_mesh().vertex_matrix().copy()
    q = rng.uniform(0, 1, len(V))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=ms.current_mesh().face_matrix(), v_scalar_array=q))
    lo, hi = V.min(axis=0), V.max(axis=0)
    entry = {
        "kind": "point",
        "center": ((lo + hi) / 2).tolist(),
        "radius": float((hi - lo).max()),
        "offset": [0.05, 0, 0.02],
    }
    spec = {"constraints": [entry], "mask": {"attribute": "quality", "min": 0.25, "max": 0.75}}
    script = mlx.write_mlx(spec, tmp_path / "m.mlx")
    ms.load_filter_script(str(script))
    ms.apply_filter_script()
    got = ms.current_mesh().vertex_matrix()
    keep = (q >= 0.25) & (q <= 0.75)
    assert 0 < keep.sum() < len(keep)
    assert np.array_equal(got[~keep], V[~keep])
    want = md.Deformer.from_spec(spec)(V, weights=keep.astype(float))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_mlx_refuses_a_mask_it_cannot_test():
    from metadeform import mlx

    with pytest.raises(
        SpecError, match=r"mask\.attribute: a MeshLab filter script can test quality, .* not 'classification'"
    ):
        mlx.mlx_passes({"constraints": [MOVE], "mask": {"attribute": "classification", "in": [2]}})


def test_batch_split_files_honour_the_mask(tmp_path, rng):
    """A huge file split across workers (byte ranges) is masked piece by piece like a whole one."""
    from metadeform import batch

    folder = tmp_path / "in"
    folder.mkdir()
    mesh = make_mesh(rng, n=5003)
    path = folder / "big.ply"
    path.write_bytes(ply_bytes("binary_little_endian", mesh))
    spec = {"constraints": [MOVE], "mask": {"attribute": "label", "max": 0}}
    whole = batch.run(spec, [path], tmp_path / "whole", jobs=2, split=0, check=True, progress=False)
    pieces = batch.run(spec, [path], tmp_path / "split", jobs=2, split=1500, chunk=500, check=True, progress=False)
    assert pieces[0]["status"] == "ok", pieces[0]["error"]
    assert (tmp_path / "split" / "big.ply").read_bytes() == (tmp_path / "whole" / "big.ply").read_bytes()
    keep = mesh["verts"]["label"] <= 0
    assert pieces[0]["moved"] == whole[0]["moved"] == int(keep.sum())
    before, after = md.io.read(path), md.io.read(tmp_path / "split" / "big.ply")
    assert before.points[~keep].tobytes() == after.points[~keep].tobytes()
