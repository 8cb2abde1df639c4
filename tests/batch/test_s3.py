"""Batch inputs and OUTDIR on an S3 object store: s3fs talking to a moto S3 server on 127.0.0.1
(a real HTTP S3 endpoint, started in this process on a free port), with the local pool's workers
reading and writing the objects themselves."""

from __future__ import annotations

import itertools
import json
import os

import pytest
from batch_files import cli, mesh_spec, outputs, write_spec

from metadeform import batch
from metadeform.errors import InputError

s3fs = pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")
pytestmark = pytest.mark.cluster  # a moto S3 server on 127.0.0.1

# moto keeps its buckets in the process for the session: one new bucket per test
_BUCKETS = itertools.count()


@pytest.fixture
def s3(monkeypatch):
    """An S3 endpoint with one empty bucket; s3fs (in this process and in the pool's workers,
    through the environment) points at it. The local pool's fork server is started first, so the
    workers see the endpoint only if the pool hands them the environment of the batch."""
    from metadeform.batch import local

    local.warm_up()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    for k, v in {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL": endpoint,
        "FSSPEC_S3_ENDPOINT_URL": endpoint,
    }.items():
        monkeypatch.setenv(k, v)
    s3fs.S3FileSystem.clear_instance_cache()
    fs = s3fs.S3FileSystem(endpoint_url=endpoint, key="testing", secret="testing")
    fs.bucket = f"scans-{os.getpid()}-{next(_BUCKETS)}"
    fs.mkdir(fs.bucket)
    yield fs
    s3fs.S3FileSystem.clear_instance_cache()
    server.stop()


def _objects(fs, prefix):
    """Relative key -> bytes of every object under ``prefix`` (the cache and the report left out)."""
    found = {}
    for key in fs.find(prefix):
        rel = key[len(prefix) + 1 :]
        if rel != "report.jsonl" and not rel.startswith(".metadeform/"):
            found[rel] = fs.cat_file(key)
    return found


def test_s3_inputs_and_outdir_equal_the_local_run(scans, tmp_path, s3):
    BUCKET = s3.bucket
    spec = write_spec(tmp_path, mesh_spec(tmp_path))
    s3.put(str(scans), f"{BUCKET}/scans", recursive=True)
    local = batch.run(spec, [scans], tmp_path / "local", recursive=True, jobs=2, progress=False)
    rows = batch.run(spec, [f"s3://{BUCKET}/scans"], f"s3://{BUCKET}/out", recursive=True, jobs=2, progress=False)
    assert [r["status"] for r in rows] == ["ok"] * len(local)
    assert _objects(s3, f"{BUCKET}/out") == outputs(tmp_path / "local")
    assert [r["output_sha256"] for r in rows] == [r["output_sha256"] for r in local]
    assert [r["input_sha256"] for r in rows] == [r["input_sha256"] for r in local]
    assert rows[0]["input"].startswith(f"s3://{BUCKET}/scans/")
    report = [json.loads(x) for x in s3.cat_file(f"{BUCKET}/out/report.jsonl").decode().splitlines()]
    assert [r["output"] for r in report] == [r["output"] for r in rows]
    # no temporary object is left, and the inputs are untouched
    assert all(".tmp" not in os.path.basename(k) for k in s3.find(f"{BUCKET}/out"))
    for r in rows:
        rel = r["input"][len(f"s3://{BUCKET}/scans/") :]
        assert s3.cat_file(f"{BUCKET}/scans/{rel}") == (scans / rel).read_bytes()
    again = batch.run(spec, [f"s3://{BUCKET}/scans"], f"s3://{BUCKET}/out", recursive=True, resume=True, progress=False)
    assert {(r["status"], r["resumed"]) for r in again} == {("ok", True)}


def test_s3_missing_inputs_are_one_line(tmp_path, s3):
    BUCKET = s3.bucket
    spec = write_spec(tmp_path)
    with pytest.raises(InputError, match=rf"^s3://{BUCKET}/nothing/\*\.ply: matches no file that metadeform reads$"):
        batch.run(spec, [f"s3://{BUCKET}/nothing/*.ply"], f"s3://{BUCKET}/out", progress=False)
    r = cli("batch", spec, f"s3://{BUCKET}/none.ply", "-o", f"s3://{BUCKET}/out")
    assert r.returncode == 2
    assert r.stderr == f"metadeform: error: s3://{BUCKET}/none.ply: no such file or folder\n"
    assert not s3.exists(f"{BUCKET}/out/report.jsonl")
