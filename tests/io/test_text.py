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


# -- the core's number parsing against Python's float() and numpy's text parsing --------------------

_GOOD = "+1.5 -.5 5. .5 1e5 1E-5 nan NaN -nan inf -Inf Infinity INFINITY +inf 00012 -0 1e400 -1e400 1e-400 -1e-400 "
_GOOD += "4.9e-324 2.4e-324 nan(123) 0.1 1.7976931348623157e308 1.7976931348623159e308 2.2250738585072011e-308"
_BAD = "0x1p3 1d5 +-1 --1 ++1 1e e5 . + - 1_0 1.5f infinit 1,5 \xd9\xa3"


def _parse(tokens: list[str], dtype=np.float64):
    text = " ".join(tokens).encode()
    buf = np.frombuffer(text, np.uint8)
    tok = _text.Tokens(buf)
    return _text.parse_numbers(buf, tok.starts, tok.ends, dtype=dtype)


def _same(a: float, b: float) -> bool:
    return (np.isnan(a) and np.isnan(b)) or (a == b and np.signbit(a) == np.signbit(b))


def test_parse_numbers_reads_what_strtod_and_numpy_read():
    good = _GOOD.split()
    got = _parse(good)
    for t, v in zip(good, got):
        assert _same(v, float(t.split("(")[0])) and _same(v, np.fromstring(t, sep=" ")[0]), t
    for t in _BAD.split():
        with pytest.raises(_text.BadToken) as info:
            _parse(["1", "2", t, "3"])
        assert info.value.index == 2, t
        with pytest.raises(ValueError):
            np.fromstring(t, sep=" ")  # numpy refuses them too


@pytest.mark.parametrize("seed", range(5))
def test_parse_numbers_round_trips_every_float(seed):
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**64, size=20_000, dtype=np.uint64)
    values = bits.view(np.float64)
    values = values[np.isfinite(values)]
    texts = [repr(v) for v in values.tolist()] + [f"{v:.6e}" for v in values[:2000].tolist()]
    got = _parse(texts)
    want = np.array([float(t) for t in texts])
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))


def test_parse_numbers_integers_in_range_or_refused():
    assert _parse(["+5", "-5", "00012", "9223372036854775807"], np.int64).tolist() == [5, -5, 12, 2**63 - 1]
    assert _parse(["18446744073709551615", "+0"], np.uint64).tolist() == [2**64 - 1, 0]
    for t, dt in [("9223372036854775808", np.int64), ("-1", np.uint64), ("1.0", np.int64), ("1e3", np.int64)]:
        with pytest.raises(_text.BadToken):
            _parse([t], dt)  # numpy clamps the first and wraps or refuses the others
    for t in ("+", "-"):
        with pytest.raises(_text.BadToken):
            _parse([t], np.int64)  # numpy reads 0


@pytest.mark.parametrize("seed", range(3))
def test_format_values_is_pythons_repr(seed):
    # float64 texts from the core: Python's repr (shortest round trip, its positional and
    # scientific layouts), over every bit pattern and over values near the layouts' edges.
    rng = np.random.default_rng(seed)
    scale = rng.random(20_000) * 10.0 ** rng.integers(-8, 20, 20_000)
    values = np.concatenate(
        [
            rng.integers(0, 2**64, size=20_000, dtype=np.uint64).view(np.float64),
            scale,
            -np.round(scale, 3),
            [
                0.0,
                -0.0,
                1.0,
                123.0,
                1e15,
                1e16,
                9999999999999998.0,
                1e-4,
                1e-5,
                1.5e-7,
                5e-324,
                np.nan,
                np.inf,
                -np.inf,
            ],
        ]
    )
    got = _text.format_values(values)
    assert got.tolist() == [repr(v).encode() for v in values.tolist()]


@pytest.mark.parametrize("seed", range(3))
def test_float32_texts_are_shortest_and_read_back_exactly(seed):
    # float32 texts: the shortest digits that read back to the same float32 through the readers'
    # route (parsed as float64, then rounded to float32), in repr's layout; no shorter text would.
    rng = np.random.default_rng(seed)
    values = rng.integers(0, 2**32, size=50_000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    values = np.concatenate([values, np.float32([0.1, 1e-5, 1e-4, 1e15, 1e16, 123456789.0, 16777216.0, -0.0])])
    texts = _text.format_values(values)
    finite = np.isfinite(values)
    back = _parse([t.decode() for t in texts.tolist()]).astype(np.float32)
    assert np.array_equal(back[finite].view(np.uint32), values[finite].view(np.uint32))
    assert np.isnan(back[np.isnan(values)]).all() and np.array_equal(back[np.isinf(values)], values[np.isinf(values)])
    assert texts[-8:].tolist() == [b"0.1", b"1e-05", b"0.0001", b"1000000000000000.0", b"1e+16", b"123456790.0",
                                   b"16777216.0", b"-0.0"]  # fmt: skip
    for t, v in list(zip(texts.tolist(), values.tolist()))[:2000]:  # one digit fewer does not read back
        digits = len(t.split(b"e")[0].replace(b"-", b"").replace(b".", b"").strip(b"0"))
        if np.isfinite(v) and v != 0 and digits > 1:
            assert np.float32(float(f"{v:.{digits - 2}e}")) != np.float32(v)
