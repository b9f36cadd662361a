"""The PX4/MAVLink vocabulary both ends of the ground-station link share (foldquad_core.px4_vocabulary)."""

from __future__ import annotations

import pytest

from foldquad_core.mavlink2 import mavlink2
from foldquad_core.px4_vocabulary import (PX4_AUTO_SUB_MODES, PX4_MAIN_MODES, LandedState, MavResult, Mode, Severity,
                                          mode_from_custom_mode, mode_from_px4, px4_custom_mode, px4_mode_name,
                                          px4_mode_numbers)


@pytest.mark.parametrize("enum, prefix", [(MavResult, "MAV_RESULT_"), (LandedState, "MAV_LANDED_STATE_"),
                                          (Severity, "MAV_SEVERITY_")])
def test_the_enums_are_mavlinks(enum, prefix):
    # every member has the number of the MAVLink enum entry of the same name (common.xml)
    for m in enum:
        assert getattr(mavlink2, prefix + m.name) == int(m), m


def test_the_custom_mode_word_is_px4s():
    # GIVEN px4_custom_mode.h: custom_mode = main << 16 | sub << 24
    assert px4_custom_mode(4, 4) == 0x04040000
    assert px4_custom_mode(3) == 0x00030000
    assert px4_mode_numbers(0x03040000) == (4, 3)
    for main in PX4_MAIN_MODES:
        for sub in (0, *PX4_AUTO_SUB_MODES):
            assert px4_mode_numbers(px4_custom_mode(main, sub)) == (main, sub)


def test_every_mode_round_trips_and_is_named_as_px4_names_it():
    labels = {Mode.POSCTL: "POSCTL", Mode.LOITER: "AUTO.LOITER", Mode.TAKEOFF: "AUTO.TAKEOFF",
              Mode.MISSION: "AUTO.MISSION", Mode.RTL: "AUTO.RTL", Mode.LAND: "AUTO.LAND", Mode.OFFBOARD: "OFFBOARD"}
    for m in Mode:
        assert mode_from_custom_mode(m.custom_mode) is m
        assert mode_from_px4(*m.value) is m
        assert m.label == labels[m] == px4_mode_name(m.custom_mode)


def test_modes_this_vehicle_does_not_fly():
    assert mode_from_px4(4, 1) is None            # AUTO.READY
    assert mode_from_px4(1, 0) is None            # MANUAL: no RC here
    assert mode_from_custom_mode(px4_custom_mode(4, 9)) is None
    assert px4_mode_name(px4_custom_mode(4, 9)) == "AUTO.PRECLAND"     # still named for a ground station
    assert px4_mode_name(px4_custom_mode(4, 7)) == "AUTO.7"            # an AUTO sub mode PX4 has no name for
    assert px4_mode_name(0x00630000) == "MODE 0x00630000"              # main mode 99
