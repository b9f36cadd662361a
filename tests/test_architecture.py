"""The one-way layers (docs/architecture.md), enforced by import-linter's contract in pyproject.toml.

`foldquad` (applications) may import anything; `foldquad_sitl` and `firmware_model` (the two
processes) import only `foldquad_core` and never each other; `foldquad_core` imports neither.
One application is held closer: the ground-station client `foldquad.gcs` imports neither process
(a ground station must not need the firmware to talk to the vehicle).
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
    assert "2 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module, bad_import", [
    # the core must not import a process
    ("foldquad_core/geometry.py", "import foldquad_sitl.simulator"),
    # the controller must not import the simulator (siblings are independent)
    ("firmware_model/control/flight_controller.py", "import foldquad_sitl.simulator"),
    # a process must not import an application
    ("foldquad_sitl/actuators.py", "import foldquad.run.orchestrator"),
    # the ground-station client must not import the firmware, nor the simulator
    ("foldquad/gcs/client.py", "import firmware_model.mission.items"),
    ("foldquad/gcs/telemetry.py", "import foldquad_sitl.simulator"),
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


def _import_graph() -> dict[str, set[str]]:
    """``{module: modules of the four packages it imports}``, every import counted (also the
    ones inside functions: a cycle there is a cycle the day it runs), package ``__init__``
    files left out (their re-exports of their own submodules are no design cycle)."""
    import ast
    mods = {".".join(f.relative_to(ROOT).with_suffix("").parts): f
            for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py") if f.name != "__init__.py"}
    graph = {}
    for name, f in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_two_modules_import_each_other() -> None:
    # foldquad/bench/soak.py and foldquad/cli.py did (soak's `python -m` alias called the
    # foldquad parser, which imports soak): no module may reach itself through imports
    graph = _import_graph()
    assert len(graph) > 100 and "foldquad.bench.soak" in graph["foldquad.cli"]
    assert _cycles(graph) == []
    # the check finds a cycle, a long one too
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"e"}, "e": {"c"}, "f": {"a"}}) == [["a", "b"],
                                                                                                ["c", "d", "e"]]
