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

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/foldquad bench tick
	$(BIN)/foldquad bench plant
	$(BIN)/foldquad bench mpc
	$(BIN)/foldquad bench run
	$(BIN)/foldquad bench campaign
	$(BIN)/foldquad bench hotpaths

clean:
	rm -rf $(VENV) build *.egg-info
