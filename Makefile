# rodforce — set-up and everyday targets. Every target creates .venv when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export OPENBLAS_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
export OMP_NUM_THREADS := 1

.PHONY: run test test-fast lint bench install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# What the service needs (every solver it lists), and everything for the tests.
$(VENV)/.installed-service: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[service,solvers,scip]"
	$(BIN)/rodforce compile
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	$(BIN)/rodforce compile
	touch $@ $(VENV)/.installed-service

install: $(VENV)/.installed-dev

run: $(VENV)/.installed-service
	$(BIN)/rodforce serve --host 127.0.0.1 --port 8000

# Everything, as CI runs it.
test: $(VENV)/.installed-dev
	$(BIN)/python -m pytest -q

# The quick loop: everything not marked slow, on two processes (under 2 minutes).
test-fast: $(VENV)/.installed-dev
	$(BIN)/python -m pytest -q -m "not slow" -n 2

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check rodforce app solver constraints tests benchmarks examples

bench: $(VENV)/.installed-dev
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info
