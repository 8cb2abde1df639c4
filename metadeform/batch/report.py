"""The batch report ``OUTDIR/report.jsonl``, resuming from it, and the summary table.

One JSON object per line and per input file, in the order of the inputs, with the keys of
:data:`KEYS`:

=================  ============================================================================
``input``          the input, as named (given, or found in a folder or by a pattern)
``output``         the output's path relative to OUTDIR (``/`` separators)
``status``         ``"ok"``, ``"failed"`` or ``"skipped"`` (a file the batch does not deform)
``resumed``        true for the line of a file an earlier run finished, carried over by
                   ``--resume`` with that run's figures (else false)
``points``         points (vertices) in the file
``moved``          finite points whose stored coordinates changed (a LAS/LAZ file's scaled
                   integers; float coordinates' stored values)
``displaced``      finite points given a non-zero displacement, before it is stored: more than
                   ``moved`` where displacements are below the coordinates' step (LAS scale)
``nonfinite``      points with a NaN or infinite coordinate (passed through unchanged)
``min_det``        smallest det J over the points (with ``check``; else null)
``folded``         points where det J <= 0 (with ``check``; else null)
``dropped``        what a conversion dropped (with ``drop_attributes``)
``crs``            the CRS of the file's coordinates and where it comes from, and the spec's
                   where they were transformed into it (:func:`metadeform.crs.coordinates`);
                   null when neither has one
``seconds``        time spent on the file (wall clock, seconds; the earlier run's when resumed)
``attempts``       times the file's task ran: more than 1 where the worker process (local or
                   Dask) running it died and it was run again; for a split file, 1 plus the
                   reruns of its pieces
``error``          the one-line reason of a failure (else null)
``input_sha256``   sha256 of the input's bytes (hex)
``output_sha256``  sha256 of the output's bytes (hex; null unless ok)
``spec_sha256``    sha256 of the spec as the workers ran it and of the options that change
                   outputs (see :func:`metadeform.batch.cache.spec_sha256`)
=================  ============================================================================

Counts of a failed file are null. The report is rewritten whole, atomically (a temporary file
and a rename), at most once a second while the batch runs and when it ends or is interrupted, so
it always lists the files finished so far and never a partial line.

``--resume`` skips a file when the previous report has a line for its output with status ``ok``,
the same ``spec_sha256``, an ``input_sha256`` equal to the input's current hash and an
``output_sha256`` equal to the output's (the output exists and is unchanged); that line is kept,
its figures (points, moved, seconds, attempts, ...) those of the run that made the output, with
``resumed`` true. Every other file is done again.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from ..errors import InputError
from . import storage
from .inputs import Item

__all__ = ["KEYS", "KINDS", "REPORT_NAME", "new_row", "Report", "load", "resumable", "summary_lines", "totals"]

#: Keys of every report line, in order.
KEYS = (
    "input",
    "output",
    "status",
    "resumed",
    "points",
    "moved",
    "displaced",
    "nonfinite",
    "min_det",
    "folded",
    "dropped",
    "crs",
    "seconds",
    "attempts",
    "error",
    "input_sha256",
    "output_sha256",
    "spec_sha256",
)

#: The report's file name in OUTDIR.
REPORT_NAME = "report.jsonl"


def new_row(source: str, rel: str, spec_sha256: str) -> dict[str, Any]:
    """A report line with every key, nothing done yet (status ``failed``, counts null, one attempt)."""
    row: dict[str, Any] = dict.fromkeys(KEYS)
    row.update(
        input=source,
        output=rel,
        status="failed",
        resumed=False,
        dropped=[],
        seconds=0.0,
        attempts=1,
        spec_sha256=spec_sha256,
    )
    return row


def _value(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _line(row: dict[str, Any]) -> str:
    return json.dumps({k: _value(row.get(k)) for k in KEYS}, allow_nan=False) + "\n"


class Report:
    """The rows of a running batch and their file.

    Parameters
    ----------
    path : str
        ``OUTDIR/report.jsonl`` (a path or a URL).
    n : int
        Number of input files; rows are kept in input order.
    interval : float
        Least seconds between two rewrites while the batch runs; a rewrite that takes long (a big
        report) makes the next wait 20 times as long, so rewriting costs at most 5% of the time.
    """

    def __init__(self, path: str, n: int, interval: float = 1.0):
        self.path = path
        self.rows: list[dict[str, Any] | None] = [None] * n
        self._lines: list[str | None] = [None] * n
        self.interval = interval
        self._wait = interval
        self._dirty = False
        self._last = 0.0

    def set(self, index: int, row: dict[str, Any]) -> None:
        """Record the line of input ``index`` (written by the next :meth:`flush`)."""
        self.rows[index] = row
        self._lines[index] = _line(row)
        self._dirty = True

    def flush(self, force: bool = False) -> None:
        """Rewrite the file if rows changed and the wait has passed (always with ``force``)."""
        now = time.monotonic()
        if not (force or (self._dirty and now - self._last >= self._wait)):
            return
        data = "".join(line for line in self._lines if line is not None).encode("utf-8")
        storage.write_bytes(self.path, data)
        done = time.monotonic()
        self._wait = max(self.interval, 20.0 * (done - now))
        self._dirty = False
        self._last = done

    def done(self) -> list[dict[str, Any]]:
        """The rows recorded so far, in input order."""
        return [r for r in self.rows if r is not None]


def load(path: str) -> list[dict[str, Any]]:
    """The lines of an existing report (none when there is no report).

    Raises
    ------
    InputError
        A line that is not a JSON object (the message names the line).
    """
    data = storage.read_bytes(path)
    if data is None:
        return []
    rows = []
    for n, text in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        if not text.strip():
            continue
        try:
            row = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: line {n}: not JSON ({exc.msg}); run without resume to start over") from None
        if not isinstance(row, dict):
            raise InputError(f"{path}: line {n}: not a JSON object; run without resume to start over")
        rows.append(row)
    return rows


def resumable(
    previous: Sequence[dict[str, Any]],
    items: Sequence[Item],
    spec_sha256: str,
    threads: int = 4,
    hash_file: Callable[[str], str] = storage.sha256,
) -> dict[int, dict[str, Any]]:
    """The files an earlier run finished, and that need not be done again.

    Parameters
    ----------
    previous : sequence of dict
        The lines of the earlier report (:func:`load`).
    items : sequence of Item
        This batch's files.
    spec_sha256 : str
        This batch's spec hash.
    threads : int
        Files hashed at the same time.
    hash_file : callable
        ``hash_file(path) -> hex sha256``.

    Returns
    -------
    dict
        Input index -> its earlier line, with ``resumed`` true and ``input`` as this batch
        names it (keys the earlier report lacks are null).
    """
    # ("skipped" with an output hash: a line carried over by a version that rewrote them so)
    by_rel = {r.get("output"): r for r in previous if r.get("status") in ("ok", "skipped")}
    candidates = [
        (i, it, by_rel[it.rel])
        for i, it in enumerate(items)
        if it.rel in by_rel
        and by_rel[it.rel].get("spec_sha256") == spec_sha256
        and by_rel[it.rel].get("output_sha256")
        and by_rel[it.rel].get("input_sha256")
    ]

    def check(c: tuple[int, Item, dict[str, Any]]) -> bool:
        _, it, row = c
        try:
            return (
                storage.exists(it.output)
                and hash_file(it.output) == row["output_sha256"]
                and hash_file(it.path) == row["input_sha256"]
            )
        except Exception:  # unreadable now: done again
            return False

    with ThreadPoolExecutor(max(1, threads)) as pool:
        ok = list(pool.map(check, candidates))
    out = {}
    for (i, it, row), good in zip(candidates, ok):
        if good:
            keep = {k: row.get(k) for k in KEYS}
            keep.update(input=it.source, status="ok", resumed=True, error=None)
            out[i] = keep
    return out


#: The kinds of lines of the summary: this run's ``ok``, the earlier run's (``resumed``), ...
KINDS = ("ok", "resumed", "failed", "skipped")


def _kind(row: dict[str, Any]) -> str:
    return "resumed" if row.get("resumed") and row.get("status") == "ok" else str(row.get("status"))


def _displaced(row: dict[str, Any]) -> int:
    d = row.get("displaced")
    return int(d if d is not None else row.get("moved") or 0)


def totals(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per kind of line (:data:`KINDS`: ``ok`` for the files done by this run, ``resumed`` for
    those an earlier run did, ``failed``, ``skipped``) and ``total``: files, points, moved,
    displaced (``moved`` where a line has none), seconds."""
    out: dict[str, dict[str, float]] = {}
    for kind in (*KINDS, "total"):
        sel = [r for r in rows if kind == "total" or _kind(r) == kind]
        out[kind] = {
            "files": len(sel),
            "points": sum(int(r.get("points") or 0) for r in sel),
            "moved": sum(int(r.get("moved") or 0) for r in sel),
            "displaced": sum(_displaced(r) for r in sel),
            "seconds": sum(float(r.get("seconds") or 0.0) for r in sel),
        }
    return out


def summary_lines(
    rows: Sequence[dict[str, Any]], wall: float, report_path: str, max_failures: int = 20
) -> tuple[list[str], list[list[str]], list[str]]:
    """The summary table of a batch: (header, table rows, lines after the table).

    The table has one row per kind of line (:func:`totals`; ``ok`` always, the others where there
    are some) and a total: files, points, moved points, displaced points (a column only where they
    differ from the moved ones somewhere), the seconds spent on the files (summed over the workers;
    a resumed file's are the earlier run's) and, for the total, the wall time and the points per
    second of this run. The lines after it list the failed files with their reasons (at most
    ``max_failures``), the files run again after a worker died, and the report's path.
    """
    t = totals(rows)
    shy = any(s["displaced"] != s["moved"] for s in t.values())

    def counts(s: dict[str, float]) -> list[str]:
        return [f"{s['files']:,}", f"{s['points']:,}", f"{s['moved']:,}"] + ([f"{s['displaced']:,}"] if shy else [])

    header = ["status", "files", "points", "moved", *(["displaced"] if shy else []), "seconds"]
    table = []
    for kind in KINDS:
        if t[kind]["files"] or kind == "ok":
            table.append([kind, *counts(t[kind]), f"{t[kind]['seconds']:.2f}"])
    rate = t["ok"]["points"] / wall if wall > 0 else 0.0
    table.append(["total", *counts(t["total"]), f"{wall:.2f} wall, {rate / 1e6:.3g} Mpoints/s"])
    after = []
    failed = [r for r in rows if r.get("status") == "failed"]
    for r in failed[:max_failures]:
        after.append(f"failed: {r.get('error') or r.get('input')}")
    if len(failed) > max_failures:
        after.append(f"... and {len(failed) - max_failures} more failed files (see the report)")
    skipped = [r for r in rows if r.get("status") == "skipped" and r.get("error")]
    for r in skipped[:max_failures]:  # files the batch left alone, and why (not a point cloud)
        after.append(f"skipped: {r['error']}")
    if len(skipped) > max_failures:
        after.append(f"... and {len(skipped) - max_failures} more skipped files (see the report)")
    rerun = [r for r in rows if not r.get("resumed") and int(r.get("attempts") or 1) > 1]
    if rerun:
        names = ", ".join(f"{r.get('input')} ({r.get('attempts')} attempts)" for r in rerun[:max_failures])
        more = f" and {len(rerun) - max_failures} more" if len(rerun) > max_failures else ""
        after.append(f"run again after the worker running them died: {names}{more}")
    after.append(f"report: {report_path}")
    return header, table, after
