"""metadeform.bench._scratch: the directory the io and batch sections write in."""

import os
import subprocess
import sys

import pytest

from metadeform.bench import _scratch
from metadeform.errors import InputError


def test_named_directory_is_used(tmp_path):
    assert _scratch.resolve(tmp_path) == os.fspath(tmp_path)


def test_missing_directory_is_refused(tmp_path):
    with pytest.raises(InputError, match=r"work_dir: no such directory .*nowhere"):
        _scratch.resolve(tmp_path / "nowhere")


def test_a_file_is_not_a_directory(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(InputError, match="work_dir: no such directory"):
        _scratch.resolve(f)


def test_default_is_a_writable_directory():
    d = _scratch.resolve()
    assert os.path.isdir(d) and os.access(d, os.W_OK)
    assert d in ("/dev/shm", __import__("tempfile").gettempdir())


def test_default_needs_room(monkeypatch):
    monkeypatch.setattr(_scratch, "_mem_available", lambda: 0)
    assert _scratch.resolve() == __import__("tempfile").gettempdir()


def test_describe_names_the_file_system(tmp_path):
    text = _scratch.describe(os.fspath(tmp_path))
    assert text.startswith(os.fspath(tmp_path))
    if os.path.exists("/proc/mounts"):
        assert text.endswith(")") and "(" in text


def test_cli_bad_work_dir_is_one_line(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "metadeform", "bench", "--only", "io", "--work-dir", str(tmp_path / "no")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "work_dir: no such directory" in lines[0], r.stderr
    assert r.stdout == ""
