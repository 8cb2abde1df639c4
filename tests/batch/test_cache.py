"""metadeform.batch.cache: mesh and points constraints baked once per batch into OUTDIR/.metadeform."""

from __future__ import annotations

import os

import numpy as np
import pytest
from batch_files import mesh_spec, write_npy, write_spec

import metadeform as md
from metadeform import batch
from metadeform.batch import cache
from metadeform.spec import parse_constraints


def vdbs(out):
    """The grid files of OUTDIR's cache (its lock file left out)."""
    d = out / ".metadeform"
    return sorted(f for f in os.listdir(d) if f != "lock") if d.is_dir() else []


@pytest.fixture
def count_bakes(monkeypatch):
    calls = []
    for name in ("bake_mesh", "bake_points"):
        real = getattr(cache, name)

        def counted(*a, _real=real, _name=name, **k):
            calls.append(_name)
            return _real(*a, **k)

        monkeypatch.setattr(cache, name, counted)
    return calls


def test_one_bake_per_batch_and_reuse_across_batches(tmp_path, rng, count_bakes):
    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(6):
        write_npy(folder / f"p{i}.npy", 500, rng)
    spec = write_spec(tmp_path, mesh_spec(tmp_path))
    rows = batch.run(spec, [folder], tmp_path / "out", jobs=2, progress=False)
    assert {r["status"] for r in rows} == {"ok"} and count_bakes == ["bake_mesh"]
    (grid,) = vdbs(tmp_path / "out")
    assert len(grid) == 64 + 4 and grid.endswith(".vdb")
    mtime = os.stat(tmp_path / "out" / ".metadeform" / grid).st_mtime_ns
    again = batch.run(spec, [folder], tmp_path / "out", jobs=2, progress=False)
    assert count_bakes == ["bake_mesh"] and vdbs(tmp_path / "out") == [grid]
    assert os.stat(tmp_path / "out" / ".metadeform" / grid).st_mtime_ns == mtime
    assert [r["output_sha256"] for r in again] == [r["output_sha256"] for r in rows]


def test_workers_get_vdb_constraints_with_the_same_parameters(tmp_path):
    spec = mesh_spec(tmp_path)
    spec["constraints"][0].update(potential={"bezier": [1.0, 0.8, 0.2, 0.0]}, plateau=0.01)
    p = cache.prepare(write_spec(tmp_path, spec), str(tmp_path / "out" / ".metadeform"))
    assert not (tmp_path / "out").exists()  # prepare writes nothing
    vdb, point = p.spec["constraints"]
    assert vdb["kind"] == "vdb" and vdb["path"] == p.baked[0].path and os.path.isabs(vdb["path"])
    assert (vdb["radius"], vdb["offset"], vdb["plateau"]) == (0.1, [0.0, 0.0, 0.03], 0.01)
    assert vdb["potential"] == parse_constraints(spec, base_dir=tmp_path)[0].to_dict()["potential"]
    assert point["kind"] == "point" and point["center"] == [0.2, 0.2, 0.2]
    assert p.baked[0].voxel_size == 0.01 and p.baked[0].band == 11 and not p.baked[0].cached
    cache.write(p)
    d = md.Deformer.from_spec(p.spec)
    pts = np.random.default_rng(3).random((2000, 3))
    original = md.Deformer.from_spec(write_spec(tmp_path, spec, "again.json"))
    assert np.array_equal(d(pts), original(pts))


@pytest.mark.parametrize(
    "change",
    [
        {"radius": 0.12},
        {"voxel_size": 0.02},
        {"mode": "volume"},
        {"offset": [0, 0, 0.04]},
    ],
)
def test_cache_key(tmp_path, change):
    spec = mesh_spec(tmp_path)
    base = cache.prepare(write_spec(tmp_path, spec), str(tmp_path / "c"))
    spec["constraints"][0].update(change)
    other = cache.prepare(write_spec(tmp_path, spec, "other.json"), str(tmp_path / "c"))
    same = "offset" in change  # the grid does not depend on the offset
    assert (other.baked[0].path == base.baked[0].path) == same


def test_key_follows_the_file_content(tmp_path):
    spec = mesh_spec(tmp_path)
    spec_path = write_spec(tmp_path, spec)
    first = cache.prepare(spec_path, str(tmp_path / "c"))
    with open(tmp_path / "sphere.obj", "a") as f:
        f.write("v 0.5 0.5 0.5\n")  # same triangles, other bytes
    assert cache.prepare(spec_path, str(tmp_path / "c")).baked[0].path != first.baked[0].path


def test_points_constraints_are_baked_from_files_and_arrays(tmp_path, rng):
    write_npy(tmp_path / "fragment.npy", 300, rng)
    inline = rng.random((200, 3)).tolist()
    spec = {
        "constraints": [
            {"kind": "points", "path": "fragment.npy", "radius": 0.1, "offset": [0, 0, 0.01], "voxel_size": 0.02},
            {"kind": "points", "points": inline, "radius": 0.1, "offset": [0, 0.01, 0], "voxel_size": 0.02},
        ]
    }
    p = cache.prepare(write_spec(tmp_path, spec), str(tmp_path / "c"))
    assert [b.kind for b in p.baked] == ["points", "points"] and len({b.path for b in p.baked}) == 2
    assert [e["kind"] for e in p.spec["constraints"]] == ["vdb", "vdb"]


def test_exact_meshes_are_not_baked(tmp_path):
    pytest.importorskip("open3d")
    spec = mesh_spec(tmp_path, exact=True)
    p = cache.prepare(write_spec(tmp_path, spec), str(tmp_path / "c"))
    assert p.baked == []
    mesh = p.spec["constraints"][0]
    assert mesh["kind"] == "mesh" and mesh["exact"] is True and mesh["path"] == str(tmp_path / "sphere.obj")
    assert p.identity["constraints"][0]["path"].startswith("sha256:")


def test_damaged_cache_file_is_baked_again(tmp_path, count_bakes):
    spec = write_spec(tmp_path, mesh_spec(tmp_path))
    p = cache.prepare(spec, str(tmp_path / "c"))
    cache.write(p)
    with open(p.baked[0].path, "wb") as f:
        f.write(b"not a vdb")
    q = cache.prepare(spec, str(tmp_path / "c"))
    assert not q.baked[0].cached and count_bakes == ["bake_mesh", "bake_mesh"]
    cache.write(q)
    assert cache.prepare(spec, str(tmp_path / "c")).baked[0].cached


def test_spec_hash_names_files_by_content(tmp_path):
    spec = write_spec(tmp_path, mesh_spec(tmp_path))
    a = cache.prepare(spec, str(tmp_path / "c1"))
    b = cache.prepare(spec, str(tmp_path / "c2"))  # another OUTDIR: same identity
    assert a.spec != b.spec and a.identity == b.identity
    assert cache.spec_sha256(a, {"check": False}) == cache.spec_sha256(b, {"check": False})
    assert cache.spec_sha256(a, {"check": False}) != cache.spec_sha256(a, {"check": True})
