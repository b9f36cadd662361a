"""Typed, validated mission items in local NED, converted from the MAVLink wire form.

A ground station uploads a mission as a list of wire items (seq, frame, command,
current, autocontinue, param1..4, x, y, z, mission_type). This module turns that list
into a :class:`Mission` of frozen, typed items in the controller's local NED frame
about the home position, or into a :class:`MissionRejection` carrying the specific
``MAV_MISSION_RESULT`` code the vehicle must answer with. It is pure: no pymavlink,
no I/O, no state. The wire item (:class:`~foldquad_core.mission_wire.RawMissionItem`) and
the MAVLink mission numbers (frames, commands, results) are the wire format's,
:mod:`foldquad_core.mission_wire`, which the ground-station client shares.

Supported commands and their parameters
---------------------------------------
=============================  ====================================================
NAV_WAYPOINT (16)              p1 hold time s (≥ 0; NaN = 0), p2 acceptance radius
                               m (0/NaN = default), p4 yaw deg (NaN = keep
                               heading), x y z
NAV_LOITER_TIME (19)           p1 loiter time s (≥ 0, required), x y z
NAV_RETURN_TO_LAUNCH (20)      no parameters
NAV_LAND (21)                  x y (both 0 or both NaN = land where you are); z ignored
NAV_TAKEOFF (22)               z altitude (> 0); x y ignored (vertical take-off)
DO_JUMP (177)                  p1 target seq (integer, < count, ≠ own seq), p2 repeat
                               count (integer ≥ 0)
DO_CHANGE_SPEED (178)          p1 speed type 0 or 1 (horizontal), p2 speed m/s
                               (−2 = back to default)
DO_SET_ACTUATOR (187)          p1..p4 normalised arm angles in [−1, 1] (NaN = leave);
                               x y (actuators 5, 6) must be 0 or NaN; z (index) = 0
MAV_CMD_USER_1 (31010)         formation change: p1 formation index (integer) in the
                               configured formation list, p2 transition time limit s
                               (0/NaN = servo default)
=============================  ====================================================

Parameters not listed are ignored (QGroundControl fills them with 0 or NaN).
Optional parameters accept NaN as "use the default", as MAVLink does for yaw;
required ones reject NaN. A bad value gives INVALID_PARAMn for param n (1..4),
INVALID_PARAM5_X (10) for x, INVALID_PARAM6_Y (11) for y, INVALID_PARAM7 (12) for z.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Union

from foldquad_core.geo import HomePosition, amsl_to_down, global_to_ne, relative_alt_to_down
from foldquad_core.mission_wire import (DEFAULT_FORMATION_NAMES, FORMATION_CHANGE_COMMAND,  # noqa: F401 (re-exported)
                                        GLOBAL_COORDINATE_FRAMES, LOCAL_COORDINATE_FRAMES, MavCmd, MavFrame,
                                        MissionResult, MissionState, MissionType, RawMissionItem)

_ALTITUDE_AMSL_FRAMES = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT})
_ALTITUDE_RELATIVE_FRAMES = frozenset({MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT})
_GLOBAL_FRAMES = _ALTITUDE_AMSL_FRAMES | _ALTITUDE_RELATIVE_FRAMES
_POSITION_FRAMES = _GLOBAL_FRAMES | {MavFrame.LOCAL_NED}
_SUPPORTED_FRAMES = frozenset(int(f) for f in MavFrame)


# --------------------------------------------------------------------------------------
# Limits, results
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MissionLimits:
    """Vehicle limits a mission must respect; violations are rejected at upload.

    Attributes
    ----------
    max_items : int
        Largest mission the vehicle stores (more → MAV_MISSION_NO_SPACE).
    max_altitude_m : float
        Highest allowed target altitude above home, m.
    min_altitude_m : float
        Lowest allowed target altitude above home for waypoints/loiters, m (0: not
        below the home ground level).
    max_distance_from_home_m : float
        Largest horizontal distance of a target from home, m.
    max_speed_m_s : float
        Largest horizontal speed DO_CHANGE_SPEED may set, m/s.
    """

    max_items: int = 500
    max_altitude_m: float = 50.0
    min_altitude_m: float = 0.0
    max_distance_from_home_m: float = 500.0
    max_speed_m_s: float = 5.0

    def __post_init__(self) -> None:
        if isinstance(self.max_items, bool) or not isinstance(self.max_items, int) or self.max_items < 1:
            raise ValueError(f"MissionLimits.max_items must be an integer >= 1 (got {self.max_items!r})")
        for name in ("max_altitude_m", "min_altitude_m", "max_distance_from_home_m", "max_speed_m_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"MissionLimits.{name} must be a finite number (got {v!r})")
        if self.max_altitude_m <= 0 or self.max_distance_from_home_m <= 0 or self.max_speed_m_s <= 0:
            raise ValueError("MissionLimits: max_altitude_m, max_distance_from_home_m and "
                             "max_speed_m_s must be > 0")
        if self.min_altitude_m >= self.max_altitude_m:
            raise ValueError(f"MissionLimits.min_altitude_m ({self.min_altitude_m}) must be below "
                             f"max_altitude_m ({self.max_altitude_m})")


@dataclass(frozen=True)
class MissionRejection:
    """Why a mission (or one item of it) was refused.

    Attributes
    ----------
    result : MissionResult
        The MAV_MISSION_RESULT to send in the MISSION_ACK.
    seq : int or None
        Offending item, or None for a mission-level problem (e.g. too many items).
    reason : str
        Human-readable explanation (logs, STATUSTEXT).
    """

    result: MissionResult
    seq: int | None
    reason: str


# --------------------------------------------------------------------------------------
# Internal (validated) items, local NED about home
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class _ItemBase:
    """Fields common to every validated item.

    Attributes
    ----------
    seq : int
        Index in the mission.
    autocontinue : bool
        Continue to the next item without waiting for the operator.
    """

    seq: int
    autocontinue: bool = True


@dataclass(frozen=True, kw_only=True)
class Waypoint(_ItemBase):
    """Fly to a position, optionally hold there.

    Attributes
    ----------
    position_ned_m : tuple of 3 float
        Target, local NED about home, m.
    hold_time_s : float
        Time to hold at the target once reached, s (≥ 0).
    acceptance_radius_m : float or None
        Radius within which the waypoint counts as reached, m; None = vehicle default.
    yaw_rad : float or None
        Heading to hold, rad in (−π, π], NED (0 = north); None = keep the heading mode.
    """

    position_ned_m: tuple[float, float, float]
    hold_time_s: float = 0.0
    acceptance_radius_m: float | None = None
    yaw_rad: float | None = None


@dataclass(frozen=True, kw_only=True)
class LoiterTime(_ItemBase):
    """Fly to a position and hover there for a time.

    Attributes
    ----------
    position_ned_m : tuple of 3 float
        Hover point, local NED about home, m.
    loiter_time_s : float
        Hover duration once there, s (≥ 0).
    """

    position_ned_m: tuple[float, float, float]
    loiter_time_s: float


@dataclass(frozen=True, kw_only=True)
class Takeoff(_ItemBase):
    """Climb vertically to an altitude above home.

    Attributes
    ----------
    down_m : float
        Target NED down coordinate, m (negative: above home).
    """

    down_m: float


@dataclass(frozen=True, kw_only=True)
class Land(_ItemBase):
    """Descend and land.

    Attributes
    ----------
    horizontal_ned_m : tuple of 2 float or None
        (north, east) landing point, m; None = land where the vehicle is.
    """

    horizontal_ned_m: tuple[float, float] | None = None


@dataclass(frozen=True, kw_only=True)
class ReturnToLaunch(_ItemBase):
    """Return to home and land (the executor decides the return altitude)."""


@dataclass(frozen=True, kw_only=True)
class ChangeSpeed(_ItemBase):
    """Set the horizontal cruise speed for the following legs.

    Attributes
    ----------
    speed_m_s : float or None
        Ground speed, m/s (> 0); None = back to the vehicle default.
    """

    speed_m_s: float | None


@dataclass(frozen=True, kw_only=True)
class Jump(_ItemBase):
    """Jump back (or forward) to another item a number of times.

    Attributes
    ----------
    target_seq : int
        Item to continue at.
    repeat_count : int
        How many times the jump is taken before it is passed over (≥ 0).
    """

    target_seq: int
    repeat_count: int


@dataclass(frozen=True, kw_only=True)
class ChangeFormation(_ItemBase):
    """Reconfigure the arms into a formation (MAV_CMD_USER_1).

    Attributes
    ----------
    formation_index : int
        Index in the configured formation list.
    formation_name : str
        Name of that formation (e.g. ``"T"``).
    transition_time_limit_s : float or None
        Longest time the arms may take, s; None = the servo default.
    """

    formation_index: int
    formation_name: str
    transition_time_limit_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class SetArmActuators(_ItemBase):
    """Set arm servos directly (MAV_CMD_DO_SET_ACTUATOR).

    Attributes
    ----------
    normalised_angles : tuple of 4 (float or None)
        Arms 1..4 in [−1, 1] (see :func:`normalised_to_arm_angle_rad`); None = leave.
    """

    normalised_angles: tuple[float | None, float | None, float | None, float | None]


MissionItem = Union[Waypoint, LoiterTime, Takeoff, Land, ReturnToLaunch, ChangeSpeed, Jump,
                    ChangeFormation, SetArmActuators]


def normalised_to_arm_angle_rad(value: float) -> float:
    """Map a DO_SET_ACTUATOR value in [−1, 1] onto the servo range [0, π/2] rad.

    −1 → 0 rad (arm sideways), +1 → π/2 rad (arm along the body), linear in between,
    the full-range convention PX4 uses for normalised servo outputs.
    """
    return (min(max(value, -1.0), 1.0) + 1.0) * (math.pi / 4.0)


@dataclass(frozen=True)
class Mission:
    """An accepted mission: validated items plus the wire items for download.

    Attributes
    ----------
    items : tuple of MissionItem
        Validated items, ``items[i].seq == i``.
    raw_items : tuple of RawMissionItem
        The items as uploaded, returned unchanged on download.
    home : HomePosition
        The NED origin the items were converted about.
    """

    items: tuple[MissionItem, ...]
    raw_items: tuple[RawMissionItem, ...]
    home: HomePosition

    @property
    def count(self) -> int:
        """Number of items."""
        return len(self.items)

    @classmethod
    def empty(cls, home: HomePosition) -> Mission:
        """A mission with no items (what "clear" leaves behind)."""
        return cls(items=(), raw_items=(), home=home)


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------
class _Reject(Exception):
    """Internal: abort validation of one item with a MAV_MISSION_RESULT."""

    def __init__(self, result: MissionResult, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


_PARAM_RESULT = {
    "param1": MissionResult.INVALID_PARAM1,
    "param2": MissionResult.INVALID_PARAM2,
    "param3": MissionResult.INVALID_PARAM3,
    "param4": MissionResult.INVALID_PARAM4,
    "x": MissionResult.INVALID_PARAM5_X,
    "y": MissionResult.INVALID_PARAM6_Y,
    "z": MissionResult.INVALID_PARAM7,
}


def _bad(field: str, value: float, why: str) -> _Reject:
    return _Reject(_PARAM_RESULT[field], f"{field}={value!r}: {why}")


def _required(raw: RawMissionItem, field: str) -> float:
    v = float(getattr(raw, field))
    if not math.isfinite(v):
        raise _bad(field, v, "a finite value is required")
    return v


def _integer(raw: RawMissionItem, field: str) -> int:
    v = _required(raw, field)
    if v != math.floor(v):
        raise _bad(field, v, "must be an integer")
    return int(v)


def _is_unset(v: float) -> bool:
    """0 or NaN: the MAVLink ways of saying "use the default"."""
    return math.isnan(v) or v == 0.0


def _horizontal_ned(raw: RawMissionItem, home: HomePosition, limits: MissionLimits) -> tuple[float, float]:
    """x, y of a position frame → (north, east) m, range- and limit-checked."""
    if raw.frame in _GLOBAL_FRAMES:
        lat = _required(raw, "x")
        lon = _required(raw, "y")
        if abs(lat) > 90.0:
            raise _bad("x", lat, "latitude must be within ±90 deg")
        if abs(lon) > 180.0:
            raise _bad("y", lon, "longitude must be within ±180 deg")
        north_m, east_m = global_to_ne(lat, lon, home)
    else:  # LOCAL_NED: metres about home already
        north_m = _required(raw, "x")
        east_m = _required(raw, "y")
    distance_m = math.hypot(north_m, east_m)
    if distance_m > limits.max_distance_from_home_m:
        # point at the coordinate that contributes most, so the GCS highlights it
        field = "x" if abs(north_m) >= abs(east_m) else "y"
        raise _bad(field, float(getattr(raw, field)),
                   f"{distance_m:.1f} m from home exceeds max_distance_from_home_m="
                   f"{limits.max_distance_from_home_m}")
    return north_m, east_m


def _down(raw: RawMissionItem, home: HomePosition) -> float:
    """z of a position frame → NED down, m."""
    z = _required(raw, "z")
    if raw.frame in _ALTITUDE_AMSL_FRAMES:
        return amsl_to_down(z, home)
    if raw.frame in _ALTITUDE_RELATIVE_FRAMES:
        return relative_alt_to_down(z)
    return z  # LOCAL_NED: z is down


def _check_altitude(raw: RawMissionItem, down_m: float, limits: MissionLimits, *,
                    minimum_m: float) -> None:
    altitude_m = -down_m
    if altitude_m > limits.max_altitude_m:
        raise _bad("z", raw.z, f"altitude {altitude_m:.2f} m above home exceeds max_altitude_m="
                               f"{limits.max_altitude_m}")
    if altitude_m < minimum_m:
        raise _bad("z", raw.z, f"altitude {altitude_m:.2f} m above home is below {minimum_m} m")


def _position(raw: RawMissionItem, home: HomePosition, limits: MissionLimits) -> tuple[float, float, float]:
    north_m, east_m = _horizontal_ned(raw, home, limits)
    down_m = _down(raw, home)
    _check_altitude(raw, down_m, limits, minimum_m=limits.min_altitude_m)
    return (north_m, east_m, down_m)


def _require_position_frame(raw: RawMissionItem, command: MavCmd) -> None:
    if raw.frame not in _POSITION_FRAMES:
        raise _Reject(MissionResult.UNSUPPORTED_FRAME,
                      f"{command.name} needs a position frame (GLOBAL, GLOBAL_RELATIVE_ALT or "
                      f"LOCAL_NED), got frame {raw.frame}")


def _waypoint(raw: RawMissionItem, home: HomePosition, limits: MissionLimits, auto: bool) -> Waypoint:
    _require_position_frame(raw, MavCmd.NAV_WAYPOINT)
    hold_s = 0.0 if math.isnan(raw.param1) else float(raw.param1)
    if not math.isfinite(hold_s) or hold_s < 0.0:
        raise _bad("param1", raw.param1, "hold time must be >= 0 s")
    radius = float(raw.param2)
    if not _is_unset(radius) and (not math.isfinite(radius) or radius < 0.0):
        raise _bad("param2", raw.param2, "acceptance radius must be >= 0 m (0 = default)")
    yaw = float(raw.param4)
    if math.isinf(yaw):
        raise _bad("param4", raw.param4, "yaw must be finite (NaN = keep heading mode)")
    yaw_rad = None if math.isnan(yaw) else math.remainder(math.radians(yaw), 2.0 * math.pi)
    return Waypoint(seq=raw.seq, autocontinue=auto, position_ned_m=_position(raw, home, limits),
                    hold_time_s=hold_s, acceptance_radius_m=None if _is_unset(radius) else radius,
                    yaw_rad=yaw_rad)


def _loiter_time(raw: RawMissionItem, home: HomePosition, limits: MissionLimits, auto: bool) -> LoiterTime:
    _require_position_frame(raw, MavCmd.NAV_LOITER_TIME)
    t = _required(raw, "param1")
    if t < 0.0:
        raise _bad("param1", t, "loiter time must be >= 0 s")
    return LoiterTime(seq=raw.seq, autocontinue=auto, position_ned_m=_position(raw, home, limits),
                      loiter_time_s=t)


def _takeoff(raw: RawMissionItem, home: HomePosition, limits: MissionLimits, auto: bool) -> Takeoff:
    _require_position_frame(raw, MavCmd.NAV_TAKEOFF)
    down_m = _down(raw, home)
    if -down_m <= 0.0:
        raise _bad("z", raw.z, f"take-off altitude {-down_m:.2f} m above home must be > 0")
    _check_altitude(raw, down_m, limits, minimum_m=limits.min_altitude_m)
    return Takeoff(seq=raw.seq, autocontinue=auto, down_m=down_m)


def _land(raw: RawMissionItem, home: HomePosition, limits: MissionLimits, auto: bool) -> Land:
    _require_position_frame(raw, MavCmd.NAV_LAND)
    x, y = float(raw.x), float(raw.y)
    here = (math.isnan(x) and math.isnan(y)) or (raw.frame in _GLOBAL_FRAMES and x == 0.0 and y == 0.0)
    horizontal = None if here else _horizontal_ned(raw, home, limits)
    return Land(seq=raw.seq, autocontinue=auto, horizontal_ned_m=horizontal)


def _change_speed(raw: RawMissionItem, limits: MissionLimits, auto: bool) -> ChangeSpeed:
    speed_type = _integer(raw, "param1")
    if speed_type not in (0, 1):
        raise _bad("param1", raw.param1, "speed type must be 0 (airspeed) or 1 (ground speed); "
                                         "a multicopter treats both as horizontal speed")
    speed = _required(raw, "param2")
    if speed == -2.0:
        return ChangeSpeed(seq=raw.seq, autocontinue=auto, speed_m_s=None)
    if not 0.0 < speed <= limits.max_speed_m_s:
        raise _bad("param2", speed, f"speed must be in (0, {limits.max_speed_m_s}] m/s "
                                    "or -2 (back to default)")
    return ChangeSpeed(seq=raw.seq, autocontinue=auto, speed_m_s=speed)


def _jump(raw: RawMissionItem, mission_count: int, auto: bool) -> Jump:
    target = _integer(raw, "param1")
    if not 0 <= target < mission_count:
        raise _bad("param1", raw.param1, f"jump target must be an item of this mission (0..{mission_count - 1})")
    if target == raw.seq:
        raise _bad("param1", raw.param1, "a jump to itself would loop forever")
    repeat = _integer(raw, "param2")
    if not 0 <= repeat <= 65535:
        raise _bad("param2", raw.param2, "repeat count must be an integer in 0..65535")
    return Jump(seq=raw.seq, autocontinue=auto, target_seq=target, repeat_count=repeat)


def _change_formation(raw: RawMissionItem, formation_names: Sequence[str], auto: bool) -> ChangeFormation:
    index = _integer(raw, "param1")
    if not 0 <= index < len(formation_names):
        raise _bad("param1", raw.param1,
                   f"formation index must be 0..{len(formation_names) - 1} ({', '.join(formation_names)})")
    limit = float(raw.param2)
    if not _is_unset(limit) and (not math.isfinite(limit) or limit < 0.0):
        raise _bad("param2", raw.param2, "transition time limit must be >= 0 s (0 = servo default)")
    return ChangeFormation(seq=raw.seq, autocontinue=auto, formation_index=index,
                           formation_name=formation_names[index],
                           transition_time_limit_s=None if _is_unset(limit) else limit)


def _set_actuators(raw: RawMissionItem, auto: bool) -> SetArmActuators:
    values: list[float | None] = []
    for field in ("param1", "param2", "param3", "param4"):
        v = float(getattr(raw, field))
        if math.isnan(v):
            values.append(None)
        elif -1.0 <= v <= 1.0:
            values.append(v)
        else:
            raise _bad(field, v, "normalised arm angle must be in [-1, 1] (NaN = leave)")
    for field in ("x", "y"):
        v = float(getattr(raw, field))
        if not _is_unset(v):
            raise _bad(field, v, "this vehicle has only four arm servos (actuators 1..4)")
    if float(raw.z) != 0.0:
        raise _bad("z", raw.z, "actuator set index must be 0")
    return SetArmActuators(seq=raw.seq, autocontinue=auto,
                           normalised_angles=(values[0], values[1], values[2], values[3]))


def validate_item(raw: RawMissionItem, *, mission_count: int, limits: MissionLimits,
                  home: HomePosition,
                  formation_names: Sequence[str] = DEFAULT_FORMATION_NAMES) -> MissionItem | MissionRejection:
    """Validate one wire item and convert it to local NED.

    Parameters
    ----------
    raw : RawMissionItem
        The item as received.
    mission_count : int
        Number of items in the mission being uploaded (DO_JUMP targets must exist).
    limits : MissionLimits
        Vehicle limits.
    home : HomePosition
        NED origin.
    formation_names : sequence of str
        Configured formations, in the index order of the formation-change command.

    Returns
    -------
    MissionItem or MissionRejection
        The typed item, or the MAV_MISSION_RESULT to answer with and why.
    """
    try:
        if raw.mission_type != MissionType.MISSION:
            raise _Reject(MissionResult.UNSUPPORTED,
                          f"mission_type {raw.mission_type}: only flight missions (0) are stored")
        # frame first, as PX4 does: an unknown frame makes every parameter meaningless
        if raw.frame not in _SUPPORTED_FRAMES:
            raise _Reject(MissionResult.UNSUPPORTED_FRAME,
                          f"frame {raw.frame} is not supported (use GLOBAL, GLOBAL_RELATIVE_ALT, "
                          f"their _INT forms, LOCAL_NED, or MISSION for DO_* items)")
        try:
            command = MavCmd(raw.command)
        except ValueError:
            raise _Reject(MissionResult.UNSUPPORTED, f"command {raw.command} is not supported") from None
        auto = bool(raw.autocontinue)
        if command == MavCmd.NAV_WAYPOINT:
            return _waypoint(raw, home, limits, auto)
        if command == MavCmd.NAV_LOITER_TIME:
            return _loiter_time(raw, home, limits, auto)
        if command == MavCmd.NAV_TAKEOFF:
            return _takeoff(raw, home, limits, auto)
        if command == MavCmd.NAV_LAND:
            return _land(raw, home, limits, auto)
        if command == MavCmd.NAV_RETURN_TO_LAUNCH:
            return ReturnToLaunch(seq=raw.seq, autocontinue=auto)
        if command == MavCmd.DO_CHANGE_SPEED:
            return _change_speed(raw, limits, auto)
        if command == MavCmd.DO_JUMP:
            return _jump(raw, mission_count, auto)
        if command == MavCmd.DO_SET_ACTUATOR:
            return _set_actuators(raw, auto)
        return _change_formation(raw, formation_names, auto)  # MavCmd.USER_1
    except _Reject as r:
        return MissionRejection(r.result, raw.seq, r.reason)


def validate_mission(raw_items: Sequence[RawMissionItem], limits: MissionLimits, home: HomePosition,
                     formation_names: Sequence[str] = DEFAULT_FORMATION_NAMES) -> Mission | MissionRejection:
    """Validate a whole uploaded mission.

    Parameters
    ----------
    raw_items : sequence of RawMissionItem
        Items in upload order; ``raw_items[i].seq`` must be ``i``.
    limits : MissionLimits
        Vehicle limits (``max_items`` included).
    home : HomePosition
        NED origin.
    formation_names : sequence of str
        Configured formations, in index order.

    Returns
    -------
    Mission or MissionRejection
        The accepted mission, or the first problem found (item order).
    """
    if len(raw_items) > limits.max_items:
        return MissionRejection(MissionResult.NO_SPACE, None,
                                f"{len(raw_items)} items exceed max_items={limits.max_items}")
    items: list[MissionItem] = []
    for i, raw in enumerate(raw_items):
        if raw.seq != i:
            return MissionRejection(MissionResult.INVALID_SEQUENCE, raw.seq,
                                    f"item at position {i} has seq {raw.seq}")
        item = validate_item(raw, mission_count=len(raw_items), limits=limits, home=home,
                             formation_names=formation_names)
        if isinstance(item, MissionRejection):
            return item
        items.append(item)
    return Mission(items=tuple(items), raw_items=tuple(raw_items), home=home)
