"""``foldquad-gcs``: a small ground station on pymavlink — the script a user would write, done well.

It talks to the vehicle (``foldquad-fc``, or any PX4-style autopilot) over its ground-station
link with nothing but standard MAVLink (common dialect, MAVLink 2), so it also shows what
QGroundControl, MAVProxy and MAVSDK do.

Subcommands
-----------
``upload FILE`` / ``download FILE`` / ``clear``
    Mission transfer (QGC WPL 110 ``.txt``/``.waypoints`` or QGroundControl ``.plan``).
``fly FILE``
    Upload, arm, start (AUTO.MISSION) and follow the mission until the last item is
    reached and the vehicle has landed (or holds); what ``foldquad run`` does.
``formation X|H|Y|T [--time-limit S]``
    MAV_CMD_USER_1 (31010); follows COMMAND_ACK IN_PROGRESS progress to ACCEPTED/FAILED.
``arms A1 A2 A3 A4``
    MAV_CMD_DO_SET_ACTUATOR (187), arm angles in degrees (0 = sideways … 90 = along the body).
``arm [--force]``, ``disarm``, ``takeoff [--alt M]``, ``start``, ``hold``, ``land``, ``rtl``
``param get NAME`` / ``param set NAME VALUE`` / ``param list``
``monitor [--once]``
    Mode, armed, position, formation, arm angles, motor thrusts, mission item.

Every vehicle answer is printed in words with its MAV_RESULT / MAV_MISSION_RESULT name.

Exit codes
----------
0 (:data:`EXIT_OK`) success; 1 (:data:`EXIT_REJECTED`) the vehicle answered but refused
or failed (a MAV_RESULT or MAV_MISSION_RESULT other than ACCEPTED, a parameter it did
not take, a mission that ended without reaching its last item); 2 (:data:`EXIT_USAGE`)
bad command line or mission file; 3 (:data:`EXIT_NO_ANSWER`) no heartbeat or no answer
after all retries; 4 (:data:`EXIT_LINK`) the connection could not be opened (port busy).

Timing
------
Every timeout here is **wall-clock** time (a person or a script on this side lives in
wall time; the vehicle's mission protocol counts wall time too). Defaults follow the
MAVLink services: a command is resent (``confirmation`` + 1) after 1 s without an ACK, up
to 3 retries; mission transfer waits 1.5 s for the vehicle before repeating its last
message, up to 5 retries; a download re-requests an item after 0.5 s.

Only this module (the ground-station edge) imports pymavlink; ``MAVLINK20=1`` is set
before the import so that the very first packet is MAVLink 2.
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

# pymavlink reads MAVLINK20 at import time: without it the first packets are MAVLink 1.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from foldquad.config import ConfigError  # noqa: E402
from firmware_model.mavlink.mission_protocol import item_int_message, raw_item_from_message  # noqa: E402
from firmware_model.mission_items import (  # noqa: E402
    DEFAULT_FORMATION_NAMES,
    MavCmd,
    MissionResult,
    RawMissionItem,
)

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_USAGE = 2
EXIT_NO_ANSWER = 3
EXIT_LINK = 4

#: Default connection: the port a PX4-style vehicle sends ground-station traffic to.
DEFAULT_URL = "udpin:127.0.0.1:14550"
#: MAV_CMD_USER_1: the vehicle's formation-change command (param1 index, param2 time limit s).
MAV_CMD_FORMATION = 31010
#: COMPONENT_ARM_DISARM param2 magic value that skips the pre-arm checks.
FORCE_ARM_MAGIC = 21196.0
#: HOME_POSITION message id (for MAV_CMD_REQUEST_MESSAGE).
MSG_ID_HOME_POSITION = 242
MSG_ID_AUTOPILOT_VERSION = 148

# PX4 custom modes (px4_custom_mode.h): custom_mode = main << 16 | sub << 24.
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                      8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
PX4_MODE_POSCTL = (3, 0)
PX4_MODE_AUTO_TAKEOFF = (4, 2)
PX4_MODE_AUTO_LOITER = (4, 3)
PX4_MODE_AUTO_MISSION = (4, 4)
PX4_MODE_AUTO_RTL = (4, 5)
PX4_MODE_AUTO_LAND = (4, 6)
PX4_MODE_OFFBOARD = (6, 0)

LANDED_STATES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
MAV_LANDED_STATE_ON_GROUND = 1
MISSION_STATES = {0: "UNKNOWN", 1: "NO_MISSION", 2: "NOT_STARTED", 3: "ACTIVE", 4: "PAUSED", 5: "COMPLETE"}
SEVERITIES = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE",
              6: "INFO", 7: "DEBUG"}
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


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 ``custom_mode`` word: ``main << 16 | sub << 24``."""
    return (int(main_mode) << 16) | (int(sub_mode) << 24)


def px4_mode_name(custom_mode: int) -> str:
    """Human name of a PX4 custom mode, e.g. ``AUTO.MISSION``, ``POSCTL``, ``MODE 0x…``."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main)
    if name is None:
        return f"MODE 0x{int(custom_mode):08x}"
    if main == 4:
        return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
    return name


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


# ======================================================================================
# Telemetry picture
# ======================================================================================
@dataclass
class Telemetry:
    """The latest vehicle state seen on the link (updated by :meth:`observe`).

    Positions NED in m (``LOCAL_POSITION_NED``), thrusts in N and arm angles in rad
    (``ACTUATOR_OUTPUT_STATUS`` actuator[0..3] and [4..7], the layout of the HIL link).
    """

    heartbeats: int = 0
    custom_mode: int | None = None
    base_mode: int = 0
    system_status: int | None = None
    position_ned_m: tuple[float, float, float] | None = None
    velocity_ned_m_s: tuple[float, float, float] | None = None
    relative_alt_m: float | None = None
    motor_thrusts_n: tuple[float, ...] | None = None
    arm_angles_rad: tuple[float, ...] | None = None
    mission_seq: int | None = None
    mission_total: int | None = None
    mission_state: int | None = None
    reached: list[int] = field(default_factory=list)
    landed_state: int | None = None
    home_amsl_m: float | None = None
    home_lat_lon_deg: tuple[float, float] | None = None
    capabilities: int | None = None
    statustexts: list[tuple[int, str]] = field(default_factory=list)
    #: Chunks of multi-part STATUSTEXTs (MAVLink 2 ``id`` != 0) still being received.
    _statustext_parts: dict[int, tuple[int, list[str]]] = field(default_factory=dict)
    #: Vehicle time of the newest time-stamped message (time_boot_ms / time_usec), s. On
    #: this vehicle it is the simulation time, so events can be placed in the run's log.
    vehicle_time_s: float | None = None
    #: Vehicle time at which each MISSION_ITEM_REACHED arrived (the newest stamp seen
    #: before it: a lower bound, late telemetry only makes it earlier), s.
    reached_vehicle_time_s: dict[int, float] = field(default_factory=dict)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return "?" if self.custom_mode is None else px4_mode_name(self.custom_mode)

    def observe(self, msg: Any) -> tuple[int, str] | None:
        """Update from one received message (ignores the ones it does not track).

        Returns a completed STATUSTEXT as ``(severity, text)`` — a long text arrives as
        several 50-character chunks with the same ``id`` and is joined, ending with the
        first chunk shorter than 50 characters — else None.
        """
        t = msg.get_type()
        if t in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            self.vehicle_time_s = msg.time_boot_ms * 1e-3
        elif t == "ACTUATOR_OUTPUT_STATUS" and msg.time_usec:
            self.vehicle_time_s = msg.time_usec * 1e-6
        if t == "HEARTBEAT":
            self.heartbeats += 1
            self.custom_mode = int(msg.custom_mode)
            self.base_mode = int(msg.base_mode)
            self.system_status = int(msg.system_status)
        elif t == "LOCAL_POSITION_NED":
            self.position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
            self.velocity_ned_m_s = (float(msg.vx), float(msg.vy), float(msg.vz))
        elif t == "GLOBAL_POSITION_INT":
            self.relative_alt_m = msg.relative_alt / 1000.0
        elif t == "ACTUATOR_OUTPUT_STATUS":
            a = list(msg.actuator)
            self.motor_thrusts_n = tuple(float(v) for v in a[0:4])
            self.arm_angles_rad = tuple(float(v) for v in a[4:8])
        elif t == "MISSION_CURRENT":
            self.mission_seq = int(msg.seq)
            self.mission_total = int(getattr(msg, "total", 0) or 0)
            self.mission_state = int(getattr(msg, "mission_state", 0) or 0)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(int(msg.seq))
            if self.vehicle_time_s is not None:
                self.reached_vehicle_time_s.setdefault(int(msg.seq), self.vehicle_time_s)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif t == "HOME_POSITION":
            self.home_amsl_m = msg.altitude / 1000.0
            self.home_lat_lon_deg = (msg.latitude / 1e7, msg.longitude / 1e7)
        elif t == "AUTOPILOT_VERSION":
            self.capabilities = int(msg.capabilities)
        elif t == "STATUSTEXT":
            return self._statustext(msg)
        return None

    def _statustext(self, msg: Any) -> tuple[int, str] | None:
        text = str(msg.text).rstrip("\x00")
        sid = int(getattr(msg, "id", 0) or 0)
        if sid == 0:
            done = (int(msg.severity), text)
        else:
            sev, parts = self._statustext_parts.get(sid, (int(msg.severity), []))
            parts.append(text)
            if len(text) >= 50:
                self._statustext_parts[sid] = (sev, parts)
                return None
            self._statustext_parts.pop(sid, None)
            done = (sev, "".join(parts))
        self.statustexts.append(done)
        return done

    def describe(self, formations: dict[str, Sequence[float]]) -> str:
        """One line: mode, armed, landed state, position, formation, arms, thrusts, mission item."""
        parts = [f"mode {self.mode}", "ARMED" if self.armed else "disarmed"]
        if self.landed_state is not None:
            parts.append(LANDED_STATES.get(self.landed_state, str(self.landed_state)).lower().replace("_", " "))
        if self.position_ned_m is not None:
            n, e, d = self.position_ned_m
            parts.append(f"NED ({n:+.2f}, {e:+.2f}, {d:+.2f}) m (alt {-d:.2f} m)")
        else:
            parts.append("NED ?")
        if self.arm_angles_rad is not None:
            form = formation_from_angles(self.arm_angles_rad, formations)
            parts.append(f"formation {form or 'moving/custom'}")
            parts.append("arms " + "/".join(f"{math.degrees(a):.0f}" for a in self.arm_angles_rad) + " deg")
        else:
            parts.append("formation ?")
        if self.motor_thrusts_n is not None:
            parts.append("motors " + "/".join(f"{v:.2f}" for v in self.motor_thrusts_n) + " N")
        if self.mission_seq is not None:
            total = self.mission_total
            tot = "-" if total in (None, 0xFFFF) else str(total)
            state = MISSION_STATES.get(self.mission_state or 0, "?").lower().replace("_", " ")
            parts.append(f"mission item {self.mission_seq}/{tot} ({state})")
        return ", ".join(parts)


# ======================================================================================
# Results
# ======================================================================================
@dataclass(frozen=True)
class CommandResult:
    """Final answer to a command.

    Attributes
    ----------
    command : int
    result : int
        MAV_RESULT of the final COMMAND_ACK.
    progress : int
        Last progress reported with IN_PROGRESS (0..100, 255 unknown).
    attempts : int
        Number of COMMAND_LONGs sent (1 + resends).
    """

    command: int
    result: int
    progress: int
    attempts: int

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return mav_result_name(self.result)


@dataclass(frozen=True)
class ParamValue:
    """A parameter as the vehicle reported it."""

    name: str
    value: float | int
    param_type: int
    index: int
    count: int

    def __str__(self) -> str:
        v = f"{self.value:g}" if isinstance(self.value, float) else str(self.value)
        return f"{self.name} = {v} ({PARAM_TYPE_NAMES.get(self.param_type, self.param_type)})"


@dataclass(frozen=True)
class MissionFlight:
    """What :meth:`VehicleLink.follow_mission` saw.

    Attributes
    ----------
    reached : tuple of int
        MISSION_ITEM_REACHED sequence numbers in order of arrival.
    last_item_reached : bool
    landed : bool
        Ended on the ground (EXTENDED_SYS_STATE ON_GROUND or disarmed after the mission).
    holding : bool
        Ended holding in the air (mission complete, vehicle loitering).
    duration_s : float
        Wall time followed, s.
    final_position_ned_m : tuple or None
    link_lost : bool
        The vehicle went silent (no message for ``LinkTiming.link_lost_s``) before the end.
    """

    reached: tuple[int, ...]
    last_item_reached: bool
    landed: bool
    holding: bool
    duration_s: float
    final_position_ned_m: tuple[float, float, float] | None
    link_lost: bool = False


# ======================================================================================
# The link
# ======================================================================================
@dataclass(frozen=True)
class LinkTiming:
    """Wall-clock timeouts and retries of the ground-station side, s.

    Attributes
    ----------
    heartbeat_timeout_s : float
        Wait for the first vehicle heartbeat.
    command_timeout_s : float
        Resend a command (``confirmation`` + 1) after this long without an ACK.
    command_retries : int
        Resends of a command.
    mission_timeout_s : float
        Mission upload/clear: repeat the last message after this long without an answer.
    mission_item_timeout_s : float
        Mission download: re-request an item after this long.
    mission_retries : int
        Repeats per mission-protocol step.
    progress_stall_s : float
        A long command (IN_PROGRESS) fails if no further ACK arrives for this long
        (added to the command's own time limit).
    param_timeout_s : float
        PARAM_REQUEST_READ / PARAM_SET resend period.
    param_retries : int
    link_lost_s : float
        Following a mission: no message at all for this long = link lost (clients use 3–5 s).
    """

    heartbeat_timeout_s: float = 10.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    mission_timeout_s: float = 1.5
    mission_item_timeout_s: float = 0.5
    mission_retries: int = 5
    progress_stall_s: float = 5.0
    param_timeout_s: float = 1.0
    param_retries: int = 3
    link_lost_s: float = 5.0


class VehicleLink:
    """A ground-station connection to one vehicle (system/component), on pymavlink.

    Holds the connection and the :class:`Telemetry` picture; every wait keeps updating
    the picture and prints STATUSTEXT as it arrives (through ``log``).

    Parameters
    ----------
    url : str
        pymavlink connection URL (``udpin:127.0.0.1:14550``, ``udpout:…``, ``tcp:…``).
    target_system, target_component : int
        The vehicle (PX4 default 1, 1).
    source_system, source_component : int
        This ground station (255, 190 = MAV_COMP_ID_MISSIONPLANNER, as QGroundControl).
    timing : LinkTiming
    log : callable, optional
        ``log(line)`` for progress and status text (default: print to stdout).

    Raises
    ------
    GcsError
        :data:`EXIT_LINK` if the connection cannot be opened.
    """

    def __init__(self, url: str = DEFAULT_URL, *, target_system: int = 1, target_component: int = 1,
                 source_system: int = 255, source_component: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER,
                 timing: LinkTiming = LinkTiming(), log: Callable[[str], None] | None = None) -> None:
        self.url = url
        self.target_system = target_system
        self.target_component = target_component
        self.timing = timing
        self.log = log if log is not None else (lambda line: print(line, flush=True))
        self.telemetry = Telemetry()
        self._confirmation_base = 0
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                   source_component=source_component, dialect="common",
                                                   autoreconnect=False)
        except OSError as exc:
            raise GcsError(f"cannot open {url}: {exc.strerror or exc} (is another ground station "
                           f"already bound to that port? choose another with --url)", EXIT_LINK) from None
        except Exception as exc:  # pymavlink raises plain Exceptions for malformed URLs
            raise GcsError(f"cannot open {url}: {exc}", EXIT_USAGE) from None
        self.mav = self.conn.mav
        self._next_heartbeat_s = 0.0
        #: Vehicle time when :func:`fly_mission` got the arm ACK, s (None before).
        self.armed_vehicle_time_s: float | None = None
        #: Vehicle time when :func:`fly_mission` got the AUTO.MISSION ACK, s (None before).
        self.mission_start_vehicle_time_s: float | None = None

    def send_heartbeat(self) -> None:
        """Send this ground station's HEARTBEAT (MAV_TYPE_GCS), as QGroundControl does at 1 Hz.

        The vehicle's data-link watchdog counts these, and on a ``udpout:`` link the first
        one tells the vehicle where to answer.
        """
        try:
            self.mav.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                                    0, 0, mavlink2.MAV_STATE_ACTIVE))
        except OSError:
            pass  # udpin before the vehicle has spoken: no address to send to yet
        self._next_heartbeat_s = time.monotonic() + 1.0

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "VehicleLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ receiving
    def _from_vehicle(self, msg: Any) -> bool:
        return msg.get_srcSystem() == self.target_system

    def recv(self, timeout_s: float) -> Any | None:
        """Next message from the vehicle within ``timeout_s`` (wall clock), or None.

        Updates :attr:`telemetry`, logs STATUSTEXT and keeps sending this station's
        1 Hz HEARTBEAT.
        """
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            if time.monotonic() >= self._next_heartbeat_s:
                self.send_heartbeat()
            left = deadline - time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(left, 0.1)))
            if msg is not None and msg.get_type() != "BAD_DATA" and self._from_vehicle(msg):
                text = self.telemetry.observe(msg)
                if text is not None:
                    self.log(f"[vehicle] {SEVERITIES.get(text[0], text[0])}: {text[1]}")
                return msg
            if time.monotonic() >= deadline:
                return None

    def wait_for(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any | None:
        """First vehicle message within ``timeout_s`` for which ``predicate(msg)`` holds."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            msg = self.recv(left)
            if msg is not None and predicate(msg):
                return msg

    def wait_heartbeat(self, timeout_s: float | None = None) -> Any:
        """Wait for a HEARTBEAT of the target component.

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` after ``timeout_s`` (default ``timing.heartbeat_timeout_s``).
        """
        t = self.timing.heartbeat_timeout_s if timeout_s is None else timeout_s
        hb = self.wait_for(lambda m: m.get_type() == "HEARTBEAT"
                           and m.get_srcComponent() == self.target_component, t)
        if hb is None:
            raise GcsError(f"no heartbeat from system {self.target_system} component "
                           f"{self.target_component} on {self.url} within {t:g} s (is the vehicle "
                           f"running and sending to this port?)", EXIT_NO_ANSWER)
        return hb

    # ------------------------------------------------------------------ commands
    def command(self, command: int, params: Sequence[float] = (), *, final_timeout_s: float | None = None,
                on_progress: Callable[[int], None] | None = None) -> CommandResult:
        """Send COMMAND_LONG and wait for its final COMMAND_ACK.

        Without any ACK the command is resent after ``timing.command_timeout_s`` with
        ``confirmation`` + 1, up to ``timing.command_retries`` times. An IN_PROGRESS ACK
        stops the resends; further ACKs are awaited until one that is not IN_PROGRESS,
        failing after ``final_timeout_s`` (default ``timing.progress_stall_s``) without news.

        Parameters
        ----------
        command : int
            MAV_CMD.
        params : sequence of float
            param1..param7 (missing ones are 0).
        final_timeout_s : float, optional
            Longest silence tolerated once the command is IN_PROGRESS, s.
        on_progress : callable, optional
            Called with each new progress value (0..100, 255 unknown).

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` when no ACK came (or a long command went silent).
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        stall = self.timing.progress_stall_s if final_timeout_s is None else final_timeout_s
        attempts, progress, in_progress = 0, 0, False

        def is_ack(m: Any) -> bool:
            return m.get_type() == "COMMAND_ACK" and int(m.command) == int(command) and \
                int(getattr(m, "target_system", 0) or 0) in (0, self.mav.srcSystem)

        while True:
            if not in_progress:
                if attempts > self.timing.command_retries:
                    raise GcsError(f"{command_name(command)}: no COMMAND_ACK after {attempts} attempts "
                                   f"({self.timing.command_timeout_s:g} s each)", EXIT_NO_ANSWER)
                self.mav.send(self.mav.command_long_encode(self.target_system, self.target_component,
                                                           int(command), attempts, *p))
                attempts += 1
            ack = self.wait_for(is_ack, stall if in_progress else self.timing.command_timeout_s)
            if ack is None:
                if in_progress:
                    raise GcsError(f"{command_name(command)}: IN_PROGRESS at {progress} % and then no "
                                   f"COMMAND_ACK for {stall:g} s", EXIT_NO_ANSWER)
                continue
            if int(ack.result) == mavlink2.MAV_RESULT_IN_PROGRESS:
                new = int(getattr(ack, "progress", 255))
                if not in_progress or new != progress:
                    progress = new
                    if on_progress is not None:
                        on_progress(progress)
                in_progress = True
                continue
            return CommandResult(int(command), int(ack.result),
                                 int(getattr(ack, "progress", 0) or 0) if in_progress else progress, attempts)

    def set_mode(self, main_mode: int, sub_mode: int = 0) -> CommandResult:
        """MAV_CMD_DO_SET_MODE with a PX4 custom mode (how QGroundControl and MAVSDK switch)."""
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE,
                            [mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main_mode, sub_mode])

    def request_message(self, message_id: int, msg_type: str, timeout_s: float = 1.0) -> Any | None:
        """MAV_CMD_REQUEST_MESSAGE and wait for the message (None if it does not come)."""
        try:
            res = self.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, [message_id])
        except GcsError:
            return None
        if not res.accepted:
            return None
        return self.wait_for(lambda m: m.get_type() == msg_type, timeout_s)

    def set_message_interval(self, message_id: int, rate_hz: float) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL (param2 = interval in µs)."""
        return self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, [message_id, 1e6 / rate_hz])

    def request_message_nowait(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE without waiting for the ACK (the message updates telemetry)."""
        self.mav.send(self.mav.command_long_encode(self.target_system, self.target_component,
                                                   mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, float(message_id),
                                                   0, 0, 0, 0, 0, 0))

    def home_amsl_m(self) -> float | None:
        """Home altitude AMSL, m, from HOME_POSITION (requested if not seen yet)."""
        if self.telemetry.home_amsl_m is None:
            self.request_message(MSG_ID_HOME_POSITION, "HOME_POSITION")
        return self.telemetry.home_amsl_m

    def wait_mode(self, main_mode: int, sub_mode: int, timeout_s: float = 3.0) -> bool:
        """Wait until a heartbeat reports the given PX4 mode."""
        want = px4_custom_mode(main_mode, sub_mode)
        if self.telemetry.custom_mode == want:
            return True
        return self.wait_for(lambda m: m.get_type() == "HEARTBEAT" and int(m.custom_mode) == want,
                             timeout_s) is not None

    def wait_armed(self, armed: bool, timeout_s: float = 3.0) -> bool:
        """Wait until a heartbeat reports the armed bit ``armed``."""
        flag = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if self.telemetry.heartbeats and self.telemetry.armed == armed:
            return True
        return self.wait_for(lambda m: m.get_type() == "HEARTBEAT" and bool(m.base_mode & flag) == armed,
                             timeout_s) is not None

    # ------------------------------------------------------------------ missions
    def _mission_ack_from_vehicle(self, m: Any, mission_type: int) -> bool:
        return m.get_type() == "MISSION_ACK" and int(getattr(m, "mission_type", 0) or 0) == mission_type

    def upload_mission(self, items: Sequence[RawMissionItem], *, mission_type: int = 0,
                       on_item: Callable[[int, int], None] | None = None) -> int:
        """Upload a mission (MISSION_COUNT → MISSION_REQUEST_INT … → MISSION_ACK).

        The vehicle drives the transfer; on ``timing.mission_timeout_s`` of silence the
        last message (COUNT or the last item sent) is repeated, up to
        ``timing.mission_retries`` times, then the upload is cancelled (MISSION_ACK
        OPERATION_CANCELLED) so that the vehicle keeps its previous mission.

        Returns
        -------
        int
            MAV_MISSION_RESULT of the vehicle's MISSION_ACK (0 = accepted).

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` if the vehicle went silent.
        """
        n = len(items)
        for i, it in enumerate(items):
            if it.seq != i:
                raise GcsError(f"mission item {i} has seq {it.seq}", EXIT_USAGE)
        ts, tc = self.target_system, self.target_component
        last_sent = self.mav.mission_count_encode(ts, tc, n, mission_type)
        self.mav.send(last_sent)
        retries = 0

        def relevant(m: Any) -> bool:
            t = m.get_type()
            if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                return int(getattr(m, "mission_type", 0) or 0) == mission_type
            return self._mission_ack_from_vehicle(m, mission_type)

        while True:
            msg = self.wait_for(relevant, self.timing.mission_timeout_s)
            if msg is None:
                retries += 1
                if retries > self.timing.mission_retries:
                    self.mav.send(self.mav.mission_ack_encode(ts, tc, MissionResult.OPERATION_CANCELLED,
                                                              mission_type))
                    raise GcsError(f"mission upload: the vehicle stopped answering ({retries} x "
                                   f"{self.timing.mission_timeout_s:g} s); upload cancelled", EXIT_NO_ANSWER)
                self.mav.send(last_sent)
                continue
            retries = 0
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            seq = int(msg.seq)
            if not 0 <= seq < n:
                self.mav.send(self.mav.mission_ack_encode(ts, tc, MissionResult.INVALID_SEQUENCE, mission_type))
                raise GcsError(f"mission upload: the vehicle asked for item {seq} of {n}", EXIT_REJECTED)
            last_sent = item_int_message(self.mav, items[seq], ts, tc)
            self.mav.send(last_sent)
            if on_item is not None:
                on_item(seq, n)

    def download_mission(self, *, mission_type: int = 0) -> list[RawMissionItem]:
        """Download the vehicle's mission (REQUEST_LIST → COUNT, REQUEST_INT(seq) → ITEM…, ACK).

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` if COUNT or an item does not come after all retries,
            :data:`EXIT_REJECTED` if the vehicle answers with an error MISSION_ACK.
        """
        ts, tc = self.target_system, self.target_component

        def count_or_ack(m: Any) -> bool:
            return (m.get_type() == "MISSION_COUNT" and int(getattr(m, "mission_type", 0) or 0) == mission_type) \
                or self._mission_ack_from_vehicle(m, mission_type)

        msg = None
        for _ in range(self.timing.mission_retries + 1):
            self.mav.send(self.mav.mission_request_list_encode(ts, tc, mission_type))
            msg = self.wait_for(count_or_ack, self.timing.mission_timeout_s)
            if msg is not None:
                break
        if msg is None:
            raise GcsError("mission download: no MISSION_COUNT from the vehicle", EXIT_NO_ANSWER)
        if msg.get_type() == "MISSION_ACK":
            raise GcsError(f"mission download: {mission_result_name(msg.type)}", EXIT_REJECTED)
        count = int(msg.count)
        items: list[RawMissionItem] = []
        for seq in range(count):
            item = None
            for _ in range(self.timing.mission_retries + 1):
                self.mav.send(self.mav.mission_request_int_encode(ts, tc, seq, mission_type))
                item = self.wait_for(lambda m: m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM")
                                     and int(m.seq) == seq, self.timing.mission_item_timeout_s)
                if item is not None:
                    break
            if item is None:
                self.mav.send(self.mav.mission_ack_encode(ts, tc, MissionResult.OPERATION_CANCELLED, mission_type))
                raise GcsError(f"mission download: item {seq} of {count} did not come", EXIT_NO_ANSWER)
            items.append(raw_item_from_message(item))
        self.mav.send(self.mav.mission_ack_encode(ts, tc, MissionResult.ACCEPTED, mission_type))
        return items

    def clear_mission(self, *, mission_type: int = 0) -> int:
        """MISSION_CLEAR_ALL; returns the MAV_MISSION_RESULT of the vehicle's ACK.

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` without an ACK after all retries.
        """
        ts, tc = self.target_system, self.target_component
        for _ in range(self.timing.mission_retries + 1):
            self.mav.send(self.mav.mission_clear_all_encode(ts, tc, mission_type))
            ack = self.wait_for(lambda m: self._mission_ack_from_vehicle(m, mission_type),
                                self.timing.mission_timeout_s)
            if ack is not None:
                return int(ack.type)
        raise GcsError("mission clear: no MISSION_ACK from the vehicle", EXIT_NO_ANSWER)

    def follow_mission(self, last_seq: int, *, timeout_s: float, end_on_hold: bool = True,
                       on_event: Callable[[str], None] | None = None,
                       stop: Callable[[], bool] | None = None) -> MissionFlight:
        """Follow a running mission until item ``last_seq`` is reached and the vehicle is
        on the ground (or holding, with ``end_on_hold``).

        "Reached" is MISSION_ITEM_REACHED(last_seq), or MISSION_CURRENT in state COMPLETE.
        "On the ground" is EXTENDED_SYS_STATE ON_GROUND or the vehicle disarmed; "holding"
        is the heartbeat in AUTO.LOITER or POSCTL after the last item.

        Parameters
        ----------
        last_seq : int
            Sequence number of the last item.
        timeout_s : float
            Wall-clock limit, s.
        on_event : callable, optional
            Called with a line for each item reached and each mode change.
        stop : callable, optional
            Polled about every 0.2 s; True ends the wait early (e.g. the vehicle process ended).
        """
        tel = self.telemetry
        t0 = time.monotonic()
        start_reached = len(tel.reached)
        last_mode = tel.mode
        last_seen_seq = tel.mission_seq
        say = on_event if on_event is not None else self.log
        hold_modes = {px4_custom_mode(*PX4_MODE_AUTO_LOITER), px4_custom_mode(*PX4_MODE_POSCTL)}
        done = False
        last_msg_s = time.monotonic()
        next_request_s = 0.0
        while time.monotonic() - t0 < timeout_s and not (stop is not None and stop()):
            now = time.monotonic()
            if done and now >= next_request_s:
                # Streams are paced on wall time; on a faster-than-real-time vehicle the end
                # state (landed, mode, position) is asked for instead of waited for.
                self.request_message_nowait(mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
                self.request_message_nowait(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
                self.request_message_nowait(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
                next_request_s = now + 0.5
            msg = self.recv(0.2)
            if msg is None:
                if time.monotonic() - last_msg_s > self.timing.link_lost_s:
                    say(f"link lost: nothing from the vehicle for {self.timing.link_lost_s:g} s")
                    return MissionFlight(tuple(tel.reached[start_reached:]), done, False, False,
                                         time.monotonic() - t0, tel.position_ned_m, link_lost=True)
                continue
            last_msg_s = time.monotonic()
            t = msg.get_type()
            if t == "MISSION_ITEM_REACHED":
                say(f"item {int(msg.seq)} reached" + (f" at NED ({tel.position_ned_m[0]:+.2f}, "
                                                       f"{tel.position_ned_m[1]:+.2f}, {tel.position_ned_m[2]:+.2f}) m"
                                                       if tel.position_ned_m else ""))
                if int(msg.seq) == last_seq:
                    done = True
            elif t == "MISSION_CURRENT":
                if tel.mission_seq != last_seen_seq:
                    last_seen_seq = tel.mission_seq
                    say(f"current item {tel.mission_seq}")
                if tel.mission_state == 5 and tel.mission_seq == last_seq:  # MISSION_STATE_COMPLETE
                    done = True
            elif t == "HEARTBEAT" and tel.mode != last_mode:
                say(f"mode {last_mode} -> {tel.mode}")
                last_mode = tel.mode
            if done:
                landed = tel.landed_state == MAV_LANDED_STATE_ON_GROUND or (tel.heartbeats > 0 and not tel.armed)
                holding = tel.custom_mode in hold_modes and tel.landed_state != MAV_LANDED_STATE_ON_GROUND
                if landed or (end_on_hold and holding):
                    return MissionFlight(tuple(tel.reached[start_reached:]), True, landed, holding and not landed,
                                         time.monotonic() - t0, tel.position_ned_m)
        reached = tuple(tel.reached[start_reached:])
        return MissionFlight(reached, done, False, False, time.monotonic() - t0, tel.position_ned_m)

    # ------------------------------------------------------------------ parameters
    def _param_bytewise(self) -> bool:
        if self.telemetry.capabilities is None:
            self.request_message(MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION")
        caps = self.telemetry.capabilities or 0
        return bool(caps & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)

    def _param_from_msg(self, m: Any, bytewise: bool) -> ParamValue:
        return ParamValue(str(m.param_id), decode_param_value(m.param_value, m.param_type, bytewise=bytewise),
                          int(m.param_type), int(m.param_index), int(m.param_count))

    @staticmethod
    def _param_id(name: str) -> bytes:
        b = name.encode("ascii", "strict")
        if not 1 <= len(b) <= 16:
            raise GcsError(f"parameter name {name!r}: 1 to 16 ASCII characters", EXIT_USAGE)
        return b

    def param_get(self, name: str) -> ParamValue:
        """PARAM_REQUEST_READ by name; returns the PARAM_VALUE answer.

        Raises
        ------
        GcsError
            :data:`EXIT_REJECTED` if the vehicle never answers for that name (PX4 stays
            silent for unknown names), after all retries.
        """
        pid = self._param_id(name)
        bytewise = self._param_bytewise()
        for _ in range(self.timing.param_retries + 1):
            self.mav.send(self.mav.param_request_read_encode(self.target_system, self.target_component, pid, -1))
            m = self.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and str(m.param_id) == name,
                              self.timing.param_timeout_s)
            if m is not None:
                return self._param_from_msg(m, bytewise)
        raise GcsError(f"parameter {name}: no PARAM_VALUE after {self.timing.param_retries + 1} requests "
                       f"(unknown to the vehicle?)", EXIT_REJECTED)

    def param_set(self, name: str, value: float) -> tuple[ParamValue, ParamValue]:
        """PARAM_SET with the parameter's own type; returns (before, after) as echoed.

        Raises
        ------
        GcsError
            :data:`EXIT_REJECTED` when the echoed value differs from the one sent (the
            vehicle refused it and echoed the old value), or the name is unknown;
            :data:`EXIT_NO_ANSWER` without an echo.
        """
        before = self.param_get(name)
        bytewise = self._param_bytewise()
        if before.param_type in _PARAM_INT_TYPES:
            if float(value) != math.floor(float(value)):
                raise GcsError(f"parameter {name} is {PARAM_TYPE_NAMES[before.param_type]}: {value!r} is "
                               f"not an integer", EXIT_USAGE)
            want: float | int = int(value)
        else:
            want = _f32(value)
        raw = encode_param_value(want, before.param_type, bytewise=bytewise)
        for _ in range(self.timing.param_retries + 1):
            self.mav.send(self.mav.param_set_encode(self.target_system, self.target_component,
                                                    self._param_id(name), raw, before.param_type))
            m = self.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and str(m.param_id) == name,
                              self.timing.param_timeout_s)
            if m is None:
                continue
            after = self._param_from_msg(m, bytewise)
            same = after.value == want or (isinstance(want, float) and math.isnan(want)
                                           and isinstance(after.value, float) and math.isnan(after.value))
            if not same:
                raise GcsError(f"parameter {name}: the vehicle refused {value!r} and kept {after.value!r}",
                               EXIT_REJECTED)
            return before, after
        raise GcsError(f"parameter {name}: no PARAM_VALUE echo after PARAM_SET", EXIT_NO_ANSWER)

    def param_list(self) -> list[ParamValue]:
        """PARAM_REQUEST_LIST; missing indices are re-requested one by one.

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` if nothing comes, or some indices never arrive.
        """
        bytewise = self._param_bytewise()
        got: dict[int, ParamValue] = {}
        count: int | None = None
        self.mav.send(self.mav.param_request_list_encode(self.target_system, self.target_component))
        rounds = 0
        while True:
            m = self.wait_for(lambda m: m.get_type() == "PARAM_VALUE", self.timing.param_timeout_s)
            if m is not None:
                p = self._param_from_msg(m, bytewise)
                count = p.count
                if 0 <= p.index < count:
                    got[p.index] = p
                if len(got) == count:
                    break
                continue
            rounds += 1
            if count is None:
                if rounds > self.timing.param_retries:
                    raise GcsError("parameter list: no PARAM_VALUE from the vehicle", EXIT_NO_ANSWER)
                self.mav.send(self.mav.param_request_list_encode(self.target_system, self.target_component))
                continue
            missing = [i for i in range(count) if i not in got]
            if rounds > self.timing.param_retries:
                raise GcsError(f"parameter list: {len(missing)} of {count} parameters never arrived "
                               f"(indices {missing[:10]})", EXIT_NO_ANSWER)
            for i in missing:
                self.mav.send(self.mav.param_request_read_encode(self.target_system, self.target_component,
                                                                 b"", i))
        return [got[i] for i in sorted(got)]


# ======================================================================================
# Command-line tool
# ======================================================================================
def _formations_rad() -> tuple[tuple[str, ...], dict[str, tuple[float, ...]]]:
    """Formation names (index order of the formation command) and arm angles from the airframe."""
    from foldquad.airframe import load_airframe
    try:
        af = load_airframe()
    except ConfigError:
        return DEFAULT_FORMATION_NAMES, {}
    return af.formation_names, {n: tuple(af.formation(n).arm_angles_rad) for n in af.formation_names}


def _print_command(label: str, res: CommandResult, out: TextIO) -> int:
    extra = f" after {res.attempts} attempts" if res.attempts > 1 else ""
    print(f"{label}: {res.result_name}{extra}", file=out)
    return EXIT_OK if res.accepted else EXIT_REJECTED


def _mode_command(link: VehicleLink, label: str, mode: tuple[int, int], out: TextIO) -> int:
    res = link.set_mode(*mode)
    code = _print_command(label, res, out)
    if res.accepted:
        name = px4_mode_name(px4_custom_mode(*mode))
        if link.wait_mode(*mode):
            print(f"  mode now {name}", file=out)
        else:
            print(f"  warning: accepted, but the heartbeat still says {link.telemetry.mode}", file=out)
    return code


def _read_mission(path: str) -> list[RawMissionItem]:
    from foldquad.mission_files import read_mission_file
    return list(read_mission_file(path).items)


def _do_upload(link: VehicleLink, path: str, out: TextIO) -> int:
    items = _read_mission(path)
    res = link.upload_mission(items)
    print(f"upload {path}: {len(items)} items: {mission_result_name(res)}", file=out)
    return EXIT_OK if res == MissionResult.ACCEPTED else EXIT_REJECTED


def _do_download(link: VehicleLink, path: str, out: TextIO) -> int:
    from foldquad.mission_files import load_mission_settings, write_mission_file
    from firmware_model.geo import HomePosition
    items = link.download_mission()
    home = None
    if Path(path).suffix == ".plan":
        link.home_amsl_m()
        tel = link.telemetry
        if tel.home_lat_lon_deg is not None and tel.home_amsl_m is not None:
            home = HomePosition(tel.home_lat_lon_deg[0], tel.home_lat_lon_deg[1], tel.home_amsl_m)
        else:
            home = load_mission_settings().home
            print("  note: no HOME_POSITION from the vehicle; plannedHomePosition taken from "
                  "configs/missions/settings.yaml", file=out)
    write_mission_file(path, items, home)
    print(f"download: {len(items)} items written to {path}", file=out)
    return EXIT_OK


def _do_formation(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    names, _ = _formations_rad()
    try:
        idx = formation_index(args.name, names)
    except ValueError as exc:
        raise GcsError(str(exc), EXIT_USAGE) from None
    label = f"formation {names[idx]}"
    limit = float(args.time_limit)
    shown: list[int] = []

    def progress(p: int) -> None:
        shown.append(p)
        print(f"{label}: MAV_RESULT_IN_PROGRESS " + ("(progress unknown)" if p == 255 else f"{p} %"),
              file=out, flush=True)

    res = link.command(MAV_CMD_FORMATION, [idx, limit],
                       final_timeout_s=(limit if limit > 0 else 0.0) + link.timing.progress_stall_s,
                       on_progress=progress)
    return _print_command(label, res, out)


def _do_fly(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    items = _read_mission(args.file)
    if not items:
        raise GcsError(f"{args.file}: the mission is empty", EXIT_USAGE)
    flight = fly_mission(link, items, timeout_s=args.timeout, force_arm=args.force,
                         log=lambda s: print(s, file=out, flush=True))
    return EXIT_OK if flight.last_item_reached and (flight.landed or flight.holding) else EXIT_REJECTED


def fly_mission(link: VehicleLink, items: Sequence[RawMissionItem], *, timeout_s: float,
                force_arm: bool = False, log: Callable[[str], None] = print,
                stop: Callable[[], bool] | None = None) -> MissionFlight:
    """Upload ``items``, arm, switch to AUTO.MISSION and follow the mission to its end.

    ``link.telemetry.vehicle_time_s`` when the arm ACK arrived is kept in
    ``link.armed_vehicle_time_s`` (a lower bound of the vehicle time of arming).

    Raises
    ------
    GcsError
        :data:`EXIT_REJECTED` for a refused upload, arm or mode change,
        :data:`EXIT_NO_ANSWER` for a silent vehicle.
    """
    res = link.upload_mission(items)
    log(f"upload: {len(items)} items: {mission_result_name(res)}")
    if res != MissionResult.ACCEPTED:
        raise GcsError(f"mission upload refused: {mission_result_name(res)}", EXIT_REJECTED)
    arm = link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, FORCE_ARM_MAGIC if force_arm else 0.0])
    link.armed_vehicle_time_s = link.telemetry.vehicle_time_s
    vt = link.armed_vehicle_time_s
    log(f"arm: {arm.result_name}" + (f" (vehicle time {vt:.2f} s)" if vt is not None else ""))
    if not arm.accepted:
        raise GcsError(f"arming refused: {arm.result_name}", EXIT_REJECTED)
    mode = link.set_mode(*PX4_MODE_AUTO_MISSION)
    link.mission_start_vehicle_time_s = link.telemetry.vehicle_time_s
    log(f"mode AUTO.MISSION: {mode.result_name}")
    if not mode.accepted:
        raise GcsError(f"mission start refused: {mode.result_name}", EXIT_REJECTED)
    flight = link.follow_mission(len(items) - 1, timeout_s=timeout_s, on_event=log, stop=stop)
    end = ("landed" if flight.landed else "holding" if flight.holding
           else "link lost" if flight.link_lost else "still flying")
    pos = flight.final_position_ned_m
    where = f" at NED ({pos[0]:+.2f}, {pos[1]:+.2f}, {pos[2]:+.2f}) m" if pos else ""
    if flight.last_item_reached and (flight.landed or flight.holding):
        log(f"mission complete: {len(flight.reached)} items reached, {end}{where}, {flight.duration_s:.1f} s")
    else:
        log(f"mission NOT complete after {flight.duration_s:.1f} s: items reached {list(flight.reached)}, "
            f"last item {'reached' if flight.last_item_reached else 'not reached'}, {end}{where}")
    return flight


def _do_monitor(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    _, formations = _formations_rad()
    tel = link.telemetry
    if args.once:
        # one complete picture: wait (bounded) for position and actuator status after the heartbeat
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline and (tel.position_ned_m is None or tel.arm_angles_rad is None
                                               or tel.mission_seq is None or tel.landed_state is None):
            link.recv(deadline - time.monotonic())
        print(tel.describe(formations), file=out, flush=True)
        return EXIT_OK
    end = None if args.duration is None else time.monotonic() + args.duration
    next_line = time.monotonic()
    try:
        while end is None or time.monotonic() < end:
            link.recv(0.1)
            if time.monotonic() >= next_line:
                print(tel.describe(formations), file=out, flush=True)
                next_line += args.period
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="foldquad-gcs",
        description="Ground-station commands for the foldquad vehicle (any PX4-style MAVLink vehicle).",
        epilog="exit codes: 0 ok, 1 the vehicle refused or failed, 2 usage or file error, "
               "3 no answer (heartbeat/ACK timeout after retries), 4 connection could not be opened")
    p.add_argument("--url", default=DEFAULT_URL,
                   help=f"pymavlink connection URL (default {DEFAULT_URL}: where the vehicle sends "
                        f"ground-station traffic; udpin:127.0.0.1:14540 is the API port)")
    p.add_argument("--target-system", type=int, default=1)
    p.add_argument("--target-component", type=int, default=1)
    p.add_argument("--source-system", type=int, default=255)
    p.add_argument("--heartbeat-timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the vehicle's heartbeat, s (default 10)")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    s = sub.add_parser("upload", help="upload a mission file (.txt/.waypoints WPL 110 or .plan)")
    s.add_argument("file")
    s = sub.add_parser("download", help="download the mission into a file (.plan or WPL)")
    s.add_argument("file")
    sub.add_parser("clear", help="clear the vehicle's mission")
    s = sub.add_parser("fly", help="upload, arm, start and follow a mission to the end")
    s.add_argument("file")
    s.add_argument("--timeout", type=float, default=600.0, metavar="S", help="wall-clock limit, s")
    s.add_argument("--force", action="store_true", help="force arming (skip pre-arm checks)")
    s = sub.add_parser("formation", help="change formation (MAV_CMD_USER_1)")
    s.add_argument("name", help="X, H, Y, T (the airframe's formation names) or an index")
    s.add_argument("--time-limit", type=float, default=0.0, metavar="S",
                   help="transition time limit, s (0 = servo default)")
    s = sub.add_parser("arms", help="set the four arm angles, deg (MAV_CMD_DO_SET_ACTUATOR)")
    s.add_argument("angles", nargs=4, type=float, metavar="A", help="arm 1..4 angle, 0 (sideways) .. 90 deg")
    s = sub.add_parser("arm", help="arm the motors")
    s.add_argument("--force", action="store_true", help="skip the pre-arm checks (param2 21196)")
    sub.add_parser("disarm", help="disarm the motors")
    s = sub.add_parser("takeoff", help="take off (MAV_CMD_NAV_TAKEOFF)")
    s.add_argument("--alt", type=float, default=2.0, metavar="M", help="altitude above home, m (default 2)")
    sub.add_parser("start", help="start the mission (mode AUTO.MISSION)")
    sub.add_parser("hold", help="hold position (mode AUTO.LOITER)")
    sub.add_parser("land", help="land here (MAV_CMD_NAV_LAND)")
    sub.add_parser("rtl", help="return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH)")
    s = sub.add_parser("param", help="parameters: get NAME, set NAME VALUE, list")
    ps = s.add_subparsers(dest="param_cmd", required=True, metavar="ACTION")
    g = ps.add_parser("get")
    g.add_argument("name")
    g = ps.add_parser("set")
    g.add_argument("name")
    g.add_argument("value", type=float)
    ps.add_parser("list")
    s = sub.add_parser("monitor", help="live vehicle state (Ctrl-C to stop)")
    s.add_argument("--once", action="store_true", help="print one complete line and exit")
    s.add_argument("--wait", type=float, default=3.0, metavar="S",
                   help="with --once: wait at most this long for position/actuator/mission telemetry")
    s.add_argument("--period", type=float, default=1.0, metavar="S", help="seconds between lines")
    s.add_argument("--duration", type=float, metavar="S", help="stop after this long")
    return p


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Execute one parsed command; returns the exit code (raises :class:`GcsError`).

    ``out`` defaults to the current ``sys.stdout`` (looked up at call time).
    """
    out = sys.stdout if out is None else out
    timing = LinkTiming(heartbeat_timeout_s=args.heartbeat_timeout)
    with VehicleLink(args.url, target_system=args.target_system, target_component=args.target_component,
                     source_system=args.source_system, timing=timing,
                     log=lambda line: print(line, file=out, flush=True)) as link:
        link.wait_heartbeat()
        code = _dispatch(link, args, out)
        if code == EXIT_REJECTED:
            # the vehicle says why in a STATUSTEXT that may follow the ACK: show it
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                link.recv(end - time.monotonic())
        return code


def _dispatch(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    """Run the subcommand ``args.cmd`` on a connected link; returns the exit code."""
    c = args.cmd
    if c == "upload":
        return _do_upload(link, args.file, out)
    if c == "download":
        return _do_download(link, args.file, out)
    if c == "clear":
        res = link.clear_mission()
        print(f"clear: {mission_result_name(res)}", file=out)
        return EXIT_OK if res == MissionResult.ACCEPTED else EXIT_REJECTED
    if c == "fly":
        return _do_fly(link, args, out)
    if c == "formation":
        return _do_formation(link, args, out)
    if c == "arms":
        try:
            norm = [arm_angle_to_normalised(a) for a in args.angles]
        except ValueError as exc:
            raise GcsError(str(exc), EXIT_USAGE) from None
        # param5/6 (actuators 5, 6) NaN = leave them; param7 = actuator set index 0
        res = link.command(mavlink2.MAV_CMD_DO_SET_ACTUATOR, [*norm, math.nan, math.nan, 0.0])
        label = "arms " + "/".join(f"{a:g}" for a in args.angles) + " deg"
        return _print_command(label, res, out)
    if c == "arm":
        res = link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                           [1.0, FORCE_ARM_MAGIC if args.force else 0.0])
        code = _print_command("arm" + (" (forced)" if args.force else ""), res, out)
        if res.accepted and not link.wait_armed(True):
            print("  warning: accepted, but the heartbeat does not show the vehicle armed", file=out)
        return code
    if c == "disarm":
        res = link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0])
        return _print_command("disarm", res, out)
    if c == "takeoff":
        if not (math.isfinite(args.alt) and args.alt > 0.0):
            raise GcsError(f"takeoff altitude {args.alt!r} m must be > 0", EXIT_USAGE)
        home = link.home_amsl_m()
        if home is None:
            raise GcsError("takeoff: the vehicle sent no HOME_POSITION, so the AMSL altitude that "
                           "MAV_CMD_NAV_TAKEOFF carries cannot be computed", EXIT_REJECTED)
        # COMMAND_LONG location commands carry AMSL altitude (MAV_FRAME_GLOBAL); NaN lat/lon =
        # take off where the vehicle is, NaN yaw = keep heading
        res = link.command(mavlink2.MAV_CMD_NAV_TAKEOFF,
                           [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, home + args.alt])
        return _print_command(f"takeoff to {args.alt:g} m above home ({home + args.alt:.2f} m AMSL)", res, out)
    if c == "start":
        return _mode_command(link, "start mission (AUTO.MISSION)", PX4_MODE_AUTO_MISSION, out)
    if c == "hold":
        return _mode_command(link, "hold (AUTO.LOITER)", PX4_MODE_AUTO_LOITER, out)
    if c == "land":
        res = link.command(mavlink2.MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan])
        return _print_command("land", res, out)
    if c == "rtl":
        res = link.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        return _print_command("return to launch", res, out)
    if c == "param":
        if args.param_cmd == "get":
            print(link.param_get(args.name), file=out)
            return EXIT_OK
        if args.param_cmd == "set":
            before, after = link.param_set(args.name, args.value)
            print(f"{after} (was {before.value!r})", file=out)
            return EXIT_OK
        for pv in link.param_list():
            print(pv, file=out)
        return EXIT_OK
    if c == "monitor":
        return _do_monitor(link, args, out)
    raise AssertionError(f"unhandled command {c!r}")  # argparse restricts the choices


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``foldquad-gcs``; returns the exit code (see the module docstring)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return run(args)
    except GcsError as exc:
        print(f"foldquad-gcs: {exc}", file=sys.stderr)
        return exc.exit_code
    except ConfigError as exc:  # mission files: names file, line/key and value
        print(f"foldquad-gcs: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("foldquad-gcs: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["VehicleLink", "LinkTiming", "Telemetry", "CommandResult", "ParamValue", "MissionFlight",
           "GcsError", "fly_mission", "main", "build_parser", "run", "mav_result_name",
           "mission_result_name", "px4_custom_mode", "px4_mode_name", "arm_angle_to_normalised",
           "normalised_to_arm_angle", "formation_index", "formation_from_angles", "encode_param_value",
           "decode_param_value", "EXIT_OK", "EXIT_REJECTED", "EXIT_USAGE", "EXIT_NO_ANSWER", "EXIT_LINK"]
