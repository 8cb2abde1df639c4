"""Every fault of the command line is one line with the right exit status and leaves nothing
behind: signals at any moment (during the imports, while reading, while writing a LAZ), a full
disk and the file size limit (the file being written named), an input that changes while it is
read, a signal a library swallows or wraps, library warnings and log records (never shown)."""

import json
import logging
import os
import pathlib
import random
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest

import metadeform as md
from metadeform import _signals
from metadeform.cli import main
from metadeform.errors import InputError, MetadeformWarning
from metadeform.io import _atomic

SPEC = {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.4, "offset": [0, 0, 0.05]}]}
SIGNALS = [signal.SIGTERM, signal.SIGINT, signal.SIGHUP]
_CONSOLE = pathlib.Path(sys.executable).parent / "metadeform"
#: The command line as a user runs it: the console script (whose first import is the package's).
EXE = [str(_CONSOLE)] if _CONSOLE.exists() else [sys.executable, "-m", "metadeform"]
_PROC = pathlib.Path("/proc/self/maps").exists()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """spec.json and one cloud of 100,000 points as .npy, .laz, .las and .ply (the last three
    written by the command line from the first)."""
    pytest.importorskip("laspy")
    pytest.importorskip("lazrs")
    d = tmp_path_factory.mktemp("faults")
    (d / "spec.json").write_text(json.dumps(SPEC))
    np.save(d / "cloud.npy", np.random.default_rng(3).random((100_000, 3)))
    for ext in ("laz", "las", "ply"):
        assert main(["deform", str(d / "spec.json"), str(d / "cloud.npy"), "-o", str(d / f"cloud.{ext}"), "-q"]) == 0
    return d


def _temporary(folder: pathlib.Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def _start(args: list) -> subprocess.Popen:
    return subprocess.Popen([*EXE, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _when(p: subprocess.Popen, ready, timeout: float = 120.0) -> None:
    """Wait until ``ready()`` (polled every millisecond) while ``p`` runs."""
    end = time.monotonic() + timeout
    while p.poll() is None and time.monotonic() < end:
        if ready():
            return
        time.sleep(0.001)
    p.kill()
    _, err = p.communicate()
    pytest.fail(f"the moment never came (exit status {p.returncode}): {err.decode()[-2000:]}")


def _interrupted(p: subprocess.Popen, signum: int, out: pathlib.Path) -> None:
    """``p`` ended by ``signum`` the command line's way: 128 + N, one line, nothing written."""
    stdout, stderr = p.communicate(timeout=120)
    lines = stderr.decode().splitlines()
    assert p.returncode == 128 + signum, (p.returncode, stderr.decode()[-3000:])
    assert lines == [f"metadeform: interrupted by signal {signum}; nothing written"], stderr.decode()
    assert stdout == b""
    assert not out.exists() and _temporary(out.parent) == []


def _mapped(pid: int, name: str) -> bool:
    try:
        return name in pathlib.Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _reading(pid: int, path: pathlib.Path) -> bool:
    """Whether ``pid`` has ``path`` open and has read some of it."""
    try:
        for fd in pathlib.Path(f"/proc/{pid}/fd").iterdir():
            if os.readlink(fd) == str(path):
                info = pathlib.Path(f"/proc/{pid}/fdinfo/{fd.name}").read_text()
                if int(info.split("pos:")[1].split()[0]) > 0:
                    return True
    except (OSError, IndexError, ValueError):
        pass
    return False


def _written(folder: pathlib.Path, at_least: int) -> bool:
    for p in folder.iterdir():
        if ".tmp" in p.name:
            try:
                if p.stat().st_size >= at_least:
                    return True
            except OSError:
                pass
    return False


# -- signals ----------------------------------------------------------------------------------
@pytest.mark.skipif(not _PROC, reason="needs /proc to see the moment")
@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_signal_while_the_package_imports(files, tmp_path, signum):
    # numpy's compiled core mapped: the imports are under way (metadeform._signals came first)
    out = tmp_path / "out.laz"
    p = _start(["deform", files / "spec.json", files / "cloud.laz", "-o", out])
    _when(p, lambda: _mapped(p.pid, "_multiarray_umath"))
    p.send_signal(signum)
    _interrupted(p, signum, out)


@pytest.mark.skipif(not _PROC, reason="needs /proc to see the moment")
def test_a_signal_while_the_input_is_read(files, tmp_path):
    out = tmp_path / "out.npz"  # a conversion: the LAZ is read whole (lazrs), then written
    p = _start(["deform", files / "spec.json", files / "cloud.laz", "-o", out])
    _when(p, lambda: _reading(p.pid, files / "cloud.laz"))
    p.send_signal(signal.SIGTERM)
    _interrupted(p, signal.SIGTERM, out)


@pytest.mark.parametrize("signum", SIGNALS[:2], ids=lambda s: signal.Signals(s).name)
def test_a_signal_while_a_laz_is_written(files, tmp_path, signum):
    # the signal's exception is raised in lazrs's call of the file's write: lazrs makes a
    # LazrsError of it, which used to be "internal error", exit 70
    out = tmp_path / "out.laz"
    p = _start(["deform", files / "spec.json", files / "cloud.laz", "-o", out])
    _when(p, lambda: _written(tmp_path, 1))  # the header is written, the points are being compressed
    p.send_signal(signum)
    _interrupted(p, signum, out)


@pytest.mark.slow
@pytest.mark.parametrize("ext", ["laz", "las", "ply", "npz"])
def test_signals_at_random_moments(files, tmp_path, ext):
    # whatever the moment: 128 + N, one line, no output, no temporary file; or, where the
    # signal came after the output was complete, exit 0 and the whole output
    src = files / ("cloud.laz" if ext in ("laz", "npz") else f"cloud.{ext}")
    out = tmp_path / f"out.{ext}"
    t0 = time.monotonic()
    assert subprocess.run([*EXE, "deform", files / "spec.json", src, "-o", out, "-q"]).returncode == 0
    span = time.monotonic() - t0
    out.unlink()
    rnd = random.Random(7)
    for i in range(12):
        signum = SIGNALS[i % 3]
        p = _start(["deform", files / "spec.json", src, "-o", out])
        time.sleep(rnd.uniform(0.3 * span, span))  # from the imports on (the interpreter's start-up before)
        p.send_signal(signum)
        if p.wait(timeout=120) == 0:
            assert out.exists() and _temporary(tmp_path) == []
            assert len(md.io.read(out).points) == 100_000
            out.unlink()
        else:
            _interrupted(p, signum, out)


def test_a_signal_a_library_swallows_or_wraps_is_reported(spec, monkeypatch, capsys):
    import metadeform.cli as cli

    def swallowed(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
        except BaseException:  # a library's "except BaseException: pass"
            pass
        return 0

    def wrapped(args):
        try:
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.05)
        except BaseException as exc:  # lazrs: "LazrsError: IoError: Failed to call write"
            raise RuntimeError("IoError: Failed to call write") from exc
        return 0

    for fn, signum in ((swallowed, signal.SIGTERM), (wrapped, signal.SIGHUP)):
        monkeypatch.setattr(cli, "_cmd_validate", fn)
        assert main(["validate", str(spec)]) == 128 + signum
        assert capsys.readouterr().err == f"metadeform: interrupted by signal {signum}; nothing written\n"
    assert signal.getsignal(signal.SIGTERM) is not _signals.on_signal  # main put the handlers back


def test_a_signal_once_the_output_is_complete_lets_the_command_finish(spec, tmp_path, monkeypatch, capsys):
    # the output is renamed into place: the command ends as it would have, exit 0
    real = os.replace

    def replace(a, b):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        real(a, b)

    np.save(tmp_path / "c.npy", np.random.default_rng(0).random((100, 3)))
    monkeypatch.setattr(_atomic.os, "replace", replace)
    assert main(["deform", str(spec), str(tmp_path / "c.npy"), "-o", str(tmp_path / "o.npy")]) == 0
    assert (tmp_path / "o.npy").exists() and _temporary(tmp_path) == []


def test_temporary_files_a_signal_left_are_removed(tmp_path):
    cm = _atomic.atomic_path(tmp_path / "x.ply")
    tmp = pathlib.Path(cm.__enter__())  # a block never exited: as if a signal came at its entry
    assert tmp.exists() and _temporary(tmp_path) == [tmp.name]
    _atomic.discard_all()
    assert _temporary(tmp_path) == []


def test_the_command_line_is_told_from_a_program(monkeypatch):
    monkeypatch.setattr(sys, "orig_argv", ["python", "-X", "importtime", "-m", "metadeform", "deform"])
    assert _signals.is_command_line()
    monkeypatch.setattr(sys, "orig_argv", ["python", "-m", "pytest", "tests"])
    monkeypatch.setattr(sys, "argv", ["/usr/bin/pytest"])
    assert not _signals.is_command_line()
    monkeypatch.setattr(sys, "orig_argv", ["python", "/venv/bin/metadeform", "deform"])
    monkeypatch.setattr(sys, "argv", ["/venv/bin/metadeform", "deform"])
    assert _signals.is_command_line()


# -- the room left: file size limit, full disk ---------------------------------------------
#: The child: main() for each output in turn, each one's exit status and what reached its fd 2.
_CHILD = textwrap.dedent(
    """
    import json, os, signal, sys, tempfile
    from metadeform.cli import main

    spec, outs = sys.argv[1], sys.argv[2:]
    result = []
    for item in outs:
        src, out = item.split("=")
        if out.endswith(".default.laz"):  # SIGXFSZ's default action (end the process), not ignored
            signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
        with tempfile.TemporaryFile(dir=os.environ["ERR_DIR"]) as err:
            saved = os.dup(2)
            os.dup2(err.fileno(), 2)
            try:
                code = main(["deform", spec, src, "-o", out])
            finally:
                sys.stderr.flush()
                os.dup2(saved, 2)
                os.close(saved)
            err.seek(0)
            result.append([out, code, err.read().decode()])
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # what is flushed at exit goes nowhere
    print(json.dumps(result))
    """
)

#: (input, output extension): every writer, conversions and same-format streams.
_WRITES = [
    ("npy", "ply"),
    ("npy", "las"),
    ("npy", "laz"),
    ("npy", "npz"),
    ("npy", "xyz"),
    ("npy", "npy"),
    ("npy", "pcd"),
    ("npy", "obj"),
    ("npy", "e57"),
    ("npy", "copc.laz"),
    ("laz", "laz"),
    ("las", "las"),
    ("ply", "ply"),
]


def _child_writes(files, folder, writes, prefix=(), preexec=None) -> list:
    pytest.importorskip("pye57")
    pytest.importorskip("copclib")
    items = [f"{files / f'cloud.{a}'}={folder / f'out{i}.{b}'}" for i, (a, b) in enumerate(writes)]
    errdir = files / "err"
    errdir.mkdir(exist_ok=True)
    r = subprocess.run(
        [*prefix, sys.executable, "-c", _CHILD, str(files / "spec.json"), *items],
        capture_output=True,
        text=True,
        env=dict(os.environ, ERR_DIR=str(errdir)),
        preexec_fn=preexec,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.splitlines()[-1])


def test_the_file_size_limit_is_one_line_naming_the_output(files, tmp_path):
    import resource

    limit = 256 << 10  # every output of 100,000 points is larger

    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write returns EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    result = _child_writes(files, tmp_path, [*_WRITES, ("laz", "default.laz")], preexec=pre)
    wrong = [
        (out, code, err)
        for out, code, err in result
        if code != 2
        or err
        != f"metadeform: error: {out}: cannot write: File too large (the file size limit, ulimit -f, is "
        f"{limit} bytes)\n"
    ]
    assert not wrong, wrong
    assert os.listdir(tmp_path) == []  # no output, no temporary file


def _unshare() -> list[str] | None:
    """A prefix that runs a command in a mount namespace of its own (as root there), or None."""
    exe = shutil.which("unshare")
    if exe is None:
        return None
    for flags in (["-rm"], ["-m"]):
        if subprocess.run([exe, *flags, "true"], capture_output=True).returncode == 0:
            return [exe, *flags]
    return None


def test_a_full_disk_is_one_line_naming_the_output(files, tmp_path):
    prefix = _unshare()
    if prefix is None:
        pytest.skip("no mount namespace here (unshare) to mount a small file system in")
    full = tmp_path / "full"
    full.mkdir()
    mount = [*prefix, "sh", "-c", f'mount -t tmpfs -o size=256k none "{full}" && exec "$@"', "sh"]
    result = _child_writes(files, full, _WRITES, prefix=mount)
    wrong = []
    for (_, ext), (out, code, err) in zip(_WRITES, result):
        # libE57 removes its file and says "write() failed"; COPC's spools (numpy's tofile: "N
        # requested and M written") are removed before the error reaches the output's clean-up:
        # where the file system has room again by then, the library's words and the question
        why = {"e57": r"write\(\) failed", "copc.laz": r"\d+ requested and \d+ written"}.get(ext)
        want = "No space left on device" if why is None else rf"(No space left on device|{why} \(is the disk full\?\))"
        if code != 2 or not re.fullmatch(f"metadeform: error: {re.escape(out)}: cannot write: {want}\n", err):
            wrong.append((out, code, err))
    assert not wrong, wrong


def test_write_fault_reads_the_evidence(tmp_path, monkeypatch):
    import errno

    tmp = tmp_path / ".o.laz.0123456789ab.tmp.laz"
    tmp.write_bytes(b"x" * 100)
    enospc = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert _atomic.write_fault(tmp, enospc) == os.strerror(errno.ENOSPC)
    try:  # an errno two exceptions down the chain (a library wrapped it)
        try:
            raise enospc
        except OSError:
            raise RuntimeError("IoError: Failed to call write") from None
    except RuntimeError as exc:
        assert _atomic.write_fault(tmp, exc) == os.strerror(errno.ENOSPC)

    class Room:  # no errno: the file system's room tells (1 MiB or less left is full)
        f_frsize = 4096
        f_bfree = f_bavail = 1 << 20

    monkeypatch.setattr(_atomic.os, "statvfs", lambda p: Room())
    assert _atomic.write_fault(tmp, InputError("in.las: corrupt")) is None
    assert _atomic.write_fault(tmp, RuntimeError("a b c")) is None
    # a library's failed write whose file is gone: said so, with the question
    got = _atomic.write_fault(tmp_path / "gone", OSError("100 requested and 7 written"))
    assert got == "100 requested and 7 written (is the disk full?)"
    Room.f_bfree = Room.f_bavail = 3
    assert _atomic.write_fault(tmp, InputError("the LAS write was aborted")) == os.strerror(errno.ENOSPC)


# -- inputs that change while read -------------------------------------------------------------
@pytest.mark.parametrize("ext", ["las", "ply", "npy"])
def test_an_input_truncated_while_read_is_one_line_naming_it(files, tmp_path, ext, monkeypatch, capsys):
    import metadeform.io as mio

    src = tmp_path / f"in.{ext}"
    shutil.copy(files / f"cloud.{ext}", src)
    size = src.stat().st_size
    real_open, real_read = mio.open, mio.read

    class Cut:  # another process truncates the file once the first chunk is read
        def __init__(self, reader):
            self.reader = reader

        def __getattr__(self, name):
            return getattr(self.reader, name)

        def __enter__(self):
            self.reader.__enter__()
            return self

        def __exit__(self, *exc):
            return self.reader.__exit__(*exc)

        def chunks(self, size_=mio.DEFAULT_CHUNK):
            for i, c in enumerate(self.reader.chunks(10_000)):
                if i == 1:
                    os.truncate(src, size // 2)
                yield c

    def read(path, **kw):
        g = real_read(path, **kw)
        os.truncate(src, size // 2)
        return g

    monkeypatch.setattr(mio, "open", lambda path, **kw: Cut(real_open(path, **kw)))
    monkeypatch.setattr(mio, "read", read)
    out = tmp_path / f"out.{ext}"
    for target in (out, tmp_path / "out.npz"):  # streamed, and read whole (a conversion)
        shutil.copy(files / f"cloud.{ext}", src)
        assert main(["deform", str(files / "spec.json"), str(src), "-o", str(target)]) == 2
        err = capsys.readouterr().err
        assert err == (
            f"metadeform: error: {src}: changed while it was read (its size went from {size} to {size // 2} "
            "bytes); nothing written\n"
        ), err
        assert not target.exists() and _temporary(tmp_path) == []


# -- messages: ours, once ------------------------------------------------------------------------
def test_library_warnings_and_logs_never_reach_stderr(spec, monkeypatch, capsys):
    import metadeform.cli as cli

    def noisy(args):
        with np.errstate(divide="warn"):
            np.float64(1.0) / np.zeros(1)  # numpy: "divide by zero encountered in divide"
        warnings.warn("a library's own warning", UserWarning, stacklevel=1)
        warnings.warn("deprecated", DeprecationWarning, stacklevel=1)
        logging.getLogger("laspy").warning("a library's log record")
        for _ in range(3):
            warnings.warn("dropped x (the xyz format cannot hold it)", MetadeformWarning, stacklevel=1)
        raise InputError("in.las: the error")

    monkeypatch.setattr(cli, "_cmd_validate", noisy)
    assert main(["validate", str(spec)]) == 2
    assert capsys.readouterr().err == (
        "metadeform: warning: dropped x (the xyz format cannot hold it)\nmetadeform: error: in.las: the error\n"
    )


@pytest.mark.parametrize(
    "exc, line",
    [
        (RecursionError("maximum recursion depth exceeded"), "metadeform: error: nested too deeply to read"),
        (OSError(28, "No space left on device", "/x/.out.ply.0123456789ab.tmp"), "metadeform: error: /x/out.ply: No"),
    ],
)
def test_parser_faults_are_one_line_exit_2(spec, monkeypatch, capsys, exc, line):
    import metadeform.cli as cli

    def broken(args):
        raise exc

    monkeypatch.setattr(cli, "_cmd_validate", broken)
    assert main(["validate", str(spec)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(line) and err.count("\n") == 1, err


@pytest.fixture
def spec(tmp_path):
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(SPEC))
    return p


@pytest.mark.parametrize(
    "exc, why",
    [
        (RecursionError("maximum recursion depth exceeded"), "nested too deeply to read"),
        (MemoryError(), "out of memory (the file, or what is built from it); nothing written"),
    ],
)
def test_a_readers_recursion_or_memory_error_names_the_input(spec, tmp_path, monkeypatch, capsys, exc, why):
    import metadeform.io as mio

    src = tmp_path / "c.npy"
    np.save(src, np.zeros((10, 3)))

    def read(path, **kw):
        raise exc

    monkeypatch.setattr(mio, "read", read)
    assert main(["deform", str(spec), str(src), "-o", str(tmp_path / "o.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"metadeform: error: {src}: {why}") and err.count("\n") == 1, err
    assert not (tmp_path / "o.npz").exists()
