"""The ground-station client API (:class:`VehicleLink`) under ``foldquad-gcs``: a small ground station on pymavlink — the script a user would write, done well.

It talks to the vehicle (``foldquad-fc``, or any PX4-style autopilot) over its ground-station
link with nothing but standard MAVLink (common dialect, MAVLink 2), so it also shows what
QGroundControl, MAVProxy and MAVSDK do.

A script
--------
::

    with connect("udpin:127.0.0.1:14540") as link:          # VehicleLink once the heartbeat came
        link.require(link.arm(), "arm")                     # refusal -> GcsError with the reason
        link.require(link.takeoff(1.5), "takeoff")
        link.wait_position(0.0, 0.0, -1.5, radius_m=0.15, timeout_s=60.0)
        link.require(link.set_formation("T", on_progress=print), "formation T")
        link.require(link.goto(1.0, 0.0, 1.5), "goto")
        link.require(link.land(), "land")
        link.wait_landed(60.0)

Each command method returns the final :class:`CommandAck` (a long command is followed
through IN_PROGRESS); :meth:`VehicleLink.require` turns a refusal into a :class:`GcsError`
carrying the vehicle's STATUSTEXT reason. ``tools/`` holds complete scripts, and
:mod:`foldquad.gcs.script` their shared ``--url`` option and exit codes.

Subcommands of ``foldquad-gcs`` (:mod:`foldquad.gcs.cli`)
--------------------------------------------------------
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

pymavlink comes from :mod:`foldquad_core.mavlink2`, which sets ``MAVLINK20=1`` before
importing it, so the very first packet is MAVLink 2.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from foldquad.gcs.protocol import (
    _PARAM_INT_TYPES,
    DEFAULT_URL,
    EXIT_LINK,
    EXIT_NO_ANSWER,
    EXIT_REJECTED,
    EXIT_USAGE,
    FORCE_ARM_MAGIC,
    MAV_CMD_FORMATION,
    MAV_LANDED_STATE_ON_GROUND,
    MSG_ID_AUTOPILOT_VERSION,
    MSG_ID_HOME_POSITION,
    PARAM_TYPE_NAMES,
    PX4_MODE_AUTO_LOITER,
    PX4_MODE_AUTO_MISSION,
    PX4_MODE_POSCTL,
    SEVERITIES,
    GcsError,
    _f32,
    arm_angle_to_normalised,
    command_name,
    decode_param_value,
    encode_param_value,
    formation_index,
    mav_result_name,
    mission_result_name,
    px4_custom_mode,
)
from foldquad.gcs.telemetry import Telemetry
from foldquad_core.config import ConfigError
from foldquad_core.geo import HomePosition, ne_to_global
from foldquad_core.mavlink2 import mavutil
from foldquad_core.mavlink2 import mavlink2
from foldquad_core.mission_wire import (DEFAULT_FORMATION_NAMES, MissionResult, RawMissionItem, item_int_message,
                                        raw_item_from_message)
from foldquad_core.signing import SigningState


# ======================================================================================
# Results
# ======================================================================================
@dataclass(frozen=True)
class CommandAck:
    """The final COMMAND_ACK of a command, as the client received it (the vehicle-side answer
    is ``firmware_model.mission.commander.CommandResult``: a MAV_RESULT and its reason).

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


@dataclass(frozen=True)
class ActuatorSample:
    """One ACTUATOR_OUTPUT_STATUS as the vehicle sent it (:meth:`VehicleLink.record_actuators`).

    Attributes
    ----------
    vehicle_time_s : float
        The message's ``time_usec``: the vehicle's (here: simulation) time, s.
    motor_thrusts_n : tuple of 4 float
        Motor thrusts 1..4 (paper numbering), N (``actuator[0:4]``).
    arm_angles_rad : tuple of 4 float
        Measured arm angles 1..4, rad (``actuator[4:8]``).
    """

    vehicle_time_s: float
    motor_thrusts_n: tuple[float, float, float, float]
    arm_angles_rad: tuple[float, float, float, float]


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
                 timing: LinkTiming = LinkTiming(), log: Callable[[str], None] | None = None,
                 signing: SigningState | None = None) -> None:
        self.url = url
        self.signing = signing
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
        if signing is not None:
            # MAVLink 2 signing: everything sent is signed, unsigned / wrongly signed / replayed
            # packets from the vehicle are dropped (foldquad_core/signing.py)
            signing.attach(self.mav, link_id=0)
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
        if self.signing is not None:
            self.signing.advance_clock()   # our signing timestamps follow the clock (signing.py)
        try:
            self.mav.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                                    0, 0, mavlink2.MAV_STATE_ACTIVE))
        except OSError:
            pass  # udpin before the vehicle has spoken: no address to send to yet
        self._next_heartbeat_s = time.monotonic() + 1.0

    def close(self) -> None:
        if self.signing is not None:
            try:
                self.signing.save()
            except OSError:
                pass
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
                on_progress: Callable[[int], None] | None = None) -> CommandAck:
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
        return self._command_until_final(
            command, lambda attempt: self.mav.command_long_encode(self.target_system, self.target_component,
                                                                  int(command), attempt, *p),
            final_timeout_s, on_progress)

    def _command_until_final(self, command: int, encode: Callable[[int], Any], final_timeout_s: float | None,
                             on_progress: Callable[[int], None] | None) -> CommandAck:
        """Send ``encode(attempt)`` until an ACK, then follow IN_PROGRESS to the final ACK."""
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
                self.mav.send(encode(attempts))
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
            return CommandAck(int(command), int(ack.result),
                                 int(getattr(ack, "progress", 0) or 0) if in_progress else progress, attempts)

    def command_int(self, command: int, frame: int, params: Sequence[float], x: int, y: int, z: float, *,
                    final_timeout_s: float | None = None,
                    on_progress: Callable[[int], None] | None = None) -> CommandAck:
        """Send COMMAND_INT (position as integers in ``frame``) and wait for its final COMMAND_ACK.

        Resends, IN_PROGRESS and time-outs as :meth:`command` (COMMAND_INT has no
        ``confirmation`` field: a resend is the same message).

        Parameters
        ----------
        command : int
            MAV_CMD.
        frame : int
            MAV_FRAME of x, y, z (e.g. MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: x, y degE7, z m).
        params : sequence of float
            param1..param4 (missing ones are 0).
        x, y : int
        z : float
        """
        p = [float(v) for v in params] + [0.0] * (4 - len(params))
        return self._command_until_final(
            command, lambda attempt: self.mav.command_int_encode(self.target_system, self.target_component,
                                                                 int(frame), int(command), 0, 0, *p[:4],
                                                                 int(x), int(y), float(z)),
            final_timeout_s, on_progress)

    def set_mode(self, main_mode: int, sub_mode: int = 0) -> CommandAck:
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

    def set_message_interval(self, message_id: int, rate_hz: float) -> CommandAck:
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

    # ------------------------------------------------------------------ vehicle actions
    def require(self, result: CommandAck, what: str) -> CommandAck:
        """Return ``result`` if the vehicle accepted it, else raise with the vehicle's reason.

        The vehicle explains a refusal in a STATUSTEXT that may follow the COMMAND_ACK, so
        up to 0.5 s (wall) is waited for one before raising.

        Raises
        ------
        GcsError
            :data:`EXIT_REJECTED`: ``"<what>: MAV_RESULT_<name> (<vehicle's reason>)"``.
        """
        if result.accepted:
            return result
        seen = len(self.telemetry.statustexts)
        end = time.monotonic() + 0.5
        while time.monotonic() < end and len(self.telemetry.statustexts) == seen:
            self.recv(end - time.monotonic())
        texts = self.telemetry.statustexts[seen:]
        reason = f" ({texts[-1][1]})" if texts else ""
        raise GcsError(f"{what}: {result.result_name}{reason}", EXIT_REJECTED)

    def arm(self, *, force: bool = False) -> CommandAck:
        """COMPONENT_ARM_DISARM(1) (``force``: param2 21196, skip the pre-arm checks); when
        accepted, waits (3 s) for a heartbeat with the armed bit, so that
        :attr:`Telemetry.armed` is true on return."""
        res = self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, FORCE_ARM_MAGIC if force else 0.0])
        if res.accepted:
            self.wait_armed(True)
        return res

    def disarm(self, *, force: bool = False) -> CommandAck:
        """COMPONENT_ARM_DISARM(0) (``force``: also in flight, param2 21196)."""
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, FORCE_ARM_MAGIC if force else 0.0])

    def takeoff(self, altitude_m: float) -> CommandAck:
        """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above home, here.

        COMMAND_LONG location commands carry the altitude AMSL (MAV_FRAME_GLOBAL, as PX4),
        so home is taken from HOME_POSITION (requested when not seen yet); NaN
        latitude/longitude = take off where the vehicle is, NaN yaw = keep the heading.

        Raises
        ------
        GcsError
            :data:`EXIT_USAGE` for an altitude that is not a finite number > 0;
            :data:`EXIT_REJECTED` when the vehicle sends no HOME_POSITION.
        """
        alt = float(altitude_m)
        if not (math.isfinite(alt) and alt > 0.0):
            raise GcsError(f"takeoff altitude {altitude_m!r} m must be > 0", EXIT_USAGE)
        home = self.home_amsl_m()
        if home is None:
            raise GcsError("takeoff: the vehicle sent no HOME_POSITION, so the AMSL altitude that "
                           "MAV_CMD_NAV_TAKEOFF carries cannot be computed", EXIT_REJECTED)
        return self.command(mavlink2.MAV_CMD_NAV_TAKEOFF,
                            [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, home + alt])

    def land(self) -> CommandAck:
        """MAV_CMD_NAV_LAND here (NaN position and yaw = where the vehicle is)."""
        return self.command(mavlink2.MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan])

    def return_to_launch(self) -> CommandAck:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def start_mission(self) -> CommandAck:
        """Mode AUTO.MISSION (DO_SET_MODE, as QGroundControl and MAVSDK start a mission)."""
        return self.set_mode(*PX4_MODE_AUTO_MISSION)

    def hold(self) -> CommandAck:
        """Mode AUTO.LOITER: hold where the vehicle is."""
        return self.set_mode(*PX4_MODE_AUTO_LOITER)

    def goto(self, north_m: float, east_m: float, altitude_m: float, *,
             speed_m_s: float | None = None) -> CommandAck:
        """Fly to a point and hold there: MAV_CMD_DO_REPOSITION as COMMAND_INT.

        The point is given in the vehicle's local frame, metres north/east of home and
        ``altitude_m`` above home; it is sent as latitude/longitude (degE7) in
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, as QGroundControl does (COMMAND_LONG would carry
        latitude/longitude as float32: ~0.4 m steps). Home comes from HOME_POSITION.

        Parameters
        ----------
        north_m, east_m : float
            Target relative to home, m.
        altitude_m : float
            Target altitude above home, m.
        speed_m_s : float, optional
            Ground speed for the leg (param1; default: the vehicle's cruise speed).

        Raises
        ------
        GcsError
            :data:`EXIT_USAGE` for a coordinate that is not finite; :data:`EXIT_REJECTED`
            when the vehicle sends no HOME_POSITION; :data:`EXIT_NO_ANSWER` without an ACK.
        """
        vals = (float(north_m), float(east_m), float(altitude_m))
        if not all(math.isfinite(v) for v in vals):
            raise GcsError(f"goto: north/east/altitude {vals} m must be finite", EXIT_USAGE)
        self.home_amsl_m()
        tel = self.telemetry
        if tel.home_lat_lon_deg is None or tel.home_amsl_m is None:
            raise GcsError("goto: the vehicle sent no HOME_POSITION, so the target cannot be placed",
                           EXIT_REJECTED)
        home = HomePosition(tel.home_lat_lon_deg[0], tel.home_lat_lon_deg[1], tel.home_amsl_m)
        lat, lon = ne_to_global(vals[0], vals[1], home)
        speed = -1.0 if speed_m_s is None else float(speed_m_s)
        return self.command_int(mavlink2.MAV_CMD_DO_REPOSITION, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                [speed, mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan],
                                int(round(lat * 1e7)), int(round(lon * 1e7)), vals[2])

    def set_formation(self, formation: str | int, *, time_limit_s: float = 0.0,
                      formation_names: Sequence[str] | None = None,
                      on_progress: Callable[[int], None] | None = None) -> CommandAck:
        """Change formation: MAV_CMD_USER_1 (31010), followed through IN_PROGRESS to the end.

        Parameters
        ----------
        formation : str or int
            A formation name (case-insensitive) or its index in the vehicle's list.
        time_limit_s : float
            Transition time limit, s (param2; 0 = the vehicle's ``FRM_TRANS_T``).
        formation_names : sequence of str, optional
            The vehicle's formation list (index order); default the local airframe's
            (:func:`airframe_formations`; X, H, Y, T if it cannot be read).
        on_progress : callable, optional
            Called with each progress value (0..100 %, 255 unknown).

        Returns
        -------
        CommandAck
            ACCEPTED once every arm is in the formation and the attitude MPC runs its model;
            FAILED (the arms did not get there in time), DENIED, TEMPORARILY_REJECTED.

        Raises
        ------
        GcsError
            :data:`EXIT_USAGE` for an unknown name or index or a bad time limit;
            :data:`EXIT_NO_ANSWER` when the vehicle stops answering.
        """
        if formation_names is None:
            try:
                formation_names = tuple(airframe_formations())
            except ConfigError:
                formation_names = DEFAULT_FORMATION_NAMES   # the vehicle's default list
        names = tuple(formation_names)
        try:
            idx = formation_index(str(formation), names)
        except ValueError as exc:
            raise GcsError(str(exc), EXIT_USAGE) from None
        limit = float(time_limit_s)
        if not (math.isfinite(limit) and limit >= 0.0):
            raise GcsError(f"formation time limit {time_limit_s!r} s must be >= 0 (0 = vehicle default)",
                           EXIT_USAGE)
        return self.command(MAV_CMD_FORMATION, [idx, limit], final_timeout_s=limit + self.timing.progress_stall_s,
                            on_progress=on_progress)

    def set_arm_angles(self, angles_deg: Sequence[float | None], *,
                       on_progress: Callable[[int], None] | None = None) -> CommandAck:
        """Set the four arm angles: MAV_CMD_DO_SET_ACTUATOR, followed through IN_PROGRESS.

        Angles are in degrees, 0 (arm sideways) … 90 (along the body); None or NaN leaves
        an arm where it is. This vehicle takes arbitrary arm angles only with the LPV
        attitude model (``foldquad-fc --mode lpv``) and answers DENIED otherwise.

        Raises
        ------
        GcsError
            :data:`EXIT_USAGE` for an angle outside 0 … 90 deg or not four values;
            :data:`EXIT_NO_ANSWER` when the vehicle stops answering.
        """
        if len(angles_deg) != 4:
            raise GcsError(f"arm angles: 4 values expected, got {len(angles_deg)}", EXIT_USAGE)
        norm = []
        for a in angles_deg:
            if a is None or (isinstance(a, float) and math.isnan(a)):
                norm.append(math.nan)
                continue
            try:
                norm.append(arm_angle_to_normalised(a))
            except ValueError as exc:
                raise GcsError(str(exc), EXIT_USAGE) from None
        # param5/6 (actuators 5, 6) NaN = leave them; param7 = actuator set index 0
        return self.command(mavlink2.MAV_CMD_DO_SET_ACTUATOR, [*norm, math.nan, math.nan, 0.0],
                            on_progress=on_progress)

    # ------------------------------------------------------------------ waiting on the vehicle
    def wait_landed(self, timeout_s: float) -> bool:
        """Wait (wall clock) until EXTENDED_SYS_STATE says ON_GROUND; True if it did.

        The landed state is requested every 0.3 s (its stream is paced on wall time, slow
        next to a vehicle running faster than real time).
        """
        end = time.monotonic() + timeout_s
        while True:
            if self.telemetry.landed_state == MAV_LANDED_STATE_ON_GROUND:
                return True
            if time.monotonic() >= end:
                return False
            self.request_message_nowait(mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
            self.request_message_nowait(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
            self.wait_for(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                          and int(m.landed_state) == MAV_LANDED_STATE_ON_GROUND,
                          min(0.3, max(0.0, end - time.monotonic())))

    def wait_position(self, north_m: float, east_m: float, down_m: float, *, radius_m: float,
                      timeout_s: float, speed_below_m_s: float = 0.1) -> bool:
        """Wait (wall clock) until LOCAL_POSITION_NED is within ``radius_m`` of the point and
        slower than ``speed_below_m_s``; True if it was.

        Positions are NED about home, m (down = −altitude).
        """
        target = (float(north_m), float(east_m), float(down_m))

        def there() -> bool:
            tel = self.telemetry
            if tel.position_ned_m is None or tel.velocity_ned_m_s is None:
                return False
            return (math.dist(tel.position_ned_m, target) <= radius_m
                    and math.hypot(*tel.velocity_ned_m_s) < speed_below_m_s)

        end = time.monotonic() + timeout_s
        while not there():
            if time.monotonic() >= end:
                return False
            self.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED", end - time.monotonic())
        return True

    def wait_vehicle_time(self, duration_s: float, *, timeout_s: float) -> bool:
        """Let ``duration_s`` of the vehicle's own time pass (its message time stamps; on
        this vehicle simulation time, which runs faster than the wall clock at
        ``--speed max``); gives up after ``timeout_s`` of wall time. True if it passed."""
        end = time.monotonic() + timeout_s
        while self.telemetry.vehicle_time_s is None:
            if time.monotonic() >= end:
                return False
            self.recv(end - time.monotonic())
        until = self.telemetry.vehicle_time_s + float(duration_s)
        while self.telemetry.vehicle_time_s < until:
            if time.monotonic() >= end:
                return False
            self.recv(end - time.monotonic())
        return True

    def record_actuators(self, duration_s: float, *, timeout_s: float) -> list[ActuatorSample]:
        """Every ACTUATOR_OUTPUT_STATUS over the next ``duration_s`` of vehicle time.

        The window starts at the first sample received and is measured on the samples'
        own ``time_usec``; the stream's rate is the vehicle's (raise it with
        :meth:`set_message_interval` for more samples). Stops after ``timeout_s`` of wall
        time with what it has.
        """
        samples: list[ActuatorSample] = []
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.wait_for(lambda m: m.get_type() == "ACTUATOR_OUTPUT_STATUS", end - time.monotonic())
            if m is None:
                break
            a = [float(v) for v in m.actuator]
            s = ActuatorSample(m.time_usec * 1e-6, (a[0], a[1], a[2], a[3]), (a[4], a[5], a[6], a[7]))
            if samples and s.vehicle_time_s - samples[0].vehicle_time_s > duration_s:
                break
            samples.append(s)
        return samples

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
            # an ACCEPTED ACK is never the answer to REQUEST_LIST: it is the vehicle repeating the
            # ACK of an upload that just ended (it repeats it for a repeated last item), so only
            # an error ACK refuses the download
            return (m.get_type() == "MISSION_COUNT" and int(getattr(m, "mission_type", 0) or 0) == mission_type) \
                or (self._mission_ack_from_vehicle(m, mission_type) and int(m.type) != MissionResult.ACCEPTED)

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


def connect(url: str = DEFAULT_URL, *, timeout_s: float | None = None, **options: Any) -> VehicleLink:
    """Open a :class:`VehicleLink` and wait for the vehicle's heartbeat.

    ``with connect("udpin:127.0.0.1:14540") as link: ...`` is how a script starts.

    Parameters
    ----------
    url : str
        pymavlink connection URL (default :data:`DEFAULT_URL`, PX4's ground-station port 14550).
    timeout_s : float, optional
        Heartbeat wait, s (default ``LinkTiming.heartbeat_timeout_s``).
    **options
        Passed to :class:`VehicleLink` (``target_system``, ``timing``, ``log``, …).

    Raises
    ------
    GcsError
        :data:`EXIT_LINK` / :data:`EXIT_USAGE` if the URL cannot be opened,
        :data:`EXIT_NO_ANSWER` without a heartbeat (the link is closed again).
    """
    link = VehicleLink(url, **options)
    try:
        link.wait_heartbeat(timeout_s)
    except BaseException:
        link.close()
        raise
    return link


def airframe_formations(airframe: str | Path = "foldquad") -> dict[str, tuple[float, float, float, float]]:
    """The formations of a local airframe file: name → arm angles 1..4 in rad, in the order
    of the vehicle's list (the position of a name is param1 of the formation command).

    Parameters
    ----------
    airframe : str or Path
        ``configs/airframes/<name>.yaml`` or a path (the vehicle's: default ``foldquad``).

    Raises
    ------
    foldquad_core.config.ConfigError
        The file is missing or invalid (the message names the file, key and value).
    """
    from foldquad_core.airframe import load_airframe
    af = load_airframe(airframe)
    return {n: tuple(float(a) for a in af.formation(n).arm_angles_rad) for n in af.formation_names}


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
