# Set-up and everyday commands. `make setup` is idempotent: a second run with nothing to do
# finishes in seconds (the venv is rebuilt only when pyproject.toml or this file change).
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Install torch on its own first so that nothing pulls a multi-GB CUDA build by accident.
# On a laptop, point pip at PyTorch's CPU wheel index: make setup TORCH_SPEC="torch==2.13.0 --index-url URL"
TORCH_SPEC ?= torch==2.13.0
# Debian packages: libusb for open3d, EGL/OSMesa for pyrender's offscreen rendering.
APT_PACKAGES := libusb-1.0-0 libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libosmesa6
# Debian's Chromium for the workbench's browser tests (playwright drives it; it never downloads one).
TEST_APT_PACKAGES := chromium fonts-liberation
PYTEST_ARGS ?= -n 2

.PHONY: setup system-deps test-deps test demo bench clean
setup: system-deps $(VENV)/.installed

system-deps:
	@bash scripts/system_deps.sh $(APT_PACKAGES)

$(VENV)/.installed: pyproject.toml Makefile
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q $(TORCH_SPEC)
	@# realsense: pyrealsense2, on Linux x86-64 only (the extra's marker skips it elsewhere).
	$(PY) -m pip install -q -e ".[test,realsense]"
	@# pyrender pins PyOpenGL 3.1.0, which breaks offscreen rendering with numpy 2; a second
	@# command overrides it (one command would make pip backtrack to ancient releases).
	$(PY) -m pip install -q "PyOpenGL==3.1.10"
	@touch $@

test-deps:
	@bash scripts/system_deps.sh $(TEST_APT_PACKAGES)

test: setup test-deps
	$(PY) -m pytest $(PYTEST_ARGS)

demo: setup
	$(PY) launch.py --scene 42

bench: setup
	$(PY) benchmarks/bench_core.py

clean:
	rm -rf $(VENV) .pytest_cache
