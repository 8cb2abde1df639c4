"""The full-size fuzz run: ``python tests/fuzz/run.py --per-format 300``.

Prints the counts per format and class; with ``--notes FILE`` writes them as Markdown with, for
each bad class, the first mutants of each format (mutation, exit status, first stderr line, why);
with ``--repro DIR`` saves those mutants as files ``DIR/<format>/<n>-<class><ext>``, the specs
beside them, and every outcome in ``DIR/outcomes.jsonl``. ``--console K`` runs K mutants of each
format through the fork driver and the installed ``metadeform`` console script, one after the
other, and reports whether they gave the same class and status.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests/: fuzz, las_files, io_files

from fuzz import driver
from fuzz.seeds import FORMATS

SHOW = 5  # bad mutants listed per format and class


def counts(outcomes) -> dict:
    table: dict = {f: collections.Counter() for f in FORMATS}
    for o in outcomes:
        table[o.fmt][o.klass] += 1
        if o.klass == "refused" and o.input_ok:
            table[o.fmt]["valid_refused"] += 1
    return {f: c for f, c in table.items() if sum(c.values())}


def table_text(table: dict) -> str:
    cols = ["mutants", *driver.CLASSES, "valid_refused"]
    rows = [["format", *cols]]
    total = collections.Counter()
    for f, c in table.items():
        n = sum(c[k] for k in driver.CLASSES)
        rows.append([f, str(n), *(str(c[k]) for k in cols[1:])])
        total.update(c)
        total["mutants"] += n
    rows.append(["all", *(str(total[k]) for k in cols)])
    head = "| " + " | ".join(rows[0]) + " |\n|" + "---|" * len(rows[0]) + "\n"
    return head + "".join("| " + " | ".join(r) + " |\n" for r in rows[1:])


def git_state(root: Path) -> str:
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "log", "-1", "--format=%h %s"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head


def save_repro(repro: Path, harness, outcomes) -> dict:
    """Bad mutants as files under ``repro/<format>/``; returns outcome id -> (file, command)."""
    where = {}
    for f in FORMATS:
        shutil.rmtree(repro / f, ignore_errors=True)
    index = collections.Counter()
    for o in outcomes:
        index[o.fmt] += 1
        data = o.extra.get("data")
        if o.klass not in driver.BAD or data is None:
            continue
        d = repro / o.fmt
        d.mkdir(parents=True, exist_ok=True)
        spec = d / f"spec-{o.seed}.json"
        if not spec.exists():
            shutil.copy(harness.specs[o.seed], spec)
        name = f"{index[o.fmt]:03d}-{o.klass}{FORMATS[o.fmt]}"
        (d / name).write_bytes(data)
        converted = "--drop-attributes" in o.argv
        out_ext = (".ply" if o.fmt == "npz" else ".npz") if converted else FORMATS[o.fmt]
        cmd = f"metadeform deform {spec} {d / name} -o /tmp/fuzz-out{out_ext}" + (
            " --drop-attributes" if converted else ""
        )
        where[id(o)] = (str(d / name), cmd)
    return where


def notes_text(args, table, seed_outcomes, outcomes, pairs, where, seconds, state) -> str:
    now = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    out = [
        f"# Fuzz: latest run ({now})\n",
        f"`python tests/fuzz/run.py --per-format {args.per_format} --seed {args.seed}` at `{state}` "
        f"(working tree as it was): {len(outcomes)} mutants in {seconds / 60:.1f} min; each run "
        f"`metadeform deform SPEC MUTANT -o OUT` in a forked child, {driver.MEMORY >> 20} MB of memory "
        f"(RLIMIT_DATA above the child's start, resident set polled), {args.timeout:.0f} s timeout; every 4th "
        "mutant deformed into .npz (.ply from .npz) with --drop-attributes (the whole-file read).\n",
        "Classes: faithful = exit 0, input whole by the independent checks and output whole with the input's counts; "
        "refused = exit 2, one `metadeform: error:` line, nothing left; corrupt_passed = exit 0 with a broken input "
        "or output; bad_refusal = exit 2 with other stderr or a file left; crash = signal or other exit; hang; "
        "oom = over the limit or refused as out of memory; internal = exit 70. valid_refused (information, not a "
        "failure): refused although the independent checks find the input whole — an over-strict reader, or a "
        "check of ours that is too lenient (an npy of shape (n, 2) is whole but not points, ...).\n",
        "## Counts\n",
        table_text(table),
    ]
    bad_seeds = [o for o in seed_outcomes if o.klass != "faithful"]
    good = len(seed_outcomes) - len(bad_seeds)
    out.append(f"\nSeeds (each deformed to its own format and converted): {good} of {len(seed_outcomes)} faithful.\n")
    for o in bad_seeds:
        out.append(f"- SEED {o.fmt} {o.seed}: {o.klass}: {o.why}; {o.first_line()}\n")
    if pairs:
        same = [(a, b) for a, b in pairs if (a.klass, a.status, a.signal) == (b.klass, b.status, b.signal)]
        out.append(
            f"\nConsole script check: {len(same)} of {len(pairs)} sampled mutants gave the same class and status "
            "through `.venv/bin/metadeform` (a new process each) as through the fork driver.\n"
        )
        for a, b in pairs:
            if (a, b) not in same:
                fork = f"fork {a.klass} (exit {a.status}, signal {a.signal})"
                console = f"console {b.klass} (exit {b.status}, signal {b.signal})"
                out.append(f"- {a.fmt} {a.desc}: {fork}, {console}: {b.first_line()[:160]}\n")
    out.append("\n## Bad outcomes by format (first few of each class; reproducers under the path shown)\n")
    by = collections.defaultdict(lambda: collections.defaultdict(list))
    for o in outcomes:
        if o.klass in driver.BAD:
            by[o.fmt][o.klass].append(o)
    if not by:
        out.append("\nNone.\n")
    for fmt in FORMATS:
        if fmt not in by:
            continue
        out.append(f"\n### {fmt}\n")
        for klass in driver.BAD:
            items = by[fmt].get(klass, [])
            if not items:
                continue
            out.append(f"\n{klass}: {len(items)}\n\n")
            for o in items[:SHOW]:
                _file, cmd = where.get(id(o), ("", ""))
                status = f"signal {o.signal}" if o.signal else f"exit {o.status}"
                line = o.first_line().replace("`", "'")[:200]
                out.append(
                    f"- `{o.seed}`: {o.desc} — {status}; {o.why}" + (f"; stderr: `{line}`" if line else "") + "\n"
                )
                if cmd:
                    out.append(f"  `{cmd}`\n")
    vr = collections.defaultdict(list)
    for o in outcomes:
        if o.klass == "refused" and o.input_ok:
            vr[o.fmt].append(o)
    if vr:
        out.append("\n## Refused although whole by the independent checks (information)\n")
        for fmt, items in vr.items():
            out.append(f"\n{fmt}: {len(items)}\n\n")
            for o in items[:3]:
                out.append(f"- `{o.seed}`: {o.desc} — `{o.first_line()[:200]}`\n")
    return "".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-format", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--formats", default=",".join(FORMATS), help="comma-separated (default: all)")
    ap.add_argument("--timeout", type=float, default=driver.TIMEOUT)
    ap.add_argument("--console", type=int, default=3, help="mutants per format run again through the console script")
    ap.add_argument("--notes", help="write the findings as Markdown to this file")
    ap.add_argument("--repro", help="save the bad mutants under this folder")
    args = ap.parse_args(argv)
    formats = [f for f in args.formats.split(",") if f]
    unknown = set(formats) - set(FORMATS)
    if unknown:
        ap.error(f"unknown formats {sorted(unknown)}; known: {', '.join(FORMATS)}")
    t0 = time.monotonic()

    def progress(k, total, o):
        if o.klass in driver.BAD:
            print(f"[{k}/{total}] {o.fmt} {o.klass}: {o.desc[:80]} | {o.why[:80]} | {o.first_line()[:100]}", flush=True)
        elif k % 100 == 0:
            print(f"[{k}/{total}] {time.monotonic() - t0:.0f} s", flush=True)

    seeds = driver.make_seeds(args.seed)
    pairs = driver.console_check(seeds, formats, args.per_format, args.console, args.seed, args.timeout)
    seed_outcomes, outcomes, harness = driver.campaign(
        seeds, formats, args.per_format, args.seed, progress, timeout=args.timeout
    )
    try:
        seconds = time.monotonic() - t0
        table = counts(outcomes)
        print(table_text(table))
        where = {}
        if args.repro:
            repro = Path(args.repro)
            repro.mkdir(parents=True, exist_ok=True)
            where = save_repro(repro, harness, outcomes)
            with open(repro / "outcomes.jsonl", "w") as f:
                for o in outcomes:
                    d = {k: v for k, v in o.__dict__.items() if k != "extra"}
                    d["repro"] = where.get(id(o), ("", ""))[0]
                    f.write(json.dumps(d) + "\n")
        if args.notes:
            state = git_state(Path(__file__).resolve().parents[2])
            text = notes_text(args, table, seed_outcomes, outcomes, pairs, where, seconds, state)
            tmp = args.notes + ".tmp"
            with open(tmp, "w") as f:
                f.write(text)
            os.replace(tmp, args.notes)
        bad = sum(o.klass in driver.BAD for o in outcomes) + sum(o.klass != "faithful" for o in seed_outcomes)
        print(f"{len(outcomes)} mutants in {seconds:.0f} s; {bad} bad outcomes")
        return 1 if bad else 0
    finally:
        harness.close()


if __name__ == "__main__":
    sys.exit(main())
