"""Only regular files are read: a FIFO, a device, a socket or a directory given as an input, as a
constraint's shape or as a spec is refused at once, naming what it is (never opened for reading: a
FIFO would block, ``/dev/zero`` never ends). Every test runs under a guard that fails it instead of
hanging."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from special_files import NAMES, needs_posix, no_hang, special

import metadeform as md
from metadeform import io
from metadeform.batch import storage
from metadeform.errors import FormatError
from metadeform.io import _regular

pytestmark = needs_posix

KINDS = ["fifo", "socket", "device", "directory"]
POINT = {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.1]}


def refusal(path, kind):
    if kind == "directory":
        return f"{path}: is a directory, not a file"
    return f"{path}: is {NAMES[kind]}, not a regular file"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", ["in.xyz", "in.las", "in.ply", "in.npy"])
def test_read_and_open_refuse_what_is_not_a_regular_file(tmp_path, kind, name):
    with special(kind, tmp_path, name) as p, no_hang():
        for call in (io.read, io.open, io.format_of, lambda p: io.read(p, format="xyz")):
            with pytest.raises(FormatError) as e:
                call(p)
            assert str(e.value) == refusal(p, kind)


def test_a_device_without_extension_is_named_a_device():
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    with no_hang():
        with pytest.raises(FormatError, match=r"^/dev/zero: is a character device, not a regular file$"):
            io.read("/dev/zero")
        with pytest.raises(FormatError, match=r"^/dev/zero: is a character device, not a regular file$"):
            io.read("/dev/zero", format="xyz")


def test_a_missing_file_and_a_loop_of_links_are_named(tmp_path):
    with pytest.raises(FormatError, match=r"nothing\.ply: no such file$"):
        io.read(tmp_path / "nothing.ply")
    os.symlink(tmp_path / "loop.ply", tmp_path / "loop.ply")
    with pytest.raises(FormatError, match=r"loop\.ply: a loop of symbolic links$"):
        io.read(tmp_path / "loop.ply")


@pytest.mark.parametrize("kind", ["fifo", "directory", "device"])
def test_constraint_shapes_that_are_not_regular_files(tmp_path, kind):
    with special(kind, tmp_path, "shape.obj") as mesh, special(kind, tmp_path, "shape.npy") as pts, no_hang():
        with pytest.raises(FormatError) as e:
            io.load_mesh(mesh)
        assert str(e.value) == refusal(mesh, kind)
        with pytest.raises(FormatError) as e:
            io.load_points(pts)
        assert str(e.value) == refusal(pts, kind)
        for c, path in [
            ({"kind": "mesh", "path": "shape.obj", "voxel_size": 0.05}, mesh),
            ({"kind": "mesh", "path": "shape.obj", "exact": True}, mesh),
            ({"kind": "points", "path": "shape.npy", "voxel_size": 0.05}, pts),
            ({"kind": "vdb", "path": "shape.obj"}, mesh),
        ]:
            spec = tmp_path / "spec.json"
            spec.write_text(json.dumps({"constraints": [dict(c, radius=0.2, offset=[0, 0, 0.01])]}))
            with pytest.raises(FormatError) as e:
                md.Deformer.from_spec(spec)(np.zeros((2, 3)))
            assert str(e.value).endswith(refusal(path, kind)) and "no such file" not in str(e.value)
            assert str(e.value).startswith("constraints[0]")


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_hashes_refuse_special_files(tmp_path, kind):
    from metadeform.vdb.bake import hash_file

    with special(kind, tmp_path, "x.ply") as p, no_hang():
        for h in (storage.sha256, hash_file):
            with pytest.raises(FormatError) as e:
                h(p)
            assert str(e.value) == refusal(p, kind)


def test_open_regular_checks_what_it_opened(tmp_path, monkeypatch):
    """The path turned into a FIFO after its stat: the open does not block (O_NONBLOCK) and the
    opened file's fstat refuses it."""
    os.mkfifo(tmp_path / "f.json")
    monkeypatch.setattr(_regular, "check_regular", lambda p: None)  # the stat said: a regular file
    with no_hang(), pytest.raises(FormatError, match=r"f\.json: is a FIFO, not a regular file$"):
        _regular.open_regular(tmp_path / "f.json")
    (tmp_path / "r.bin").write_bytes(b"abc")
    with _regular.open_regular(tmp_path / "r.bin") as f:
        assert f.read() == b"abc" and os.get_blocking(f.fileno())


@pytest.mark.parametrize("kind", KINDS)
def test_a_spec_that_is_not_a_regular_file(tmp_path, kind):
    with special(kind, tmp_path, "spec.json") as p, no_hang():
        with pytest.raises(FormatError) as e:
            md.load_spec(p)
        assert str(e.value) == refusal(p, kind)


def _cli(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "metadeform", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=60
    )


@pytest.mark.slow
def test_cli_refuses_a_fifo_or_a_device_with_one_line(tmp_path):
    (tmp_path / "spec.json").write_text(json.dumps({"constraints": [dict(POINT, radius=10.0)]}))
    os.mkfifo(tmp_path / "in.las")
    if os.path.exists("/dev/zero"):
        os.symlink("/dev/zero", tmp_path / "zero.xyz")
    os.mkfifo(tmp_path / "fifo.json")
    cases = [
        (("deform", "spec.json", "in.las", "-o", "out.las"), "in.las: is a FIFO, not a regular file"),
        (("validate", "fifo.json"), "fifo.json: is a FIFO, not a regular file"),
    ]
    if os.path.exists("/dev/zero"):
        cases.append(
            (
                ("deform", "spec.json", "zero.xyz", "-o", "out.xyz"),
                "zero.xyz: is a character device, not a regular file",
            )
        )
    for args, message in cases:
        r = _cli(*args, cwd=tmp_path)
        assert r.returncode == 2 and r.stderr == f"metadeform: error: {message}\n", r.stderr
    assert sorted(os.listdir(tmp_path)) == sorted(
        ["spec.json", "in.las", "fifo.json"] + (["zero.xyz"] if os.path.exists("/dev/zero") else [])
    )
