"""Only regular files are read: a FIFO, a device, a socket or a directory is refused by its
``stat`` before anything opens it (opening a FIFO blocks until a writer comes; ``/dev/zero``
never ends).

:func:`check_regular` is the check by path (``os.stat``, which opens nothing); the readers then
open the path themselves. :func:`open_regular` is the check without the window between the check
and the open: the path is opened with ``O_NONBLOCK`` (which never blocks, even on a FIFO), the
open file is checked with ``fstat`` and only a regular file is read, through that descriptor.
"""

from __future__ import annotations

import errno
import os
import stat
from typing import IO

from ..errors import FormatError

__all__ = ["check_regular", "open_regular", "not_regular", "refusal", "what_is"]

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def what_is(mode: int) -> str | None:
    """What a file of ``st_mode`` is when it is not a regular file (``"a FIFO"``), else None."""
    if stat.S_ISREG(mode):
        return None
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"  # (a door, a whiteout, ...)


def refusal(mode: int) -> str | None:
    """Why a file of ``st_mode`` is not read (``"is a FIFO, not a regular file"``; a directory:
    ``"is a directory, not a file"``), or None for a regular file."""
    kind = what_is(mode)
    if kind is None:
        return None
    if kind == "a directory":
        return "is a directory, not a file"
    if kind == "not a regular file":
        return kind
    return f"is {kind}, not a regular file"


def not_regular(path: str, mode: int) -> str | None:
    """The one-line refusal of a file that is not a regular file, or None for a regular one:
    ``in.xyz: is a FIFO, not a regular file`` (:func:`refusal`)."""
    why = refusal(mode)
    return None if why is None else f"{path}: {why}"


def _stat_error(path: str, exc: OSError) -> FormatError:
    if exc.errno in (errno.ENOENT, errno.ENOTDIR):
        return FormatError(f"{path}: no such file")
    if exc.errno == errno.ELOOP:
        return FormatError(f"{path}: a loop of symbolic links")
    if exc.errno == errno.EACCES:
        return FormatError(f"{path}: cannot read: permission denied")
    return FormatError(f"{path}: cannot read: {exc.strerror or exc}")


def check_regular(path: str | os.PathLike) -> os.stat_result:
    """The ``stat`` of ``path`` if it is a regular file (symbolic links followed).

    Raises
    ------
    FormatError
        ``PATH: no such file``, ``PATH: is a directory, not a file``, ``PATH: is a FIFO, not a
        regular file`` (a character or block device, a socket), a loop of symbolic links.
    """
    p = os.fspath(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise _stat_error(p, exc) from None
    msg = not_regular(p, st.st_mode)
    if msg is not None:
        raise FormatError(msg)
    return st


def open_regular(path: str | os.PathLike) -> IO[bytes]:
    """Open a regular file for reading (binary), refusing anything else without blocking.

    Returns
    -------
    file object
        Opened for reading in binary mode (``os.fstat(f.fileno())`` is the file's stat).

    Raises
    ------
    FormatError
        As :func:`check_regular`, and for an open that fails (permission denied).
    """
    p = os.fspath(path)
    check_regular(p)  # a socket cannot be opened at all, and a device is better left closed
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(p, flags)
    except OSError as exc:
        raise _stat_error(p, exc) from None
    try:
        msg = not_regular(p, os.fstat(fd).st_mode)  # what was opened (the path may have changed)
        if msg is not None:
            raise FormatError(msg)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
