"""Run mutants through ``metadeform deform`` and classify what happened.

The driver imports metadeform (and the libraries its readers use) once; each mutant is run by a
forked child that redirects its stdout and stderr to files, sets a memory limit and calls
:func:`metadeform.cli.main`, then leaves by ``os._exit`` with its status. The parent waits on the
child's pidfd with a timeout and polls its resident set: above :data:`MEMORY` it is killed (oom),
past the timeout it is killed (hang). The memory limit is ``RLIMIT_DATA`` at the child's data size
plus :data:`MEMORY`: ``RLIMIT_AS`` counts the address space that the imports reserve (half a GB
before the first point), thread arenas included, so it is not the memory a run uses.

Nothing in the parent may start a thread pool that a forked child would inherit without its
threads (TBB in the core, rayon in lazrs): seeds are written, and files judged, in children too
(:func:`in_child`).

Every outcome is one of :data:`CLASSES`:

* ``faithful``: exit 0, the input is whole by the independent checks (:mod:`fuzz.strict`), the
  output reads back whole and declares the input's counts (points, and faces, facets, elements);
* ``refused``: exit 2, exactly one stderr line ``metadeform: error: ...``, no output, no file
  left in the output's folder;
* ``corrupt_passed``: exit 0 where the input is not whole, or the output is not, or its counts
  are not the input's (or a temporary file was left);
* ``bad_refusal``: exit 2 with more or other stderr lines than one error line, or a file left;
* ``crash``: a signal, or an exit status other than 0, 2, 70 and 128 + n (an uncaught exception);
* ``hang``: killed at the timeout; ``oom``: killed above :data:`MEMORY` of resident memory, or
  refused as out of memory (it tried to allocate more than the limit), or an allocator's abort;
* ``internal``: exit 70 (``metadeform: internal error``).
"""

from __future__ import annotations

import contextlib
import faulthandler
import json
import os
import pickle
import resource
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass, field
from typing import Any

from . import strict
from .mutants import Mutant
from .seeds import FORMATS, KIND, Seed

CLASSES = ("faithful", "refused", "corrupt_passed", "bad_refusal", "crash", "hang", "oom", "internal")
BAD = CLASSES[2:]
MEMORY = 1 << 30  # bytes a run may use
TIMEOUT = 20.0  # seconds a run may take
CHECK_TIMEOUT = 15.0  # seconds a judge may take (laspy's CopcReader loops on some hierarchies)


def preload() -> None:
    """Import what a deform imports, so that a forked child starts warm (no thread is started)."""
    import laspy  # noqa: F401
    import lazrs  # noqa: F401
    import pye57  # noqa: F401
    import pypcd4  # noqa: F401
    import trimesh  # noqa: F401

    import metadeform.cli
    import metadeform.crs
    import metadeform.deformer
    import metadeform.io
    import metadeform.process  # noqa: F401

    for name in ("las", "pcd", "e57", "mesh", "npz", "_ply_stream", "_whole"):
        __import__(f"metadeform.io.{name}")
    try:
        import copclib  # noqa: F401
        import pyproj  # noqa: F401
    except ImportError:  # pragma: no cover - the scans extra is what the seeds need anyway
        pass


def _vm(field_name: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field_name + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _rss(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _limit_memory() -> None:
    data = _vm("VmData") + MEMORY
    resource.setrlimit(resource.RLIMIT_DATA, (data, data))


@dataclass
class Raw:
    """What a child did: its status, stderr, peak memory, time, and why it was killed."""

    status: int | None  # exit status; None when killed by a signal
    signal: int | None
    stderr: str
    rss: int  # peak resident bytes (wait4's ru_maxrss)
    seconds: float
    killed: str | None = None  # "hang" or "oom" when the parent killed it


def _wait(pid: int, timeout: float, memory: int | None = MEMORY) -> tuple[int, int, str | None]:
    """Wait for child ``pid``: (wait status, ru_maxrss bytes, why killed)."""
    fd = os.pidfd_open(pid)
    killed = None
    deadline = time.monotonic() + timeout
    try:
        poll = select.poll()
        poll.register(fd, select.POLLIN)
        while not poll.poll(20):
            if memory is not None and _rss(pid) > memory:
                killed = "oom"
            elif time.monotonic() > deadline:
                killed = "hang"
            if killed:
                try:
                    os.killpg(pid, signal.SIGKILL)
                except OSError:
                    os.kill(pid, signal.SIGKILL)
                break
        _, status, usage = os.wait4(pid, 0)
    finally:
        os.close(fd)
    return status, usage.ru_maxrss * 1024, killed


def run_cli(argv: list[str], workdir: str, timeout: float = TIMEOUT) -> Raw:
    """``metadeform.cli.main(argv)`` in a forked child under the limits."""
    err_path, out_path = os.path.join(workdir, "stderr"), os.path.join(workdir, "stdout")
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 1
        try:
            os.setpgid(0, 0)
            if faulthandler.is_enabled():  # pytest's; the console script has none
                faulthandler.disable()
            _limit_memory()
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            for fd, path in ((1, out_path), (2, err_path)):
                h = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
                os.dup2(h, fd)
                os.close(h)
            # sys.stdout/stderr on the new descriptors (under pytest they write to its capture files)
            sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
            sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
            import metadeform.cli

            code = metadeform.cli.main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # what the console script would print before exit status 1
            traceback.print_exc()
            code = 1
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code if isinstance(code, int) else 1)
    status, rss, killed = _wait(pid, timeout)
    seconds = time.monotonic() - t0
    with open(err_path, errors="replace") as f:
        err = f.read()
    if os.WIFSIGNALED(status):
        return Raw(None, os.WTERMSIG(status), err, rss, seconds, killed)
    return Raw(os.WEXITSTATUS(status), None, err, rss, seconds, killed)


def run_console(argv: list[str], timeout: float = TIMEOUT) -> Raw:
    """The same through the installed console script ``metadeform`` in a new process."""
    exe = os.path.join(os.path.dirname(sys.executable), "metadeform")
    t0 = time.monotonic()

    def limits():
        data = 2 * MEMORY  # a fresh interpreter's data plus the allowance (the RSS poll is exact)
        resource.setrlimit(resource.RLIMIT_DATA, (data, data))
        os.setpgid(0, 0)

    with tempfile.TemporaryFile() as err:
        p = subprocess.Popen(
            [exe, *argv], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err, preexec_fn=limits
        )
        status, rss, killed = _wait(p.pid, timeout)
        p.returncode = 0  # reaped by _wait
        err.seek(0)
        text = err.read().decode(errors="replace")
    seconds = time.monotonic() - t0
    if os.WIFSIGNALED(status):
        return Raw(None, os.WTERMSIG(status), text, rss, seconds, killed)
    return Raw(os.WEXITSTATUS(status), None, text, rss, seconds, killed)


def in_child(fn, *args, timeout: float = CHECK_TIMEOUT) -> Any:
    """``fn(*args)`` in a forked child (limited like a run), its result pickled back; raises
    ``ChildError`` when the child dies or does not answer in time."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            os.setpgid(0, 0)
            if faulthandler.is_enabled():
                faulthandler.disable()
            _limit_memory()
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)  # library chatter of a judged file is not ours to show
            payload = pickle.dumps(("ok", fn(*args)))
        except BaseException as exc:
            payload = pickle.dumps(("error", f"{type(exc).__name__}: {exc}"))
        with os.fdopen(w, "wb") as f:
            f.write(payload)
        os._exit(0)
    os.close(w)
    chunks = []
    deadline = time.monotonic() + timeout
    with os.fdopen(r, "rb") as f:
        while True:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([f], [], [], max(left, 0))
            if not ready:
                break
            b = os.read(f.fileno(), 1 << 20)
            if not b:
                break
            chunks.append(b)
    if time.monotonic() > deadline:
        with contextlib.suppress(OSError):
            os.killpg(pid, signal.SIGKILL)
    status, _, killed = _wait(pid, 5, memory=None)
    if not chunks:
        if os.WIFSIGNALED(status):
            raise ChildError(f"died of signal {os.WTERMSIG(status)}")
        raise ChildError("no answer" + (" in time" if killed or time.monotonic() > deadline else ""))
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "error":
        raise ChildError(value)
    return value


class ChildError(Exception):
    pass


#: Kinds judged in a child: their library readers are C++ or Rust (pye57, lazrs) that may abort on
#: a broken file, and lazrs' thread pool must not start in the driver. The others are judged in the
#: driver itself (a fork costs more than their checks): pure Python and numpy, with trimesh, pypcd4
#: and laspy's uncompressed reader called only on files whose strict parse passed.
FORKED_KINDS = {"laz", "copc", "e57"}


class _Late(Exception):
    pass


def _late(signum, frame):
    raise _Late()


def judge(kind: str, path: str) -> strict.Verdict:
    """:func:`fuzz.strict.check`; a reader that crashes, or takes over :data:`CHECK_TIMEOUT`, says no."""
    if kind in FORKED_KINDS:
        try:
            return in_child(strict.check, kind, path)
        except ChildError as exc:
            return strict.Verdict(False, f"the independent reader of {kind} failed: {exc}")
    previous = signal.signal(signal.SIGALRM, _late)
    signal.setitimer(signal.ITIMER_REAL, CHECK_TIMEOUT)
    try:
        return strict.check(kind, path)
    except _Late:
        return strict.Verdict(False, f"the independent check of {kind} took over {CHECK_TIMEOUT:.0f} s")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@dataclass
class Outcome:
    fmt: str
    seed: str
    family: str
    desc: str
    argv: list
    klass: str
    why: str
    status: int | None
    signal: int | None
    stderr: str
    rss_mb: float
    seconds: float
    input_ok: bool | None = None  # the independent verdict on the mutant, where it was asked
    input_why: str = ""
    extra: dict = field(default_factory=dict)

    def first_line(self) -> str:
        lines = self.stderr.strip().splitlines()
        return lines[0] if lines else ""

    def as_json(self) -> str:
        return json.dumps(asdict(self))


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip()]


def _oom_text(stderr: str) -> bool:
    s = stderr.lower()
    return (
        "out of memory" in s
        or "memory allocation of" in s
        or "cannot allocate memory" in s
        or "memoryerror" in s
        or "bad_alloc" in s
    )


def classify(raw: Raw, out_dir: str, output: str) -> tuple[str, str]:
    """The class of a run from its status and stderr (the files are judged by the caller for an
    exit 0): ``(class, why)``; an exit 0 gives ``("faithful", "")`` to be judged further."""
    lines = _error_lines(raw.stderr)
    left = sorted(set(os.listdir(out_dir)) - {os.path.basename(output)})
    if raw.killed == "hang":
        return "hang", f"killed after {raw.seconds:.0f} s"
    if raw.killed == "oom" or raw.rss > MEMORY:
        return "oom", f"resident memory {raw.rss / 2**20:.0f} MB"
    if raw.signal is not None:
        if _oom_text(raw.stderr):
            return "oom", f"signal {raw.signal} after an allocation failed"
        return "crash", f"signal {raw.signal} ({signal.Signals(raw.signal).name}), {len(lines)} stderr lines"
    if raw.status == 70:
        return "internal", "exit 70"
    if raw.status == 2:
        if _oom_text(raw.stderr):
            return "oom", "refused as out of memory (it tried to allocate past the limit)"
        if os.path.exists(output):
            return "bad_refusal", "exit 2 but the output exists"
        if left:
            return "bad_refusal", f"exit 2 but left {left}"
        if len(lines) != 1:
            return "bad_refusal", f"exit 2 with {len(lines)} stderr lines"
        if not lines[0].startswith("metadeform: error: "):
            return "bad_refusal", f"exit 2, stderr {lines[0][:80]!r}"
        return "refused", ""
    if raw.status == 0:
        if left:
            return "corrupt_passed", f"exit 0 but left {left}"
        if not os.path.exists(output):
            return "corrupt_passed", "exit 0 and no output"
        return "faithful", ""
    if raw.status is not None and raw.status > 128:
        return "crash", f"exit {raw.status} (a signal's status)"
    return "crash", f"exit {raw.status}" + (" with a traceback" if "Traceback" in raw.stderr else "")


def _same_counts(want: dict, got: dict, converted: bool) -> str:
    keys = ["points"] if converted else [k for k in want if k in got]
    for k in keys:
        if want.get(k) != got.get(k):
            return f"the output has {got.get(k)} {k}, the input declares {want.get(k)}"
    return ""


class Harness:
    """A working folder, the seeds' specs in it, and :meth:`run` for one mutant."""

    def __init__(self, seeds: list[Seed], judge_refusals: bool = True, timeout: float = TIMEOUT):
        self.root = tempfile.mkdtemp(prefix="metadeform-fuzz-")
        self.judge_refusals = judge_refusals  # judge the inputs of refusals too (valid_refused)
        self.timeout = timeout
        self.specs = {}
        os.makedirs(os.path.join(self.root, "in"), exist_ok=True)
        os.makedirs(os.path.join(self.root, "out"), exist_ok=True)
        for s in seeds:
            p = os.path.join(self.root, f"spec-{s.name}.json")
            with open(p, "w") as f:
                json.dump(s.spec, f, indent=1)
            self.specs[s.name] = p

    def close(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)

    def paths(self, m: Mutant, converted: bool) -> tuple[str, str]:
        src = os.path.join(self.root, "in", m.seed + FORMATS[m.fmt])
        ext = (".ply" if m.fmt == "npz" else ".npz") if converted else FORMATS[m.fmt]
        return src, os.path.join(self.root, "out", "out" + ext)

    def argv(self, m: Mutant, src: str, dst: str, converted: bool) -> list[str]:
        return ["deform", self.specs[m.seed], src, "-o", dst, "-q"] + (["--drop-attributes"] if converted else [])

    def run(self, m: Mutant, converted: bool = False, console: bool = False) -> Outcome:
        src, dst = self.paths(m, converted)
        out_dir = os.path.dirname(dst)
        for name in os.listdir(out_dir):
            os.unlink(os.path.join(out_dir, name))
        with open(src, "wb") as f:
            f.write(m.data)
        argv = self.argv(m, src, dst, converted)
        raw = run_console(argv, self.timeout) if console else run_cli(argv, self.root, self.timeout)
        klass, why = classify(raw, out_dir, dst)
        with open(src, "rb") as f:
            if f.read() != m.data:
                klass, why = "corrupt_passed", "the input was modified"
        o = Outcome(
            m.fmt,
            m.seed,
            m.family,
            m.desc,
            argv,
            klass,
            why,
            raw.status,
            raw.signal,
            raw.stderr[-4000:],
            raw.rss / 2**20,
            raw.seconds,
        )
        kind = KIND[m.fmt]
        if klass == "faithful" or (klass == "refused" and self.judge_refusals):
            v = judge(kind, src)
            o.input_ok, o.input_why = v.ok, v.why
            if klass == "faithful":
                if not v.ok:
                    o.klass, o.why = "corrupt_passed", f"input not whole: {v.why}"
                else:
                    out_kind = "ply" if converted and m.fmt == "npz" else "npz" if converted else kind
                    w = judge(out_kind, dst)
                    if not w.ok:
                        o.klass, o.why = "corrupt_passed", f"output not whole: {w.why}"
                    else:
                        diff = _same_counts(v.counts, w.counts, converted)
                        if diff:
                            o.klass, o.why = "corrupt_passed", diff
        return o


def _seeds(seed: int, formats) -> list[Seed]:
    from .seeds import make_seeds

    return make_seeds(seed, formats)


def make_seeds(seed: int = 0, formats=None) -> list[Seed]:
    """:func:`fuzz.seeds.make_seeds` in a child (the LAZ writer's thread pool stays there)."""
    preload()
    return in_child(_seeds, seed, list(formats or FORMATS), timeout=300)


def campaign(
    seeds: list[Seed],
    formats,
    per_format: int,
    seed: int = 0,
    progress=None,
    judge_refusals: bool = True,
    timeout: float = TIMEOUT,
):
    """``per_format`` mutants of the seeds of each of ``formats`` (every 4th deformed into another
    format, the whole-file path: .npz, or .ply from .npz), every one run and classified.

    Returns ``(seed_outcomes, outcomes, harness)``: the seeds themselves (each run to its own format
    and converted; all must be faithful), the mutants', and the :class:`Harness` (its folder holds
    the specs; ``close()`` removes it). ``progress(k, total, outcome)`` is called after each run.
    An outcome keeps its mutant's bytes (``extra["data"]``) when it is bad or the first of its class
    in its format."""
    import numpy as np

    from .mutants import make_mutants

    preload()
    seeds = [s for s in seeds if s.fmt in formats]
    harness = Harness(seeds, judge_refusals, timeout)
    try:
        seed_outcomes = []
        for s in seeds:
            m = Mutant(s.fmt, s.name, "seed", "the seed itself", s.data)
            seed_outcomes += [harness.run(m), harness.run(m, converted=True)]
        work = []
        for fmt in formats:
            mine = [s for s in seeds if s.fmt == fmt]
            rng = np.random.default_rng([seed, sum(fmt.encode())])
            work += [(i, m) for i, m in enumerate(make_mutants(mine, per_format, rng))]
        outcomes, kept = [], set()
        for k, (i, m) in enumerate(work):
            o = harness.run(m, converted=i % 4 == 3)
            keep = o.klass in BAD or (o.fmt, o.klass) not in kept  # the bad ones, and one of each other class
            kept.add((o.fmt, o.klass))
            o.extra["data"] = m.data if keep else None
            outcomes.append(o)
            if progress:
                progress(k + 1, len(work), o)
        return seed_outcomes, outcomes, harness
    except BaseException:
        harness.close()
        raise


def console_check(seeds: list[Seed], formats, per_format: int, k: int = 3, seed: int = 0, timeout: float = TIMEOUT):
    """Up to ``k`` mutants of each format (its first cut, its first header edit, its last random
    mutant, of the list :func:`campaign` makes) run through the fork driver and, right after,
    through the installed console script in a new process: ``(fork, console)`` outcome pairs.
    Run it before the campaign: the forked children run the code imported when the driver
    started, the console script the code on disk."""
    import numpy as np

    from .mutants import make_mutants

    preload()
    harness = Harness([s for s in seeds if s.fmt in formats], judge_refusals=False, timeout=timeout)
    pairs = []
    try:
        for fmt in formats:
            mine = [s for s in seeds if s.fmt == fmt]
            ms = list(enumerate(make_mutants(mine, per_format, np.random.default_rng([seed, sum(fmt.encode())]))))
            picks = [next((im for im in ms if im[1].family == f), None) for f in ("cut", "edit")] + [ms[-1]]
            for i, m in [p for p in picks if p is not None][:k]:
                fork = harness.run(m, converted=i % 4 == 3)
                pairs.append((fork, harness.run(m, converted=i % 4 == 3, console=True)))
    finally:
        harness.close()
    return pairs
