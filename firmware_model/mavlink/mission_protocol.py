"""Vehicle side of the MAVLink mission protocol, as a socket-free state machine.

:class:`MissionProtocol` takes the pymavlink messages the vehicle received plus the
current *wall* time (``now_s``, injected by the caller) and returns the pymavlink
messages to send, built with the vehicle's ``MAVLink`` instance (system 1, component 1);
:meth:`MissionProtocol.poll` drives timeouts and retries. The caller sends each
returned message with ``mav.send(msg)``. Timers count wall time, never simulation time:
a ground station's retries run on its own clock, whatever the simulation speed.

Operations (https://mavlink.io/en/services/mission.html, PX4 behaviour where the spec
leaves a choice):

* Upload: MISSION_COUNT → MISSION_REQUEST_INT(seq) for each item → MISSION_ITEM_INT
  (legacy MISSION_ITEM accepted too) → MISSION_ACK. Each item is validated on arrival
  (:func:`~firmware_model.mission.items.validate_item`; the wire item and its
  MISSION_ITEM(_INT) conversions are :mod:`foldquad_core.mission_wire`); the first bad one ends the
  transfer with its MAV_MISSION_RESULT. Only a complete, valid upload replaces the
  stored mission, in one assignment, then ``on_mission_accepted(mission)`` is called;
  a rejected, cancelled or abandoned upload leaves the previous mission untouched.
  COUNT 0 clears the mission. More than ``limits.max_items`` → NO_SPACE.
* Re-requests: no item ``item_timeout_s`` after a request → the request is repeated, up
  to ``max_retries`` times, then the upload is abandoned with MISSION_ACK
  OPERATION_CANCELLED. An item ahead of the expected seq → the expected seq is
  re-requested at once, and after ``max_retries`` such items in a row the upload ends
  with INVALID_SEQUENCE. An item already received (behind the expected seq) is a
  duplicate caused by a repeated request crossing the answer: it is ignored, since
  answering every duplicate would keep the extra request in flight forever.
  A ground station that repeats MISSION_COUNT before any item arrived (it missed our
  first request) gets the first request again. If the final MISSION_ACK is lost and
  the ground station repeats the last item, the same ACK is repeated.
* Download: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT(seq) → the stored
  wire item as MISSION_ITEM_INT (legacy MISSION_REQUEST is also answered with
  MISSION_ITEM_INT, since the stored item may need its integer coordinates); the
  ground station's MISSION_ACK ends it. Requests are served from the stored mission
  in any state, so a slow client never finds the vehicle "busy".
* Clear: MISSION_CLEAR_ALL → empty mission, MISSION_ACK ACCEPTED.
* Set current: MISSION_SET_CURRENT → MISSION_CURRENT; the COMMAND form
  (MAV_CMD_DO_SET_MISSION_CURRENT) is handled by the command layer through
  :meth:`MissionProtocol.set_current`.
* Geofence and rally plans are not stored: REQUEST_LIST for them answers COUNT 0, an
  upload of COUNT 0 or a clear is ACCEPTED, an upload with items is UNSUPPORTED.

Replies go to the system/component that sent the request. Messages addressed to
another system or component are ignored; component 0 (broadcast) and 190
(MAV_COMP_ID_MISSIONPLANNER) are accepted, as PX4 does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

from foldquad_core.geo import HomePosition
from foldquad_core.mission_wire import (  # noqa: F401 (the wire conversions, re-exported for the vehicle)
    DEFAULT_FORMATION_NAMES,
    MissionResult,
    MissionState,
    MissionType,
    RawMissionItem,
    item_int_message,
    raw_item_from_message,
)
from firmware_model.mission.items import (
    Mission,
    MissionLimits,
    MissionRejection,
    validate_item,
    validate_mission,
)

from foldquad_core.mavlink2 import mavlink2

#: MISSION_CURRENT.total when the vehicle holds no mission (MAVLink: UINT16_MAX).
TOTAL_NO_MISSION = 65535
_ACCEPTED_TARGET_COMPONENTS_EXTRA = (0, mavlink2.MAV_COMP_ID_MISSIONPLANNER)


@dataclass(frozen=True)
class MissionProtocolConfig:
    """Timing of the vehicle side of the protocol (wall-clock seconds).

    Attributes
    ----------
    item_timeout_s : float
        Re-request an item if it has not arrived this long after the request, s.
        0.25 s is the MAVLink per-item default; with ``max_retries`` = 5 an upload is
        abandoned after 1.5 s of silence (the spec's 1500 ms default timeout).
    max_retries : int
        Re-requests (or out-of-order items in a row) tolerated per item.
    download_timeout_s : float
        A download with no request for this long is considered over (bookkeeping
        only: requests are served in any state), s. 3 s covers MAVSDK's 5 × 0.5 s.
    ack_repeat_window_s : float
        How long after an upload the final MISSION_ACK is repeated if the ground
        station repeats the last item, s. PX4 repeats it until the next transfer; the
        window only bounds it, and must outlast a client's retries on a lossy link
        (foldquad-gcs 5 x 1.5 s after the first try: 3 s was too short, measured in the
        soak at 10 % loss — the first repeat was lost, the second came 3.01 s late).
    """

    item_timeout_s: float = 0.25
    max_retries: int = 5
    download_timeout_s: float = 3.0
    ack_repeat_window_s: float = 15.0

    def __post_init__(self) -> None:
        for name in ("item_timeout_s", "download_timeout_s", "ack_repeat_window_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"MissionProtocolConfig.{name} must be a finite number > 0 (got {v!r})")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"MissionProtocolConfig.max_retries must be an integer >= 0 "
                             f"(got {self.max_retries!r})")


@dataclass
class MissionProtocolStats:
    """Event counters (a snapshot is returned by :attr:`MissionProtocol.stats`)."""

    uploads_accepted: int = 0
    uploads_rejected: int = 0
    uploads_abandoned: int = 0
    uploads_cancelled_by_gcs: int = 0
    uploads_restarted: int = 0
    uploads_denied_busy: int = 0
    item_timeouts: int = 0
    sequence_errors: int = 0
    duplicate_items: int = 0
    acks_repeated: int = 0
    downloads_started: int = 0
    downloads_completed: int = 0
    downloads_timed_out: int = 0
    items_sent: int = 0
    bad_requests: int = 0
    clears: int = 0
    set_current_rejected: int = 0
    ignored_messages: int = 0


# --------------------------------------------------------------------------------------
# Message builders (pure; the item conversions are foldquad_core.mission_wire)
# --------------------------------------------------------------------------------------
def build_mission_current(mav: mavlink2.MAVLink, seq: int, total: int,
                          mission_state: MissionState = MissionState.UNKNOWN,
                          mission_mode: int = 0) -> Any:
    """MISSION_CURRENT (streamed ~1 Hz, and the answer to MISSION_SET_CURRENT).

    Parameters
    ----------
    seq : int
        Current item.
    total : int
        Number of items; :data:`TOTAL_NO_MISSION` when there is none.
    mission_state : MissionState
        Progress of the mission.
    mission_mode : int
        0 unknown, 1 the vehicle is in mission mode, 2 it is not (suspended).
    """
    return mav.mission_current_encode(seq, total, int(mission_state), mission_mode)


def build_mission_item_reached(mav: mavlink2.MAVLink, seq: int) -> Any:
    """MISSION_ITEM_REACHED, broadcast when the executor reaches item ``seq``."""
    return mav.mission_item_reached_encode(seq)


# --------------------------------------------------------------------------------------
# State machine
# --------------------------------------------------------------------------------------
Partner = tuple[int, int]


@dataclass
class _Upload:
    partner: Partner
    mission_type: int
    count: int
    items: list[RawMissionItem]
    deadline_s: float
    timeout_retries: int = 0
    sequence_errors: int = 0


@dataclass
class _Download:
    partner: Partner
    deadline_s: float


@dataclass(frozen=True)
class _LastAck:
    partner: Partner
    count: int
    result: MissionResult
    mission_type: int
    expires_s: float


class MissionProtocol:
    """Vehicle side of the mission protocol (upload, download, clear, set current).

    Parameters
    ----------
    mav : MAVLink
        The vehicle's pymavlink ``MAVLink`` instance (its ``srcSystem``/``srcComponent``
        are the vehicle ids, 1/1); used only to build messages.
    home : HomePosition
        NED origin the uploaded items are converted about (:meth:`follow_home` moves it).
    limits : MissionLimits
        Vehicle limits checked on upload.
    formation_names : sequence of str
        Formations in the index order of the formation-change command.
    config : MissionProtocolConfig
        Timeouts and retries.
    on_mission_accepted : callable, optional
        Called with the new :class:`Mission` after an upload, a COUNT 0 or a clear.
    on_current_changed : callable, optional
        Called with the new current seq after a (GCS-requested) set-current.
    mission_check : callable, optional
        Called with a complete, valid upload before it is accepted; a returned
        :class:`MissionRejection` refuses it (the geofence: the commander's
        ``check_mission_geofence``), None accepts it.
    mission : Mission, optional
        Initial mission (default: empty).
    """

    def __init__(self, mav: mavlink2.MAVLink, *, home: HomePosition,
                 limits: MissionLimits = MissionLimits(),
                 formation_names: Sequence[str] = DEFAULT_FORMATION_NAMES,
                 config: MissionProtocolConfig = MissionProtocolConfig(),
                 on_mission_accepted: Callable[[Mission], None] | None = None,
                 on_current_changed: Callable[[int], None] | None = None,
                 mission_check: Callable[[Mission], MissionRejection | None] | None = None,
                 mission: Mission | None = None) -> None:
        self._mav = mav
        self._home = home
        self._limits = limits
        self._formation_names = tuple(formation_names)
        self._config = config
        self._on_mission_accepted = on_mission_accepted
        self._on_current_changed = on_current_changed
        self._mission_check = mission_check
        self._mission = mission if mission is not None else Mission.empty(home)
        self._current_seq = 0
        self._upload: _Upload | None = None
        self._download: _Download | None = None
        self._last_ack: _LastAck | None = None
        self._stats = MissionProtocolStats()
        #: The most recent refusal (rejected, cancelled or abandoned upload), for logs.
        self.last_rejection: MissionRejection | None = None
        self._handlers: dict[str, Callable[[Any, Partner, float], list[Any]]] = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current,
        }

    def follow_home(self, home: HomePosition) -> None:
        """The local frame's origin is now ``home`` (a GPS-aided EKF has set its origin).

        Later uploads are converted about it, and the stored mission's items — global
        positions — are converted again, so that the local positions flown are where the
        items are on the map in the estimate's frame. A stored mission that no longer passes
        the checks about the new home is dropped (cleared, ``last_rejection`` says why).
        """
        if home is self._home or home == self._home:
            return
        self._home = home
        m = self._mission
        if m.count == 0:
            self._mission = Mission.empty(home)
            return
        outcome = validate_mission(m.raw_items, self._limits, home, self._formation_names)
        if isinstance(outcome, Mission) and self._mission_check is not None:
            outcome = self._mission_check(outcome) or outcome
        if isinstance(outcome, Mission):
            seq = self._current_seq
            self._install(outcome)
            self._current_seq = seq
        else:
            self.last_rejection = outcome
            self._install(Mission.empty(home))

    # -- public state ---------------------------------------------------------------
    @property
    def home(self) -> HomePosition:
        """The home the items are converted about."""
        return self._home

    @property
    def mission(self) -> Mission:
        """The stored (accepted) mission."""
        return self._mission

    @property
    def current_seq(self) -> int:
        """The current mission item."""
        return self._current_seq

    @property
    def upload_in_progress(self) -> bool:
        """True while an upload is being received."""
        return self._upload is not None

    @property
    def download_in_progress(self) -> bool:
        """True while a ground station is reading the mission."""
        return self._download is not None

    @property
    def stats(self) -> MissionProtocolStats:
        """A snapshot of the event counters."""
        return replace(self._stats)

    # -- entry points ---------------------------------------------------------------
    def handle_message(self, msg: Any, now_s: float) -> list[Any]:
        """Process one received message.

        Parameters
        ----------
        msg : pymavlink message
            Any received message; those not part of the mission protocol, or addressed
            to another system/component, are ignored.
        now_s : float
            Current wall-clock time, s (any monotonic origin).

        Returns
        -------
        list of pymavlink messages
            To be sent with ``mav.send`` in order.
        """
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return []
        if not self._addressed_to_us(msg):
            self._stats.ignored_messages += 1
            return []
        return handler(msg, (msg.get_srcSystem(), msg.get_srcComponent()), now_s)

    def poll(self, now_s: float) -> list[Any]:
        """Drive timeouts: re-request a missing item, or abandon a stalled upload.

        Call it regularly (every 10–50 ms) with the wall-clock time.
        """
        out: list[Any] = []
        up = self._upload
        if up is not None and now_s >= up.deadline_s:
            if up.timeout_retries < self._config.max_retries:
                up.timeout_retries += 1
                self._stats.item_timeouts += 1
                up.deadline_s = now_s + self._config.item_timeout_s
                out.append(self._request(up))
            else:
                self._upload = None
                self._stats.uploads_abandoned += 1
                self.last_rejection = MissionRejection(
                    MissionResult.OPERATION_CANCELLED, len(up.items),
                    f"item {len(up.items)} not received after {self._config.max_retries} re-requests")
                out.append(self._ack(up.partner, MissionResult.OPERATION_CANCELLED, up.mission_type))
        dl = self._download
        if dl is not None and now_s >= dl.deadline_s:
            self._download = None
            self._stats.downloads_timed_out += 1
        return out

    def set_current(self, seq: int, *, notify: bool = True) -> bool:
        """Make ``seq`` the current item (MISSION_SET_CURRENT, MAV_CMD_DO_SET_MISSION_CURRENT).

        Parameters
        ----------
        seq : int
            Item to make current.
        notify : bool
            Call ``on_current_changed`` (False when the executor itself advances).

        Returns
        -------
        bool
            False (and nothing changed) if ``seq`` is not an item of the stored mission.
        """
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < self._mission.count:
            return False
        self._current_seq = seq
        if notify and self._on_current_changed is not None:
            self._on_current_changed(seq)
        return True

    def mission_current_message(self, mission_state: MissionState | None = None,
                                mission_mode: int = 0) -> Any:
        """MISSION_CURRENT for the stored mission and current item.

        ``mission_state`` defaults to NO_MISSION for an empty mission and UNKNOWN
        otherwise (only the executor knows whether the mission runs).
        """
        if self._mission.count == 0:
            return build_mission_current(self._mav, 0, TOTAL_NO_MISSION,
                                         MissionState.NO_MISSION if mission_state is None else mission_state,
                                         mission_mode)
        return build_mission_current(self._mav, self._current_seq, self._mission.count,
                                     MissionState.UNKNOWN if mission_state is None else mission_state,
                                     mission_mode)

    def mission_item_reached_message(self, seq: int) -> Any:
        """MISSION_ITEM_REACHED for item ``seq``."""
        return build_mission_item_reached(self._mav, seq)

    # -- helpers --------------------------------------------------------------------
    def _addressed_to_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return (ts in (0, self._mav.srcSystem)
                and (tc == self._mav.srcComponent or tc in _ACCEPTED_TARGET_COMPONENTS_EXTRA))

    def _ack(self, partner: Partner, result: MissionResult, mission_type: int) -> Any:
        return self._mav.mission_ack_encode(partner[0], partner[1], int(result), int(mission_type))

    def _request(self, up: _Upload) -> Any:
        return self._mav.mission_request_int_encode(up.partner[0], up.partner[1], len(up.items),
                                                    up.mission_type)

    def _install(self, mission: Mission) -> None:
        # one assignment: the executor never sees a half-written mission
        self._mission = mission
        self._current_seq = 0
        if self._on_mission_accepted is not None:
            self._on_mission_accepted(mission)

    def _finish_upload(self, now_s: float, outcome: Mission | MissionRejection, seq: int) -> list[Any]:
        """End the upload on item ``seq`` with ``outcome`` and build its MISSION_ACK."""
        up = self._upload
        assert up is not None
        self._upload = None
        if isinstance(outcome, Mission):
            self._install(outcome)
            result = MissionResult.ACCEPTED
            self._stats.uploads_accepted += 1
        else:
            result = outcome.result
            self.last_rejection = outcome
            self._stats.uploads_rejected += 1
        if seq == up.count - 1:
            # only the last item can be repeated by a GCS that missed the final ACK
            self._last_ack = _LastAck(up.partner, up.count, result, up.mission_type,
                                      now_s + self._config.ack_repeat_window_s)
        return [self._ack(up.partner, result, up.mission_type)]

    def _cancel_upload_from(self, partner: Partner) -> None:
        if self._upload is not None and self._upload.partner == partner:
            self._upload = None
            self._stats.uploads_cancelled_by_gcs += 1

    # -- handlers -------------------------------------------------------------------
    def _on_count(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        mission_type = int(msg.mission_type)
        count = int(msg.count)
        if mission_type != MissionType.MISSION:
            if mission_type in (MissionType.FENCE, MissionType.RALLY) and count == 0:
                return [self._ack(partner, MissionResult.ACCEPTED, mission_type)]
            return [self._ack(partner, MissionResult.UNSUPPORTED, mission_type)]
        up = self._upload
        if up is not None:
            if up.partner != partner:
                self._stats.uploads_denied_busy += 1
                return [self._ack(partner, MissionResult.DENIED, mission_type)]
            if count == up.count and not up.items:
                # the ground station repeats COUNT because our first request was lost
                up.deadline_s = now_s + self._config.item_timeout_s
                return [self._request(up)]
            self._stats.uploads_restarted += 1
            self._upload = None
        if self._download is not None and self._download.partner == partner:
            self._download = None
        if count == 0:
            self._install(Mission.empty(self._home))
            self._stats.uploads_accepted += 1
            return [self._ack(partner, MissionResult.ACCEPTED, mission_type)]
        if count > self._limits.max_items:
            self._stats.uploads_rejected += 1
            self.last_rejection = MissionRejection(
                MissionResult.NO_SPACE, None, f"{count} items exceed max_items={self._limits.max_items}")
            return [self._ack(partner, MissionResult.NO_SPACE, mission_type)]
        self._upload = _Upload(partner, mission_type, count, [], now_s + self._config.item_timeout_s)
        return [self._request(self._upload)]

    def _on_item(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        mission_type = int(getattr(msg, "mission_type", 0) or 0)
        seq = int(msg.seq)
        up = self._upload
        if up is None or up.partner != partner or up.mission_type != mission_type:
            last = self._last_ack
            if (last is not None and last.partner == partner and last.mission_type == mission_type
                    and seq == last.count - 1 and now_s <= last.expires_s):
                # our final ACK was lost and the ground station repeats its last item
                self._stats.acks_repeated += 1
                return [self._ack(partner, last.result, mission_type)]
            self._stats.ignored_messages += 1
            return []
        expected = len(up.items)
        if seq < expected:
            self._stats.duplicate_items += 1
            return []
        if seq > expected:
            up.sequence_errors += 1
            self._stats.sequence_errors += 1
            if up.sequence_errors > self._config.max_retries:
                return self._finish_upload(now_s, MissionRejection(
                    MissionResult.INVALID_SEQUENCE, seq,
                    f"expected item {expected}, got {seq} ({up.sequence_errors} times in a row)"), seq)
            up.deadline_s = now_s + self._config.item_timeout_s
            return [self._request(up)]
        raw = raw_item_from_message(msg)
        checked = validate_item(raw, mission_count=up.count, limits=self._limits, home=self._home,
                                formation_names=self._formation_names)
        if isinstance(checked, MissionRejection):
            return self._finish_upload(now_s, checked, seq)
        up.items.append(raw)
        # progress: the retry budgets are per item
        up.timeout_retries = 0
        up.sequence_errors = 0
        if len(up.items) < up.count:
            up.deadline_s = now_s + self._config.item_timeout_s
            return [self._request(up)]
        outcome = validate_mission(up.items, self._limits, self._home, self._formation_names)
        if isinstance(outcome, Mission) and self._mission_check is not None:
            outcome = self._mission_check(outcome) or outcome
        return self._finish_upload(now_s, outcome, seq)

    def _on_request_list(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        mission_type = int(msg.mission_type)
        if mission_type != MissionType.MISSION:
            # no geofence / rally points stored: an empty list is the clean answer
            return [self._mav.mission_count_encode(partner[0], partner[1], 0, mission_type)]
        self._cancel_upload_from(partner)
        count = self._mission.count
        if count > 0:
            self._download = _Download(partner, now_s + self._config.download_timeout_s)
            self._stats.downloads_started += 1
        return [self._mav.mission_count_encode(partner[0], partner[1], count, mission_type)]

    def _on_request(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        mission_type = int(msg.mission_type)
        seq = int(msg.seq)
        if mission_type != MissionType.MISSION or seq >= self._mission.count:
            self._stats.bad_requests += 1
            if self._download is not None and self._download.partner == partner:
                self._download = None
            return [self._ack(partner, MissionResult.INVALID_SEQUENCE, mission_type)]
        if self._download is not None and self._download.partner == partner:
            self._download.deadline_s = now_s + self._config.download_timeout_s
        self._stats.items_sent += 1
        return [item_int_message(self._mav, self._mission.raw_items[seq], partner[0], partner[1],
                                 current=(seq == self._current_seq))]

    def _on_ack(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        mission_type = int(msg.mission_type)
        up = self._upload
        if up is not None and up.partner == partner and up.mission_type == mission_type:
            # the ground station gave up on its upload
            self._upload = None
            self._stats.uploads_cancelled_by_gcs += 1
            self.last_rejection = MissionRejection(
                MissionResult.OPERATION_CANCELLED, len(up.items),
                f"ground station ended the upload with MISSION_ACK type {int(msg.type)}")
            return []
        dl = self._download
        if dl is not None and dl.partner == partner and mission_type == MissionType.MISSION:
            self._download = None
            self._stats.downloads_completed += 1
            return []
        self._stats.ignored_messages += 1
        return []

    def _on_clear_all(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        mission_type = int(msg.mission_type)
        if mission_type in (MissionType.MISSION, MissionType.ALL):
            self._cancel_upload_from(partner)
            self._install(Mission.empty(self._home))
            self._stats.clears += 1
            return [self._ack(partner, MissionResult.ACCEPTED, mission_type)]
        if mission_type in (MissionType.FENCE, MissionType.RALLY):
            return [self._ack(partner, MissionResult.ACCEPTED, mission_type)]
        return [self._ack(partner, MissionResult.UNSUPPORTED, mission_type)]

    def _on_set_current(self, msg: Any, partner: Partner, now_s: float) -> list[Any]:
        if not self.set_current(int(msg.seq)):
            self._stats.set_current_rejected += 1
        return [self.mission_current_message()]
