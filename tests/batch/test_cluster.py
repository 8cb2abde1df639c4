"""``metadeform batch --scheduler`` on a real Dask cluster: a ``dask scheduler`` and two ``dask worker``
processes started here on free ports of 127.0.0.1 (and stopped at the end of the module).

It checks that the cluster's outputs and report equal the local run's (timings aside), that a worker
killed with SIGKILL mid-batch has its tasks run again with no partial output left, that ``--resume``
after a SIGTERM redoes only the unfinished files, and that a corrupt file gives exit 1 and a report
line naming it.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from batch_files import (
    cli,
    mesh_spec,
    outputs,
    report_rows,
    start_cli,
    temporaries,
    timeless,
    write_ply,
    write_spec,
)

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.cluster  # live Dask schedulers and workers

DASK = os.path.join(os.path.dirname(sys.executable), "dask")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(address, client) of a scheduler and two one-thread workers (each under its nanny)."""
    if not os.path.exists(DASK):
        pytest.skip(f"no dask command beside {sys.executable}")
    logs = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []

    def start(name, *args):
        with open(logs / f"{name}.log", "wb") as log:
            procs.append(subprocess.Popen([DASK, *args], stdout=log, stderr=subprocess.STDOUT, cwd=logs))

    start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard")
    for i in range(2):
        start(
            f"worker{i}",
            "worker",
            address,
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--no-dashboard",
            "--host",
            "127.0.0.1",
            "--local-directory",
            str(logs / f"w{i}"),
        )
    client = None
    try:
        client = distributed.Client(address, timeout=60, set_as_default=False)
        client.wait_for_workers(2, timeout=90)
        yield address, client
    finally:
        if client is not None:
            client.close()
        # SIGINT, the quickest clean stop of dask's commands: the workers first, then the scheduler
        for group in (procs[1:], procs[:1]):
            for p in group:
                p.send_signal(signal.SIGINT)
            for p in group:
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """16 PLY scans of 1e5 points (so a batch lasts a few seconds) and a mesh spec."""
    import numpy as np

    root = tmp_path_factory.mktemp("job")
    rng = np.random.default_rng(11)
    scans = root / "scans"
    scans.mkdir()
    for i in range(16):
        write_ply(scans / f"s{i:02d}.ply", 100_000, rng)
    spec = write_spec(root, mesh_spec(root))
    return root, scans, spec


@pytest.fixture(scope="module")
def local_run(job):
    root, scans, spec = job
    out = root / "local"
    r = cli("batch", spec, scans, "-o", out, "--jobs", "2", "--check")
    assert r.returncode == 0, r.stderr
    return out


def _args(job, out, address, *more):
    _, scans, spec = job
    return ("batch", spec, scans, "-o", out, "--scheduler", address, "--check", *more)


def test_cluster_outputs_and_report_equal_the_local_run(cluster, job, local_run, tmp_path):
    address, _ = cluster
    out = tmp_path / "out"
    r = cli(*_args(job, out, address))
    assert r.returncode == 0, r.stderr
    assert f"on the Dask cluster at {address} (2 worker threads)" in r.stdout
    assert outputs(out) == outputs(local_run)
    assert timeless(report_rows(out)) == timeless(report_rows(local_run))
    assert os.listdir(out / ".metadeform") == os.listdir(local_run / ".metadeform")


def test_worker_killed_mid_batch(cluster, job, local_run, tmp_path):
    address, client = cluster
    client.wait_for_workers(2, timeout=60)
    pids = client.run(os.getpid)  # worker address -> pid of the worker process (under its nanny)
    out = tmp_path / "out"
    p = start_cli(*_args(job, out, address))
    assert p.stdout is not None
    busy, victim = {}, None
    for line in p.stdout:
        if re.match(r"\[\s*1/16\]", line):
            busy = client.processing()  # tasks held by each worker at the kill
            victim = next((w for w in sorted(busy) if busy[w] and w in pids), None)
            assert victim is not None, busy
            os.kill(pids[victim], signal.SIGKILL)  # a worker that holds tasks
            break
    rest, stderr = p.communicate(timeout=120)
    stdout = line + rest
    assert p.returncode == 0, stderr
    assert busy[victim], busy  # the killed worker had tasks, which ran again elsewhere
    rows = report_rows(out)
    assert len(rows) == 16 and {r["status"] for r in rows} == {"ok"}  # one line per file
    assert outputs(out) == outputs(local_run)
    assert temporaries(out) == []
    # the file the killed worker was deforming ran twice, and its line says so; a task it held
    # without having started it ran once (keys: metadeform-file-<n>-<token>, n-th file from 1)
    held = {f"s{int(str(k).split('-')[2]) - 1:02d}.ply" for k in busy[victim]}
    again = {r["output"]: r["attempts"] for r in rows if r["attempts"] != 1}
    assert again and set(again.values()) == {2} and set(again) <= held, (again, held)
    for r in rows:
        said = re.search(rf"\] ok {re.escape(r['input'])}: .*, 2 attempts \(run again after its worker died\);", stdout)
        assert (said is not None) == (r["output"] in again), stdout
    client.wait_for_workers(2, timeout=60)  # the nanny restarts it


def test_resume_after_sigterm_redoes_only_unfinished_files(cluster, job, local_run, tmp_path):
    address, client = cluster
    client.wait_for_workers(2, timeout=60)
    out = tmp_path / "out"
    p = start_cli(*_args(job, out, address))
    assert p.stdout is not None
    for line in p.stdout:
        if re.match(r"\[\s*2/16\]", line):
            p.send_signal(signal.SIGTERM)
            break
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM, stderr
    assert "interrupted by signal 15" in stderr
    first = report_rows(out)
    done = {r["output"] for r in first}
    assert 2 <= len(done) < 16 and {r["status"] for r in first} == {"ok"}
    time.sleep(1.0)  # any task still running would have ended by now
    assert temporaries(out) == []
    mtimes = {f: os.stat(out / f).st_mtime_ns for f in done}
    r = cli(*_args(job, out, address, "--resume"))
    assert r.returncode == 0, r.stderr
    rows = report_rows(out)
    assert {x["output"] for x in rows if x["resumed"]} == done and all(x["status"] == "ok" for x in rows)
    assert {x["status"] for x in rows if x["output"] not in done} == {"ok"} and len(rows) == 16
    assert {f: os.stat(out / f).st_mtime_ns for f in done} == mtimes
    assert outputs(out) == outputs(local_run)


def test_corrupt_file_among_good_ones(cluster, tmp_path, rng):
    address, _ = cluster
    scans = tmp_path / "scans"
    scans.mkdir()
    for i in range(4):
        write_ply(scans / f"g{i}.ply", 2000, rng)
    (scans / "bad.ply").write_bytes((scans / "g0.ply").read_bytes()[:3000])
    spec = write_spec(tmp_path, mesh_spec(tmp_path))
    r = cli("batch", spec, scans, "-o", tmp_path / "out", "--scheduler", address)
    assert r.returncode == 1, r.stderr
    rows = {x["output"]: x for x in report_rows(tmp_path / "out")}
    assert rows["bad.ply"]["status"] == "failed" and rows["bad.ply"]["input"] == str(scans / "bad.ply")
    cut = f"{scans / 'bad.ply'}: element 'vertex' declares 2000 records, the file ends"
    assert rows["bad.ply"]["error"].startswith(cut)
    assert {k for k, x in rows.items() if x["status"] == "ok"} == {"g0.ply", "g1.ply", "g2.ply", "g3.ply"}
    assert f"failed: {rows['bad.ply']['error']}" in r.stdout
