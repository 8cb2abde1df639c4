"""metadeform.batch.run and ``metadeform batch`` on the local process pool: outputs, report lines,
failures, conversions, split files, signals."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import time

import numpy as np
import pytest
from batch_files import (
    POINT_SPEC,
    cli,
    mesh_spec,
    outputs,
    report_rows,
    start_cli,
    temporaries,
    write_npy,
    write_ply,
    write_spec,
)
from io_files import make_mesh, ply_bytes

import metadeform as md
from metadeform import batch
from metadeform.batch import KEYS
from metadeform.deformer import FoldWarning
from metadeform.process import deform_file


def sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def snapshot(folder):
    return {
        os.path.relpath(os.path.join(r, f), folder): sha(os.path.join(r, f))
        for r, _, files in os.walk(folder)
        for f in files
    }


def test_outputs_equal_deform_file_and_report_lines(scans, tmp_path):
    spec = mesh_spec(tmp_path)
    spec_path = write_spec(tmp_path, spec)
    before = snapshot(scans)
    rows = batch.run(spec_path, [scans], tmp_path / "out", jobs=2, recursive=True, check=True, progress=False)
    assert snapshot(scans) == before  # inputs never modified
    d = md.Deformer.from_spec(spec_path)
    assert [r["output"] for r in rows] == ["a.npy", "sub/b.xyz", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]
    for r in rows:
        assert list(r) == list(KEYS)
        assert r["status"] == "ok" and r["error"] is None and r["seconds"] > 0
        expected = tmp_path / "expected" / r["output"]
        expected.parent.mkdir(parents=True, exist_ok=True)
        rep = deform_file(d, scans / r["output"], expected, check=True)
        assert (tmp_path / "out" / r["output"]).read_bytes() == expected.read_bytes()
        assert (r["points"], r["moved"], r["nonfinite"], r["folded"]) == (rep.points, rep.moved, 0, 0)
        assert r["min_det"] == pytest.approx(rep.min_det) and 0 < r["moved"] < r["points"]
        assert r["input_sha256"] == sha(scans / r["output"])
        assert r["output_sha256"] == sha(tmp_path / "out" / r["output"])
    assert report_rows(tmp_path / "out") == rows
    assert temporaries(tmp_path / "out") == []


def test_bad_files_are_reported_and_the_rest_goes_on(scans, tmp_path):
    (scans / "truncated.ply").write_bytes((scans / "t0.ply").read_bytes()[:5000])
    (scans / "garbage.npy").write_bytes(b"\x93NUMPY not really")
    (scans / "odd.foo").write_text("?")
    root = os.geteuid() == 0  # root reads any file: no unreadable file then
    if not root:
        (scans / "locked.ply").write_bytes((scans / "t1.ply").read_bytes())
        os.chmod(scans / "locked.ply", 0)
    inputs = [scans, scans / "odd.foo"]
    try:
        rows = batch.run(POINT_SPEC, inputs, tmp_path / "out", jobs=2, progress=False)
    finally:
        if not root:
            os.chmod(scans / "locked.ply", 0o644)
    by = {r["output"]: r for r in rows}
    assert {k for k, r in by.items() if r["status"] == "ok"} == {"a.npy", "t0.ply", "t1.ply", "t2.ply", "t3.ply"}
    for name, why in [
        ("truncated.ply", "truncated"),
        ("garbage.npy", "not a valid .npy file"),
        ("odd.foo", "cannot read a file with extension '.foo'"),
    ] + ([] if root else [("locked.ply", "ermission denied")]):
        r = by[name]
        assert r["status"] == "failed" and why in r["error"] and str(scans / name) in r["error"], r
        assert "\n" not in r["error"] and r["points"] is None and r["output_sha256"] is None
        assert not (tmp_path / "out" / name).exists()
    assert by["truncated.ply"]["input_sha256"] == sha(scans / "truncated.ply")
    assert temporaries(tmp_path / "out") == []


@pytest.mark.slow
def test_cli_exit_status_and_plain_lines(scans, tmp_path):
    spec = write_spec(tmp_path)
    r = cli("batch", spec, scans, "-o", tmp_path / "out", "--jobs", "2")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "batch: 5 files on 2 worker processes"
    assert all(re.search(r"; [0-9.e+-]+ Mpoints/s, ETA \d:\d\d:\d\d$", x) for x in lines[1:6])
    assert sorted(re.sub(r"^\[\d/5\] ok (\S+):.*$", r"\1", x) for x in lines[1:6]) == sorted(
        str(scans / f) for f in ["a.npy", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]
    )
    assert lines[6].split() == ["status", "files", "points", "moved", "seconds"]
    assert lines[-1] == f"report: {tmp_path / 'out' / 'report.jsonl'}"
    (scans / "t9.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n")
    r = cli("batch", spec, scans, "-o", tmp_path / "out2", "-q")
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.splitlines() == [
        f"metadeform: error: {scans / 't9.ply'}: PLY header has no 'end_header' line (truncated or not a PLY file)"
    ]


@pytest.mark.parametrize(
    "args, message",
    [
        (["nothing/"], "nothing/: no such file or folder"),
        (["scans", "--format", "foo"], "format: cannot write .foo files"),
        (["scans", "--jobs", "0"], "jobs: expected an integer >= 1, got 0"),
        (["scans", "--jobs", "2", "--scheduler", "tcp://127.0.0.1:9"], "jobs: not with scheduler"),
        (["scans", "--split", "-1"], "split: expected an integer >= 0"),
        (["scans", "--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_usage_errors_write_nothing(scans, tmp_path, args, message):
    spec = write_spec(tmp_path)
    r = cli("batch", spec, *args, "-o", tmp_path / "out", cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and r.stderr.startswith("metadeform: error: ") and message in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_spec_errors_write_nothing(scans, tmp_path):
    bad = {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": -1, "offset": [0, 0, 1]}]}
    r = cli("batch", write_spec(tmp_path, bad), scans, "-o", tmp_path / "out")
    assert r.returncode == 2 and r.stderr.strip() == "metadeform: error: constraints[0].radius: must be > 0, got -1"
    missing = {"constraints": [{"kind": "mesh", "path": "nope.obj", "radius": 0.1, "offset": [0, 0, 1]}]}
    r = cli("batch", write_spec(tmp_path, missing, "m.json"), scans, "-o", tmp_path / "out")
    assert r.returncode == 2 and "constraints[0] (mesh): " in r.stderr and "nope.obj: no such file" in r.stderr
    degenerate = {
        "constraints": [{"kind": "segment", "start": [0, 0, 0], "end": [0, 0, 0], "radius": 1, "offset": [0, 0, 1]}]
    }
    r = cli("batch", write_spec(tmp_path, degenerate, "d.json"), scans, "-o", tmp_path / "out")
    assert r.returncode == 2 and "constraints[0] (segment)" in r.stderr
    assert not (tmp_path / "out").exists()


def test_conversion_follows_the_no_silent_loss_rule(scans, tmp_path):
    rows = batch.run(POINT_SPEC, [scans / "t0.ply", scans / "sub/b.xyz"], tmp_path / "o1", format="npy", progress=False)
    assert [r["status"] for r in rows] == ["failed", "ok"]
    assert "the npy format cannot hold normals, intensity, ring" in rows[0]["error"]
    assert not (tmp_path / "o1" / "t0.npy").exists() and np.load(tmp_path / "o1" / "b.npy").shape == (1000, 3)
    with pytest.warns(md.errors.MetadeformWarning, match="dropped normals, intensity, ring"):
        rows = batch.run(
            POINT_SPEC, [scans / "t0.ply"], tmp_path / "o2", format="npy", drop_attributes=True, progress=False
        )
    assert rows[0]["status"] == "ok" and rows[0]["dropped"] == ["normals", "intensity", "ring"]
    assert np.load(tmp_path / "o2" / "t0.npy").shape == (3000, 3)


def test_columns_reach_text_inputs_only(tmp_path, rng):
    folder = tmp_path / "in"
    folder.mkdir()
    np.savetxt(folder / "c.txt", np.hstack([rng.random((50, 3)), rng.random((50, 1))]), fmt="%.6f")
    write_npy(folder / "d.npy", 50, rng)
    rows = batch.run(POINT_SPEC, [folder], tmp_path / "out", columns="x,y,z,intensity", progress=False)
    assert [r["status"] for r in rows] == ["ok", "ok"]


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "npy32", "npy64"])
def test_split_files_equal_whole_ones(tmp_path, rng, fmt):
    """A file split in pieces (several workers writing byte ranges) has the bytes of the whole-file run."""
    folder = tmp_path / "in"
    folder.mkdir()
    if fmt.startswith("npy"):
        path = folder / "big.npy"
        write_npy(path, 10_007, rng, np.float32 if fmt == "npy32" else np.float64)
        spec = POINT_SPEC
    else:
        path = folder / "big.ply"
        path.write_bytes(ply_bytes(fmt, make_mesh(rng, n=10_007)))  # an element before the vertices, faces after
        spec = {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 12, "offset": [1, 2, 0.5]}]}
    whole = batch.run(spec, [path], tmp_path / "whole", jobs=2, split=0, check=True, progress=False)
    pieces = batch.run(spec, [path], tmp_path / "split", jobs=2, split=3000, chunk=1000, check=True, progress=False)
    assert pieces[0]["status"] == "ok", pieces[0]["error"]
    assert outputs(tmp_path / "split") == outputs(tmp_path / "whole")
    for k in ("points", "moved", "nonfinite", "folded", "input_sha256", "output_sha256", "spec_sha256"):
        assert pieces[0][k] == whole[0][k], k
    assert pieces[0]["min_det"] == pytest.approx(whole[0]["min_det"])
    assert pieces[0]["points"] == 10_007 and pieces[0]["moved"] > 0
    assert temporaries(tmp_path / "split") == []


def test_split_piece_failure_fails_the_file_and_leaves_nothing(tmp_path, rng):
    mesh = make_mesh(rng, n=9000, vertex=[("x", "i2"), ("y", "i2"), ("z", "i2")])
    path = tmp_path / "big.ply"
    path.write_bytes(ply_bytes("binary_little_endian", mesh))
    v = mesh["verts"][7000]
    center = [float(v["x"]), float(v["y"]), float(v["z"])]
    spec = {"constraints": [{"kind": "point", "center": center, "radius": 0.5, "offset": [40000, 0, 0]}]}
    with pytest.warns(FoldWarning) as caught:  # said once, by the parent, not by every worker
        rows = batch.run(spec, [path], tmp_path / "out", jobs=2, split=2000, chunk=1000, progress=False)
    assert len(caught) == 1
    assert rows[0]["status"] == "failed" and rows[0]["error"].startswith(f"{path}: points[7000]: x = ")
    assert "does not fit the file's int16" in rows[0]["error"]
    assert not (tmp_path / "out" / "big.ply").exists() and temporaries(tmp_path / "out") == []


def _many(tmp_path, rng, n_files=16, n=40_000):
    folder = tmp_path / "many"
    folder.mkdir()
    for i in range(n_files):
        write_ply(folder / f"s{i:02d}.ply", n, rng)
    return folder


def _interrupt(args, signum, after=1):
    """Run the CLI, send ``signum`` once ``after`` files are done; returns (rc, stdout, stderr)."""
    p = start_cli(*args)
    lines = []
    assert p.stdout is not None
    for line in p.stdout:
        lines.append(line)
        if re.match(rf"\[\s*{after}/", line):
            p.send_signal(signum)
            break
    rest, err = p.communicate(timeout=60)
    return p.returncode, "".join(lines) + rest, err


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.slow
def test_signal_abandons_cleanly_and_resume_finishes(tmp_path, rng, signum):
    folder = _many(tmp_path, rng)
    out = tmp_path / "out"
    spec = write_spec(tmp_path)
    args = ("batch", spec, folder, "-o", out, "--jobs", "2", "--check")
    rc, stdout, stderr = _interrupt(args, signum)
    assert rc == 128 + signum, stderr
    assert (
        stderr.strip().splitlines()[-1].startswith(f"metadeform: interrupted by signal {signum}; the files in flight")
    )
    assert "interrupted: " in stdout
    assert temporaries(out) == []
    first = report_rows(out)
    done = {r["output"] for r in first}
    assert 1 <= len(done) < 16 and all(r["status"] == "ok" for r in first)
    assert {f for f in os.listdir(out) if f.endswith(".ply")} == done  # no output without a report line
    mtimes = {f: os.stat(out / f).st_mtime_ns for f in done}
    time.sleep(0.05)
    r = cli(*args, "--resume")
    assert r.returncode == 0, r.stderr
    rows = report_rows(out)
    assert len(rows) == 16
    assert {x["output"] for x in rows if x["resumed"]} == done and all(x["status"] == "ok" for x in rows)
    assert all(x["status"] == "ok" for x in rows if x["output"] not in done)
    assert {f: os.stat(out / f).st_mtime_ns for f in done} == mtimes
    assert {x["output"]: x["output_sha256"] for x in rows if x["output"] in done} == {
        x["output"]: x["output_sha256"] for x in first
    }


def _pool_workers(pid):
    """The pids of the local pool's workers under the CLI process ``pid``: the children of its
    children (the fork server's, which forks them)."""

    def children(p):
        out = []
        for task in os.listdir(f"/proc/{p}/task"):
            with open(f"/proc/{p}/task/{task}/children") as f:
                out += [int(c) for c in f.read().split()]
        return out

    return [w for c in children(pid) for w in children(c)]


@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="needs /proc to find the pool's workers")
@pytest.mark.slow
def test_a_killed_worker_has_its_file_run_again_and_recorded(tmp_path, rng):
    """The worker is killed (SIGKILL) while it writes the file's output: the file is run again, and
    its report line and progress line say so (attempts 2)."""
    folder = tmp_path / "in"
    folder.mkdir()
    write_ply(folder / "scan.ply", 500_000, rng)
    spec = write_spec(tmp_path, mesh_spec(tmp_path, voxel_size=0.02))  # about 0.15 s with its baked grid
    out = tmp_path / "out"
    p = start_cli("batch", spec, folder, "-o", out, "--jobs", "1")
    killed = []
    deadline = time.monotonic() + 60
    while not killed and p.poll() is None and time.monotonic() < deadline:
        if temporaries(out):  # the worker is deforming the file into its temporary output
            killed = _pool_workers(p.pid)
            for w in killed:
                os.kill(w, signal.SIGKILL)
        time.sleep(0.001)
    stdout, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert len(killed) == 1
    (row,) = report_rows(out)
    assert (row["status"], row["attempts"]) == ("ok", 2)
    assert row["output_sha256"] == sha(out / "scan.ply") and temporaries(out) == []
    assert ", 2 attempts (run again after its worker died); " in stdout
    assert f"run again after the worker running them died: {folder / 'scan.ply'} (2 attempts)" in stdout


def test_workers_remove_their_temporary_files_themselves(tmp_path, rng, monkeypatch):
    """Interrupted in-process (KeyboardInterrupt), with the final sweep disabled: the workers'
    own clean-up leaves no temporary file."""
    folder = _many(tmp_path, rng, n_files=8, n=150_000)
    out = tmp_path / "out"
    monkeypatch.setattr(batch, "sweep", lambda *args: 0)
    seen = []

    class Stop(Exception):
        pass

    def on_end(self, index, row):
        seen.append(row)
        if len(seen) == 1:
            # a temporary output of a file in flight exists now (the other worker is writing it)
            deadline = time.monotonic() + 5
            while not temporaries(out) and time.monotonic() < deadline:
                time.sleep(0.002)
            raise KeyboardInterrupt

    monkeypatch.setattr("metadeform.batch.progress.Display.end", on_end)
    with pytest.raises(KeyboardInterrupt):
        batch.run(POINT_SPEC, [folder], out, jobs=2, progress=False, check=True)
    assert temporaries(out) == []
    rows = report_rows(out)
    assert rows and all(r["status"] == "ok" for r in rows)


def test_api_returns_rows_and_writes_json_lines(scans, tmp_path):
    rows = batch.run(POINT_SPEC, scans / "t0.ply", tmp_path / "out", progress=False)
    text = (tmp_path / "out" / "report.jsonl").read_text()
    assert text.endswith("\n") and [json.loads(x) for x in text.splitlines()] == rows


def test_fsspec_urls_in_and_out(scans, tmp_path):
    """Inputs and OUTDIR as fsspec URLs (file:// here; s3:// works the same way with s3fs)."""
    pytest.importorskip("fsspec")
    spec = write_spec(tmp_path, mesh_spec(tmp_path))
    plain = batch.run(spec, [scans], tmp_path / "plain", recursive=True, jobs=2, progress=False)
    url = batch.run(
        spec, ["file://" + str(scans)], "file://" + str(tmp_path / "url"), recursive=True, jobs=2, progress=False
    )
    assert outputs(tmp_path / "url") == outputs(tmp_path / "plain")
    assert [r["output_sha256"] for r in url] == [r["output_sha256"] for r in plain]
    assert url[0]["input"] == "file://" + str(scans / "a.npy")
    again = batch.run(
        spec, ["file://" + str(scans)], "file://" + str(tmp_path / "url"), recursive=True, resume=True, progress=False
    )
    assert {(r["status"], r["resumed"]) for r in again} == {("ok", True)}


def test_workers_get_the_environment_of_the_batch_not_of_the_fork_server(monkeypatch):
    """The fork server keeps the environment of its start; each pool gives its workers the parent's
    environment as it is when the pool starts (the S3 test relies on it for the endpoint)."""
    from metadeform.batch import local

    if "forkserver" in __import__("multiprocessing").get_all_start_methods():
        local.warm_up()
    monkeypatch.setenv("METADEFORM_TEST_MARK", "after the fork server started")
    saved = dict(os.environ)
    try:
        local._init(None, {"ONLY": "this"})  # what a worker does first
        assert dict(os.environ) == {"ONLY": "this"}
    finally:
        os.environ.clear()
        os.environ.update(saved)


def test_local_pool_start_method():
    import multiprocessing

    from metadeform.batch import local

    method = local._mp_context().get_start_method()
    assert method == ("forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_a_worker_whose_batch_process_is_gone_kills_itself():
    """What a worker does first: watch the batch's process; one that has already ended is seen at
    once (the worker is killed, SIGKILL; the end of a live one: test_lock)."""
    import subprocess
    import sys

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    code = f"from metadeform.batch import local; local._die_with({gone.pid}); import time; time.sleep(30)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert r.returncode == -signal.SIGKILL, r.stderr  # (a live one: every batch's workers)
