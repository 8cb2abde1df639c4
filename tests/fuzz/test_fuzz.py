"""The fuzz harness at CI size: every format's seed files and :data:`PER_FORMAT` mutants of them
through ``metadeform deform``. Nothing corrupt in, nothing corrupt out: each run is exit 0 with a
whole output that declares the input's counts, or exit 2 with one line; never exit 70, a crash, a
hang or more than 1 GB (see :mod:`fuzz.driver` for the classes). ``python tests/fuzz/run.py``
runs the full size (300 per format) and writes its findings.

The judges are tested first: a harness whose checks passed everything would assert nothing.
"""

from __future__ import annotations

import os
import re
import tempfile

import pytest

from fuzz import driver
from fuzz.driver import Raw, classify
from fuzz.mutants import anatomy, make_mutants, structural
from fuzz.seeds import FORMATS, KIND

pytestmark = pytest.mark.slow

PER_FORMAT = 40  # 0.15-0.3 s each here: 14 formats in 2-3 minutes on 2 busy cores
TIMEOUT = 10.0  # a seed takes under half a second; a run ten times longer is a hang
SHOW = 12  # bad outcomes listed in a failure


@pytest.fixture(scope="module")
def seeds():
    return driver.make_seeds(0)


def _verdict(kind, data, tmp_path, ext):
    p = tmp_path / f"f{ext}"
    p.write_bytes(data)
    return driver.judge(kind, str(p))


def test_the_judges_pass_every_seed_and_fail_its_broken_cuts(seeds, tmp_path):
    """Every seed is whole for the independent checks, and cut in its middle, or with 16 random
    bytes appended, it is not (npy, npz: a cut; an appended line is a valid text row)."""
    for s in seeds:
        ok = _verdict(KIND[s.fmt], s.data, tmp_path, s.ext)
        assert ok.ok and ok.counts["points"] > 0, (s.name, ok.why)
        cut = _verdict(KIND[s.fmt], s.data[: len(s.data) // 2 + 3], tmp_path, s.ext)
        if KIND[s.fmt] == "obj":  # no counts in the file: a cut inside a number can leave whole lines
            assert not cut.ok or cut.counts != ok.counts, (s.name, "a cut in the middle passed")
        else:
            assert not cut.ok, (s.name, "a cut in the middle passed")
        if KIND[s.fmt] not in ("xyz", "npz", "laz", "copc"):  # laz: the chunk table's end is not known
            more = _verdict(KIND[s.fmt], s.data + b"\x01" * 16, tmp_path, s.ext)
            assert not more.ok, (s.name, "16 bytes appended passed")


def test_the_judges_see_header_counts_that_do_not_fit(seeds, tmp_path):
    """The count edits of every format's anatomy (n - 1, n + 1, 10^12, ...) are not whole, or do
    not declare the seed's counts."""
    count = re.compile(
        r"(element \w+|point count|POINTS|recordCount|npy shape|facet count|vertex count|face count) .*-> "
    )
    for s in seeds:
        whole = _verdict(KIND[s.fmt], s.data, tmp_path, s.ext).counts
        for label, data in anatomy(s).edits:
            if count.search(label) and not re.search(
                r"-> '?0'?( |$)|\(3, ", label
            ):  # an empty or transposed file can be whole
                v = _verdict(KIND[s.fmt], data, tmp_path, s.ext)
                assert not v.ok or v.counts != whole, (s.name, label)


def test_classify():
    """The classes from a run's status, stderr and folder."""
    err = "metadeform: error: x.ply: element face: 10 declared, 3 found\n"
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "out.ply")
        raw = Raw(2, None, err, 100 << 20, 0.1)
        assert classify(raw, d, out) == ("refused", "")
        assert classify(Raw(2, None, "metadeform: warning: w\n" + err, 1, 0.1), d, out)[0] == "bad_refusal"
        assert classify(Raw(2, None, "Traceback ...\n", 1, 0.1), d, out)[0] == "bad_refusal"
        assert classify(Raw(70, None, "metadeform: internal error: x\n", 1, 0.1), d, out)[0] == "internal"
        assert classify(Raw(None, 6, "memory allocation of 34359738368 bytes failed\n", 1, 0.1), d, out)[0] == "oom"
        assert classify(Raw(None, 11, "", 1, 0.1), d, out)[0] == "crash"
        assert classify(Raw(1, None, "Traceback ...\n", 1, 0.1), d, out)[0] == "crash"
        assert classify(Raw(None, 9, "", 1, 20.0, "hang"), d, out)[0] == "hang"
        assert classify(Raw(2, None, "metadeform: error: out of memory (the input)\n", 1, 0.1), d, out)[0] == "oom"
        assert classify(Raw(0, None, "", 1, 0.1), d, out)[0] == "corrupt_passed"  # no output
        open(os.path.join(d, ".out.ply.tmp1"), "w").close()
        assert classify(Raw(2, None, err, 1, 0.1), d, out)[0] == "bad_refusal"  # a temporary file left


def test_mutants_are_the_same_for_the_same_seed(seeds):
    import numpy as np

    ply = [s for s in seeds if s.fmt == "ply-binary"]
    a = make_mutants(ply, 30, np.random.default_rng([0, 1]))
    b = make_mutants(ply, 30, np.random.default_rng([0, 1]))
    assert [(m.desc, m.data) for m in a] == [(m.desc, m.data) for m in b]
    assert all(m.data != s.data for m in a for s in ply)
    assert len(structural(ply[0], anatomy(ply[0]))) > 50  # every boundary cut and header edit


def _report(outcomes) -> str:
    bad = [o for o in outcomes if o.klass in driver.BAD]
    order = {k: i for i, k in enumerate(reversed(driver.BAD))}  # internal, oom, hang, crash first
    bad.sort(key=lambda o: order[o.klass])
    lines = [f"{len(bad)} bad outcomes of {len(outcomes)}:"]
    for o in bad[:SHOW]:
        status = f"signal {o.signal}" if o.signal else f"exit {o.status}"
        lines.append(f"  {o.fmt} [{o.klass}] {o.seed}: {o.desc} -> {status}; {o.why}; stderr: {o.first_line()[:160]!r}")
    return "\n".join(lines)


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_fuzz(seeds, fmt):
    """Each mutant is faithful or refused in one line; the seeds are faithful."""
    seed_outcomes, outcomes, harness = driver.campaign(
        seeds, [fmt], PER_FORMAT, seed=0, judge_refusals=False, timeout=TIMEOUT
    )
    harness.close()
    assert all(o.klass == "faithful" for o in seed_outcomes), [(o.seed, o.klass, o.why) for o in seed_outcomes]
    assert len(outcomes) == PER_FORMAT
    assert not any(o.klass in driver.BAD for o in outcomes), _report(outcomes)


def test_the_console_script_does_what_the_fork_driver_does(seeds):
    """A cut, a header edit and a random mutant of four formats give the same class, status and
    stderr through ``.venv/bin/metadeform`` in a new process as through the driver's forked
    ``cli.main``."""
    pairs = driver.console_check(seeds, ["ply-binary", "las", "pcd-binary", "obj"], PER_FORMAT, k=3, timeout=30.0)
    assert len(pairs) == 12
    for a, b in pairs:
        assert (a.klass, a.status, a.signal, a.stderr) == (b.klass, b.status, b.signal, b.stderr), (a.fmt, a.desc)
