"""metadeform.io.las same-format writes: every point dimension other than X, Y, Z bit for bit,
the whole header, every VLR and EVLR byte for byte, the waveform packets; moved coordinates
re-quantized with the file's scale and offset, the bounds of the written points."""

from __future__ import annotations

import os

import numpy as np
import pytest
from las_files import (
    assert_same_file_but_xyz,
    fill,
    laspy,
    make_las,
    move,
    packets_of,
    waveform_file,
)

from metadeform import io as mio
from metadeform.errors import FormatError, InputError

# --------------------------------------------------------------------------- same-format writes


@pytest.mark.parametrize("name", ["las12", "las14", "laz14", "las15"])
def test_unchanged_round_trip_is_byte_exact(request, tmp_path, name):
    src = request.getfixturevalue(name)
    out = tmp_path / ("out" + src.suffix)
    mio.write(mio.read(src), out)
    assert out.read_bytes() == src.read_bytes()


@pytest.mark.parametrize("name", ["las12", "las14", "laz14", "las15"])
@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.seed(3)
def test_moved_points_keep_every_other_dimension_and_the_header(request, tmp_path, rng, name, suffix):
    src = request.getfixturevalue(name)
    g = mio.read(src)
    new, moved = move(g, rng)
    out = tmp_path / ("moved" + suffix)
    assert mio.write(g.with_points(new), out) == []
    a, b = assert_same_file_but_xyz(src, out, moved, new)
    assert b.header.are_points_compressed == (suffix == ".laz")
    back = mio.read(out)  # within half a scale step of the new positions
    assert np.all(np.abs(back.points - new) <= a.header.scales / 2 * (1 + 1e-6))
    assert np.array_equal(back.points[~moved], g.points[~moved])


@pytest.mark.seed(4)
def test_moved_bounds_cover_only_the_written_points(tmp_path, rng, las14):
    g = mio.read(las14)
    new = g.points.copy()
    lo = int(np.argmin(new[:, 0]))
    new[lo, 0] += 1000.0  # the point that made x_min moves away
    out = tmp_path / "b.las"
    mio.write(g.with_points(new), out)
    b = laspy.read(str(out))
    assert b.header.x_min > laspy.read(str(las14)).header.x_min
    assert b.header.x_max == b.x.max() and b.header.x_min == b.x.min()


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_int32_overflow_names_the_point(tmp_path, rng, las14, suffix):
    g = mio.read(las14)
    new = g.points.copy()
    new[17, 0] += 1e7  # 1e10 steps of 0.001
    out = tmp_path / ("o" + suffix)
    with pytest.raises(InputError, match=r"^points\[17\]: x = .* does not fit the LAS file's int32 coordinates"):
        mio.write(g.with_points(new), out)
    new[17, 0] = np.nan
    with pytest.raises(InputError, match=r"points\[17\]: x = nan"):
        mio.write(g.with_points(new), out)
    assert not out.exists() and os.listdir(tmp_path) == [las14.name]


def _vlr_region(path):
    data = path.read_bytes()
    return data[int.from_bytes(data[94:96], "little") : int.from_bytes(data[96:100], "little")]


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_vlrs_are_kept_byte_for_byte(tmp_path, rng, las14, suffix):
    # A VLR laspy would not write back as it is: a 16-character user id and a 32-byte description
    # without NUL terminators, a non-ASCII byte.
    data = bytearray(las14.read_bytes())
    header_size = int.from_bytes(data[94:96], "little")
    pos = header_size
    for _ in range(int.from_bytes(data[100:104], "little")):
        if data[pos + 18 : pos + 20] == (4242).to_bytes(2, "little"):
            data[pos + 2 : pos + 18] = b"metadeform_tests"
            data[pos + 22 : pos + 54] = b"a description of 32 bytes \xe9\xe9\xe9!!!"
            custom = bytes(data[pos : pos + 54 + int.from_bytes(data[pos + 20 : pos + 22], "little")])
        pos += 54 + int.from_bytes(data[pos + 20 : pos + 22], "little")
    src = tmp_path / "v.las"
    src.write_bytes(bytes(data))
    g = mio.read(src)
    out = tmp_path / ("o" + suffix)
    mio.write(g.with_points(g.points + 0.5), out)
    if suffix == ".las":
        assert _vlr_region(out) == _vlr_region(src)
    else:
        assert _vlr_region(out).startswith(_vlr_region(src)) and custom in _vlr_region(out)
    assert np.array_equal(laspy.read(str(out)).gps_time, laspy.read(str(src)).gps_time)


@pytest.mark.seed(5)
def test_las_1_0_keeps_its_version(tmp_path, rng):
    src = make_las(tmp_path / "v12.las", rng, version="1.2", point_format=1, extra=False, crs=False)
    data = bytearray(src.read_bytes())
    data[25] = 0
    src = tmp_path / "v10.las"
    src.write_bytes(bytes(data))
    g = mio.read(src)
    new, moved = move(g, rng)
    out = tmp_path / "o.las"
    mio.write(g.with_points(new), out)
    assert out.read_bytes()[24:26] == b"\x01\x00"
    assert_same_file_but_xyz(src, out, moved, new)


@pytest.mark.seed(6)
def test_extra_bytes_normals_are_normals(tmp_path, rng):
    header = laspy.LasHeader(version="1.4", point_format=6)
    header.add_extra_dims(
        [laspy.ExtraBytesParams(k, "f4") for k in ("nx", "ny", "nz")] + [laspy.ExtraBytesParams("height", "f8")]
    )
    las = laspy.LasData(header)
    n = 300
    fill(las, rng, n, (0, 0, 0))
    nrm = rng.standard_normal((n, 3)).astype(np.float32)
    las.nx, las.ny, las.nz = nrm.T
    las.height = rng.random(n)
    src = tmp_path / "n.las"
    las.write(str(src))
    g = mio.read(src)
    assert g.normals.dtype == np.float32 and np.array_equal(g.normals, nrm)
    assert "nx" not in g.attributes and "height" in g.attributes
    new_n = g.normals.astype(np.float64)
    new_n[::3] *= -1
    out = tmp_path / "o.las"
    mio.write(g.with_points(g.points, new_n), out)
    b = laspy.read(str(out))
    assert np.array_equal(np.column_stack([b.nx, b.ny, b.nz]), new_n.astype(np.float32))
    assert np.array_equal(b.points.array["height"], las.points.array["height"])
    assert np.array_equal(b.points.array["X"], las.points.array["X"])
    new_n[5, 1] = 1e300
    with pytest.raises(InputError, match=r"normals\[5\]: ny = 1e\+300 does not fit the file's float32"):
        mio.write(g.with_points(g.points, new_n), out)
    plain = mio.read(make_las(tmp_path / "p.las", rng))
    with pytest.raises(InputError, match="no per-vertex normals"):
        plain.with_points(plain.points, plain.points)


# ----------------------------------------------------------------------------- waveform packets


@pytest.mark.parametrize("version, point_format", [("1.3", 4), ("1.4", 9)])
@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.seed(7)
def test_internal_waveform_packets_are_kept(tmp_path, rng, version, point_format, suffix):
    src, packets = waveform_file(tmp_path / "w.las", rng, version, point_format, "internal")
    g = mio.read(src)
    assert "waveform packets" in g.extras and "wavepacket_offset" in g.attributes
    new, moved = move(g, rng)
    out = tmp_path / ("o" + suffix)
    mio.write(g.with_points(new), out)
    assert packets_of(out) == packets
    assert_same_file_but_xyz(src, out, moved, new)
    with mio.open(src) as r, r.writer(tmp_path / ("s" + suffix)) as w:
        for chunk in r.chunks(64):
            w.write(chunk, new[chunk.start : chunk.start + len(chunk)])
    assert (tmp_path / ("s" + suffix)).read_bytes() == out.read_bytes()
    with pytest.raises(FormatError, match="waveform packets"):
        mio.write(g, tmp_path / "o.ply")


@pytest.mark.seed(12)
def test_laz_of_waveform_points_on_several_scanner_channels_is_refused(tmp_path, rng):
    src, _ = waveform_file(tmp_path / "w.las", rng, "1.4", 9, "internal")
    data = laspy.read(str(src))
    data.scanner_channel = rng.integers(0, 4, len(data.points)).astype(np.uint8)
    data.write(str(src))
    g = mio.read(src)
    with pytest.raises(InputError, match=r"o\.laz: cannot write this point format 9 file as LAZ: its scanner channel"):
        mio.write(g, tmp_path / "o.laz")
    mio.write(g, tmp_path / "o.las")
    assert_same_file_but_xyz(src, tmp_path / "o.las")
    assert sorted(os.listdir(tmp_path)) == ["o.las", "w.las"]


@pytest.mark.seed(8)
def test_external_waveform_file_is_copied_beside_the_target(tmp_path, rng):
    src, packets = waveform_file(tmp_path / "w.las", rng, "1.3", 4, "external")
    g = mio.read(src)
    assert "waveform packets" in g.extras
    (tmp_path / "out").mkdir()
    out = tmp_path / "out" / "o.las"
    mio.write(g.with_points(g.points + 1), out)
    assert (tmp_path / "out" / "o.wdp").read_bytes() == b"\0" * 60 + packets
    assert sorted(os.listdir(tmp_path / "out")) == ["o.las", "o.wdp"]
    with mio.open(src) as r, r.writer(tmp_path / "out" / "s.laz") as w:
        for chunk in r.chunks(50):
            w.write(chunk, chunk.points)
    assert (tmp_path / "out" / "s.wdp").read_bytes() == (tmp_path / "out" / "o.wdp").read_bytes()
