# metadeform: the set-up lives here once. `make demo` and `make test` install what is missing
# (Debian packages through apt-get, with sudo when not root; a .venv/ with the package and all its
# dependencies) and are idempotent.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMPS := .stamps
APT_PACKAGES := g++ cmake ninja-build libopenvdb-dev libboost-iostreams-dev libtbb-dev \
                libusb-1.0-0 libegl1 libgl1 libvulkan1 mesa-vulkan-drivers meshlab xvfb chromium qemu-user
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# The Python dependencies are pyproject.toml's (its extras all and dev: every optional dependency,
# the test tools, the linters), at the versions of constraints.txt, the ones the tests ran with.
# The build tools come first: the editable installs build without isolation, in the venv.
CONSTRAINTS := constraints.txt
BUILD_DEPS := setuptools wheel scikit-build-core nanobind
# make test-fast: the suite less the tests that take long or need a cluster, MeshLab, a browser,
# the renderer or qemu (the markers are pyproject.toml's)
FAST := not slow and not cluster and not meshlab and not browser and not render and not qemu
# What the editable build compiles (the Python files are used in place, from the tree).
CORE_SOURCES := pyproject.toml $(shell find metadeform/_core -type f \( -name '*.cpp' -o -name '*.h' -o -name '*.txt' -o -name '*.map' -o -name '*.cmake' \) 2>/dev/null)
# The core runs on any x86-64-v2 CPU, its kernels chosen at import (AVX2, AVX-512 where the CPU has
# them); `make METADEFORM_NATIVE=ON` compiles it for this machine's CPU alone (-march=native).
METADEFORM_NATIVE ?= OFF
# The core's tests (make test runs them a second time with the narrowest kernels forced)
CORE_TESTS := tests/test_deformer.py tests/test_deformer_pass.py tests/test_deformer_records.py tests/test_reference.py \
              tests/test_potentials.py tests/constraints tests/test_dispatch.py
PLUGIN_SOURCES := $(shell find plugins/meshlab -name '*.toml' -not -path '*/build/*' 2>/dev/null)
PY_SOURCES := $(shell git ls-files '*.py' 2>/dev/null)
CXX_SOURCES := $(shell git ls-files 'metadeform/_core/src/*.cpp' 'metadeform/_core/src/*.h' 2>/dev/null)

# make wheel: the portable build (run-time dispatch, METADEFORM_NATIVE=OFF), repaired by auditwheel
# (the shared libraries it links, OpenVDB, TBB, Boost and theirs, grafted in, the rpath rewritten;
# patchelf from the venv) for the most compatible manylinux policy the symbols it uses allow (on
# Debian 12, glibc 2.36: manylinux_2_35); WHEEL_PLAT=... names another. It reuses the editable
# build's CMake folder (the same options: only the install step runs again).
WHEEL_PLAT ?=

.PHONY: all demo test test-fast test-baseline lint bench setup clean distclean wheel sdist
all: test

setup: $(STAMPS)/install

demo: $(STAMPS)/install
	$(BIN)/metadeform demo

test: $(STAMPS)/install $(STAMPS)/wheel   # (tests/test_wheel.py installs the wheel into a fresh venv)
	$(BIN)/pytest -q --durations=15   # from the repository root: the tree is the (editable) installed package
	$(MAKE) --no-print-directory test-baseline

# The core's tests with the narrowest kernels forced (x86-64-v2), whatever this CPU runs.
test-baseline: $(STAMPS)/install
	METADEFORM_SIMD=baseline $(BIN)/pytest -q $(CORE_TESTS)

test-fast: $(STAMPS)/install
	$(BIN)/pytest -q --durations=15 -m "$(FAST)"

lint: $(STAMPS)/install   # mypy reads the built core's stub
	$(BIN)/ruff check $(PY_SOURCES)
	$(BIN)/ruff format --check $(PY_SOURCES)
	$(BIN)/mypy
	$(BIN)/clang-format --dry-run --Werror $(CXX_SOURCES)

wheel: $(STAMPS)/wheel
$(STAMPS)/wheel: $(STAMPS)/install $(filter metadeform/%,$(PY_SOURCES)) README.md
	rm -rf build/wheel dist/metadeform-*.whl
	$(BIN)/python -m build --wheel --no-isolation --outdir build/wheel -Ccmake.define.METADEFORM_NATIVE=OFF .
	PATH="$(abspath $(BIN)):$$PATH" $(BIN)/auditwheel repair $(if $(WHEEL_PLAT),--plat $(WHEEL_PLAT)) --wheel-dir dist \
	  build/wheel/metadeform-*.whl
	@ls -l dist/metadeform-*-manylinux*.whl
	@touch $@

# The source distribution: builds with pip install . wherever CMake finds OpenVDB and TBB (README).
sdist: $(STAMPS)/install
	rm -f dist/metadeform-*.tar.gz
	$(BIN)/python -m build --sdist --no-isolation --outdir dist .

bench: $(STAMPS)/install
	$(BIN)/metadeform bench

# bpy (Blender as a Python module) for `metadeform bench --only blender` and its tests pins its own
# numpy: it goes into a folder of its own, .bpy/, which only the bench's Blender subprocess puts on
# PYTHONPATH (metadeform/bench/blender.py); the venv's numpy is never touched.
.PHONY: bpy
bpy: $(STAMPS)/bpy
$(STAMPS)/bpy: $(STAMPS)/venv
	$(BIN)/python -m pip install -q --upgrade --target .bpy "bpy>=5,<6"
	@touch $@

$(STAMPS)/apt:
	@mkdir -p $(STAMPS)
	@missing=$$(for p in $(APT_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  $(SUDO) apt-get update -q && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q $$missing; \
	fi
	@touch $@

$(STAMPS)/venv: $(STAMPS)/apt $(CONSTRAINTS)
	@mkdir -p $(STAMPS)
	[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c $(CONSTRAINTS) $(BUILD_DEPS)
	@touch $@

# Editable installs (scikit-build-core's and setuptools'): `import metadeform` and `pytest` work from
# the tree itself; the C++ core is rebuilt when its sources change. One pip command resolves the
# package with its extras and the MeshLab plugin (a distribution of its own) together.
# (the build option's stamp: a change of METADEFORM_NATIVE rebuilds the core)
$(STAMPS)/native-$(METADEFORM_NATIVE):
	@mkdir -p $(STAMPS)
	@rm -f $(STAMPS)/native-*
	@touch $@

$(STAMPS)/install: $(STAMPS)/venv $(CONSTRAINTS) $(CORE_SOURCES) $(PLUGIN_SOURCES) $(STAMPS)/native-$(METADEFORM_NATIVE)
	$(BIN)/python -m pip install -q --no-build-isolation -c $(CONSTRAINTS) -e '.[all,dev]' -e ./plugins/meshlab \
	  -Ccmake.define.METADEFORM_NATIVE=$(METADEFORM_NATIVE)
	cd / && $(abspath $(BIN))/python -c "import metadeform, metadeform._core"
	$(BIN)/python -c "import metadeform, metadeform._core"
	@touch $@

clean:
	rm -rf build out dist $(STAMPS)/install $(STAMPS)/wheel

distclean: clean
	rm -rf $(VENV) $(STAMPS)
