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
    # every flag of MAVSDK's Telemetry.Health is in the table, and the magnetometer's
    # (never true here) says why
    from mavsdk.plugins.telemetry import Health   # the pinned client (test extra)
    flags = sorted(k for k in dir(Health()) if k.startswith("is_"))
    assert len(flags) == 7, flags
    sec = _section(DOC.read_text(), "### MAVSDK health")
    missing = [f for f in flags if f"`{f}`" not in sec]
    assert not missing, missing
    assert "health_all_ok()" in sec and "no magnetometer" in sec


def test_mavproxy_scripted_use_gives_the_invocation_that_works():
    # --cmd runs before any packet arrived: with udpin: the first commands go nowhere, so
    # the doc must say so and give udpout: to the vehicle's socket, as the client test does
    sec = _section(DOC.read_text(), "### MAVProxy scripted")
    assert "before any packet" in sec and "udpin:" in sec
    assert "--master=udpout:127.0.0.1:14580" in sec and "--mav20" in sec and "--cmd" in sec
    client_test = (DOC.parents[1] / "tests" / "test_clients.py").read_text()
    assert 'f"--master=udpout:127.0.0.1:{v.api_local_port}"' in client_test
