"""The .vdb files (metadeform.vdb): list, read and write grids with their metadata, broken and foreign
files, grids whose band is too narrow for the radius."""

import numpy as np
import pytest
from meshes import icosphere

from metadeform import vdb
from metadeform.errors import FormatError, InputError


def test_bad_vdb_files(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        vdb.read_grid(tmp_path / "missing.vdb")
    bad = tmp_path / "corrupt.vdb"
    bad.write_bytes(b"this is not a vdb file" * 10)
    with pytest.raises(FormatError, match="not a readable .vdb file"):
        vdb.read_grid(bad)
    V, F = icosphere(1)
    g = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    g.name = "ball"
    good = tmp_path / "ball.vdb"
    vdb.write_grids(good, [g])
    # A truncated file is refused before OpenVDB reads a grid from it (whose reads past the end
    # would leave counts unset and allocate gigabytes), whether it ends in the header, in the
    # grid descriptors or one byte before the grid's end.
    data = good.read_bytes()
    trunc = tmp_path / "trunc.vdb"
    for cut in (0, 8, 100, 150, 200, 400, 5000, len(data) // 2, len(data) - 1):
        trunc.write_bytes(data[:cut])
        with pytest.raises(FormatError, match=rf"trunc\.vdb: truncated \.vdb file \(.*{cut} bytes\)$"):
            vdb.read_grid(trunc, "ball")
        with pytest.raises(FormatError, match="truncated"):
            vdb.list_grids(trunc)
    with pytest.raises(InputError, match=r"no grid named 'cow' in .*ball.vdb \(grids: 'ball'\)"):
        vdb.read_grid(good, "cow")
    vec = tmp_path / "vec.vdb"
    from metadeform._core import vdb as core_vdb

    core_vdb._write_test_grid(str(vec), "vel", "vec3s")
    with pytest.raises(FormatError, match="grid 'vel' has type 'vec3s'; expected a float grid"):
        vdb.read_grid(vec, "vel")
    # a foreign grid (no metadeform metadata) must be a level set
    fog = vdb.bake_mesh(V, F, radius=0.2, mode="volume", voxel_size=0.05, cache=False)
    fog.name = "fog"
    fog.remove_metadata("metadeform_mode")
    fog.handle.set_grid_class("fog volume")
    vdb.write_grids(tmp_path / "fog.vdb", [fog])
    with pytest.raises(FormatError, match="grid 'fog' has class 'fog volume'; a vdb constraint needs a level set"):
        vdb.read_grid(tmp_path / "fog.vdb")
    # ... and several grids need a name
    vdb.write_grids(tmp_path / "two.vdb", [g, fog])
    with pytest.raises(InputError, match="holds 2 grids .*name one"):
        vdb.read_grid(tmp_path / "two.vdb")


@pytest.mark.seed(5)
def test_write_read_round_trip(tmp_path, rng):
    V, F = icosphere(2)
    g = vdb.bake_mesh(V, F, radius=0.25, mode="volume", voxel_size=0.04, source_hash="abc123", cache=False)
    g.name = "sphere"
    g.set_metadata("note", "hello")
    path = tmp_path / "out.vdb"
    vdb.write_grids(path, [g], {"who": "test", "n": 3})
    assert [p.name for p in tmp_path.iterdir()] == ["out.vdb"]  # no temporary left behind
    assert vdb.list_grids(path) == [{"name": "sphere", "type": "float", "class": "level set"}]
    h = vdb.read_grid(path, "sphere")
    meta = h.metadata
    assert meta["metadeform_source_hash"] == "abc123"
    assert meta["metadeform_mode"] == "volume" and meta["metadeform_source"] == "mesh"
    assert meta["metadeform_voxel_size"] == pytest.approx(0.04)
    assert meta["metadeform_band"] == vdb.band_voxels(0.25, 0.04)
    assert meta["metadeform_radius"] == pytest.approx(0.25)
    assert meta["note"] == "hello"
    assert h.mode == "volume" and h.voxel_size == pytest.approx(0.04)
    np.testing.assert_allclose(h.index_to_world, g.index_to_world)
    _, fmeta = vdb.read_grids(path)
    assert fmeta["who"] == "test" and fmeta["n"] == 3
    P = rng.uniform(-1.4, 1.4, (5000, 3))
    np.testing.assert_allclose(h.sample(P), g.sample(P), atol=1e-6)
    with pytest.raises(InputError, match="names must be unique"):
        vdb.write_grids(tmp_path / "dup.vdb", [g, h])
    assert not (tmp_path / "dup.vdb").exists()


@pytest.mark.seed(6)
def test_narrow_band_grid_is_rebuilt_or_refused(tmp_path, rng):
    V, F = icosphere(2)
    u = vdb.bake_mesh(V, F, radius=0.1, mode="surface", voxel_size=0.04, cache=False)
    u.name = "s"
    path = tmp_path / "s.vdb"
    vdb.write_grids(path, [u])
    # an unsigned grid baked for R = 0.1: a larger R needs a new bake
    with pytest.raises(InputError, match="bake it again with this radius"):
        vdb.read_grid(path, "s", radius=0.5)
    assert vdb.read_grid(path, "s", radius=0.1).band_distance >= 0.1
    # a level set with a narrow band is rebuilt with a band wide enough for R
    g = vdb.bake_mesh(V, F, radius=0.1, mode="volume", voxel_size=0.04, cache=False)
    g.name = "s"
    g.remove_metadata("metadeform_mode")  # as if made by another tool
    vdb.write_grids(tmp_path / "foreign.vdb", [g])
    wide = vdb.read_grid(tmp_path / "foreign.vdb", radius=0.5)
    assert wide.band_distance >= 0.5 + 0.04 and wide.grid_class == "level set" and wide.name == "s"
    P = rng.uniform(-1.5, 1.5, (20_000, 3))
    exact = np.maximum(np.linalg.norm(P, axis=1) - 1.0, 0)
    m = exact < 0.5
    assert np.percentile(np.abs(wide.sample(P)[m] - exact[m]), 99) < 0.04  # icosphere faceting + 1 voxel


@pytest.mark.parametrize("voxel_size", [0.005, 0.01, 0.0125, 0.03])
@pytest.mark.parametrize("radius", [0.05, 0.1, 0.3, 0.35])
@pytest.mark.slow
def test_baked_grid_reads_back_for_the_radius_it_was_baked_for(tmp_path, voxel_size, radius):
    # bake once, use many times: a grid baked for R has the band (ceil(R / v) + 1) v (float32), and
    # must be accepted by a vdb constraint of the same R, exactly at the band's edge
    V, F = icosphere(2, radius=0.5)
    g = vdb.bake_mesh(V, F, radius=radius, voxel_size=voxel_size, cache=False)
    g.name = "shape"
    path = tmp_path / "shape.vdb"
    vdb.write_grids(path, [g])
    back = vdb.read_grid(path, radius=radius)
    assert back.band_distance == g.band_distance
    import metadeform as md

    c = md.Vdb(path=str(path), radius=radius, offset=[0, 0, 0.01])
    direct = md.Mesh(vertices=V, faces=F, radius=radius, voxel_size=voxel_size, offset=[0, 0, 0.01])
    P = np.random.default_rng(1).uniform(-1, 1, (2000, 3))
    np.testing.assert_array_equal(md.Deformer([c])(P), md.Deformer([direct])(P))
    with pytest.raises(InputError, match="the radius needs at least"):
        vdb.read_grid(path, radius=radius + 2 * voxel_size)
