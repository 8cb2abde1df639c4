"""Vectorized helpers for whitespace-separated text formats (xyz, OBJ, ASCII PLY).

A text file is handled as a ``uint8`` buffer. Tokens (runs of non-whitespace bytes) are located by
the core in one pass (``_ext.text.tokens``) and the wanted ones parsed as numbers in another
(``_ext.text.parse_numbers``, as strtod reads them); values are written back by *splicing* (by
the core, ``_ext.text.splice_into``): only the tokens whose value changed are replaced, every
other byte of the file (other columns, separators, comments, line endings) is kept exactly. No
Python loop runs over points.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "WHITESPACE",
    "Tokens",
    "BadToken",
    "parse_numbers",
    "format_values",
    "splice",
    "rows_to_bytes",
    "line_starts",
    "changed",
]

#: Lookup table: is this byte ASCII whitespace (space, \t, \n, \v, \f, \r)?
WHITESPACE = np.zeros(256, dtype=bool)
WHITESPACE[[9, 10, 11, 12, 13, 32]] = True


class BadToken(Exception):
    """Raised by :func:`parse_numbers`; ``index`` is the position of the bad token in the request."""

    def __init__(self, index: int):
        super().__init__(index)
        self.index = index


class Tokens:
    """Token spans of a text buffer.

    Attributes
    ----------
    starts, ends : (T,) int64 ndarray
        Byte offsets of every token (``buf[starts[i]:ends[i]]``).
    line : (T,) int64 ndarray
        0-based line index of every token.
    n_lines : int
        Number of lines (a last line without a newline counts).
    per_line : (n_lines,) int64 ndarray
        Number of tokens on every line.
    first : (n_lines,) int64 ndarray
        Index of the first token of every line (meaningful where ``per_line > 0``).
    """

    def __init__(self, buf: np.ndarray):
        from .._core import _ext

        self.starts, self.ends, self.line, self.per_line, self.n_lines = _ext.text.tokens(
            np.ascontiguousarray(buf, dtype=np.uint8)
        )
        self.first = np.cumsum(self.per_line) - self.per_line

    def text(self, buf: np.ndarray, index: int, limit: int = 40) -> str:
        """The text of one token, shortened for error messages."""
        raw = buf[self.starts[index] : self.ends[index]].tobytes().decode("utf-8", "replace")
        return raw if len(raw) <= limit else raw[: limit - 3] + "..."


def line_starts(buf: np.ndarray) -> np.ndarray:
    """Byte offset of the start of every line, plus a final entry ``len(buf)``.

    A last line without a newline counts as a line. ``result[i]:result[i+1]`` is line ``i``
    including its newline.
    """
    newlines = np.flatnonzero(buf == 10)
    starts = np.concatenate(([0], newlines + 1))
    if len(buf) and buf[-1] != 10:
        starts = np.concatenate((starts, [len(buf)]))
    return starts.astype(np.int64)


def parse_numbers(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, dtype: Any = np.float64) -> np.ndarray:
    """Parse the tokens ``buf[starts[i]:ends[i]]`` as numbers, in order, as C's strtod (and numpy's
    text parsing) reads them, in one pass of the core.

    Parameters
    ----------
    buf : (B,) uint8 ndarray
    starts, ends : (M,) int64 ndarray
        Token spans (byte offsets).
    dtype : numpy dtype
        float64 (default; ``inf``, ``nan`` and values beyond the range as strtod gives them), or
        int64 / uint64 (a token that is not a plain integer in range is an error).

    Returns
    -------
    (M,) ndarray of ``dtype``

    Raises
    ------
    BadToken
        With the index of the first token that is not a number.
    """
    from .._core import _ext

    out = np.empty(len(starts), dtype=dtype)
    bad = _ext.text.parse_numbers(
        np.ascontiguousarray(buf, dtype=np.uint8),
        np.ascontiguousarray(starts, dtype=np.int64),
        np.ascontiguousarray(ends, dtype=np.int64),
        out,
    )
    if bad >= 0:
        raise BadToken(int(bad))
    return out


def format_values(values: np.ndarray) -> np.ndarray:
    """Shortest round-trip text of every value, as an ``S`` array.

    float32 (and float16) values get the shortest text that reads back to the same float32,
    float64 the shortest that reads back to the same float64, both laid out as ``repr`` lays out
    a float (for float64: ``repr``); integers their decimal text.
    """
    values = np.asarray(values)
    if values.dtype.kind == "f":  # by the core: repr's layout of the shortest float64 or float32 digits
        from .._core import _ext

        t = np.float32 if values.dtype.itemsize <= 4 else np.float64
        raw = _ext.text.format_repr(np.ascontiguousarray(values, dtype=t).ravel())
        return np.frombuffer(raw, dtype="S24").reshape(values.shape)
    return values.astype(np.int64).astype("S")


def _s_bytes(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated bytes and lengths of an ``S`` array (texts contain no NUL bytes)."""
    width = s.dtype.itemsize
    mat = np.ascontiguousarray(s).view(np.uint8).reshape(len(s), width)
    keep = mat != 0
    return mat[keep], keep.sum(axis=1)


def splice(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, texts: np.ndarray) -> np.ndarray:
    """Replace the spans ``buf[starts[i]:ends[i]]`` by ``texts[i]``; every other byte is kept.

    Parameters
    ----------
    buf : (B,) uint8 ndarray
    starts, ends : (M,) int64 ndarray
        Sorted, disjoint spans.
    texts : (M,) ``S`` ndarray
        Replacement texts (no NUL bytes).

    Returns
    -------
    uint8 ndarray
    """
    if len(starts) == 0:
        return buf
    from .._core import _ext

    data, lens = _s_bytes(texts)
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    ends = np.ascontiguousarray(ends, dtype=np.int64)
    lens = np.ascontiguousarray(lens, dtype=np.int64)
    out = np.empty(len(buf) + int(lens.sum() - (ends - starts).sum()), dtype=np.uint8)
    _ext.text.splice_into(out, np.ascontiguousarray(buf, dtype=np.uint8), starts, ends, data, lens)
    return out


def rows_to_bytes(pieces: list, n: int) -> bytes:
    """Build ``n`` text rows from pieces: constant ``bytes`` or ``(n,)`` ``S`` arrays.

    Row ``i`` is the concatenation of every piece (``piece[i]`` for arrays).
    """
    if n == 0:
        return b""
    mats = []
    for piece in pieces:
        if isinstance(piece, bytes):
            mats.append(np.broadcast_to(np.frombuffer(piece, dtype=np.uint8), (n, len(piece))))
        else:
            s = np.ascontiguousarray(piece)
            mats.append(s.view(np.uint8).reshape(n, s.dtype.itemsize))
    mat = np.concatenate(mats, axis=1)
    return mat[mat != 0].tobytes()


def changed(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """Element-wise "is ``new`` different from ``old``", bitwise for floats (NaN == same NaN).

    Both arrays have the same shape and (native) dtype.
    """
    if new.dtype.kind == "f":
        ui = np.dtype(f"u{new.dtype.itemsize}")
        return np.ascontiguousarray(new).view(ui) != np.ascontiguousarray(old).view(ui)
    return new != old


def write_changed(f: Any, data: bytes, parts: list[tuple[np.ndarray, Any, Any, Any]]) -> None:
    """Write ``data`` with the values that changed replaced by their shortest round-trip text.

    Parameters
    ----------
    f : binary file
    data : bytes
        The file as read.
    parts : list of (new, old, starts, ends)
        Arrays of the same shape: new values, values as read, and the byte spans of their tokens.
    """
    start_parts, end_parts, text_parts = [], [], []
    for new, old, s, e in parts:
        mask = changed(new, old)
        if mask.any():
            start_parts.append(s[mask])
            end_parts.append(e[mask])
            text_parts.append(format_values(new[mask]))
    if not start_parts:
        f.write(data)
        return
    starts, ends, texts = np.concatenate(start_parts), np.concatenate(end_parts), np.concatenate(text_parts)
    order = np.argsort(starts, kind="stable")
    buf = np.frombuffer(data, dtype=np.uint8)
    f.write(splice(buf, starts[order], ends[order], texts[order]).data)
