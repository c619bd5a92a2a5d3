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
MOCAPSKIN := $(VENV)/bin/mocapskin
# Another apt run (unattended upgrades, a second make) may hold the dpkg lock: wait for it.
APT_WAIT := -o DPkg::Lock::Timeout=600

.PHONY: help setup kernels osmesa gltf-validator demo batch still golden regress paper test test-fast test-slow bench lint samples clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F ':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

setup: $(STAMP) osmesa gltf-validator kernels  ## create .venv and install everything (idempotent)

# The compiled kernels are C (skinning/_native/kernels.c), built once per machine with the system
# compiler into skinning/_native/__pycache__ (the first run would build them otherwise).
kernels: $(STAMP)  ## install gcc with apt-get when there is no C compiler; build the compiled kernels and the byte-code
	@command -v $${CC:-cc} >/dev/null || { echo "installing gcc (the compiled kernels) ..."; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get $(APT_WAIT) update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get $(APT_WAIT) install -y -qq gcc libc6-dev >/dev/null; }
	@$(PY) -c "from skinning import _native; _native.library()"
	@# Byte-code of the project's modules: where PYTHONDONTWRITEBYTECODE is set (containers, CI)
	@# every process would compile them again, 0.15 s of each start (a batch worker's too).
	@$(PY) -m compileall -q cli skinning

# Re-installs only when pyproject.toml changes. pyrender 0.1.45 pins PyOpenGL==3.1.0, whose
# OSMesa binding is broken; it is installed without its pins, and pyproject's 'render' extra
# brings its real dependencies with PyOpenGL>=3.1.5.
$(STAMP): pyproject.toml
	@$(PYTHON) -c "import ensurepip" 2>/dev/null || { echo "installing python3-venv ..."; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get $(APT_WAIT) update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get $(APT_WAIT) install -y -qq python3-venv >/dev/null; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -e '.[dev,render]'
	$(PIP) install --quiet --no-deps 'pyrender==0.1.45'
	touch $(STAMP)

osmesa:  ## install libosmesa6 with apt-get when it is missing (needs root or sudo)
	@if { ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null; } | grep -q 'libOSMesa\.so'; then :; \
	else \
	  echo "installing libosmesa6 (offscreen OpenGL) ..."; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  ( $$SUDO apt-get $(APT_WAIT) update -qq && \
	    DEBIAN_FRONTEND=noninteractive $$SUDO apt-get $(APT_WAIT) install -y -qq libosmesa6 ) >/dev/null \
	  || echo "warning: could not install libosmesa6 (apt-get failed: see above); 'render' will say what is missing" >&2; \
	fi

# The Khronos glTF Validator (tests/test_gltf.py): Debian's nodejs and npm, and the npm package in
# .node/ (project-local, ignored by git); tools/validate_gltf.js runs it.
GLTF_VALIDATOR := gltf-validator@2.0.0-dev.3.10

gltf-validator:  ## install nodejs/npm (apt-get) and the npm package gltf-validator into .node/ when missing
	@if ! command -v node >/dev/null || ! command -v npm >/dev/null; then \
	  echo "installing nodejs and npm (for the glTF validator) ..."; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  ( $$SUDO apt-get $(APT_WAIT) update -qq && \
	    DEBIAN_FRONTEND=noninteractive $$SUDO apt-get $(APT_WAIT) install -y -qq nodejs npm ) >/dev/null \
	  || echo "warning: could not install nodejs/npm (apt-get failed: see above); the glTF validator test will skip" >&2; \
	fi
	@if command -v npm >/dev/null && [ ! -f .node/node_modules/gltf-validator/package.json ]; then \
	  echo "installing $(GLTF_VALIDATOR) into .node/ ..."; \
	  npm install --silent --no-audit --no-fund --prefix .node $(GLTF_VALIDATOR) \
	  || echo "warning: npm could not install $(GLTF_VALIDATOR); the glTF validator test will skip" >&2; \
	fi

demo: setup  ## the main job on the bundled sample: LBS | DQBS | difference video + PLY sequence -> out/
	$(MOCAPSKIN) info $(SAMPLE_ASF) samples/demo.amc | head -6
	$(MOCAPSKIN) parse $(SAMPLE_ASF) samples/demo.amc bind samples/body.obj skin \
	  export ply $(OUT)/demo_ply/ --force \
	  render $(OUT)/demo_compare.mp4 --diff --every 2 --force

SHARED_CMU := ../shared/data/cmu
SHARED_BODY := ../shared/data/meshes/makehuman_body.obj

batch: setup  ## the batch form: the bundled clips, then the shared CMU library when present -> out/batch/
	$(MOCAPSKIN) batch samples/walk.amc samples/stress.amc --asf $(SAMPLE_ASF) --frames 1:121 --force \
	  --summary $(OUT)/batch/samples.csv bind samples/body.obj skin \
	  export npz '$(OUT)/batch/samples/{stem}.npz' export pc2 '$(OUT)/batch/samples/{stem}.pc2'
	@if [ -d $(SHARED_CMU) ] && [ -f $(SHARED_BODY) ]; then \
	  $(MOCAPSKIN) batch $(SHARED_CMU) --frames 1:241 --force --summary $(OUT)/batch/cmu.csv \
	    bind $(SHARED_BODY) skin export pc2 '$(OUT)/batch/cmu/{subject}/{stem}.pc2'; \
	else echo "(../shared/data absent: the shared clips are skipped)"; fi

still: setup  ## regenerate docs/demo_still.png, the README's still of the demo (forearm twist at 170 deg)
	$(MOCAPSKIN) -q parse $(SAMPLE_ASF) samples/stress.amc --frames 361 bind samples/body.obj skin \
	  render $(OUT)/still/ --diff --focus lwrist --force
	mkdir -p docs && cp $(OUT)/still/frame_00361.png docs/demo_still.png
	@echo "wrote docs/demo_still.png"

golden: setup  ## REGENERATE the golden frames in tests/golden/ (commit them only after looking at them)
	@echo "*** regenerating tests/golden/*.png: the regression reference changes ***"
	$(PY) tests/golden/make_golden.py

regress: setup  ## render the golden frames afresh and compare them with tests/golden/
	rm -rf $(OUT)/regress && $(PY) tests/golden/make_golden.py $(OUT)/regress >/dev/null
	$(MOCAPSKIN) compare tests/golden $(OUT)/regress --out $(OUT)/regress-diffs --junit $(OUT)/regress.xml

paper: setup  ## the paper's Fig. 5 and 6 and the metrics report on the bundled samples -> docs/paper/
	$(PY) docs/make_paper.py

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

samples: setup  ## regenerate samples/ (the project's own ASF/AMC clips and body mesh)
	$(PY) samples/make_samples.py
	$(PY) samples/make_body.py

clean:  ## remove outputs and caches (keeps .venv)
	rm -rf $(OUT) .pytest_cache .ruff_cache .hypothesis
