"""metadeform fit from the files people pick landmarks in (MeshLab .pp pairs, CSV), in another CRS."""

from __future__ import annotations

import json

import numpy as np
import pytest

import metadeform as md
from metadeform.cli import main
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
