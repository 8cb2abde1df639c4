"""Helpers of the tests of files that are not regular files (imported as ``special_files``): a FIFO,
a UNIX socket, a character device (a link to ``/dev/zero``), and a guard that turns a hang (a
reader blocked on a FIFO, a walk around a loop of links) into a test failure."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import sys
import tempfile

import pytest

#: What each kind of special file is called in the one-line refusals.
NAMES = {"fifo": "a FIFO", "socket": "a socket", "device": "a character device", "directory": "a directory"}

needs_posix = pytest.mark.skipif(not hasattr(os, "mkfifo") or sys.platform == "win32", reason="POSIX special files")


@contextlib.contextmanager
def no_hang(seconds=20):
    """Fail (TimeoutError) instead of hanging when the block takes more than ``seconds``: SIGALRM
    interrupts a blocking ``open`` of a FIFO or a read, and the handler's exception ends it."""

    def expired(signum, frame):
        raise TimeoutError(f"still running after {seconds} s: it would hang")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@contextlib.contextmanager
def special(kind, folder, name, device="/dev/zero"):
    """Make a special file ``folder/name`` of ``kind`` (``fifo``, ``socket``, ``device``: a link to
    ``device``, ``directory``); yields its path. A socket is bound in a short temporary folder (the
    108-byte limit of a socket's path) and linked into ``folder``."""
    path = os.path.join(folder, name)
    if kind == "fifo":
        os.mkfifo(path)
        yield path
    elif kind == "device":
        if not os.path.exists(device):
            pytest.skip(f"no {device}")
        os.symlink(device, path)
        yield path
    elif kind == "directory":
        os.mkdir(path)
        yield path
    elif kind == "socket":
        d = tempfile.mkdtemp(prefix="md-sock-", dir="/tmp")
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.bind(os.path.join(d, "s"))
            os.symlink(os.path.join(d, "s"), path)
            yield path
        finally:
            s.close()
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(d, "s"))
            with contextlib.suppress(OSError):
                os.rmdir(d)
    else:  # pragma: no cover
        raise ValueError(kind)
