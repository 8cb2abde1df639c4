"""metadeform.batch.tasks: what a worker process does before its first task."""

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
