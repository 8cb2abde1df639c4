"""metadeform.io.xyz: whitespace columns (.xyz, .txt, .pts) keep their extra columns, comments,
header lines and layout, at full precision."""

from __future__ import annotations

import numpy as np
import pytest
from io_files import bits_equal

from metadeform import io as mio
from metadeform.errors import FormatError


def test_xyz_keeps_extra_columns_comments_and_layout(tmp_path):
    text = "# scan 42\n1.000000 2.0 3 255 0 0 intensity=7\r\n\n  -4.5e+00\t5 6 0 255 0\r\n# mid comment\n7 8 9\n"
    src = tmp_path / "scan.xyz"
    src.write_bytes(text.encode())
    g = mio.read(src)
    assert g.format == "xyz" and g.points.dtype == np.float64 and g.normals is None
    assert np.array_equal(g.points, [[1, 2, 3], [-4.5, 5, 6], [7, 8, 9]])
    mio.write(g, tmp_path / "same.xyz")
    assert (tmp_path / "same.xyz").read_bytes() == text.encode()
    new = g.points.copy()
    new[1, 0] = 1 / 3
    new[2, 2] = -1e-20
    out = tmp_path / "out.xyz"
    mio.write(g.with_points(new), out)
    expected = text.replace("-4.5e+00", repr(1 / 3)).replace("7 8 9", "7 8 -1e-20")
    assert out.read_bytes() == expected.encode()
    assert bits_equal(mio.read(out).points, new)


@pytest.mark.parametrize("ext", [".xyz", ".txt", ".pts"])
@pytest.mark.seed(7)
def test_xyz_full_precision_round_trip(tmp_path, ext, rng):
    pts = rng.standard_normal((500, 3)) * 10.0 ** rng.integers(-30, 30, (500, 1))
    pts[0] = [np.nan, np.inf, -np.inf]
    pts[1] = [0.0, -0.0, 5e-324]
    path = tmp_path / f"p{ext}"
    mio.write(mio.Geometry(pts), path)
    g = mio.read(path)
    assert bits_equal(g.points, pts)
    extra = np.full((500, 1), 9)
    lines = "\n".join(" ".join(row) for row in np.hstack([pts, extra]).astype(str)) + "\n"
    path.write_text(lines)
    g = mio.read(path)
    moved = g.points * (1 + 1e-15)
    mio.write(g.with_points(moved), path)
    assert bits_equal(mio.read(path).points, moved)
    assert all(line.endswith(" 9.0") for line in path.read_text().splitlines())


def test_leica_pts_count_header_is_kept(tmp_path):
    text = "3\n0 0 0 -1200 10 20 30\n1 0 0 -1100 10 20 30\n0 1 0 -900 10 20 30\n"
    path = tmp_path / "leica.pts"
    path.write_text(text)
    g = mio.read(path)
    assert g.points.shape == (3, 3)
    mio.write(g.with_points(g.points + [0, 0, 2]), path)
    assert path.read_text() == text.replace(" 0 -", " 2.0 -")


def test_xyz_header_lines_and_slash_comments(tmp_path):
    text = "//X Y Z R G B\n1 2 3 4 5 6\n// note\n7 8 9 1 1 1\n"
    path = tmp_path / "cc.txt"
    path.write_text(text)
    assert np.array_equal(mio.read(path).points, [[1, 2, 3], [7, 8, 9]])
    text = "X Y Z Intensity\n1 2 3 4\n7 8 9 1\n"
    path.write_text(text)
    g = mio.read(path)
    assert np.array_equal(g.points, [[1, 2, 3], [7, 8, 9]])
    mio.write(g.with_points(g.points + [1, 0, 0]), path)
    assert path.read_text() == "X Y Z Intensity\n2.0 2 3 4\n8.0 8 9 1\n"


def test_broken_xyz(tmp_path):
    cases = [
        ("1 2 3\n4 5\n", r"line 2: expected at least 3 columns \(x y z\), got 2"),
        ("1,2,3\n4,5,6\n", r"line 1: .*got 1 \(comma-separated values are not supported\)"),
        ("1 2 3\nfoo 5 6\n", r"line 2: column 1 \(x\) is not a number: 'foo'"),
        ("1 2 3\n4 five 6\n", r"line 2: column 2 \(y\) is not a number: 'five'"),
        ("1 2 3\n4 5 6-7\n", r"line 2: column 3 \(z\)"),
        ("1 2 3\r4 5 6\r", r"CR only"),
    ]
    for i, (text, pattern) in enumerate(cases):
        path = tmp_path / f"bad{i}.xyz"
        path.write_bytes(text.encode())
        with pytest.raises(FormatError, match=pattern):
            mio.read(path)
    path = tmp_path / "bin.xyz"
    path.write_bytes(b"\x00\x01\x02")
    with pytest.raises(FormatError, match="NUL"):
        mio.read(path)


def test_empty_xyz_is_zero_points(tmp_path):
    path = tmp_path / "e.xyz"
    path.write_text("# nothing\n")
    g = mio.read(path)
    assert g.points.shape == (0, 3)
    mio.write(g, path)
    assert path.read_text() == "# nothing\n"


def test_streamed_xyz_parses_each_block_once(tmp_path, monkeypatch, rng):
    # The first block, parsed by the reader to fix the columns, is not parsed again by the pass
    # over the chunks; the blocks together are the file's points.
    from metadeform.io import xyz

    pts = rng.random((3000, 3))
    (tmp_path / "p.xyz").write_text("".join(f"{x!r} {y!r} {z!r} 7\n" for x, y, z in pts.tolist()))
    parsed = []
    real = xyz.read
    monkeypatch.setattr(xyz, "read", lambda path, data, **kw: parsed.append(len(data)) or real(path, data, **kw))
    reader = xyz.XyzStreamReader(str(tmp_path / "p.xyz"), block_bytes=20_000)
    chunks = list(reader.chunks())
    assert len(chunks) > 3 and len(parsed) == len(chunks)
    np.testing.assert_array_equal(np.concatenate([c.points for c in chunks]), pts)
    assert all(list(c.attributes) == ["column_4"] for c in chunks)
