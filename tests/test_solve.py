"""Exact satisfaction (metadeform.solve, metadeform solve); landmark fitting: test_fit.py."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import constraint_field, reference_displacement, transform_delta

import metadeform as md
from metadeform import solve, solved
from metadeform.cli import main
from metadeform.errors import InputError, MetadeformWarning, SpecError
from metadeform.spec import parse_constraints


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def quiet_deformer(constraints):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)
        return md.Deformer(constraints)


def points_spec(centers, radius, offsets):
    return {
        "constraints": [
            {"kind": "point", "center": c.tolist(), "radius": radius, "offset": o.tolist()}
            for c, o in zip(centers, offsets, strict=True)
        ]
    }


# -- points: the K x K solve -------------------------------------------------------------------
def test_the_issue_example_two_points_each_hit_their_offset():
    spec = {
        "constraints": [
            {"kind": "point", "center": [0, 0, 0], "radius": 0.5, "offset": [0.1, 0, 0]},
            {"kind": "point", "center": [0.2, 0, 0], "radius": 0.5, "offset": [0, 0.1, 0]},
        ]
    }
    plain = md.Deformer.from_spec(spec)(np.array([[0.0, 0, 0]]))
    assert abs(plain[0, 1]) > 0.05  # the paper's sum moves the first centre sideways
    d = md.Deformer.from_spec(dict(spec, solve="exact"))
    moved = d(np.array([[0.0, 0, 0], [0.2, 0, 0]]))
    np.testing.assert_allclose(moved, [[0.1, 0, 0], [0.2, 0.1, 0]], atol=1e-12)


def test_point_solve_matches_a_numpy_reference(rng):
    centers = rng.uniform(0, 1, (30, 3))
    offsets = rng.normal(0, 0.01, (30, 3))
    spec = points_spec(centers, 0.35, offsets)
    rep = solve.solve_exact(parse_constraints(spec))
    A = np.stack([constraint_field(c, centers) for c in spec["constraints"]], axis=1)  # A_ij = f_j(c_i)
    np.testing.assert_allclose(rep.offsets, np.linalg.solve(A, offsets), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(rep.condition, np.linalg.cond(A, 1), rtol=1e-9)
    assert rep.method == "dense solve" and rep.norm == "1-norm" and rep.samples == 30
    assert rep.nonzeros == np.count_nonzero(A)


@settings(max_examples=20, deadline=None, derandomize=True, database=None)
@given(k=st.integers(1, 40), radius=st.floats(0.05, 0.6), seed=st.integers(0, 2**16))
def test_solved_points_hit_their_targets(k, radius, seed):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(0, 1, (k, 3))
    offsets = rng.normal(0, 0.01, (k, 3))
    try:
        rep = solve.solve_exact(parse_constraints(points_spec(centers, radius, offsets)))
    except SpecError as exc:  # a system this seed makes ill-conditioned is refused, and says so
        assert "condition number" in str(exc)
        return
    moved = quiet_deformer(rep.constraints).displacement(centers)
    assert np.abs(moved - offsets).max() < 1e-9
    assert rep.residual < 1e-9


def test_sparse_path_hits_the_targets(rng, monkeypatch):
    monkeypatch.setattr(solve, "DENSE_MAX", 50)
    centers = rng.uniform(0, 1, (400, 3))
    offsets = 0.005 * np.sin(3 * centers)
    rep = solve.solve_exact(parse_constraints(points_spec(centers, 0.15, offsets)))
    assert rep.method == "sparse LU" and rep.norm == "1-norm estimate"
    moved = quiet_deformer(rep.constraints).displacement(centers)
    assert np.abs(moved - offsets).max() < 1e-9
    monkeypatch.setattr(solve, "DENSE_MAX", 1000)
    dense = solve.solve_exact(parse_constraints(points_spec(centers, 0.15, offsets)))
    np.testing.assert_allclose(rep.offsets, dense.offsets, atol=1e-10)
    # Hager-Higham's estimate is a lower bound of the 1-norm condition number, usually within 3x
    assert dense.condition / 3 <= rep.condition <= dense.condition * (1 + 1e-9)


def test_transform_constraints_are_solved_with_their_rotation(rng):
    rotate = {
        "kind": "point",
        "center": [0, 0, 0],
        "radius": 0.6,
        "transform": {"rotate": {"axis": [0, 0, 1], "degrees": 20}, "pivot": [0.1, 0, 0], "translate": [0, 0, 0.02]},
    }
    other = {"kind": "point", "center": [0.3, 0, 0], "radius": 0.6, "offset": [0, 0.03, 0]}
    spec = {"constraints": [rotate, other], "solve": "exact"}
    d = quiet_deformer(md.Deformer.from_spec(spec).constraints)
    c = np.array([[0.0, 0, 0], [0.3, 0, 0]])
    moved = d.displacement(c)
    np.testing.assert_allclose(moved[0], transform_delta(rotate, c[:1])[0], atol=1e-12)
    np.testing.assert_allclose(moved[1], [0, 0.03, 0], atol=1e-12)
    # the solved transform keeps its rotation and translation; its offset is what was solved
    solved = d.constraints[0].to_dict()
    assert solved["transform"]["translate"] == [0, 0, 0.02] and solved["transform"]["rotate"]["degrees"] == 20


# -- sampled kinds: least squares ----------------------------------------------------------------
def test_overlapping_segments_least_squares_reports_the_worst_residual(rng):
    spec = {
        "constraints": [
            {"kind": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 0.5, "offset": [0, 0.1, 0]},
            {"kind": "segment", "start": [0.5, 0.3, 0], "end": [1.5, 0.3, 0], "radius": 0.5, "offset": [0, 0.1, 0]},
        ]
    }
    items = parse_constraints(spec)
    rep = solve.solve_exact(items, samples=12)
    assert rep.method == "dense least squares" and rep.norm == "2-norm"
    S = [solve.constraint_samples(c, 12) for c in items]
    moved = [reference_displacement({"constraints": [c.to_dict() for c in rep.constraints]}, s) for s in S]
    worst = max(float(np.linalg.norm(m - [0, 0.1, 0], axis=1).max()) for m in moved)
    np.testing.assert_allclose(rep.residual, worst, rtol=1e-9)
    # in the least-squares sense better than the paper's sum, whose overlap moves twice
    plain = np.vstack([reference_displacement(spec, s) for s in S])
    assert np.linalg.norm(np.vstack(moved) - [0, 0.1, 0]) < 0.5 * np.linalg.norm(plain - [0, 0.1, 0])
    # a numpy least-squares reference over the same samples
    allS = np.vstack(S)
    A = np.stack([constraint_field(e, allS) for e in spec["constraints"]], axis=1)
    want = np.linalg.lstsq(A, np.tile([0, 0.1, 0], (len(allS), 1)), rcond=None)[0]
    np.testing.assert_allclose(rep.offsets, want, atol=1e-12)


@pytest.mark.parametrize(
    "entry",
    [
        {"kind": "polyline", "points": [[0, 0, 0], [1, 0, 0], [1, 1, 0]]},
        {"kind": "bezier", "control_points": [[0, 0, 0], [1, 1, 0], [2, 0, 0]]},
        {"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0.5, 0.3, 0], [0, 1, 0]]},
        {"kind": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]},
        {"kind": "sphere", "center": [0, 0, 0], "sphere_radius": 0.3},
        {"kind": "box", "center": [0, 0, 0], "half_extents": [0.3, 0.2, 0.1]},
        {"kind": "capsule", "start": [0, 0, 0], "end": [1, 0, 0], "capsule_radius": 0.1},
    ],
    ids=lambda e: e["kind"],
)
def test_every_sampled_kind_is_solved_exactly_when_alone(entry):
    c = dict(entry, radius=0.4, offset=[0.01, 0.02, 0.0])
    items = parse_constraints({"constraints": [c]})
    samples = solve.constraint_samples(items[0], 8)
    assert len(samples) > 1
    np.testing.assert_allclose(constraint_field(c, samples), 1.0, atol=1e-9)  # on the constraint
    rep = solve.solve_exact(items, samples=8)
    np.testing.assert_allclose(rep.offsets, [[0.01, 0.02, 0.0]], atol=1e-12)
    assert rep.residual < 1e-12


@pytest.mark.slow
def test_meshes_and_point_sets_are_sampled_by_their_own_points(tmp_path, rng):
    from meshes import icosphere

    V, F = icosphere(2)
    np.save(tmp_path / "p.npy", rng.uniform(2, 3, (500, 3)))
    spec = {
        "constraints": [
            {"kind": "mesh", "vertices": V.tolist(), "faces": F.tolist(), "radius": 0.5, "offset": [0, 0, 0.05]},
            {"kind": "points", "path": str(tmp_path / "p.npy"), "radius": 0.4, "offset": [0.05, 0, 0]},
            {"kind": "point", "center": [1.6, 1.6, 1.6], "radius": 0.8, "offset": [0, 0.05, 0]},
        ]
    }
    items = parse_constraints(spec)
    assert len(solve.constraint_samples(items[0], 16)) == len(np.unique(V, axis=0))
    assert len(solve.constraint_samples(items[1], 16)) == 256
    rep = solve.solve_exact(items)
    assert rep.method == "dense least squares"
    d = quiet_deformer(rep.constraints)
    # the grid's distance at its own vertices is a fraction of a voxel: f is 1 to about 1e-4 there
    np.testing.assert_allclose(d.displacement(V), np.tile([0, 0, 0.05], (len(V), 1)), atol=2e-4)
    np.testing.assert_allclose(d.displacement(np.array([[1.6, 1.6, 1.6]])), [[0, 0.05, 0]], atol=2e-4)
    assert rep.residual < 2e-4


def test_vdb_kind_is_refused_naming_the_constraint(tmp_path):
    from meshes import icosphere

    from metadeform import vdb

    V, F = icosphere(1)
    vdb.write_grids(tmp_path / "g.vdb", [vdb.bake_mesh(V, F, radius=0.3, voxel_size=0.05, cache=False)])
    spec = {
        "constraints": [
            {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.1]},
            {"kind": "vdb", "path": str(tmp_path / "g.vdb"), "radius": 0.2, "offset": [0, 0, 0.1]},
        ],
        "solve": "exact",
    }
    with pytest.raises(SpecError, match=r"constraints\[1\] \(vdb\): the exact solve samples point, .* not vdb"):
        md.Deformer.from_spec(spec)


# -- errors -------------------------------------------------------------------------------------
def test_coincident_constraints_are_named_when_they_ask_different_moves():
    offsets = np.full((3, 3), 0.01)
    offsets[2, 0] = 0.02
    spec = points_spec(np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0.0]]), 0.5, offsets)
    with pytest.raises(
        SpecError,
        match=r"solve: constraints\[0\] and constraints\[2\] both constrain the point \[0\.0, 0\.0, 0\.0\] and ask "
        r"it to move differently \(\[0\.01, 0\.01, 0\.01\] and \[0\.02, 0\.01, 0\.01\]\)",
    ):
        solve.solve_exact(parse_constraints(spec))


def test_coincident_constraints_that_agree_are_solved_by_minimum_norm():
    # two point constraints on one centre asking the same move: each takes half (the minimum norm)
    spec = points_spec(np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0.0]]), 0.5, np.full((3, 3), 0.01))
    rep = solve.solve_exact(parse_constraints(spec))
    assert rep.method.startswith("dense minimum-norm least squares (rank 2 of 3)")
    np.testing.assert_allclose(rep.offsets[0], rep.offsets[2], atol=1e-15)
    d = quiet_deformer(rep.constraints)
    np.testing.assert_allclose(d([[0, 0, 0], [1, 1, 1]]), [[0.01] * 3, [1.01] * 3], atol=1e-14)


def test_agreeing_coincident_points_sparse(monkeypatch):
    pytest.importorskip("scipy")
    monkeypatch.setattr(solve, "DENSE_MAX", 1)
    spec = points_spec(np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0.0]]), 0.5, np.full((3, 3), 0.01))
    rep = solve.solve_exact(parse_constraints(spec))
    assert rep.method == "sparse minimum-norm least squares (LSMR)"
    d = quiet_deformer(rep.constraints)
    np.testing.assert_allclose(d([[0, 0, 0], [1, 1, 1]]), [[0.01] * 3, [1.01] * 3], atol=1e-12)
    bad = points_spec(np.array([[0, 0, 0], [1e-9, 0, 0]]), 0.5, np.array([[0.01, 0, 0], [0, 0.01, 0]]))
    with pytest.raises(SpecError, match=r"the requests contradict each other: the point"):
        solve.solve_exact(parse_constraints(bad))


def test_segments_sharing_a_stretch_with_the_same_offset_solve(monkeypatch):
    # the second segment covers [0.5, 1] of the first and goes on to 1.5: the shared stretch's
    # samples coincide; a third is the first once more (a rank-deficient system); agreeing
    # requests are solved, by the minimum-norm least-squares solution, dense (SVD) and sparse (LSMR)
    pytest.importorskip("scipy")
    a = {"kind": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 0.5, "offset": [0, 0.1, 0]}
    b = dict(a, start=[0.5, 0, 0], end=[1.5, 0, 0])
    items = parse_constraints({"constraints": [a, b, dict(a)]})
    dense = solve.solve_exact(items, samples=11)
    assert dense.method == "dense minimum-norm least squares (rank 2 of 3)"
    np.testing.assert_allclose(dense.offsets[0], dense.offsets[2], atol=1e-12)  # the minimum norm splits it
    monkeypatch.setattr(solve, "DENSE_MAX", 1)
    sparse = solve.solve_exact(items, samples=11)
    assert sparse.method == "sparse minimum-norm least squares (LSMR)"
    np.testing.assert_allclose(sparse.offsets, dense.offsets, atol=1e-7)
    S = np.vstack([solve.constraint_samples(c, 11) for c in items])
    plain = quiet_deformer(items)  # the paper's sum moves the shared stretch twice
    assert dense.residual < 0.5 * np.linalg.norm(plain(S) - S - [0, 0.1, 0], axis=1).max()
    md.Deformer.from_spec({"constraints": [a, b, dict(a)], "solve": "exact"})  # the spec path too
    with pytest.raises(SpecError, match=r"constraints\[0\] and constraints\[1\] both constrain the point"):
        solve.solve_exact(parse_constraints({"constraints": [a, dict(b, offset=[0, 0.2, 0])]}), samples=11)


def test_ill_conditioned_system_names_its_condition_number():
    centers = np.array([[0, 0, 0], [1e-7, 0, 0.0]])
    spec = points_spec(centers, 0.5, np.array([[0.01, 0, 0], [0, 0.01, 0]]))
    with pytest.raises(
        SpecError, match=r"solve: the system is singular or ill-conditioned \(condition number [0-9.e+]+"
    ):
        solve.solve_exact(parse_constraints(spec))
    rep = solve.solve_exact(parse_constraints(spec), max_condition=1e30)
    assert rep.condition > 1e12


def test_plateaus_that_contain_each_others_centres_are_named():
    far = {"kind": "point", "center": [5, 5, 5], "radius": 1.0, "offset": [0.1, 0, 0]}
    a = {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "plateau": 0.5, "offset": [0.1, 0, 0]}
    b = dict(a, center=[0.1, 0, 0], offset=[0, 0.1, 0])
    with pytest.raises(
        SpecError, match=r"condition number inf \(1-norm\) > 1e\+12\), mostly constraints\[1\] and constraints\[2\]"
    ):
        md.Deformer.from_spec({"constraints": [far, a, b], "solve": "exact"})


def test_bad_solve_value():
    with pytest.raises(SpecError, match=r"spec\.solve: expected one of 'exact', got 'fast'"):
        parse_constraints({"constraints": [], "solve": "fast"})


def test_samples_argument_is_checked():
    with pytest.raises(InputError, match=r"samples: expected an integer >= 2, got 1"):
        solve.solve_exact([], samples=1)


# -- solve_spec and metadeform solve ------------------------------------------------------------
def test_solve_spec_writes_the_offsets_back(tmp_path, capsys, rng):
    centers = rng.uniform(0, 1, (8, 3))
    offsets = rng.normal(0, 0.01, (8, 3))
    spec = dict(points_spec(centers, 0.6, offsets), solve="exact", description="eight points")
    src = tmp_path / "spec.json"
    src.write_text(json.dumps(spec))
    out = tmp_path / "solved.json"
    code, stdout, err = run(["solve", src, "-o", out], capsys)
    assert code == 0 and err == ""
    assert "8 constraints, 8 samples, dense solve: condition number" in stdout
    solved = json.loads(out.read_text())
    assert "solve" not in solved and solved["description"] == "eight points"
    # a plain spec (any client, MeshLab scripts included): the paper's sum with it is exact
    moved = reference_displacement(solved, centers)
    np.testing.assert_allclose(moved, offsets, atol=1e-12)
    assert json.loads(src.read_text()) == spec  # the input is untouched


def test_keyed_specs_are_solved_per_frame_not_written_back(tmp_path):
    entry = {
        "kind": "point",
        "center": [0, 0, 0],
        "radius": 0.5,
        "offset": {"keys": [[0, [0, 0, 0]], [1, [0.1, 0, 0]]]},
    }
    other = {"kind": "point", "center": [0.2, 0, 0], "radius": 0.5, "offset": [0, 0.1, 0]}
    spec = {"constraints": [entry, other], "solve": "exact"}
    with pytest.raises(SpecError, match=r"solve: constraints\[0\]\.offset is keyed"):
        solved.solve_spec(spec)
    from metadeform.spec import spec_at

    d = md.Deformer.from_spec(spec_at(spec, 1.0))  # a frame: solved like any spec
    np.testing.assert_allclose(d(np.array([[0.0, 0, 0]])), [[0.1, 0, 0]], atol=1e-12)


def test_cli_solve_error_is_one_line_and_writes_nothing(tmp_path, capsys):
    spec = points_spec(np.zeros((2, 3)), 0.5, np.array([[0.01, 0, 0], [0, 0.01, 0]]))
    src = tmp_path / "spec.json"
    src.write_text(json.dumps(spec))
    out = tmp_path / "solved.json"
    code, stdout, err = run(["solve", src, "-o", out], capsys)
    assert code == 2 and stdout == ""
    assert err.startswith("metadeform: error: solve: constraints[0] and constraints[1]") and err.count("\n") == 1
    assert not out.exists()
