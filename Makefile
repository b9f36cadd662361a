# Quick start: `make run` (the main job), `make test` (the test suite).
# Both create .venv and install the project into it when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-fast bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench,clients]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/foldquad run

# Two worker processes (pytest-xdist), each test module on one of them (its module fixtures
# built once); the 15 slowest tests listed at the end so they stay visible.
PYTEST_PARALLEL := -n 2 --dist loadscope --durations=15

test: $(STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_PARALLEL)

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q $(PYTEST_PARALLEL) -m "not slow"

bench: $(STAMP)
	$(BIN)/foldquad bench tick
	$(BIN)/foldquad bench plant
	$(BIN)/foldquad bench mpc
	$(BIN)/foldquad bench run
	$(BIN)/foldquad bench campaign
	$(BIN)/foldquad bench hotpaths

clean:
	rm -rf $(VENV) build *.egg-info
