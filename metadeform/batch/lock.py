"""The OUTDIR lock: one batch at a time writes into a folder.

A batch holds an OS file lock (``flock``, exclusive) on ``OUTDIR/.metadeform/lock`` from before it
writes anything until its report is written and its temporary files are swept; a second batch into
the same OUTDIR (from this machine, or another one that shares the folder and its locks) fails at
once with one line naming the running batch. The lock belongs to the open file, so it ends with
the process holding it, however that ends (SIGKILL, a machine lost): a lock whose holder died is
simply taken. The file's content is information only: the holder's pid, host and start time, and
the folders its outputs go to (relative to OUTDIR). A batch that ends empties it; a batch that
finds it filled when it takes the lock knows that the previous one died, and removes the
temporary files that one left in its folders (:func:`metadeform.batch.engine.sweep`).

With Dask the lock is held by the client (the process that runs :func:`metadeform.batch.run`);
an OUTDIR that is a URL of an object store (``s3://``) has no lock (a ``file://`` URL has its
local folder's).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import time
import warnings
from typing import Any

from ..errors import InputError, MetadeformWarning
from . import storage
from .cache import CACHE_DIR

__all__ = ["OutdirLock", "LOCK_NAME"]

#: The lock file, relative to OUTDIR.
LOCK_NAME = f"{CACHE_DIR}/lock"

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock
    fcntl = None  # type: ignore[assignment]


def _local(out_dir: str) -> str | None:
    """The local folder of OUTDIR (a path, or a ``file://`` URL's path); None for other URLs."""
    if not storage.is_url(out_dir):
        return out_dir
    if out_dir.lower().startswith("file://"):
        return str(storage.filesystem(out_dir)[1])
    return None


class OutdirLock:
    """The lock of one OUTDIR.

    Parameters
    ----------
    out_dir : str
        OUTDIR (an absolute path, or a URL).

    Attributes
    ----------
    path : str or None
        The lock file (None: OUTDIR has no lock).
    previous : dict or None
        What the lock file held when this batch took it: the record of a batch that died
        holding it (its ``folders`` hold its temporary files), or None.
    """

    def __init__(self, out_dir: str):
        self.out_dir = out_dir
        local = None if fcntl is None else _local(out_dir)
        self.path = None if local is None else os.path.join(local, *LOCK_NAME.split("/"))
        self.previous: dict[str, Any] | None = None
        self._fd: int | None = None
        self._fresh = False  # taken by acquire() rather than already held since probe()

    @property
    def held(self) -> bool:
        return self._fd is not None

    @property
    def fresh(self) -> bool:
        """True when :meth:`acquire` took the lock (no earlier :meth:`probe` held it)."""
        return self._fresh

    def probe(self) -> None:
        """Before anything is written: when the lock file exists, take the lock now (writing
        nothing), or fail at once if a running batch holds it.

        Raises
        ------
        InputError
            Another batch holds the lock (the message names its pid, host and start time).
        """
        if self.path is None or self.held:
            return
        try:
            fd = os.open(self.path, os.O_RDWR)
        except FileNotFoundError:
            return
        except OSError as exc:
            raise InputError(f"{self.path}: cannot open the OUTDIR lock: {exc.strerror or exc}") from None
        self._take(fd)

    def acquire(self, folders: list[str] | tuple[str, ...] = ()) -> None:
        """Take the lock (making ``.metadeform/``) and write this batch's record into it.

        Parameters
        ----------
        folders : sequence of str
            The folders of this batch's outputs, relative to OUTDIR (``"."``, ``"a/b"``).

        Raises
        ------
        InputError
            Another batch holds the lock, or the lock file cannot be made.
        """
        if self.path is None:
            return
        if not self.held:
            try:
                os.makedirs(os.path.dirname(self.path), exist_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise InputError(f"{self.path}: cannot make the OUTDIR lock: {exc.strerror or exc}") from None
            self._take(fd)
            self._fresh = True
        if self._fd is None:  # a file system without locks
            return
        self.previous = self._read(self._fd)
        record = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S %z"),
            "folders": sorted(set(folders)),
        }
        self._write(json.dumps(record) + "\n")

    def release(self) -> None:
        """Empty the lock file (a batch that ended) and release the lock."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    # -- helpers ----------------------------------------------------------------------------------
    def _take(self, fd: int) -> None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = self._read(fd)
            os.close(fd)
            raise InputError(
                f"{self.out_dir}: another batch is writing into this OUTDIR ({_who(holder)}); "
                "wait for it to end, or choose another OUTDIR"
            ) from None
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                warnings.warn(
                    f"{self.out_dir}: its file system has no file locks ({exc.strerror}): nothing stops "
                    "another batch from writing into this OUTDIR meanwhile",
                    MetadeformWarning,
                    stacklevel=3,
                )
                self.path = None
                return
            raise InputError(f"{self.path}: cannot lock the OUTDIR: {exc.strerror or exc}") from None
        self._fd = fd

    @staticmethod
    def _read(fd: int) -> dict[str, Any] | None:
        try:
            data = os.pread(fd, 1 << 20, 0)
        except OSError:
            return None
        with contextlib.suppress(ValueError, UnicodeDecodeError):
            doc = json.loads(data.decode("utf-8"))
            if isinstance(doc, dict):
                return doc
        return None

    def _write(self, text: str) -> None:
        assert self._fd is not None
        data = text.encode("utf-8")
        with contextlib.suppress(OSError):  # information only: a full disk does not stop the batch
            os.ftruncate(self._fd, 0)
            os.pwrite(self._fd, data, 0)

    def __enter__(self) -> OutdirLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _who(holder: dict[str, Any] | None) -> str:
    """``pid 1234 on host, started 2025-01-02 13:45:07 +0100`` (what the lock file says)."""
    if not holder:
        return "its pid not recorded yet"
    pid = holder.get("pid", "?")
    host = f" on {holder['host']}" if holder.get("host") and holder.get("host") != socket.gethostname() else ""
    started = f", started {holder['started']}" if holder.get("started") else ""
    return f"pid {pid}{host}{started}"
