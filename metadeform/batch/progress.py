"""Progress of a batch: a live bar on a terminal, plain lines otherwise, or nothing.

* On a terminal (rich): one line with the files done and their total, a bar, the points per
  second, the estimated time left and the files in flight; failed files are printed above it as
  they fail, and a summary table ends the run. The line fits the terminal: the bar narrows to
  what the count, rate and ETA leave (down to 10 cells), and the files in flight get the rest,
  their paths shortened in the middle, fewer of them, or only their number.
* When stdout is not a terminal (CI logs, a pipe): one line per file as it ends, with the points
  per second and the time left so far
  (``[ 3/10] ok scans/t3.ply: 1,000,000 points, 52,311 moved, 0.61 s; 2.6 Mpoints/s, ETA 0:00:04``),
  then the summary as text.
* ``progress=False`` (``--quiet``): nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any, TextIO

from ..errors import require
from .cache import Baked
from .report import summary_lines

__all__ = ["Display", "LineDisplay", "RichDisplay", "flight_text", "make_display", "shorten"]


def _row_text(row: dict[str, Any]) -> str:
    status = row.get("status")
    if status == "failed":
        return f"failed {row.get('error') or row.get('input')}"
    if status == "skipped":
        return f"skipped {row.get('error') or row.get('input')}"
    if row.get("resumed"):
        return f"resumed {row.get('input')} (done by an earlier run, output unchanged)"
    moved = int(row.get("moved") or 0)
    displaced = row.get("displaced")
    shy = f" ({int(displaced):,} displaced)" if displaced is not None and int(displaced) != moved else ""
    extra = f", {row['nonfinite']:,} not finite" if row.get("nonfinite") else ""
    folds = f", min det J {row['min_det']:.3g}, {row['folded']:,} folded" if row.get("min_det") is not None else ""
    tries = int(row.get("attempts") or 1)
    again = f", {tries} attempts (run again after its worker died)" if tries > 1 else ""
    return (
        f"ok {row.get('input')}: {int(row.get('points') or 0):,} points, {moved:,} moved{shy}"
        f"{extra}{folds}, {float(row.get('seconds') or 0):.2f} s{again}"
    )


def shorten(text: str, width: int) -> str:
    """``text`` in at most ``width`` characters: cut in the middle (``…``), keeping more of its end
    (a path's file name) than of its start."""
    if len(text) <= width:
        return text
    if width <= 1:
        return "…"[:width]
    head = (width - 1) // 3
    tail = width - 1 - head
    return text[:head] + "…" + (text[-tail:] if tail else "")


def flight_text(names: Sequence[str], width: int, most: int = 3) -> str:
    """The files in flight in at most ``width`` characters: up to ``most`` names, each shortened in
    the middle to no less than 20 characters, then fewer names, then only how many there are."""
    n = len(names)
    if not n:
        return ""
    for k in range(min(most, n), 0, -1):
        more = f" +{n - k}" if n > k else ""
        room = width - len("in flight: ") - len(more) - 2 * (k - 1)
        each = room // k
        if each >= min(20, max(len(x) for x in names[:k])):
            shown = [shorten(x, each) for x in names[:k]]
            return "in flight: " + ", ".join(shown) + more
    count = f"{n} in flight"
    return count if len(count) <= width else ""


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _baked_text(b: Baked) -> str:
    what = "grid reused" if b.cached else f"baked in {b.seconds:.2f} s"
    return f"constraints[{b.index}] ({b.kind}): {what}, voxel {b.voxel_size:.4g}, band {b.band:g} voxels: {b.path}"


class Display:
    """No display (``progress=False``); the base of the others."""

    def baked(self, b: Baked) -> None:
        """A constraint was baked (or its grid found in the cache)."""

    def start(self, total: int, skipped: int, where: str) -> None:
        """The batch starts: ``total`` files, ``skipped`` of them done by an earlier run."""

    def begin(self, index: int, name: str) -> None:
        """Work on a file started."""

    def points(self, n: int) -> None:
        """``n`` more points done (a file, or a piece of a split file), before its :meth:`end`."""

    def end(self, index: int, row: dict[str, Any]) -> None:
        """A file ended (ok, failed or skipped)."""

    def tick(self) -> None:
        """Called a few times a second while the batch runs."""

    def stop(self, rows: Sequence[dict[str, Any]], wall: float, report_path: str, interrupted: bool) -> None:
        """The batch ended (or was interrupted): the summary."""


class LineDisplay(Display):
    """Plain lines on ``out`` (stdout when it is not a terminal)."""

    def __init__(self, out: TextIO):
        self.out = out
        self.total = 0
        self.done = 0
        self.ran = 0  # files deformed (or failed) in this run: not resumed, not skipped
        self.points_done = 0
        self.t0 = time.monotonic()

    def _print(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def baked(self, b: Baked) -> None:
        self._print(_baked_text(b))

    def start(self, total: int, skipped: int, where: str) -> None:
        self.total = total
        more = f" ({skipped} done by an earlier run)" if skipped else ""
        self._print(f"batch: {total} file{'s' if total != 1 else ''}{more} on {where}")
        self.t0 = time.monotonic()

    def points(self, n: int) -> None:
        self.points_done += n

    def end(self, index: int, row: dict[str, Any]) -> None:
        self.done += 1
        if row.get("resumed"):  # counted in the first line
            return
        w = len(str(self.total))
        if row.get("status") == "skipped":  # left alone (not a point cloud): no time of its own
            self._print(f"[{self.done:>{w}}/{self.total}] {_row_text(row)}")
            return
        self.ran += 1
        dt = time.monotonic() - self.t0
        left = self.total - self.done
        rate = f"{self.points_done / dt / 1e6:.3g} Mpoints/s, " if dt > 0 and self.points_done else ""
        self._print(f"[{self.done:>{w}}/{self.total}] {_row_text(row)}; {rate}ETA {_clock(dt / self.ran * left)}")

    def stop(self, rows: Sequence[dict[str, Any]], wall: float, report_path: str, interrupted: bool) -> None:
        header, table, after = summary_lines(rows, wall, report_path)
        if interrupted:
            self._print(f"interrupted: {len(rows)} of {self.total} files done, the files in flight abandoned")
        widths = [max(len(r[i]) for r in [header, *table]) for i in range(len(header))]
        for r in [header, *table]:
            self._print("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip())
        for line in after:
            self._print(line)


class RichDisplay(Display):
    """A live rich bar on a terminal (``out``, or ``console`` where given: its width is the line's)."""

    #: The bar's width: at most, and at least (the files in flight give way first).
    BAR, MIN_BAR = 40, 10

    def __init__(self, out: TextIO, console: Any = None):
        require("rich", "metadeform batch's progress bar", "pip install 'metadeform[batch]'")
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
        from rich.table import Column

        self.console = console if console is not None else Console(file=out)
        self.bar = BarColumn(bar_width=self.BAR)
        self.progress = Progress(
            TextColumn("[bold]batch", table_column=Column(no_wrap=True)),
            self.bar,
            MofNCompleteColumn(table_column=Column(no_wrap=True)),
            TextColumn("files", table_column=Column(no_wrap=True)),
            TextColumn("{task.fields[rate]}", markup=False, table_column=Column(no_wrap=True)),
            TextColumn("ETA", table_column=Column(no_wrap=True)),
            TimeRemainingColumn(table_column=Column(no_wrap=True)),
            TextColumn("{task.fields[flight]}", markup=False, table_column=Column(no_wrap=True, overflow="ellipsis")),
            console=self.console,
            transient=False,
        )
        self.task: Any = None
        self.flight: dict[int, str] = {}
        self.points_done = 0
        self.t0 = time.monotonic()
        self.total = 0

    def baked(self, b: Baked) -> None:
        self.console.print(_baked_text(b), highlight=False, markup=False)

    def start(self, total: int, skipped: int, where: str) -> None:
        self.total = total
        more = f" ({skipped} done by an earlier run)" if skipped else ""
        self.console.print(
            f"batch: {total} file{'s' if total != 1 else ''}{more} on {where}", highlight=False, markup=False
        )
        self.t0 = time.monotonic()
        self.task = self.progress.add_task("batch", total=total, rate="", flight="")
        self.progress.start()

    def _update(self, advance: int = 0) -> None:
        dt = time.monotonic() - self.t0
        rate = f"{self.points_done / dt / 1e6:.3g} Mpoints/s" if dt > 0 and self.points_done else ""
        # the line's cells besides the bar and the files in flight: "batch", "done/total", "files",
        # the rate, "ETA", the time left (7 cells, 8 from 10 hours) and one between each two of the
        # 8 columns
        fixed = 5 + (2 * len(str(self.total)) + 1) + 5 + len(rate) + 3 + 8 + 7
        room = max(0, self.console.width - fixed)
        flight = flight_text(list(self.flight.values()), room - max(self.MIN_BAR, min(self.BAR, room // 4)))
        self.bar.bar_width = max(self.MIN_BAR, min(self.BAR, room - len(flight)))
        self.progress.update(self.task, advance=advance, rate=rate, flight=flight)

    def begin(self, index: int, name: str) -> None:
        self.flight[index] = name
        self._update()

    def points(self, n: int) -> None:
        self.points_done += n

    def end(self, index: int, row: dict[str, Any]) -> None:
        self.flight.pop(index, None)
        if row.get("status") == "failed":
            from rich.text import Text

            self.console.print(Text.assemble(("failed ", "red"), str(row.get("error") or row.get("input"))))
        if self.task is not None:
            self._update(advance=1)

    def tick(self) -> None:
        if self.task is not None:
            self._update()

    def stop(self, rows: Sequence[dict[str, Any]], wall: float, report_path: str, interrupted: bool) -> None:
        from rich.table import Table

        self.progress.stop()
        if interrupted:
            self.console.print(
                f"[yellow]interrupted[/yellow]: {len(rows)} of {self.total} files done, the files in flight abandoned"
            )
        header, table, after = summary_lines(rows, wall, report_path)
        t = Table(*header)
        for col in t.columns[1:]:
            col.justify = "right"
        for r in table:
            t.add_row(*r)
        self.console.print(t)
        for line in after:
            self.console.print(line, highlight=False, markup=False)


def make_display(progress: bool, out: TextIO | None = None) -> Display:
    """The display for ``progress`` on ``out`` (stdout): a rich bar on a terminal, lines otherwise."""
    if not progress:
        return Display()
    stream = out or sys.stdout
    isatty = getattr(stream, "isatty", None)
    return RichDisplay(stream) if isatty is not None and isatty() else LineDisplay(stream)
