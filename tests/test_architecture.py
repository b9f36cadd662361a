"""The one-way layers (docs/architecture.md), enforced by import-linter's contract in pyproject.toml.

`foldquad` (applications) may import anything; `foldquad_sitl` and `firmware_model` (the two
processes) import only `foldquad_core` and never each other; `foldquad_core` imports neither.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("foldquad", "foldquad_core", "foldquad_sitl", "firmware_model")
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(cwd))
    return subprocess.run([str(LINT), "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=120)


def test_layers_contract_is_kept() -> None:
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module, bad_import", [
    # the core must not import a process
    ("foldquad_core/geometry.py", "import foldquad_sitl.simulator"),
    # the controller must not import the simulator (siblings are independent)
    ("firmware_model/control/flight_controller.py", "import foldquad_sitl.simulator"),
    # a process must not import an application
    ("foldquad_sitl/actuators.py", "import foldquad.run.orchestrator"),
])
def test_a_wrong_import_breaks_the_contract(tmp_path: Path, module: str, bad_import: str) -> None:
    # GIVEN a copy of the tree with one import against the layers
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{bad_import}  # deliberately wrong\n")
    # THEN lint-imports fails and names the offending module
    r = _lint(tmp_path)
    assert r.returncode != 0, r.stdout
    assert "BROKEN" in r.stdout
    assert module.removesuffix(".py").replace("/", ".") in r.stdout
