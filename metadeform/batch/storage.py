"""Where batch files live: local paths, or URLs of an fsspec file system (``s3://``, ``gs://``, ...).

Local paths are the common case and need nothing but the standard library. A URL (``proto://...``)
is served by `fsspec <https://filesystem-spec.readthedocs.io>`_ (and its plugin for the protocol,
e.g. s3fs for ``s3://``); the per-file work stages a URL input to a local temporary file and
uploads a local result to a URL output (object stores make an upload visible only when it is
complete, so a reader never sees a partial object).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from typing import Any

from ..errors import FormatError, InputError, MissingDependencyError, one_line, require
from ..io._atomic import atomic_output, atomic_path
from ..io._regular import open_regular

__all__ = [
    "is_url",
    "filesystem",
    "join",
    "exists",
    "sha256",
    "read_bytes",
    "write_bytes",
    "local_input",
    "local_output",
]

_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*://")
_BLOCK = 1 << 22


def is_url(path: str) -> bool:
    """True for ``proto://...`` (an fsspec URL); ``file://`` URLs count as URLs too."""
    return bool(_URL.match(path))


def filesystem(url: str) -> tuple[Any, str]:
    """The fsspec file system of a URL and the path inside it.

    Raises
    ------
    MissingDependencyError
        fsspec (or the protocol's plugin, e.g. s3fs) is not installed.
    InputError
        An unknown protocol.
    """
    fsspec = require("fsspec", f"{url}: a URL", "pip install 'metadeform[batch]'")
    try:
        return fsspec.core.url_to_fs(url)
    except ImportError as exc:  # the protocol's plugin (s3fs for s3://: the extra s3)
        extra = " (pip install 'metadeform[s3]')" if url.lower().startswith(("s3://", "s3a://")) else ""
        raise MissingDependencyError(f"{url}: {' '.join(str(exc).split())}{extra}") from None
    except ValueError as exc:
        raise InputError(f"{url}: {' '.join(str(exc).split())}") from None


def unstrip(fs: Any, path: str) -> str:
    """The URL of ``path`` on ``fs`` (fsspec listings return paths without the protocol)."""
    return str(fs.unstrip_protocol(path))


def join(base: str, rel: str) -> str:
    """``base`` / ``rel`` (``rel`` uses ``/``), for a local folder or a URL."""
    if is_url(base):
        return base.rstrip("/") + "/" + rel
    return os.path.join(base, *rel.split("/"))


def exists(path: str) -> bool:
    """True when the file exists (local path or URL)."""
    if is_url(path):
        fs, p = filesystem(path)
        return bool(fs.isfile(p))
    return os.path.isfile(path)


def _hash_stream(f: Any) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: f.read(_BLOCK), b""):
        h.update(block)
    return h.hexdigest()


def sha256(path: str) -> str:
    """sha256 of a file's bytes (hex), local path or URL.

    Raises
    ------
    FormatError
        The file cannot be read, or a local path is not a regular file (a directory, a FIFO, a
        device: never read); the message names it.
    """
    try:
        if is_url(path):
            fs, p = filesystem(path)
            with fs.open(p, "rb") as f:
                return _hash_stream(f)
        with open_regular(path) as f:
            return _hash_stream(f)
    except FormatError:  # (open_regular's own line)
        raise
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or one_line(exc)
        raise FormatError(f"{path}: cannot read ({reason})") from None


def read_bytes(path: str) -> bytes | None:
    """The bytes of a file, or None when it does not exist (local path or URL).

    Raises
    ------
    FormatError
        A local path that is not a regular file (a directory, a FIFO, a device: never read).
    """
    if is_url(path):
        fs, p = filesystem(path)
        if not fs.isfile(p):
            return None
        with fs.open(p, "rb") as f:
            return bytes(f.read())
    if not os.path.exists(path):
        return None
    with open_regular(path) as f:
        return f.read()


def _is_local(fs: Any) -> bool:
    protocol = fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,)
    return "file" in protocol


def write_bytes(path: str, data: bytes) -> None:
    """Write a whole file atomically: a temporary file and a rename (local paths and ``file://``),
    one upload (other URLs)."""
    if is_url(path):
        fs, p = filesystem(path)
        if not _is_local(fs):
            with fs.open(p, "wb") as f:
                f.write(data)
            return
        path = p
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with atomic_output(path) as f:
        f.write(data)


@contextlib.contextmanager
def local_input(path: str, staging: str | None = None) -> Iterator[str]:
    """A local path for reading ``path``: the path itself, or a temporary copy of a URL (removed
    on exit). ``staging`` is the folder for copies (default: the system's temporary folder)."""
    if not is_url(path):
        yield path
        return
    fs, p = filesystem(path)
    d = tempfile.mkdtemp(prefix="metadeform-in-", dir=staging)
    try:
        local = os.path.join(d, os.path.basename(p.rstrip("/")) or "input")
        try:
            fs.get_file(p, local)
        except (OSError, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or one_line(exc)
            raise FormatError(f"{path}: cannot read ({reason})") from None
        yield local
    finally:
        shutil.rmtree(d, ignore_errors=True)


@contextlib.contextmanager
def local_output(path: str, staging: str | None = None) -> Iterator[str]:
    """A local path for writing ``path``: the path itself (its folder created), or a temporary
    file that is uploaded to the URL when the block ends without an exception (removed either
    way)."""
    if not is_url(path):
        d = os.path.dirname(path)
        if d:
            try:
                os.makedirs(d, exist_ok=True)
            except OSError as exc:
                raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
        yield path
        return
    fs, p = filesystem(path)
    d = tempfile.mkdtemp(prefix="metadeform-out-", dir=staging)
    try:
        local = os.path.join(d, os.path.basename(p.rstrip("/")) or "output")
        yield local
        parent = p.rsplit("/", 1)[0] if "/" in p else ""
        if parent:
            with contextlib.suppress(OSError, ValueError):
                fs.makedirs(parent, exist_ok=True)
        if _is_local(fs):  # a rename, as for local paths: never a half-copied file
            with atomic_path(p, suffix=os.path.splitext(p)[1]) as tmp:
                shutil.copyfile(local, tmp)
        else:
            fs.put_file(local, p)
    finally:
        shutil.rmtree(d, ignore_errors=True)
