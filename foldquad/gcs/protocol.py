"""The ground station's MAVLink vocabulary: message and command ids, the PX4 modes it sets, result
names, value encodings and the exit codes of ``foldquad-gcs`` (pure helpers, no sockets).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from foldquad_core.constants import FORCE_ARM_MAGIC, MAV_CMD_FORMATION  # noqa: F401 (part of the client API)
from foldquad_core.hil.exit_codes import EXIT_USAGE  # noqa: F401 (usage or file error: 2, as every command)
from foldquad_core.mavlink2 import mavlink2
from foldquad_core.mission_wire import MissionState
from foldquad_core.px4_vocabulary import (PX4_AUTO_SUB_MODES, PX4_MAIN_MODES, LandedState,  # noqa: F401 (client API)
                                          Mode, Severity, px4_custom_mode, px4_mode_name)

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_NO_ANSWER = 3
EXIT_LINK = 4

#: Default connection: the port a PX4-style vehicle sends ground-station traffic to.
DEFAULT_URL = "udpin:127.0.0.1:14550"
#: HOME_POSITION message id (for MAV_CMD_REQUEST_MESSAGE).
MSG_ID_HOME_POSITION = 242
MSG_ID_AUTOPILOT_VERSION = 148

# The PX4 modes this vehicle flies, as (main, sub) numbers for set_mode (the vocabulary
# is foldquad_core.px4_vocabulary, shared with the vehicle).
PX4_MODE_POSCTL = Mode.POSCTL.value
PX4_MODE_AUTO_TAKEOFF = Mode.TAKEOFF.value
PX4_MODE_AUTO_LOITER = Mode.LOITER.value
PX4_MODE_AUTO_MISSION = Mode.MISSION.value
PX4_MODE_AUTO_RTL = Mode.RTL.value
PX4_MODE_AUTO_LAND = Mode.LAND.value
PX4_MODE_OFFBOARD = Mode.OFFBOARD.value

#: MAV_LANDED_STATE number → name (EXTENDED_SYS_STATE.landed_state).
LANDED_STATES = {int(s): s.name for s in LandedState}
MAV_LANDED_STATE_ON_GROUND = int(LandedState.ON_GROUND)
#: MISSION_STATE number → name (MISSION_CURRENT.mission_state).
MISSION_STATES = {int(s): s.name for s in MissionState}
#: MAV_SEVERITY number → name (STATUSTEXT.severity).
SEVERITIES = {int(s): s.name for s in Severity}
#: Arm angle range of the servos, deg (DO_SET_ACTUATOR maps it linearly to −1 … 1).
ARM_ANGLE_MAX_DEG = 90.0


class GcsError(Exception):
    """A ground-station operation failed; carries the process exit code.

    Parameters
    ----------
    message : str
        One line saying what failed, with the MAVLink result name where there is one.
    exit_code : int
        :data:`EXIT_REJECTED`, :data:`EXIT_NO_ANSWER`, :data:`EXIT_LINK` or :data:`EXIT_USAGE`.
    """

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code



# ======================================================================================
# Pure helpers (no sockets)
# ======================================================================================
def mav_result_name(result: int) -> str:
    """``MAV_RESULT_…`` name of a COMMAND_ACK result (``MAV_RESULT_<n>`` if unknown)."""
    e = mavlink2.enums["MAV_RESULT"].get(int(result))
    return e.name if e is not None and not e.name.endswith("ENUM_END") else f"MAV_RESULT_{int(result)}"


def mission_result_name(result: int) -> str:
    """``MAV_MISSION_…`` name of a MISSION_ACK type (``MAV_MISSION_RESULT_<n>`` if unknown)."""
    e = mavlink2.enums["MAV_MISSION_RESULT"].get(int(result))
    return e.name if e is not None and not e.name.endswith("ENUM_END") else f"MAV_MISSION_RESULT_{int(result)}"


def command_name(command: int) -> str:
    """``MAV_CMD_…`` name of a command id (the formation command is named for what it does)."""
    if int(command) == MAV_CMD_FORMATION:
        return "MAV_CMD_USER_1 (formation change)"
    e = mavlink2.enums["MAV_CMD"].get(int(command))
    return e.name if e is not None else f"MAV_CMD {int(command)}"


def arm_angle_to_normalised(angle_deg: float) -> float:
    """Arm angle in degrees (0 … 90) → DO_SET_ACTUATOR value (−1 … 1).

    Raises
    ------
    ValueError
        Angle not finite or outside 0 … 90 deg.
    """
    a = float(angle_deg)
    if not math.isfinite(a) or not 0.0 <= a <= ARM_ANGLE_MAX_DEG:
        raise ValueError(f"arm angle {angle_deg!r} deg is outside 0 .. {ARM_ANGLE_MAX_DEG:g} deg")
    return 2.0 * a / ARM_ANGLE_MAX_DEG - 1.0


def normalised_to_arm_angle(value: float) -> float:
    """DO_SET_ACTUATOR value (−1 … 1) → arm angle in degrees (0 … 90)."""
    return (float(value) + 1.0) * 0.5 * ARM_ANGLE_MAX_DEG


def formation_index(name: str, formation_names: Sequence[str]) -> int:
    """Index of a formation in the vehicle's list (param1 of the formation command).

    ``name`` may also be the index itself (``"3"``). Case-insensitive.

    Raises
    ------
    ValueError
        Unknown name or index out of range.
    """
    upper = [n.upper() for n in formation_names]
    if name.upper() in upper:
        return upper.index(name.upper())
    if name.isdigit() and int(name) < len(formation_names):
        return int(name)
    raise ValueError(f"unknown formation {name!r} (known: {', '.join(formation_names)}, or an index "
                     f"0..{len(formation_names) - 1})")


def formation_from_angles(arm_angles_rad: Sequence[float], formations: dict[str, Sequence[float]],
                          tolerance_rad: float = math.radians(2.0)) -> str | None:
    """The formation whose arm angles all lie within ``tolerance_rad`` of the measured ones.

    Parameters
    ----------
    arm_angles_rad : sequence of 4 float
        Measured arm angles, rad.
    formations : dict
        Name → arm angles (4,), rad.
    tolerance_rad : float
        Largest difference per arm, rad (2° by default: servo settling, float32 telemetry).

    Returns
    -------
    str or None
        None while the arms are between formations (or for an arbitrary morphology).
    """
    best, best_err = None, math.inf
    for name, ref in formations.items():
        err = max(abs(float(a) - float(r)) for a, r in zip(arm_angles_rad, ref))
        if err < best_err:
            best, best_err = name, err
    return best if best_err <= tolerance_rad else None


_PARAM_INT_TYPES = {
    mavlink2.MAV_PARAM_TYPE_UINT8: "<B", mavlink2.MAV_PARAM_TYPE_INT8: "<b",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<H", mavlink2.MAV_PARAM_TYPE_INT16: "<h",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I", mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}
PARAM_TYPE_NAMES = {mavlink2.MAV_PARAM_TYPE_UINT8: "UINT8", mavlink2.MAV_PARAM_TYPE_INT8: "INT8",
                    mavlink2.MAV_PARAM_TYPE_UINT16: "UINT16", mavlink2.MAV_PARAM_TYPE_INT16: "INT16",
                    mavlink2.MAV_PARAM_TYPE_UINT32: "UINT32", mavlink2.MAV_PARAM_TYPE_INT32: "INT32",
                    mavlink2.MAV_PARAM_TYPE_REAL32: "REAL32"}


def encode_param_value(value: float, param_type: int, *, bytewise: bool) -> float:
    """The float that carries ``value`` in PARAM_SET / PARAM_VALUE.

    Integer parameters are sent either *bytewise* (the integer's bytes reinterpreted as a
    float32, PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) or *C-cast* (the value
    as a float, ArduPilot's and the fallback). REAL32 is always the value itself.
    """
    fmt = _PARAM_INT_TYPES.get(int(param_type))
    if fmt is None or not bytewise:
        return float(value)
    packed = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", packed)[0]


def decode_param_value(raw: float, param_type: int, *, bytewise: bool) -> float | int:
    """Inverse of :func:`encode_param_value`: int for integer types, float for REAL32."""
    fmt = _PARAM_INT_TYPES.get(int(param_type))
    if fmt is None:
        return float(raw)
    if not bytewise:
        return int(round(raw)) if math.isfinite(raw) else 0
    b = struct.pack("<f", float(raw))[: struct.calcsize(fmt)]
    return struct.unpack(fmt, b)[0]


def _f32(v: float) -> float:
    """Round to float32, as the value travels in PARAM_VALUE."""
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


def format_number(v: float | int | None, fmt: str = "{:.2f}") -> str:
    """Format a telemetry number, ``?`` when unknown or not finite."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "?"
    return fmt.format(v)
