"""Each constant is declared once (foldquad_core/constants.py): no second literal in the packages."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from foldquad_core import constants
from foldquad_core.mavlink2 import mavlink2

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("foldquad", "foldquad_core", "foldquad_sitl", "firmware_model", "tools")


def _numeric_literals(value: float, paths: list[Path]) -> list[str]:
    """``file:line`` of every numeric literal equal to ``value`` in ``paths``."""
    hits = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (isinstance(node, ast.Constant) and not isinstance(node.value, bool)
                    and isinstance(node.value, (int, float)) and node.value == value):
                hits.append(f"{path.name}:{node.lineno}")
    return hits


def _package_sources() -> list[Path]:
    own = ROOT / "foldquad_core" / "constants.py"
    return [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py")) if p != own]


@pytest.mark.parametrize("name", constants.__all__)
def test_no_second_literal_in_the_packages(name):
    assert _numeric_literals(getattr(constants, name), _package_sources()) == []


def test_the_formation_command_is_mavlinks_user_1():
    assert constants.MAV_CMD_FORMATION == mavlink2.MAV_CMD_USER_1


def test_the_literal_finder_finds_a_copy(tmp_path):
    # the check above can fail: a module with its own gravity and formation id is found,
    # ints and floats alike (31010 == 31010.0), a bool or a string is not
    f = tmp_path / "copy.py"
    f.write_text("G = 9.81\nCMD = 31010.0\nflag = True\ntext = '9.81'\n")
    assert _numeric_literals(constants.GRAVITY_M_S2, [f]) == ["copy.py:1"]
    assert _numeric_literals(constants.MAV_CMD_FORMATION, [f]) == ["copy.py:2"]
