"""metadeform.io.read / write: dispatch by extension or format=, conversions between formats, fuzzed
files, and byte-exact round trips of pymeshlab's sample meshes."""

from __future__ import annotations

import numpy as np
import pytest
from io_files import FORMATS, OBJ, make_mesh, ply_bytes

from metadeform import io as mio
from metadeform.errors import FormatError, InputError, MetadeformWarning
from metadeform.io._format import RangedReader


@pytest.mark.seed(10)
def test_cross_format_names_what_the_target_cannot_hold(tmp_path, rng):
    mesh = make_mesh(rng)
    src = tmp_path / "m.ply"
    src.write_bytes(ply_bytes("binary_big_endian", mesh))
    g = mio.read(src)
    assert list(g.attributes) == ["red", "green", "blue", "quality", "label"]
    assert g.extras == ()  # the header's lines and the other elements are metadata, carried by npz
    content = ["ply/comments", "ply/obj_info", "ply/element/camera", "ply/element/face", "ply/element/edge"]
    assert sorted(g.metadata) == sorted(["ply/layout", *content])
    # nothing is lost silently: an error names every attribute, comment and element the target cannot hold
    with pytest.raises(
        FormatError,
        match=r"conv\.obj: the obj format cannot hold red, green, blue, quality, label, "
        r"ply/comments, ply/obj_info, ply/element/camera, ply/element/face, ply/element/edge of .*m\.ply; "
        r".*--drop-attributes",
    ):
        mio.write(g, tmp_path / "conv.obj")
    assert not (tmp_path / "conv.obj").exists()
    with pytest.raises(FormatError, match=r"the npy format cannot hold normals, faces, red"):
        mio.write(g, tmp_path / "conv.npy")
    for ext in (".obj", ".xyz", ".npy"):
        out = tmp_path / f"conv{ext}"
        with pytest.warns(MetadeformWarning, match=r"dropped .*ply/element/edge"):
            dropped = mio.write(g, out, drop_attributes=True)
        assert "ply/element/camera" in dropped and "ply/layout" not in dropped
        back = mio.read(out)
        # text holds float32 values in their float32 shortest form: they read back to the same float32
        assert np.array_equal(back.points.astype(g.points.dtype), g.points), ext
        if ext == ".obj":
            assert np.array_equal(back.faces, g.faces) and np.array_equal(back.normals, g.normals)
        if ext == ".xyz":  # text columns hold the normals and every attribute, declared in a header comment
            assert dropped == ["faces", *content]
            assert np.array_equal(back.normals.astype(g.normals.dtype), g.normals)
            for name, values in g.attributes.items():
                assert np.array_equal(back.attributes[name].astype(values.dtype), values), name
    # obj -> ply: a fresh binary_little_endian PLY with normals and faces
    mio.write(mio.read(tmp_path / "conv.obj"), tmp_path / "conv.ply")
    assert b"format binary_little_endian 1.0" in (tmp_path / "conv.ply").read_bytes()[:60]
    fresh = mio.read(tmp_path / "conv.ply")
    assert np.array_equal(fresh.points, g.points) and fresh.points.dtype == np.float64
    assert np.array_equal(fresh.faces, g.faces) and np.array_equal(fresh.normals, g.normals)
    # ply -> ply from another file's geometry: every attribute with its type
    mio.write(g.without(content), tmp_path / "attrs.ply")
    back = mio.read(tmp_path / "attrs.ply")
    for name, values in g.attributes.items():
        assert back.attributes[name].dtype == values.dtype and np.array_equal(back.attributes[name], values), name
    # an explicit format overrides the extension
    with pytest.warns(MetadeformWarning, match="dropped faces"):
        mio.write(g, tmp_path / "conv.dat", format="xyz", drop_attributes=True)
    assert np.array_equal(mio.read(tmp_path / "conv.dat", format="xyz").points.astype(np.float32), g.points)


def test_overflowing_coordinate_is_an_error_naming_the_point(tmp_path):
    src = tmp_path / "f.ply"
    mio.write(mio.Geometry(np.zeros((4, 3), dtype=np.float32)), src)
    g = mio.read(src)
    bad = g.points.astype(np.float64)
    bad[2, 1] = 1e300
    with pytest.raises(InputError, match=r"^points\[2\]: y = 1e\+300 does not fit the file's float32$"):
        mio.write(g.with_points(bad), tmp_path / "out.ply")
    assert not (tmp_path / "out.ply").exists()


def test_unknown_extension_and_missing_file(tmp_path):
    path = tmp_path / "mesh.vtk"
    path.write_bytes(b"# vtk DataFile\n")
    with pytest.raises(
        FormatError, match=r"extension '\.vtk'; supported: \.npy, \.xyz, \.txt, \.pts, \.csv, \.ply, \.obj"
    ):
        mio.read(path)
    with pytest.raises(FormatError, match="supported: .npy"):
        mio.write(mio.Geometry(np.zeros((1, 3))), tmp_path / "out.vtk")
    with pytest.raises(FormatError, match="no such file"):
        mio.read(tmp_path / "missing.ply")
    (tmp_path / "dir.ply").mkdir()
    with pytest.raises(FormatError, match="is a directory"):
        mio.read(tmp_path / "dir.ply")
    with pytest.raises(InputError, match="format: expected one of"):
        mio.read(path, format="vtk")
    path.write_text("1 2 3\n")
    assert np.array_equal(mio.read(path, format="xyz").points, [[1, 2, 3]])


@pytest.mark.seed(14)
def test_fuzzed_files_raise_only_format_errors(tmp_path, rng):
    samples = {f"{fmt}.ply": ply_bytes(fmt, make_mesh(rng, n=6)) for fmt in FORMATS}
    samples["t.obj"] = OBJ.encode()
    samples["t.xyz"] = b"# c\n1 2 3 4\n5 6 7\n8 9 10 a b\n"
    for name, data in samples.items():
        path = tmp_path / name
        variants = [data[:k] for k in range(0, len(data), max(1, len(data) // 40))]
        for _ in range(40):
            d = bytearray(data)
            d[rng.integers(0, len(d))] = rng.integers(0, 256)
            variants.append(bytes(d))
        for v in variants:
            path.write_bytes(v)
            try:
                g = mio.read(path)
            except FormatError as exc:
                assert "\n" not in str(exc)
                continue
            mio.write(g.with_points(g.points), tmp_path / ("out_" + name))
            assert (tmp_path / ("out_" + name)).read_bytes() == v


@pytest.mark.parametrize("sample", ["cow_obj", "bunny_obj", "face000_ply", "chameleon_pts"])
@pytest.mark.meshlab
def test_sample_meshes_round_trip(tmp_path, request, sample):
    path = request.getfixturevalue(sample)  # skips when pymeshlab or the file is missing
    pymeshlab = pytest.importorskip("pymeshlab")
    name = path.name
    original = path.read_bytes()
    g = mio.read(path)
    assert len(g) > 1000 and np.isfinite(g.points).all()
    out = tmp_path / name
    mio.write(g.with_points(g.points.copy()), out)
    assert out.read_bytes() == original
    assert path.read_bytes() == original
    if name != "chameleon.pts":
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(path))
        m = ms.current_mesh()
        assert np.array_equal(m.vertex_matrix(), g.points.astype(np.float64))
        assert np.array_equal(m.face_matrix(), g.faces)
        # a moved copy is read back by pymeshlab with the new coordinates
        moved = g.points + g.points.dtype.type(0.125)
        mio.write(g.with_points(moved), out)
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(out))
        m2 = ms.current_mesh()
        assert np.array_equal(m2.vertex_matrix(), moved.astype(np.float64))
        assert np.array_equal(m2.face_matrix(), g.faces)
    if name == "bunny.obj":
        assert g.normals is not None and g.normals.shape == g.points.shape
    if name == "chameleon.pts":
        assert g.format == "expe" and g.normals is not None


def test_io_write_alone_decides_same_format_or_fresh(tmp_path, monkeypatch):
    """io.write calls a format's write_same for a geometry read from it (with its state) and
    write_fresh for any other, which gets no state; a format with one deciding write still works."""
    calls = []

    def writer(kind):
        def write(geometry, path):
            calls.append((kind, geometry._state, geometry.format))
            open(path, "wb").close()

        return write

    fmt = mio.Format(
        "rec",
        (".rec",),
        lambda path: mio.Geometry(np.zeros((2, 3)), format="rec", source=path, _state="S"),
        None,
        lambda g: [],
        write_same=writer("same"),
        write_fresh=writer("fresh"),
    )
    monkeypatch.setitem(mio.FORMATS, "rec", fmt)
    read = fmt.read(str(tmp_path / "in.rec"))
    mio.write(read.with_points(read.points + 1), tmp_path / "a", format="rec")
    mio.write(mio.Geometry(np.zeros((2, 3))), tmp_path / "b", format="rec")
    mio.write(mio.Geometry(np.zeros((2, 3)), format="rec"), tmp_path / "c", format="rec")  # no state: fresh
    mio.write(mio.Geometry(np.zeros((2, 3)), format="npz", _state="T"), tmp_path / "d", format="rec")
    assert calls == [("same", "S", "rec"), ("fresh", None, None), ("fresh", None, None), ("fresh", None, None)]
    calls.clear()
    legacy = mio.Format("old", (".old",), fmt.read, writer("one"), lambda g: [])
    monkeypatch.setitem(mio.FORMATS, "old", legacy)
    mio.write(read, tmp_path / "e", format="old")
    assert calls == [("one", None, None)]  # the state is another format's: dropped
    with pytest.raises(TypeError, match="give write_same and write_fresh, or write"):
        mio.Format("bad", (".bad",), fmt.read, None, lambda g: [], write_same=writer("same"))


def hint(exc_info):
    """The format names of a refusal's hint ([] where it says none holds them)."""
    msg = str(exc_info.value)
    if "no format holds them all" in msg:
        return []
    return msg.split("write a format that holds them (")[1].split(")")[0].split(", ")


@pytest.mark.seed(15)
def test_the_hint_names_only_formats_that_hold_everything_lost(tmp_path, rng):
    mesh = make_mesh(rng)
    src = tmp_path / "m.ply"
    src.write_bytes(ply_bytes("binary_big_endian", mesh))
    g = mio.read(src)
    # other PLY elements and comments: PLY itself, and npz that holds every metadata item
    with pytest.raises(FormatError) as exc_info:
        mio.write(g, tmp_path / "o.obj")
    assert {"ply", "npz"} <= set(hint(exc_info))
    assert not {"obj", "xyz", "npy", "pcd", "stl", "off"} & set(hint(exc_info))
    # extras have no fresh form: only their own format (a same-format write) keeps them
    np.savez(tmp_path / "u.npz", points=np.zeros((3, 3)), transform=np.eye(4))
    u = mio.read(tmp_path / "u.npz")
    assert u.extras == ("transform",)
    with pytest.raises(FormatError, match="the ply format cannot hold transform") as exc_info:
        mio.write(u, tmp_path / "o.ply")
    assert hint(exc_info) == ["npz"]
    # per-point attributes with their types: every format whose fresh write holds them, no other
    g2 = g.without([k for k in g.metadata if k != "ply/layout"])
    with pytest.raises(FormatError) as exc_info:
        mio.write(g2, tmp_path / "o.obj")
    holders = hint(exc_info)
    assert {"ply", "npz", "xyz"} <= set(holders) and not {"obj", "npy", "stl"} & set(holders)
    for name in holders:  # each one named does hold them all
        assert not set(mio.FORMATS[name].lost(g2)) & {"red", "green", "blue", "quality", "label"}, name
    # metadata: npz holds every key, a format without the prefix does not
    m = mio.Geometry(rng.standard_normal((4, 3)), metadata={"ply/header": b"{}"})
    with pytest.raises(FormatError, match="the xyz format cannot hold ply/header") as exc_info:
        mio.write(m, tmp_path / "o.xyz")
    assert "npz" in hint(exc_info) and not {"xyz", "obj", "npy", "stl", "off"} & set(hint(exc_info))
    # nothing holds a Python object attribute
    bad = mio.Geometry(np.zeros((2, 3)), attributes={"obj": np.array([{}, []], dtype=object)})
    with pytest.raises(FormatError, match=r"cannot hold obj; no format holds them all, or drop them") as exc_info:
        mio.write(bad, tmp_path / "o.npz")
    assert "\n" not in str(exc_info.value)


def _ranged_sources(tmp_path, rng):
    np.save(tmp_path / "p.npy", rng.standard_normal((2_503, 3)).astype(">f4"))
    (tmp_path / "b.ply").write_bytes(ply_bytes("binary_big_endian", make_mesh(rng, n=2_503)))
    (tmp_path / "l.ply").write_bytes(ply_bytes("binary_little_endian", make_mesh(rng, n=2_503)))
    return ["p.npy", "b.ply", "l.ply"]


@pytest.mark.seed(16)
def test_ranged_reads_and_writes_give_the_whole_file_bytes(tmp_path, rng):
    """record_span / chunks(start=, stop=) / writer_at: pieces written into one preallocated copy
    give the bytes of a whole streamed write; each piece's chunks are the whole read's."""
    for name in _ranged_sources(tmp_path, rng):
        src = tmp_path / name
        data = src.read_bytes()
        with mio.open(src) as reader, reader.writer(tmp_path / f"whole_{name}") as w:
            whole = []
            for c in reader.chunks(700):
                whole.append(c.points.copy())
                w.write(c, c.points * 2 + 1)
        whole = np.concatenate(whole)
        piece = tmp_path / f"piece_{name}"
        piece.write_bytes(data)  # the bytes around the records are the input's
        with mio.open(src) as reader:
            start, end, record = reader.record_span()
            assert (end - start) == reader.n_points * record and 0 < start < end <= len(data)
            for a, b in [(1_800, 2_503), (0, 1_000), (1_000, 1_800), (5, 5)]:
                with open(piece, "r+b") as f, reader.writer_at(f, a, b) as w:
                    chunks = list(reader.chunks(300, start=a, stop=b))
                    assert [c.start for c in chunks] == list(range(a, b, 300)), name
                    got = np.concatenate([c.points for c in chunks]) if chunks else np.zeros((0, 3))
                    assert np.array_equal(got, whole[a:b]), name
                    for c in chunks:
                        w.write(c, c.points * 2 + 1)
        assert piece.read_bytes() == (tmp_path / f"whole_{name}").read_bytes(), name
        assert src.read_bytes() == data


@pytest.mark.seed(17)
def test_ranged_access_refusals(tmp_path, rng):
    _ranged_sources(tmp_path, rng)
    with mio.open(tmp_path / "p.npy") as reader:
        with pytest.raises(InputError, match=r"^start, stop: expected 0 <= start <= stop <= 2503"):
            next(reader.chunks(10, start=10, stop=2_504))
        with pytest.raises(InputError, match=r"start, stop: expected"):
            reader.writer_at(None, 5, 4)
        with open(tmp_path / "p.npy", "r+b") as f:
            w = reader.writer_at(f, 0, 100)
            with pytest.raises(InputError, match=r"expected the chunk starting at point 0, got 50"):
                w.write(next(reader.chunks(50, start=50, stop=100)), np.zeros((50, 3)))
            with pytest.raises(InputError, match=r"only points 0\.\.-1 of 0\.\.99 written"):
                w.commit()
    (tmp_path / "a.ply").write_bytes(ply_bytes("ascii", make_mesh(rng, n=20)))
    with mio.open(tmp_path / "a.ply") as reader:
        assert reader.record_span() is None
        assert sum(len(c) for c in reader.chunks(7, start=0, stop=20)) == 20  # the whole range is fine
        with pytest.raises(FormatError, match="an ASCII PLY is read from its first vertex to its last"):
            next(reader.chunks(7, start=3))
        with pytest.raises(FormatError, match="not fixed-size records"):
            reader.writer_at(None, 0, 20)
    for name, ranged in [("b.ply", True), ("p.npy", True), ("a.ply", True), ("f.npy", False)]:
        if name == "f.npy":
            np.save(tmp_path / name, np.asfortranarray(np.zeros((4, 3))))  # read whole: no ranged access
        with mio.open(tmp_path / name) as reader:
            assert isinstance(reader, RangedReader) == ranged, name
