"""The compressed points of a LAZ file checked against the file before lazrs decompresses them.

lazrs trusts what it reads: a chunk table whose header is off by one byte makes it reserve room
for billions of entries, and a layer size of 4 GB inside a chunk makes it allocate 4 GB; an
allocation that fails aborts the process. This module reads, with plain byte reads and lazrs's
own :func:`lazrs.read_chunk_table_only`, what makes those sizes (the laszip VLR, the offset to the
chunk table, the table, each chunk's point count and layer sizes) and checks every one against
the file, so that lazrs only ever sees sizes that fit in it.

The layout (LASzip's, as lazrs writes and reads it): the point data start with the 8-byte offset
to the chunk table, then the chunks one after the other, then the table: ``version`` (uint32, 0)
and ``number of chunks`` (uint32), then its entries (each chunk's byte count, and its point count
where the chunks are of variable size), arithmetic-coded. An offset that does not lie after the
point data start means that the writer could not seek back: the offset is then in the last 8
bytes of the file. A chunk of fixed size holds the VLR's ``chunk size`` points (the last one the
rest). A chunk of a layered compressor (LAS 1.4 point formats 6 to 10) starts with its first
point as stored, its point count (uint32), and the byte size of each layer (uint32 each: 9 for
the point, 1 for RGB, 2 for RGB and NIR, 1 for the waveform fields, 1 per extra byte), then the
layers: its byte count is exactly the sum of those.
"""

from __future__ import annotations

import struct
from typing import IO, NamedTuple, NoReturn

import numpy as np

from ...errors import FormatError

#: LASzip item types (laszip VLR): the layered ones of LAS 1.4 point formats, and their layers.
_POINT14, _RGB14, _RGBNIR14, _WAVEPACKET14, _BYTE14 = 10, 11, 12, 13, 14
_LAYERS = {_POINT14: 9, _RGB14: 1, _RGBNIR14: 2, _WAVEPACKET14: 1}
_LAYERED_COMPRESSOR = 3
_VARIABLE = 0xFFFFFFFF  # chunk size of variable-size chunks


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


class Chunks(NamedTuple):
    """The chunks of a LAZ file's compressed points, as its chunk table gives them (checked).

    Attributes
    ----------
    offsets : (K,) int64 ndarray
        The byte offset of each chunk in the file.
    byte_counts : (K,) int64 ndarray
        The byte count of each chunk.
    point_counts : (K,) int64 ndarray
        The points of each chunk.
    """

    offsets: np.ndarray
    byte_counts: np.ndarray
    point_counts: np.ndarray


def _chunks(first: int, byte_counts: list[int], point_counts: list[int]) -> Chunks:
    nbytes = np.asarray(byte_counts, dtype=np.int64)
    starts = first + np.concatenate([[0], np.cumsum(nbytes)[:-1]]).astype(np.int64) if len(nbytes) else nbytes
    return Chunks(starts, nbytes, np.asarray(point_counts, dtype=np.int64))


_NO_CHUNKS = _chunks(0, [], [])


def is_panic(exc: BaseException) -> bool:
    """Whether ``exc`` is a Rust panic raised through pyo3 (``PanicException`` derives from
    BaseException, not Exception)."""
    return type(exc).__name__ == "PanicException"


def check_laz(
    path: str, f: IO[bytes], vlr: bytes | None, offset: int, end: int, point_size: int, n: int, size: int
) -> Chunks:
    """Check the compressed points of a LAZ file (see the module docstring) and give its chunks.

    Parameters
    ----------
    path : str
        The file, for messages.
    f : binary file
        The file, open (its position is left anywhere).
    vlr : bytes or None
        The data of the laszip VLR (None where the file has none).
    offset : int
        The offset to the point data (the header's).
    end : int
        Where the point data end: the first EVLR, or the end of the file.
    point_size, n : int
        The header's point record length and point count.
    size : int
        The file size.

    Returns
    -------
    Chunks
        The chunks, in the order of the file (none where the file has no points).

    Raises
    ------
    FormatError
        One line naming the element (the laszip VLR, the chunk table, chunk k) and what was found.
    """
    if vlr is None:
        _fail(path, "corrupt LAZ: its point format says compressed and it has no laszip VLR")
    if len(vlr) < 34:
        _fail(path, f"corrupt LAZ: its laszip VLR has {len(vlr)} bytes, at least 34 needed")
    compressor = struct.unpack_from("<H", vlr, 0)[0]
    chunk_size = struct.unpack_from("<I", vlr, 12)[0]
    (n_items,) = struct.unpack_from("<H", vlr, 32)
    if len(vlr) != 34 + 6 * n_items:
        _fail(path, f"corrupt LAZ: its laszip VLR lists {n_items} items in {len(vlr)} bytes")
    items = [struct.unpack_from("<HHH", vlr, 34 + 6 * i) for i in range(n_items)]
    item_bytes = sum(s for _, s, _ in items)
    if item_bytes != point_size:
        _fail(
            path,
            f"corrupt LAZ: its laszip VLR describes points of {item_bytes} bytes, the header says {point_size}",
        )
    if chunk_size == 0:
        _fail(path, "corrupt LAZ: its laszip VLR gives a chunk size of 0 points")
    variable = chunk_size == _VARIABLE
    if n == 0 and end - offset < 8:
        return _NO_CHUNKS  # no points, no chunk table: lazrs reads nothing
    f.seek(offset)
    raw = f.read(8)
    if len(raw) < 8:
        _fail(path, f"truncated: the file ends before the compressed points of its {n} declared points")
    (table,) = struct.unpack("<q", raw)
    if table <= offset:  # the writer could not seek back: the offset is the file's last 8 bytes
        f.seek(size - 8)
        (table,) = struct.unpack("<q", f.read(8))
        if table <= offset:
            _fail(path, "corrupt LAZ: no chunk table (its offset is neither after the point data start nor at the end)")
    if not offset + 8 <= table <= end - 8:
        _fail(
            path,
            f"truncated or corrupt LAZ: the chunk table should be at byte {table}, the compressed points "
            f"span bytes {offset + 8} to {end}",
        )
    f.seek(table)
    version, count = struct.unpack("<II", f.read(8))
    if version != 0:
        _fail(path, f"corrupt LAZ: the chunk table at byte {table} has version {version} (expected 0)")
    data = table - offset - 8  # bytes of chunks
    layered = compressor == _LAYERED_COMPRESSOR and all(t in _LAYERS or t == _BYTE14 for t, _, _ in items)
    head = point_size + 4 + 4 * sum(_LAYERS.get(t, s) for t, s, _ in items) if layered else point_size
    most = data // max(head, 1)  # every chunk starts with its first point as stored
    if variable:
        if count > min(n, most) or (n and not count):
            _fail(path, f"corrupt LAZ: the chunk table lists {count} chunks for {n} points in {data} bytes")
    elif count != -(-n // chunk_size) or count > most:
        _fail(
            path,
            f"corrupt LAZ: the chunk table lists {count} chunks, {n} points in chunks of {chunk_size} need "
            f"{-(-n // chunk_size)} in {data} bytes",
        )
    if not count:
        return _NO_CHUNKS
    import lazrs

    f.seek(table)
    try:
        entries = lazrs.read_chunk_table_only(f, lazrs.LazVlr(vlr))
    except BaseException as exc:
        if not isinstance(exc, Exception) and not is_panic(exc):
            raise
        _fail(path, f"corrupt LAZ: the chunk table at byte {table} cannot be read: {' '.join(str(exc).split())}")
    byte_counts = [int(b) for _, b in entries]
    point_counts = (
        [int(p) for p, _ in entries] if variable else [chunk_size] * (count - 1) + [n - chunk_size * (count - 1)]
    )
    if len(entries) != count:
        _fail(path, f"corrupt LAZ: the chunk table at byte {table} gives {len(entries)} of its {count} chunks")
    if sum(byte_counts) != data or min(byte_counts) < 1:
        _fail(
            path,
            f"truncated or corrupt LAZ: its chunk table lists {count} chunks of {sum(byte_counts)} bytes in all, "
            f"the file holds {data} bytes of chunks",
        )
    if variable and (sum(point_counts) != n or min(point_counts) < 1):
        _fail(
            path,
            f"corrupt LAZ: its chunk table lists {sum(point_counts)} points in {count} chunks, the header declares {n}",
        )
    chunks = _chunks(offset + 8, byte_counts, point_counts)
    if not layered:
        return chunks
    layers = (head - point_size - 4) // 4
    pos = offset + 8
    for k, (nbytes, npoints) in enumerate(zip(byte_counts, point_counts)):
        if nbytes < head:
            _fail(path, f"corrupt LAZ: chunk {k} at byte {pos} has {nbytes} bytes, its header alone needs {head}")
        f.seek(pos + point_size)
        words = struct.unpack(f"<{1 + layers}I", f.read(4 + 4 * layers))
        if words[0] != npoints:
            _fail(path, f"corrupt LAZ: chunk {k} at byte {pos} says {words[0]} points, the chunk table {npoints}")
        if head + sum(words[1:]) != nbytes:
            _fail(
                path,
                f"corrupt LAZ: the layers of chunk {k} at byte {pos} declare {head + sum(words[1:])} bytes, "
                f"the chunk table {nbytes}",
            )
        pos += nbytes
    return chunks
