"""Batches guard their OUTDIR: one batch at a time (an OS file lock on ``OUTDIR/.metadeform/lock``),
a lock whose holder died taken over and its temporary files swept, and the local pool's processes
ending with the batch's process, however it ends."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from batch_files import POINT_SPEC, cli, report_rows, temporaries, write_ply, write_spec

from metadeform import batch
from metadeform.batch.lock import LOCK_NAME, OutdirLock
from metadeform.errors import InputError

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX file locks")

TEMP = ".{name}.0123456789ab.tmp"


@pytest.fixture
def folder(tmp_path, rng):
    d = tmp_path / "in"
    d.mkdir()
    for i in range(3):
        write_ply(d / f"s{i}.ply", 500, rng)
    return d


def test_a_second_batch_into_a_locked_outdir_fails_at_once_and_writes_nothing(folder, tmp_path):
    out = tmp_path / "out"
    holder = OutdirLock(str(out))
    holder.acquire(["."])  # another batch (here: this process, through another open file)
    (out / TEMP.format(name="s0.ply")).write_bytes(b"the running batch's temporary file")
    try:
        with pytest.raises(InputError) as e:
            batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False)
        started = json.loads((out / LOCK_NAME).read_text())["started"]
        assert str(e.value) == (
            f"{out}: another batch is writing into this OUTDIR (pid {os.getpid()}, started {started}); "
            "wait for it to end, or choose another OUTDIR"
        )
        # nothing written, nothing swept: the running batch's temporary file is still there
        assert sorted(os.listdir(out)) == [".metadeform", TEMP.format(name="s0.ply")]
        # the Dask client takes the same lock, before it connects
        with pytest.raises(InputError, match="another batch is writing into this OUTDIR"):
            batch.run(POINT_SPEC, [folder], out, scheduler="tcp://127.0.0.1:9", progress=False)
    finally:
        holder.release()
    rows = batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False)
    assert {r["status"] for r in rows} == {"ok"} and temporaries(out) == []
    assert (out / LOCK_NAME).read_text() == ""  # released: emptied


def test_the_command_line_names_the_running_batch(folder, tmp_path):
    out = tmp_path / "out"
    with OutdirLock(str(out)) as holder:
        holder.acquire(["."])
        r = cli("batch", write_spec(tmp_path), folder, "-o", out)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1
    assert r.stderr.startswith(
        f"metadeform: error: {out}: another batch is writing into this OUTDIR (pid {os.getpid()}"
    )


def test_a_lock_whose_holder_died_is_taken_and_its_temporary_files_swept(folder, tmp_path):
    out = tmp_path / "out"
    (out / "a" / "b").mkdir(parents=True)
    left = [out / "a" / "b" / TEMP.format(name="x.las"), out / ".metadeform" / TEMP.format(name="k.vdb")]
    kept = [out / "a" / "b" / "x.las", out / "a" / "b" / ".notes.txt", out / "elsewhere.tmp"]
    os.makedirs(out / ".metadeform", exist_ok=True)
    for p in left + kept:
        p.write_bytes(b"x")
    # a batch that took the lock and was killed (SIGKILL: no clean-up of its own)
    code = (
        "import sys, time; from metadeform.batch.lock import OutdirLock; "
        f"lock = OutdirLock({str(out)!r}); lock.acquire(['a/b', '.']); print('held', flush=True); time.sleep(60)"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match=rf"\(pid {p.pid}, started "):
            batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False)
    finally:
        p.kill()
        p.wait(30)
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == p.pid  # what it left: information only
    rows = batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False)  # other files than the dead one's
    assert {r["status"] for r in rows} == {"ok"}
    assert [p.exists() for p in left] == [False, False] and all(p.exists() for p in kept)


def test_the_sweep_of_a_resumed_batch_runs_under_its_lock(folder, tmp_path):
    """A batch interrupted outright leaves temporary files beside its outputs: the next run (here
    with resume) removes them, having taken the lock first; resume checks the outputs' hashes."""
    out = tmp_path / "out"
    first = batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False)
    stale = out / TEMP.format(name="s1.ply")
    stale.write_bytes(b"half a file")
    (out / "s2.ply").write_bytes(b"changed behind the batch's back")
    again = batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False, resume=True)
    assert not stale.exists()
    assert [(r["output"], r["resumed"]) for r in again] == [("s0.ply", True), ("s1.ply", True), ("s2.ply", False)]
    assert again[2]["output_sha256"] == first[2]["output_sha256"]


def test_the_lock_is_released_when_the_batch_is_interrupted(folder, tmp_path, monkeypatch):
    out = tmp_path / "out"

    def interrupt(self, index, row):
        raise KeyboardInterrupt

    monkeypatch.setattr("metadeform.batch.progress.Display.end", interrupt)
    with pytest.raises(KeyboardInterrupt):
        batch.run(POINT_SPEC, [folder], out, jobs=1, progress=False)
    with OutdirLock(str(out)) as lock:
        lock.acquire()  # free again
        assert lock.previous is None  # emptied by the batch that ended


# -- the local pool's processes end with the batch's process ----------------------------------------


def _session(sid):
    """The processes of session ``sid`` that are not zombies: (pid, command line)."""
    try:
        import psutil
    except ImportError:
        psutil = None
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        try:
            if os.getsid(pid) != sid:
                continue
            if psutil is not None:
                proc = psutil.Process(pid)
                if proc.status() == psutil.STATUS_ZOMBIE:
                    continue
                found.append((pid, " ".join(proc.cmdline())[:100]))
            else:
                with open(f"/proc/{pid}/stat") as f:
                    if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                        continue
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    found.append((pid, f.read().replace(b"\0", b" ").decode()[:100]))
        except Exception:  # gone meanwhile (psutil.NoSuchProcess, OSError)
            continue
    return found


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc to list the batch's processes")
@pytest.mark.slow
def test_no_process_of_a_killed_batch_outlives_it_by_2_seconds(tmp_path, rng):
    """SIGKILL of the batch's process while its workers write: its fork server, resource tracker
    and workers end within 2 s, the caller's pipes close, and --resume removes what they left."""
    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(8):
        write_ply(folder / f"s{i}.ply", 200_000, rng)
    out = tmp_path / "out"
    args = [sys.executable, "-m", "metadeform", "batch", write_spec(tmp_path), str(folder), "-o", str(out)]
    p = subprocess.Popen([*args, "--jobs", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not temporaries(out) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)
        assert p.poll() is None, "the batch ended before its workers wrote"
        before = _session(p.pid)
        assert len(before) >= 4, before  # the batch, its fork server, its resource tracker, workers
        os.kill(p.pid, signal.SIGKILL)
        p.wait(30)
        t0 = time.monotonic()
        while _session(p.pid) and time.monotonic() - t0 < 2.0:
            time.sleep(0.05)
        assert _session(p.pid) == [], f"still running 2 s after the batch was killed (before: {before})"
        p.communicate(timeout=10)  # the pipes are closed: no process holds them any more
    finally:
        for pid, _ in _session(p.pid):
            os.kill(pid, signal.SIGKILL)
    r = subprocess.run([*args, "--jobs", "2", "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = report_rows(out)
    assert len(rows) == 8 and {x["status"] for x in rows} == {"ok"} and temporaries(out) == []


@pytest.mark.slow
def test_two_batches_into_one_outdir_the_second_fails_and_the_first_is_whole(tmp_path, rng):
    """Two specs into one OUTDIR at once: the second batch fails at once naming the first (its pid),
    and every output of the first has the first spec's bytes, as its report says."""
    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(16):
        write_ply(folder / f"s{i:02d}.ply", 40_000, rng)
    out = tmp_path / "out"
    first = write_spec(tmp_path, POINT_SPEC, "first.json")
    other = dict(POINT_SPEC, constraints=[dict(POINT_SPEC["constraints"][0], offset=[0.05, 0, 0])])
    second = write_spec(tmp_path, other, "second.json")
    p = subprocess.Popen(
        [sys.executable, "-m", "metadeform", "batch", first, str(folder), "-o", str(out), "--jobs", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stdout.readline().startswith("batch: 16 files")  # the first is running, holding the lock
        os.kill(p.pid, signal.SIGSTOP)  # and stays so while the second starts, however fast this machine
        try:
            r = cli("batch", second, folder, "-o", out, "--jobs", "2")
        finally:
            os.kill(p.pid, signal.SIGCONT)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert f"another batch is writing into this OUTDIR (pid {p.pid}, started " in r.stderr
        p.communicate(timeout=300)
    finally:
        p.kill()
    assert p.returncode == 0
    expected = batch.run(first, [folder], tmp_path / "alone", jobs=2, progress=False)
    rows = report_rows(out)
    assert [(x["status"], x["output_sha256"]) for x in rows] == [("ok", x["output_sha256"]) for x in expected]
    assert all((out / x["output"]).read_bytes() == (tmp_path / "alone" / x["output"]).read_bytes() for x in rows)
    assert temporaries(out) == []
