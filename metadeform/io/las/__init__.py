"""LAS, LAZ and COPC lidar point clouds (ASPRS LAS 1.0 to 1.5, point formats 0 to 10), through
laspy (and lazrs); COPC files written through copclib.

Reading gives the scaled coordinates as ``points`` ((N, 3) float64, world units) and every other
point dimension as an attribute in laspy's own dtype: the standard ones (``intensity``,
``return_number``, ``classification``, ``gps_time``, ``red``, ``nir``, the waveform fields, ...)
and every extra-bytes dimension (array extra bytes as (N, k) arrays, scaled extra bytes as their
scaled float64 values). Extra-bytes dimensions ``nx ny nz`` (or ``normal_x normal_y normal_z``) of
one float type, unscaled, are read as :attr:`Geometry.normals`. The file's header and records are
:attr:`Geometry.metadata` items, which npz carries, so that LAS -> npz -> LAS gives the file back:

``las/header``
    UTF-8 JSON: ``version`` ("1.2"), ``point_format``, ``point_size``, ``scales``, ``offsets``,
    ``guid``, ``global_encoding`` (the GPS time type among its bits), ``file_source_id``,
    ``system_identifier``, ``generating_software``, ``creation_date`` ("YYYY-MM-DD" or null).
``las/vlrs``, ``las/evlrs``
    The VLRs and EVLRs as stored, one after the other, headers included (the extra-bytes VLR
    among them; the LAZ VLR, the waveform packets and a COPC file's own records left out).

Writing back to LAS/LAZ (a geometry read from a LAS, LAZ or COPC file) keeps the whole file: every
point dimension bit for bit, the header (version, point format, scales, offsets, system
identifier, generating software, GUID, creation date, global encoding, point counts), every VLR
and EVLR byte for byte, and the waveform data packets (internal; an external ``.wdp`` file is
copied beside the target). Only X, Y, Z change, for the points that moved: they are re-quantized
with the file's own scale and offset (``rint((v - offset) / scale)``); the header bounds are those
of the written points. The target's extension chooses LAS or LAZ (lazrs), whatever the source was;
a LAZ target for a point format 9 or 10 file whose scanner channel varies is refused (lazrs 0.8
mis-encodes the waveform fields of such points). A COPC source written to ``.las``/``.laz`` loses
its COPC records (a warning says so): a LAS/LAZ copy has no octree.

COPC (``.copc.laz``, format ``copc``; a file is COPC by its COPC info VLR, whatever its name): a
geometry read from any LAS/LAZ/COPC file is written as a valid COPC file, its octree built for the
points as they are (see :mod:`._copc`), with the source's dimensions (point formats 0 to 3 become
6 or 7, the scan angle rank the scan angle), VLRs, EVLRs, CRS and header fields. Point formats 4,
5, 9 and 10 (waveforms) have no COPC form.

Writing another geometry (a conversion) makes a file in the point format and version of its
``las/header`` (with its scales and offsets, GUID, identifiers, date, global encoding, VLR and
EVLR bytes, every dimension in its own field), or else LAS 1.4 of point format 6, 7 (with ``red``,
``green`` or ``blue``) or 8 (with ``nir``): see :func:`write`.
"""

from __future__ import annotations

from typing import IO

from ...errors import InputError
from .._format import Format
from .._geometry import Geometry
from ._copc import CopcOutput
from ._fresh import _write_fresh, _write_fresh_copc, lost
from ._header import _extras, _metadata, _open_checked, _read_points, _Record, read_header
from ._layout import _layout, _scaled, _values
from ._rewrite import _LasState, _Source, _write_same
from ._stream import open

__all__ = ["read", "read_header", "write", "write_copc", "lost", "open", "FORMAT", "COPC", "FORMATS"]


def read(path: str) -> Geometry:
    """Read a LAS, LAZ or COPC file (see :func:`metadeform.io.read`).

    Returns
    -------
    Geometry
        ``points``: (N, 3) float64 scaled coordinates (world units). ``normals``: the extra-bytes
        dimensions ``nx ny nz`` (or ``normal_x normal_y normal_z``) when the file has all three,
        of one float type and unscaled; None otherwise. ``attributes``: every other point
        dimension by its laspy name, in laspy's dtype (bit fields as uint8, scaled extra bytes as
        float64, array extra bytes as (N, k)). ``metadata``: ``las/header``, ``las/vlrs``,
        ``las/evlrs`` (see the module docstring). ``extras``: ``"waveform packets"`` where the
        file has them (a conversion cannot carry them). ``format``: ``"copc"`` for a COPC file,
        else ``"las"``.
    """
    f, probe, reader = _open_checked(path)
    with f:
        header = reader.header
        record = _read_points(path, reader, -1, probe)
        blobs = {}
        for rec in [*probe.evlrs, *([probe.wdp] if probe.wdp is not None and probe.wdp_evlr is None else [])]:
            f.seek(rec.start)
            blobs[rec.start] = f.read(rec.size)
    layout = _layout(header.point_format)
    array = record.array
    points = _scaled(array, header.scales, header.offsets)
    normals, attrs = _values(record, layout)

    def copy(out: IO[bytes], rec: _Record) -> None:
        out.write(blobs[rec.start])

    src = _Source(path, header, probe, layout, copy)
    return Geometry(
        points,
        normals,
        attributes=attrs,
        extras=_extras(probe, path),
        metadata=_metadata(probe, header, lambda rec: blobs[rec.start]),
        format="copc" if probe.copc else "las",
        source=path,
        _state=_LasState(src, array, blobs),
    )


def _state(geometry: Geometry) -> _LasState:
    state = geometry._state
    if not isinstance(state, _LasState):
        raise InputError(f"geometry: not read from a LAS/LAZ/COPC file (its state is {type(state).__name__})")
    return state


def _write_las_same(geometry: Geometry, path: str) -> None:
    _write_same(_state(geometry), geometry, path)


def _write_copc_same(geometry: Geometry, path: str) -> None:
    _write_same(_state(geometry), geometry, path, CopcOutput)


def write(geometry: Geometry, path: str) -> None:
    """Write ``geometry`` as a LAS (``.las``) or LAZ (``.laz``) file.

    A geometry read from a LAS/LAZ/COPC file is written back with everything of the file (see the
    module docstring): X, Y, Z are re-quantized with the file's scale and offset only where a
    coordinate changed (nearest integer); a moved coordinate whose integer does not fit int32 is an
    :class:`~metadeform.errors.InputError` naming the point. Changed normals (extra bytes ``nx ny
    nz``) are stored in the file's float type. Other attributes are the file's.

    Any other geometry is written fresh. With ``las/header`` metadata (a LAS file read through
    npz), in its version and point format, with its scales and offsets (unless the points do not
    fit them), GUID, global encoding, system identifier, generating software, creation date, VLRs
    and EVLRs (``las/vlrs``, ``las/evlrs``, byte for byte); every standard dimension in its field
    and the file's extra-bytes dimensions in theirs. Without, as LAS 1.4, point format 6 (7 when
    ``red``/``green``/``blue`` fit, 8 when ``nir`` fits), generating software ``metadeform``.
    Either way:

    * an attribute named like a standard dimension of the point format (``intensity``,
      ``classification``, ``gps_time``, ``return_number``, ``red``, ...) is stored in it when its
      values convert to the dimension's type without changing (the type becomes the LAS type);
    * every other numeric attribute is an extra-bytes dimension of its own type (int8 to uint64,
      float32, float64), under its name, or under ``<name>_<dtype>`` (e.g. ``intensity_float32``,
      with the name in the description) when the name is a dimension whose type cannot
      hold the values; an (N, k) attribute is k dimensions ``<name>_0 .. <name>_<k-1>``
      (description ``column j of k``), read back as one (N, k) attribute;
    * normals are extra bytes ``nx ny nz`` in their float type, read back as normals;
    * without stored scales and offsets, the offset of each axis is the floor of its minimum and
      the scale the finest power of ten from 1e-7 up at which the extent fits the int32
      coordinates (1e-7 up to an extent of 214 world units, 1e-3 up to 2 147 483): coordinates are
      stored within half a scale step;
    * what a LAS file cannot hold (see :func:`lost`) is an error.

    Raises
    ------
    InputError
        A moved coordinate out of the int32 range, a normal out of its float type, a LAZ target
        for a point format 9 or 10 file whose scanner channel varies (lazrs mis-encodes the
        waveform fields of such points: write LAS), non-finite points in a fresh write.
    """
    (_write_las_same if FORMAT.holds_state_of(geometry) else _write_fresh)(geometry, path)


def write_copc(geometry: Geometry, path: str) -> None:
    """Write ``geometry`` as a COPC file (see the module docstring and :mod:`._copc`).

    A geometry read from a LAS/LAZ/COPC file keeps every dimension, VLR, EVLR and header field of
    its file (a new octree, the points in its order); any other is written fresh as by
    :func:`write`, then as COPC.

    Raises
    ------
    InputError
        As :func:`write`; point formats 4, 5, 9 and 10 (COPC has no waveform fields).
    """
    (_write_copc_same if COPC.holds_state_of(geometry) else _write_fresh_copc)(geometry, path)


# LAS and COPC write back each other's geometries with their state (a COPC copy of a LAS file, a
# LAS copy of a COPC one): each is the other's variant.
FORMAT = Format(
    "las",
    (".las", ".laz"),
    read,
    None,
    lost,
    open,
    "LAS/LAZ lidar point clouds, 1.0 to 1.5, every point dimension, VLR and EVLR kept (laspy, lazrs)",
    variants=("copc",),
    write_same=_write_las_same,
    write_fresh=_write_fresh,
)
COPC = Format(
    "copc",
    (".copc.laz",),
    read,
    None,
    lost,
    open,
    "COPC (cloud-optimized LAZ 1.4), its octree rebuilt for the moved points (copclib)",
    variants=("las",),
    write_same=_write_copc_same,
    write_fresh=_write_fresh_copc,
)
#: The formats of this module (see :func:`metadeform.io.format_of`).
FORMATS = [FORMAT, COPC]
