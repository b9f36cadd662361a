"""The vehicle actions of :class:`~foldquad.gcs.client.VehicleLink` (MAVSDK's Action plugin): arm and
disarm, take-off, land, return to launch, start and hold a mission, go to a point, and this
vehicle's own two — the formation change (MAV_CMD_USER_1) and free arm angles
(DO_SET_ACTUATOR). Each sends one command through the :class:`~foldquad.gcs.transport.Transport`
and returns its final :class:`~foldquad.gcs.transport.CommandAck`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from foldquad.gcs.protocol import (
    EXIT_REJECTED,
    EXIT_USAGE,
    FORCE_ARM_MAGIC,
    MAV_CMD_FORMATION,
    PX4_MODE_AUTO_LOITER,
    PX4_MODE_AUTO_MISSION,
    GcsError,
    arm_angle_to_normalised,
    formation_index,
)
from foldquad.gcs.transport import CommandAck, Transport
from foldquad_core.airframe import load_airframe
from foldquad_core.config import ConfigError
from foldquad_core.geo import HomePosition, ne_to_global
from foldquad_core.mavlink2 import mavlink2
from foldquad_core.mission_wire import DEFAULT_FORMATION_NAMES


#: Longest wait (wall clock) for the vehicle's pre-arm checks before arming, s.
ARMABLE_TIMEOUT_S = 10.0


#: A vehicle that has sent no SYS_STATUS for this long (wall clock, s; PX4 sends it at 1 Hz or more)
#: is taken to report no pre-arm state at all: :func:`wait_armable` stops waiting for one.
NO_SYS_STATUS_S = 2.5


def wait_armable(link: Transport, timeout_s: float, stop: Callable[[], bool] | None = None) -> bool | None:
    """Wait (wall clock) until SYS_STATUS says the pre-arm checks pass; True if so, False at the timeout,
    None when the vehicle reports no PREARM_CHECK bit at all, or no SYS_STATUS within
    :data:`NO_SYS_STATUS_S` (nothing to wait for)."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    tel = link.telemetry
    while time.monotonic() < deadline and not (stop is not None and stop()):
        if tel.prearm_ok:
            return True
        if tel.sys_status_count and tel.prearm_ok is None:
            return None          # the vehicle has no PREARM_CHECK bit
        if not tel.sys_status_count and time.monotonic() - t0 >= NO_SYS_STATUS_S:
            return None          # nor any SYS_STATUS
        link.recv(0.05)
    return True if tel.prearm_ok else (None if tel.prearm_ok is None else False)


class Action:
    """Commands that make the vehicle do something, on a :class:`Transport`."""

    def __init__(self, link: Transport) -> None:
        self._link = link

    def arm(self, *, force: bool = False) -> CommandAck:
        """COMPONENT_ARM_DISARM(1) (``force``: param2 21196, skip the pre-arm checks), once the
        vehicle says it may arm: unless forced, first waits (wall clock, up to
        :data:`ARMABLE_TIMEOUT_S`) for SYS_STATUS's PREARM_CHECK bit, as a ground station waits for
        "ready to fly" (the onboard EKF keeps the vehicle on the ground until it has converged,
        0.65 s of simulation on motion capture, or set its origin from GPS); then asks whatever the
        bit says, so a refusal comes back with the vehicle's reason. When accepted, waits (3 s) for
        a heartbeat with the armed bit, so that :attr:`Telemetry.armed` is true on return."""
        if not force:
            wait_armable(self._link, ARMABLE_TIMEOUT_S)
        res = self._link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, FORCE_ARM_MAGIC if force else 0.0])
        if res.accepted:
            self._link.wait_armed(True)
        return res

    def disarm(self, *, force: bool = False) -> CommandAck:
        """COMPONENT_ARM_DISARM(0) (``force``: also in flight, param2 21196)."""
        return self._link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, FORCE_ARM_MAGIC if force else 0.0])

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
        home = self._link.home_amsl_m()
        if home is None:
            raise GcsError("takeoff: the vehicle sent no HOME_POSITION, so the AMSL altitude that "
                           "MAV_CMD_NAV_TAKEOFF carries cannot be computed", EXIT_REJECTED)
        return self._link.command(mavlink2.MAV_CMD_NAV_TAKEOFF,
                            [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, home + alt])

    def land(self) -> CommandAck:
        """MAV_CMD_NAV_LAND here (NaN position and yaw = where the vehicle is)."""
        return self._link.command(mavlink2.MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan])

    def return_to_launch(self) -> CommandAck:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self._link.command(mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def start_mission(self) -> CommandAck:
        """Mode AUTO.MISSION (DO_SET_MODE, as QGroundControl and MAVSDK start a mission)."""
        return self._link.set_mode(*PX4_MODE_AUTO_MISSION)

    def hold(self) -> CommandAck:
        """Mode AUTO.LOITER: hold where the vehicle is."""
        return self._link.set_mode(*PX4_MODE_AUTO_LOITER)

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
        self._link.home_amsl_m()
        tel = self._link.telemetry
        if tel.home_lat_lon_deg is None or tel.home_amsl_m is None:
            raise GcsError("goto: the vehicle sent no HOME_POSITION, so the target cannot be placed",
                           EXIT_REJECTED)
        home = HomePosition(tel.home_lat_lon_deg[0], tel.home_lat_lon_deg[1], tel.home_amsl_m)
        lat, lon = ne_to_global(vals[0], vals[1], home)
        speed = -1.0 if speed_m_s is None else float(speed_m_s)
        return self._link.command_int(mavlink2.MAV_CMD_DO_REPOSITION, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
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
        return self._link.command(MAV_CMD_FORMATION, [idx, limit], final_timeout_s=limit + self._link.timing.progress_stall_s,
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
        return self._link.command(mavlink2.MAV_CMD_DO_SET_ACTUATOR, [*norm, math.nan, math.nan, 0.0],
                            on_progress=on_progress)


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
    af = load_airframe(airframe)
    return {n: tuple(float(a) for a in af.formation(n).arm_angles_rad) for n in af.formation_names}


__all__ = ["ARMABLE_TIMEOUT_S", "Action", "airframe_formations", "wait_armable"]
