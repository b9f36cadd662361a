"""docs/ground-station.md agrees with the code it describes."""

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
    pyproject = (DOC.parents[1] / "pyproject.toml").read_text()
    for pin in ("mavsdk==", "MAVProxy=="):        # the versions the doc names are the pinned ones
        version = pyproject.split(pin, 1)[1].split('"', 1)[0]
        assert version in tests, (pin, version)
