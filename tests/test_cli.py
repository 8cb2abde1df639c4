"""The command line: outputs, and one-line errors with exit status 2 and nothing written."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from metadeform.cli import main

SPEC = {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.2]}]}


@pytest.fixture
def spec(tmp_path):
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(SPEC))
    return p


@pytest.fixture
def cloud(tmp_path):
    p = tmp_path / "cloud.npy"
    np.save(p, np.random.default_rng(0).uniform(-1, 1, (1000, 3)))
    return p


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_deform_npy(spec, cloud, tmp_path, capsys):
    out = tmp_path / "out.npy"
    before = cloud.read_bytes()
    code, stdout, err = run(["deform", spec, cloud, "-o", out], capsys)
    assert code == 0 and err == ""
    assert "1000 points" in stdout
    import metadeform as md
    pts = np.load(cloud)
    np.testing.assert_array_equal(np.load(out), md.Deformer.from_spec(spec)(pts))
    assert cloud.read_bytes() == before


def test_deform_xyz_and_ply(spec, tmp_path, capsys):
    xyz = tmp_path / "c.xyz"
    xyz.write_text("# a comment\n0 0 0 255 0 0\n0.5 0 0 0 255 0\n3 3 3 0 0 255\n")
    out = tmp_path / "o.xyz"
    code, _, err = run(["deform", spec, xyz, "-o", out], capsys)
    assert code == 0, err
    lines = out.read_text().splitlines()
    assert lines[0] == "# a comment"
    assert lines[1].split()[2] == "0.2" and lines[1].split()[3:] == ["255", "0", "0"]
    assert lines[3] == "3 3 3 0 0 255"
    ply = tmp_path / "c.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                   "property uchar red\nend_header\n0 0 0 7\n2 2 2 9\n")
    code, _, err = run(["deform", spec, ply, "-o", tmp_path / "o.ply"], capsys)
    assert code == 0, err
    import metadeform.io as mio
    g = mio.read(tmp_path / "o.ply")
    np.testing.assert_allclose(g.points, [[0, 0, 0.2], [2, 2, 2]], atol=1e-7)


@pytest.mark.parametrize("case", ["bad_spec", "missing_input", "bad_input", "bad_ext", "wrong_shape", "no_args",
                                  "unknown_cmd", "missing_spec"])
def test_errors_one_line_exit_2_nothing_written(case, spec, cloud, tmp_path, capsys):
    out = tmp_path / "out.npy"
    args = ["deform", spec, cloud, "-o", out]
    if case == "bad_spec":
        spec.write_text(json.dumps({"constraints": [dict(SPEC["constraints"][0], radius=-1)]}))
    elif case == "missing_input":
        args[2] = tmp_path / "nope.npy"
    elif case == "bad_input":
        (tmp_path / "broken.npy").write_bytes(b"not a numpy file")
        args[2] = tmp_path / "broken.npy"
    elif case == "bad_ext":
        args[4] = tmp_path / "out.unknown"
    elif case == "wrong_shape":
        np.save(cloud, np.zeros((10, 2)))
    elif case == "no_args":
        args = ["deform", spec]
    elif case == "unknown_cmd":
        args = ["deformm"]
    elif case == "missing_spec":
        args[1] = tmp_path / "nospec.json"
    code, stdout, err = run(args, capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("metadeform: error: ")
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.unknown").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".") or "tmp" in p.name] == []
    if case == "bad_spec":
        assert "constraints[0].radius: must be > 0, got -1" in err


def test_validate_and_schema(spec, tmp_path, capsys):
    code, out, _ = run(["validate", spec], capsys)
    assert code == 0 and "valid (1 point)" in out
    code, out, _ = run(["schema"], capsys)
    assert code == 0 and json.loads(out)["title"] == "metadeform deformation spec"
    bad = tmp_path / "bad.toml"
    bad.write_text("[[constraints]]\nkind = 'segment'\nstart = [0,0,0]\nend = [0,0,0]\nradius = 1\noffset = [0,0,1]\n")
    code, _, err = run(["validate", bad], capsys)
    assert code == 2 and "constraints[0] (segment): start and end must differ" in err


def test_help_for_every_command(capsys):
    for cmd in ([], ["deform"], ["validate"], ["schema"], ["demo"], ["bench"]):
        with pytest.raises(SystemExit) as e:
            main(cmd + ["--help"])
        assert e.value.code == 0
        assert "usage: metadeform" in capsys.readouterr().out


def test_console_script_runs(spec, cloud, tmp_path):
    exe = pathlib.Path(sys.executable).parent / "metadeform"
    r = subprocess.run([str(exe), "deform", str(spec), str(cloud), "-o", str(tmp_path / "x.npy")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(exe), "validate", str(tmp_path / "nope.json")], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
