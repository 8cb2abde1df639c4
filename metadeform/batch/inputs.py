"""The files of a batch: inputs named as files, folders and glob patterns, and the outputs that
mirror their relative paths under OUTDIR.

* A **file** is taken as it is, whatever its extension (a file metadeform cannot read is reported
  as failed, with the reason); its output is ``OUTDIR/<file name>``.
* A **folder** gives the files directly inside it (every level below with ``recursive``) whose
  extension metadeform reads (:data:`metadeform.io.EXTENSIONS`); hidden files and folders (names
  starting with ``.``) are left out. Outputs keep the paths relative to the folder:
  ``scans/a/t1.ply`` -> ``OUTDIR/a/t1.ply`` for the folder ``scans``.
* A **glob pattern** (``*``, ``?``, ``[...]``; ``**`` matches any number of folders) is expanded by
  metadeform itself (quote it in the shell); matched files with a readable extension are taken,
  matched folders are expanded as folders. Outputs keep the paths relative to the pattern's
  leading folders without wildcards: ``scans/**/*.ply`` -> ``OUTDIR/<path below scans>``.
* A URL (``s3://bucket/scans/``, ``s3://bucket/scans/*.ply``) is listed through fsspec in the same
  way.

Files inside OUTDIR are never taken from folders or patterns, the same file named twice is taken
once, and two inputs that would be written to the same output, or an output that would be its
own input, are errors before anything starts. Folders (``recursive``) and ``**`` follow symbolic
links to folders, each folder once (by its device and inode): a loop of links ends where it
closes.

Only regular files are read: a FIFO, a device or a socket, named or found, is an item with
:attr:`Item.skip` set (``is a FIFO, not a regular file``), reported as ``skipped`` and never
opened (a FIFO would block the batch; :mod:`metadeform.io._regular`). ``format`` replaces the extension of every output
(a conversion, see :func:`metadeform.process.deform_file`).

Only files that are point clouds by their content are deformed: a local text file (``.txt``,
``.xyz``, ``.pts``, ``.csv``) must hold numeric columns throughout, or declare its columns (a
``# columns:`` line), unless ``columns`` are given (``--columns``); prose (a ``README.txt``) or
notes with words among their numbers are items with :attr:`Item.skip` set, which the batch
reports as ``skipped`` and leaves alone (:func:`metadeform.io.xyz.looks_like_points`: the file's
first 64 KiB and four samples of the rest).
"""

from __future__ import annotations

import fnmatch
import glob
import os
import posixpath
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from .. import io
from ..errors import FormatError, InputError
from ..io._regular import refusal
from . import storage

__all__ = ["Item", "NOT_POINTS", "expand", "output_extension"]


@dataclass(frozen=True)
class Item:
    """One input file of a batch and its output.

    Attributes
    ----------
    source : str
        The input as the report names it: as given, or as found in a folder or by a pattern.
    path : str
        What the workers read: an absolute path or a URL.
    rel : str
        The output's path relative to OUTDIR, with ``/`` separators (the report's ``output``).
    output : str
        What the workers write: an absolute path or a URL.
    skip : str or None
        Why the batch does not deform the file (``"not a point cloud ..."``, ``"is a FIFO, not a
        regular file"``), or None.
    """

    source: str
    path: str
    rel: str
    output: str
    skip: str | None = None


#: The reason of an item that is not a point cloud by its content.
NOT_POINTS = (
    "not a point cloud (text that is not numeric columns x y z ...; --columns or a '# columns:' line declares them)"
)


def output_extension(format: str | None) -> str | None:
    """The output extension for ``format`` (``"las"``, ``".las"``), checked; None keeps each input's.

    Raises
    ------
    InputError
        An extension metadeform cannot write (the message lists the supported ones).
    """
    if format is None:
        return None
    if not isinstance(format, str) or not format.strip(". "):
        raise InputError(f"format: expected a file extension such as ply or las, got {format!r}")
    ext = "." + format.strip().lstrip(".").lower()
    if ext not in io.EXTENSIONS and ext[1:] in io.FORMATS:  # a format's name: "copc" -> ".copc.laz"
        ext = io.FORMATS[ext[1:]].extensions[0]
    try:
        io.format_of("output" + ext, what="write")
    except FormatError:
        raise InputError(f"format: cannot write {ext} files; supported: {', '.join(io.EXTENSIONS)}") from None
    return ext


def _readable(name: str) -> bool:
    return os.path.splitext(name)[1].lower() in io.EXTENSIONS


def _hidden(name: str) -> bool:
    return os.path.basename(name.rstrip("/")).startswith(".")


def _glob_base(pattern: str, sep: str) -> str:
    """The leading components of a pattern that have no wildcard (``"."`` or ``""`` if none)."""
    parts = pattern.split(sep)
    lead: list[str] = []
    for part in parts[:-1]:
        if glob.has_magic(part):
            break
        lead.append(part)
    if not lead:
        return "" if sep == "/" and pattern.startswith("/") else "."
    base = sep.join(lead)
    return base or sep


class _Collector:
    """Gathers items in order, dropping duplicates and checking outputs."""

    def __init__(self, out_dir: str, ext: str | None, columns: object = None):
        self.columns = columns
        self.out_dir = out_dir
        self.out_real = None if storage.is_url(out_dir) else os.path.realpath(out_dir)
        self.ext = ext
        self.items: list[Item] = []
        self._seen: set[str] = set()
        self._by_rel: dict[str, Item] = {}

    def inside_out_dir(self, path: str) -> bool:
        if self.out_real is None or storage.is_url(path):
            return False
        real = os.path.realpath(path)
        return real == self.out_real or real.startswith(self.out_real.rstrip(os.sep) + os.sep)

    def skip(self, path: str) -> str | None:
        """Why a file is not deformed: a local path that is not a regular file (its ``stat``;
        nothing is opened), a local text file that is not point columns by its content; or None."""
        if storage.is_url(path):
            return None
        try:
            why = refusal(os.stat(path).st_mode)
        except OSError:  # missing, a loop of links, unreadable: the worker reports why
            return None
        if why is not None:
            return why
        if io.EXTENSIONS.get(os.path.splitext(path)[1].lower()) != "xyz":
            return None
        from ..io.xyz import looks_like_points

        try:
            return None if looks_like_points(path, self.columns) else NOT_POINTS
        except OSError:  # unreadable: the worker reports why
            return None

    def add(self, source: str, path: str, rel: str) -> None:
        key = path if storage.is_url(path) else os.path.realpath(path)
        if key in self._seen:
            return
        self._seen.add(key)
        rel = rel.replace(os.sep, "/")
        if self.ext is not None:
            rel = io.split_extension(rel)[0] + self.ext
        output = storage.join(self.out_dir, rel)
        other = self._by_rel.get(rel)
        if other is not None:
            raise InputError(
                f"{other.source} and {source}: both would be written to {output}; "
                "run them as separate batches or into separate folders"
            )
        if not storage.is_url(path) and not storage.is_url(output) and os.path.realpath(output) == key:
            raise InputError(f"{source}: its output {output} is the file itself; choose another OUTDIR")
        item = Item(source, path, rel, output, self.skip(path))
        self._by_rel[rel] = item
        self.items.append(item)


def _dir_key(path: str) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _walk(folder: str, recursive: bool, c: _Collector) -> Iterator[str]:
    """Files of a local folder with a readable extension, not hidden, OUTDIR left out (every level
    below with ``recursive``: symbolic links to folders followed, each folder once). Anything that
    is not a folder is given, the files that are not regular too (:meth:`_Collector.skip`)."""
    seen: set[tuple[int, int]] = set()
    stack = [folder]
    while stack:
        d = stack.pop()
        key = _dir_key(d)
        if key is None or key in seen:  # a loop of links, or a folder reached twice
            continue
        seen.add(key)
        try:
            entries = sorted(os.scandir(d), key=lambda e: e.name)
        except OSError as exc:
            if d == folder:
                raise InputError(f"{folder}: cannot list: {exc.strerror or exc}") from None
            continue  # a folder below that cannot be listed (as os.walk does)
        below = []
        for e in entries:
            if _hidden(e.name) or c.inside_out_dir(e.path):
                continue
            try:
                is_dir = e.is_dir()  # (follows links; False for a loop of links)
            except OSError:
                is_dir = False
            if is_dir:
                if recursive:
                    below.append(e.path)
            elif _readable(e.name):
                yield e.path
        stack.extend(reversed(below))


def _glob(pattern: str) -> list[str]:
    """The local paths a glob pattern matches, as :func:`glob.glob` (``recursive=True``) gives
    them (``*`` and ``?`` match no leading dot; ``**`` alone in a part is any number of
    folders, hidden ones left out), sorted; ``**`` follows links to folders, each once."""
    sep = os.sep
    parts = pattern.split(sep)
    if parts[0] == "":  # an absolute pattern
        paths, parts = [sep], parts[1:]
    else:
        paths = [""]

    def join(base: str, name: str) -> str:
        return name if not base else (base + name if base.endswith(sep) else base + sep + name)

    def listing(base: str) -> list[os.DirEntry]:
        try:
            return sorted(os.scandir(base or os.curdir), key=lambda e: e.name)
        except OSError:
            return []

    def is_dir(e: os.DirEntry) -> bool:
        try:
            return e.is_dir()
        except OSError:
            return False

    def folders(base: str) -> list[str]:  # base and every non-hidden folder below it, each once
        out, seen, stack = [], set(), [base]
        while stack:
            d = stack.pop()
            key = _dir_key(d or os.curdir)
            if key is None or key in seen:
                continue
            seen.add(key)
            out.append(d)
            stack.extend(reversed([join(d, e.name) for e in listing(d) if not _hidden(e.name) and is_dir(e)]))
        return out

    for k, part in enumerate(parts):
        last = k == len(parts) - 1
        found: list[str] = []
        for base in paths:
            if part == "**":
                below = folders(base)
                if last:  # "a/**": the folders, and the files in them
                    files = [join(d, e.name) for d in below for e in listing(d) if not _hidden(e.name)]
                    found += [d for d in below if d] + [f for f in files if not os.path.isdir(f)]
                else:
                    found += below
            elif glob.has_magic(part):
                for e in listing(base):
                    if (_hidden(e.name) and not part.startswith(".")) or not fnmatch.fnmatch(e.name, part):
                        continue
                    if last or is_dir(e):
                        found.append(join(base, e.name))
            elif part == "" and last:  # a trailing separator: folders only
                found += [base] if os.path.isdir(base or os.curdir) else []
            else:
                p = join(base, part)
                if os.path.lexists(p) if last else os.path.isdir(p):
                    found.append(p)
        paths = list(dict.fromkeys(found))
    return sorted(p for p in paths if p)


def _has_subfolders(folder: str) -> bool:
    try:
        return any(e.is_dir() and not _hidden(e.name) for e in os.scandir(folder))
    except OSError:
        return False


def _local(spec: str, recursive: bool, c: _Collector) -> list[tuple[str, str, str]]:
    """(source, path, rel) of the files a local input names."""
    if glob.has_magic(spec):
        base = _glob_base(spec, os.sep)
        found: list[tuple[str, str, str]] = []
        for m in _glob(spec):
            if c.inside_out_dir(m):
                continue
            if os.path.isdir(m):
                inside = [(p, os.path.abspath(p), os.path.relpath(p, base)) for p in _walk(m, recursive, c)]
                found += sorted(inside, key=lambda f: f[2].split(os.sep))
            elif _readable(m):
                found.append((m, os.path.abspath(m), os.path.relpath(m, base)))
        if not found:
            raise InputError(f"{spec}: matches no file that metadeform reads ({', '.join(io.EXTENSIONS)})")
        return found
    if os.path.isdir(spec):
        if c.inside_out_dir(spec):
            raise InputError(f"{spec}: is OUTDIR or inside it; choose another OUTDIR (inputs are never modified)")
        found = [(p, os.path.abspath(p), os.path.relpath(p, spec)) for p in _walk(spec, recursive, c)]
        found.sort(key=lambda f: f[2].split(os.sep))
        if not found:
            hint = " (use -r for the folders inside)" if not recursive and _has_subfolders(spec) else ""
            raise InputError(f"{spec}: no file that metadeform reads in this folder{hint}")
        return found
    if os.path.lexists(spec):
        return [(spec, os.path.abspath(spec), os.path.basename(spec))]
    raise InputError(f"{spec}: no such file or folder")


def _remote(spec: str, recursive: bool) -> list[tuple[str, str, str]]:
    """(source, path, rel) of the files a URL names, listed through fsspec."""
    fs, p = storage.filesystem(spec)

    def folder(d: str, base: str) -> list[tuple[str, str, str]]:
        out = []
        for f in sorted(fs.find(d, maxdepth=None if recursive else 1)):
            below = f[len(d.rstrip("/")) + 1 :]
            if _readable(f) and not any(_hidden(part) for part in below.split("/")):
                url = storage.unstrip(fs, f)
                out.append((url, url, posixpath.relpath(f, base)))
        return out

    try:
        if glob.has_magic(p):
            base = _glob_base(p, "/")
            found: list[tuple[str, str, str]] = []
            for m in sorted(fs.glob(p)):
                if fs.isdir(m):
                    found += folder(m, base)
                elif _readable(m):
                    url = storage.unstrip(fs, m)
                    found.append((url, url, posixpath.relpath(m, base)))
            if not found:
                raise InputError(f"{spec}: matches no file that metadeform reads")
            return found
        if fs.isdir(p):
            found = folder(p, p)
            if not found:
                raise InputError(f"{spec}: no file that metadeform reads in this folder")
            return found
        if fs.isfile(p):
            return [(spec, spec, posixpath.basename(p.rstrip("/")))]
    except InputError:
        raise
    except (OSError, ValueError) as exc:
        raise InputError(f"{spec}: cannot list: {' '.join(str(exc).split()) or type(exc).__name__}") from None
    raise InputError(f"{spec}: no such file or folder")


def expand(
    inputs: Sequence[str | os.PathLike] | str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    recursive: bool = False,
    format: str | None = None,
    columns: object = None,
) -> list[Item]:
    """Expand the inputs of a batch into files and their outputs.

    Parameters
    ----------
    inputs : str, os.PathLike or sequence of them
        Files, folders, glob patterns or URLs (see the module docstring).
    out_dir : str or os.PathLike
        OUTDIR, a folder or a URL (it need not exist yet).
    recursive : bool
        Also take the files of the folders inside the named folders (``-r``).
    format : str, optional
        Output extension for every file (``"las"``); default: each input's own.
    columns : str or sequence of str, optional
        The text inputs' column names (``--columns``): every text file is then taken as points.

    Returns
    -------
    list of Item
        In the order of ``inputs``; the files of a folder or a pattern sorted by their path.

    Raises
    ------
    InputError
        A path that does not exist, a folder or a pattern with no file metadeform reads, two
        inputs with the same output, an output that is its own input, or no input at all.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    specs = [os.fspath(x) for x in inputs]
    if not specs:
        raise InputError("inputs: no input files, folders or patterns")
    out = os.fspath(out_dir)
    out = out.rstrip("/") if storage.is_url(out) else os.path.abspath(out)
    c = _Collector(out, output_extension(format), columns)
    for spec in specs:
        if not spec:
            raise InputError("inputs: an empty path")
        for source, path, rel in _remote(spec, recursive) if storage.is_url(spec) else _local(spec, recursive, c):
            c.add(source, path, rel)
    return c.items
