"""Atomic file output: write to a temporary file next to the target, then rename it.

The rename makes an output appear whole or not at all, whatever happens to the writing process
(an exception, a signal, SIGKILL leaves only a hidden temporary file). Flushing the file to the
disk before the rename (fsync), which also survives a crash of the machine, is opt-in: set
``METADEFORM_FSYNC=1``. It costs about 3 s per 300 MB on this project's machines, more than the
deformation itself, and the tools scan pipelines use (PDAL, laspy, Open3D) do not do it either.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
from collections.abc import Callable, Iterator
from typing import IO

from .. import _signals
from ..errors import InputError, MetadeformError

__all__ = [
    "atomic_output",
    "atomic_path",
    "before_replace",
    "discard_all",
    "replace",
    "sync",
    "temp_path",
    "target_of",
    "write_fault",
]

#: A temporary name of :func:`temp_path`: ``.<target's name>.<12 hex digits>.tmp<suffix>``.
_TEMP = re.compile(r"\.(?P<base>.+)\.[0-9a-f]{12}\.tmp(?:\.[^/\\]*)?")


def temp_path(target: str | os.PathLike, suffix: str = "") -> str:
    """A new temporary name for ``target``: hidden, in its directory, ``.<name>.<12 random hex
    digits>.tmp<suffix>`` (``suffix``: an extension for writers that choose the format by it).
    The one naming of temporary files: :func:`target_of` maps it back, and a batch's clean-up
    finds what a killed writer left by it. The file is not created."""
    directory, base = os.path.split(os.fspath(target))
    return os.path.join(directory, f".{base}.{secrets.token_hex(6)}.tmp{suffix}")


def target_of(path: str | os.PathLike) -> str | None:
    """The target a temporary name of :func:`temp_path` stands for (same directory), or None when
    ``path`` is not such a name. Writers name the target, not their temporary file, in messages:
    ``target_of(path) or path``."""
    p = os.fspath(path)
    m = _TEMP.fullmatch(os.path.basename(p))
    return os.path.join(os.path.dirname(p), m.group("base")) if m else None


#: Called, in order, just before a temporary file is renamed onto its target (see before_replace).
_before_replace: list[Callable[[], None]] = []

#: The temporary files of :func:`atomic_path` of this process not yet renamed or removed.
_live: set[str] = set()


@contextlib.contextmanager
def before_replace(fn: Callable[[], None]) -> Iterator[None]:
    """Call ``fn`` just before every rename onto a target within the block.

    A batch worker marks its task committed there: a signal that arrives after the mark lets the
    task finish and report its file, one that arrives before abandons it and its temporary file, so
    that no output is ever left without its report line. :func:`metadeform.process.deform_file`
    checks there that its input did not change while it was read. The functions are called in
    the order of their blocks, outermost first; one that raises prevents the rename (the
    temporary file is removed).
    """
    _before_replace.append(fn)
    try:
        yield
    finally:
        _before_replace.remove(fn)


def replace(tmp: str | os.PathLike, target: str | os.PathLike) -> None:
    """Rename the finished temporary file ``tmp`` onto ``target`` (:func:`os.replace`), after the
    callbacks of :func:`before_replace`."""
    for fn in list(_before_replace):
        fn()
    _signals.at_rename()  # the command line's output is complete: a signal from now on waits
    os.replace(tmp, target)
    _live.discard(os.fspath(tmp))


@_signals.deferring
def _discard(tmp: str) -> None:
    """Remove the temporary file ``tmp`` (a signal meanwhile is recorded, not raised)."""
    with contextlib.suppress(OSError):
        os.unlink(tmp)
    _live.discard(tmp)


def discard_all() -> None:
    """Remove every temporary file of :func:`atomic_path` this process left (the command line,
    interrupted by a signal at a moment where no ``with`` block could remove its own)."""
    for tmp in list(_live):
        _discard(tmp)


#: errno values of a write that failed for want of room: the disk or the quota is full, or the
#: file reached the size limit (``ulimit -f``, RLIMIT_FSIZE) or the file system's largest size.
_NO_ROOM = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG") if hasattr(errno, n))


def _chain(exc: BaseException) -> Iterator[BaseException]:
    """``exc`` and the exceptions it was raised from or during (``from None`` included)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def _size_limit() -> int | None:
    """The soft file size limit of this process (RLIMIT_FSIZE) in bytes, or None."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on Unix
        return None
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    return None if soft == resource.RLIM_INFINITY or soft < 0 else int(soft)


def _too_large() -> str:
    limit = _size_limit()
    at = f" (the file size limit, ulimit -f, is {limit} bytes)" if limit is not None else ""
    return os.strerror(errno.EFBIG) + at


def write_fault(tmp: str | os.PathLike, exc: BaseException) -> str | None:
    """Why writing the temporary file ``tmp`` failed with ``exc``, where the cause is the room
    left: ``"No space left on device"``, ``"File too large (the file size limit, ulimit -f, is N
    bytes)"``; None for any other cause.

    Libraries that write through their own code lose the OSError's errno (lazrs: "Failed to call
    write", numpy's tofile: "N requested and M written", libE57: "write() failed") and writers
    that abort pass an exception of their own, so besides an errno in the exception's chain this
    looks at the evidence: the file size signal (SIGXFSZ, which the command line records),
    ``tmp`` at the size limit, a file system with less than 1 MiB left, a short write.
    """
    chain = list(_chain(exc))
    for e in chain:
        if isinstance(e, OSError) and e.errno is not None and e.errno in _NO_ROOM:
            return _too_large() if e.errno == errno.EFBIG else (e.strerror or os.strerror(e.errno))
    if _signals.file_too_large():
        return _too_large()
    limit = _size_limit()
    try:
        size = os.stat(tmp).st_size
    except OSError:
        size = None
    if limit is not None and size is not None and size >= limit:
        return _too_large()
    try:
        st = os.statvfs(os.path.dirname(os.path.abspath(tmp)) or ".")
        blocks = st.f_bfree if hasattr(os, "geteuid") and os.geteuid() == 0 else st.f_bavail
        if blocks * st.f_frsize < 1 << 20:  # a disk this full is the cause, whatever the writer said
            return os.strerror(errno.ENOSPC)
    except (OSError, AttributeError):  # pragma: no cover - no statvfs
        pass
    for e in chain:  # a library's failed write whose file it has removed since (libE57, numpy's tofile)
        m = None if isinstance(e, MetadeformError) else _FAILED_WRITE.search(str(e))
        if m:
            return f"{m.group(0)} (is the disk full?)"
    return None


#: How libraries say that a write failed without its errno: numpy's tofile ("N requested and M
#: written"), libE57 ("write() failed (ErrorWriteFailed)"), lazrs ("Failed to call write").
_FAILED_WRITE = re.compile(r"\d+ requested and \d+ written|write\(\) failed|failed to call (write|flush)", re.I)


def sync(f: IO) -> None:
    """Flush ``f`` (an open file about to be renamed into place) to the disk when
    ``METADEFORM_FSYNC`` is set to 1; otherwise only Python's buffer is flushed."""
    f.flush()
    if os.environ.get("METADEFORM_FSYNC", "") == "1":
        os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[str]:
    """Reserve a temporary file in ``path``'s directory; on success rename it onto ``path``.

    For writers that take a path (OpenVDB's, Open3D's): the block writes the yielded path, whose
    name ends in ``suffix`` (for writers that choose the format by extension, e.g. ``".png"``). The target is
    replaced with :func:`os.replace` only when the ``with`` block ends without an exception; on any
    exception (including ``KeyboardInterrupt``) the temporary file is removed. A symbolic link at
    ``path`` is written through; an existing target's permission bits are kept.

    Raises
    ------
    InputError
        If the temporary file cannot be created (missing directory, no permission, ...).
    """
    target = os.path.realpath(os.fspath(path))
    if os.path.isdir(target):
        raise InputError(f"{os.fspath(path)}: cannot write: is a directory")
    directory = os.path.dirname(target) or "."
    if not os.path.isdir(directory):
        raise InputError(f"{os.fspath(path)}: cannot write: no such directory {directory}")
    try:
        old_mode = os.stat(target).st_mode & 0o7777
    except OSError:
        old_mode = None
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    tmp = ""
    try:
        for _ in range(100):
            tmp = temp_path(target, suffix)
            _live.add(tmp)  # before it exists: a signal from here on cannot leave it behind
            try:
                os.close(os.open(tmp, flags, 0o666))
                break
            except FileExistsError:  # pragma: no cover - astronomically unlikely
                _live.discard(tmp)
                continue
            except OSError as exc:
                _live.discard(tmp)
                raise InputError(f"{os.fspath(path)}: cannot write: {exc.strerror}") from None
        else:  # pragma: no cover
            raise InputError(f"{os.fspath(path)}: cannot create a temporary file in {directory}")
        if old_mode is not None:
            with contextlib.suppress(OSError):
                os.chmod(tmp, old_mode)
        yield tmp
        replace(tmp, target)
    except BaseException as exc:
        fault = None
        if tmp in _live and not isinstance(exc, (_signals.Interrupted, KeyboardInterrupt, GeneratorExit)):
            fault = write_fault(tmp, exc)
        if tmp in _live:  # else never created (or another process's file of that name)
            _discard(tmp)
        if fault is not None:
            raise InputError(f"{os.fspath(path)}: cannot write: {fault}") from None
        raise


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file in ``path``'s directory; on success rename it onto ``path``.

    See :func:`atomic_path`: readers never see a half-written file, a failed write leaves the
    previous target (if any) untouched, and writing onto the file that was read is safe (the old
    file is replaced, never modified in place).

    Parameters
    ----------
    path : str or os.PathLike
        Output file.
    mode : str
        ``"wb"`` (binary) or ``"w"`` (text, UTF-8, no newline translation).

    Yields
    ------
    file object

    Raises
    ------
    InputError
        If the temporary file cannot be created (missing directory, no permission, ...).
    """
    if mode not in ("wb", "w"):
        raise InputError(f"mode: expected 'wb' or 'w', got {mode!r}")
    with atomic_path(path) as tmp:
        f = open(tmp, "wb") if mode == "wb" else open(tmp, "w", encoding="utf-8", newline="")
        with f:
            yield f
            sync(f)
