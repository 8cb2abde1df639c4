"""metadeform.io._text: the tokenizer, splicing and number parsing under the text formats."""

from __future__ import annotations

import numpy as np
import pytest

from metadeform.io import _text


def test_splice_and_parse_helpers():
    buf = np.frombuffer(b"aa 1.0  bb\n2 c", np.uint8)
    tok = _text.Tokens(buf)
    assert list(tok.per_line) == [3, 2]
    out = _text.splice(buf, tok.starts[[1, 3]], tok.ends[[1, 3]], np.array([b"-7.25", b"x"]))
    assert out.tobytes() == b"aa -7.25  bb\nx c"
    with pytest.raises(_text.BadToken) as info:
        _text.parse_numbers(buf, tok.starts[[1, 2, 3]], tok.ends[[1, 2, 3]])
    assert info.value.index == 1
    assert list(_text.parse_numbers(buf, tok.starts[[1, 3]], tok.ends[[1, 3]])) == [1.0, 2.0]


# -- the core's tokenizer and splice against plain references ---------------------------------------

_ALPHABET = b" \t\n\r\x0b\x0cab1.-e\xff"


def _reference_tokens(data: bytes):
    """Token spans, lines and counts per line by a plain scan (the definition)."""
    ws = set(b" \t\n\r\x0b\x0c")
    starts, ends, line = [], [], []
    ln, i = 0, 0
    while i < len(data):
        if data[i] in ws:
            ln += data[i] == 10
            i += 1
            continue
        s = i
        while i < len(data) and data[i] not in ws:
            i += 1
        starts.append(s)
        ends.append(i)
        line.append(ln)
    n_lines = data.count(b"\n") + (1 if data and not data.endswith(b"\n") else 0)
    per_line = [line.count(k) for k in range(n_lines)]
    return starts, ends, line, per_line, n_lines


@pytest.mark.parametrize("seed", range(20))
def test_tokens_equal_a_plain_scan(seed):
    rng = np.random.default_rng(seed)
    data = bytes(rng.choice(list(_ALPHABET), size=int(rng.integers(0, 300))).astype(np.uint8))
    tok = _text.Tokens(np.frombuffer(data, np.uint8))
    starts, ends, line, per_line, n_lines = _reference_tokens(data)
    assert tok.starts.tolist() == starts and tok.ends.tolist() == ends and tok.line.tolist() == line
    assert tok.per_line.tolist() == per_line and tok.n_lines == n_lines
    assert tok.starts.dtype == np.int64 and tok.per_line.dtype == np.int64
    assert tok.first.tolist() == (np.cumsum(per_line, dtype=np.int64) - per_line).tolist()


@pytest.mark.parametrize("data", [b"", b"\n", b"x", b"x\n", b"\n\n", b"  a  ", b"a\nb\n\nc"])
def test_tokens_boundaries(data):
    tok = _text.Tokens(np.frombuffer(data, np.uint8))
    starts, ends, line, per_line, n_lines = _reference_tokens(data)
    assert (tok.starts.tolist(), tok.ends.tolist(), tok.line.tolist()) == (starts, ends, line)
    assert tok.per_line.tolist() == per_line and tok.n_lines == n_lines


@pytest.mark.parametrize("seed", range(20))
def test_splice_equals_slicing(seed):
    rng = np.random.default_rng(seed)
    data = bytes(rng.choice(list(_ALPHABET), size=int(rng.integers(1, 300))).astype(np.uint8))
    buf = np.frombuffer(data, np.uint8)
    tok = _text.Tokens(buf)
    pick = np.flatnonzero(rng.random(len(tok.starts)) < 0.4)
    texts = np.array([b"N" * int(rng.integers(1, 12)) for _ in pick], dtype="S") if pick.size else np.array([], "S1")
    out = _text.splice(buf, tok.starts[pick], tok.ends[pick], texts)
    want, prev = b"", 0
    for j, i in enumerate(pick):
        want += data[prev : tok.starts[i]] + bytes(texts[j])
        prev = tok.ends[i]
    want += data[prev:]
    assert bytes(out) == want


def test_splice_refuses_spans_out_of_order_or_range():
    from metadeform.errors import InputError

    buf = np.frombuffer(b"a b c", np.uint8)
    with pytest.raises(InputError, match="sorted, disjoint and inside the buffer"):
        _text.splice(buf, np.array([2, 0]), np.array([3, 1]), np.array([b"x", b"y"]))
    with pytest.raises(InputError, match="sorted, disjoint and inside the buffer"):
        _text.splice(buf, np.array([4]), np.array([9]), np.array([b"x"]))
