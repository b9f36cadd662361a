"""The PX4/MAVLink words the vehicle and a ground station share: flight modes and their
``custom_mode`` encoding, command results, landed states, STATUSTEXT severities.

Declared once, here, for both ends of the ground-station link: the vehicle's commander,
command dispatcher and telemetry streams (``firmware_model``) and the ground-station
client (``foldquad.gcs``), which must not need the firmware to talk to the vehicle.
Pure: no sockets, no pymavlink (the values equal pymavlink's ``MAV_RESULT`` and
``MAV_LANDED_STATE`` and ``MAV_SEVERITY`` enums, ``tests/test_px4_vocabulary.py`` checks it).

PX4 custom modes (``px4_custom_mode.h``): the HEARTBEAT ``custom_mode`` word is
``main << 16 | sub << 24``; DO_SET_MODE carries ``main`` in param2 and ``sub`` in param3.
The vehicle flies the modes of :class:`Mode`; :data:`PX4_MAIN_MODES` and
:data:`PX4_AUTO_SUB_MODES` name every PX4 mode, so a ground station can name a mode this
vehicle does not fly (another PX4 vehicle's, or a bad word).
"""

from __future__ import annotations

from enum import Enum, IntEnum

#: PX4 main modes (px4_custom_mode.h ``PX4_CUSTOM_MAIN_MODE_*``): number → name.
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
#: PX4 sub modes of AUTO (``PX4_CUSTOM_SUB_MODE_AUTO_*``): number → name.
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                      8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
#: The AUTO main mode: its sub mode selects the behaviour, the other main modes have none.
PX4_MAIN_MODE_AUTO = 4

_MAIN_SHIFT = 16
_SUB_SHIFT = 24
_BYTE = 0xFF


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(IntEnum):
    """MAV_LANDED_STATE of EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 ``custom_mode`` word: ``main << 16 | sub << 24``."""
    return (int(main_mode) << _MAIN_SHIFT) | (int(sub_mode) << _SUB_SHIFT)


def px4_mode_numbers(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`px4_custom_mode`: the (main, sub) numbers of a ``custom_mode`` word."""
    return (int(custom_mode) >> _MAIN_SHIFT) & _BYTE, (int(custom_mode) >> _SUB_SHIFT) & _BYTE


def px4_mode_name(custom_mode: int) -> str:
    """Human name of a PX4 custom mode, e.g. ``AUTO.MISSION``, ``POSCTL``, ``MODE 0x…``."""
    main, sub = px4_mode_numbers(custom_mode)
    name = PX4_MAIN_MODES.get(main)
    if name is None:
        return f"MODE 0x{int(custom_mode):08x}"
    if main == PX4_MAIN_MODE_AUTO:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


class Mode(Enum):
    """The flight modes this vehicle flies, valued by their PX4 (main, sub) mode numbers."""

    POSCTL = (3, 0)
    LOITER = (4, 3)
    TAKEOFF = (4, 2)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT ``custom_mode``: main << 16 | sub << 24."""
        return px4_custom_mode(*self.value)

    @property
    def label(self) -> str:
        """PX4's name of the mode (``AUTO.LOITER``, ``POSCTL``, …)."""
        return px4_mode_name(self.custom_mode)


def mode_from_px4(main_mode: int, sub_mode: int = 0) -> Mode | None:
    """The mode for PX4 main/sub mode numbers (DO_SET_MODE param2/param3), or None."""
    for m in Mode:
        main, sub = m.value
        if main == main_mode and (sub == sub_mode or (main != PX4_MAIN_MODE_AUTO and sub_mode == 0)):
            return m
    return None


def mode_from_custom_mode(custom_mode: int) -> Mode | None:
    """The mode of a HEARTBEAT ``custom_mode`` value, or None."""
    return mode_from_px4(*px4_mode_numbers(custom_mode))


__all__ = ["LandedState", "MavResult", "Mode", "PX4_AUTO_SUB_MODES", "PX4_MAIN_MODES", "PX4_MAIN_MODE_AUTO", "Severity",
           "mode_from_custom_mode", "mode_from_px4", "px4_custom_mode", "px4_mode_name", "px4_mode_numbers"]
