"""Commands of the ground-station link: COMMAND_LONG / COMMAND_INT → the commander → COMMAND_ACK.

:class:`CommandDispatcher` decodes a command's parameters, answers a retransmission
(same sender, command and parameters, ``confirmation`` > 0, within ``dedupe_window_s``)
with the earlier result instead of executing again, runs the command (arm/disarm,
takeoff, land, RTL, set mode, mission start / set current, reposition, change speed,
set message interval, request message, autopilot capabilities, formation change 31010,
set actuator, inject failure 420 when a failure injector is attached), and acks it: IN_PROGRESS acks of a long command at most every
``progress_interval_s`` and its final ack come from the commander's events
(:meth:`on_progress`, :meth:`on_done`). It owns no socket: replies go to the ``send``
callback with the endpoint that asked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from foldquad_core.geo import global_to_ne
from foldquad_core.constants import FORCE_ARM_MAGIC, MAV_CMD_FORMATION
from firmware_model.mission.commander import CommandResult, Commander
from foldquad_core.px4_vocabulary import MavResult
from firmware_model.mission.executor import Event, Severity
from firmware_model.mission.items import GLOBAL_COORDINATE_FRAMES, MissionLimits
from firmware_model.mavlink.gcs_link_config import GcsLinkConfig
from firmware_model.mavlink.mission_protocol import MissionProtocol, mavlink2
from firmware_model.mavlink.telemetry_streams import STREAM_BY_ID, TelemetryStreams

mav_ = mavlink2


def _same_params(a: tuple, b: tuple) -> bool:
    return len(a) == len(b) and all((isinstance(x, float) and isinstance(y, float) and math.isnan(x)
                                     and math.isnan(y)) or x == y for x, y in zip(a, b))


@dataclass
class _Executed:
    params: tuple
    result: int
    wall_s: float
    progress: int = 0


class CommandDispatcher:
    """COMMAND_LONG / COMMAND_INT handling (see the module docstring).

    Parameters
    ----------
    commander : Commander
    protocol : MissionProtocol
        For DO_SET_MISSION_CURRENT.
    telemetry : TelemetryStreams
        For SET_MESSAGE_INTERVAL / REQUEST_MESSAGE.
    mav : pymavlink MAVLink
        The vehicle's encoder.
    config : GcsLinkConfig
    counters : dict
        The link's counters (``commands``, ``commands_deduplicated``, ``unsupported_commands``).
    send : callable
        ``send(endpoint, message)`` queues a reply to the endpoint that asked.
    statustext : callable
        ``statustext(endpoint, text, severity)`` queues a STATUSTEXT.
    clock : callable
        Wall clock, s.
    limits : MissionLimits
        DO_REPOSITION's horizontal distance limit.
    """

    def __init__(self, commander: Commander, protocol: MissionProtocol, telemetry: TelemetryStreams, mav: Any,
                 config: GcsLinkConfig, counters: dict, send: Callable[[Any, Any], None],
                 statustext: Callable[[Any, str, Severity], None], clock: Callable[[], float],
                 limits: MissionLimits = MissionLimits()) -> None:
        self.commander = commander
        self.limits = limits
        self.protocol = protocol
        self.telemetry = telemetry
        self.mav = mav
        self.config = config
        self.counters = counters
        self._send = send
        self._statustext = statustext
        self._clock = clock
        self._executed: dict[tuple[int, int, int], _Executed] = {}
        self._long_ops: dict[int, tuple[Any, int, int, float]] = {}   # cmd -> (ep, sys, comp, last wall)
        #: MAV_CMD_INJECT_FAILURE handler (firmware_model.failure_injection.FailureInjector);
        #: None: the command is UNSUPPORTED.
        self.failure_injector: Any = None

    # -- a received command -------------------------------------------------------------
    def on_command(self, ep: Any, msg: Any, now: float) -> None:
        self.counters["commands"] += 1
        is_int = msg.get_type() == "COMMAND_INT"
        cmd = int(msg.command)
        if is_int:
            params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                      int(msg.x), int(msg.y), float(msg.z), int(msg.frame))
            confirmation = 0
        else:
            params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                      float(msg.param5), float(msg.param6), float(msg.param7))
            confirmation = int(msg.confirmation)
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        key = (partner[0], partner[1], cmd)
        prev = self._executed.get(key)
        if (confirmation > 0 and prev is not None and now - prev.wall_s <= self.config.dedupe_window_s
                and _same_params(prev.params, params)):
            # A retransmission of a command we already executed: answer, do not execute again.
            self.counters["commands_deduplicated"] += 1
            self._send(ep, self.ack(cmd, prev.result, partner, prev.progress))
            return
        res = self._checked_dispatch(ep, cmd, params, is_int)
        self._remember(key, _Executed(params, int(res.result), now))
        if res.result is MavResult.IN_PROGRESS:
            self._long_ops[cmd] = (ep, partner[0], partner[1], now)
        self._send(ep, self.ack(cmd, int(res.result), partner, 0))
        if res.result is MavResult.UNSUPPORTED:
            self.counters["unsupported_commands"] += 1
        if res.reason and res.result not in (MavResult.ACCEPTED, MavResult.IN_PROGRESS):
            sev = Severity.WARNING if res.result is not MavResult.UNSUPPORTED else Severity.INFO
            self._statustext(ep, res.reason, sev)

    @property
    def dedupe_entries(self) -> int:
        return len(self._executed)

    def _remember(self, key: tuple[int, int, int], entry: _Executed) -> None:
        """Bounded dedupe table: entries older than the window go first, then the oldest."""
        ex = self._executed
        ex.pop(key, None)
        ex[key] = entry
        if len(ex) > self.config.max_dedupe_entries:
            horizon = entry.wall_s - self.config.dedupe_window_s
            for k in [k for k, v in ex.items() if v.wall_s < horizon and k not in self._long_op_keys()]:
                del ex[k]
            while len(ex) > self.config.max_dedupe_entries:
                del ex[next(iter(ex))]

    def _long_op_keys(self) -> set:
        return {(s, c, cmd) for cmd, (_, s, c, _) in self._long_ops.items()}

    def _checked_dispatch(self, ep: Any, cmd: int, params: tuple, is_int: bool) -> CommandResult:
        """±inf in any parameter is DENIED before a command sees it (NaN is "unset" in MAVLink
        commands, infinity never is)."""
        for i, v in enumerate(params):
            if isinstance(v, float) and math.isinf(v):
                name = ("x", "y", "z")[i - 4] if is_int and 4 <= i <= 6 else f"param{i + 1}"
                return CommandResult(MavResult.DENIED, f"command {cmd}: {name} = {v} (must be finite or NaN)")
        return self._dispatch(ep, cmd, params, is_int)

    def ack(self, cmd: int, result: int, partner: tuple[int, int], progress: int) -> Any:
        return self.mav.command_ack_encode(cmd, int(result), int(progress) & 0xFF, 0, partner[0], partner[1])

    # -- commander events of long commands ----------------------------------------------
    def on_progress(self, ev: Event, now: float) -> None:
        op = self._long_ops.get(int(ev.command))
        if op is not None:
            ep, sysid, compid, last = op
            key = (sysid, compid, int(ev.command))
            if key in self._executed:
                self._executed[key].progress = int(ev.progress)
            if now - last >= self.config.progress_interval_s:
                self._send(ep, self.ack(int(ev.command), MavResult.IN_PROGRESS, (sysid, compid), int(ev.progress)))
                self._long_ops[int(ev.command)] = (ep, sysid, compid, now)

    def on_done(self, ev: Event) -> None:
        op = self._long_ops.pop(int(ev.command), None)
        if op is not None:
            ep, sysid, compid, _ = op
            key = (sysid, compid, int(ev.command))
            if key in self._executed:
                self._executed[key].result = int(ev.result)
                self._executed[key].progress = 100 if ev.result == MavResult.ACCEPTED else 0
            self._send(ep, self.ack(int(ev.command), int(ev.result), (sysid, compid),
                                    100 if ev.result == MavResult.ACCEPTED else 0))

    # -- decoding ------------------------------------------------------------------------
    def _position_params(self, params: tuple, is_int: bool) -> tuple[float, float, float | None]:
        """(north m, east m, altitude above home m or None) from params 5..7 (NaN → NaN/None)."""
        home = self.commander.home
        if is_int:
            frame = params[7]
            x, y, z = params[4], params[5], params[6]
            if frame in GLOBAL_COORDINATE_FRAMES:
                lat, lon = (x / 1e7, y / 1e7) if (x or y) else (math.nan, math.nan)
                if frame in (mav_.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav_.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                    alt = z
                else:
                    alt = z - home.altitude_amsl_m
            elif frame == mav_.MAV_FRAME_LOCAL_NED:
                return float(x) / 1e4, float(y) / 1e4, (-z if math.isfinite(z) else None)
            else:
                raise ValueError(f"frame {frame} is not supported (GLOBAL, GLOBAL_RELATIVE_ALT, LOCAL_NED)")
        else:
            lat, lon = params[4], params[5]
            alt = params[6] - home.altitude_amsl_m    # COMMAND_LONG: AMSL, as PX4
        if math.isfinite(lat) and math.isfinite(lon):
            if abs(lat) > 90 or abs(lon) > 180:
                raise ValueError(f"latitude/longitude {lat}, {lon} out of range")
            n, e = global_to_ne(lat, lon, home)
        else:
            n, e = math.nan, math.nan
        return n, e, (alt if math.isfinite(alt) else None)

    # -- the commands --------------------------------------------------------------------
    def _dispatch(self, ep: Any, cmd: int, p: tuple, is_int: bool) -> CommandResult:
        com = self.commander
        deny = lambda why: CommandResult(MavResult.DENIED, why)  # noqa: E731
        if cmd == mav_.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return deny(f"ARM_DISARM param1 = {p[0]!r} (1 arm, 0 disarm)")
            return com.arm(p[0] == 1.0, force=(p[1] == FORCE_ARM_MAGIC))
        if cmd == mav_.MAV_CMD_NAV_TAKEOFF:
            try:
                _, _, alt = self._position_params(p, is_int)
            except ValueError as exc:
                return deny(f"TAKEOFF: {exc}")
            if alt is not None and not 0.0 < alt <= com.config.max_altitude_m:
                return deny(f"TAKEOFF: altitude {alt:.1f} m above home outside (0, {com.config.max_altitude_m}] "
                            f"(COMMAND_LONG param7 is AMSL; home {com.home.altitude_amsl_m} m; NaN = MIS_TAKEOFF_ALT)")
            return com.takeoff(alt)
        if cmd == mav_.MAV_CMD_NAV_LAND:
            return com.land()
        if cmd == mav_.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return com.return_to_launch()
        if cmd == mav_.MAV_CMD_DO_SET_MODE:
            return com.set_px4_mode(p[0], p[1], p[2])
        if cmd == mav_.MAV_CMD_MISSION_START:
            return com.start_mission(p[0])
        if cmd == mav_.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]) or p[0] != int(p[0]):
                return deny(f"SET_MISSION_CURRENT param1 = {p[0]!r} is not an item index")
            if not self.protocol.set_current(int(p[0])):
                return deny(f"item {p[0]:.0f} is not in the mission ({self.protocol.mission.count} items)")
            self._send(ep, self.telemetry.mission_current())
            return CommandResult(MavResult.ACCEPTED)
        if cmd == mav_.MAV_CMD_DO_REPOSITION:
            try:
                n, e, alt = self._position_params(p, is_int)
            except ValueError as exc:
                return deny(f"REPOSITION: {exc}")
            if math.isfinite(n) and math.isfinite(e) and math.hypot(n, e) > self.limits.max_distance_from_home_m:
                return deny(f"REPOSITION: {math.hypot(n, e):.0f} m from home is farther than "
                            f"{self.limits.max_distance_from_home_m} m")
            speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
            return com.reposition(n, e, -alt if alt is not None else math.nan, speed)
        if cmd == mav_.MAV_CMD_DO_CHANGE_SPEED:
            return com.change_speed(p[1])
        if cmd == mav_.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1])
        if cmd == mav_.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(ep, p[0])
        if cmd == mav_.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(ep, self.telemetry.autopilot_version())
            return CommandResult(MavResult.ACCEPTED)
        if cmd == MAV_CMD_FORMATION:
            return com.change_formation(p[0], p[1])
        if cmd == mav_.MAV_CMD_DO_SET_ACTUATOR:
            vals = list(p[:7]) if not is_int else list(p[:4]) + [float(p[4]), float(p[5]), p[6]]
            return com.set_actuators(vals)
        if cmd == mav_.MAV_CMD_INJECT_FAILURE:
            if self.failure_injector is None:
                return CommandResult(MavResult.UNSUPPORTED, "failure injection is not available on this link")
            return self.failure_injector.inject(p[0], p[1], p[2])
        return CommandResult(MavResult.UNSUPPORTED, f"command {cmd} is not supported")

    def _set_interval(self, msg_id: float, interval_us: float) -> CommandResult:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return CommandResult(MavResult.DENIED, "SET_MESSAGE_INTERVAL: parameters must be finite")
        key = STREAM_BY_ID.get(int(msg_id))
        if key is None:
            return CommandResult(MavResult.DENIED, f"message {int(msg_id)} is not a stream of this vehicle")
        s = self.telemetry.streams[key]
        if interval_us == -1:
            if key == "heartbeat":
                return CommandResult(MavResult.DENIED, "HEARTBEAT cannot be disabled")
            s.rate_hz = 0.0
        elif interval_us == 0:
            s.rate_hz = s.default_hz
        elif interval_us > 0:
            # Capped: the socket buffer of a GCS at --speed max must never overflow.
            s.rate_hz = min(1e6 / interval_us, self.config.max_stream_rate_hz)
        else:
            return CommandResult(MavResult.DENIED, f"interval {interval_us} us (-1 off, 0 default, > 0 us)")
        s.next_due_s = self._clock()
        return CommandResult(MavResult.ACCEPTED)

    def _request_message(self, ep: Any, msg_id: float) -> CommandResult:
        if not math.isfinite(msg_id):
            return CommandResult(MavResult.DENIED, "REQUEST_MESSAGE: message id must be finite")
        mid = int(msg_id)
        if mid == mav_.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(ep, self.telemetry.autopilot_version())
            return CommandResult(MavResult.ACCEPTED)
        key = STREAM_BY_ID.get(mid)
        if key is None:
            return CommandResult(MavResult.DENIED, f"message {mid} cannot be requested")
        m = self.telemetry.build(key)
        if m is None:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, f"message {mid}: no data yet")
        self._send(ep, m)
        return CommandResult(MavResult.ACCEPTED)


__all__ = ["CommandDispatcher"]
