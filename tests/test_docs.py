"""The docs agree with the code and with each other: docs/ground-station.md with the tools it
describes, the Layout table of docs/architecture.md with the tree, and every relative link of
README.md and docs/*.md with the files and headings it points at."""

from __future__ import annotations

from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "ground-station.md"


def _section(text: str, heading: str) -> str:
    """The text of one heading's section, up to the next heading (``#`` lines inside code
    fences are not headings)."""
    lines = text[text.index(heading):].splitlines()[1:]
    out, fenced = [], False
    for line in lines:
        if line.startswith("```"):
            fenced = not fenced
        elif line.startswith("#") and not fenced:
            break
        out.append(line)
    return "\n".join(out)


def test_mavsdk_health_flags_are_all_explained():
    # every flag of MAVSDK's Telemetry.Health is in the table, and the magnetometer's says
    # where the field comes from (the SITL's simulated magnetometer, configs/sitl.yaml)
    from mavsdk.plugins.telemetry import Health   # the pinned client (test extra)
    flags = sorted(k for k in dir(Health()) if k.startswith("is_"))
    assert len(flags) == 7, flags
    sec = _section(DOC.read_text(), "### MAVSDK health")
    missing = [f for f in flags if f"`{f}`" not in sec]
    assert not missing, missing
    assert "health_all_ok()" in sec and "sitl.magnetometer" in sec and "no magnetometer" not in sec


def test_mavproxy_scripted_use_gives_the_invocation_that_works():
    # --cmd runs before any packet arrived: with udpin: the first commands go nowhere, so
    # the doc must say so and give udpout: to the vehicle's socket, as the client test does
    sec = _section(DOC.read_text(), "### MAVProxy scripted")
    assert "before any packet" in sec and "udpin:" in sec
    assert "--master=udpout:127.0.0.1:14580" in sec and "--mav20" in sec and "--cmd" in sec
    client_test = (DOC.parents[1] / "tests" / "test_clients.py").read_text()
    assert 'f"--master=udpout:127.0.0.1:{v.api_local_port}"' in client_test


def _subcommands():
    """``{"upload": parser, ..., "param get": parser, ...}`` from foldquad-gcs's own parser."""
    import argparse
    from foldquad.gcs import build_parser

    def subs(p):
        act = next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)
        return {} if act is None else dict(act.choices)
    out = {}
    for name, p in subs(build_parser()).items():
        inner = subs(p)
        if inner:
            out.update({f"{name} {n}": q for n, q in inner.items()})
        else:
            out[name] = p
    return out


def test_every_gcs_subcommand_and_option_is_documented():
    sec = _section(DOC.read_text(), "## `foldquad-gcs`")
    cmds = _subcommands()
    assert {"upload", "download", "clear", "fly", "formation", "arms", "arm", "disarm", "takeoff", "start",
            "hold", "land", "rtl", "param get", "param set", "param list", "monitor"} <= set(cmds)
    missing = [c for c in cmds if f"`foldquad-gcs {c}" not in sec]
    assert not missing, missing
    # each subcommand's options, and the common ones
    from foldquad.gcs import build_parser
    opts = {o for p in [*cmds.values(), build_parser()] for a in p._actions for o in a.option_strings
            if o.startswith("--") and o != "--help"}
    undocumented = sorted(o for o in opts if o not in sec)
    assert not undocumented, undocumented


def test_exit_codes_table_matches_the_tool():
    from foldquad import gcs
    sec = _section(DOC.read_text(), "## `foldquad-gcs`")
    for name in ("EXIT_OK", "EXIT_REJECTED", "EXIT_USAGE", "EXIT_NO_ANSWER", "EXIT_LINK"):
        assert f"| {getattr(gcs, name)} | `{name}` |" in sec, name


def test_mission_scenarios_and_client_tests_are_documented():
    import yaml
    text = DOC.read_text()
    sec = _section(text, "## Mission scenarios")
    scen_dir = DOC.parents[1] / "configs" / "scenarios"
    with_mission = sorted(p.stem for p in scen_dir.glob("*.yaml") if "mission" in yaml.safe_load(p.read_text()))
    assert with_mission == ["hover_mission", "square_mission"]
    for name in with_mission:
        mission = yaml.safe_load((scen_dir / f"{name}.yaml").read_text())["mission"]
        assert f"`{name}`" in sec and f"configs/{mission}" in sec, name
    assert "foldquad run --scenario square_mission" in sec
    tests = _section(text, "## Tests with real ground stations")
    assert "pytest -q -m clients" in tests
    # the versions the doc names are the pinned ones: MAVSDK in the clients extra, MAVProxy in the
    # Makefile (installed without its GUI dependencies)
    pyproject = (DOC.parents[1] / "pyproject.toml").read_text()
    makefile = (DOC.parents[1] / "Makefile").read_text()
    for source, pin, end in ((pyproject, '"mavsdk==', '"'), (makefile, "MAVPROXY := MAVProxy==", "\n")):
        version = source.split(pin, 1)[1].split(end, 1)[0].strip()
        assert version and version in tests, (pin, version)


# -- docs/architecture.md's Layout table and data flow match the tree -----------------------
REPO = DOC.parents[1]
PACKAGES = ("foldquad_core", "foldquad_sitl", "firmware_model", "foldquad")
TOP_LEVEL_DIRS = ("tools/", "configs/", "docs/", "tests/")


def _layout_rows() -> dict[str, str]:
    """``{"foldquad_core/": "what ...", ...}`` from the table of docs/architecture.md's ``## Layout``."""
    import re
    sec = _section((REPO / "docs" / "architecture.md").read_text(), "## Layout")
    rows = {}
    for line in sec.splitlines():
        m = re.match(r"^\|\s*`([^`]+)`\s*\|(.*)\|\s*$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def _package_dirs() -> set[str]:
    """Every package and subpackage directory of the four packages, as ``a/b/``."""
    out = set()
    for pkg in PACKAGES:
        for init in (REPO / pkg).rglob("__init__.py"):
            out.add(init.parent.relative_to(REPO).as_posix() + "/")
    return out


def _named_files(what: str) -> list[str]:
    """Backticked file names in a Layout row's text (``a.py``, ``dir/``, ``x/{a,b}.yaml``),
    brace lists expanded; commands and other code (anything with a space) are skipped."""
    import re
    names = []
    for tok in re.findall(r"`([^`\s]+)`", what):
        if not re.fullmatch(r"[\w{][\w./{},-]*", tok) or not (tok.endswith("/") or re.search(r"\.(py|ya?ml|md|plan|txt)$", tok)):
            continue
        m = re.search(r"\{([^}]*)\}", tok)
        names.extend([tok[:m.start()] + alt + tok[m.end():] for alt in m.group(1).split(",")] if m else [tok])
    return names


def _layout_problems(rows: dict[str, str]) -> list[str]:
    """What is wrong with a Layout table: package directories it lacks, paths it names that
    do not exist."""
    problems = [f"lacks {d}" for d in sorted((_package_dirs() | set(TOP_LEVEL_DIRS)) - set(rows))]
    for path, what in rows.items():
        if not (REPO / path).exists():
            problems.append(f"names {path}, which does not exist")
            continue
        for name in _named_files(what):
            # a file named in a row lives in that row's directory (or is a repo path: tools/...)
            here, top = REPO / path / name, REPO / name
            if not (here.exists() or (name.split("/")[0] + "/" in TOP_LEVEL_DIRS and top.exists())):
                problems.append(f"row {path}: {name} does not exist")
    return problems


def test_layout_table_matches_the_tree():
    # every package directory (and tools/, configs/, docs/, tests/) is a row, and every
    # path the table names exists
    rows = _layout_rows()
    assert len(rows) >= len(_package_dirs()) + len(TOP_LEVEL_DIRS)
    assert _layout_problems(rows) == []
    # the README links the table
    assert "](docs/architecture.md#layout)" in (REPO / "README.md").read_text()


def test_layout_check_catches_a_missing_row_and_a_stale_name():
    rows = _layout_rows()
    del rows["foldquad_sitl/"]
    rows["foldquad_core/"] += " `no_such_module.py`, `x/{a,b}.yaml`, `foldquad run`"
    rows["foldquad/old_package/"] = "gone"
    assert _layout_problems(rows) == ["lacks foldquad_sitl/", "row foldquad_core/: no_such_module.py does not exist",
                                      "row foldquad_core/: x/a.yaml does not exist",
                                      "row foldquad_core/: x/b.yaml does not exist",
                                      "names foldquad/old_package/, which does not exist"]


def _defined_names(path: Path) -> set[str]:
    """Top-level functions/classes of a module and ``Class.method`` / bare method names."""
    import ast
    out = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out.add(node.name)
        if isinstance(node, ast.ClassDef):
            for sub in node.body:
                if isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    out.update({f"{node.name}.{sub.name}", sub.name})
    return out


def test_architecture_data_flow_names_real_files_and_functions():
    # every step of the two data-flow tables names files that exist and functions/classes
    # defined in those files (so a rename or move shows up here)
    import re
    text = (REPO / "docs" / "architecture.md").read_text()
    checked = 0
    for heading in ("## One control tick", "## One ground-station command"):
        rows = [ln for ln in _section(text, heading).splitlines() if re.match(r"^\| \d+ \|", ln)]
        assert len(rows) >= 9, heading
        for row in rows:
            _, num, _, files_col, names_col, _ = [c.strip() for c in row.split("|")]
            files = re.findall(r"`([\w/]+\.py)`", files_col)
            paths = []
            for f in files:
                p = REPO / f if "/" in f else (REPO / files[0]).parent / f   # bare name: beside the first
                assert p.is_file(), f"{heading} step {num}: {f} does not exist"
                paths.append(p)
            defined = set().union(*(_defined_names(p) for p in paths))
            for name in re.findall(r"`([A-Za-z_][\w.]*)`", names_col):
                assert name in defined, f"{heading} step {num}: {name} is not defined in {files}"
                checked += 1
    assert checked >= 50, checked


# -- every relative link of README.md and docs/*.md resolves, and every docs file is linked --
def _heading_anchors(text: str) -> set[str]:
    """GitHub's anchors of a Markdown file's headings: lower case, punctuation dropped
    (backticks too), spaces to ``-``, a repeated heading gets ``-1``, ``-2`` …; ``#`` lines
    in code fences are not headings."""
    import re
    seen: dict[str, int] = {}
    out, fenced = set(), False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        m = None if fenced else re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-")
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _relative_links(text: str) -> list[str]:
    """Targets of the inline links and images (``[t](x)``, ``![t](x)``) outside code fences
    and code spans, without web (``scheme://``) and mail links."""
    import re
    out, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            continue
        line = re.sub(r"`[^`]*`", "", line)
        for target in re.findall(r"\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", line):
            if not re.match(r"^[a-z][a-z0-9+.-]*:", target):
                out.append(target)
    return out


def _link_problems(root: Path) -> list[str]:
    """Links of ``root/README.md`` and ``root/docs/*.md`` that do not resolve (a missing file,
    or an anchor no heading of the target has), and files under ``root/docs/`` that no chain
    of links from the README reaches (an orphaned page or figure)."""
    problems, reached = [], set()
    todo = [root / "README.md"]
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    for page in pages:
        for target in _relative_links(page.read_text()):
            path_part, _, anchor = target.partition("#")
            dest = (page.parent / path_part).resolve() if path_part else page.resolve()
            name = f"{page.relative_to(root).as_posix()}: {target}"
            if not dest.exists():
                problems.append(f"{name} does not exist")
            elif anchor and dest.suffix == ".md" and anchor not in _heading_anchors(dest.read_text()):
                problems.append(f"{name}: no heading #{anchor}")
    # reachability from the README, following links between pages
    while todo:
        page = todo.pop()
        if page in reached:
            continue
        reached.add(page)
        for target in _relative_links(page.read_text()):
            path_part = target.partition("#")[0]
            if not path_part:
                continue
            dest = (page.parent / path_part).resolve()
            if dest.is_file():
                reached.add(dest) if dest.suffix != ".md" else todo.append(dest)
    for f in sorted(p.resolve() for p in (root / "docs").rglob("*") if p.is_file()):
        if f not in reached:
            problems.append(f"{f.relative_to(root.resolve()).as_posix()} is linked from nowhere the README leads to")
    return problems


def test_every_relative_link_resolves_and_every_docs_file_is_linked():
    assert _link_problems(REPO) == []
    # and the check has something to check: the README links every page of docs/ directly
    readme_links = {t.partition("#")[0] for t in _relative_links((REPO / "README.md").read_text())}
    assert {f"docs/{p.name}" for p in (REPO / "docs").glob("*.md")} <= readme_links


def test_link_check_catches_a_dead_link_a_dead_anchor_and_an_orphan(tmp_path):
    (tmp_path / "docs" / "figures").mkdir(parents=True)
    (tmp_path / "README.md").write_text("# t\n[a](docs/a.md) [gone](docs/gone.md) [web](https://x.org/y.md)\n"
                                        "`[code](docs/nope.md)`\n")
    (tmp_path / "docs" / "a.md").write_text("# A page\n## The `x` part, too\n[ok](#the-x-part-too) [bad](#nope)\n"
                                            "[up](../README.md#t) ![f](figures/f.png)\n```\n# not a heading\n```\n")
    (tmp_path / "docs" / "figures" / "f.png").write_bytes(b"")
    (tmp_path / "docs" / "figures" / "orphan.png").write_bytes(b"")
    (tmp_path / "docs" / "b.md").write_text("# B\n[a](a.md#not-a-heading)\n")
    assert _link_problems(tmp_path) == ["README.md: docs/gone.md does not exist",
                                        "docs/a.md: #nope: no heading #nope",
                                        "docs/b.md: a.md#not-a-heading: no heading #not-a-heading",
                                        "docs/b.md is linked from nowhere the README leads to",
                                        "docs/figures/orphan.png is linked from nowhere the README leads to"]
