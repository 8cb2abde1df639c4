"""The contract of a file format: what each ``io/<format>.py`` module provides to the loader table.

Every format module defines one :class:`Format` (module attribute ``FORMAT``) and
:mod:`metadeform.io` dispatches on it by extension:

* ``read(path) -> Geometry``: the whole file. The geometry carries the vertex positions, normals,
  faces, every other per-point attribute (:attr:`Geometry.attributes`) and, in ``_state``, what a
  same-format write needs to keep the rest of the file (header, other elements, layout).
* ``write_same(geometry, path)``: write back a geometry read from this format (or one of its
  ``variants``), with everything the file held (its ``_state``): :func:`metadeform.io.write` calls
  it when ``geometry.format`` is the format's and the geometry has its state.
* ``write_fresh(geometry, path)``: write any other geometry from its points, normals, faces,
  attributes and the format's own :attr:`Geometry.metadata` items; the geometry it gets has no
  ``_state`` and nothing the format cannot hold (the dispatcher drops or refuses that first).

  Both write a file at ``path``: the dispatcher passes a temporary path in the target's
  directory, with the target's extension, and renames it when the call returns. The dispatcher
  alone decides which of the two to call. (A format may instead give one ``write(geometry,
  path)`` that decides itself, as formats did before; the dispatcher then calls that.)
* ``lost(geometry) -> list[str]``: what a fresh write of ``geometry`` cannot hold, as names
  (attribute names, ``"normals"``, ``"faces"``, and the keys of :attr:`Geometry.metadata` outside
  the prefixes it holds: its own ``"<name>/"``, every key for npz; see :func:`lost_except`); the
  dispatcher refuses the conversion with these names, or drops them with a warning when asked
  (``drop_attributes=True``).
* ``open(path) -> ChunkReader`` (optional): the streaming reader, for files larger than memory;
  formats without one are read whole. A reader whose points are fixed-size records may also offer
  ranged access (:class:`RangedReader`), for writing one file from several processes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, Self, runtime_checkable

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    from ._geometry import Geometry

__all__ = [
    "Format",
    "Chunk",
    "ChunkReader",
    "ChunkWriter",
    "CommittingWriter",
    "RangedReader",
    "DEFAULT_CHUNK",
    "Records",
    "LazyAttributes",
    "bytes_format",
    "check_records",
    "lost_except",
    "lost_metadata",
    "point_range",
]

#: Points per chunk of the streaming readers (bounds the memory of one chunk: ~100 MB for
#: float64 points with normals and their Jacobians).
DEFAULT_CHUNK = 1 << 20


@dataclass(frozen=True)
class Format:
    """One file format of :mod:`metadeform.io` (see the module docstring)."""

    name: str
    extensions: tuple[str, ...]
    read: Callable[..., Geometry]
    #: The one writer of a format that decides same-format versus fresh itself (the contract
    #: before ``write_same``/``write_fresh``); None where the format gives those two.
    write: Callable[[Geometry, str], None] | None
    lost: Callable[[Geometry], list[str]]
    open: Callable[..., ChunkReader] | None = None
    #: One line for ``metadeform deform --help`` and the README's table.
    description: str = ""
    #: Other ``Geometry.format`` names this format's writer writes back with their state (the
    #: Expe binary point sets that share the ``.pts`` extension with text columns).
    variants: tuple[str, ...] = ()
    #: Writes back a geometry read from this format (or a variant), with its state.
    write_same: Callable[[Geometry, str], None] | None = None
    #: Writes a geometry without state (a conversion or a hand-made geometry).
    write_fresh: Callable[[Geometry, str], None] | None = None

    def __post_init__(self) -> None:
        if (self.write_same is None) != (self.write_fresh is None) or (self.write is None and self.write_same is None):
            raise TypeError(f"Format {self.name!r}: give write_same and write_fresh, or write")

    def holds_state_of(self, geometry: Geometry) -> bool:
        """Whether ``geometry`` was read from this format (or a variant) and has its file state:
        what makes :func:`metadeform.io.write` write it back rather than fresh."""
        return geometry._state is not None and geometry.format in (self.name, *self.variants)


class LazyAttributes(Mapping[str, np.ndarray]):
    """The attributes of a chunk, decoded on first access by ``load()``."""

    def __init__(self, load: Callable[[], dict[str, np.ndarray]]):
        self._load: Callable[[], dict[str, np.ndarray]] | None = load
        self._data: dict[str, np.ndarray] = {}

    def _get(self) -> dict[str, np.ndarray]:
        if self._load is not None:
            self._data, self._load = self._load(), None
        return self._data

    def __getitem__(self, key: str) -> np.ndarray:
        return self._get()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())


@dataclass(frozen=True)
class Records:
    """Where a chunk's positions (and normals) lie in its raw fixed-size records, so that the
    deformer can change them in place (:meth:`metadeform.Deformer._deform_records`) and the writer
    write the records as they are.

    Attributes
    ----------
    array : (n,) structured ndarray
        The chunk's own C-contiguous, writable copy of its records.
    position : tuple of 3 str
        The fields of x, y and z: native float32 or float64, or int32 with ``scale`` and ``offset``.
    normals : tuple of 3 str or None
        The fields of the normals (native float32 or float64), where the records have them.
    scale, offset : (3,) tuple of float or None
        int32 positions only: world = integer * scale + offset (world units), as LAS stores them.
    """

    array: np.ndarray
    position: tuple[str, str, str]
    normals: tuple[str, str, str] | None = None
    scale: tuple[float, float, float] | None = None
    offset: tuple[float, float, float] | None = None
    #: What the int32 coordinates are called in an overflow message.
    int_label: str = "the file's int32 coordinates"

    def overflow(self, index: int, axis: int, normal: bool, value: float) -> str:
        """The message for a new value that does not fit its field (``index`` in file numbering)."""
        names = self.normals if normal and self.normals else self.position
        t = np.dtype(self.array.dtype.fields[names[axis]][0]).newbyteorder("=")  # type: ignore[index]
        if normal:
            return f"normals[{index}]: {names[axis]} = {value!r} does not fit the file's {t.name}"
        what = f"points[{index}]: {'xyz'[axis]} = {value!r} does not fit"
        if t.kind == "i" and self.scale is not None and self.offset is not None:
            return f"{what} {self.int_label} (scale {self.scale[axis]!r}, offset {self.offset[axis]!r})"
        return f"{what} the file's {t.name}"


class Chunk:
    """A run of consecutive points of a file, from a :class:`ChunkReader`.

    Attributes
    ----------
    start : int
        Index of the chunk's first point in the file.
    points : (n, 3) float32 or float64 ndarray
        Positions, world units, in the file's precision (decoded on first access where the reader
        gives a function for them).
    normals : (n, 3) ndarray or None
        Per-point normals, where the file has them (decoded on first access likewise).
    attributes : mapping of str to ndarray
        The chunk's slice of every other per-point attribute (a :class:`LazyAttributes` where
        decoding them costs time and a same-format copy does not need them).
    raw : Any
        What the format's writer needs to write this chunk back (records, text lines, ...).
    records : Records or None
        Where the positions lie in ``raw``'s fixed-size records, for a deformation in place.
    """

    def __init__(
        self,
        start: int,
        points: np.ndarray | Callable[[], np.ndarray],
        normals: np.ndarray | Callable[[], np.ndarray | None] | None = None,
        attributes: Mapping[str, np.ndarray] | None = None,
        raw: Any = None,
        records: Records | None = None,
    ):
        self.start = start
        self._points = points
        self._normals = normals
        self.attributes: Mapping[str, np.ndarray] = {} if attributes is None else attributes
        self.raw = raw
        self.records = records

    @property
    def points(self) -> np.ndarray:
        if callable(self._points):
            self._points = self._points()
        return self._points

    @property
    def normals(self) -> np.ndarray | None:
        if callable(self._normals):
            self._normals = self._normals()
        return self._normals

    def __len__(self) -> int:
        if callable(self._points) and self.records is not None:
            return int(self.records.array.shape[0])
        return int(self.points.shape[0])

    def __repr__(self) -> str:
        return f"Chunk(start={self.start}, points={len(self)})"


def check_records(chunk: Chunk, raw: Any = None) -> None:
    """Refuse ``write(chunk, None)`` unless the chunk's records (``raw`` when given: the records the
    writer writes) were the ones deformed in place: the one message of every chunk writer."""
    records = chunk.records
    if records is None or (raw is not None and records.array is not raw):
        raise InputError("points: None is only for a chunk whose records were deformed in place (Chunk.records)")


class ChunkWriter(Protocol):
    """Writes a file chunk by chunk, in order, keeping everything of its source file.

    Writes go to a temporary file in the target's directory; :meth:`commit` renames it onto the
    target, :meth:`abort` (or an exception in a ``with`` block) removes it.
    """

    def write(self, chunk: Chunk, points: np.ndarray | None, normals: np.ndarray | None = None) -> None:
        """Write the next chunk with new positions (and normals); ``points=None``: the chunk's
        :attr:`~Chunk.records` were deformed in place, write them as they are."""
        ...

    def commit(self) -> None: ...

    def abort(self) -> None: ...

    def __enter__(self) -> ChunkWriter: ...

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None: ...


class CommittingWriter:
    """The ``with`` protocol of a :class:`ChunkWriter`, written once: the block's end commits the
    output, an exception in it (a signal included) aborts it."""

    def commit(self) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


class ChunkReader(Protocol):
    """Reads a file chunk by chunk in bounded memory (:func:`metadeform.io.open`).

    Attributes
    ----------
    format : str
    source : str
    n_points : int
    has_normals : bool
    attributes : dict of str to numpy.dtype
        Names and types of the per-point attributes (other than positions and normals).
    """

    format: str
    source: str
    n_points: int
    has_normals: bool
    attributes: dict[str, np.dtype]

    def chunks(self, size: int = DEFAULT_CHUNK) -> Iterator[Chunk]: ...

    def writer(self, path: str) -> ChunkWriter: ...

    def close(self) -> None: ...

    def __enter__(self) -> ChunkReader: ...

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None: ...


#: The end of a metadata key that names a file's layout (see :func:`lost_metadata`).
LAYOUT_SUFFIX = "/layout"


@runtime_checkable
class RangedReader(ChunkReader, Protocol):
    """A :class:`ChunkReader` whose points are fixed-size records at known byte offsets (binary
    PLY, C-order ``.npy``), read and written by point range: what lets several processes deform
    one file, each its range, into one output (:mod:`metadeform.batch.split`).

    ``chunks(size, start=a, stop=b)`` yields the chunks of points ``a..b-1`` (their ``start`` in
    the file's numbering, the same records and bytes as a whole-file read gives them), and
    ``writer_at(f, a, b)`` writes those chunks' records into the open file ``f`` (``"r+b"``, the
    caller's: typically a copy of the file preallocated to its size) at their byte offsets, as
    :meth:`ChunkReader.writer` writes them (a :class:`metadeform.io._staged.RangeWriter`).
    """

    def record_span(self) -> tuple[int, int, int] | None:
        """``(start, end, record)``: the byte offset of the first point's record, the offset just
        after the last one, and the bytes of one record; None where this file's points are not
        fixed-size records (an ASCII PLY), when ``chunks(start=...)`` and ``writer_at`` refuse."""
        ...

    def chunks(self, size: int = DEFAULT_CHUNK, start: int = 0, stop: int | None = None) -> Iterator[Chunk]: ...

    def writer_at(self, f: Any, start: int, stop: int) -> ChunkWriter: ...


def point_range(start: int, stop: int | None, n: int) -> tuple[int, int]:
    """``(start, stop)`` of a ranged read or write of a file of ``n`` points (``stop=None``: ``n``),
    checked: ``0 <= start <= stop <= n``."""
    end = n if stop is None else int(stop)
    if not 0 <= int(start) <= end <= n:
        raise InputError(f"start, stop: expected 0 <= start <= stop <= {n} (the file's points), got {start}, {stop}")
    return int(start), end


def lost_metadata(geometry: Geometry, holds: tuple[str, ...] = ()) -> list[str]:
    """The keys of :attr:`Geometry.metadata` that a format holding the key prefixes ``holds``
    (``("ply/",)``; ``("",)``: every key) cannot hold, in the geometry's order.

    A ``"<format>/layout"`` item is how the file was laid out (its encoding, the order and spelling
    of its declarations: what a fresh write of that format needs to give back the same file), not
    content: formats that hold it carry it, and no format reports it lost."""
    return [k for k in geometry.metadata if not k.startswith(holds) and not k.endswith(LAYOUT_SUFFIX)]


def lost_except(
    geometry: Geometry,
    *,
    normals: bool = False,
    faces: bool = False,
    attributes: Callable[[str, np.ndarray], bool] | None = None,
    metadata: tuple[str, ...] = (),
) -> list[str]:
    """What a fresh write of ``geometry`` loses, for a format that holds normals and faces or not,
    the attributes for which ``attributes(name, values)`` is true (none by default) and the
    metadata keys that start with one of the prefixes ``metadata`` (none by default; a format
    holds its own, e.g. ``metadata=("ply/",)``; see :func:`lost_metadata`)."""
    out = [] if normals or geometry.normals is None else ["normals"]
    out += [] if faces or geometry.faces is None else ["faces"]
    keep = attributes or (lambda name, values: False)
    return out + [k for k, v in geometry.attributes.items() if not keep(k, v)] + lost_metadata(geometry, metadata)


def bytes_format(
    name: str,
    extensions: tuple[str, ...],
    parse: Callable[..., Geometry],
    dump: Callable[[Geometry, Any], None] | None,
    lost: Callable[[Geometry], list[str]],
    open: Callable[..., ChunkReader] | None = None,
    description: str = "",
    variants: tuple[str, ...] = (),
    *,
    dump_same: Callable[[Geometry, Any], None] | None = None,
    dump_fresh: Callable[[Geometry, Any], None] | None = None,
) -> Format:
    """A :class:`Format` for a module whose reader parses the file's bytes (``parse(path, data,
    **options)``) and whose writers write to a binary file object: ``dump_same(geometry, f)`` and
    ``dump_fresh(geometry, f)`` (see :class:`Format`), or one ``dump(geometry, f)`` that decides."""
    import builtins

    from ._atomic import sync

    def read(path: str, **options: Any) -> Geometry:
        with builtins.open(path, "rb") as f:
            data = f.read()
        return parse(path, data, **options)

    def to_path(write: Callable[[Geometry, Any], None] | None) -> Callable[[Geometry, str], None] | None:
        if write is None:
            return None

        def write_path(geometry: Geometry, path: str) -> None:
            with builtins.open(path, "wb") as f:
                write(geometry, f)
                sync(f)

        return write_path

    return Format(
        name,
        extensions,
        read,
        to_path(dump),
        lost,
        open,
        description,
        variants,
        write_same=to_path(dump_same),
        write_fresh=to_path(dump_fresh),
    )
