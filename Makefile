# Two entry points: `make demo` (the main job) and `make test` (the suite).
# Both create or refresh .venv and are cheap when nothing has changed.
#
# Overridable for machines elsewhere:
#   PYTHON       interpreter used to create the venv (Python 3.11)
#   TORCH_SPEC   torch requirement installed BEFORE the project, so that pip does not pull a
#                multi-GB CUDA build. Default: the CPU wheel torch==2.13.0.
#   TORCH_PIP_ARGS extra pip arguments for that step (e.g. an --index-url of CPU wheels).
PYTHON ?= python3.11
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
TORCH_PIP_ARGS ?=
PY := $(VENV)/bin/python
STAMP := $(VENV)/.project-installed
PYTEST_ARGS ?=

.PHONY: demo test lint bench browser xvfb clean help mutation
help:
	@echo "make demo   - set up .venv and run the default scenario (python run.py)"
	@echo "make test   - set up .venv and run ruff + pytest"
	@echo "make bench  - run the benchmarks"
	@echo "make mutation - mutation testing (mutmut) of vision/, the laws, diagrams/, simulation/, experiments/ (slow; not CI)"

$(PY):
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (set PYTHON=...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml Makefile | $(PY)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH_PIP_ARGS) "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[test,bench]"  # includes ray==2.60.0 (core): --backend ray
	@# numba compiles the loop's kernels on their first call (~7 s; common/jit.py caches them):
	@# done once here, so that the demo's wall time and real-time factor are the run's own.
	$(PY) run.py --no-meshcat --out $(VENV)/kernel-warmup > /dev/null
	@touch $(STAMP)

# Headless Chromium for the Meshcat page test (Debian's package; needs root or sudo).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq chromium >/dev/null; }

# Xvfb, the virtual X server under which Drake's RenderEngineGl renders on a headless machine
# (camera.renderer: gl | auto; simulation/x_display.py starts and stops it). Debian's package.
xvfb:
	@command -v Xvfb >/dev/null 2>&1 || { \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq xvfb >/dev/null; }

demo: $(STAMP)
	$(PY) run.py

test: $(STAMP) browser xvfb
	$(PY) -m ruff check .
	$(PY) -m pytest -n 2 --dist loadgroup $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m ruff check .

bench: $(STAMP)
	$(PY) benchmarks/epipolar.py
	$(PY) benchmarks/closed_loop.py
	$(PY) benchmarks/kinematic.py
	$(PY) benchmarks/parallel.py
	$(PY) benchmarks/rendered_camera.py

# Mutation testing (tools/mutation.py, docs/mutation.md): a sample of MUTATION_SAMPLE mutants
# per package (0 = all) drawn with MUTATION_SEED (several: one run of their union), MUTATION_JOBS
# workers, under nice. An hour or more for the five packages on 2 cores (vision, the laws and
# diagrams 1-2 min each; experiments/ 40 min and more: docs/mutation.md); not CI.
MUTATION_PACKAGES ?= vision laws diagrams simulation experiments
MUTATION_SAMPLE ?= 200
MUTATION_SEED ?= 0
MUTATION_JOBS ?= 2
mutation: $(STAMP)
	$(PY) -m pip install -q -e ".[mutation]"
	$(PY) tools/mutation.py $(MUTATION_PACKAGES) --sample $(MUTATION_SAMPLE) \
		--seed $(MUTATION_SEED) --jobs $(MUTATION_JOBS)

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .hypothesis
