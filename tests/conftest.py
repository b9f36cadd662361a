"""Shared fixtures for the airframe / geometry / mixer / plant tests."""

from __future__ import annotations

# first: numpy's BLAS loads with one thread in the test processes and the processes they start, as
# in the vehicle processes and the foldquad command (~0.1 s of CPU less per process start, issue 19)
import foldquad_core.one_blas_thread  # noqa: F401

from pathlib import Path

import numpy as np
import pytest
import yaml

from foldquad_core.airframe import Airframe, load_airframe
from foldquad_core.config import CONFIGS_DIR
from foldquad_sitl.simulator import Simulator, SimulatorConfig

#: The airframe file shipped with the repository (the SITL's "true" airframe).
SHIPPED_AIRFRAME_YAML = CONFIGS_DIR / "airframes" / "foldquad.yaml"


@pytest.fixture(scope="session")
def airframe() -> Airframe:
    """The shipped airframe, loaded and validated once per test session (it is frozen)."""
    return load_airframe("foldquad")


@pytest.fixture()
def airframe_yaml() -> dict:
    """A fresh, mutable copy of the shipped airframe YAML mapping (for bad-config cases)."""
    return yaml.safe_load(SHIPPED_AIRFRAME_YAML.read_text())


@pytest.fixture()
def write_yaml(tmp_path: Path):
    """Write a mapping (or raw YAML text) to ``tmp_path/<name>`` and return the path."""

    def _write(data: dict | str, name: str = "airframe.yaml") -> Path:
        path = tmp_path / name
        path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
        return path

    return _write


@pytest.fixture()
def make_sim(airframe: Airframe):
    """Factory for a noise-free :class:`Simulator` of the shipped airframe."""

    def _make(formation: str = "X", **config) -> Simulator:
        return Simulator(airframe, SimulatorConfig(**config), np.random.default_rng(0),
                         initial_formation=formation)

    return _make


# ---- the shared vehicle (tests/test_clients.py: SharedVehicle) ---------------------------
@pytest.fixture(scope="session")
def _shared_vehicle_holder(request, tmp_path_factory):
    from test_clients import SharedVehicle

    holder = SharedVehicle(tmp_path_factory.mktemp("shared_vehicle"))
    request.session.shared_vehicle_holder = holder   # for pytest_runtest_teardown below
    yield holder
    holder.stop()


@pytest.fixture
def shared_vehicle(_shared_vehicle_holder):
    """The running vehicle that read-only checks share (:class:`test_clients.SharedVehicle`);
    mark the test ``xdist_group("shared_vehicle")``. It must be left as found (checked after it)."""
    yield _shared_vehicle_holder.get()
    _shared_vehicle_holder.check_as_found()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    # Stop the shared vehicle once the next test does not use it (its two processes run lockstep
    # at --speed max: idle, they would take a CPU from the tests that follow until the session ends)
    yield
    holder = getattr(item.session, "shared_vehicle_holder", None)
    if (holder is not None and "shared_vehicle" in getattr(item, "fixturenames", ())
            and (nextitem is None or "shared_vehicle" not in getattr(nextitem, "fixturenames", ()))):
        holder.stop()


# ---- the order the tests are handed out in (make test: -n 2 --dist loadgroup) ------------
#: The marks of the tests that fly or start vehicle processes (seconds to a minute each).
_HEAVY_MARKS = ("mavlink", "clients", "slow")


def pytest_collection_modifyitems(session, config, items):
    # Modules with a test that flies or starts processes first, then the modules of unit tests
    # (each module kept whole and in its own order: module fixtures are built once per run of a
    # module's tests). xdist hands the tests out in this order (after the xdist_group units), so
    # the run ends on the many short tests and both workers finish together, instead of one
    # worker idling while the other flies the last vehicle of the alphabet (issue 19).
    first_seen: dict[str, int] = {}
    heavy: set[str] = set()
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        first_seen.setdefault(module, len(first_seen))
        if any(item.get_closest_marker(m) is not None for m in _HEAVY_MARKS):
            heavy.add(module)
    items.sort(key=lambda item: (item.nodeid.split("::", 1)[0] not in heavy,
                                 first_seen[item.nodeid.split("::", 1)[0]]))
