"""Termination signals (SIGTERM, SIGHUP, SIGINT) of the command line: one line and exit status
128 + N, at any moment, and never a temporary file left behind.

Two handlers, one after the other:

* from the package's first line (``metadeform/__init__.py`` calls :func:`early` before numpy and
  the core load), where the process is the command line (the console script or
  ``python -m metadeform``): nothing has been written yet, so the handler prints the line and ends
  the process at once (:func:`os._exit`);
* while :func:`metadeform.cli.main` runs a command, :func:`on_signal`: it records the signal and
  raises :class:`Interrupted` where the program is, so that the temporary files are removed on the
  way out. Libraries that call back into Python (lazrs writing to a Python file, laspy's readers)
  may wrap that exception into one of their own, or swallow it: the command line asks
  :func:`received` and reports the signal whatever the exception became, and a deform commits
  nothing once a signal was received (:func:`commit`, just before the rename onto the target).

Once the output is complete and about to be renamed into place (:func:`commit`), a signal no
longer interrupts: the command finishes (as a batch's workers do, see
:func:`metadeform.io._atomic.before_replace`). A second signal is ignored, so that the clean-up
runs to its end.

This module imports nothing heavy: it must load in a few milliseconds.
"""

from __future__ import annotations

import os
import signal
import sys
from types import CodeType, FrameType
from typing import Any

__all__ = [
    "SIGNALS",
    "Interrupted",
    "early",
    "reset",
    "on_signal",
    "on_file_size",
    "received",
    "check",
    "commit",
    "arm",
    "at_rename",
    "committed",
    "file_too_large",
    "is_command_line",
    "message",
]

#: The signals the command line turns into exit status 128 + N.
SIGNALS: tuple[int, ...] = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP", "SIGINT") if hasattr(signal, n))

#: The first signal received since :func:`reset` (None: none).
_received: int | None = None
#: The output is complete and being renamed into place: signals no longer interrupt.
_committed = False
#: The command has one output, committed by its rename (arm, at_rename).
_armed = False
#: Code of functions during which the handler records a signal without raising (clean-up).
_deferring: set[CodeType] = set()
_early_installed = False
#: A write went beyond the file size limit (SIGXFSZ, see on_file_size).
_file_too_large = False


class Interrupted(BaseException):
    """A termination signal, raised where the program is (not an :class:`Exception`, so that no
    ``except Exception`` of a library swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def message(signum: int) -> str:
    """The one line of an interrupted command: ``metadeform: interrupted by signal 15; nothing written``."""
    return f"metadeform: interrupted by signal {signum}; nothing written"


def is_command_line() -> bool:
    """Whether this process is the ``metadeform`` command: the console script (``sys.argv[0]``
    named ``metadeform``) or ``python -m metadeform`` (read from :data:`sys.orig_argv`, since
    ``sys.argv[0]`` is still ``-m`` while the package is imported)."""
    argv = list(getattr(sys, "orig_argv", []) or [])
    i = 1
    while i < len(argv):
        a = argv[i]
        if a in ("-X", "-W"):  # options with an argument
            i += 2
            continue
        if a.startswith("-m"):
            module = a[2:] or (argv[i + 1] if i + 1 < len(argv) else "")
            return module in ("metadeform", "metadeform.cli", "metadeform.__main__")
        if a == "-c" or not a.startswith("-") or a == "-":
            break
        i += 1
    script = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return script in ("metadeform", "metadeform.exe", "metadeform-script.py")


def _exit_now(signum: int, frame: FrameType | None) -> None:
    """The handler before a command runs: nothing written yet, nothing to clean up."""
    os.write(2, (message(signum) + "\n").encode())
    os._exit(128 + signum)


def early() -> None:
    """Install the start-up handler (:func:`_exit_now`) where this process is the command line,
    before the heavy imports; elsewhere (a program importing metadeform) do nothing."""
    global _early_installed
    if _early_installed or not is_command_line():
        return
    try:
        for s in SIGNALS:
            signal.signal(s, _exit_now)
    except ValueError:  # not the main thread
        return
    _early_installed = True


def reset() -> None:
    """Forget a signal received earlier (a new command starts)."""
    global _received, _committed, _file_too_large, _armed
    _received, _committed, _file_too_large, _armed = None, False, False, False


def on_signal(signum: int, frame: FrameType | None) -> None:
    """The handler while a command runs: record the signal, ignore any further one (the clean-up
    must run to its end) and raise :class:`Interrupted`, unless the output is being committed or
    the program is in a clean-up (:func:`deferring`); then only record it."""
    global _received
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    if _received is None:
        _received = signum
    if _committed or _in_cleanup(frame):
        return
    raise Interrupted(signum)


def _in_cleanup(frame: FrameType | None) -> bool:
    while frame is not None:
        if frame.f_code in _deferring:
            return True
        frame = frame.f_back
    return False


def deferring(fn: Any) -> Any:
    """Mark ``fn`` as clean-up: a signal that arrives while it (or anything it calls) runs is
    recorded, not raised, so that it is not cut short (e.g. removing a temporary file)."""
    _deferring.add(fn.__code__)
    return fn


def on_file_size(signum: int, frame: FrameType | None) -> None:
    """SIGXFSZ (a write beyond the file size limit, ``ulimit -f``): recorded, so that the write's
    error (EFBIG) is reported as the file being too large for the limit, whatever a library turned
    it into (:func:`metadeform.io._atomic.write_fault`); the default action would kill the process."""
    global _file_too_large
    _file_too_large = True


def file_too_large() -> bool:
    """Whether a write went beyond the file size limit (SIGXFSZ) since :func:`reset`."""
    return _file_too_large


def received() -> int | None:
    """The signal received while the command runs, or None."""
    return _received


def check() -> None:
    """Raise :class:`Interrupted` if a signal was received (and the output is not committed):
    for points where a swallowed or deferred signal must still stop the command."""
    if _received is not None and not _committed:
        raise Interrupted(_received)


def commit() -> None:
    """The output is complete and about to be renamed into place: raise :class:`Interrupted` if
    a signal came before, else let any later signal wait for the command to finish."""
    global _committed
    check()
    _committed = True


def arm() -> None:
    """The command that runs has one output: the rename of a finished output onto its target
    (:func:`at_rename`) commits it (:func:`commit`)."""
    global _armed
    _armed = True


def at_rename() -> None:
    """Called by :func:`metadeform.io._atomic.replace` just before a rename onto a target, after
    every check: :func:`commit` where the command is armed (:func:`arm`), else nothing (a
    program, a batch's workers: their own rules)."""
    if _armed:
        commit()


def handled() -> None:
    """The command took the signal as its normal end (an interactive server stopped with Ctrl-C,
    after its saves): it finishes with its own status, no "interrupted" line."""
    global _received
    _received = None


def committed() -> bool:
    """Whether :func:`commit` was called since :func:`reset`."""
    return _committed


# Importing this module installs the start-up handler where the process is the command line: the
# package's __init__ imports it first of all, before numpy and the core.
early()
