"""Read and write point clouds, meshes and scans, keeping every attribute of the file.

>>> from metadeform import io
>>> geom = io.read("bunny.ply")                           # doctest: +SKIP
>>> io.write(geom.with_points(deform(geom.points)), "out.ply")  # doctest: +SKIP

The formats, chosen by extension (or ``format=``), are listed in :data:`FORMATS`, one module each
(see :mod:`metadeform.io._format` for what a format provides).

Writing a geometry back in its own format keeps everything the file holds (other properties and
elements, faces, comments, header, layout) and the exact bytes of unchanged values; changed
coordinates are stored in the file's precision. Writing it in another format carries the points,
normals, faces and every per-point attribute the target can hold, with its type; what the target
cannot hold is an error that lists it, unless ``drop_attributes=True`` (then it is dropped and
named in a :class:`~metadeform.errors.MetadeformWarning`). Output is written to a temporary file in
the target directory and renamed onto the target, so a failed write leaves nothing behind and the
input is never modified.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from typing import Any

from ..errors import FormatError, InputError, MetadeformWarning, one_line
from . import npy, obj, ply, xyz
from ._atomic import atomic_output, atomic_path
from ._format import DEFAULT_CHUNK, Chunk, ChunkReader, ChunkWriter, Format, Records
from ._geometry import Geometry
from ._regular import check_regular, not_regular
from .shapes import load_mesh, load_points

__all__ = [
    "Geometry",
    "Format",
    "Chunk",
    "Records",
    "ChunkReader",
    "ChunkWriter",
    "read",
    "write",
    "open",
    "format_of",
    "split_extension",
    "atomic_output",
    "atomic_path",
    "load_mesh",
    "load_points",
    "EXTENSIONS",
    "FORMATS",
    "DEFAULT_CHUNK",
]


def _formats() -> dict[str, Format]:
    table = [npy.FORMAT, xyz.FORMAT, ply.FORMAT, obj.FORMAT]
    for name in ("las", "pcd", "e57", "mesh", "npz"):  # formats whose modules use optional libraries
        try:
            mod = __import__(f"{__name__}.{name}", fromlist=["FORMATS"])
        except ModuleNotFoundError as exc:  # pragma: no cover - a module not written yet
            if exc.name != f"{__name__}.{name}":
                raise
            continue
        table += list(getattr(mod, "FORMATS", None) or [mod.FORMAT])
    return {f.name: f for f in table}


#: Format name -> :class:`Format`.
FORMATS: dict[str, Format] = _formats()
#: File extension -> format name.
EXTENSIONS: dict[str, str] = {ext: f.name for f in FORMATS.values() for ext in f.extensions}


def split_extension(path: str | os.PathLike) -> tuple[str, str]:
    """``(stem, extension)`` of a path as the format table reads it: a double extension of a format
    (``.copc.laz``) whole, else :func:`os.path.splitext`'s."""
    p = os.fspath(path)
    for ext in EXTENSIONS:
        if ext.count(".") > 1 and p.lower().endswith(ext) and len(os.path.basename(p)) > len(ext):
            return p[: -len(ext)], p[-len(ext) :]
    return os.path.splitext(p)


def format_of(path: str | os.PathLike, format: str | None = None, what: str = "read") -> Format:
    """The :class:`Format` of a path (by extension), or of ``format``.

    Raises
    ------
    FormatError
        A directory; for reading, any file that is not a regular file (a FIFO, a device, a
        socket); an extension no format has (the message lists the supported ones).
    InputError
        An unknown ``format``.
    """
    p = os.fspath(path)
    if format is not None:
        if format not in FORMATS:
            raise InputError(f"format: expected one of {', '.join(FORMATS)}, got {format!r}")
        return FORMATS[format]
    refused = None
    if what == "read":  # a FIFO, a device, a socket, a directory: refused before anything opens it
        with contextlib.suppress(OSError):  # (a missing file: the extension's error, or the reader's)
            refused = not_regular(p, os.stat(p).st_mode)
    elif os.path.isdir(p):
        refused = f"{p}: is a directory, not a file"
    if refused is not None:
        raise FormatError(refused)
    ext = split_extension(p)[1].lower()
    if ext not in EXTENSIONS:
        shown = f"extension {ext!r}" if ext else "no extension"
        raise FormatError(f"{p}: cannot {what} a file with {shown}; supported: {', '.join(EXTENSIONS)}")
    return FORMATS[EXTENSIONS[ext]]


def _check_readable(path: str) -> None:
    """Refuse what is not a regular file, by its ``stat`` (nothing is opened: a FIFO would block),
    and a file this process may not read (:mod:`metadeform.io._regular`)."""
    check_regular(path)
    if not os.access(path, os.R_OK):
        raise FormatError(f"{path}: cannot read: permission denied")


def read(path: str | os.PathLike, format: str | None = None, **options: Any) -> Geometry:
    """Read the points (and normals, faces, attributes) of a file.

    Parameters
    ----------
    path : str or os.PathLike
        Input file; the format comes from its extension (see :data:`FORMATS`).
    format : str, optional
        Format name to use instead of the extension's.
    **options
        Options of the format's reader (e.g. ``columns=["x", "y", "z", "nx", "ny", "nz"]`` for
        text columns).

    Returns
    -------
    Geometry
        ``points`` is an (N, 3) float32 or float64 ndarray in world units, in the precision the
        file stores (text formats: float64); ``normals`` (N, 3) or None; ``faces`` (F, 3) int64
        or None; ``attributes`` every other per-point value. The geometry remembers the file's
        content, so :func:`write` can write it back with everything.

    Raises
    ------
    FormatError
        If the file is missing, unreadable, of an unsupported extension, or broken (truncated
        data, bad header, missing x/y/z, counts that do not match the data, unparsable numbers).
        The one-line message names the path and the problem.
    """
    p = os.fspath(path)
    fmt = format_of(p, format)
    _check_readable(p)
    try:
        return fmt.read(p, **options)
    except (FormatError, InputError):
        raise
    except TypeError as exc:
        if options and "unexpected keyword" in str(exc):
            raise InputError(f"{', '.join(options)}: not an option of the {fmt.name} reader") from None
        raise FormatError(f"{p}: cannot read as {fmt.name}: {' '.join(str(exc).split())}") from None
    except (ValueError, IndexError, OverflowError, KeyError, EOFError) as exc:
        msg = one_line(exc)
        raise FormatError(f"{p}: cannot read as {fmt.name}: {msg}") from None
    except OSError as exc:
        raise FormatError(f"{p}: cannot read: {exc.strerror or exc}") from None


def _formats_holding(geometry: Geometry, items: list[str]) -> list[str]:
    """The names of the formats (in :data:`FORMATS` order) whose write of ``geometry`` keeps all of
    ``items`` (names as a format's ``lost`` gives them): the geometry's own format, which writes
    it back with its state, and every format whose fresh write loses none of them (its ``lost``;
    ``extras`` have no fresh form)."""
    want = set(items)
    out = []
    for fmt in FORMATS.values():
        if fmt.holds_state_of(geometry):
            out.append(fmt.name)
            continue
        if want & set(geometry.extras):
            continue
        try:
            lost = fmt.lost(geometry)
        except (FormatError, InputError):  # a format that cannot take this geometry at all
            continue
        if not want & set(lost):
            out.append(fmt.name)
    return out


def write(
    geometry: Geometry, path: str | os.PathLike, format: str | None = None, *, drop_attributes: bool = False
) -> list[str]:
    """Write a geometry to a file, atomically.

    Parameters
    ----------
    geometry : Geometry
        Typically ``read(...)`` or ``read(...).with_points(new_points)``. Its current ``points``
        (and ``normals``) are written.
    path : str or os.PathLike
        Output file; the format comes from its extension. It may be the file that was read.
    format : str, optional
        Format name to use instead of the extension's.
    drop_attributes : bool
        In a conversion, drop what the target cannot hold (with a warning naming it) instead of
        refusing.

    Returns
    -------
    list of str
        What was dropped (empty unless ``drop_attributes``).

    Notes
    -----
    When the output format is the one the geometry was read from, the output is the input file
    with only the changed coordinates replaced: every other attribute is kept, byte for byte.
    Otherwise the target format's fresh writer gets points, normals, faces and attributes.

    Raises
    ------
    InputError
        If ``geometry`` is not a Geometry, its arrays do not match the file it was read from, or
        the output cannot be created.
    FormatError
        If the extension is not supported, or the target cannot hold part of the geometry (the
        message lists it) and ``drop_attributes`` is False.
    """
    if not isinstance(geometry, Geometry):
        raise InputError(f"geometry: expected a metadeform.io.Geometry, got {type(geometry).__name__}")
    p = os.fspath(path)
    fmt = format_of(p, format, "write")
    # Re-validate what the caller may have changed in place (shapes, row counts, dtypes).
    geometry = Geometry(
        geometry.points,
        geometry.normals,
        geometry.faces,
        attributes=geometry.attributes,
        extras=geometry.extras,
        metadata=geometry.metadata,
        loose_normals=geometry.loose_normals,
        format=geometry.format,
        source=geometry.source,
        _state=geometry._state,
    )
    dropped: list[str] = []
    same = fmt.holds_state_of(geometry)  # the one place that decides same-format or fresh
    if not same:
        lost = list(dict.fromkeys(fmt.lost(geometry) + list(geometry.extras)))
        if lost and not drop_attributes:
            src = f" of {geometry.source}" if geometry.source else ""
            holders = _formats_holding(geometry, lost)
            where = f"write a format that holds them ({', '.join(holders)})" if holders else "no format holds them all"
            raise FormatError(
                f"{p}: the {fmt.name} format cannot hold {', '.join(lost)}{src}; {where}, "
                "or drop them with --drop-attributes"
            )
        if lost:
            warnings.warn(
                f"{p}: dropped {', '.join(lost)} (the {fmt.name} format cannot hold them)",
                MetadeformWarning,
                stacklevel=2,
            )
            dropped = lost
        geometry = geometry.without(lost)
    ext = os.path.splitext(p)[1]
    writer = (fmt.write_same if same else fmt.write_fresh) or fmt.write  # write: a format that decides itself
    assert writer is not None  # Format.__post_init__
    with atomic_path(p, suffix=ext) as tmp:
        writer(geometry, tmp)
    return dropped


def open(path: str | os.PathLike, format: str | None = None, **options: Any) -> ChunkReader:
    """Open a file for streaming: a :class:`ChunkReader` whose ``chunks()`` yields consecutive
    :class:`Chunk` objects in bounded memory and whose ``writer(out)`` writes a same-format copy
    chunk by chunk (atomically), keeping everything else of the file.

    Formats without a streaming reader are read whole and served as one chunk.

    >>> with io.open("tile.las") as src, src.writer("out.las") as dst:   # doctest: +SKIP
    ...     for chunk in src.chunks():
    ...         dst.write(chunk, deformer(chunk.points))
    """
    from ._whole import WholeFileReader

    p = os.fspath(path)
    fmt = format_of(p, format)
    _check_readable(p)
    if fmt.open is None:
        return WholeFileReader(read(p, format, **options), fmt)
    try:
        return fmt.open(p, **options)
    except (FormatError, InputError):
        raise
    except (ValueError, IndexError, OverflowError, KeyError, EOFError) as exc:
        msg = one_line(exc)
        raise FormatError(f"{p}: cannot read as {fmt.name}: {msg}") from None
    except OSError as exc:
        raise FormatError(f"{p}: cannot read: {exc.strerror or exc}") from None
