"""LAS and LAZ lidar point clouds (ASPRS LAS 1.0 to 1.5, point formats 0 to 10), through laspy.

Reading gives the scaled coordinates as ``points`` ((N, 3) float64, world units) and every other
point dimension as an attribute in laspy's own dtype: the standard ones (``intensity``,
``return_number``, ``classification``, ``gps_time``, ``red``, ``nir``, the waveform fields, ...)
and every extra-bytes dimension (array extra bytes as (N, k) arrays, scaled extra bytes as their
scaled float64 values). Extra-bytes dimensions ``nx ny nz`` (or ``normal_x normal_y normal_z``) of
one float type, unscaled, are read as :attr:`Geometry.normals`.

Writing back to LAS/LAZ (a geometry read from a LAS or LAZ file) keeps the whole file: every point
dimension bit for bit, the header (version, point format, scales, offsets, system identifier,
generating software, GUID, creation date, global encoding, point counts), every VLR and EVLR byte
for byte, and the waveform data packets (internal; an external ``.wdp`` file is copied beside the
target). Only X, Y, Z change, for the points that moved: they are re-quantized with the file's own
scale and offset (``rint((v - offset) / scale)``); the header bounds are those of the written
points. The target's extension chooses LAS or LAZ (lazrs), whatever the source was; a LAZ target
for a point format 9 or 10 file whose scanner channel varies is refused (lazrs 0.8 mis-encodes the
waveform fields of such points).

Writing another geometry (a conversion) makes a LAS 1.4 file of point format 6, 7 (with ``red``,
``green`` or ``blue``) or 8 (with ``nir``): see :func:`write` for how attributes map onto
dimensions and how the scale and offset are chosen.
"""

from __future__ import annotations

from typing import IO

from .._format import Format
from .._geometry import Geometry
from ._fresh import _write_fresh, lost
from ._header import _extras, _open_checked, _read_points, _Record
from ._layout import _layout, _scaled, _values
from ._rewrite import _LasState, _Source, _write_same
from ._stream import open

__all__ = ["read", "write", "lost", "open", "FORMAT", "FORMATS"]


def read(path: str) -> Geometry:
    """Read a LAS or LAZ file (see :func:`metadeform.io.read`).

    Returns
    -------
    Geometry
        ``points``: (N, 3) float64 scaled coordinates (world units). ``normals``: the extra-bytes
        dimensions ``nx ny nz`` (or ``normal_x normal_y normal_z``) when the file has all three,
        of one float type and unscaled; None otherwise. ``attributes``: every other point
        dimension by its laspy name, in laspy's dtype (bit fields as uint8, scaled extra bytes as
        float64, array extra bytes as (N, k)). ``extras``: ``"LAS VLRs"``, ``"LAS EVLRs"``,
        ``"waveform packets"`` where the file has them (a conversion cannot carry them).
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
        format="las",
        source=path,
        _state=_LasState(src, array, blobs),
    )


def write(geometry: Geometry, path: str) -> None:
    """Write ``geometry`` as a LAS (``.las``) or LAZ (``.laz``) file.

    A geometry read from a LAS/LAZ file is written back with everything of the file (see the
    module docstring): X, Y, Z are re-quantized with the file's scale and offset only where a
    coordinate changed (nearest integer); a moved coordinate whose integer does not fit int32 is an
    :class:`~metadeform.errors.InputError` naming the point. Changed normals (extra bytes ``nx ny
    nz``) are stored in the file's float type. Other attributes are the file's.

    Any other geometry is written as LAS 1.4, point format 6 (7 when ``red``/``green``/``blue``
    fit, 8 when ``nir`` fits):

    * an attribute named like a standard dimension of that format (``intensity``,
      ``classification``, ``gps_time``, ``return_number``, ``red``, ...) is stored in it when its
      values convert to the dimension's type without changing (the type becomes the LAS type);
    * every other numeric attribute is an extra-bytes dimension of its own type (int8 to uint64,
      float32, float64), under its name, or under ``<name>_<dtype>`` (e.g. ``intensity_float32``,
      with the name in the description) when the name is a standard dimension whose type cannot
      hold the values; an (N, k) attribute is k dimensions ``<name>_0 .. <name>_<k-1>``
      (description ``column j of k``), read back as one (N, k) attribute;
    * normals are extra bytes ``nx ny nz`` in their float type, read back as normals;
    * the offset of each axis is the floor of its minimum and the scale the finest power of ten
      from 1e-7 up at which the extent fits the int32 coordinates (1e-7 up to an extent of 214
      world units, 1e-3 up to 2 147 483): coordinates are stored within half a scale step;
    * what a LAS file cannot hold (see :func:`lost`) is an error.

    Raises
    ------
    InputError
        A moved coordinate out of the int32 range, a normal out of its float type, a LAZ target
        for a point format 9 or 10 file whose scanner channel varies (lazrs mis-encodes the
        waveform fields of such points: write LAS), non-finite points in a fresh write.
    """
    state = geometry._state if isinstance(geometry._state, _LasState) else None
    if state is not None and geometry.format == "las":
        _write_same(state, geometry, path)
    else:
        _write_fresh(geometry, path)


FORMAT = Format(
    "las",
    (".las", ".laz"),
    read,
    write,
    lost,
    open,
    "LAS/LAZ lidar point clouds, 1.0 to 1.5, every point dimension, VLR and EVLR kept (laspy, lazrs)",
)
#: The formats of this module (see :func:`metadeform.io.format_of`).
FORMATS = [FORMAT]
