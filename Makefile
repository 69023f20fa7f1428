# ntgpy: `make test`, `make figures`, `make docs`, `make bench`, `make study`, `make clean`.
#
# Each target first brings this machine up to date (idempotently; see `setup`):
#   - the Debian packages of the chosen IPOPT route, if it needs any and they are missing,
#   - a virtualenv in .venv (python3 -m venv),
#   - `pip install -e .[dev,paper,<ipopt extra>]`, re-run only when pyproject.toml changes,
#     the venv is recreated or the route changes (stamp files in .make-stamps/).
#
# IPOPT route (see docs/developers.md, "IPOPT: two routes"):
#   make test                 # default: wheels on x86_64, debian elsewhere
#   make test IPOPT=wheels    # pip only: cyipopt-wheels (bundles Ipopt 3.14.11, MUMPS, OpenBLAS)
#   make test IPOPT=debian    # apt: coinor-libipopt-dev & co (Ipopt 3.11.9), cyipopt built from source

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMPS := .make-stamps

# Fig. 4's results are timings: `make bench` regenerates it (and REPORT.md), `make figures` does
# not, so that re-running the figures leaves the tree clean (timings of Figs. 2-3 go to the
# git-ignored figures/timing/).
FIGURE_SCRIPTS = paper/conditions.py paper/fig1_limit_cycle.py paper/fig2_centralized.py \
                 paper/fig3_distributed.py
BENCH_FIGURES = paper/fig4_timing.py
REPORT_SCRIPT = paper/report.py
BENCH_SCRIPT = bench/run.py
BENCH_EXTRA = bench/build.py bench/build_cold.py bench/build_warm.py bench/sqp.py bench/long_runs.py bench/distributed_engine.py
STUDY_SCRIPT = paper/coupling_study.py
PYTEST_ARGS ?=

export MPLBACKEND := Agg

# ---- IPOPT route ---------------------------------------------------------------------------
# cyipopt-wheels ships manylinux x86_64 wheels only, so elsewhere the default is debian.
ifeq ($(shell uname -m),x86_64)
IPOPT ?= wheels
else
IPOPT ?= debian
endif
ifeq ($(IPOPT),wheels)
IPOPT_EXTRA := ipopt-wheels
IPOPT_OTHER_DIST := cyipopt
DEBIAN_PACKAGES :=
else ifeq ($(IPOPT),debian)
IPOPT_EXTRA := ipopt
IPOPT_OTHER_DIST := cyipopt-wheels
DEBIAN_PACKAGES := coinor-libipopt-dev liblapack-dev libblas-dev pkg-config
else
$(error IPOPT must be 'wheels' or 'debian', not '$(IPOPT)')
endif

STAMP := $(STAMPS)/venv-$(IPOPT)
BENCH_STAMP := $(STAMPS)/bench-$(IPOPT)
DOCS_STAMP := $(STAMPS)/docs-$(IPOPT)
SPHINX_FLAGS := -W --keep-going -n -q -d docs/_build/doctrees

.PHONY: help setup _setup system-packages test figures docs bench study clean

help:
	@echo "make test     set up (idempotent), ruff check, mypy, the test suite, the doctests"
	@echo "make figures  set up, regenerate figures/ (Figs. 1-3, conditions (11)-(13), REPORT.md)"
	@echo "make docs     set up (+ sphinx), build docs/ into docs/_build/html, run its code; warnings fail"
	@echo "make bench    set up (+ casadi), benchmarks: bench/run.py (performance section of docs/developers.md),"
	@echo "              $(BENCH_EXTRA), Fig. 4 ($(BENCH_FIGURES)) and REPORT.md"
	@echo "make study    the coupling-strength x update-period study (paper/coupling_study.py)"
	@echo "make clean    remove .venv, stamps and caches (keeps figures/)"
	@echo "IPOPT=wheels|debian chooses the IPOPT route (see docs/developers.md)"

# ---- setup (internal) ----------------------------------------------------------------------
# Serialised with flock: several people share this tree and its .venv.
setup:
	@mkdir -p $(STAMPS)
	@if command -v flock >/dev/null 2>&1; then \
	  flock $(STAMPS)/setup.lock $(MAKE) --no-print-directory _setup IPOPT=$(IPOPT); \
	else \
	  $(MAKE) --no-print-directory _setup IPOPT=$(IPOPT); \
	fi

_setup: system-packages $(STAMP)

system-packages:
ifneq ($(strip $(DEBIAN_PACKAGES)),)
	@if ! command -v dpkg-query >/dev/null 2>&1; then \
	  echo "error: IPOPT=$(IPOPT) needs the Debian packages $(DEBIAN_PACKAGES)," \
	       "but this is not a Debian-like system (no dpkg-query). Use IPOPT=wheels." >&2; \
	  exit 1; \
	fi; \
	missing=""; \
	for p in $(DEBIAN_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' "$$p" 2>/dev/null | grep -q 'install ok installed' \
	    || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" -eq 0 ]; then sudo=""; \
	  elif command -v sudo >/dev/null 2>&1; then sudo="sudo"; \
	  else \
	    echo "error: IPOPT=$(IPOPT) needs the Debian packages:$$missing" >&2; \
	    echo "       installing them needs root or sudo, and neither is available." >&2; \
	    echo "       Ask an administrator to run: apt-get install$$missing" >&2; \
	    echo "       or use the pip-only route, e.g.: make test IPOPT=wheels" >&2; \
	    exit 1; \
	  fi; \
	  echo "== installing Debian packages:$$missing"; \
	  { $$sudo apt-get update -q && \
	    $$sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
	      --no-install-recommends $$missing; } \
	  || { echo "error: apt-get install$$missing failed (see above)." >&2; exit 1; }; \
	fi
else
	@true
endif

$(VENV)/pyvenv.cfg:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || { \
	  echo "error: ntgpy needs Python >= 3.11; '$(PYTHON)' is $$($(PYTHON) --version 2>&1)." \
	       "Run make with PYTHON=/path/to/python3.11" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)

# Both distributions install the same `cyipopt` package: remove the other route's first.
$(STAMP): pyproject.toml $(VENV)/pyvenv.cfg
	@rm -f $(STAMPS)/venv-* $(STAMPS)/bench-* $(STAMPS)/docs-*
	@if $(PY) -m pip show -q $(IPOPT_OTHER_DIST) >/dev/null 2>&1; then \
	  echo "== switching IPOPT route: removing $(IPOPT_OTHER_DIST)"; \
	  $(PY) -m pip uninstall -y -q $(IPOPT_OTHER_DIST); \
	fi
	$(PY) -m pip install --progress-bar off -e '.[dev,paper,$(IPOPT_EXTRA)]'
	@$(PY) -c 'import cyipopt, importlib.metadata as m; \
	  print("== IPOPT route $(IPOPT):", m.packages_distributions()["cyipopt"][0], \
	        cyipopt.__version__, "/ Ipopt", ".".join(map(str, cyipopt.IPOPT_VERSION)))'
	@touch $@

$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install --progress-bar off -e '.[dev,paper,bench,$(IPOPT_EXTRA)]'
	@touch $@

$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install --progress-bar off -e '.[dev,paper,docs,$(IPOPT_EXTRA)]'
	@touch $@

# ---- user targets --------------------------------------------------------------------------
# mypy reads [tool.mypy] in pyproject.toml; the doctests are those of the installed package.
test: setup
	$(PY) -m ruff check ntgpy paper bench tests examples
	$(PY) -m mypy
	$(PY) -m pytest -q -p no:cacheprovider $(PYTEST_ARGS)
	$(PY) -m pytest -q -p no:cacheprovider --doctest-modules --pyargs ntgpy

figures: setup
	@for s in $(FIGURE_SCRIPTS); do \
	  if [ -f "$$s" ]; then echo "== $(PY) $$s"; $(PY) "$$s"; \
	  else echo "== skipping $$s (does not exist yet)"; fi; \
	done
	@if [ -f $(REPORT_SCRIPT) ]; then echo "== $(PY) $(REPORT_SCRIPT)"; $(PY) $(REPORT_SCRIPT); \
	else echo "== skipping $(REPORT_SCRIPT) (does not exist yet)"; fi

# the HTML site from a fresh environment (-E: every page's warnings on every run), then the
# code blocks of its pages (sphinx's doctest builder, on the same doctrees); docs/developers.md
docs: setup
	@$(MAKE) --no-print-directory $(DOCS_STAMP) IPOPT=$(IPOPT)
	$(PY) -m sphinx $(SPHINX_FLAGS) -E -b html docs docs/_build/html
	$(PY) -m sphinx $(SPHINX_FLAGS) -b doctest docs docs/_build/doctest
	@echo "== docs/_build/html/index.html"

bench: setup
	@if [ -f $(BENCH_SCRIPT) ]; then \
	  $(MAKE) --no-print-directory $(BENCH_STAMP) IPOPT=$(IPOPT) && \
	  echo "== $(PY) $(BENCH_SCRIPT)" && $(PY) $(BENCH_SCRIPT) && \
	  for s in $(BENCH_EXTRA) $(BENCH_FIGURES); do echo "== $(PY) $$s"; $(PY) "$$s"; done; \
	  echo "== $(PY) $(REPORT_SCRIPT)" && $(PY) $(REPORT_SCRIPT); \
	else echo "== no benchmarks yet ($(BENCH_SCRIPT) does not exist)"; fi

study: setup
	@if [ -f $(STUDY_SCRIPT) ]; then echo "== $(PY) $(STUDY_SCRIPT)"; $(PY) $(STUDY_SCRIPT); \
	else echo "== no study yet ($(STUDY_SCRIPT) does not exist)"; fi

# Removes the venv, stamps and caches; keeps figures/ (the scripts' committed outputs).
clean:
	rm -rf $(VENV) $(STAMPS) build dist *.egg-info .pytest_cache .hypothesis dask-worker-space \
	  docs/_build docs/api docs/gallery
	find . -path ./.git -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +
