"""Fixtures shared by the whole test tree.

* ``cow_obj``, ``bunny_obj``, ``face000_ply``, ``chameleon_pts``: paths of the sample meshes that
  pymeshlab installs (``pymeshlab/tests/sample_meshes``); the test is skipped when pymeshlab or the
  file is missing.
* ``rng``: a ``numpy.random.Generator`` seeded with ``@pytest.mark.seed(N)`` (0 without the mark),
  new for every test.
* Hypothesis runs derandomized (profile ``metadeform``): the same examples on every run.
* ``data_dir``: the repository's spec folder ``data/``; ``data_spec`` and ``data_animation``
  parametrize a test over its specs and its animations.

The folder of this file is put on ``sys.path``, so that every test, in any subfolder, imports the
numpy reference (``import reference``) and the helper modules beside it (``io_files``, ``meshes``).
The tests are imported with ``--import-mode=importlib`` (``pyproject.toml``), so test files in
different subfolders may share a name.

The markers (``seed`` and those that slice the suite: ``slow``, ``cluster``, ``meshlab``, ``browser``,
``render``, ``qemu``) are registered in ``pyproject.toml``, with ``--strict-markers``; ``make
test-fast`` deselects the slicing ones. The package is imported as it is: a test never skips
because ``metadeform`` fails to import.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest

TESTS = pathlib.Path(__file__).resolve().parent
DATA = TESTS.parent / "data"

if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

# Property tests are seeded like the rest (the same examples on every run and machine: a failure
# found once is found again), with no deadline (timings do not belong in tests) and no example
# database written into the tree.
from hypothesis import settings  # noqa: E402

settings.register_profile("metadeform", derandomize=True, deadline=None, database=None)
settings.load_profile("metadeform")


# ---------------------------------------------------------------------- pymeshlab's sample meshes


def _sample_mesh(name):
    pymeshlab = pytest.importorskip("pymeshlab")
    path = pathlib.Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / name
    if not path.is_file():
        pytest.skip(f"pymeshlab's sample mesh is not installed: {path}")
    return path


@pytest.fixture(scope="session")
def cow_obj():
    return _sample_mesh("cow.obj")


@pytest.fixture(scope="session")
def bunny_obj():
    return _sample_mesh("bunny.obj")


@pytest.fixture(scope="session")
def face000_ply():
    return _sample_mesh("rangemaps/face000.ply")


@pytest.fixture(scope="session")
def chameleon_pts():
    return _sample_mesh("chameleon.pts")


# ------------------------------------------------------------------------------------ random data


@pytest.fixture
def rng(request):
    mark = request.node.get_closest_marker("seed")
    return np.random.default_rng(mark.args[0] if mark else 0)


# ----------------------------------------------------------------------------- the specs in data/


@pytest.fixture(scope="session")
def data_dir():
    return DATA


def _data_specs():
    if not DATA.is_dir():
        return []
    files = sorted(DATA.glob("*.json")) + sorted(DATA.glob("*.toml"))
    return [p for p in files if not p.stem.endswith("_animation")]  # animations (keyed specs): over their frames


def _data_animations():
    return sorted(DATA.glob("*_animation.json")) if DATA.is_dir() else []


def pytest_generate_tests(metafunc):
    if "data_spec" in metafunc.fixturenames:
        # no specs at all: one case (None), for the test to fail on, rather than none to skip
        specs = _data_specs() or [None]
        metafunc.parametrize("data_spec", specs, ids=[p.name if p else "none" for p in specs])
    if "data_animation" in metafunc.fixturenames:
        animations = _data_animations()
        metafunc.parametrize("data_animation", animations, ids=[p.name for p in animations])
