"""metadeform.batch.progress: the rich bar on a terminal, plain lines otherwise, nothing when quiet."""

from __future__ import annotations

import io
import re

from batch_files import POINT_SPEC

from metadeform import batch
from metadeform.batch.progress import Display, LineDisplay, RichDisplay, flight_text, make_display, shorten


class Terminal(io.StringIO):
    def isatty(self):
        return True


def rows():
    ok = {"input": "a.ply", "status": "ok", "points": 1000, "moved": 10, "nonfinite": 0, "seconds": 0.5}
    bad = {"input": "b.ply", "status": "failed", "error": "b.ply: truncated: points[3] missing", "seconds": 0.1}
    return [ok, bad]


def test_display_kind_follows_the_stream():
    assert isinstance(make_display(True, Terminal()), RichDisplay)
    assert isinstance(make_display(True, io.StringIO()), LineDisplay)
    assert type(make_display(False, Terminal())) is Display


def test_rich_bar_shows_files_rate_eta_and_files_in_flight():
    out = Terminal()
    d = RichDisplay(out)
    d.start(2, 0, "2 worker processes")
    d.begin(0, "a.ply")
    d.begin(1, "b.ply")
    d.progress.refresh()
    assert "in flight: a.ply, b.ply" in out.getvalue() and "0/2" in out.getvalue()
    ok, bad = rows()
    d.points(1000)
    d.end(0, ok)
    d.end(1, bad)
    d.stop([ok, bad], 1.0, "out/report.jsonl", interrupted=False)
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.getvalue())  # the terminal's colours
    assert "2/2" in text and "files" in text and "Mpoints/s" in text and "ETA" in text
    assert "failed b.ply: truncated: points[3] missing" in text  # brackets are text, not markup
    assert "status" in text and "total" in text and "report: out/report.jsonl" in text


def test_plain_lines():
    out = io.StringIO()
    d = LineDisplay(out)
    d.start(3, 1, "the pool")
    ok, bad = rows()
    d.end(0, dict(ok, resumed=True))  # counted in the first line
    d.points(1000)
    d.end(1, ok)
    d.end(2, bad)
    d.stop([ok, bad], 2.0, "r.jsonl", interrupted=True)
    lines = out.getvalue().splitlines()
    assert lines[0] == "batch: 3 files (1 done by an earlier run) on the pool"
    assert re.fullmatch(r"\[2/3\] ok a\.ply: 1,000 points, 10 moved, 0\.50 s; \S+ Mpoints/s, ETA 0:00:00", lines[1])
    assert re.fullmatch(r"\[3/3\] failed b\.ply: truncated: points\[3\] missing; \S+ Mpoints/s, ETA 0:00:00", lines[2])
    assert lines[3] == "interrupted: 2 of 3 files done, the files in flight abandoned"
    assert lines[4].split() == ["status", "files", "points", "moved", "seconds"]
    assert lines[-2:] == ["failed: b.ply: truncated: points[3] missing", "report: r.jsonl"]


def test_run_prints_progress_on_stdout(tmp_path, capsys, rng):
    import numpy as np

    np.save(tmp_path / "p.npy", rng.random((100, 3)))
    batch.run(POINT_SPEC, [tmp_path / "p.npy"], tmp_path / "out")
    out = capsys.readouterr().out
    assert out.startswith("batch: 1 file on 1 worker process\n[1/1] ok ")
    batch.run(POINT_SPEC, [tmp_path / "p.npy"], tmp_path / "out", progress=False)
    assert capsys.readouterr().out == ""


def test_plain_lines_name_displaced_points_reruns_and_skipped_files():
    out = io.StringIO()
    d = LineDisplay(out)
    d.start(2, 0, "the pool")
    d.end(
        0, {"input": "t.las", "status": "ok", "points": 100, "moved": 9, "displaced": 38, "attempts": 2, "seconds": 1}
    )
    d.end(1, {"input": "README.txt", "status": "skipped", "error": "README.txt: not a point cloud"})
    lines = out.getvalue().splitlines()
    assert lines[1].startswith(
        "[1/2] ok t.las: 100 points, 9 moved (38 displaced), 1.00 s, 2 attempts (run again after its worker died); "
    )
    assert lines[2] == "[2/2] skipped README.txt: not a point cloud"


def test_paths_are_shortened_in_the_middle():
    path = "/data/survey/2024/block_007/tiles/tile_00042.copc.laz"
    assert shorten(path, 100) == path
    short = shorten(path, 24)
    assert len(short) == 24 and short.startswith("/data/") and short.endswith("tile_00042.copc.laz"[-16:])
    names = [path.replace("42", f"{i:02d}") for i in range(5)]
    assert flight_text(names, 200).count(", ") == 2 and flight_text(names, 200).endswith(" +2")
    assert flight_text(names, 40) == f"in flight: {shorten(names[0], 26)} +4"
    assert flight_text(names, 20) == "5 in flight" and flight_text(names, 5) == "" and flight_text([], 80) == ""
    assert flight_text(["a.ply", "b.ply"], 80) == "in flight: a.ply, b.ply"


def test_rich_line_keeps_count_bar_and_eta_at_80_columns():
    """Long paths in flight at 80 columns: the count, the bar and the ETA stay whole; the paths give way."""
    from rich.console import Console

    for width in (80, 120):
        console = Console(width=width, record=True, force_terminal=True, file=io.StringIO())
        d = RichDisplay(io.StringIO(), console=console)
        d.start(1234, 0, "4 worker processes")
        for i in range(5):
            d.begin(i, f"/data/survey/2024/block_{i:03d}/tiles/a_rather_long_tile_name_{i:05d}.copc.laz")
        d.points(5_000_000)
        d.end(0, {"input": "x", "status": "ok", "points": 10})
        d.progress.refresh()
        d.progress.stop()
        text = console.export_text()
        line = "batch " + text.split("batch ")[-1].rstrip("\n")  # the last frame of the live line
        assert len(line) <= width, line
        m = re.fullmatch(r"batch (━+) +1/1234 files \S+ Mpoints/s ETA (-:--:--|\d+:\d\d:\d\d) ?(.*)", line)
        assert m is not None, line
        assert len(m.group(1)) >= 10
        flight = m.group(3)
        assert flight in ("4 in flight", "") or (flight.startswith("in flight: /data/") and "…" in flight), line
        if width == 120:
            assert flight.startswith("in flight: ") and flight.endswith(".copc.laz +3"), line
