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

Telemetry log: after :meth:`GcsLink.open_tlog`, every packet received on either socket and
every packet sent is appended to a MAVProxy-format ``.tlog``
(:mod:`~firmware_model.mavlink.tlog`), flushed at least once per wall second.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from foldquad_core.signing import CheckedMAVLink, SigningState
from foldquad_core.finite import all_finite
from firmware_model.mission.commander import Commander
from firmware_model.mavlink.command_dispatch import CommandDispatcher
from firmware_model.mavlink.gcs_link_config import GcsLinkConfig, UdpLinkConfig, load_gcs_link_config
from firmware_model.mavlink.impaired_link import ClockRatio, GcsImpairmentConfig, ImpairedEndpoint
from firmware_model.mavlink.mission_protocol import MissionProtocol, MissionProtocolConfig, mavlink2
from firmware_model.mavlink.telemetry_streams import (CAPABILITIES, FLIGHT_SW_VERSION, STREAM_MESSAGE_IDS,
                                                      TelemetryStreams)
from firmware_model.mavlink.tlog import TlogWriter
from firmware_model.mission.executor import Event, EventKind, Severity
from firmware_model.mission.items import DEFAULT_FORMATION_NAMES, MissionLimits
from firmware_model.parameters import ParameterRegistry

mav_ = mavlink2

_MISSION_MESSAGES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                               "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                               "MISSION_SET_CURRENT"})
_STATUSTEXT_LEN = 50
#: Parameter groups whose change rebuilds a solver: applied between ticks, rate-limited.
DEFERRED_PARAM_GROUPS = frozenset({"attitude_mpc", "position_mpc"})
#: What is counted per sender (``summary()["senders"]``).
SENDER_COUNTERS = ("datagrams", "accepted", "bad_data", "bad_crc", "signature_rejected", "unknown_id",
                   "mavlink1", "not_for_us")
_MAX_SENDER_STATS = 64      # more senders are counted together under "other"
_MAX_ERROR_KINDS = 64       # more kinds of handler error are counted under "other"
_MAX_PARAM_LISTS = 8        # PARAM_REQUEST_LIST transfers in progress (the oldest is dropped)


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


def setpoint_violation(pos: np.ndarray | None, vel: np.ndarray | None, limits: MissionLimits) -> str:
    """Why a SET_POSITION_TARGET_LOCAL_NED position/velocity is refused ("" = within the limits).

    Non-finite values in a used field (NaN or ±inf: the spec has no "unset" here, the
    type_mask says what is ignored), a position farther than ``max_distance_from_home_m``
    horizontally or higher than ``max_altitude_m`` above home, a speed above ``max_speed_m_s``.
    """
    if pos is not None:
        if not all_finite(pos):
            return f"position {pos.tolist()} is not finite"
        if math.hypot(pos[0], pos[1]) > limits.max_distance_from_home_m:
            return (f"position {math.hypot(pos[0], pos[1]):.1f} m from home is farther than "
                    f"{limits.max_distance_from_home_m} m")
        if -pos[2] > limits.max_altitude_m:
            return f"altitude {-pos[2]:.1f} m above home is higher than {limits.max_altitude_m} m"
    if vel is not None:
        if not all_finite(vel):
            return f"velocity {vel.tolist()} is not finite"
        if float(np.linalg.norm(vel)) > limits.max_speed_m_s:
            return f"speed {float(np.linalg.norm(vel)):.1f} m/s is above {limits.max_speed_m_s} m/s"
    return ""


@dataclass
class _Peer:
    """One remote address of a link: its own parser (one sender's broken frame cannot eat another's)."""

    parser: Any
    last_wall_s: float = 0.0


@dataclass
class _Endpoint:
    name: str
    sock: socket.socket
    mav: Any                      # the encoder of this link (sequence counter, signing)
    default_remote: tuple[str, int]
    peer: tuple[str, int] | None = None
    peers: OrderedDict = field(default_factory=OrderedDict)   # addr -> _Peer, least recently heard first
    sent: int = 0
    received: int = 0
    send_errors: int = 0
    impaired: ImpairedEndpoint | None = None   # the emulated radio around the socket (None: perfect link)


@dataclass
class _RebuildJob:
    """A solver-rebuilding PARAM_SET being built, one piece per gap between ticks."""

    name: str
    index: int
    reply_to: "_Reply"
    prepared: Any = None       # the registry's PreparedSet


@dataclass(frozen=True)
class _Reply:
    """Where a reply goes: the link and the address that asked."""

    ep: _Endpoint
    addr: tuple[str, int]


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
    signing : SigningState, optional
        MAVLink 2 signing (``foldquad_core/signing.py``): everything sent is signed, unsigned,
        wrongly signed and replayed packets are dropped and counted.
    """

    def __init__(self, commander: Commander, registry: ParameterRegistry | None, config: GcsLinkConfig,
                 *, instance: int = 0, limits: MissionLimits = MissionLimits(),
                 protocol_config: MissionProtocolConfig = MissionProtocolConfig(),
                 clock: Callable[[], float] = time.monotonic, impairment: GcsImpairmentConfig | None = None,
                 impairment_clock: Callable[[], float] | None = None, seed: int = 0,
                 signing: SigningState | None = None) -> None:
        self.tlog: TlogWriter | None = None   # first: close() may run from a failed bind below
        self.commander = commander
        self.signing = signing
        self.limits = limits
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
            if signing is not None:
                signing.attach(m, link_id=len(self.endpoints))   # everything the vehicle sends is signed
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
                         "ignored_not_for_us": 0, "param_sets": 0, "bad_crc": 0, "signature_rejected": 0,
                         "unknown_id": 0, "mavlink1": 0, "peers_evicted": 0, "queue_dropped": 0,
                         "deferred_param_sets": 0, "setpoints_rejected": 0, "setup_signing_accepted": 0,
                         "setup_signing_refused": 0, "dropped_signal_lost": 0,
                         "telemetry_dropped": 0}
        #: exceptions caught per message type (or poll step), see :meth:`_guarded`
        self.handler_errors: dict[str, int] = {}
        self.senders: dict[str, dict] = {}
        self.telemetry = TelemetryStreams(self.mav, commander, self.protocol, instance=instance,
                                          rates_hz=config.stream_rates_hz, max_rate_hz=config.max_stream_rate_hz,
                                          now_s=clock())
        self.streams = self.telemetry.streams
        self._queue: deque[tuple[_Endpoint | None, Any]] = deque()
        # stream messages, sent after the replies; bounded: when replies fill the polls, the oldest
        # (stalest) telemetry goes first
        self._telemetry_queue: deque[Any] = deque(maxlen=config.max_queue)
        self.commands = CommandDispatcher(commander, self.protocol, self.telemetry, self.mav, config, self.counters,
                                          send=self._enqueue,
                                          statustext=self._queue_statustext, clock=clock,
                                          limits=limits)
        self._mission_ep: _Endpoint | None = None
        self._last_gcs_heartbeat_s: float | None = None
        self._statustext_id = 0
        self._param_lists: OrderedDict = OrderedDict()      # (link, addr) -> [reply, next index]
        self._pending_sets: dict[str, tuple[float, _Reply]] = {}
        self._last_rebuild_s = -math.inf
        self._rebuild: _RebuildJob | None = None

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

    def port_sentences(self) -> list[str]:
        """One plain sentence per link, as PX4's mavlink module prints its instances ("... on
        udp port 18570 remote port 14550"): the link's name, its bound port, where it sends
        until a ground station has spoken, the MAVLink version, the system id, signing."""
        signed = ", signed" if self.signing is not None else ""
        return [f"ground-station link {ep.name} on UDP port {ep.sock.getsockname()[1]}, remote port "
                f"{ep.default_remote[1]} (MAVLink 2, system id {self.config.system_id}{signed})"
                for ep in self.endpoints]

    def close(self) -> None:
        if self.endpoints:
            self._impairment_final = self.impairment_summary()   # what the radios did, kept for the summary
        if self.signing is not None:
            try:
                self.signing.save()
            except OSError:
                pass
        for ep in self.endpoints:
            ep.sock.close()
        self.endpoints = []
        if self.tlog is not None:
            self.tlog.close()

    def open_tlog(self, path) -> TlogWriter:
        """Log every packet in and out from now on to ``path`` (MAVProxy .tlog format)."""
        if self.tlog is not None:
            self.tlog.close()
        self.tlog = TlogWriter(path, clock=self._clock)
        return self.tlog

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
    def poll(self, *, deferred_work: bool = True) -> None:
        """Receive, handle, run timers, send what is due. Never blocks, never raises.

        ``deferred_work``: also apply one pending solver-rebuilding PARAM_SET if the rate
        limit allows (the controller process passes True right after a tick's reply, the
        moment with the most time before the next tick, and False while it waits for HIL
        input).
        """
        now = self._clock()
        imp_now = self.impairment_clock() if self._impaired else 0.0
        self.counters["polls"] += 1
        if self.signing is not None:
            self.signing.advance_clock()   # signing timestamps follow the wall clock (signing.py)
        # the commander's home moves once, when a GPS-aided EKF sets its origin: the stored mission
        # is converted again about it (MissionProtocol.follow_home) before any command of this poll
        self._guarded("poll:follow_home", self.protocol.follow_home, self.commander.home)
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
                self._receive(ep, data, addr, now)
            if ep.impaired is not None:
                for data, addr in ep.impaired.due_in(imp_now):
                    self._receive(ep, data, addr, now)
        self._guarded("poll:mission_protocol", self._poll_protocol, now)
        self._guarded("poll:events", self._poll_events, now)
        self._guarded("poll:datalink_watchdog", self._datalink_watchdog, now)
        self._guarded("poll:param_lists", self._send_param_lists)
        if deferred_work:
            self._guarded("poll:deferred_param_sets", self._apply_deferred_param_set, now)
        if self._impaired:
            self._guarded("poll:radio_rates", self._update_radio_rates, now, imp_now)
        self._guarded("poll:streams", self._poll_streams, now)
        self._guarded("poll:flush", self._flush)
        if self._impaired:
            self._guarded("poll:radios", self._pump_radios, imp_now)
        if self.tlog is not None:
            self._guarded("poll:tlog", self.tlog.flush_if_due)
        if self.signing is not None:
            self._guarded("poll:signing_state", self.signing.maybe_save, now)

    def _update_radio_rates(self, now: float, imp_now: float) -> None:
        ratio = self._clock_ratio.update(now, imp_now)
        rates = {STREAM_MESSAGE_IDS[k]: min(s.rate_hz, self.config.max_stream_rate_hz)
                 for k, s in self.streams.items() if s.rate_hz > 0}
        for ep in self.endpoints:
            if ep.impaired is not None:
                ep.impaired.update_rate_mult(rates, ratio)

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
                self._send(ep, d[1], ep.peer or ep.default_remote, telemetry=True, admitted=True)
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

    def _poll_protocol(self, now: float) -> None:
        for reply in self.protocol.poll(now):
            self._enqueue(self._mission_ep, reply)

    def _poll_events(self, now: float) -> None:
        for ev in self.commander.drain_events():
            self._on_event(ev, now)

    def _poll_streams(self, now: float) -> None:
        tq = self._telemetry_queue
        for m in self.telemetry.due(now):
            if len(tq) == tq.maxlen:
                self.counters["telemetry_dropped"] += 1
            tq.append(m)

    def _guarded(self, where: str, fn: Callable, *args: Any) -> None:
        """Run one step; an exception is counted under ``where`` (once reported) instead of ending the link."""
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - one bad message or step must not stop the vehicle
            self._handler_error(where, exc)

    def _handler_error(self, where: str, exc: BaseException) -> None:
        n = self.handler_errors.get(where, 0)
        if n == 0 and len(self.handler_errors) >= _MAX_ERROR_KINDS:
            where = "other"
            n = self.handler_errors.get(where, 0)
        self.handler_errors[where] = n + 1
        if n == 0:
            # once per kind: a flood of one bad message must not become a flood of STATUSTEXTs
            try:
                self._queue_statustext(None, f"handler error in {where}: {type(exc).__name__}: {exc}",
                                       Severity.DEBUG)
            except Exception:  # noqa: BLE001
                pass

    # -- receive -----------------------------------------------------------------------
    def _peer_for(self, ep: _Endpoint, addr: tuple[str, int], now: float) -> _Peer:
        peer = ep.peers.get(addr)
        if peer is None:
            if len(ep.peers) >= self.config.max_peers_per_link:
                ep.peers.popitem(last=False)       # forget the least recently heard sender
                self.counters["peers_evicted"] += 1
            parser = (CheckedMAVLink if self.signing is not None else mav_.MAVLink)(
                None, srcSystem=self.config.system_id, srcComponent=self.config.component_id)
            parser.robust_parsing = True
            if self.signing is not None:
                self.signing.attach(parser, sign_outgoing=False)
            peer = _Peer(parser)
            ep.peers[addr] = peer
        else:
            ep.peers.move_to_end(addr)
        peer.last_wall_s = now
        return peer

    def _sender_stats(self, ep: _Endpoint, addr: tuple[str, int]) -> dict:
        key = f"{ep.name} {addr[0]}:{addr[1]}"
        st = self.senders.get(key)
        if st is None:
            if len(self.senders) >= _MAX_SENDER_STATS:
                key = "other"
                st = self.senders.get(key)
            if st is None:
                st = dict.fromkeys(SENDER_COUNTERS, 0)
                self.senders[key] = st
        return st

    def _receive(self, ep: _Endpoint, data: bytes, addr: tuple[str, int], now: float) -> None:
        peer = self._peer_for(ep, addr, now)
        st = self._sender_stats(ep, addr)
        st["datagrams"] += 1
        try:
            msgs = peer.parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - garbage from the network must not stop the vehicle
            st["bad_data"] += 1
            self.counters["bad_data"] += 1
            return
        for msg in msgs:
            kind = self._classify(msg)
            if kind is not None:
                st[kind] += 1
                self.counters[kind if kind in self.counters else "bad_data"] += 1
                continue
            if self.tlog is not None and (not self._signal_lost() or _is_inject_failure(msg)):
                self.tlog.write(msg.get_msgbuf())   # every valid packet the vehicle heard
            if msg.get_srcSystem() == self.config.system_id and msg.get_srcComponent() == self.config.component_id:
                continue   # our own echo (e.g. a loopback test)
            if not self._for_us(msg):
                st["not_for_us"] += 1
                self.counters["ignored_not_for_us"] += 1
                continue
            if self._signal_lost() and not _is_inject_failure(msg):
                # injected SYSTEM_MAVLINK_SIGNAL OFF: the radio hears nothing
                # (except the failure injector's own command, so OK can end it)
                self.counters["dropped_signal_lost"] += 1
                continue
            v1 = msg.get_msgbuf()[0] == mav_.PROTOCOL_MARKER_V1
            if v1:
                st["mavlink1"] += 1
                self.counters["mavlink1"] += 1
            if getattr(msg, "_signed", False):
                self.signing.counters.accepted_signed += 1
            st["accepted"] += 1
            ep.received += 1
            self.counters["received"] += 1
            # Telemetry follows the last sender of a valid packet for us: MAVLink 2, or MAVLink 1
            # on an unsigned link (MAVProxy's first heartbeats are MAVLink 1 until it hears us).
            if not v1 or self.signing is None:
                ep.peer = addr
            reply_to = _Reply(ep, addr)
            try:
                self._handle(reply_to, msg, now)
            except Exception as exc:  # noqa: BLE001 - counted per message type, the link goes on
                self._handler_error(msg.get_type(), exc)

    def _classify(self, msg: Any) -> str | None:
        """Why a parsed packet is dropped (a SENDER_COUNTERS key), or None to handle it."""
        t = msg.get_type()
        if t == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "CRC" in reason:
                return "bad_crc"
            if "signature" in reason:
                return "signature_rejected"
            return "bad_data"
        if t.startswith("UNKNOWN"):
            return "unknown_id"
        return None

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.system_id) and tc in (0, self.config.component_id)

    def _handle(self, ep: _Reply, msg: Any, now: float) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.type == mav_.MAV_TYPE_GCS or msg.autopilot == mav_.MAV_AUTOPILOT_INVALID:
                self._last_gcs_heartbeat_s = now
                if self.commander.datalink_lost:
                    self.commander.on_datalink_regained()
            return
        if t in _MISSION_MESSAGES:
            self._mission_ep = ep
            for reply in self.protocol.handle_message(msg, now):
                self._enqueue(ep, reply)
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands.on_command(ep, msg, now)
        elif t == "PARAM_REQUEST_LIST":
            if self.registry is not None:
                key = (ep.ep.name, ep.addr)
                self._param_lists.pop(key, None)
                if len(self._param_lists) >= _MAX_PARAM_LISTS:
                    self._param_lists.popitem(last=False)
                self._param_lists[key] = [ep, 0]      # sent over the next polls (bounded)
        elif t == "PARAM_REQUEST_READ":
            if self.registry is not None:
                i = msg.param_index
                if i < 0:
                    i = self.registry.index(_param_id(msg.param_id))
                if i is not None and 0 <= i < len(self.registry):
                    self._enqueue(ep, self._param_value(i))
        elif t == "PARAM_SET":
            if self.registry is not None:
                self._on_param_set(ep, msg)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg)
        elif t == "SETUP_SIGNING":
            self._on_setup_signing(ep, msg)

    def _on_setup_signing(self, ep: _Reply, msg: Any) -> None:
        # Reaching here with a key means the packet passed the signature check with the current key.
        if self.signing is None or not getattr(msg, "_signed", False):
            self.counters["setup_signing_refused"] += 1
            self._queue_statustext(ep, "SETUP_SIGNING refused: signing is not enabled on this vehicle "
                                       "(start foldquad-fc with --signing-passphrase-file)", Severity.WARNING)
            return
        key = bytes(msg.secret_key)
        if not any(key):
            self.counters["setup_signing_refused"] += 1
            self._queue_statustext(ep, "SETUP_SIGNING refused: signing cannot be switched off over the link",
                                   Severity.WARNING)
            return
        self.signing.change_key(key, int(msg.initial_timestamp))
        self.counters["setup_signing_accepted"] += 1
        self._queue_statustext(None, "signing key changed (SETUP_SIGNING)", Severity.NOTICE)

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

    def _on_param_set(self, ep: _Reply, msg: Any) -> None:
        name = _param_id(msg.param_id)
        i = self.registry.index(name)
        if i is None:
            self._queue_statustext(ep, f"param {name!r}: no such parameter", Severity.WARNING)
            return
        self.counters["param_sets"] += 1
        spec = self.registry.spec(i)
        raw = float(msg.param_value)
        value = float(_float_as_int32(raw)) if spec.type == "INT32" else raw
        if spec.group in DEFERRED_PARAM_GROUPS:
            reason = self.registry.check(name, value)
            if not reason:
                # A QP rebuild: built in pieces between ticks, then swapped in, at most one per
                # rebuild_min_interval_s (the latest value of each parameter wins); the echo follows
                # once it is applied.
                self._pending_sets.pop(name, None)
                self._pending_sets[name] = (value, ep)
                return
        self._apply_param_set(ep, name, i, value)

    def _apply_param_set(self, ep: _Reply, name: str, index: int, value: float) -> None:
        res = self.registry.set(name, value)
        if not res.accepted:
            self._queue_statustext(None, f"param rejected: {res.reason}", Severity.WARNING)
        # The echo carries the value in force: the new one, or the old one after a rejection.
        self._enqueue(ep, self._param_value(index))

    def _apply_deferred_param_set(self, now: float) -> None:
        """One solver rebuild at a time, built in pieces on this thread between ticks.

        A whole MPC build takes a few milliseconds (tests/test_parameters.py prints it), so
        each call does one piece of it (one formation's condensed QP, the position QP, the
        solver set-up: :meth:`PreparedSet.build_step`, at most ~2 ms) and a later call swaps
        it in. The controller process calls this right after a tick's reply, so a piece never
        delays a tick, and nothing else runs in the controller's interpreter (a worker thread
        held the GIL and the CPU from the tick: the soak's deadline misses).
        """
        job = self._rebuild
        if job is not None:
            if not job.prepared.built:
                try:
                    job.prepared.build_step()
                except BaseException:
                    self._rebuild = None                 # counted by the catch-all; the old MPC stays
                    raise
                return
            self._rebuild = None
            res = job.prepared.commit()
            self.counters["deferred_param_sets"] += 1
            if not res.accepted:
                self._queue_statustext(None, f"param rejected: {res.reason}", Severity.WARNING)
            self._enqueue(job.reply_to, self._param_value(job.index))
            return
        if not self._pending_sets or now - self._last_rebuild_s < self.config.rebuild_min_interval_s:
            return
        name = next(iter(self._pending_sets))
        value, ep = self._pending_sets.pop(name)
        self._last_rebuild_s = now
        # validated and started here; its first piece is built at the next call
        self._rebuild = _RebuildJob(name, self.registry.index(name), ep, self.registry.prepare_set(name, value))

    @property
    def rebuild_running(self) -> bool:
        """True while a solver rebuild is in progress (being built or waiting for its swap)."""
        return self._rebuild is not None

    def wait_deferred_work(self, max_pieces: int = 1000) -> bool:
        """Build every piece of a rebuild in progress now (tests; the vehicle never does).

        The swap still waits for the next poll with deferred work. Returns True when nothing
        is left to build.
        """
        job = self._rebuild
        if job is None:
            return True
        for _ in range(max_pieces):
            if job.prepared.build_step():
                return True
        return False

    def _send_param_lists(self) -> None:
        budget = self.config.param_values_per_poll
        while self._param_lists and budget > 0:
            key, entry = next(iter(self._param_lists.items()))
            ep, i = entry
            n = len(self.registry)
            while i < n and budget > 0:
                self._enqueue(ep, self._param_value(i))
                i += 1
                budget -= 1
            if i >= n:
                del self._param_lists[key]
            else:
                entry[1] = i

    # -- offboard ----------------------------------------------------------------------
    def _on_setpoint(self, msg: Any) -> None:
        if msg.coordinate_frame != mav_.MAV_FRAME_LOCAL_NED:
            self._queue_statustext(None, f"SET_POSITION_TARGET_LOCAL_NED: frame {msg.coordinate_frame} not "
                                         f"supported (use LOCAL_NED = 1)", Severity.WARNING)
            return
        mask = int(msg.type_mask)
        pos = None if mask & 0b111 else np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = None if mask & 0b111000 else np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        why = setpoint_violation(pos, vel, self.limits)
        if why:
            self.counters["setpoints_rejected"] += 1
            if self.counters["setpoints_rejected"] == 1 or self.counters["setpoints_rejected"] % 100 == 0:
                self._queue_statustext(None, f"SET_POSITION_TARGET_LOCAL_NED rejected: {why}", Severity.WARNING)
            return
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
            self._enqueue(ep, self.mav.statustext_encode(int(severity), chunks[0], 0, 0))
            return
        self._statustext_id = self._statustext_id % 65535 + 1
        for i, c in enumerate(chunks):
            self._enqueue(ep, self.mav.statustext_encode(int(severity), c, self._statustext_id, i))

    # -- watchdog ----------------------------------------------------------------------
    def _datalink_watchdog(self, now: float) -> None:
        last = self._last_gcs_heartbeat_s
        if last is not None and not self.commander.datalink_lost and now - last > self.datalink_loss_timeout_s:
            self.commander.on_datalink_lost(now - last)

    # -- send ---------------------------------------------------------------------------
    def _enqueue(self, target: "_Reply | None", msg: Any) -> None:
        """Queue a message: ``target`` None = every link (to its telemetry peer), else a reply to the asker.

        The queue is bounded (``max_queue``): beyond it, messages are dropped and counted, so
        a flood of requests costs a bounded amount of memory and never delays the streams
        by more than ``max_queue / max_sends_per_poll`` polls.
        """
        if len(self._queue) >= self.config.max_queue:
            self.counters["queue_dropped"] += 1
            return
        self._queue.append((target, msg))

    def _flush(self) -> None:
        """Replies first, then telemetry, at most ``max_sends_per_poll`` messages per poll; an eighth
        of the polls' budget is kept for waiting telemetry, so a flood of requests cannot starve
        the heartbeat."""
        q, tq = self._queue, self._telemetry_queue
        self.counters["queue_peak"] = max(self.counters["queue_peak"], len(q) + len(tq))
        budget = self.config.max_sends_per_poll
        reply_budget = budget - (max(1, budget // 8) if tq else 0)
        for _ in range(min(len(q), reply_budget)):
            target, msg = q.popleft()
            budget -= 1
            if target is None:
                for ep in self.endpoints:
                    self._send(ep, msg, ep.peer or ep.default_remote)
            elif target.ep in self.endpoints:
                self._send(target.ep, msg, target.addr)
        for _ in range(min(len(tq), budget)):
            msg = tq.popleft()
            for ep in self.endpoints:
                self._send(ep, msg, ep.peer or ep.default_remote, telemetry=True)

    def _send(self, ep: _Endpoint, msg: Any, addr: tuple[str, int], *, telemetry: bool = False,
              admitted: bool = False) -> None:
        r = ep.impaired
        if r is not None:
            now = self.impairment_clock()
            mid = type(msg).id
            # decided before packing: a message that does not go spends no sequence number
            if telemetry and not admitted and not r.admit_telemetry(mid, msg, now):
                return
            buf = msg.pack(ep.mav)
            ep.mav.seq = (ep.mav.seq + 1) % 256
            r.send(buf, addr, now, msg_id=mid, telemetry=telemetry)
            ep.sent += 1
            self.counters["sent"] += 1
            if self.tlog is not None:
                self.tlog.write(buf)   # what the vehicle sent; the radio may still lose it
            return
        buf = msg.pack(ep.mav)
        ep.mav.seq = (ep.mav.seq + 1) % 256
        try:
            ep.sock.sendto(buf, addr)
        except OSError:
            # nobody listening (ICMP unreachable) or a full buffer: telemetry is best effort
            ep.send_errors += 1
            self.counters["send_errors"] += 1
            return
        ep.sent += 1
        self.counters["sent"] += 1
        if self.tlog is not None:
            self.tlog.write(buf)

    def send_now(self, msg: Any) -> None:
        """Queue a message for every link (used by the process, e.g. a final heartbeat)."""
        self._queue.append((None, msg))

    def summary(self) -> dict:
        """What the link saw, for ``fc_summary.json`` (``foldquad run`` merges it into summary.json)."""
        out = {"counters": dict(self.counters), "handler_errors": dict(self.handler_errors),
               "senders": {k: dict(v) for k, v in self.senders.items()},
               "signing": None if self.signing is None else self.signing.counters.as_dict(),
               "queue_len": len(self._queue), "dedupe_entries": self.commands.dedupe_entries,
               "pending_param_sets": len(self._pending_sets)}
        return out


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
