# sb3-branching: set-up, tests, training. Everything installs into ./.venv (torch pinned to the CPU build).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed

.PHONY: install test test-slow lint train bench clean

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[test,vizdoom,minerl-data,zoo]"
	touch $(STAMP)

install: $(STAMP)

## Default test suite (what CI runs): everything not marked slow.
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" tests

## Long learning checks.
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow tests

lint: $(STAMP)
	$(PY) -m ruff check sb3_branching tests benchmarks examples

## Train the default job and save a zip under logs/.
train: $(STAMP)
	$(PY) -m sb3_branching.train_default --out logs/

bench: $(STAMP)
	$(PY) benchmarks/throughput.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
