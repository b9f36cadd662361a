"""Shared fixtures for the airframe / geometry / mixer / plant tests."""

from __future__ import annotations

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
