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

Rooms
-----
:class:`VehicleLink` is split as MAVSDK splits its plugins; each method below lives in one
of them and the link forwards to it (same name, same signature):

===============================  =======================================================
:mod:`~foldquad.gcs.transport`   connection, heartbeat, receiving, ``command`` /
                                 ``command_int``, modes, message requests, ``require``
:mod:`~foldquad.gcs.actions`     ``link.action``: arm, take-off, land, RTL, start, hold,
                                 goto, formation, arm angles
:mod:`~foldquad.gcs.telemetry_waits`  ``link.waits``: landed, position, vehicle time,
                                 actuator recording
:mod:`~foldquad.gcs.mission_transfer`  ``link.mission_transfer``: upload, download, clear
:mod:`~foldquad.gcs.mission_following`  ``link.mission_follower``: follow a running
                                 mission (:func:`fly_mission` here: the whole flight)
:mod:`~foldquad.gcs.params`      ``link.params``: get, set, list
===============================  =======================================================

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

import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from foldquad.gcs.actions import ARMABLE_TIMEOUT_S, Action, airframe_formations, wait_armable
from foldquad.gcs.mission_following import MissionFlight, MissionFollower
from foldquad.gcs.mission_transfer import MissionTransfer
from foldquad.gcs.params import ParamValue, Params
from foldquad.gcs.protocol import (DEFAULT_URL, EXIT_NO_ANSWER, EXIT_REJECTED, FORCE_ARM_MAGIC, PX4_MODE_AUTO_MISSION,
                                   GcsError, mission_result_name)
from foldquad.gcs.telemetry_waits import ActuatorSample, TelemetryWaits
from foldquad.gcs.transport import CommandAck, LinkTiming, Transport
from foldquad_core.mavlink2 import mavlink2
from foldquad_core.mission_wire import MissionResult, RawMissionItem
from foldquad_core.signing import SigningState

_F = TypeVar("_F", bound=Callable[..., Any])


def _doc_of(implementation: Callable[..., Any]) -> Callable[[_F], _F]:
    """Give a forwarding method the docstring of the plugin method it calls."""
    def give(method: _F) -> _F:
        method.__doc__ = implementation.__doc__
        return method
    return give


class VehicleLink(Transport):
    """A ground-station connection to one vehicle (system/component), on pymavlink.

    Holds the connection and the :class:`Telemetry` picture; every wait keeps updating
    the picture and prints STATUSTEXT as it arrives (through ``log``). The transport and
    the commands are :class:`~foldquad.gcs.transport.Transport`'s; the other methods
    forward to the plugins ``action``, ``waits``, ``mission_transfer``, ``mission_follower``
    and ``params`` (see the module docstring).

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
    signing : SigningState, optional
        MAVLink 2 signing: everything sent is signed, unsigned or wrongly signed packets
        from the vehicle are dropped.

    Raises
    ------
    GcsError
        :data:`EXIT_LINK` if the connection cannot be opened.
    """

    def __init__(self, url: str = DEFAULT_URL, *, target_system: int = 1, target_component: int = 1,
                 source_system: int = 255, source_component: int = mavlink2.MAV_COMP_ID_MISSIONPLANNER,
                 timing: LinkTiming = LinkTiming(), log: Callable[[str], None] | None = None,
                 signing: SigningState | None = None) -> None:
        super().__init__(url, target_system=target_system, target_component=target_component,
                         source_system=source_system, source_component=source_component, timing=timing, log=log,
                         signing=signing)
        self.action = Action(self)
        self.waits = TelemetryWaits(self)
        self.mission_transfer = MissionTransfer(self)
        self.mission_follower = MissionFollower(self)
        self.params = Params(self)

    def __enter__(self) -> "VehicleLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ actions (actions.py)
    @_doc_of(Action.arm)
    def arm(self, *, force: bool = False) -> CommandAck:
        return self.action.arm(force=force)

    @_doc_of(Action.disarm)
    def disarm(self, *, force: bool = False) -> CommandAck:
        return self.action.disarm(force=force)

    @_doc_of(Action.takeoff)
    def takeoff(self, altitude_m: float) -> CommandAck:
        return self.action.takeoff(altitude_m)

    @_doc_of(Action.land)
    def land(self) -> CommandAck:
        return self.action.land()

    @_doc_of(Action.return_to_launch)
    def return_to_launch(self) -> CommandAck:
        return self.action.return_to_launch()

    @_doc_of(Action.start_mission)
    def start_mission(self) -> CommandAck:
        return self.action.start_mission()

    @_doc_of(Action.hold)
    def hold(self) -> CommandAck:
        return self.action.hold()

    @_doc_of(Action.goto)
    def goto(self, north_m: float, east_m: float, altitude_m: float, *,
             speed_m_s: float | None = None) -> CommandAck:
        return self.action.goto(north_m, east_m, altitude_m, speed_m_s=speed_m_s)

    @_doc_of(Action.set_formation)
    def set_formation(self, formation: str | int, *, time_limit_s: float = 0.0,
                      formation_names: Sequence[str] | None = None,
                      on_progress: Callable[[int], None] | None = None) -> CommandAck:
        return self.action.set_formation(formation, time_limit_s=time_limit_s, formation_names=formation_names,
                                         on_progress=on_progress)

    @_doc_of(Action.set_arm_angles)
    def set_arm_angles(self, angles_deg: Sequence[float | None], *,
                       on_progress: Callable[[int], None] | None = None) -> CommandAck:
        return self.action.set_arm_angles(angles_deg, on_progress=on_progress)

    # ------------------------------------------------------------------ waits (telemetry_waits.py)
    @_doc_of(TelemetryWaits.wait_landed)
    def wait_landed(self, timeout_s: float) -> bool:
        return self.waits.wait_landed(timeout_s)

    @_doc_of(TelemetryWaits.wait_position)
    def wait_position(self, north_m: float, east_m: float, down_m: float, *, radius_m: float,
                      timeout_s: float, speed_below_m_s: float = 0.1) -> bool:
        return self.waits.wait_position(north_m, east_m, down_m, radius_m=radius_m, timeout_s=timeout_s,
                                        speed_below_m_s=speed_below_m_s)

    @_doc_of(TelemetryWaits.wait_vehicle_time)
    def wait_vehicle_time(self, duration_s: float, *, timeout_s: float) -> bool:
        return self.waits.wait_vehicle_time(duration_s, timeout_s=timeout_s)

    @_doc_of(TelemetryWaits.record_actuators)
    def record_actuators(self, duration_s: float, *, timeout_s: float) -> list[ActuatorSample]:
        return self.waits.record_actuators(duration_s, timeout_s=timeout_s)

    # ------------------------------------------------------------------ missions (mission_transfer.py, mission_following.py)
    @_doc_of(MissionTransfer.upload_mission)
    def upload_mission(self, items: Sequence[RawMissionItem], *, mission_type: int = 0,
                       on_item: Callable[[int, int], None] | None = None) -> int:
        return self.mission_transfer.upload_mission(items, mission_type=mission_type, on_item=on_item)

    @_doc_of(MissionTransfer.download_mission)
    def download_mission(self, *, mission_type: int = 0) -> list[RawMissionItem]:
        return self.mission_transfer.download_mission(mission_type=mission_type)

    @_doc_of(MissionTransfer.clear_mission)
    def clear_mission(self, *, mission_type: int = 0) -> int:
        return self.mission_transfer.clear_mission(mission_type=mission_type)

    @_doc_of(MissionFollower.follow_mission)
    def follow_mission(self, last_seq: int, *, timeout_s: float, end_on_hold: bool = True,
                       on_event: Callable[[str], None] | None = None,
                       stop: Callable[[], bool] | None = None) -> MissionFlight:
        return self.mission_follower.follow_mission(last_seq, timeout_s=timeout_s, end_on_hold=end_on_hold,
                                                    on_event=on_event, stop=stop)

    # ------------------------------------------------------------------ parameters (params.py)
    @_doc_of(Params.param_get)
    def param_get(self, name: str) -> ParamValue:
        return self.params.param_get(name)

    @_doc_of(Params.param_set)
    def param_set(self, name: str, value: float) -> tuple[ParamValue, ParamValue]:
        return self.params.param_set(name, value)

    @_doc_of(Params.param_list)
    def param_list(self) -> list[ParamValue]:
        return self.params.param_list()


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
    if not force_arm:            # "ready to fly" first, as a ground station waits for it
        t_wait = time.monotonic()
        ready = wait_armable(link, ARMABLE_TIMEOUT_S, stop)
        waited_s = time.monotonic() - t_wait
        if ready is False:
            log(f"arm: the pre-arm checks did not pass in {ARMABLE_TIMEOUT_S:g} s; asking anyway")
        elif ready and waited_s > 0.5:
            log(f"arm: the pre-arm checks passed after {waited_s:.1f} s")
    if stop is not None and stop():
        # asked to stop while waiting (foldquad run: a process died): not an arm that then waits
        # seconds for the ACK of a vehicle that is gone
        raise GcsError("stopped before arming", EXIT_NO_ANSWER)
    arm = link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, FORCE_ARM_MAGIC if force_arm else 0.0])
    if not arm.accepted and not force_arm and arm.result in (mavlink2.MAV_RESULT_DENIED,
                                                            mavlink2.MAV_RESULT_TEMPORARILY_REJECTED):
        # the pre-arm checks may still be pending (with GPS the EKF sets its origin first): wait for
        # SYS_STATUS's PREARM_CHECK, as a ground station waits for "ready to fly", then ask once more
        log(f"arm: {arm.result_name}: waiting up to {ARMABLE_TIMEOUT_S:g} s for the pre-arm checks")
        if wait_armable(link, ARMABLE_TIMEOUT_S, stop):
            arm = link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0])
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


__all__ = ["ActuatorSample", "CommandAck", "LinkTiming", "MissionFlight", "ParamValue", "VehicleLink",
           "airframe_formations", "connect", "fly_mission", "wait_armable", "ARMABLE_TIMEOUT_S"]
