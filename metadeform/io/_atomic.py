"""Atomic file output: write to a temporary file next to the target, then rename it."""

from __future__ import annotations

import contextlib
import os
import secrets
from typing import IO, Iterator

from ..errors import InputError

__all__ = ["atomic_output"]


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file in ``path``'s directory; on success rename it onto ``path``.

    The target is replaced with :func:`os.replace` only when the ``with`` block ends without an
    exception, so readers never see a half-written file and a failed write leaves the previous
    target (if any) untouched. On any exception (including ``KeyboardInterrupt``) the temporary
    file is removed. Writing onto the file that was read is safe: the old file is replaced, never
    modified in place. A symbolic link at ``path`` is written through (its target is replaced).
    An existing target's permission bits are kept.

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
    target = os.path.realpath(os.fspath(path))
    if os.path.isdir(target):
        raise InputError(f"{os.fspath(path)}: cannot write: is a directory")
    directory = os.path.dirname(target) or "."
    base = os.path.basename(target)
    try:
        old_mode = os.stat(target).st_mode & 0o7777
    except OSError:
        old_mode = None
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = os.path.join(directory, f".{base}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:  # pragma: no cover - astronomically unlikely
            continue
        except OSError as exc:
            raise InputError(f"{os.fspath(path)}: cannot write: {exc.strerror}") from None
    else:  # pragma: no cover
        raise InputError(f"{os.fspath(path)}: cannot create a temporary file in {directory}")
    owned = False  # True once the file object owns (and will close) fd
    try:
        if old_mode is not None:
            with contextlib.suppress(OSError):
                os.chmod(tmp, old_mode)
        if mode == "wb":
            f = os.fdopen(fd, "wb")
        else:
            f = os.fdopen(fd, "w", encoding="utf-8", newline="")
        owned = True
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        if not owned:
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
