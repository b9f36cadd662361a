"""The transport under :class:`~foldquad.gcs.client.VehicleLink`, as MAVSDK's ``System`` is under its
plugins: the pymavlink connection to one vehicle (system/component), MAVLink 2 signing, this
station's 1 Hz HEARTBEAT, receiving (every message updates the :class:`Telemetry` picture,
STATUSTEXT is logged as it arrives), and commands — COMMAND_LONG / COMMAND_INT resent until
an ACK, IN_PROGRESS followed to the final ACK — with the modes and message requests built on
them. The plugins (:mod:`~foldquad.gcs.actions`, :mod:`~foldquad.gcs.telemetry_waits`,
:mod:`~foldquad.gcs.mission_transfer`, :mod:`~foldquad.gcs.mission_following`,
:mod:`~foldquad.gcs.params`) each hold a transport and use only this.
"""

from __future__ import annotations

import socket

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from foldquad.gcs.protocol import (
    DEFAULT_URL,
    EXIT_LINK,
    EXIT_NO_ANSWER,
    EXIT_REJECTED,
    EXIT_USAGE,
    MSG_ID_HOME_POSITION,
    SEVERITIES,
    GcsError,
    command_name,
    mav_result_name,
    px4_custom_mode,
)
from foldquad.gcs.telemetry import Telemetry
from foldquad_core.mavlink2 import mavlink2, mavutil
from foldquad_core.signing import SigningState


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


#: Receive buffer asked for a UDP link, bytes. Linux's default (212 992) counts each datagram's
#: kernel overhead too: ~200 small MAVLink datagrams, one or two seconds of telemetry. A caller
#: that stops reading that long (a script busy between two waits, a test waiting on another
#: process) lost whatever came meanwhile, a one-shot COMMAND_ACK or STATUSTEXT included; 4 MiB
#: holds ~20 s of it. The kernel caps the request at net.core.rmem_max.
UDP_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


def _widen_receive_buffer(conn: object) -> None:
    """Ask for :data:`UDP_RECEIVE_BUFFER_BYTES` on a UDP connection's socket (others untouched)."""
    sock = getattr(conn, "port", None)
    if isinstance(sock, socket.socket) and sock.type == socket.SOCK_DGRAM:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
        except OSError:
            pass   # a platform that refuses keeps its default: reading promptly still works


class Transport:
    """The connection to one vehicle and the commands on it (see :class:`~foldquad.gcs.client.VehicleLink`
    for the parameters: it is this class with its plugins)."""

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
        _widen_receive_buffer(self.conn)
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


__all__ = ["CommandAck", "LinkTiming", "Transport"]
