"""metadeform.batch.report: report.jsonl, resume, the summary table."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from batch_files import POINT_SPEC, cli, report_rows, temporaries, write_npy, write_spec

from metadeform import batch
from metadeform.batch import report
from metadeform.errors import InputError


@pytest.fixture
def folder(tmp_path, rng):
    d = tmp_path / "in"
    d.mkdir()
    for i in range(5):
        write_npy(d / f"p{i}.npy", 2000, rng)
    return d


def run(folder, out, **kw):
    return batch.run(kw.pop("spec", POINT_SPEC), [folder], out, jobs=2, progress=False, **kw)


def statuses(rows):
    """output -> status, ``resumed`` for the lines an earlier run's (carried with status ok)."""
    assert all(r["status"] == "ok" for r in rows if r["resumed"])
    return {r["output"]: "resumed" if r["resumed"] else r["status"] for r in rows}


def test_report_is_in_input_order_and_atomic(folder, tmp_path):
    rows = run(folder, tmp_path / "out")
    assert [r["output"] for r in rows] == [f"p{i}.npy" for i in range(5)]
    assert report_rows(tmp_path / "out") == rows
    assert [f for f in os.listdir(tmp_path / "out") if f.startswith(".report")] == []
    assert temporaries(tmp_path / "out") == []


def test_resume_skips_only_what_is_done_and_unchanged(folder, tmp_path):
    out = tmp_path / "out"
    first = run(folder, out)
    mtime = {r["output"]: os.stat(out / r["output"]).st_mtime_ns for r in first}
    (out / "p1.npy").write_bytes((out / "p1.npy").read_bytes()[:-8] + b"\0" * 8)  # output changed
    os.unlink(out / "p2.npy")  # output gone
    write_npy(folder / "p3.npy", 2000, np.random.default_rng(7))  # input changed
    rows = run(folder, out, resume=True)
    assert statuses(rows) == {"p0.npy": "resumed", "p1.npy": "ok", "p2.npy": "ok", "p3.npy": "ok", "p4.npy": "resumed"}
    assert (
        os.stat(out / "p0.npy").st_mtime_ns == mtime["p0.npy"]
        and os.stat(out / "p4.npy").st_mtime_ns == mtime["p4.npy"]
    )
    # the earlier run's line, its figures and seconds included, marked resumed
    assert first[0]["resumed"] is False and first[0]["seconds"] > 0 and first[0]["moved"] > 0
    assert rows[0] == dict(first[0], resumed=True) and rows[4] == dict(first[4], resumed=True)
    assert report_rows(out) == rows
    again = run(folder, out, resume=True)  # resumed lines are resumable too, and stay as they were
    assert set(statuses(again).values()) == {"resumed"}
    assert again[0] == rows[0] and again[1] == dict(rows[1], resumed=True)


def test_resume_redoes_everything_for_another_spec_or_options(folder, tmp_path):
    out = tmp_path / "out"
    run(folder, out)
    other = {"constraints": [dict(POINT_SPEC["constraints"][0], offset=[0, 0, 0.06])]}
    assert set(statuses(run(folder, out, resume=True, spec=other)).values()) == {"ok"}
    assert set(statuses(run(folder, out, resume=True, spec=other, check=True)).values()) == {"ok"}
    assert set(statuses(run(folder, out, resume=True, spec=other, check=True)).values()) == {"resumed"}


def test_failed_files_are_done_again(folder, tmp_path):
    out = tmp_path / "out"
    (folder / "bad.npy").write_bytes(b"nope")
    rows = run(folder, out)
    assert statuses(rows)["bad.npy"] == "failed"
    write_npy(folder / "bad.npy", 100, np.random.default_rng(1))  # repaired
    rows = run(folder, out, resume=True)
    assert statuses(rows)["bad.npy"] == "ok" and list(statuses(rows).values()).count("resumed") == 5


def test_resume_without_report_runs_everything(folder, tmp_path):
    assert set(statuses(run(folder, tmp_path / "out", resume=True)).values()) == {"ok"}


@pytest.mark.slow
def test_broken_report_is_a_usage_error(folder, tmp_path):
    out = tmp_path / "out"
    run(folder, out)
    (out / "report.jsonl").write_text('{"input": "x"}\nnot json\n')
    with pytest.raises(InputError, match=r"report\.jsonl: line 2: not JSON"):
        run(folder, out, resume=True)
    r = cli("batch", write_spec(tmp_path), folder, "-o", out, "--resume")
    assert r.returncode == 2 and "line 2: not JSON" in r.stderr


def test_resume_carries_lines_of_an_older_report(folder, tmp_path):
    """A report written before lines were kept (carried over as ``skipped``, 0 seconds, without
    resumed/displaced/attempts) still resumes: its figures kept, keys it lacks null."""
    out = tmp_path / "out"
    first = run(folder, out)
    old = [
        dict(
            {k: v for k, v in r.items() if k not in ("resumed", "displaced", "attempts")}, status="skipped", seconds=0.0
        )
        for r in first
    ]
    (out / "report.jsonl").write_text("".join(json.dumps(r) + "\n" for r in old))
    rows = run(folder, out, resume=True)
    assert [(r["status"], r["resumed"], r["displaced"], r["attempts"]) for r in rows] == [("ok", True, None, None)] * 5
    assert [r["moved"] for r in rows] == [r["moved"] for r in first]


def test_load_and_summary(tmp_path):
    path = tmp_path / "r.jsonl"
    path.write_text(json.dumps({"output": "a", "status": "ok"}) + "\n\n")
    assert report.load(str(path)) == [{"output": "a", "status": "ok"}]
    assert report.load(str(tmp_path / "none.jsonl")) == []
    rows = [
        {"input": "a.ply", "status": "ok", "points": 10, "moved": 3, "displaced": 3, "seconds": 1.0, "attempts": 1},
        {"status": "failed", "points": None, "error": "x.ply: truncated", "seconds": 0.5},
        {"status": "skipped", "points": 5, "moved": 1, "seconds": 0.0},
    ]
    header, table, after = report.summary_lines(rows, 2.0, "out/report.jsonl")
    assert header == ["status", "files", "points", "moved", "seconds"]
    assert [r[0] for r in table] == ["ok", "failed", "skipped", "total"]
    assert table[-1][:4] == ["total", "3", "15", "4"] and "2.00 wall" in table[-1][4]
    assert after == ["failed: x.ply: truncated", "report: out/report.jsonl"]
    # displaced apart from moved (a LAS file), a file run again, one an earlier run did
    rows[0].update(input="a.las", displaced=7, attempts=2)
    rows.append({"input": "b.ply", "status": "ok", "resumed": True, "points": 1000, "moved": 2, "seconds": 4.0})
    header, table, after = report.summary_lines(rows, 2.0, "out/report.jsonl")
    assert header == ["status", "files", "points", "moved", "displaced", "seconds"]
    assert table[0] == ["ok", "1", "10", "3", "7", "1.00"] and table[1] == ["resumed", "1", "1,000", "2", "2", "4.00"]
    assert [r[0] for r in table] == ["ok", "resumed", "failed", "skipped", "total"]
    assert table[-1][:5] == ["total", "4", "1,015", "6", "10"]
    assert table[-1][5] == "2.00 wall, 5e-06 Mpoints/s"  # this run's points only
    assert after == [
        "failed: x.ply: truncated",
        "run again after the worker running them died: a.las (2 attempts)",
        "report: out/report.jsonl",
    ]


def test_non_finite_values_are_written_as_null(tmp_path):
    r = report.Report(str(tmp_path / "r.jsonl"), 1)
    r.set(0, dict(report.new_row("a", "a", "h"), min_det=float("nan")))
    r.flush(force=True)
    assert json.loads((tmp_path / "r.jsonl").read_text())["min_det"] is None
