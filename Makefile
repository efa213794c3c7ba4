# backlash-study: `make help` lists the targets.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR := $(CURDIR)/.cache/numba
export MPLBACKEND := Agg

.DEFAULT_GOAL := help
.PHONY: help setup test test-fast lint bench lock clean

help: ## list the targets
	@grep -hE '^[a-zA-Z_.-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/^([^:]+):.*## (.*)/  \1\t\2/' | expand -t 18

$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.lock
	$(VENV)/bin/pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $@

setup: $(STAMP) ## create the virtualenv .venv from requirements.lock (idempotent)

test: $(STAMP) ## run the test suite (accuracy against the solve_ivp oracle included)
	$(PY) -m pytest -q

test-fast: $(STAMP) ## the tests without the slow oracle comparisons
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP) ## ruff on the code and tests
	$(VENV)/bin/ruff check study tests bench

bench: $(STAMP) ## speed and accuracy of the engines, as ratios measured in one run
	$(PY) bench/bench_simulate.py
	$(PY) bench/bench_ga.py

lock: ## re-pin requirements.lock from pyproject.toml (needs the network)
	rm -rf /tmp/backlash-lock && $(PYTHON) -m venv /tmp/backlash-lock
	/tmp/backlash-lock/bin/pip install --quiet -e '.[dev]' dask[distributed] cma pymoo nbclient ipykernel jupyter tqdm
	/tmp/backlash-lock/bin/pip freeze --exclude-editable | grep -v '^backlash-study' > requirements.lock

clean: ## remove the virtualenv and caches
	rm -rf $(VENV) .cache .pytest_cache study/__pycache__ tests/__pycache__
