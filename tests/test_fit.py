"""Landmark fitting (metadeform.fit, metadeform fit): exact at the landmarks, a base that holds
between them, the files people pick landmarks in (MeshLab .pp pairs, CSV), another CRS, the
residual report."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import metadeform as md
from metadeform import fit as mdfit
from metadeform.cli import main
from metadeform.errors import InputError, MetadeformWarning, SpecError
from metadeform.io.landmarks import write_points


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_fit_two_pickpoints_files_paired_by_name(tmp_path, capsys, rng):
    src = rng.uniform(0, 1, (6, 3))
    dst = src + rng.normal(0, 0.02, (6, 3))
    names = [f"P{k}" for k in range(6)]
    write_points(tmp_path / "s.pp", names, src)
    order = rng.permutation(6)  # the target file lists them in another order
    write_points(tmp_path / "t.pp", [names[k] for k in order], dst[order])
    code, out, err = run(["fit", tmp_path / "s.pp", tmp_path / "t.pp", "-o", tmp_path / "f.json"], capsys)
    assert code == 0, err
    assert "6 landmarks" in out
    d = md.Deformer.from_spec(tmp_path / "f.json")
    np.testing.assert_allclose(d(src), dst, atol=1e-9)


def test_cli_fit_names_on_one_side_only_is_one_line(tmp_path, capsys):
    write_points(tmp_path / "s.pp", ["a", "b", "c"], np.eye(3))
    write_points(tmp_path / "t.csv", ["a", "b", "z"], np.eye(3))
    code, _, err = run(["fit", tmp_path / "s.pp", tmp_path / "t.csv", "-o", tmp_path / "f.json"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "'c' only in" in err and "'z' only in" in err
    assert not (tmp_path / "f.json").exists()


def test_cli_fit_crs_without_a_scan_is_written_into_the_spec(tmp_path, capsys, rng):
    pytest.importorskip("pyproj")
    src = rng.uniform(0, 100, (5, 3))
    (tmp_path / "lm.csv").write_text(
        "name,x,y,z,tx,ty,tz\n"
        + "".join(f"L{k},{s[0]},{s[1]},{s[2]},{s[0]},{s[1]},{s[2] + 0.2}\n" for k, s in enumerate(src))
    )
    code, _, err = run(["fit", tmp_path / "lm.csv", "-o", tmp_path / "f.json", "--crs", "EPSG:32632"], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "f.json").read_text())["crs"] == "EPSG:32632"
    code, _, err = run(["fit", tmp_path / "lm.csv", "-o", tmp_path / "g.json", "--crs", "EPSG:4326"], capsys)
    assert code == 2 and "longitude/latitude in degrees" in err and err.count("\n") == 1


def test_cli_fit_lonlat_landmarks_are_converted_into_the_scans_crs(tmp_path, capsys, rng):
    pyproj = pytest.importorskip("pyproj")
    from las_files import make_las

    import metadeform.io as mdio

    scan = make_las(tmp_path / "scan.las", rng, n=2000)  # UTM 32N, x 500000..500500, y 5200000..5200500
    pts = mdio.read(scan).points
    src = pts[rng.choice(len(pts), 6, replace=False)]
    dst = src + [0.0, 0.0, 0.25]
    to_lonlat = pyproj.Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True)
    lon, lat = to_lonlat.transform(src[:, 0], src[:, 1])
    rows = np.column_stack([lon, lat, src[:, 2], lon, lat, dst[:, 2]]).tolist()
    lines = "".join(f"G{k}," + ",".join(map(repr, r)) + "\n" for k, r in enumerate(rows))
    (tmp_path / "gcp.csv").write_text("name,x,y,z,tx,ty,tz\n" + lines)
    args = ["fit", tmp_path / "gcp.csv", "-o", tmp_path / "f.json", "--crs", "EPSG:4326", "--check-on", scan]
    code, _, err = run(args, capsys)
    assert code == 0, err
    spec = json.loads((tmp_path / "f.json").read_text())
    assert spec["crs"] == "EPSG:32632"
    d = md.Deformer.from_spec({k: v for k, v in spec.items() if k != "crs"})
    np.testing.assert_allclose(d(src), dst, atol=1e-6)  # the GCPs land in the scan's coordinates


# -- landmark fitting ----------------------------------------------------------------------------
def landmarks(rng, k):
    src = rng.uniform(0, 1, (k, 3))
    return src, src + 0.01 * np.sin(3 * src[:, [1, 2, 0]])


@settings(max_examples=15, deadline=None, derandomize=True, database=None)
@given(k=st.integers(1, 60), seed=st.integers(0, 2**16))
def test_fit_moves_every_source_onto_its_target(k, seed):
    src, dst = landmarks(np.random.default_rng(seed), k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetadeformWarning)  # folds are tested below
        fit = mdfit.fit_landmarks(src, dst, leave_one_out=False)  # its cost: tested below
        d = md.Deformer.from_spec(fit.spec)  # the spec as written: its base and point constraints
    assert np.abs(d(src) - dst).max() < 1e-9
    assert all(e["kind"] == "point" and e["radius"] == fit.radius for e in fit.spec["constraints"])


def test_auto_radius_rule(rng):
    src, dst = landmarks(rng, 50)
    from scipy.spatial import cKDTree

    nn = cKDTree(src).query(src, k=2)[0][:, 1]
    slope = md.Point(center=[0, 0, 0], radius=1.0, offset=[0, 0, 0]).potential.max_slope()
    want = max(2.0 * np.median(nn), 2.0 * slope * np.linalg.norm(dst - src, axis=1).max())
    assert mdfit.auto_radius(src, dst) == pytest.approx(want)
    one = mdfit.auto_radius(src[:1], src[:1] + [0.1, 0, 0])
    assert one == pytest.approx(2.0 * slope * 0.1)
    with pytest.raises(InputError, match=r"radius: 'auto' needs two distinct landmarks or one that moves"):
        mdfit.auto_radius(src[:1], src[:1])


def test_fit_warns_when_the_warp_folds(rng):
    src = np.array([[0, 0, 0], [0.05, 0, 0.0]])
    dst = src + [[0.2, 0, 0], [-0.2, 0, 0]]  # crossing landmarks: the warp must fold
    with pytest.warns(mdfit.FoldedFitWarning, match=r"the fitted warp folds space \(det J <= 0, min -?[0-9.e+-]+\) at"):
        fit = mdfit.fit_landmarks(src, dst, radius=0.5)
    assert fit.folded_landmarks.size > 0 and fit.min_det <= 0


def test_fit_check_on_points(rng):
    src = np.array([[0, 0, 0.0]])
    dst = np.array([[0.3, 0, 0.0]])
    with pytest.warns(mdfit.FoldedFitWarning, match=r"check points"):
        fit = mdfit.fit_landmarks(src, dst, radius=0.25, check_on=rng.uniform(-0.3, 0.3, (2000, 3)))
    assert fit.folded_points > 0


def test_fit_errors(rng):
    src, dst = landmarks(rng, 5)
    with pytest.raises(SpecError, match=r"source\[3\]: the same point as source\[1\]"):
        mdfit.fit_landmarks(np.vstack([src[:3], src[1:2]]), np.vstack([dst[:3], dst[1:2]]))
    with pytest.raises(InputError, match=r"target: expected shape \(5, 3\) \(one per source\), got \(4, 3\)"):
        mdfit.fit_landmarks(src, dst[:4])
    with pytest.raises(InputError, match=r"radius: must be > 0, got -1"):
        mdfit.fit_landmarks(src, dst, radius=-1)
    with pytest.raises(InputError, match=r"radius: expected a number > 0 or 'auto', got 'big'"):
        mdfit.fit_landmarks(src, dst, radius="big")
    bad = src.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InputError, match=r"source\[2\]: not finite"):
        mdfit.fit_landmarks(bad, dst)


def test_cli_fit_csv_then_deform(tmp_path, capsys, rng):
    src, dst = landmarks(rng, 12)
    csv = tmp_path / "lm.csv"
    rows = ["sx,sy,sz,tx,ty,tz"] + [",".join(repr(float(v)) for v in np.concatenate([s, t])) for s, t in zip(src, dst)]
    csv.write_text("\n".join(rows) + "\n")
    spec = tmp_path / "fit.json"
    code, stdout, err = run(["fit", csv, "-o", spec, "--radius", "0.4"], capsys)
    assert code == 0 and err == "", err
    assert "12 landmarks, base " in stdout and "radius 0.4, dense solve, condition number" in stdout
    cloud = tmp_path / "lm.npy"
    np.save(cloud, src)
    out = tmp_path / "moved.npy"
    assert run(["deform", spec, cloud, "-o", out], capsys)[0] == 0
    assert np.abs(np.load(out) - dst).max() < 1e-9


def test_cli_fit_json_and_check_on(tmp_path, capsys):
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"source": [[0, 0, 0]], "target": [[0.3, 0, 0]]}))
    scan = tmp_path / "scan.xyz"
    scan.write_text("".join(f"{x} 0 0\n" for x in np.linspace(-0.3, 0.3, 61)))
    code, _, err = run(["fit", lm, "-o", tmp_path / "s.json", "--radius", "0.25", "--check-on", scan], capsys)
    assert code == 0
    assert err.startswith("metadeform: warning: the fitted warp folds space") and err.count("\n") == 1


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        (
            "a.csv",
            "sx,sy,sz,tx,ty\n",
            r"a\.csv: row 1: expected the header name,sx,sy,sz,tx,ty,tz \(or x,y,z with tx,ty,tz\), got",
        ),
        ("b.csv", "sx,sy,sz,tx,ty,tz\n0,0,0,1,1,1\n0,0,0,1,x,1\n", r"b\.csv: row 3 column ty: expected a number"),
        ("c.csv", "sx,sy,sz,tx,ty,tz\n0,0,0,1,1\n", r"c\.csv: row 2: expected 6 values, got 5"),
        ("d.json", '{"source": [[0, 0, 0]], "target": [[0, 0]]}', r"d\.json: target\[0\]: expected \[x, y, z\]"),
        ("e.json", '{"source": [[0, 0, 0]]}', r"e\.json: expected \{\"source\""),
        ("f.txt", "", r"f\.txt: landmark files are \.csv"),
    ],
)
def test_cli_fit_bad_landmarks_one_line(tmp_path, capsys, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out.json"
    code, _, err = run(["fit", path, "-o", out], capsys)
    assert code == 2 and err.count("\n") == 1
    import re

    assert re.search(message, err), err
    assert not out.exists()


def test_cli_fit_bad_radius(tmp_path, capsys):
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"source": [[0, 0, 0]], "target": [[0.1, 0, 0]]}))
    code, _, err = run(["fit", lm, "-o", tmp_path / "o.json", "--radius", "wide"], capsys)
    assert code == 2 and "--radius: expected a number > 0 or 'auto', got 'wide'" in err


def test_fit_on_a_real_scan(face000_ply, tmp_path, capsys, rng):
    """pymeshlab's range scan: landmarks picked on it, moved by a smooth field, fitted, applied."""
    V = md.io.read(face000_ply).points.astype(np.float64)
    idx = rng.choice(len(V), 15, replace=False)
    src = V[idx]
    ext = float(np.ptp(V, axis=0).max())
    dst = src + 0.01 * ext * np.sin(3 * src[:, [1, 2, 0]] / ext)
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"source": src.tolist(), "target": dst.tolist()}))
    spec = tmp_path / "fit.json"
    code, _, err = run(["fit", lm, "-o", spec, "--check-on", face000_ply], capsys)
    assert code == 0, err
    out = tmp_path / "warped.ply"
    assert run(["deform", spec, face000_ply, "-o", out], capsys)[0] == 0
    W = md.io.read(out).points.astype(np.float64)
    assert np.abs(W[idx] - dst).max() < 1e-4 * ext  # the file keeps its float32 coordinates


# -- a generated survey: a base that holds between the GCPs ------------------------------------
def survey(rng, k=10):
    """k ground control points over a 1000 ft x 1000 ft tile (state plane feet), on rolling ground,
    and the tile's points between them."""
    lo = np.array([2_000_000.0, 13_000_000.0])

    def ground(xy):
        return 500 + 3 * np.sin((xy[:, 0] - lo[0]) / 150) + 2 * np.cos((xy[:, 1] - lo[1]) / 210)

    xy = rng.uniform(lo, lo + 1000, (k, 2))
    gcp = np.column_stack([xy, ground(xy)])
    g = np.stack(np.meshgrid(np.linspace(0, 1000, 41), np.linspace(0, 1000, 41)), axis=-1).reshape(-1, 2) + lo
    return gcp, np.column_stack([g, ground(g)])


def test_ten_gcps_shifted_the_same_shift_the_whole_tile(rng):
    gcp, tile = survey(rng)
    fit = mdfit.fit_landmarks(gcp, gcp + [0, 0, 0.20])
    assert fit.base == "translate"
    d = md.Deformer.from_spec(fit.spec)  # the spec as written: its "base" and the constraints
    moved = d(tile) - tile
    np.testing.assert_allclose(moved[:, 2], 0.20, atol=1e-9)  # everywhere, not only at the GCPs
    assert np.array_equal(moved[:, :2], np.zeros_like(moved[:, :2]))
    assert np.abs(fit.leave_one_out).max() < 1e-9
    none = mdfit.fit_landmarks(gcp, gcp + [0, 0, 0.20], base="none")  # the sum of bumps alone cannot
    dz = md.Deformer.from_spec(none.spec)(tile)[:, 2] - tile[:, 2]
    assert dz.min() < 0.15 and np.linalg.norm(none.leave_one_out, axis=1).max() > 0.05


def test_an_affine_change_is_reproduced_everywhere(rng):
    gcp, tile = survey(rng, 12)
    a = 2e-4  # a small rotation about z, a scale and a tilt, and a shift
    A = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [1e-4, -2e-4, 1]]) * 1.00003
    c = tile.mean(axis=0)
    t = c - A @ c + [0.3, -0.2, 0.1]
    fit = mdfit.fit_landmarks(gcp, gcp @ A.T + t)
    assert fit.base == "affine", fit.base_errors
    np.testing.assert_allclose(md.Deformer.from_spec(fit.spec)(tile), tile @ A.T + t, rtol=0, atol=1e-6)
    rigid = mdfit.fit_landmarks(gcp, gcp @ A.T + t, base="rigid")  # a rotation leaves the scale and tilt
    assert np.linalg.norm(rigid.leave_one_out, axis=1).max() > 1e-3


def test_rigid_and_similarity_recover_the_motion(rng):
    src = rng.uniform(-50, 50, (8, 3))
    ax = np.array([0.2, -0.4, 1.0]) / np.linalg.norm([0.2, -0.4, 1.0])
    K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    R = np.eye(3) + np.sin(0.3) * K + (1 - np.cos(0.3)) * K @ K
    for kind, s in (("rigid", 1.0), ("similarity", 1.2)):
        fit = mdfit.fit_landmarks(src, s * src @ R.T + [1, 2, 3], base=kind)
        np.testing.assert_allclose(fit.base_matrix[:3, :3], s * R, atol=1e-12)
        np.testing.assert_allclose(fit.base_matrix[:3, 3], [1, 2, 3], atol=1e-11)
    assert mdfit.fit_landmarks(src, 1.2 * src @ R.T + [1, 2, 3]).base == "similarity"


def test_heights_only_keep_the_horizontal_bit_for_bit(rng):
    gcp, tile = survey(rng)
    dst = gcp + np.column_stack([rng.normal(0, 0.05, (10, 2)), 0.1 + 1e-4 * (gcp[:, 0] - gcp[0, 0])])
    fit = mdfit.fit_landmarks(gcp, dst, axes="z")
    assert fit.base == "affine"  # a tilted plane: dz = a x + b y + c
    moved = md.Deformer.from_spec(fit.spec)(tile)
    assert np.array_equal(moved[:, :2], tile[:, :2])
    np.testing.assert_allclose(md.Deformer.from_spec(fit.spec)(gcp)[:, 2], dst[:, 2], atol=1e-9)
    np.testing.assert_allclose(moved[:, 2] - tile[:, 2], 0.1 + 1e-4 * (tile[:, 0] - gcp[0, 0]), atol=1e-9)
    with pytest.raises(InputError, match=r"base: rigid moves the horizontal too; with axes z"):
        mdfit.fit_landmarks(gcp, dst, axes="z", base="rigid")


def test_a_base_the_landmarks_do_not_determine_is_refused(rng):
    src = rng.uniform(0, 1, (3, 3))
    with pytest.raises(InputError, match=r"base: affine needs 4 landmarks, not all in one plane; these 3"):
        mdfit.fit_landmarks(src, src + 0.1, base="affine")
    line = np.outer(np.arange(5.0), [1, 1, 0])
    with pytest.raises(InputError, match=r"base: rigid needs 3 landmarks, not all on one line"):
        mdfit.fit_landmarks(line, line + 0.1, base="rigid")
    assert mdfit.fit_landmarks(line, line + 0.1).base == "translate"  # auto: what they determine


def _las_survey(tmp_path, rng):
    from las_files import make_las

    scan = make_las(tmp_path / "tile.las", rng, n=3000)  # scales 0.001, 0.001, 0.0005
    pts = md.io.read(scan).points
    return scan, pts[rng.choice(len(pts), 10, replace=False)]


def test_cli_fit_report_lists_every_landmark_before_after_stored_and_left_out(tmp_path, capsys, rng):
    import csv

    scan, gcp = _las_survey(tmp_path, rng)
    names = [f"GCP{k}" for k in range(10)]
    write_points(tmp_path / "survey.pp", names, gcp)
    write_points(tmp_path / "truth.csv", names, gcp + [0, 0, 0.2])
    args = ["fit", tmp_path / "survey.pp", tmp_path / "truth.csv", "-o", tmp_path / "fit.toml"]
    code, out, err = run(args + ["--check-on", scan, "--report", tmp_path / "r.csv"], capsys)
    assert code == 0, err
    assert "base translate (auto; leave-one-out RMS of the base: none 0.2, translate" in out
    assert "stored (LAS scales (0.001, 0.001, 0.0005)): |d| RMS" in out and "leave-one-out: |d| RMS" in out
    rows = list(csv.DictReader((tmp_path / "r.csv").open()))
    assert [r["name"] for r in rows] == names
    for r in rows:
        assert float(r["before_dz"]) == pytest.approx(-0.2) and float(r["before_d"]) == pytest.approx(0.2)
        assert abs(float(r["after_d"])) < 1e-9
        assert float(r["stored_d"]) <= 0.00025 + 1e-9  # half the z step: the GCPs were on the grid
        assert abs(float(r["leave_one_out_d"])) < 1e-9
    out_las = tmp_path / "moved.las"
    assert run(["deform", tmp_path / "fit.toml", scan, "-o", out_las], capsys)[0] == 0
    moved = md.io.read(out_las).points - md.io.read(scan).points
    np.testing.assert_allclose(moved[:, 2], 0.2, atol=0.00026)  # the whole tile, to its z step


def test_cli_fit_landmarks_outside_the_scan_name_both_bounds(tmp_path, capsys, rng):
    scan, gcp = _las_survey(tmp_path, rng)
    far = gcp - [500000.0, 5200000.0, 0]  # local coordinates: another CRS, or a forgotten offset
    rows = np.hstack([far, far + [0, 0, 0.2]]).tolist()
    (tmp_path / "lm.csv").write_text("sx,sy,sz,tx,ty,tz\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows))
    code, out, err = run(["fit", tmp_path / "lm.csv", "-o", tmp_path / "f.json", "--check-on", scan], capsys)
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "landmarks: all 10 lie outside" in err and "tile.las's bounds" in err and "500" in err
    assert not (tmp_path / "f.json").exists()


def test_leave_one_out_is_the_fit_of_the_others_at_the_one_left_out(rng):
    gcp, _ = survey(rng, 8)
    dst = gcp + [0, 0, 0.2] + rng.normal(0, 0.02, gcp.shape)
    fit = mdfit.fit_landmarks(gcp, dst, base="similarity")
    for i in (0, 5):
        keep = np.arange(8) != i
        other = mdfit.fit_landmarks(gcp[keep], dst[keep], base="similarity", radius=fit.radius, leave_one_out=False)
        np.testing.assert_allclose(fit.leave_one_out[i], other.deformer()(gcp[i : i + 1])[0] - dst[i], atol=1e-12)
    P = rng.uniform(gcp.min(axis=0), gcp.max(axis=0), (500, 3))
    assert np.array_equal(md.Deformer.from_spec(fit.spec)(P), fit.deformer()(P))  # the spec is the warp
    np.testing.assert_array_equal(fit.before, gcp - dst)
