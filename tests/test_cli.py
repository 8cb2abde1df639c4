"""The command line: outputs, and one-line errors with exit status 2 and nothing written; bake and
deform-volume."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from meshes import icosphere, write_obj

import metadeform as md
from metadeform import vdb
from metadeform.cli import main

SPEC = {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.2]}]}


@pytest.fixture
def spec(tmp_path):
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(SPEC))
    return p


@pytest.fixture
def cloud(tmp_path, rng):
    p = tmp_path / "cloud.npy"
    np.save(p, rng.uniform(-1, 1, (1000, 3)))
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
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nend_header\n0 0 0 7\n2 2 2 9\n"
    )
    code, _, err = run(["deform", spec, ply, "-o", tmp_path / "o.ply"], capsys)
    assert code == 0, err
    import metadeform.io as mio

    g = mio.read(tmp_path / "o.ply")
    np.testing.assert_allclose(g.points, [[0, 0, 0.2], [2, 2, 2]], atol=1e-7)


@pytest.mark.parametrize(
    "case",
    [
        "bad_spec",
        "missing_input",
        "bad_input",
        "bad_ext",
        "wrong_shape",
        "no_args",
        "unknown_cmd",
        "missing_spec",
        "directory_input",
        "unknown_option",
    ],
)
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
    elif case == "directory_input":
        (tmp_path / "scans.ply").mkdir()
        args[2] = tmp_path / "scans.ply"
    elif case == "unknown_option":
        args.append("--bogus")
    code, _, err = run(args, capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("metadeform: error: ")
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "out.unknown").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".") or "tmp" in p.name] == []
    assert err.count("metadeform") == 1, err  # the prefix once, never "metadeform: error: metadeform: ..."
    if case == "bad_spec":
        assert "constraints[0].radius: must be > 0, got -1" in err
    if case == "directory_input":
        assert err.strip() == f"metadeform: error: {tmp_path / 'scans.ply'}: is a directory, not a file"
    if case == "unknown_option":
        assert err.strip() == "metadeform: error: unrecognized arguments: --bogus (see --help)"
    if case == "no_args":
        assert err.startswith("metadeform: error: deform: the following arguments are required")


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
    r = subprocess.run(
        [str(exe), "deform", str(spec), str(cloud), "-o", str(tmp_path / "x.npy")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [str(exe), "validate", str(tmp_path / "nope.json")], capture_output=True, text=True, cwd=tmp_path
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


def test_cli_bake_and_deform_volume(tmp_path, capsys):
    V, F = icosphere(2, radius=0.5)
    write_obj(tmp_path / "ball.obj", V, F)
    spec = tmp_path / "spec.json"
    spec.write_text(
        json.dumps(
            {
                "constraints": [
                    {
                        "kind": "mesh",
                        "path": "ball.obj",
                        "mode": "volume",
                        "voxel_size": 0.03,
                        "radius": 0.2,
                        "offset": [0, 0, 0.05],
                    }
                ]
            }
        )
    )
    out = tmp_path / "baked.vdb"
    assert main(["bake", str(spec), "-o", str(out)]) == 0
    grids = vdb.list_grids(out)
    assert grids == [{"name": "constraints[0]", "type": "float", "class": "level set"}]
    g = vdb.read_grid(out, "constraints[0]")
    assert g.metadata["metadeform_source_hash"] == vdb.bake.hash_file(str(tmp_path / "ball.obj"))
    # a spec can point at the baked grid
    spec2 = tmp_path / "spec2.json"
    spec2.write_text(
        json.dumps(
            {
                "constraints": [
                    {
                        "kind": "vdb",
                        "path": "baked.vdb",
                        "grid": "constraints[0]",
                        "radius": 0.2,
                        "offset": [0, 0, 0.05],
                    }
                ]
            }
        )
    )
    d = md.Deformer.from_spec(spec2)
    np.testing.assert_allclose(d.displacement(np.zeros((1, 3))), [[0, 0, 0.05]])
    # deform-volume
    defspec = tmp_path / "bump.json"
    defspec.write_text(
        json.dumps({"constraints": [{"kind": "point", "center": [0, 0, 0.5], "radius": 0.5, "offset": [0, 0, 0.1]}]})
    )
    moved = tmp_path / "moved.vdb"
    assert main(["deform-volume", str(defspec), str(out), "-o", str(moved)]) == 0
    assert "folded 0" in capsys.readouterr().out
    assert vdb.list_grids(moved) == grids
    # bad input: one line on stderr, exit 2, nothing written
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "constraints": [
                    {"kind": "mesh", "path": "ball.obj", "voxel_size": -1, "radius": 0.2, "offset": [0, 0, 0]}
                ]
            }
        )
    )
    capsys.readouterr()
    assert main(["bake", str(bad), "-o", str(tmp_path / "x.vdb")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "voxel_size" in err
    assert not (tmp_path / "x.vdb").exists()
    assert main(["deform-volume", str(defspec), str(tmp_path / "none.vdb"), "-o", str(tmp_path / "y.vdb")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "y.vdb").exists()


def test_examples_lists_and_copies(tmp_path, capsys):
    from metadeform import examples

    code, out, _ = run(["examples"], capsys)
    assert code == 0
    assert [line.split(":")[0] for line in out.splitlines()] == examples.names()
    assert "fig3_cow_segment: cow: segment" in out
    code, out, _ = run(["examples", "-o", tmp_path / "ex"], capsys)
    assert code == 0 and (tmp_path / "ex" / "fig3_cow_segment.json").is_file()
    code, out, _ = run(["validate", tmp_path / "ex" / "fig3_cow_segment.json"], capsys)
    assert code == 0 and "valid (1 segment)" in out


def test_demo_refuses_a_model_it_does_not_have(tmp_path, capsys):
    spec = tmp_path / "bunny.json"
    entry = {"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 0]}
    spec.write_text(json.dumps({"model": "bunny", "constraints": [entry]}))
    code, _, err = run(["demo", "--spec", spec, "--no-image", "--out", tmp_path / "out"], capsys)
    assert code == 2
    assert err.startswith("metadeform: error: spec.model: this spec is made for the 'bunny' model") and "cow" in err
    assert not (tmp_path / "out").exists()


def test_demo_deforms_the_teapot_for_the_teapot_spec(tmp_path, capsys):
    from metadeform import examples

    code, out, _ = run(
        ["demo", "--spec", examples.path("fig4_teapot_polygons"), "--no-image", "--out", tmp_path / "out"], capsys
    )
    assert code == 0 and "teapot_fig4_deformed.obj" in out


def test_spec_model_must_be_a_string():
    with pytest.raises(md.SpecError, match=r"^spec.model: must be a string, got int$"):
        md.parse_constraints({"model": 3, "constraints": []})
    assert md.parse_constraints({"model": "teapot", "constraints": []}) == []


@pytest.mark.slow
def test_bench_sizes_and_repeat_reach_every_section(capsys):
    from metadeform.bench import run_bench

    pytest.importorskip("open3d")
    import io as _io

    buf = _io.StringIO()
    result = run_bench(sizes=[3000], repeat=1, sections=["core", "open3d"], out=buf)
    assert {r["N"] for r in result["core"] if r["section"] != "fixed cost"} == {3000}
    assert {r["N"] for r in result["open3d"]} == {3000}
    with pytest.raises(md.InputError, match="unknown 'gpu'"):
        run_bench(sizes=[10], sections=["gpu"], out=buf)


@pytest.mark.parametrize(
    "exc, code, line",
    [
        (
            TypeError("unhashable\ntype"),
            70,
            "metadeform: internal error: TypeError: unhashable type (a bug in metadeform;",
        ),
        (MemoryError(), 2, "metadeform: error: out of memory (the input, or what the command builds from it)"),
    ],
)
def test_an_unexpected_exception_is_one_line_too(spec, monkeypatch, capsys, exc, code, line):
    # A bug (or memory running out) inside a command: one line and an exit status, no traceback;
    # METADEFORM_TRACEBACK=1 lets a bug's exception through.
    import metadeform.cli as cli

    def broken(args):
        raise exc

    monkeypatch.setattr(cli, "_cmd_validate", broken)
    assert main(["validate", str(spec)]) == code
    err = capsys.readouterr().err
    assert err.startswith(line) and err.count("\n") == 1
    if code == 70:
        monkeypatch.setenv("METADEFORM_TRACEBACK", "1")
        with pytest.raises(TypeError, match="unhashable"):
            main(["validate", str(spec)])
