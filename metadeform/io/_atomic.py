"""Atomic file output: write to a temporary file next to the target, then rename it.

The rename makes an output appear whole or not at all, whatever happens to the writing process
(an exception, a signal, SIGKILL leaves only a hidden temporary file). Flushing the file to the
disk before the rename (fsync), which also survives a crash of the machine, is opt-in: set
``METADEFORM_FSYNC=1``. It costs about 3 s per 300 MB on this project's machines, more than the
deformation itself, and the tools scan pipelines use (PDAL, laspy, Open3D) do not do it either.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from collections.abc import Callable, Iterator
from typing import IO

from ..errors import InputError

__all__ = ["atomic_output", "atomic_path", "before_replace", "replace", "sync", "temp_path", "target_of"]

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


@contextlib.contextmanager
def before_replace(fn: Callable[[], None]) -> Iterator[None]:
    """Call ``fn`` just before every rename onto a target within the block.

    A batch worker marks its task committed there: a signal that arrives after the mark lets the
    task finish and report its file, one that arrives before abandons it and its temporary file, so
    that no output is ever left without its report line.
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
    os.replace(tmp, target)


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
    for _ in range(100):
        tmp = temp_path(target, suffix)
        try:
            os.close(os.open(tmp, flags, 0o666))
            break
        except FileExistsError:  # pragma: no cover - astronomically unlikely
            continue
        except OSError as exc:
            raise InputError(f"{os.fspath(path)}: cannot write: {exc.strerror}") from None
    else:  # pragma: no cover
        raise InputError(f"{os.fspath(path)}: cannot create a temporary file in {directory}")
    try:
        if old_mode is not None:
            with contextlib.suppress(OSError):
                os.chmod(tmp, old_mode)
        yield tmp
        replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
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
