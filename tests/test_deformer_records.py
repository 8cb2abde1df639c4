"""The deformer on a file's fixed-size records in place (Deformer._deform_records, io.Records):
the same bits as the array path, every other byte untouched, the counts, and the overflow errors."""

import numpy as np
import pytest
from io_files import VERTEX

import metadeform as md
from metadeform.errors import InputError
from metadeform.io import Records

# Record layouts as files have them: PLY x y z + colours (15 bytes, unaligned floats), PLY with
# normals and more, float64 positions, LAS-like int32 X Y Z with float32 normals in extra bytes.
PLY_RGB = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
PLY_NORMALS = VERTEX  # x y z, nx ny nz, colours, a float64 quality and an int32 label (tests/io_files.py)
PLY_DOUBLE = [("label", "<i2"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
LAS_LIKE = [("X", "<i4"), ("Y", "<i4"), ("Z", "<i4"), ("intensity", "<u2"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]


def _deformer(precision="float64"):
    return md.Deformer(
        [
            md.Point(center=[0, 0, 0], radius=0.6, offset=[0.1, 0, 0.05]),
            md.Point(center=[0.3, 0, 0], radius=0.5, offset=[0, 0.08, 0], potential="murakami"),
            md.Segment(start=[-0.5, 0, 0], end=[0.5, 0.2, 0], radius=0.4, offset=[0, 0.05, 0]),
            md.Point(center=[0, 0, 0.2], radius=0.5, plateau=0.1, offset=[0.05, 0, 0], metric="manhattan"),
        ],
        precision=precision,
    )


def _records(rng, dtype, n=3000, scale=None, offset=None):
    rec = np.zeros(n, dtype=dtype)
    for name in rec.dtype.names:
        t = rec.dtype[name]
        if name in "XYZ":
            j = "XYZ".index(name)
            rec[name] = np.rint((rng.uniform(-1, 1, n) - offset[j]) / scale[j])
        elif t.kind == "f":
            rec[name] = rng.uniform(-1, 1, n)
        else:
            rec[name] = rng.integers(0, 100, n)
    return rec


def _positions(rec, names, scale=None, offset=None):
    cols = [rec[k].astype(np.float64) * scale[j] + offset[j] if scale else rec[k] for j, k in enumerate(names)]
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("dtype", [PLY_RGB, PLY_NORMALS, PLY_DOUBLE])
@pytest.mark.parametrize("weighted", [False, True])
def test_float_records_equal_the_array_path(rng, dtype, weighted):
    d = _deformer()
    rec = _records(rng, dtype)
    rec["x"][:3] = [np.nan, np.inf, -np.inf]
    before = rec.copy()
    names = ("nx", "ny", "nz") if "nx" in rec.dtype.names else None
    pts = _positions(rec, ("x", "y", "z"))
    w = rng.random(len(rec)) if weighted else None
    if names:
        nrm = _positions(rec, names)
        new, new_n = d.deform_with_normals(pts, nrm, weights=w)
    else:
        new, new_n = d(pts, weights=w), None
    moved, nonfinite = d._deform_records(Records(rec, ("x", "y", "z"), names), weights=w)
    for j, k in enumerate("xyz"):
        assert rec[k].tobytes() == new[:, j].astype(rec.dtype[k]).tobytes()
    if names:
        for j, k in enumerate(names):
            assert rec[k].tobytes() == new_n[:, j].astype(rec.dtype[k]).tobytes()
    for k in rec.dtype.names:
        if k not in "xyz" and k not in (names or ()):
            assert rec[k].tobytes() == before[k].tobytes()
    finite = np.isfinite(pts).all(axis=1)
    assert nonfinite == 3
    assert moved == int(((new != pts).any(axis=1) & finite).sum()) > 100


def test_normals_false_leaves_them(rng):
    d = _deformer()
    rec = _records(rng, PLY_NORMALS)
    before = rec.copy()
    moved, _ = d._deform_records(Records(rec, ("x", "y", "z"), ("nx", "ny", "nz")), normals=False)
    assert moved > 100
    assert all(rec[k].tobytes() == before[k].tobytes() for k in ("nx", "ny", "nz", "red", "quality", "label"))
    assert np.array_equal(_positions(rec, "xyz"), d(_positions(before, "xyz")))


def test_float32_precision(rng):
    d = _deformer("float32")
    rec = _records(rng, PLY_RGB)
    pts = _positions(rec, "xyz")
    d._deform_records(Records(rec, ("x", "y", "z")))
    assert np.array_equal(_positions(rec, "xyz"), d(pts))


@pytest.mark.parametrize("weighted", [False, True])
def test_int32_records_are_requantized_like_las(rng, weighted):
    d = _deformer()
    scale, offset = (0.001, 0.002, 0.0005), (0.25, -0.5, 3.0)
    rec = _records(rng, LAS_LIKE, scale=scale, offset=offset)
    before = rec.copy()
    pts = _positions(rec, "XYZ", scale, offset)
    nrm = _positions(rec, ("nx", "ny", "nz")).astype(np.float64)
    w = rng.random(len(rec)) if weighted else None
    new, new_n = d.deform_with_normals(pts, nrm, weights=w)
    moved, nonfinite = d._deform_records(Records(rec, ("X", "Y", "Z"), ("nx", "ny", "nz"), scale, offset), weights=w)
    changed = new != pts
    for j, k in enumerate("XYZ"):
        want = np.where(changed[:, j], np.rint((new[:, j] - offset[j]) / scale[j]), before[k]).astype(np.int32)
        assert np.array_equal(rec[k], want)
    for j, k in enumerate(("nx", "ny", "nz")):
        assert rec[k].tobytes() == new_n[:, j].astype(np.float32).tobytes()
    assert rec["intensity"].tobytes() == before["intensity"].tobytes()
    assert (moved, nonfinite) == (int(changed.any(axis=1).sum()), 0)


def test_overflow_names_the_point(rng):
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=0.5, offset=[0, 1e300, 0])])
    rec = _records(rng, PLY_RGB, n=100)
    rec["x"], rec["y"], rec["z"] = 5.0, 5.0, 5.0  # far from the point: they stay
    rec["x"][60:] = 0.0
    rec["y"][60:] = 0.0
    rec["z"][60:] = 0.0
    with pytest.raises(InputError, match=r"^points\[1060\]: y = 1e\+300 does not fit the file's float32$"):
        d._deform_records(Records(rec, ("x", "y", "z")), start=1000)
    scale, offset = (0.001, 0.001, 0.001), (0.0, 0.0, 0.0)
    las = np.zeros(10, dtype=LAS_LIKE)
    d2 = md.Deformer([md.Point(center=[0, 0, 0], radius=0.5, offset=[0, 0, 1e7])])
    with pytest.raises(
        InputError,
        match=r"^points\[0\]: z = 10000000\.0 does not fit the LAS file's int32 coordinates "
        r"\(scale 0\.001, offset 0\.0\)$",
    ):
        d2._deform_records(Records(las, ("X", "Y", "Z"), None, scale, offset, "the LAS file's int32 coordinates"))


@pytest.mark.parametrize(
    "dtype, position",
    [
        ([("x", ">f4"), ("y", ">f4"), ("z", ">f4")], ("x", "y", "z")),  # not this machine's byte order
        ([("x", "<i2"), ("y", "<i2"), ("z", "<i2")], ("x", "y", "z")),  # not a type the pass writes
        ([("x", "<f4"), ("y", "<f8"), ("z", "<f4")], ("x", "y", "z")),  # mixed types
        ([("x", "<i4"), ("y", "<i4"), ("z", "<i4")], ("x", "y", "z")),  # int32 without a scale
    ],
)
def test_other_layouts_are_left_to_the_array_path(dtype, position):
    rec = np.zeros(10, dtype=dtype)
    before = rec.tobytes()
    assert _deformer()._deform_records(Records(rec, position)) is None
    assert rec.tobytes() == before
    ro = np.zeros(10, dtype=PLY_RGB)
    ro.flags.writeable = False
    assert _deformer()._deform_records(Records(ro, ("x", "y", "z"))) is None


@pytest.mark.parametrize("fmt", ["ascii", "binary"])
def test_a_writer_refuses_no_points_for_a_chunk_without_records(tmp_path, rng, fmt):
    from metadeform import io

    src = tmp_path / "in.ply"
    io.write(io.Geometry(rng.random((50, 3)).astype(np.float32)), src)
    if fmt == "ascii":
        text = src.read_bytes().replace(b"binary_little_endian", b"ascii")
        g = io.read(src)
        src.write_bytes(text.split(b"end_header\n")[0] + b"end_header\n")
        with open(src, "ab") as f:
            f.write("".join(f"{a} {b} {c}\n" for a, b, c in g.points.tolist()).encode())
    with io.open(src) as reader:
        w = reader.writer(str(tmp_path / "out.ply"))
        c = next(iter(reader.chunks()))
        if fmt == "binary":
            c.records = None  # as if the reader had none
        with pytest.raises(InputError, match=r"^points: None is only for a chunk whose records were deformed"):
            w.write(c, None)
        w.abort()
    assert not (tmp_path / "out.ply").exists()


def test_an_unchanged_axis_keeps_its_integer(rng):
    """A point moved along z only keeps its X and Y integers, even where X * scale + offset does not
    give X back when re-quantized (an offset far larger than the scale's precision)."""
    scale, offset = (0.001, 0.001, 0.001), (1e13, 0.0, 0.0)  # a double step near 1e13 is 0.002
    rec = np.zeros(2000, dtype=LAS_LIKE)
    rec["X"] = rng.integers(-1000, 1000, len(rec))
    rec["Y"] = rng.integers(-1000, 1000, len(rec))
    rec["Z"] = rng.integers(-1000, 1000, len(rec))
    before = rec.copy()
    d = md.Deformer([md.Point(center=[1e13, 0, 0], radius=5.0, offset=[0, 0, 0.01])])
    moved, _ = d._deform_records(Records(rec, ("X", "Y", "Z"), None, scale, offset))
    assert moved == len(rec)
    assert np.array_equal(rec["X"], before["X"]) and np.array_equal(rec["Y"], before["Y"])
    assert (rec["Z"] != before["Z"]).all()
