"""metadeform.io._atomic: writes go to a temporary file that is renamed onto the target, so a failed
write leaves nothing behind and never touches the input."""

from __future__ import annotations

import os

import numpy as np
import pytest
from io_files import bits_equal, listing, make_mesh, ply_bytes

from metadeform import io as mio
from metadeform.errors import InputError
from metadeform.io import _atomic


def test_atomic_output_removes_temp_file_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with _atomic.atomic_output(target, "wb") as f:
            f.write(b"partial")
            raise RuntimeError("boom")
    assert listing(tmp_path) == []
    target.write_bytes(b"old")
    os.chmod(target, 0o640)
    with pytest.raises(KeyboardInterrupt):
        with _atomic.atomic_output(target, "wb") as f:
            f.write(b"partial")
            raise KeyboardInterrupt
    assert listing(tmp_path) == ["out.bin"] and target.read_bytes() == b"old"
    with _atomic.atomic_output(target, "w") as f:
        f.write("new\r\n")
    assert target.read_bytes() == b"new\r\n"
    assert (os.stat(target).st_mode & 0o777) == 0o640
    assert listing(tmp_path) == ["out.bin"]
    with pytest.raises(InputError, match="cannot write"):
        with _atomic.atomic_output(tmp_path / "no" / "such" / "dir.bin"):
            pass


@pytest.mark.seed(12)
def test_failed_write_leaves_nothing_and_input_is_untouched(tmp_path, monkeypatch, rng):
    src = tmp_path / "in.ply"
    data = ply_bytes("binary_little_endian", make_mesh(rng))
    src.write_bytes(data)
    os.utime(src, (1_000_000_000, 1_000_000_000))
    g = mio.read(src)

    def explode(texts):
        raise RuntimeError("disk full")

    out = tmp_path / "out.ply"
    monkeypatch.setattr(mio.ply, "store", lambda *a, **k: explode(a))
    with pytest.raises(RuntimeError, match="disk full"):
        mio.write(g.with_points(g.points + 1), out)
    with pytest.raises(RuntimeError, match="disk full"):
        mio.write(g.with_points(g.points + 1), src)  # onto the input: input must survive
    assert listing(tmp_path) == ["in.ply"]
    assert src.read_bytes() == data and os.stat(src).st_mtime == 1_000_000_000
    monkeypatch.undo()
    mio.write(g.with_points(g.points + 1), out)
    assert src.read_bytes() == data and os.stat(src).st_mtime == 1_000_000_000
    assert listing(tmp_path) == ["in.ply", "out.ply"]
    mio.write(g.with_points(g.points + 1), src)  # onto the input path itself
    assert bits_equal(mio.read(src).points, g.points + np.float32(1))
    assert listing(tmp_path) == ["in.ply", "out.ply"]


def test_write_through_symlink(tmp_path):
    real = tmp_path / "real.xyz"
    real.write_text("1 2 3\n")
    link = tmp_path / "link.xyz"
    link.symlink_to(real)
    g = mio.read(link)
    mio.write(g.with_points([[0.5, 2, 3]]), link)
    assert link.is_symlink() and real.read_text() == "0.5 2 3\n"


def test_fsync_is_opt_in(tmp_path, monkeypatch):
    """The rename makes outputs whole or absent; flushing them to the disk first is METADEFORM_FSYNC=1."""
    import os as _os

    from metadeform.io import _atomic

    calls = []
    monkeypatch.setattr(_atomic.os, "fsync", lambda fd: calls.append(fd))
    monkeypatch.delenv("METADEFORM_FSYNC", raising=False)
    with _atomic.atomic_output(tmp_path / "a.txt", "w") as f:
        f.write("a")
    assert calls == [] and (tmp_path / "a.txt").read_text() == "a"
    monkeypatch.setenv("METADEFORM_FSYNC", "1")
    with _atomic.atomic_output(tmp_path / "b.txt", "w") as f:
        f.write("b")
    assert len(calls) == 1 and (tmp_path / "b.txt").read_text() == "b"
    assert sorted(_os.listdir(tmp_path)) == ["a.txt", "b.txt"]  # no temporary file left


def test_temp_path_and_target_of_are_the_one_naming(tmp_path):
    for name, suffix in [("out.ply", ".ply"), ("tile.copc.laz", ".copc.laz"), ("notes", ""), (".hidden.las", ".las")]:
        target = str(tmp_path / name)
        tmp = _atomic.temp_path(target, suffix)
        assert os.path.dirname(tmp) == str(tmp_path) and os.path.basename(tmp).startswith(f".{name}.")
        assert tmp.endswith(f".tmp{suffix}") and tmp != _atomic.temp_path(target, suffix)
        assert _atomic.target_of(tmp) == target
    for plain in ["out.ply", str(tmp_path / ".out.ply.tmp"), ".out.ply.0123456789ab.tmp/x", ".out.ply.01234.tmp.ply"]:
        assert _atomic.target_of(plain) is None, plain
    seen = []
    with _atomic.atomic_path(tmp_path / "a.npz", suffix=".npz") as tmp:  # atomic_path names its file so
        seen.append(_atomic.target_of(tmp))
        open(tmp, "wb").close()
    assert seen == [os.path.realpath(tmp_path / "a.npz")]
