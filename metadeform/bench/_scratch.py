"""Where the benchmark sections that write files (``io``, ``batch``) put them, and what that is.

Both methods of such a row (metadeform and its floor) read and write the same kind of files in the
same directory, so the directory's own speed is part of both. On a disk that stalls at random (a
virtual machine's thin-provisioned disk: the same 286 MiB plain copy took 0.5 s to 2.9 s from one
run to the next here) those stalls swamp the difference being measured, so by default the files
go to a RAM file system (``/dev/shm``) when it has room: the write path is the page cache either way
and only the device's writeback (which neither method waits for) is left out. ``--work-dir`` names
another directory, a disk for instance, to measure there.
"""

from __future__ import annotations

import os
import tempfile

from ..errors import InputError

__all__ = ["resolve", "describe"]

#: The default goes to /dev/shm only with at least this much room (and half of it free in RAM).
_NEED = 8 << 30
_SHM = "/dev/shm"


def _mem_available() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def resolve(work_dir: str | os.PathLike | None = None) -> str:
    """The directory for the benchmarks' files.

    Parameters
    ----------
    work_dir : path, optional
        An existing writable directory. None: ``/dev/shm`` when it is a writable directory with
        8 GiB free and twice that in available memory, else the system's temporary directory.

    Raises
    ------
    InputError
        If ``work_dir`` is not a writable directory.
    """
    if work_dir is not None:
        path = os.fspath(work_dir)
        if not os.path.isdir(path):
            raise InputError(f"work_dir: no such directory {path}")
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(f"work_dir: cannot write in {path}")
        return path
    try:
        st = os.statvfs(_SHM)
        room = st.f_bavail * st.f_frsize
    except OSError:
        room = 0
    if room >= _NEED and _mem_available() >= 2 * _NEED and os.access(_SHM, os.W_OK | os.X_OK):
        return _SHM
    return tempfile.gettempdir()


def describe(path: str) -> str:
    """``path`` and the type of the file system it is on (from ``/proc/mounts``), e.g.
    ``"/dev/shm (tmpfs)"``; the path alone where the mounts cannot be read."""
    real = os.path.realpath(path)
    best, kind = "", ""
    try:
        with open("/proc/mounts") as f:
            for line in f:
                parts = line.split()
                if len(parts) < 3:
                    continue
                mnt = parts[1].replace("\\040", " ")
                inside = real == mnt or real.startswith(mnt.rstrip("/") + "/")
                if inside and len(mnt) >= len(best):
                    best, kind = mnt, parts[2]
    except OSError:
        pass
    return f"{path} ({kind})" if kind else path
