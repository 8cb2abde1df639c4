# metadeform: the set-up lives here once. `make demo` and `make test` install what is missing
# (Debian packages through apt-get, with sudo when not root; a .venv/ with the package and all its
# dependencies) and are idempotent.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMPS := .stamps
APT_PACKAGES := g++ cmake ninja-build libopenvdb-dev libboost-iostreams-dev libtbb-dev \
                libusb-1.0-0 libegl1 libgl1 libvulkan1 mesa-vulkan-drivers
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
PY_DEPS := setuptools wheel scikit-build-core nanobind numpy pytest jsonschema open3d pymeshlab "dask[array,distributed]"
SOURCES := pyproject.toml $(shell find metadeform plugins -type f -not -path '*/__pycache__/*' 2>/dev/null)

.PHONY: all demo test bench setup clean distclean
all: test

setup: $(STAMPS)/install

demo: $(STAMPS)/install
	$(BIN)/metadeform demo

test: $(STAMPS)/install
	cd tests && ../$(BIN)/pytest -q .   # from tests/: the source tree must not shadow the installed package

bench: $(STAMPS)/install
	$(BIN)/metadeform bench

$(STAMPS)/apt:
	@mkdir -p $(STAMPS)
	@missing=$$(for p in $(APT_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  $(SUDO) apt-get update -q && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q $$missing; \
	fi
	@touch $@

$(STAMPS)/venv: $(STAMPS)/apt
	@mkdir -p $(STAMPS)
	[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(PY_DEPS)
	@touch $@

$(STAMPS)/install: $(STAMPS)/venv $(SOURCES)
	$(BIN)/python -m pip install -q --no-build-isolation --no-deps .
	[ ! -f plugins/meshlab/pyproject.toml ] || $(BIN)/python -m pip install -q --no-build-isolation --no-deps ./plugins/meshlab
	cd / && $(abspath $(BIN))/python -c "import metadeform, metadeform._core"
	@touch $@

clean:
	rm -rf build out $(STAMPS)/install

distclean: clean
	rm -rf $(VENV) $(STAMPS)
