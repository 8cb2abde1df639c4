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
        ("1,2\n4,5,6\n", r"line 1: expected at least 3 columns \(x y z\), got 2"),
        ("1;2;3\n4,5;5;6\n", r"line 2: column 1 \(x\) is not a number: '4,5' \(decimal commas are not supported\)"),
        ("X,Y,Z,I\n1,2,3,4\n4,5,6\n", r"line 3: 3 columns, but 4 are declared \(x y z I\)"),
        ("1 2 3\nfoo 5 6\n", r"line 2: column 1 \(x\) is not a number: 'foo'"),
        ("1 2 3\n4 five 6\n", r"line 2: column 2 \(y\) is not a number: 'five'"),
        ("1 2 3\n4 5 6-7\n", r"line 2: column 3 \(z\)"),
        ("1 2 3\r4 5 6\r", r"CR only"),
        ("X,Y,Z\n1,2,3\n,,\n4,5,6\n", r"line 3: an empty field \(2 ',' separators for 0 values\)$"),
        ("1,2,3,4\n4,,5,6\n", r"line 2: an empty field \(3 ',' separators for 3 values\)$"),
        ("1;2;3;\n", r"line 1: an empty field \(3 ';' separators for 3 values\)$"),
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


# -- CSV: PDAL's text writer, CloudCompare's ASCII export -------------------------------------------


def pdal_csv(pts, intensity, quote=True):
    """What PDAL's writers.text writes by default: a quoted header, commas, 3 decimals."""
    names = ["X", "Y", "Z", "Intensity", "ReturnNumber"]
    head = ",".join(f'"{n}"' if quote else n for n in names)
    rows = [f"{x:.3f},{y:.3f},{z:.3f},{i:.3f},{1:.3f}" for (x, y, z), i in zip(pts.tolist(), intensity.tolist())]
    return head + "\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize("quote", [True, False])
@pytest.mark.seed(11)
def test_pdal_csv_is_read_by_column_name_and_written_back_as_it_came(tmp_path, rng, quote):
    pts = np.round(rng.random((40, 3)) * 1000 + [500000, 4000000, 0], 3)
    intensity = rng.integers(0, 4000, 40)
    text = pdal_csv(pts, intensity, quote)
    src = tmp_path / "tile.csv"
    src.write_text(text)
    g = mio.read(src)
    assert np.array_equal(g.points, pts)
    assert list(g.attributes) == ["Intensity", "ReturnNumber"]  # named as the file spells them
    assert np.array_equal(g.attributes["Intensity"], intensity)
    mio.write(g, tmp_path / "same.csv")
    assert (tmp_path / "same.csv").read_text() == text
    new = g.points.copy()
    new[3, 2] = 0.5
    mio.write(g.with_points(new), tmp_path / "moved.csv")
    lines = (tmp_path / "moved.csv").read_text().splitlines()
    assert lines[0] == text.splitlines()[0] and lines[4] == text.splitlines()[4].replace(f"{pts[3, 2]:.3f}", "0.5", 1)
    assert [ln for k, ln in enumerate(lines) if k != 4] == [ln for k, ln in enumerate(text.splitlines()) if k != 4]
    with mio.open(src) as r:  # streamed the same way
        assert r.columns == ("x", "y", "z", "Intensity", "ReturnNumber") and r.delimiter == ","
        assert np.array_equal(next(iter(r.chunks())).points, pts)


def test_semicolons_whitespace_and_cloudcompare_headers(tmp_path):
    cases = {
        "semi.txt": "//X;Y;Z;R;G;B\n1.5;2;3;255;0;0\n4;5;6;0;255;0\n",
        "tabs.txt": "x\ty\tz\tscalar\n1.5\t2\t3\t7\n4\t5\t6\t8\n",
        "spaced.csv": "1.5, 2, 3, 9\r\n4, 5, 6, 9\r\n",
        "upper.xyz": "X Y Z NX NY NZ\n1.5 2 3 0 0 1\n4 5 6 0 1 0\n",
    }
    attrs = {"semi.txt": ["R", "G", "B"], "tabs.txt": ["scalar"], "spaced.csv": ["column_4"], "upper.xyz": []}
    for name, text in cases.items():
        path = tmp_path / name
        path.write_bytes(text.encode())
        g = mio.read(path)
        assert np.array_equal(g.points, [[1.5, 2, 3], [4, 5, 6]]), name
        assert list(g.attributes) == attrs[name], name
        mio.write(g.with_points(g.points + [1, 0, 0]), path)
        assert path.read_bytes() == text.replace("1.5", "2.5").replace("4", "5.0", 1).encode(), name
    assert np.array_equal(mio.read(tmp_path / "upper.xyz").normals, [[0, 0, 1], [0, 1, 0]])


def test_fresh_csv_has_a_header_and_commas(tmp_path):
    g = mio.Geometry([[1.0, 2.0, 3.0], [4.0, 5.0, 6.5]], attributes={"Intensity": np.array([7, 8], np.uint16)})
    mio.write(g, tmp_path / "out.csv")
    assert (tmp_path / "out.csv").read_text() == "x,y,z,Intensity\n1.0,2.0,3.0,7.0\n4.0,5.0,6.5,8.0\n"
    back = mio.read(tmp_path / "out.csv")
    assert np.array_equal(back.points, g.points) and np.array_equal(back.attributes["Intensity"], [7, 8])
    assert ".csv" in mio.EXTENSIONS and mio.EXTENSIONS[".csv"] == "xyz"


def test_streamed_csv_keeps_the_separator_of_its_first_block(tmp_path, rng):
    from metadeform.io import xyz

    pts = rng.random((3000, 3))
    text = "X,Y,Z,a\n" + "".join(f"{x!r},{y!r},{z!r},7\n" for x, y, z in pts.tolist())
    (tmp_path / "p.csv").write_text(text)
    reader = xyz.XyzStreamReader(str(tmp_path / "p.csv"), block_bytes=20_000)
    chunks = list(reader.chunks())
    assert len(chunks) > 3
    np.testing.assert_array_equal(np.concatenate([c.points for c in chunks]), pts)
    assert all(list(c.attributes) == ["a"] for c in chunks)
    with reader.writer(str(tmp_path / "o.csv")) as w:
        for c in reader.chunks():
            w.write(c, c.points)
    assert (tmp_path / "o.csv").read_text() == text


def test_looks_like_points(tmp_path, rng):
    from metadeform.io.xyz import looks_like_points

    pts = rng.random((20000, 3))
    body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.tolist())
    files = {
        "points.xyz": body,
        "header.txt": "X Y Z\n" + body,
        "pdal.csv": '"X","Y","Z"\n' + body.replace(" ", ","),
        "leica.pts": "20000\n" + body,
        "declared.txt": "# columns: x y z\nsee the notes below\n",
        "empty_cloud.txt": "x y z\n",
        "README.txt": "This folder holds the survey of 2021.\nScans were taken at 3 stations.\n",
        "notes.txt": "# stations\n1 2 3 were the first three\n4 5 6\n",
        "numbers_then_words.txt": body + "checked by J. Smith on 2021-03-04 at 10 12 14\n" + body,
        "prose_first_line.txt": "Station 1\n100.5 200.3 15.2\n",
        "two_columns.txt": "1 2\n3 4\n",
        "ragged.txt": "1 2 3\n4 5 6 7\n",
        "empty.txt": "",
        "binary.xyz": "\x00\x01\x02",
    }
    got = {}
    for name, text in files.items():
        (tmp_path / name).write_bytes(text.encode("latin-1"))
        got[name] = looks_like_points(str(tmp_path / name))
    points = {"points.xyz", "header.txt", "pdal.csv", "leica.pts", "declared.txt", "empty_cloud.txt"}
    assert {k: v for k, v in got.items() if k != "numbers_then_words.txt"} == {
        name: name in points for name in files if name != "numbers_then_words.txt"
    }
    # words in the middle of a long file: found where a sample falls on them (here: samples
    # that cover the whole file), and at the end of a file always (the last sample ends there)
    assert looks_like_points(str(tmp_path / "numbers_then_words.txt"), samples=64, sample_bytes=1 << 15) is False
    (tmp_path / "tail.txt").write_text(body * 2 + "signed: J. Smith 1 2\n")
    assert looks_like_points(str(tmp_path / "tail.txt")) is False
    # --columns: taken whatever it holds (the reader then says what is wrong)
    assert looks_like_points(str(tmp_path / "README.txt"), columns="x,y,z") is True
