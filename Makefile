# cmdlib workbench.  On a fresh machine with only Python 3.11:
#   make book        # install into .venv, execute every notebook, build book/_build/html/index.html
#   make book-check  # make book, then open every page in headless Chromium, offline, and check it
#   make test        # install into .venv, run the unit tests and execute every notebook, then book-check
#   make lab         # open the notebooks (MyST .md, via jupytext) in JupyterLab
#   make cache       # regenerate the on-disk result caches in data/cache/
#   make explorer-data  # recompute the book's explorers' committed cases (data/studies/explorer-book/)
#   make clean       # remove build products (keeps .venv and data/cache; see distclean)

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

VENV ?= .venv
# Interpreter used once, to create $(VENV); python3.11 preferred.
BOOTSTRAP_PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3 2>/dev/null)
PY := $(VENV)/bin/python
STAMP := $(VENV)/.cmdlib-install-stamp
PYTEST_WORKERS ?= 2
PYTEST_ARGS ?=
BOOK_JOBS ?= $(shell nproc 2>/dev/null || echo 2)
BOOK_FLAGS ?= -W --keep-going
BOOK_HTML := book/_build/html
# Where book/check.py puts one full-page PNG per page and its JSON report (build artefacts).  The
# screenshots are for a reader of the artefacts, not part of the check: `make test` leaves them out
# (BOOK_SHOTS empty; they take about half of the check's time).
BOOK_SHOTS ?= book/_build/screenshots
BOOK_REPORT := book/_build/book-check.json
# JupyterLab refuses to start as root unless told to (containers, CI machines).
LAB_FLAGS ?= $(if $(filter 0,$(shell id -u)),--allow-root)

# Jupyter tools (the book build, lab) must find this venv's python3 kernelspec
# before any user-level one.
export JUPYTER_PATH := $(abspath $(VENV))/share/jupyter$(if $(JUPYTER_PATH),:$(JUPYTER_PATH))

LAB_OVERRIDES := $(VENV)/share/jupyter/lab/settings/overrides.json

# The workbench's matrices are small: multi-threaded BLAS only adds contention on a
# 2-core machine (MAS builds measured 2x slower under load). Tests, notebook kernels
# and the book build all run single-threaded BLAS; benchmarks pin it themselves.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1

.PHONY: help install test book book-check lab cache explorer-data clean distclean

help:
	@echo "make book        install, execute the notebooks, build book/_build/html/index.html"
	@echo "make test        install, run unit tests and execute every notebook, then make book-check"
	@echo "make book-check  make book, then check every page offline in headless Chromium"
	@echo "make lab         open the notebooks in JupyterLab (.md opens as a notebook)"
	@echo "make cache       regenerate data/cache/ (python -m cmdlib cache rebuild)"
	@echo "make explorer-data  recompute the explorers' snapshot (every core; CMDLIB_SCHEDULER for Dask)"
	@echo "make clean       remove book/_build and Python caches"
	@echo "make distclean   clean, and also remove $(VENV) and data/cache/"

install: $(STAMP)

# Re-installs only when pyproject.toml (the single source of dependencies) changes.
$(STAMP): pyproject.toml
	@if [ ! -x "$(PY)" ]; then \
	  if [ -z "$(BOOTSTRAP_PYTHON)" ]; then echo "error: need python3.11 (or python3 >= 3.11) on PATH" >&2; exit 1; fi; \
	  "$(BOOTSTRAP_PYTHON)" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
	    || { echo "error: $(BOOTSTRAP_PYTHON) is older than Python 3.11" >&2; exit 1; }; \
	  echo "creating $(VENV) with $(BOOTSTRAP_PYTHON)"; \
	  "$(BOOTSTRAP_PYTHON)" -m venv "$(VENV)"; \
	fi
	"$(PY)" -m pip install --disable-pip-version-check -e ".[test,book]"
	"$(PY)" -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (cmdlib)"
	mkdir -p "$(dir $(LAB_OVERRIDES))"
	printf '%s\n' '{' \
	  '  "@jupyterlab/docmanager-extension:plugin": {' \
	  '    "defaultViewers": {"markdown": "Jupytext Notebook", "myst": "Jupytext Notebook"}' \
	  '  }' '}' > "$(LAB_OVERRIDES)"
	touch "$(STAMP)"

# The unit tests and every notebook executed once (tests/test_notebooks.py stores each executed
# notebook in the book's execution cache), then the book rendered from those executions, which
# must execute nothing itself (BOOK_EXECUTED_NOTHING), and checked as a reader sees it.
# With PYTEST_ARGS (a selection of tests) the book is not built: `make book-check` does that.
test: install
	MPLBACKEND=Agg "$(PY)" -m pytest -n $(PYTEST_WORKERS) --dist loadgroup --no-loadscope-reorder $(PYTEST_ARGS)
	@if [ -z "$(strip $(PYTEST_ARGS))" ]; then $(MAKE) --no-print-directory book-check BOOK_EXECUTED_NOTHING=1 BOOK_SHOTS=; \
	else echo "make test: PYTEST_ARGS given, book check skipped (run make book-check)"; fi

# The notebooks are executed first, BOOK_JOBS at a time (book/execute.py: every one the execution
# cache has no execution of; Jupyter Book itself executes one at a time, on one core), then the
# book is rendered from those executions.  `make test` has executed them in its tests already.
# Built from the repository root so notebooks/ stays a top-level folder;
# output goes to book/_build (--path-output book).
# The notebook kernels draw with the inline backend whatever MPLBACKEND says outside (with
# MPLBACKEND=Agg, as the tests use, a notebook's figures would silently be left out of the book).
book: install
	mkdir -p book/_build
	@if [ -z "$(BOOK_EXECUTED_NOTHING)" ]; then "$(PY)" book/execute.py --jobs $(BOOK_JOBS); fi
	MPLBACKEND=module://matplotlib_inline.backend_inline \
	  "$(VENV)/bin/jupyter-book" build . --config book/_config.yml --toc book/_toc.yml \
	  --path-output book $(BOOK_FLAGS) 2>&1 | tee book/_build/build.log
	@test -f book/_build/html/index.html
	@if [ -n "$(BOOK_EXECUTED_NOTHING)" ] && grep -E "Executing notebook|Executed notebook" book/_build/build.log; then \
	  echo "make test: the book build executed the notebooks above again (the tests' executions did not match)" >&2; exit 1; fi
	@echo "book: $(CURDIR)/book/_build/html/index.html"

# Every page opened in Debian's Chromium with every other host blocked: fails on a request
# outside the book, unrendered math, a broken image, a raw repr or traceback in an output,
# a ragged table.  Needs /usr/bin/chromium (or CHROMIUM=/path); .ci/run installs it.
book-check: book
	$(if $(BOOK_SHOTS),rm -rf "$(BOOK_SHOTS)")
	"$(PY)" book/check.py "$(BOOK_HTML)" $(if $(BOOK_SHOTS),--screenshots "$(BOOK_SHOTS)") --report "$(BOOK_REPORT)"

lab: install
	"$(VENV)/bin/jupyter" lab $(LAB_FLAGS) notebooks/

cache: install
	"$(PY)" -m cmdlib cache rebuild

# The explorers' cases (a committed snapshot in data/studies/explorer-book/, read by the book): through run_sweep, so on
# every core with a progress bar, or on a Dask cluster with CMDLIB_SCHEDULER=local or an address.
explorer-data: install
	"$(PY)" -m cmdlib.analysis.explorer

clean:
	rm -rf book/_build _build .pytest_cache
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +
	find notebooks -name .ipynb_checkpoints -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf "$(VENV)" data/cache
