"""Deforming one file (``metadeform deform``): streamed chunk by chunk where the output has the
input's format, converted whole otherwise; every attribute of the file kept.

>>> from metadeform.process import deform_file
>>> report = deform_file(md.Deformer.from_spec("spec.json"), "tile.las", "out.las")   # doctest: +SKIP
>>> report.points, report.moved                                                        # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from . import _signals, io
from . import crs as crs_
from .deformer import Deformer, as_deformer
from .errors import InputError, MetadeformError, ResourceError
from .io._atomic import before_replace
from .io._whole import WholeFileReader
from .spec import load_spec, spec_crs

__all__ = ["FileReport", "Tally", "deform_chunk", "deform_file"]


@dataclass
class FileReport:
    """What :func:`deform_file` did.

    Attributes
    ----------
    input, output : str
    points : int
        Points (vertices) in the file.
    moved : int
        Finite points whose stored coordinates changed (NaN and infinite points are never moved):
        for a LAS/LAZ file its scaled integers, for float coordinates their stored values.
    displaced : int
        Finite points given a non-zero displacement, counted before the coordinates are stored:
        more than ``moved`` where a displacement is below the coordinates' step (LAS/LAZ's
        scale); equal to it where the deformation is counted in the stored type (float
        coordinates).
    nonfinite : int
        Points with a NaN or infinite coordinate (passed through unchanged).
    min_det : float or None
        Smallest det J over the points (with ``check``).
    folded : int or None
        Points where det J <= 0, i.e. the deformation folds space (with ``check``).
    dropped : list of str
        What a conversion dropped (with ``drop_attributes``).
    streamed : bool
        True when the file was processed chunk by chunk.
    crs : str or None
        The CRS of the file's coordinates and where it comes from, and the spec's where its
        coordinates were transformed into it (:func:`metadeform.crs.coordinates`); None when
        neither the file nor the spec has one.
    seconds : float
    """

    input: str
    output: str
    points: int = 0
    moved: int = 0
    displaced: int = 0
    nonfinite: int = 0
    min_det: float | None = None
    folded: int | None = None
    dropped: list[str] = field(default_factory=list)
    streamed: bool = False
    crs: str | None = None
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _same_file(a: str, b: str) -> bool:
    if os.path.exists(b):
        return os.path.samefile(a, b)
    return os.path.realpath(a) == os.path.realpath(b)


class Tally:
    """Counts and fold checks over the chunks of one file."""

    def __init__(self, report: FileReport, deformer: Deformer, check: bool, fail_on_fold: bool):
        self.r, self.d, self.check, self.fail = report, deformer, check or fail_on_fold, fail_on_fold
        if self.check:
            self.r.min_det, self.r.folded = 1.0, 0
        #: (2, 3) [lo, hi] of the finite points seen, in the file's coordinates (kept by
        #: :func:`deform_chunk` where a CRS transform runs; None before any)
        self.bounds: np.ndarray | None = None

    def extent(self, points: np.ndarray) -> None:
        """Widen :attr:`bounds` to the points of ``points`` (N, 3)."""
        if len(points):
            # column by column (numpy's reductions along an axis of length 3 are slow); NaN
            # ignored (fmin, fmax), an infinite coordinate widens the bounds to infinity
            cols = [points[:, j] for j in range(3)]
            b = np.array([[np.fmin.reduce(c) for c in cols], [np.fmax.reduce(c) for c in cols]], dtype=np.float64)
            if self.bounds is not None:
                b = np.stack([np.minimum(b[0], self.bounds[0]), np.maximum(b[1], self.bounds[1])])
            self.bounds = b

    def count(self, points: int, moved: int, nonfinite: int, displaced: int | None = None) -> None:
        """Counts of a chunk deformed in place (its fold check is :meth:`fold`, before);
        ``displaced`` defaults to ``moved``."""
        self.r.points += points
        self.r.moved += moved
        self.r.displaced += moved if displaced is None else displaced
        self.r.nonfinite += nonfinite

    def add(
        self,
        start: int,
        old: np.ndarray,
        new: np.ndarray,
        weights: np.ndarray | None = None,
        fold: bool = True,
        records: io.Records | None = None,
    ) -> None:
        """Counts of a chunk deformed into ``new``, and its fold check (unless ``fold`` is false).
        ``records``: the chunk's records, whose quantized (int32) coordinates ``new`` replaces."""
        self.r.points += len(old)
        if new.dtype == old.dtype and np.isfinite(old.sum()):
            # every point finite (the usual case): moved rows are those whose bits differ; column by
            # column, since numpy's reductions along an axis of length 3 are slow
            ui = np.dtype(f"u{old.dtype.itemsize}")
            d = new.view(ui) ^ np.ascontiguousarray(old).view(ui)
            changed = (d[:, 0] | d[:, 1] | d[:, 2]) != 0
        else:
            fin = np.isfinite(old)
            finite = fin[:, 0] & fin[:, 1] & fin[:, 2]
            ne = new != old
            self.r.nonfinite += len(old) - int(np.count_nonzero(finite))
            changed = (ne[:, 0] | ne[:, 1] | ne[:, 2]) & finite
        displaced = int(np.count_nonzero(changed))
        self.r.displaced += displaced
        quantized = _quantized(records)
        if quantized is None:
            self.r.moved += displaced
        elif displaced:
            # an axis is re-quantized only where its value changed (as the in-place path does)
            stored, scale, offset = quantized
            q = [np.rint((new[:, j].astype(np.float64) - offset[j]) / scale[j]) != stored[j] for j in range(3)]
            ne = new != old
            moved = changed & ((ne[:, 0] & q[0]) | (ne[:, 1] & q[1]) | (ne[:, 2] & q[2]))
            self.r.moved += int(np.count_nonzero(moved))
        if fold:
            self.fold(start, old, weights)

    def fold(self, start: int, points: np.ndarray, weights: np.ndarray | None = None) -> None:
        """The fold check of a chunk's points (when checking): min det J and the folded points
        added to the report; with ``fail_on_fold``, an InputError naming the first folded point."""
        if self.check and len(points):
            rep = self.d.check(points, weights=weights)
            self.r.min_det = min(float(self.r.min_det or 1.0), rep.min_det)
            self.r.folded = int(self.r.folded or 0) + int(rep.folded.size)
            if self.fail and rep.folded.size:
                first = start + int(rep.folded[0])
                raise InputError(
                    f"{self.r.input}: the deformation folds space (det J <= 0) at points[{first}]; "
                    f"nothing written (use a larger radius or a smaller offset)"
                )


def deform_chunk(
    d: Deformer,
    chunk: io.Chunk,
    writer: io.ChunkWriter,
    tally: Tally,
    weights: np.ndarray | None = None,
    keep_normals: bool = False,
    crs: crs_.CrsTransform | None = None,
    near: np.ndarray | None = None,
) -> None:
    """Deform one chunk of a streamed file and write it: its records in place where the reader
    gives them (:class:`metadeform.io.Records`), else through arrays.
    The normals are carried in the same pass (J^-T n) unless ``keep_normals``. With ``crs`` (the
    spec's coordinates are in another CRS than the file's), through arrays: the points into the
    spec's CRS, deformed there, the moved ones back (:meth:`metadeform.crs.CrsTransform.back`);
    ``near`` (K, 2, 3), boxes in the file's coordinates around the constraints' regions: only
    the points inside them are transformed (the others cannot move)."""
    if crs is not None:
        if tally.check:  # det J in the spec's CRS, at every point
            near = None
        new, normals, there = _deform_in(d, crs, chunk.points, chunk.normals, weights, keep_normals, near)
        if there is not None:
            tally.fold(chunk.start, there, weights)
        tally.add(chunk.start, chunk.points, new, weights, fold=False, records=chunk.records)
        tally.extent(chunk.points)
        writer.write(chunk, new, normals)
        return
    if chunk.records is not None:
        if tally.check:  # before the records change in place (the points may be a view of them)
            tally.fold(chunk.start, chunk.points, weights)
        words = _coordinate_words(chunk.records)
        before = None if words is None else [w.copy() for w in words]
        done = d._deform_records(chunk.records, start=chunk.start, weights=weights, normals=not keep_normals)
        if done is not None:
            displaced, nonfinite = done  # the core counts a change of the world position for int32 fields
            moved = displaced
            if words is not None and before is not None and displaced:
                # moved: the points whose stored integers changed (a displacement below half the
                # scale leaves them as they were)
                ne = words[0] != before[0]
                for w, b in zip(words[1:], before[1:]):
                    ne |= w != b
                moved = int(np.count_nonzero(ne))
            tally.count(len(chunk), moved, nonfinite, displaced)
            writer.write(chunk, None)
            return
    new, normals = _deform_arrays(d, chunk.points, chunk.normals, weights, keep_normals)
    tally.add(chunk.start, chunk.points, new, weights, fold=chunk.records is None, records=chunk.records)
    writer.write(chunk, new, normals)


def _quantized(records: io.Records | None) -> tuple[list[np.ndarray], list[float], list[float]] | None:
    """The int32 coordinate fields of ``records`` (views, x y z), their scales and offsets, where
    they hold quantized coordinates (LAS/LAZ: world = integer * scale + offset), else None."""
    if records is None or records.scale is None or records.offset is None:
        return None
    fields: dict[str, Any] = dict(records.array.dtype.fields or {})
    if not all(k in fields and np.dtype(fields[k][0]).kind == "i" for k in records.position):
        return None
    return [records.array[k] for k in records.position], list(records.scale), list(records.offset)


def _coordinate_words(records: io.Records | None) -> list[np.ndarray] | None:
    """Views of the bytes of the quantized coordinates of ``records`` (see :func:`_quantized`) as
    unsigned words, two per record where x y z lie side by side (LAS/LAZ), else three."""
    q = _quantized(records)
    if q is None or records is None:
        return None
    arr = records.array
    fields: dict[str, Any] = dict(arr.dtype.fields or {})
    at = [int(fields[k][1]) for k in records.position]
    if at[1] == at[0] + 4 and at[2] == at[0] + 8:
        o, size = at[0], arr.dtype.itemsize
        pair = np.dtype({"names": ["a", "b"], "formats": ["u8", "u4"], "offsets": [o, o + 8], "itemsize": size})
        words = arr.view(pair)
        return [words["a"], words["b"]]
    return q[0]


def _deform_in(
    d: Deformer,
    t: crs_.CrsTransform,
    points: np.ndarray,
    normals: np.ndarray | None,
    weights: np.ndarray | None,
    keep_normals: bool,
    near: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(new points, their normals, the old points in the spec's CRS or None): deformed in the
    spec's CRS, the points the deformation leaves where they were (and their normals) as the file
    has them. With ``near`` (K, 2, 3 boxes in the file's coordinates) only the points inside a
    box are transformed (the others are outside every constraint's region), and the third item
    is None."""
    if near is None:
        return _deform_there(d, t, points, normals, weights, keep_normals)
    sel = np.zeros(len(points), dtype=bool)
    for lo, hi in near:  # a loop over the boxes (a few), each over the whole chunk
        sel |= (
            (points[:, 0] >= lo[0])
            & (points[:, 0] <= hi[0])
            & (points[:, 1] >= lo[1])
            & (points[:, 1] <= hi[1])
            & (points[:, 2] >= lo[2])
            & (points[:, 2] <= hi[2])
        )
    if not sel.any():
        return points, normals, None
    carry = normals is not None and not keep_normals
    new, turned, _ = _deform_there(
        d,
        t,
        points[sel],
        normals[sel] if carry and normals is not None else None,
        None if weights is None else weights[sel],
        keep_normals,
    )
    out = np.array(points, copy=True)
    out[sel] = new
    if not carry or normals is None or turned is None:
        return out, normals, None
    out_normals = np.array(normals, copy=True)
    out_normals[sel] = turned
    return out, out_normals, None


def _deform_there(
    d: Deformer,
    t: crs_.CrsTransform,
    points: np.ndarray,
    normals: np.ndarray | None,
    weights: np.ndarray | None,
    keep_normals: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`_deform_in` of every point given."""
    there = t.to_spec(points)
    if normals is None or keep_normals:
        return t.back(points, there, d(there, weights=weights)), normals, there
    n_there = t.normals_to_spec(points, normals)
    moved, n_moved = d.deform_with_normals(there, n_there, weights=weights)
    new = t.back(points, there, moved)
    ne = n_moved != n_there
    turned = ne[:, 0] | ne[:, 1] | ne[:, 2]
    out = np.array(normals, copy=True)
    if turned.any():
        out[turned] = t.normals_to_file(new[turned], n_moved[turned])
    return new, out, there


def _near(d: Deformer, t: crs_.CrsTransform) -> np.ndarray | None:
    """Boxes in the file's coordinates containing the constraints' regions (K, 2, 3); one box
    around them all beyond 32 constraints; None where one is unbounded or the deformer has a
    base (which moves every point)."""
    if d.base is not None:
        return None
    regions = d.bounds()
    if not len(regions):
        return None
    if len(regions) > 32:
        regions = np.stack([regions[:, 0].min(axis=0), regions[:, 1].max(axis=0)])[None]
    boxes = np.stack([t.bounds_to_file(r) for r in regions])  # a loop over constraints
    return None if not np.isfinite(boxes).all() else boxes


def _no_region(d: Deformer, src: str, bounds: np.ndarray | None, way: crs_.Coordinates) -> None:
    """Warn (one line) when no constraint's influence region meets the file's bounds (in the
    spec's coordinates): the spec and the file are probably in different coordinates."""
    if bounds is None or np.isnan(bounds).any() or not len(d):
        return
    regions = d.bounds()  # (K, 2, 3)
    meets = (regions[:, 0, :] <= bounds[1]) & (regions[:, 1, :] >= bounds[0])
    if meets.all(axis=1).any():
        return
    import warnings

    from .errors import MetadeformWarning

    def span(b: np.ndarray) -> str:
        return ", ".join(f"{a} {lo:.6g}..{hi:.6g}" for a, lo, hi in zip("xyz", b[0], b[1]))

    hint = "give the spec in the file's coordinates"
    if way.spec is None and way.file is not None:
        hint = f'give the spec in its CRS ({way.file.label}) or add "crs" to the spec'
    elif way.spec is not None and way.file is None:
        hint = "pass --crs with the CRS of the file's coordinates"
    lo, hi = regions[:, 0, :].min(axis=0), regions[:, 1, :].max(axis=0)
    warnings.warn(
        f"{src}: no constraint's region (together {span(np.stack([lo, hi]))}) meets the file's points "
        f"({span(bounds)}): the spec and the file are probably in different coordinates; {hint}",
        MetadeformWarning,
        stacklevel=3,
    )


def _file_bounds(src: str, options: dict[str, Any]) -> np.ndarray | None:
    """(2, 3) [lo, hi] of a file's finite points: a LAS header's, else read."""
    b = crs_.file_bounds(src)
    if b is not None:
        return b
    acc = Tally.__new__(Tally)
    acc.bounds = None
    if io.format_of(src).open is None:
        acc.extent(io.read(src, **options).points)
    else:
        with io.open(src, **options) as reader:
            for c in reader.chunks():
                acc.extent(c.points)
    return acc.bounds


def _identity(path: str) -> os.stat_result | None:
    try:
        return os.stat(path)
    except OSError:
        return None


def _change(path: str, before: os.stat_result | None) -> str | None:
    """How the file at ``path`` changed since ``before`` (its stat when the read began): its
    size, its modification time or the file itself (replaced); None where it did not."""
    now = _identity(path)
    if before is None:
        return None
    if now is None:
        return "it was removed"
    if (now.st_dev, now.st_ino) != (before.st_dev, before.st_ino):
        return "it was replaced by another file"
    if now.st_size != before.st_size:
        return f"its size went from {before.st_size} to {now.st_size} bytes"
    if now.st_mtime_ns != before.st_mtime_ns:
        return "it was modified"
    return None


@contextlib.contextmanager
def _watched(src: str) -> Iterator[None]:
    """The block reads ``src``: where another process writes, truncates or replaces it meanwhile,
    the block's output is not committed (checked just before the rename onto the target) and any
    error the block raises (a short read, a header that no longer matches) becomes one naming
    ``src`` and the change. The readers do not map their files into memory, so a truncation
    cannot kill the process (SIGBUS): it is a short read, seen here."""
    before = _identity(src)
    done = False

    def unchanged() -> None:
        nonlocal done
        if done:  # a second file of the output (a LAS file's .wdp): src may be the first (--in-place)
            return
        how = _change(src, before)
        if how is not None:
            raise InputError(f"{src}: changed while it was read ({how}); nothing written")
        done = True  # from here on the output replaces its target (with --in-place, src itself)

    try:
        with before_replace(unchanged):
            yield
    except (_signals.Interrupted, KeyboardInterrupt, GeneratorExit):
        raise
    except BaseException as exc:
        how = None if done else _change(src, before)
        if how is not None:
            raise InputError(f"{src}: changed while it was read ({how}); nothing written") from None
        if isinstance(exc, RecursionError):  # a parser's (a nesting deeper than Python's stack)
            raise InputError(f"{src}: nested too deeply to read (beyond Python's recursion limit)") from None
        if isinstance(exc, MemoryError) and not isinstance(exc, MetadeformError):
            raise ResourceError(f"{src}: out of memory (the file, or what is built from it); nothing written") from None
        raise


def _deform_arrays(
    d: Deformer, points: np.ndarray, normals: np.ndarray | None, weights: np.ndarray | None, keep_normals: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """The moved points and, unless kept, their normals carried in the same pass."""
    if normals is None or keep_normals:
        return d(points, weights=weights), normals
    return d.deform_with_normals(points, normals, weights=weights)


def deform_file(
    deformer: Any,
    input: str | os.PathLike,
    output: str | os.PathLike,
    *,
    columns: Any = None,
    drop_attributes: bool = False,
    in_place: bool = False,
    keep_normals: bool = False,
    check: bool = False,
    fail_on_fold: bool = False,
    chunk: int = io.DEFAULT_CHUNK,
    crs: Any = None,
    file_crs: Any = None,
    format: str | None = None,
) -> FileReport:
    """Deform the points of a file and write the result, keeping every attribute.

    Parameters
    ----------
    deformer : Deformer, spec dict or spec path
        See :func:`metadeform.as_deformer`. Its :attr:`~metadeform.Deformer.mask` (a spec's
        ``"mask"``) selects the points that move, chunk by chunk; the others are written bit for
        bit as read. A mask naming an attribute the file does not have is an
        :class:`~metadeform.errors.InputError` listing those it has, raised before anything is
        written.
    input, output : str or os.PathLike
        Files; their formats come from their extensions. The input is never modified.
    columns : str or sequence of str, optional
        Text input only: the column names (``"x,y,z,nx,ny,nz,intensity"``).
    drop_attributes : bool
        In a conversion, drop (with a warning) what the output format cannot hold, instead of
        refusing.
    in_place : bool
        Allow ``output`` to be the input file (replaced atomically when done).
    keep_normals : bool
        Leave normals as they are instead of carrying them by the Jacobian (J^-T n).
    check : bool
        Compute ``min_det`` and ``folded`` (det J per point).
    fail_on_fold : bool
        Refuse (InputError, nothing written) where det J <= 0 at some point.
    chunk : int
        Points per chunk when streaming.
    crs : str, int or metadeform.crs.FileCrs, optional
        The spec's ``"crs"`` (default: the spec's own, when ``deformer`` is a spec): the CRS of
        its coordinates, radii and offsets. The file's points are transformed from the file's CRS
        into it, deformed, and transformed back (the points that do not move keep their stored
        values); a file in longitude/latitude is refused without it.
    file_crs : str, int or metadeform.crs.FileCrs, optional
        ``--crs``: the CRS of the file's coordinates, for a file that records none (PLY, PCD, E57,
        text); overrides what a LAS/LAZ/COPC file records.
    format : str, optional
        The output's format by name (a key of :data:`metadeform.io.FORMATS`, e.g. ``"copc"``)
        instead of the one of its extension.

    Returns
    -------
    FileReport

    Warns
    -----
    MetadeformWarning
        No constraint's region meets the file's points; a file whose CRS record contradicts its
        coordinates (deformed in its own coordinates); a file without CRS and a spec with one.
    """
    t0 = time.perf_counter()
    d = as_deformer(deformer)
    src, dst = os.fspath(input), os.fspath(output)
    with _watched(src):
        fin = io.format_of(src)
        fout = io.format_of(dst, format, "write")
        if not in_place and os.path.exists(src) and _same_file(src, dst):
            raise InputError(f"{dst}: is the input file; pass --in-place to replace it (atomically)")
        options = {}
        if columns is not None:
            if fin.name != "xyz":
                raise InputError(f"--columns: only for text point files (.xyz, .txt, .pts), not {fin.name}")
            options["columns"] = columns
        if crs is None and isinstance(deformer, (dict, str, os.PathLike)):
            crs = load_spec(deformer).get("crs")
        way = crs_.coordinates(src, None if crs is None else spec_crs({"crs": crs}), file_crs)
        t = None if way.transform is None else way.transform.with_threads(d.threads)  # None: the spec's coordinates
        near = None if t is None else _near(d, t)
        report = FileReport(src, dst, crs=way.report)
        tally = Tally(report, d, check, fail_on_fold)

        mask = d.mask  # the spec's mask (metadeform.mask): masked-out points get weight 0, bit-identical

        if fin.open is not None and (fout.name == fin.name or fin.name in fout.variants):
            with io.open(src, **options) as reader:
                if mask is not None:  # before the output exists
                    mask.check_names(reader.attributes, src)
                named = {"format": fout.name} if format is not None and fout.name != fin.name else {}  # LAS <-> COPC
                with reader.writer(dst, **named) as writer:
                    for c in reader.chunks(chunk):
                        _signals.check()  # a signal a library swallowed stops the file all the same
                        w = None if mask is None else mask.weights(c.attributes, src)
                        deform_chunk(d, c, writer, tally, w, keep_normals, t, near)
            report.streamed = not isinstance(reader, WholeFileReader)
        else:
            g = io.read(src, **options)
            w = None if mask is None else mask.weights(g.attributes, src)
            if t is None:
                new, normals = _deform_arrays(d, g.points, g.normals, w, keep_normals)
                tally.add(0, g.points, new, w)
            else:
                new, normals, there = _deform_in(d, t, g.points, g.normals, w, keep_normals, None if check else near)
                if there is not None:
                    tally.fold(0, there, w)
                tally.add(0, g.points, new, w, fold=False)
                tally.extent(g.points)
            loose = None
            if g.loose_normals is not None and not keep_normals:
                if mask is not None:
                    raise InputError(
                        f"{src}: the spec's mask cannot select normals stored apart from the vertices; "
                        "pass --keep-normals (keep_normals=True)"
                    )
                if t is None:
                    loose = d.transform_normals(*g.loose_normals)
                else:
                    at, n = g.loose_normals
                    there = t.to_spec(at)
                    turned = d.transform_normals(there, t.normals_to_spec(at, n))
                    loose = t.normals_to_file(t.back(at, there, d(there)), turned).astype(np.asarray(n).dtype)
            report.dropped = io.write(g.with_points(new, normals, loose), dst, format, drop_attributes=drop_attributes)
        if report.moved == 0 and report.points:
            seen = None if t is None or tally.bounds is None else t.bounds_to_spec(tally.bounds)
            _no_region(d, src, seen if t is not None else _file_bounds(src, options), way)
        report.seconds = time.perf_counter() - t0
        return report
