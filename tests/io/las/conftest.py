"""Fixtures of the LAS tests: files written by laspy (see tests/las_files.py)."""

from __future__ import annotations

import pytest
from las_files import make_las


@pytest.fixture
def las12(tmp_path, rng):
    return make_las(tmp_path / "pf3.las", rng, version="1.2", point_format=3, extra=False, crs=False)


@pytest.fixture
def las14(tmp_path, rng):
    return make_las(tmp_path / "pf7.las", rng, evlr=True)


@pytest.fixture
def laz14(tmp_path, rng):
    return make_las(tmp_path / "pf7.laz", rng, evlr=True)


@pytest.fixture
def las15(tmp_path, rng):
    return make_las(tmp_path / "pf8.las", rng, version="1.5", point_format=8, evlr=True)
