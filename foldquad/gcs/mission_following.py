"""Following a mission for :class:`~foldquad.gcs.client.VehicleLink`: :class:`MissionFollower` watches a
running mission (items reached, mode changes) to the landing or the hold. The whole flight
that ``foldquad-gcs fly`` and ``foldquad run`` do — upload, arm, AUTO.MISSION, follow — is
:func:`foldquad.gcs.client.fly_mission`, on the link's methods.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from foldquad.gcs.protocol import MAV_LANDED_STATE_ON_GROUND, PX4_MODE_AUTO_LOITER, PX4_MODE_POSCTL, px4_custom_mode
from foldquad.gcs.transport import Transport
from foldquad_core.mavlink2 import mavlink2
from foldquad_core.mission_wire import MissionState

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


class MissionFollower:
    """Follows a running mission on a :class:`Transport`."""

    def __init__(self, link: Transport) -> None:
        self._link = link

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
        tel = self._link.telemetry
        t0 = time.monotonic()
        start_reached = len(tel.reached)
        last_mode = tel.mode
        last_seen_seq = tel.mission_seq
        say = on_event if on_event is not None else self._link.log
        hold_modes = {px4_custom_mode(*PX4_MODE_AUTO_LOITER), px4_custom_mode(*PX4_MODE_POSCTL)}
        done = False
        last_msg_s = time.monotonic()
        next_request_s = 0.0
        while time.monotonic() - t0 < timeout_s and not (stop is not None and stop()):
            now = time.monotonic()
            if done and now >= next_request_s:
                # Streams are paced on wall time; on a faster-than-real-time vehicle the end
                # state (landed, mode, position) is asked for instead of waited for.
                self._link.request_message_nowait(mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
                self._link.request_message_nowait(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
                self._link.request_message_nowait(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
                next_request_s = now + 0.5
            msg = self._link.recv(0.2)
            if msg is None:
                if time.monotonic() - last_msg_s > self._link.timing.link_lost_s:
                    say(f"link lost: nothing from the vehicle for {self._link.timing.link_lost_s:g} s")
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
                if tel.mission_state == MissionState.COMPLETE and tel.mission_seq == last_seq:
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


__all__ = ["MissionFlight", "MissionFollower"]
