"""docs/ground-station.md agrees with the code it describes."""

from __future__ import annotations

from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "ground-station.md"


def _section(text: str, heading: str) -> str:
    """The text of one ``#``-heading's section (up to the next heading of any level)."""
    start = text.index(heading)
    rest = text[start + len(heading):]
    ends = [i for i in (rest.find("\n#"),) if i >= 0]
    return rest[:min(ends)] if ends else rest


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
