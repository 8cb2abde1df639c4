"""metadeform.io.las streaming: the same file as the whole-file write, chunk by chunk; LAZ stays
compressed; the writer's checks."""

from __future__ import annotations

import os

import numpy as np
import pytest
from las_files import (
    assert_same_file_but_xyz,
    laspy,
    make_las,
    move,
)

from metadeform import io as mio
from metadeform.errors import InputError

# ------------------------------------------------------------------------------------ streaming


@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.seed(9)
def test_streaming_equals_the_whole_file_write(tmp_path, rng, suffix):
    src = make_las(tmp_path / ("big" + suffix), rng, n=10_000, evlr=True)
    g = mio.read(src)
    new, moved = move(g, rng)
    whole = tmp_path / ("whole" + suffix)
    mio.write(g.with_points(new), whole)
    streamed = tmp_path / ("streamed" + suffix)
    with mio.open(src) as reader:
        assert reader.format == "las" and reader.n_points == 10_000 and not reader.has_normals
        assert reader.attributes == {k: v.dtype for k, v in g.attributes.items()}
        with reader.writer(streamed) as writer:
            sizes = []
            for chunk in reader.chunks(1000):
                sizes.append(len(chunk))
                assert isinstance(chunk.raw, laspy.PackedPointRecord)
                assert np.array_equal(chunk.points, g.points[chunk.start : chunk.start + len(chunk)])
                for k, v in chunk.attributes.items():
                    assert np.array_equal(v, g.attributes[k][chunk.start : chunk.start + len(chunk)]), k
                writer.write(chunk, new[chunk.start : chunk.start + len(chunk)])
    assert sizes == [1000] * 10
    assert streamed.read_bytes() == whole.read_bytes()
    assert_same_file_but_xyz(src, streamed, moved, new)
    assert laspy.read(str(streamed)).header.are_points_compressed == (suffix == ".laz")


def test_streaming_onto_the_source_and_writer_checks(tmp_path, rng, las14):
    before = laspy.read(str(las14))
    with mio.open(las14) as r, r.writer(las14) as w:  # writing onto the file being read
        for chunk in r.chunks(300):
            w.write(chunk, chunk.points + [0.0, 0.0, 1.0])
    after = laspy.read(str(las14))
    assert np.array_equal(after.points.array["Z"], before.points.array["Z"] + 2000)  # 1 m / 0.0005
    assert np.array_equal(after.points.array["gps_time"], before.points.array["gps_time"])
    out = tmp_path / "x.laz"
    with mio.open(las14) as r:
        chunks = r.chunks(300)
        first, second = next(chunks), next(chunks)
        with pytest.raises(InputError, match="expected the chunk starting at point 0"), r.writer(out) as w:
            w.write(second, second.points)
        with pytest.raises(InputError, match="300 of the 1000 points"), r.writer(out) as w:
            w.write(first, first.points)
        with pytest.raises(InputError, match="not a chunk of"), r.writer(out) as w:
            w.write(mio.Chunk(0, first.points), first.points)
        with pytest.raises(RuntimeError, match="user code"), r.writer(out) as w:
            w.write(first, first.points)
            raise RuntimeError("user code")
    assert sorted(os.listdir(tmp_path)) == [las14.name]


def test_laz_is_compressed_and_smaller(tmp_path, rng, las14):
    g = mio.read(las14)
    out = tmp_path / "c.laz"
    mio.write(g.with_points(g.points * 1.0), out)
    with laspy.open(str(out)) as f:
        assert f.header.are_points_compressed
    assert out.stat().st_size < las14.stat().st_size
    assert_same_file_but_xyz(las14, out)
