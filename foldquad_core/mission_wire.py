"""The mission wire format: MAVLink's mission vocabulary and the wire item with its
MISSION_ITEM / MISSION_ITEM_INT conversions, shared by the vehicle's mission protocol
(``firmware_model.mavlink.mission_protocol``, which validates items with
``firmware_model.mission.items``) and the ground-station client (``foldquad.gcs``), which
must not need the firmware to upload or download a mission.

Pure, without pymavlink: :func:`item_int_message` encodes with the caller's pymavlink
``MAVLink`` instance and :func:`raw_item_from_message` reads a received message; no sockets. The MAVLink numbers are mirrored by the IntEnums below, and
``tests/test_mission_items.py`` checks them against pymavlink's constants.

Wire form
---------
:class:`RawMissionItem` holds the *decoded* wire values as float64, with MISSION_ITEM
(float) semantics whatever message carried them: for the global frames ``x``/``y`` are
latitude/longitude in degrees (MISSION_ITEM_INT's degE7 integers are divided by 1e7 at
the MAVLink edge, and multiplied back exactly for download), for MAV_FRAME_LOCAL_NED
they are metres (MISSION_ITEM_INT: m·1e4), and for MAV_FRAME_MISSION they are the raw
param5/param6. The *message type* decides the integer scaling, not the ``_INT``
suffix of the frame: QGroundControl and MAVSDK send MISSION_ITEM_INT with
MAV_FRAME_GLOBAL_RELATIVE_ALT (3), and PX4 reads it the same way. Frames 5 and 6
(``_INT``, deprecated) are accepted as synonyms of 0 and 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING, Any

from foldquad_core.constants import MAV_CMD_FORMATION

if TYPE_CHECKING:   # pymavlink only for the type: the vehicle's pure item validation imports this module
    from foldquad_core.mavlink2 import mavlink2

_INT32_MIN, _INT32_MAX = -(2 ** 31), 2 ** 31 - 1

#: Formation names in index order, as param1 of the formation-change command counts them.
DEFAULT_FORMATION_NAMES: tuple[str, ...] = ("X", "H", "Y", "T")


class MavFrame(IntEnum):
    """MAV_FRAME values this vehicle accepts in missions."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6


#: Frames whose x/y are latitude/longitude (MISSION_ITEM_INT scales them by 1e7),
#: including the terrain frames that are rejected but still decoded correctly.
GLOBAL_COORDINATE_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
#: Frames whose x/y are local metres (MISSION_ITEM_INT scales them by 1e4).
LOCAL_COORDINATE_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21})


class MavCmd(IntEnum):
    """MAV_CMD values this vehicle accepts in missions."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_JUMP = 177
    DO_CHANGE_SPEED = 178
    DO_SET_ACTUATOR = 187
    #: Formation change (MAV_CMD_USER_1: free for vehicle use, no location).
    USER_1 = MAV_CMD_FORMATION


#: The command that changes formation (alias, so call sites read as what they do).
FORMATION_CHANGE_COMMAND = MavCmd.USER_1


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT: the ``type`` of a MISSION_ACK."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionType(IntEnum):
    """MAV_MISSION_TYPE: which plan a transfer is about."""

    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class MissionState(IntEnum):
    """MISSION_STATE: the ``mission_state`` field of MISSION_CURRENT."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


# --------------------------------------------------------------------------------------
# The wire item and its MAVLink messages
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RawMissionItem:
    """One mission item as on the wire (decoded to float64, MISSION_ITEM semantics).

    Attributes
    ----------
    seq : int
        Index in the mission, 0-based.
    frame : int
        MAV_FRAME.
    command : int
        MAV_CMD.
    current : int
        1 if this is the current item (informational on upload).
    autocontinue : int
        1 to continue to the next item automatically, 0 to pause after this one.
    param1, param2, param3, param4 : float
        Command parameters (units per command, see the module docstring).
    x, y : float
        Latitude/longitude in deg (global frames), north/east in m (LOCAL_NED), or the
        raw param5/param6 (MAV_FRAME_MISSION).
    z : float
        Altitude in m (AMSL for GLOBAL, above home for GLOBAL_RELATIVE_ALT), down in m
        (LOCAL_NED), or the raw param7.
    mission_type : int
        MAV_MISSION_TYPE (0 for flight missions).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    mission_type: int = 0  # MissionType.MISSION

    def params(self) -> tuple[float, float, float, float, float, float, float]:
        """The seven command parameters (param1..4, x, y, z) in MAVLink order."""
        return (self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z)

    def same_as(self, other: RawMissionItem) -> bool:
        """Field-wise equality where NaN equals NaN (dataclass ``==`` says NaN ≠ NaN)."""
        def eq(a: float, b: float) -> bool:
            return (math.isnan(a) and math.isnan(b)) or a == b
        return (
            (self.seq, self.frame, self.command, self.current, self.autocontinue, self.mission_type)
            == (other.seq, other.frame, other.command, other.current, other.autocontinue,
                other.mission_type)
            and all(eq(float(a), float(b)) for a, b in zip(self.params(), other.params()))
        )


def _xy_scale(frame: int) -> float:
    """MISSION_ITEM_INT integer units per float unit for x/y in ``frame``."""
    if frame in GLOBAL_COORDINATE_FRAMES:
        return 1e7  # degE7
    if frame in LOCAL_COORDINATE_FRAMES:
        return 1e4  # m·1e4 (MAVLink spec)
    return 1.0  # MAV_FRAME_MISSION: x, y are plain param5/param6


def raw_item_from_message(msg: Any) -> RawMissionItem:
    """Decode a received MISSION_ITEM_INT or MISSION_ITEM into a :class:`RawMissionItem`.

    The message type decides the coordinate scaling (integers for MISSION_ITEM_INT,
    floats for MISSION_ITEM), not the frame's ``_INT`` suffix.
    """
    if msg.get_type() == "MISSION_ITEM_INT":
        scale = _xy_scale(msg.frame)
        x, y = msg.x / scale, msg.y / scale
    else:
        x, y = float(msg.x), float(msg.y)
    return RawMissionItem(
        seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), current=int(msg.current),
        autocontinue=int(msg.autocontinue), param1=float(msg.param1), param2=float(msg.param2),
        param3=float(msg.param3), param4=float(msg.param4), x=float(x), y=float(y), z=float(msg.z),
        mission_type=int(getattr(msg, "mission_type", 0) or 0))


def _encode_xy(value: float, frame: int) -> int:
    # NaN has no int32 form; accepted items only carry NaN x/y where 0 means the same
    # ("land here" in a global frame, "unused" in MAV_FRAME_MISSION).
    if not math.isfinite(value):
        return 0
    return int(min(max(round(value * _xy_scale(frame)), _INT32_MIN), _INT32_MAX))


def item_int_message(mav: mavlink2.MAVLink, item: RawMissionItem, target_system: int,
                     target_component: int, *, current: bool | None = None) -> Any:
    """Build the MISSION_ITEM_INT that carries a stored wire item.

    Parameters
    ----------
    mav : MAVLink
        The vehicle's MAVLink instance.
    item : RawMissionItem
        Item to send.
    target_system, target_component : int
        The requesting ground station.
    current : bool, optional
        Overrides ``item.current`` (the vehicle reports its actual current item).
    """
    cur = item.current if current is None else int(current)
    return mav.mission_item_int_encode(
        target_system, target_component, item.seq, item.frame, item.command, cur, item.autocontinue,
        item.param1, item.param2, item.param3, item.param4,
        _encode_xy(item.x, item.frame), _encode_xy(item.y, item.frame), item.z, item.mission_type)


__all__ = ["DEFAULT_FORMATION_NAMES", "FORMATION_CHANGE_COMMAND", "GLOBAL_COORDINATE_FRAMES", "LOCAL_COORDINATE_FRAMES",
           "MavCmd", "MavFrame", "MissionResult", "MissionState", "MissionType", "RawMissionItem", "item_int_message",
           "raw_item_from_message"]
