"""metadeform.io.ply reads the property type names real files use beyond the specification's:
``int64``, ``uint64`` and ``float16``, which trimesh's exporter writes for such attributes."""

from __future__ import annotations

import numpy as np
import pytest
from io_files import bits_equal, header_len

from metadeform import io as mio

VERTEX = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("id", "i8"), ("key", "u8"), ("w", "f2"), ("c", "u1")]
NAMES = {"f4": "float32", "i8": "int64", "u8": "uint64", "f2": "float16", "u1": "uint8"}


def ply(rng, endian, n=20):
    rec = np.zeros(n, dtype=[(k, endian + t) for k, t in VERTEX])
    for k in "xyz":
        rec[k] = rng.standard_normal(n)
    rec["id"] = rng.integers(-(1 << 62), 1 << 62, n)
    rec["key"] = rng.integers(0, 1 << 63, n, dtype=np.uint64) * 2 + 1
    rec["w"] = rng.random(n)
    rec["c"] = rng.integers(0, 256, n)
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    head = ["ply", f"format {fmt} 1.0", f"element vertex {n}"]
    head += [f"property {NAMES[t]} {k}" for k, t in VERTEX] + ["end_header"]
    return ("\n".join(head) + "\n").encode() + rec.tobytes(), rec


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.seed(60)
def test_64_bit_and_half_properties_are_read_and_kept(tmp_path, rng, endian):
    data, rec = ply(rng, endian)
    src = tmp_path / "t.ply"
    src.write_bytes(data)
    g = mio.read(src)
    assert bits_equal(g.points, np.stack([rec[k] for k in "xyz"], axis=1).astype(np.float32))
    for name, t in (("id", "i8"), ("key", "u8"), ("w", "f2")):
        assert bits_equal(g.attributes[name], rec[name].astype(t)), name
    out = tmp_path / "o.ply"
    mio.write(g, out)
    assert out.read_bytes() == data
    mio.write(g.with_points(g.points * 2), out)
    got = out.read_bytes()
    h = header_len(data)
    assert got[:h] == data[:h]
    after = np.frombuffer(got, rec.dtype, offset=h)
    for name in ("id", "key", "w", "c"):
        assert bits_equal(after[name], rec[name]), name
    assert bits_equal(np.stack([after[k] for k in "xyz"], axis=1).astype(np.float32), g.points * 2)


def test_ply_written_by_trimesh_with_int64_and_float16_attributes(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.creation.icosahedron()
    mesh.vertex_attributes["label"] = np.arange(12, dtype=np.int64) * 10**12
    mesh.vertex_attributes["weight"] = np.linspace(0, 1, 12).astype(np.float16)
    for encoding in ("binary", "ascii"):
        path = tmp_path / f"{encoding}.ply"
        path.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding=encoding))
        text = path.read_bytes()[:400]
        assert b"property int64 label" in text and b"property float16 weight" in text
        g = mio.read(path)
        assert np.array_equal(g.points, mesh.vertices.astype(np.float32)) and np.array_equal(g.faces, mesh.faces)
        assert bits_equal(g.attributes["label"], mesh.vertex_attributes["label"])
        assert g.attributes["weight"].dtype == np.float16
        np.testing.assert_allclose(g.attributes["weight"], mesh.vertex_attributes["weight"], atol=1e-3)
        out = tmp_path / f"o_{encoding}.ply"
        mio.write(g.with_points(g.points + 1), out)
        back = trimesh.load(out, process=False)
        assert np.array_equal(back.vertices, (g.points + 1).astype(np.float64))


def test_ascii_int64_is_exact_and_float16_overflow_is_an_error(tmp_path):
    from metadeform import io as mio
    from metadeform.errors import FormatError

    head = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    p = tmp_path / "big.ply"
    p.write_text(head + "property int64 id\nend_header\n0 0 0 9007199254740993\n")
    assert int(mio.read(p).attributes["id"][0]) == 9007199254740993
    p.write_text(head + "property float16 h\nend_header\n0 0 0 70000\n")
    with pytest.raises(FormatError, match=r"vertex 0 property 'h' = 70000\.0 overflows float16"):
        mio.read(p)


@pytest.mark.parametrize("bad_at", [0, 2500])
def test_ascii_values_are_checked_alike_whole_and_streamed(tmp_path, bad_at):
    # The streamed reader (a chunk at a time) checks each property's values as the whole-file
    # reader does: an integer out of its type's range is refused on the same line, never wrapped;
    # 8-byte integers are exact, uint64 to its maximum.
    from metadeform import io as mio
    from metadeform.errors import FormatError

    n = 3000
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uint64 id\nend_header\n"
    )
    ids = [2**64 - 1 - i for i in range(n)]
    lines = [f"0.{i} 0.5 0.5 {i % 256} {ids[i]}\n" for i in range(n)]
    p = tmp_path / "p.ply"
    p.write_text(head + "".join(lines))
    whole = mio.read(p)
    with mio.open(p) as reader:
        streamed = list(reader.chunks(700))
    assert len(streamed) > 4
    for g in (whole.attributes, {k: np.concatenate([c.attributes[k] for c in streamed]) for k in ("red", "id")}):
        assert g["id"].dtype == np.uint64 and g["id"].tolist() == ids
        assert g["red"].tolist() == [i % 256 for i in range(n)]
    lines[bad_at] = f"0.5 0.5 0.5 300 {ids[bad_at]}\n"
    p.write_text(head + "".join(lines))
    message = rf"p\.ply: line {10 + bad_at}: vertex {bad_at} property 'red' = 300 is not a valid uint8$"
    with pytest.raises(FormatError, match=message):
        mio.read(p)
    with pytest.raises(FormatError, match=message):
        with mio.open(p) as reader:
            list(reader.chunks(700))


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.seed(61)
def test_64_bit_and_half_properties_through_npz_come_back_declared_as_they_were(tmp_path, rng, endian):
    # PLY has no standard name for int64, uint64 and float16: a fresh PLY of such attributes is
    # refused, unless the geometry's ply/layout declares them (a PLY's, carried through npz)
    from metadeform.errors import FormatError

    data, _ = ply(rng, endian)
    src = tmp_path / "t.ply"
    src.write_bytes(data)
    mio.write(mio.read(src), tmp_path / "t.npz")
    g = mio.read(tmp_path / "t.npz")
    assert g.attributes["id"].dtype == np.int64 and g.attributes["w"].dtype == np.float16
    mio.write(g, tmp_path / "back.ply")
    assert (tmp_path / "back.ply").read_bytes() == data
    with pytest.raises(FormatError, match=r"the ply format cannot hold id, key, w of"):
        mio.write(g.without(["ply/layout"]), tmp_path / "plain.ply")
