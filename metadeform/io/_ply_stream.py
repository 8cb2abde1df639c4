"""Streaming PLY (:func:`metadeform.io.open` on ``.ply``): the vertex element chunk by chunk.

Binary files are read a slice of vertex records at a time (:class:`~metadeform.io._records.RecordFile`):
each chunk is such a slice, and the writer writes the header, the records with their positions (and
normals) replaced, and copies everything after the vertex element (faces, range grids, any element)
verbatim. ASCII files are read in blocks of whole vertex lines; the writer splices the changed values
into each block's text, exactly as the whole-file writer does, and copies the rest. Memory is bounded
by one chunk whatever the file size. Elements before the vertex element are copied verbatim too.
"""

from __future__ import annotations

import builtins
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from ..errors import FormatError
from . import _text
from ._format import DEFAULT_CHUNK, Chunk, Records, check_records, point_range
from ._ply_header import (
    POSITION,
    UnsupportedPly,
    check_ascii,
    check_binary,
    check_final_newline,
    file_reader,
    pick,
    read_header,
    typed_columns,
    vertex_cut,
    vertex_roles,
)
from ._records import RecordFile, copy_range
from ._staged import RangeWriter, StagedWriter
from ._store import store

__all__ = ["open_ply"]


class _Writer(StagedWriter):
    def __init__(self, reader: PlyStreamReader, path: str):
        super().__init__(path, ".ply", reader.n_points)
        self._r = reader
        with builtins.open(reader.source, "rb") as src:
            copy_range(src, self.f, 0, reader._vstart)

    def _write_records(self, chunk: Chunk) -> None:
        check_records(chunk, chunk.raw)
        self.f.write(chunk.raw.data)

    def _write(self, chunk: Chunk, points: np.ndarray, normals: np.ndarray | None) -> None:
        r = self._r
        columns = [(name, points[:, j], "points") for j, name in enumerate(("x", "y", "z"))]
        if normals is not None and r._nrm_names:
            columns += [(name, normals[:, j], "normals") for j, name in enumerate(r._nrm_names)]
        if r._binary:
            rec = chunk.raw  # the reader's own copy of these records: changed in place
            for name, values, what in columns:
                if values.dtype == r._types[name]:
                    # already in the file's type: unmoved values are the very same bits
                    rec[name] = values
                    continue
                new = store(values, r._types[name], chunk.start, what, column=name)
                mask = _text.changed(new, chunk.raw[name].astype(r._types[name], copy=False))
                rec[name][mask] = new[mask]
            self.f.write(rec.data if rec.flags.c_contiguous else rec.tobytes())
        else:
            block, tok, values = chunk.raw
            index_parts, text_parts = [], []
            for name, new_values, what in columns:
                col = r._columns[name]
                new = store(new_values, r._types[name], chunk.start, what, column=name)
                rows = np.flatnonzero(_text.changed(new, values[:, col].astype(r._types[name])))
                if rows.size:
                    index_parts.append(rows * r._ncol + col)
                    text_parts.append(_text.format_values(new[rows]))
            if index_parts:
                index = np.concatenate(index_parts)
                texts = np.concatenate(text_parts)
                order = np.argsort(index, kind="stable")
                index = index[order]
                block = _text.splice(block, tok.starts[index], tok.ends[index], texts[order])
            self.f.write(block.data)

    def _finish(self) -> None:
        with builtins.open(self._r.source, "rb") as src:
            copy_range(src, self.f, self._r._vend, None)


class _RangeWriter(RangeWriter, _Writer):
    """Writes the vertex records ``start..stop-1`` of a binary PLY into an open file (see
    :class:`~metadeform.io._format.RangedReader`), with :class:`_Writer`'s bytes."""

    def __init__(self, reader: PlyStreamReader, f: Any, start: int, stop: int):
        span = reader.record_span()
        if span is None:
            raise FormatError(f"{reader.source}: an ASCII PLY's vertices are not fixed-size records")
        super().__init__(f, span[0], span[2], start, stop)
        self._r = reader


class PlyStreamReader:
    """A :class:`~metadeform.io.ChunkReader` over the vertex element of a PLY file (binary: a
    :class:`~metadeform.io._format.RangedReader`)."""

    format = "ply"

    def __init__(self, path: str):
        self.source = path
        header, _ = read_header(path)
        elements = header.elements
        roles = vertex_roles(path, header)
        vi, vertex = roles.index, roles.element
        names = [p.name for p in vertex.props]
        self._nrm_names = roles.normals
        self._types = {p.name: np.dtype(p.type) for p in vertex.props}
        self._columns = {name: j for j, name in enumerate(names)}
        self._ncol = len(names)
        self.n_points = vertex.count
        self.has_normals = self._nrm_names is not None
        skip = {*POSITION, *(self._nrm_names or ())}
        self.attributes = {k: v for k, v in self._types.items() if k not in skip}
        self._binary = header.format != "ascii"
        size = os.path.getsize(path)
        if self._binary:
            endian = header.endian
            for el in elements[:vi]:
                if not el.fixed:
                    raise UnsupportedPly(
                        f"{path}: binary PLY element '{el.name}' before the vertex element has list "
                        f"properties; not supported"
                    )
            with builtins.open(path, "rb") as f:  # every element against the file, before any chunk
                extents = check_binary(path, header, size, file_reader(f))
            self._vdtype = np.dtype([(p.name, endian + p.type) for p in vertex.props])
            off, self._vend = extents[vertex.name]
            self._vstart = off
            self._map: Any = (
                RecordFile(path, self._vdtype, off, vertex.count) if vertex.count else np.zeros(0, dtype=self._vdtype)
            )
        else:
            self._skip_lines = sum(e.count for e in elements[:vi])
            self._header_len = header.length
            self._first_line = header.n_lines + 1
            self._vstart = self._vend = -1
            self._locate_ascii(size, elements[:vi])
            with builtins.open(path, "rb") as f:  # the other elements' lines, before any chunk
                read = file_reader(f)
                line = self._first_line + self._skip_lines
                check_ascii(
                    path, elements[:vi], read, header.length, self._vstart, self._first_line, vertex.count, tail=False
                )
                check_ascii(
                    path, elements[vi + 1 :], read, self._vend, size, line + vertex.count, vertex.count, tail=True
                )
                check_final_newline(path, read, header.length, size)

    # -- ASCII: where the vertex lines are ------------------------------------------------------
    def _locate_ascii(self, size: int, before: list) -> None:
        """Byte range of the vertex lines, found by counting newlines block by block."""
        pos, skip, n = self._header_len, self._skip_lines, self.n_points
        with builtins.open(self.source, "rb") as f:
            f.seek(pos)
            start = pos if skip == 0 else None
            seen, partial = 0, False
            while start is None or seen < skip + n:
                buf = f.read(1 << 24)
                if not buf:
                    break
                partial = buf[-1:] != b"\n"
                nl = np.flatnonzero(np.frombuffer(buf, dtype=np.uint8) == 10)
                if start is None and seen + len(nl) >= skip:
                    start = pos + int(nl[skip - seen - 1]) + 1
                if seen + len(nl) >= skip + n:
                    self._vend = pos + int(nl[skip + n - seen - 1]) + 1
                    seen = skip + n
                    break
                seen += len(nl)
                pos += len(buf)
            if start is None:  # the file ends in the elements before the vertices
                check_ascii(
                    self.source, before, file_reader(f), self._header_len, size, self._first_line, n, tail=False
                )
        if self._vend < 0:
            if n == 0 and start is not None:
                self._vend = start
            else:
                vertex_cut(self.source, n, max(seen - skip, 0), self._first_line + seen - 1, int(partial))
        assert start is not None  # found with the vertex lines
        self._vstart = start

    # -- chunks ---------------------------------------------------------------------------------
    def record_span(self) -> tuple[int, int, int] | None:
        """``(start, end, record)`` bytes of the vertex records; None for an ASCII file (see
        :class:`~metadeform.io._format.RangedReader`)."""
        return (self._vstart, self._vend, self._vdtype.itemsize) if self._binary else None

    def writer_at(self, f: Any, start: int, stop: int) -> _RangeWriter:
        """A writer of the vertex records ``start..stop-1`` into the open file ``f`` at their offsets."""
        first, end = point_range(start, stop, self.n_points)
        return _RangeWriter(self, f, first, end)

    def chunks(self, size: int = DEFAULT_CHUNK, start: int = 0, stop: int | None = None) -> Iterator[Chunk]:
        """Chunks of ``size`` vertices of vertices ``start..stop-1`` (all by default; a range only
        in a binary file)."""
        first, end = point_range(start, stop, self.n_points)
        if not self._binary and (first, end) != (0, self.n_points):
            raise FormatError(f"{self.source}: an ASCII PLY is read from its first vertex to its last")
        if self._binary:
            native = self._vdtype.newbyteorder("=")
            for s in range(first, end, size):
                rec = self._map[s : min(s + size, end)]
                cols = {
                    name: rec[name] if rec.dtype[name].isnative else rec[name].astype(native[name])
                    for name in rec.dtype.names or ()
                }
                yield self._chunk(s, cols, rec)
            return
        yield from self._ascii_chunks(size)

    def _ascii_chunks(self, size: int) -> Iterator[Chunk]:
        start, done = 0, 0
        with builtins.open(self.source, "rb") as f:
            f.seek(self._vstart)
            left = self._vend - self._vstart
            carry = b""
            while done < self.n_points:
                buf = carry + f.read(min(left, 1 << 24))
                left -= len(buf) - len(carry)
                arr = np.frombuffer(buf, dtype=np.uint8)
                nl = np.flatnonzero(arr == 10)
                take = min(len(nl), size, self.n_points - done)
                if take == 0:
                    raise FormatError(f"{self.source}: truncated inside the vertex lines")
                cut = int(nl[take - 1]) + 1
                block = arr[:cut].copy()
                carry = buf[cut:]
                tok = _text.Tokens(block)
                bad = np.flatnonzero(tok.per_line != self._ncol)
                if bad.size:
                    k = int(bad[0])
                    raise FormatError(
                        f"{self.source}: line {self._first_line + self._skip_lines + done + k}: "
                        f"vertex {done + k} has {tok.per_line[k]} values, expected {self._ncol}"
                    )
                try:
                    values = _text.parse_numbers(block, tok.starts, tok.ends).reshape(take, self._ncol)
                except _text.BadToken as exc:
                    k = exc.index // self._ncol
                    raise FormatError(
                        f"{self.source}: line {self._first_line + self._skip_lines + done + k}: "
                        f"vertex {done + k} has a value that is not a number"
                    ) from None
                cols = typed_columns(
                    self.source,
                    block,
                    tok,
                    values,
                    self._columns,
                    {name: self._types[name] for name in self._columns},
                    self._first_line + self._skip_lines + done,
                    done,
                )
                yield self._chunk(start, cols, (block, tok, values))
                done += take
                start += take

    def _chunk(self, start: int, cols: dict[str, np.ndarray], raw: Any) -> Chunk:
        def stack(names: tuple[str, ...]) -> np.ndarray:
            view = _triple_view(raw, names) if isinstance(raw, np.ndarray) else None
            if view is not None:  # three consecutive native floats in every record: a strided view, no copy
                return view
            return np.stack([cols[k] for k in names], axis=1).astype(
                pick(names, [cols[k].dtype for k in names]), copy=False
            )

        nrm = self._nrm_names
        attrs = {k: cols[k] for k in self.attributes}
        records = None
        if isinstance(raw, np.ndarray) and raw.dtype.isnative:  # binary, in this machine's byte order
            records = Records(raw, ("x", "y", "z"), nrm)
        return Chunk(
            start,
            lambda: stack(("x", "y", "z")),
            (lambda: stack(nrm)) if nrm else None,
            attrs,
            raw,
            records,
        )

    def writer(self, path: str) -> _Writer:
        return _Writer(self, path)

    def close(self) -> None:
        if isinstance(getattr(self, "_map", None), RecordFile):
            self._map.close()
        self._map = None

    def __enter__(self) -> PlyStreamReader:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()


def _triple_view(rec: np.ndarray, names: tuple[str, ...]) -> np.ndarray | None:
    """An (n, 3) view of three consecutive fields of one native float type (x y z, nx ny nz), or None.

    The deformer reads points in any memory order, so a strided view of the records saves a copy."""
    fields: dict[str, Any] = dict(rec.dtype.fields or {})
    if not all(k in fields for k in names):
        return None
    (t0, o0), (t1, o1), (t2, o2) = (fields[k][:2] for k in names)
    if not (t0 == t1 == t2 and t0.kind == "f" and t0.isnative and o1 == o0 + t0.itemsize and o2 == o1 + t0.itemsize):
        return None
    if not rec.flags.c_contiguous or rec.dtype.itemsize % t0.itemsize or o0 % t0.itemsize:
        return None  # the core takes strides in whole elements
    return np.ndarray((rec.shape[0], 3), dtype=t0, buffer=rec, offset=o0, strides=(rec.dtype.itemsize, t0.itemsize))


def open_ply(path: str) -> PlyStreamReader:
    """Open a PLY file for streaming (see :class:`PlyStreamReader`)."""
    return PlyStreamReader(path)
