"""metadeform.batch.tasks: what a worker process does before its first task, and a task stopped by a
signal at its output's rename."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

_PROBE = "from metadeform.batch import tasks; print(tasks.tune_malloc(), tasks.tune_malloc())"


def _probe(env):
    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_malloc_tuned_once_where_dask_sets_the_trim_threshold():
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536")  # what Dask's nanny gives its workers
    assert _probe(env) == ["True", "False"]  # changed once, then left alone


def test_malloc_left_alone_without_the_variable():
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    assert _probe(env) == ["False", "False"]


def test_signal_at_the_rename_never_leaves_an_output_without_its_line(tmp_path, monkeypatch):
    """The worker's stop signal arriving just after its output is renamed into place (simulated by
    a rename that then runs the signal handler): the task is committed before the rename, so it
    finishes and reports the file; arriving just before, it abandons the task and leaves nothing."""
    import hashlib
    import json

    import numpy as np
    from batch_files import POINT_SPEC, write_ply

    from metadeform.batch import runner, tasks
    from metadeform.io import _atomic

    write_ply(tmp_path / "in.ply", 1000, np.random.default_rng(0))
    ctx = tasks.Context(spec=POINT_SPEC, spec_sha256=hashlib.sha256(json.dumps(POINT_SPEC).encode()).hexdigest())
    real = _atomic.os.replace

    def task(name):
        return tasks.FileTask(0, str(tmp_path / "in.ply"), str(tmp_path / "in.ply"), str(tmp_path / name), name)

    def signal_after(tmp, target):
        real(tmp, target)
        tasks.request_stop(15)

    monkeypatch.setattr(tasks, "_stop", False)
    monkeypatch.setattr(_atomic.os, "replace", signal_after)
    row = runner.run_task("file", ctx, task("after.ply"))
    assert row["status"] == "ok" and (tmp_path / "after.ply").exists()

    monkeypatch.setattr(tasks, "_stop", False)
    monkeypatch.setattr(_atomic, "_before_replace", [lambda: tasks.request_stop(15)])  # before the mark
    monkeypatch.setattr(_atomic.os, "replace", real)
    row = runner.run_task("file", ctx, task("before.ply"))
    assert row == {"status": "abandoned"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["after.ply", "in.ply"]  # no temporary left
