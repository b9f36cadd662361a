"""Ground-station MAVLink link of the controller process (UDP, PX4's default ports).

:class:`GcsLink` owns two UDP sockets, as PX4 SITL does: one for ground stations
(local 18570 + instance → 127.0.0.1:14550) and one for APIs (local 14580 + instance →
127.0.0.1:14540 + instance). On each socket it answers whoever talked to it last (the
sender's address is remembered) and otherwise sends to the default remote. MAVLink 2,
system 1, component 1, one sequence counter per socket (so clients' loss counters stay
right).

It never blocks: :meth:`GcsLink.poll` reads what has arrived, handles it, drives the
timers and sends what is due, and returns. The controller process calls it after every
tick and while it waits for HIL input. Everything a ground station sees on a clock —
telemetry stream rates, the mission-transfer timeouts of
:class:`~firmware_model.mavlink.mission_protocol.MissionProtocol`, command progress,
data-link loss — runs on *wall* time (``clock``, default ``time.monotonic``), while the
commander and the controller keep to simulation time. A lockstep run at ``--speed max``
therefore neither floods the socket (streams are capped at ``max_stream_rate_hz`` and
sends per poll at ``max_sends_per_poll``) nor times a transfer out faster than real time.

Handled messages
----------------
HEARTBEAT (data-link watchdog), COMMAND_LONG and COMMAND_INT (→ COMMAND_ACK), the
mission protocol (MISSION_COUNT/ITEM(_INT)/REQUEST(_INT)/REQUEST_LIST/ACK/CLEAR_ALL/
SET_CURRENT), PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (→ PARAM_VALUE) and
SET_POSITION_TARGET_LOCAL_NED (OFFBOARD).

Sent messages
-------------
HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, ATTITUDE, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, ACTUATOR_OUTPUT_STATUS (``actuator[0:4]``
motor thrusts in N, ``actuator[4:8]`` arm angles in rad, ``active`` = 8), MISSION_CURRENT,
HOME_POSITION as streams; AUTOPILOT_VERSION on request; STATUSTEXT for events;
MISSION_ITEM_REACHED; COMMAND_ACK; PARAM_VALUE.

The link is split by job: :mod:`~firmware_model.mavlink.gcs_link_config` (configs/gcs.yaml),
:mod:`~firmware_model.mavlink.telemetry_streams` (stream builders and rates),
:mod:`~firmware_model.mavlink.command_dispatch` (COMMAND_LONG/INT), and this module (sockets,
endpoints, receive and routing, parameters, offboard, events, the send queue).
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_model.mission.commander import Commander
from firmware_model.mavlink.command_dispatch import CommandDispatcher
from firmware_model.mavlink.gcs_link_config import GcsLinkConfig, UdpLinkConfig, load_gcs_link_config
from firmware_model.mavlink.impaired_link import ClockRatio, GcsImpairmentConfig, ImpairedEndpoint
from firmware_model.mavlink.mission_protocol import MissionProtocol, MissionProtocolConfig, mavlink2
from firmware_model.mavlink.telemetry_streams import (CAPABILITIES, FLIGHT_SW_VERSION, STREAM_MESSAGE_IDS,
                                                      TelemetryStreams)
from firmware_model.mission.executor import Event, EventKind, Severity
from firmware_model.mission.items import DEFAULT_FORMATION_NAMES, MissionLimits
from firmware_model.parameters import ParameterRegistry

mav_ = mavlink2

_MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                               "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                               "MISSION_SET_CURRENT"})
_STATUSTEXT_LEN = 50


# --------------------------------------------------------------------------------------
# Helpers (pure)
# --------------------------------------------------------------------------------------
def statustext_chunks(text: str) -> list[bytes]:
    """Split a text into STATUSTEXT chunks of at most 50 bytes (ASCII, others replaced)."""
    raw = text.encode("ascii", "replace")
    if len(raw) <= _STATUSTEXT_LEN:
        return [raw]
    chunks = [raw[i:i + _STATUSTEXT_LEN] for i in range(0, len(raw), _STATUSTEXT_LEN)]
    if len(chunks[-1]) == _STATUSTEXT_LEN:
        chunks.append(b"")   # a short (NUL-terminated) chunk marks the end
    return chunks


@dataclass
class _Endpoint:
    name: str
    sock: socket.socket
    mav: Any
    default_remote: tuple[str, int]
    peer: tuple[str, int] | None = None
    sent: int = 0
    received: int = 0
    send_errors: int = 0
    impaired: ImpairedEndpoint | None = None   # the emulated radio around the socket (None: perfect link)


# --------------------------------------------------------------------------------------
# The link
# --------------------------------------------------------------------------------------
class GcsLink:
    """UDP MAVLink link to ground stations and APIs (see the module docstring).

    Parameters
    ----------
    commander : Commander
    registry : ParameterRegistry or None
        Parameters for the PARAM protocol (None: an empty list).
    config : GcsLinkConfig
    instance : int
        Vehicle instance (port offsets).
    limits : MissionLimits
    protocol_config : MissionProtocolConfig
    clock : callable
        Wall clock, s (default ``time.monotonic``).
    impairment : GcsImpairmentConfig, optional
        Emulated radios per link (:mod:`~firmware_model.mavlink.impaired_link`); None or all
        off = perfect links (the code path of an unimpaired link is unchanged).
    impairment_clock : callable, optional
        The radios' clock, s: simulation time in lockstep (``foldquad-fc`` passes the
        HIL_SENSOR time), so runs repeat for a seed; default ``clock``.
    seed : int
        Seed of the radios' random streams (``default_rng([seed, link index, direction])``).
    """

    def __init__(self, commander: Commander, registry: ParameterRegistry | None, config: GcsLinkConfig,
                 *, instance: int = 0, limits: MissionLimits = MissionLimits(),
                 protocol_config: MissionProtocolConfig = MissionProtocolConfig(),
                 clock: Callable[[], float] = time.monotonic, impairment: GcsImpairmentConfig | None = None,
                 impairment_clock: Callable[[], float] | None = None, seed: int = 0) -> None:
        self.commander = commander
        self.registry = registry
        self.config = config
        self.instance = instance
        self._clock = clock
        self.datalink_loss_timeout_s = config.datalink_loss_timeout_s
        self.mav = mav_.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self.protocol = MissionProtocol(
            self.mav, home=commander.home, limits=limits,
            formation_names=commander.formation_names or DEFAULT_FORMATION_NAMES, config=protocol_config,
            on_mission_accepted=commander.set_mission,
            on_current_changed=lambda seq: commander.set_mission_current(seq),
            mission_check=commander.check_mission_geofence)
        self.endpoints: list[_Endpoint] = []
        for lc in config.links:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            try:
                sock.bind((config.bind_host, lc.local_port(instance)))
            except OSError as exc:
                sock.close()
                self.close()
                raise OSError(f"GCS link {lc.name}: cannot bind {config.bind_host}:{lc.local_port(instance)} "
                              f"({exc}); is another foldquad-fc (or PX4) running with instance {instance}?") from exc
            m = mav_.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
            m.robust_parsing = True
            ep = _Endpoint(lc.name, sock, m, lc.remote(instance))
            lic = impairment.links.get(lc.name) if impairment is not None else None
            if lic is not None and lic.active:
                i = len(self.endpoints)
                ep.impaired = ImpairedEndpoint(lic, impairment.budget, np.random.default_rng([seed, i, 0]),
                                               np.random.default_rng([seed, i, 1]),
                                               exempt_ids=frozenset({mav_.MAVLINK_MSG_ID_HEARTBEAT}))
            self.endpoints.append(ep)
        self.impairment_clock = impairment_clock or clock
        self._clock_ratio = ClockRatio()
        self.counters = {"received": 0, "sent": 0, "bad_data": 0, "commands": 0, "commands_deduplicated": 0,
                         "unsupported_commands": 0, "send_errors": 0, "queue_peak": 0, "polls": 0,
                         "ignored_not_for_us": 0, "param_sets": 0, "dropped_signal_lost": 0}
        self.telemetry = TelemetryStreams(self.mav, commander, self.protocol, instance=instance,
                                          rates_hz=config.stream_rates_hz, max_rate_hz=config.max_stream_rate_hz,
                                          now_s=clock())
        self.streams = self.telemetry.streams
        self._queue: deque[tuple[_Endpoint | None, Any]] = deque()
        self._telemetry_queue: deque[Any] = deque()   # stream messages: sent after the replies
        self.commands = CommandDispatcher(commander, self.protocol, self.telemetry, self.mav, config, self.counters,
                                          send=lambda ep, m: self._queue.append((ep, m)),
                                          statustext=self._queue_statustext, clock=clock)
        self._mission_ep: _Endpoint | None = None
        self._last_gcs_heartbeat_s: float | None = None
        self._statustext_id = 0

    # -- failure injection ---------------------------------------------------------------
    @property
    def failure_injector(self) -> Any:
        """The MAV_CMD_INJECT_FAILURE handler (firmware_model.failure_injection), or None."""
        return self.commands.failure_injector

    @failure_injector.setter
    def failure_injector(self, injector: Any) -> None:
        self.commands.failure_injector = injector

    def _signal_lost(self) -> bool:
        fi = self.commands.failure_injector
        return fi is not None and fi.gcs_signal_lost

    # -- lifecycle ---------------------------------------------------------------------
    @property
    def local_ports(self) -> dict[str, int]:
        """Bound local port of each link."""
        return {ep.name: ep.sock.getsockname()[1] for ep in self.endpoints}

    def close(self) -> None:
        if self.endpoints:
            self._impairment_final = self.impairment_summary()   # what the radios did, kept for the summary
        for ep in self.endpoints:
            ep.sock.close()
        self.endpoints = []

    # -- stream-rate interface (parameters) --------------------------------------------
    def stream_names(self) -> tuple[str, ...]:
        return tuple(k for k in self.streams if k != "heartbeat")

    def get_stream_rate_hz(self, name: str) -> float:
        return self.streams[name].rate_hz

    def set_stream_rate_hz(self, name: str, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and 0.0 <= rate_hz <= self.config.max_stream_rate_hz):
            raise ValueError(f"rate {rate_hz!r} Hz must be in [0, {self.config.max_stream_rate_hz}] Hz")
        s = self.streams[name]
        s.rate_hz = float(rate_hz)
        s.next_due_s = self._clock()

    # -- the poll ------------------------------------------------------------------------
    def poll(self) -> None:
        """Receive, handle, run timers, send what is due. Never blocks."""
        now = self._clock()
        imp_now = self.impairment_clock() if self._impaired else 0.0
        self.counters["polls"] += 1
        for ep in self.endpoints:
            for _ in range(self.config.max_receives_per_poll):
                try:
                    data, addr = ep.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    # ICMP port unreachable from an earlier send (Linux reports it on the next call)
                    ep.send_errors += 1
                    continue
                if ep.impaired is not None:
                    ep.impaired.receive(data, addr, imp_now)   # handled when it has crossed the radio
                    continue
                self._on_datagram(ep, data, addr, now)
            if ep.impaired is not None:
                for data, addr in ep.impaired.due_in(imp_now):
                    self._on_datagram(ep, data, addr, now)
        for reply in self.protocol.poll(now):
            self._queue.append((self._mission_ep, reply))
        for ev in self.commander.drain_events():
            self._on_event(ev, now)
        self._datalink_watchdog(now)
        if self._impaired:
            ratio = self._clock_ratio.update(now, imp_now)
            rates = {STREAM_MESSAGE_IDS[k]: min(s.rate_hz, self.config.max_stream_rate_hz)
                     for k, s in self.streams.items() if s.rate_hz > 0}
            for ep in self.endpoints:
                if ep.impaired is not None:
                    ep.impaired.update_rate_mult(rates, ratio)
        for m in self.telemetry.due(now):
            self._telemetry_queue.append(m)
        self._flush()
        if self._impaired:
            self._pump_radios(imp_now)

    def _on_datagram(self, ep: _Endpoint, data: bytes, addr: tuple[str, int], now: float) -> None:
        ep.peer = addr
        try:
            msgs = ep.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - garbage from the network must not stop the vehicle
            self.counters["bad_data"] += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_data"] += 1
                continue
            if self._signal_lost() and not _is_inject_failure(msg):
                # injected SYSTEM_MAVLINK_SIGNAL OFF: the radio hears nothing
                # (except the failure injector's own command, so OK can end it)
                self.counters["dropped_signal_lost"] += 1
                continue
            ep.received += 1
            self.counters["received"] += 1
            self._handle(ep, msg, now)

    @property
    def _impaired(self) -> bool:
        return any(ep.impaired is not None for ep in self.endpoints)

    def _pump_radios(self, imp_now: float) -> None:
        """Deferred telemetry that now fits, then every datagram that has crossed a radio, to its socket."""
        for ep in self.endpoints:
            r = ep.impaired
            if r is None:
                continue
            while (d := r.next_deferred(imp_now)) is not None:
                self._send(ep, d[1], telemetry=True, admitted=True)
            for buf, dest in r.due_out(imp_now):
                try:
                    ep.sock.sendto(buf, dest)
                except OSError:
                    ep.send_errors += 1
                    self.counters["send_errors"] += 1

    def impairment_summary(self) -> dict | None:
        """Per impaired link: the spec and counters of each direction and the telemetry fitting (None: none)."""
        if not self.endpoints:
            return getattr(self, "_impairment_final", None)
        out = {ep.name: ep.impaired.summary() for ep in self.endpoints if ep.impaired is not None}
        return out or None

    # -- receive -----------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.system_id) and tc in (0, self.config.component_id)

    def _handle(self, ep: _Endpoint, msg: Any, now: float) -> None:
        t = msg.get_type()
        if msg.get_srcSystem() == self.config.system_id and msg.get_srcComponent() == self.config.component_id:
            return   # our own echo (e.g. a loopback test)
        if t == "HEARTBEAT":
            if msg.type == mav_.MAV_TYPE_GCS or msg.autopilot == mav_.MAV_AUTOPILOT_INVALID:
                self._last_gcs_heartbeat_s = now
                if self.commander.datalink_lost:
                    self.commander.on_datalink_regained()
            return
        if t in _MISSION_MESSAGES:
            self._mission_ep = ep
            for reply in self.protocol.handle_message(msg, now):
                self._queue.append((ep, reply))
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                self.counters["ignored_not_for_us"] += 1
                return
            self.commands.on_command(ep, msg, now)
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg) and self.registry is not None:
                for i in range(len(self.registry)):
                    self._queue.append((ep, self._param_value(i)))
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg) and self.registry is not None:
                i = msg.param_index
                if i < 0:
                    i = self.registry.index(_param_id(msg.param_id))
                if i is not None and 0 <= i < len(self.registry):
                    self._queue.append((ep, self._param_value(i)))
        elif t == "PARAM_SET":
            if self._for_us(msg) and self.registry is not None:
                self._on_param_set(ep, msg)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg):
                self._on_setpoint(msg)

    # -- parameters --------------------------------------------------------------------
    def _param_value(self, index: int) -> Any:
        reg = self.registry
        spec = reg.spec(index)
        if spec.type == "REAL32":
            return self.mav.param_value_encode(spec.name.encode(), float(spec.get()), mav_.MAV_PARAM_TYPE_REAL32,
                                               len(reg), index)
        # INT32 bytewise, as PX4 (AUTOPILOT_VERSION: PARAM_ENCODE_BYTEWISE): MAVSDK decodes
        # a PX4 autopilot's integers so, e.g. its Failure plugin reading SYS_FAILURE_EN
        return self.mav.param_value_encode(spec.name.encode(), _int32_as_float(int(round(spec.get()))),
                                           mav_.MAV_PARAM_TYPE_INT32, len(reg), index)

    def _on_param_set(self, ep: _Endpoint, msg: Any) -> None:
        name = _param_id(msg.param_id)
        i = self.registry.index(name)
        if i is None:
            self._queue_statustext(ep, f"param {name!r}: no such parameter", Severity.WARNING)
            return
        self.counters["param_sets"] += 1
        spec = self.registry.spec(i)
        raw = float(msg.param_value)
        value = float(_float_as_int32(raw)) if spec.type == "INT32" else raw
        res = self.registry.set(name, value)
        if not res.accepted:
            self._queue_statustext(None, f"param rejected: {res.reason}", Severity.WARNING)
        # The echo carries the value in force: the new one, or the old one after a rejection.
        self._queue.append((ep, self._param_value(i)))

    # -- offboard ----------------------------------------------------------------------
    def _on_setpoint(self, msg: Any) -> None:
        if msg.coordinate_frame != mav_.MAV_FRAME_LOCAL_NED:
            self._queue_statustext(None, f"SET_POSITION_TARGET_LOCAL_NED: frame {msg.coordinate_frame} not "
                                         f"supported (use LOCAL_NED = 1)", Severity.WARNING)
            return
        mask = int(msg.type_mask)
        pos = None if mask & 0b111 else np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = None if mask & 0b111000 else np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        self.commander.offboard_setpoint(pos, vel)

    # -- events ------------------------------------------------------------------------
    def _on_event(self, ev: Event, now: float) -> None:
        k = ev.kind
        if k is EventKind.STATUSTEXT:
            self._queue_statustext(None, ev.text, ev.severity)
        elif k is EventKind.ITEM_REACHED:
            self._queue.append((None, self.protocol.mission_item_reached_message(int(ev.seq))))
        elif k is EventKind.CURRENT_CHANGED:
            self.protocol.set_current(int(ev.seq), notify=False)
            self._queue.append((None, self.telemetry.mission_current()))
        elif k in (EventKind.MISSION_FINISHED, EventKind.MISSION_FAILED):
            self._queue_statustext(None, ev.text, ev.severity)
            self._queue.append((None, self.telemetry.mission_current()))
        elif k is EventKind.COMMAND_PROGRESS:
            self.commands.on_progress(ev, now)
        elif k is EventKind.COMMAND_DONE:
            self.commands.on_done(ev)

    def _queue_statustext(self, ep: _Endpoint | None, text: str, severity: Severity) -> None:
        chunks = statustext_chunks(text)
        if len(chunks) == 1:
            self._queue.append((ep, self.mav.statustext_encode(int(severity), chunks[0], 0, 0)))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        for i, c in enumerate(chunks):
            self._queue.append((ep, self.mav.statustext_encode(int(severity), c, self._statustext_id, i)))

    # -- watchdog ----------------------------------------------------------------------
    def _datalink_watchdog(self, now: float) -> None:
        last = self._last_gcs_heartbeat_s
        if last is not None and not self.commander.datalink_lost and now - last > self.datalink_loss_timeout_s:
            self.commander.on_datalink_lost(now - last)

    # -- send ---------------------------------------------------------------------------
    def _flush(self) -> None:
        """Replies first, then telemetry, at most ``max_sends_per_poll`` messages per poll."""
        q, tq = self._queue, self._telemetry_queue
        self.counters["queue_peak"] = max(self.counters["queue_peak"], len(q) + len(tq))
        budget = self.config.max_sends_per_poll
        for _ in range(min(len(q), budget)):
            ep, msg = q.popleft()
            budget -= 1
            for target in (self.endpoints if ep is None else (ep,)):
                self._send(target, msg)
        for _ in range(min(len(tq), budget)):
            msg = tq.popleft()
            for target in self.endpoints:
                self._send(target, msg, telemetry=True)

    def _send(self, ep: _Endpoint, msg: Any, *, telemetry: bool = False, admitted: bool = False) -> None:
        r = ep.impaired
        if r is not None:
            now = self.impairment_clock()
            mid = type(msg).id
            # decided before packing: a message that does not go spends no sequence number
            if telemetry and not admitted and not r.admit_telemetry(mid, msg, now):
                return
            buf = msg.pack(ep.mav)
            ep.mav.seq = (ep.mav.seq + 1) % 256
            r.send(buf, ep.peer or ep.default_remote, now, msg_id=mid, telemetry=telemetry)
            ep.sent += 1
            self.counters["sent"] += 1
            return
        buf = msg.pack(ep.mav)
        ep.mav.seq = (ep.mav.seq + 1) % 256
        try:
            ep.sock.sendto(buf, ep.peer or ep.default_remote)
        except OSError:
            # nobody listening (ICMP unreachable) or a full buffer: telemetry is best effort
            ep.send_errors += 1
            self.counters["send_errors"] += 1
            return
        ep.sent += 1
        self.counters["sent"] += 1

    def send_now(self, msg: Any) -> None:
        """Queue a message for every link (used by the process, e.g. a final heartbeat)."""
        self._queue.append((None, msg))


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


#: Re-exported (their homes: gcs_link_config, telemetry_streams) so ``from ...gcs_link import`` keeps working.
__all__ = ["CAPABILITIES", "FLIGHT_SW_VERSION", "GcsLink", "GcsLinkConfig", "STREAM_MESSAGE_IDS", "UdpLinkConfig",
           "load_gcs_link_config", "statustext_chunks"]


def _int32_as_float(v: int) -> float:
    """An int32's bytes read as a float32 (MAVLink's bytewise parameter encoding)."""
    return struct.unpack("<f", struct.pack("<i", max(-2**31, min(2**31 - 1, v))))[0]


def _float_as_int32(raw: float) -> int:
    """Inverse of :func:`_int32_as_float` (a NaN pattern is an integer like any other)."""
    return struct.unpack("<i", struct.pack("<f", raw))[0]


def _is_inject_failure(msg: Any) -> bool:
    return msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and int(msg.command) == mav_.MAV_CMD_INJECT_FAILURE
