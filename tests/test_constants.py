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


# --------------------------------------------------------------------------------------
# The PX4/MAVLink vocabulary (foldquad_core/px4_vocabulary.py) and the mission wire format's
# (foldquad_core/mission_wire.py): declared once as well
# --------------------------------------------------------------------------------------
from enum import Enum  # noqa: E402

from foldquad_core import mission_wire, px4_vocabulary  # noqa: E402

#: The modules that declare the vocabulary both ends of the ground-station link share.
VOCABULARY_MODULES = (px4_vocabulary, mission_wire)
VOCABULARY_FILES = [Path(m.__file__).resolve() for m in VOCABULARY_MODULES]
#: Name ↔ value tables of the vocabulary: its enums and its number → name dicts.
VOCABULARY_TABLES = {
    **{name: {m.name: m.value for m in obj} for mod in VOCABULARY_MODULES for name in mod.__all__
       if isinstance(obj := getattr(mod, name), type) and issubclass(obj, Enum)},
    **{name: {v: k for k, v in obj.items()} for mod in VOCABULARY_MODULES for name in mod.__all__
       if isinstance(obj := getattr(mod, name), dict)},
}
#: Shared entries that make a table a copy: three (incidental pairs such as ACCEPTED = 0,
#: which MAV_MISSION_RESULT shares with MAV_RESULT, stay below it).
COPY_ENTRIES = 3


def _literal(node: ast.AST):
    """The value of a constant or a tuple of constants, else None."""
    try:
        v = ast.literal_eval(node)
    except ValueError:
        return None
    return v if isinstance(v, (int, float, str, tuple)) and not isinstance(v, bool) else None


def _name_value_tables(tree: ast.AST):
    """(line, {name: value}) of every class body of ``NAME = literal`` and every dict literal."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            pairs = {t.id: v for st in node.body if isinstance(st, ast.Assign)
                     for t in st.targets if isinstance(t, ast.Name) and (v := _literal(st.value)) is not None}
            yield node.lineno, pairs
        elif isinstance(node, ast.Dict) and None not in node.keys:
            keys = [_literal(k) for k in node.keys]
            values = [_literal(v) for v in node.values]
            yield node.lineno, {k: v for k, v in zip(keys, values) if isinstance(k, str) and v is not None}
            yield node.lineno, {v: k for k, v in zip(keys, values) if isinstance(v, str) and k is not None}


def _shift_terms(node: ast.AST, op: type) -> list[ast.BinOp] | None:
    """The operands of a ``|`` chain when every one is a shift ``op`` by a constant, else None."""
    terms = []
    stack = [node]
    while stack:
        n = stack.pop()
        if isinstance(n, ast.BinOp) and isinstance(n.op, ast.BitOr):
            stack += [n.left, n.right]
        elif isinstance(n, ast.BinOp) and isinstance(n.op, op) and isinstance(n.right, ast.Constant):
            terms.append(n)
        else:
            return None
    return terms


def _custom_mode_codings(tree: ast.Module) -> list[int]:
    """Lines that encode ``main << 16 | sub << 24`` (a ``|`` of exactly these two shifts), and
    functions or module statements that decode both bytes (``>> 16`` and ``>> 24``)."""
    hits = []
    inner = {id(c) for n in ast.walk(tree) if isinstance(n, ast.BinOp) and isinstance(n.op, ast.BitOr)
             for c in (n.left, n.right)}
    for node in ast.walk(tree):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr) and id(node) not in inner:
            terms = _shift_terms(node, ast.LShift)
            if terms and sorted(t.right.value for t in terms) == [16, 24]:
                hits.append(node.lineno)
    scopes = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.Lambda))] + [
        st for st in tree.body if not isinstance(st, (ast.FunctionDef, ast.ClassDef))]
    for scope in scopes:
        shifts = {n.right.value for n in ast.walk(scope) if isinstance(n, ast.BinOp)
                  and isinstance(n.op, ast.RShift) and isinstance(n.right, ast.Constant)}
        if {16, 24} <= shifts and not shifts & {0, 8}:   # both mode bytes, not a byte-wise decoder
            hits.append(scope.lineno)
    return sorted(set(hits))


def _vocabulary_copies(paths: list[Path]) -> list[str]:
    """``file:line table`` of every table sharing COPY_ENTRIES entries with a vocabulary table
    (or all of a smaller one), and of every custom_mode coding, in ``paths``."""
    hits = []
    for path in paths:
        tree = ast.parse(path.read_text(), str(path))
        for line, pairs in _name_value_tables(tree):
            for name, table in VOCABULARY_TABLES.items():
                shared = sum(1 for k, v in pairs.items() if table.get(k, object()) == v)
                if shared >= min(COPY_ENTRIES, len(table)):
                    hits.append(f"{path.name}:{line} {name}")
        hits += [f"{path.name}:{line} custom_mode" for line in _custom_mode_codings(tree)]
    return sorted(set(hits))


def test_the_px4_vocabulary_is_declared_once():
    sources = [p for p in _package_sources() if p.resolve() not in VOCABULARY_FILES]
    assert _vocabulary_copies(sources) == []


def test_the_vocabulary_finder_finds_a_copy(tmp_path):
    # the check above can fail: a second MAV_RESULT enum, a landed-state name table, a mode
    # table keyed by name, a PX4 main-mode table, a mission-state table and both custom_mode
    # codings are found; the vocabulary itself is (it is the original), a version word (4 shifted
    # fields) is not
    f = tmp_path / "copy.py"
    f.write_text(
        "from enum import IntEnum\n"
        "class Result(IntEnum):\n    ACCEPTED = 0\n    TEMPORARILY_REJECTED = 1\n    DENIED = 2\n"
        "LANDED = {0: 'UNDEFINED', 1: 'ON_GROUND', 2: 'IN_AIR'}\n"
        "MODES = {'POSCTL': (3, 0), 'LOITER': (4, 3), 'MISSION': (4, 4)}\n"
        "MAIN = {1: 'MANUAL', 2: 'ALTCTL', 3: 'POSCTL'}\n"
        "def word(main, sub):\n    return (main << 16) | (sub << 24)\n"
        "def numbers(w):\n    return (w >> 16) & 0xFF, (w >> 24) & 0xFF\n"
        "VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255\n"
        "STATES = {0: 'UNKNOWN', 1: 'NO_MISSION', 2: 'NOT_STARTED'}\n")
    assert set(_vocabulary_copies([f])) == {"copy.py:2 MavResult", "copy.py:6 LandedState", "copy.py:7 Mode",
                                            "copy.py:8 PX4_MAIN_MODES", "copy.py:10 custom_mode",
                                            "copy.py:11 custom_mode", "copy.py:14 MissionState"}
    assert all(_vocabulary_copies([f]) != [] for f in VOCABULARY_FILES)
