"""OFFBOARD: the setpoint stream of a companion computer (SET_POSITION_TARGET_LOCAL_NED).

The commander owns one :class:`OffboardSetpoints`: it stores the newest setpoint, says when
the stream is stale (``COM_OF_LOSS_T``, wall time: the other end is a socket, not the
simulation) and flies a setpoint on the controller, clamped to the geofence.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from foldquad_core.finite import all_finite

from firmware_model.control.flight_controller import FlightController
from firmware_model.control.reference_generator import Waypoint as RefWaypoint
from firmware_model.mission.commander_settings import CommanderConfig
from firmware_model.mission.failsafe import clamp_to_geofence, geofence_violation


class OffboardSetpoints:
    """The newest OFFBOARD setpoint and how it is flown.

    Parameters
    ----------
    controller : FlightController
    wall_clock : callable
        Wall-clock seconds for the stream timeout (``time.monotonic``; injected in tests).
    """

    def __init__(self, controller: FlightController, wall_clock: Callable[[], float]) -> None:
        self.ctrl = controller
        self._wall = wall_clock
        self._wall_s: float | None = None
        self.position: np.ndarray | None = None
        self.velocity: np.ndarray | None = None
        #: what was last given to the controller: ("p", position) or ("v", velocity); None = nothing
        self.applied: tuple | None = None

    def setpoint(self, position_ned_m, velocity_ned_m_s) -> bool:
        """Store a setpoint (non-finite fields ignored); False if it holds nothing usable.

        A position is held with the reference generator's bounded profile; a velocity-only
        setpoint flies in that direction at that speed (the reference accelerates to it);
        a zero velocity stops smoothly.
        """
        pos = None if position_ned_m is None else np.asarray(position_ned_m, dtype=float)
        vel = None if velocity_ned_m_s is None else np.asarray(velocity_ned_m_s, dtype=float)
        if pos is not None and not all_finite(pos):
            pos = None
        if vel is not None and not all_finite(vel):
            vel = None
        if pos is None and vel is None:
            return False
        self._wall_s = self._wall()
        self.position, self.velocity = pos, vel
        return True

    def stale(self, timeout_s: float) -> bool:
        """No setpoint yet, or none for more than ``timeout_s`` of wall time."""
        return self._wall_s is None or self._wall() - self._wall_s > timeout_s

    def apply(self, config: CommanderConfig, here_ned_m, warn: Callable[[str], None]) -> None:
        """Fly the stored setpoint (a repeat of the one flown does nothing); ``here_ned_m`` is the
        vehicle's position, ``warn`` gets the STATUSTEXT of a setpoint clamped to the geofence."""
        pos, vel = self.position, self.velocity
        last = self.applied
        if pos is not None:
            pos = pos.copy()
            pos[2] = min(pos[2], config.tasks.land_target_below_ground_m)
            fenced, moved = clamp_to_geofence(pos, config.failsafe)
            if moved:
                if not (last and last[0] == "p" and np.allclose(last[1], fenced, atol=1e-3)):
                    warn(f"offboard setpoint {np.round(pos, 2).tolist()} outside the geofence "
                         f"({geofence_violation(pos, config.failsafe)}): clamped to {np.round(fenced, 2).tolist()}")
                pos = np.array(fenced)
            if last and last[0] == "p" and np.allclose(last[1], pos, atol=1e-3):
                return
            self.ctrl.hold_at(pos)
            self.applied = ("p", pos)
        elif vel is not None:
            if last and last[0] == "v" and np.allclose(last[1], vel, atol=0.02):
                return
            speed = float(np.linalg.norm(vel))
            if speed < 1e-3:
                self.ctrl.hold_at(None)
            else:
                speed = min(speed, config.max_speed_m_s)
                # A far point along the velocity: the reference accelerates to |v| and keeps it.
                far = np.asarray(here_ned_m, dtype=float) + vel / np.linalg.norm(vel) * 1000.0
                # ... but no further than the geofence: the reference stops at its edge
                far = np.array(clamp_to_geofence(far, config.failsafe)[0])
                self.ctrl.set_waypoints([RefWaypoint(tuple(far), speed_m_s=speed, acceptance_radius_m=0.1)])
            self.applied = ("v", vel.copy())


__all__ = ["OffboardSetpoints"]
