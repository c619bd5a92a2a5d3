# mocapskin: every target sets up what it needs first (a virtual environment in .venv with the
# project installed editable, and the Debian package libosmesa6 for offscreen rendering).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed
OUT    := out
SAMPLE_ASF := samples/sample.asf

.DEFAULT_GOAL := help
.PHONY: help setup osmesa demo test test-fast test-slow bench lint samples clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F ':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

setup: $(STAMP) osmesa  ## create .venv and install everything (idempotent)

# Re-installs only when pyproject.toml changes. pyrender 0.1.45 pins PyOpenGL==3.1.0, whose
# OSMesa binding is broken; it is installed without its pins, and pyproject's 'render' extra
# brings its real dependencies with PyOpenGL>=3.1.5.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -e '.[dev,render]'
	$(PIP) install --quiet --no-deps 'pyrender==0.1.45'
	touch $(STAMP)

osmesa:  ## install libosmesa6 with apt-get when it is missing (needs root or sudo)
	@if ldconfig -p 2>/dev/null | grep -q 'libOSMesa\.so'; then :; \
	else \
	  echo "installing libosmesa6 (offscreen OpenGL) ..."; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  ( $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libosmesa6 ) >/dev/null \
	  || echo "warning: could not install libosmesa6; rendering will be unavailable" >&2; \
	fi

demo: setup  ## the main job on the bundled sample: parse -> bind -> skin (LBS, DQBS) -> npz
	$(VENV)/bin/mocapskin info $(SAMPLE_ASF) samples/walk.amc | head -6
	$(VENV)/bin/mocapskin parse $(SAMPLE_ASF) samples/walk.amc bind samples/body.obj skin export npz $(OUT)/demo_walk.npz
	$(VENV)/bin/mocapskin parse $(SAMPLE_ASF) samples/stress.amc bind samples/body.obj skin export npz $(OUT)/demo_stress.npz

test: setup  ## the whole test suite (fast and slow)
	$(PY) -m pytest -q $(PYTEST_ARGS)

test-fast: setup  ## the suite without the cases marked slow
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

test-slow: setup  ## only the cases marked slow
	$(PY) -m pytest -q -m slow $(PYTEST_ARGS)

bench: setup  ## benchmarks: throughput figures against their targets
	$(PY) bench/run.py

lint: setup  ## ruff
	$(VENV)/bin/ruff check .

samples: setup  ## regenerate samples/ (the project's own ASF/AMC)
	$(PY) samples/make_samples.py

clean:  ## remove outputs and caches (keeps .venv)
	rm -rf $(OUT) .pytest_cache .ruff_cache .hypothesis
