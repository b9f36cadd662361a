# Quick start: `make run` (the main job), `make test` (the test suite).
# Both create .venv and install the project into it when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-fast bench clean

# The install ends by byte-compiling the sources, as a non-editable install would: with
# PYTHONDONTWRITEBYTECODE set (CI) every process start (hundreds in `make test`) would otherwise
# compile them again, ~0.1 s of CPU per vehicle process (foldquad bench startup). A .pyc whose
# source changed is ignored. pip installs without compiling and compileall then compiles the
# installed packages on every core (pip compiles one file after the other), except what no
# process imports: the libraries' own tests, pymavlink's dialects but the ones pymavlink and
# MAVProxy load (common, all, ardupilotmega and what they include), pip and setuptools
# (16.5 / 15.7 s -> 9.8 / 8.1 s, alternated, issue 19). MAVProxy is installed without its
# dependencies: its wheel asks for vtk, opencv-python and quantized-mesh-tile (~770 MB, ~9 s)
# for GUI and terrain modules the scripted tests never load; the `clients` extra has the ones
# it imports (pyproject.toml). Install 26.6 s -> 17.2 s.
MAVPROXY := MAVProxy==1.8.75
COMPILE_SKIP := /site-packages/.*/tests?/|/pymavlink/dialects/v[12]0/(?!(common|all|ardupilotmega|minimal|standard|__init__)\.py)|/pip/|/setuptools/|/_distutils_hack/|/pkg_resources/
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --no-compile -e '.[test,bench,clients]'
	$(BIN)/python -m pip install --quiet --no-compile --no-deps '$(MAVPROXY)'
	$(BIN)/python -m compileall -q -j 0 -x '$(COMPILE_SKIP)' foldquad foldquad_core foldquad_sitl firmware_model tools \
	    "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/foldquad run

# Two worker processes (pytest-xdist), tests handed out one by one except the modules marked
# xdist_group (their costly module fixtures, e.g. test_scenarios' flights, are built once, on
# one worker); the 15 slowest tests listed at the end so they stay visible. tests/conftest.py hands
# out the modules that fly or start processes (marks mavlink, clients, slow) first, so the run ends on
# short unit tests and the two workers finish together.
PYTEST_PARALLEL := -n 2 --dist loadgroup --durations=15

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
