"""metadeform.process.deform_file (``metadeform deform``): streaming, conversions, counts, folds,
in-place writes, and signals leaving nothing behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import metadeform as md
from metadeform import io as mio
from metadeform.cli import main
from metadeform.process import deform_file

SPEC = {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.3, "offset": [0, 0, 0.05]}]}


def _ply(path, n, rng, normals=True, attributes=True):
    pts = rng.random((n, 3)).astype(np.float32)
    attrs = {"intensity": rng.random(n).astype(np.float32), "ring": rng.integers(0, 64, n).astype(np.uint16)}
    attrs = attrs if attributes else {}
    nrm = None
    if normals:
        nrm = rng.normal(size=(n, 3)).astype(np.float32)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    mio.write(mio.Geometry(pts, nrm, attributes=attrs), path)
    return mio.read(path)


@pytest.mark.parametrize("attributes", [True, False])  # 30-byte records, and 24-byte ones read as a strided view
def test_streamed_equals_whole_file_write(tmp_path, rng, attributes):
    g = _ply(tmp_path / "in.ply", 5000, rng, attributes=attributes)
    d = md.Deformer.from_spec(SPEC)
    r = deform_file(d, tmp_path / "in.ply", tmp_path / "out.ply", chunk=700, check=True)
    assert r.streamed and r.points == 5000 and 0 < r.moved < 5000 and r.folded == 0 and r.min_det > 0
    whole = tmp_path / "whole.ply"
    mio.write(g.with_points(d(g.points), d.transform_normals(g.points, g.normals)), whole)
    assert (tmp_path / "out.ply").read_bytes() == whole.read_bytes()


def test_nonfinite_points_are_never_moved(tmp_path):
    pts = np.array([[0.5, 0.5, 0.5], [np.nan, 0.5, 0.5], [np.inf, 0, 0], [3, 3, 3]])
    np.save(tmp_path / "p.npy", pts)
    r = deform_file(SPEC, tmp_path / "p.npy", tmp_path / "o.npy")
    assert (r.points, r.moved, r.nonfinite) == (4, 1, 2)
    out = np.load(tmp_path / "o.npy")
    assert np.isnan(out[1, 0]) and np.isinf(out[2, 0]) and np.array_equal(out[3], pts[3])


def test_output_equal_to_input_needs_in_place(tmp_path, rng, capsys):
    _ply(tmp_path / "in.ply", 100, rng)
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(SPEC))
    before = (tmp_path / "in.ply").read_bytes()
    assert main(["deform", str(spec), str(tmp_path / "in.ply"), "-o", str(tmp_path / "in.ply")]) == 2
    err = capsys.readouterr().err
    assert (
        err.strip()
        == f"metadeform: error: {tmp_path / 'in.ply'}: is the input file; pass --in-place to replace it (atomically)"
    )
    assert (tmp_path / "in.ply").read_bytes() == before
    assert (
        main(["deform", str(spec), str(tmp_path / "in.ply"), "-o", str(tmp_path / "in.ply"), "--in-place", "-q"]) == 0
    )
    assert (tmp_path / "in.ply").read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.ply", "s.json"]


def test_fail_on_fold_writes_nothing_and_the_fold_warning_is_one_line(tmp_path, capsys):
    line = np.zeros((2001, 3)) + 0.5
    line[:, 0] = np.linspace(0, 1, 2001)
    np.save(tmp_path / "p.npy", line)
    spec = tmp_path / "fold.json"
    spec.write_text(
        json.dumps(
            {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.1, "offset": [0.3, 0, 0]}]}
        )
    )
    code = main(["deform", str(spec), str(tmp_path / "p.npy"), "-o", str(tmp_path / "o.npy"), "--fail-on-fold"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and not (tmp_path / "o.npy").exists()
    assert err[0].startswith("metadeform: warning: constraints[0] (point): |offset| x max slope")
    assert err[1].startswith("metadeform: error: ") and "folds space (det J <= 0) at points[" in err[1]
    assert len(err) == 2
    assert main(["deform", str(spec), str(tmp_path / "p.npy"), "-o", str(tmp_path / "o.npy"), "--check"]) == 0
    out = capsys.readouterr().out
    assert "folded" in out and "min det J -" in out


def test_fold_check_of_streamed_records_sees_the_points_before_they_move(tmp_path, rng):
    # The records are deformed in place chunk by chunk: the fold check of each chunk reads its
    # points first, and checking changes no byte of the output.
    g = _ply(tmp_path / "in.ply", 5000, rng)
    fold = {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.15, "offset": [0.3, 0, 0]}]}
    with pytest.warns(md.FoldWarning):
        d = md.Deformer.from_spec(fold)
    det = np.linalg.det(d.jacobian(g.points))
    folded = np.flatnonzero(det <= 0)
    assert 0 < folded.size < 5000
    r = deform_file(d, tmp_path / "in.ply", tmp_path / "checked.ply", chunk=700, check=True)
    assert r.streamed and r.folded == folded.size
    assert r.min_det == pytest.approx(det.min(), abs=1e-12)
    deform_file(d, tmp_path / "in.ply", tmp_path / "plain.ply", chunk=700)
    assert (tmp_path / "checked.ply").read_bytes() == (tmp_path / "plain.ply").read_bytes()
    with pytest.raises(
        md.InputError, match=rf"in\.ply: the deformation folds space \(det J <= 0\) at points\[{folded[0]}\]"
    ):
        deform_file(d, tmp_path / "in.ply", tmp_path / "failed.ply", chunk=700, fail_on_fold=True)
    assert not (tmp_path / "failed.ply").exists()


def test_conversion_names_what_is_lost_or_drops_it(tmp_path, rng, capsys):
    _ply(tmp_path / "in.ply", 100, rng)
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(SPEC))
    code = main(["deform", str(spec), str(tmp_path / "in.ply"), "-o", str(tmp_path / "o.obj")])
    err = capsys.readouterr().err
    assert code == 2 and "the obj format cannot hold intensity, ring" in err and not (tmp_path / "o.obj").exists()
    code = main(["deform", str(spec), str(tmp_path / "in.ply"), "-o", str(tmp_path / "o.obj"), "--drop-attributes"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 0 and err == [
        f"metadeform: warning: {tmp_path / 'o.obj'}: dropped intensity, ring (the obj format cannot hold them)"
    ]
    # text columns hold them, named in a header comment
    assert main(["deform", str(spec), str(tmp_path / "in.ply"), "-o", str(tmp_path / "o.xyz"), "-q"]) == 0
    back = mio.read(tmp_path / "o.xyz")
    assert list(back.attributes) == ["intensity", "ring"] and back.normals is not None


def test_xyz_columns_declared_on_the_command_line(tmp_path, capsys):
    rows = "\n".join(f"{x} 0.6 0.5 1 0 0 7" for x in np.linspace(0, 1, 11)) + "\n"
    (tmp_path / "c.xyz").write_text(rows)
    spec = tmp_path / "s.json"
    spec.write_text(
        json.dumps(
            {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.3, "offset": [0.05, 0, 0]}]}
        )
    )
    args = ["deform", str(spec), str(tmp_path / "c.xyz"), "-o", str(tmp_path / "o.xyz"), "-q"]
    assert main(args) == 0
    warn = capsys.readouterr().err
    assert "columns 4-6 look like normals; declare them with --columns x,y,z,nx,ny,nz" in warn
    assert main(args + ["--columns", "x,y,z,nx,ny,nz,intensity"]) == 0
    assert capsys.readouterr().err == ""
    g = mio.read(tmp_path / "o.xyz", columns="x,y,z,nx,ny,nz,intensity")
    assert not np.allclose(g.normals, [1, 0, 0])  # turned with the surface
    np.testing.assert_allclose(np.linalg.norm(g.normals, axis=1), 1)
    assert main(args + ["--columns", "x,y,z,a"]) == 2
    assert "line 1: 7 columns, but 4 are declared (x y z a)" in capsys.readouterr().err


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
@pytest.mark.slow
def test_signal_leaves_no_temporary_file(tmp_path, signum):
    n = 3_000_000
    pts = np.random.default_rng(0).random((n, 3))
    np.save(tmp_path / "big.npy", pts)
    before = (tmp_path / "big.npy").stat().st_mtime_ns
    spec = tmp_path / "s.json"
    spec.write_text(
        json.dumps(
            {
                "constraints": [
                    {"kind": "point", "center": list(c), "radius": 0.05, "offset": [0, 0, 0.001]}
                    for c in np.random.default_rng(1).random((2000, 3))
                ]
            }
        )
    )
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "metadeform",
        "deform",
        str(spec),
        str(tmp_path / "big.npy"),
        "-o",
        str(tmp_path / "out.npy"),
        "--check",
    ]
    for delay in (0.05, 2.0):  # during start-up, and while writing
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        time.sleep(delay)
        p.send_signal(signum)
        _, err = p.communicate(timeout=120)
        names = sorted(x.name for x in tmp_path.iterdir())
        assert names in (["big.npy", "s.json"], ["big.npy", "out.npy", "s.json"]), names
        if p.returncode == 0:  # it finished before the signal arrived
            (tmp_path / "out.npy").unlink()
            continue
        # a signal before the handlers are installed (interpreter start-up) ends the process the default way
        assert p.returncode in (128 + signum, -signum, 1 if signum == signal.SIGINT else -999), (p.returncode, err)
        if p.returncode == 128 + signum:
            assert (
                err.decode().strip().splitlines()[-1] == f"metadeform: interrupted by signal {signum}; nothing written"
            )
    assert (tmp_path / "big.npy").stat().st_mtime_ns == before


def test_pymeshlab_range_scan_converts_to_pcd_keeping_its_properties(tmp_path, face000_ply, capsys):
    spec = tmp_path / "s.json"
    g = mio.read(face000_ply)
    c = g.points.mean(axis=0)
    spec.write_text(
        json.dumps({"constraints": [{"kind": "point", "center": c.tolist(), "radius": 20.0, "offset": [0, 0, 2.0]}]})
    )
    args = ["deform", str(spec), str(face000_ply), "-o", str(tmp_path / "face.pcd")]
    assert main(args) == 2
    # its header's comment, its camera element, its faces' flags and quality
    lost = "faces, ply/comments, ply/element/camera, ply/element/face"
    assert f"the pcd format cannot hold {lost} of " in capsys.readouterr().err
    assert main([*args, "--drop-attributes", "-q"]) == 0
    assert f"dropped {lost}" in capsys.readouterr().err
    back = mio.read(tmp_path / "face.pcd")
    for name in ("flags", "quality"):
        assert back.attributes[name].dtype == g.attributes[name].dtype
        assert np.array_equal(back.attributes[name], g.attributes[name])
    moved = md.Deformer.from_spec(str(spec))(g.points)
    assert np.array_equal(back.points, moved) and (back.points != g.points).any()
    # and back to PLY, every property with its type
    assert main(["deform", str(spec), str(tmp_path / "face.pcd"), "-o", str(tmp_path / "again.ply"), "-q"]) == 0
    again = mio.read(tmp_path / "again.ply")
    assert {k: v.dtype for k, v in again.attributes.items()} == {k: v.dtype for k, v in g.attributes.items()}


@pytest.mark.parametrize("ext", [".ply", ".las", ".laz", ".pcd"])
@pytest.mark.parametrize("masked", [False, True])
def test_records_deformed_in_place_equal_the_array_path(tmp_path, rng, monkeypatch, ext, masked):
    """Streamed chunks with fixed-size records are deformed in place (io.Records); the file and
    the counts are those of the array path, normals and a mask included."""
    pytest.importorskip("laspy")
    n = 6000
    pts = rng.random((n, 3))
    if ext not in (".las", ".laz"):  # LAS holds finite coordinates only
        pts[:2] = np.nan
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    attrs = {"intensity": rng.integers(0, 60000, n).astype(np.uint16)}
    src = tmp_path / f"in{ext}"
    mio.write(mio.Geometry(pts if ext in (".las", ".laz") else pts.astype(np.float32), nrm, attributes=attrs), src)
    spec = dict(SPEC)
    if masked:
        spec["mask"] = {"attribute": "intensity", "min": 20000}
    d = md.Deformer.from_spec(spec)
    calls = []
    real = md.Deformer._deform_records

    def spy(self, *args, **kw):
        out = real(self, *args, **kw)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(md.Deformer, "_deform_records", spy)
    fast = deform_file(d, src, tmp_path / f"fast{ext}", chunk=1000)
    assert calls and all(calls)  # every chunk in place
    monkeypatch.setattr(md.Deformer, "_deform_records", lambda self, *a, **k: None)
    slow = deform_file(d, src, tmp_path / f"slow{ext}", chunk=1000)
    assert (tmp_path / f"fast{ext}").read_bytes() == (tmp_path / f"slow{ext}").read_bytes()
    assert (fast.points, fast.moved, fast.displaced, fast.nonfinite) == (
        slow.points,
        slow.moved,
        slow.displaced,
        slow.nonfinite,
    )
    assert fast.moved > 100 and fast.streamed
    assert fast.nonfinite == (0 if ext in (".las", ".laz") else 2)


TINY = {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.45, "offset": [0, 0, 0.0004]}]}


@pytest.mark.parametrize("path", ["records", "arrays"])
def test_moved_counts_changed_stored_integers_of_a_las_file(tmp_path, rng, monkeypatch, capsys, path):
    """At scale 0.00025 most displacements (at most 0.0004) are below half a step: those points are
    displaced but their stored integers, and so their bytes, stay as they were."""
    laspy = pytest.importorskip("laspy")
    n = 20_000
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = np.full(3, 0.00025), np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = rng.random((n, 3)).T
    las.write(tmp_path / "in.las")
    if path == "arrays":
        monkeypatch.setattr(md.Deformer, "_deform_records", lambda self, *a, **k: None)
    r = deform_file(TINY, tmp_path / "in.las", tmp_path / "out.las", chunk=3000)
    a, b = laspy.read(tmp_path / "in.las"), laspy.read(tmp_path / "out.las")
    changed = int(np.count_nonzero((a.X != b.X) | (a.Y != b.Y) | (a.Z != b.Z)))
    d = md.Deformer.from_spec(TINY)
    world = np.column_stack([a.x, a.y, a.z])
    displaced = int(np.count_nonzero((d(world) != world).any(axis=1)))
    assert r.moved == changed and r.displaced == displaced and 0 < changed < displaced / 2
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(TINY))
    assert main(["deform", str(spec), str(tmp_path / "in.las"), "-o", str(tmp_path / "cli.las")]) == 0
    assert capsys.readouterr().out == (
        f"{tmp_path / 'cli.las'}: {n} points, {changed} moved by 1 constraints ({displaced} displaced, "
        f"{displaced - changed} of them by less than the file's coordinate step)\n"
    )


def test_moved_counts_changed_float32_values(tmp_path, rng):
    """A float32 file: a displacement below half a float32 step leaves the stored value, and the
    point is not moved (the deformation is counted in the file's type: displaced equals moved)."""
    pts = (rng.random((5000, 3)) * 1000 + 10000).astype(np.float32)  # float32 steps of 0.001 there
    mio.write(mio.Geometry(pts), tmp_path / "in.ply")
    spec = {"constraints": [dict(TINY["constraints"][0], center=[10500.0] * 3, radius=450.0)]}
    r = deform_file(spec, tmp_path / "in.ply", tmp_path / "out.ply")
    assert (r.moved, r.displaced) == (0, 0)
    assert (tmp_path / "out.ply").read_bytes() == (tmp_path / "in.ply").read_bytes()
    big = {"constraints": [dict(spec["constraints"][0], offset=[0, 0, 0.01])]}
    r = deform_file(big, tmp_path / "in.ply", tmp_path / "out.ply")
    out = mio.read(tmp_path / "out.ply").points
    assert r.moved == r.displaced == int(np.count_nonzero((out != pts).any(axis=1))) > 0
