"""Mission execution on the FlightController, and the flight tasks it shares with the commander.

A *flight task* is one thing the vehicle is doing in simulation time: fly to a point
and hold (:class:`GotoTask`), descend and land (:class:`LandTask`), return home
(:class:`RtlTask`), move the arms (:class:`FormationTask`). Each is started on the
:class:`~firmware_model.control.flight_controller.FlightController` and then updated once per
controller tick, after ``FlightController.step``, with the tick's state estimate; it
answers RUNNING, DONE or FAILED (with a reason). The commander runs the same tasks for
its modes (AUTO.TAKEOFF, AUTO.LAND, AUTO.RTL, the formation command), so a mission item
and the equivalent command behave identically.

:class:`MissionExecutor` runs a validated :class:`~firmware_model.mission.items.Mission`
(typed items in local NED about home) item by item and reports progress as
:class:`Event` objects (current item changed, item reached, mission finished or
failed) that the ground-station link turns into MISSION_CURRENT, MISSION_ITEM_REACHED
and STATUSTEXT.

Nothing here reads a clock: every time is the controller's simulation time ``t_s``.
Nothing here imports pymavlink.

How each item is flown
----------------------
=====================  ==============================================================
NAV_WAYPOINT           reference generator to the point (item speed = cruise speed);
                       reached when within the acceptance radius (item or
                       ``default_acceptance_radius_m``); done once the hold time has
                       elapsed *and* the reference has stopped on the point
                       (within 1 mm and 1 mm/s)
NAV_LOITER_TIME        as a waypoint whose hold time is the loiter time
NAV_TAKEOFF            vertical climb from the current horizontal position to the
                       item's altitude at ``takeoff_speed_m_s``
NAV_LAND               (optional) fly to the landing point at the current altitude,
                       then descend at ``land_speed_m_s`` towards a point
                       ``land_target_below_ground_m`` below the ground (so the
                       position MPC keeps pushing down after touch-down; once the
                       reference has stopped there, unlanded, it moves on down at
                       ``land_speed_m_s``); done when the land detector
                       (:class:`LandDetector`) reports landed: the motors are disarmed
NAV_RETURN_TO_LAUNCH   climb to max(current altitude, ``rtl_altitude_m``), fly above
                       home, land as NAV_LAND
DO_CHANGE_SPEED        cruise speed of the reference generator (None: the tuning's)
DO_JUMP                to ``target_seq`` ``repeat_count`` times, then passed over
formation change       ``FlightController.command_formation``; done when the arms are
                       within tolerance and the MPC runs the new model; FAILED if the
                       arms are not there by transition time + ``formation_margin_s``
DO_SET_ACTUATOR        ``FlightController.command_arm_angles`` (NaN = keep that arm);
                       needs the LPV attitude model (switching mode fails the item)
=====================  ==============================================================

A failed item pauses the mission (the vehicle holds where it is) and reports why.
An item with ``autocontinue`` = 0 pauses the mission after it completes; starting the
mission again continues with the next item.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from foldquad_core.config import ConfigError
from foldquad_core.messages import ActuatorStatus, StateEstimate
from foldquad_core.px4_vocabulary import Severity
from foldquad_core.tunables import tunable, validate
from foldquad_core.finite import all_finite
from firmware_model.control.flight_controller import FlightController
from firmware_model.mission.items import (ChangeFormation, ChangeSpeed, Jump, Land, LoiterTime,
                                          Mission, MissionItem, MissionState, ReturnToLaunch,
                                          SetArmActuators, Takeoff, Waypoint,
                                          normalised_to_arm_angle_rad)
from firmware_model.control.reference_generator import Waypoint as RefWaypoint

#: A reference that has stopped on its target: speed and distance below these (m/s, m). The
#: reference leaves the generator through the 0.5 s smoother (configs/tuning/position_mpc.yaml),
#: whose tail decays exponentially: 1e-6 m/s took ~3.8 s after 1e-3 m/s, at every waypoint of a
#: mission (the 20-item mission of tests/test_clients.py: 14.2 s a waypoint and formation change,
#: 10.4 s now). The next leg starts from the reference's point and speed, so what is left is at most
#: a 1 mm/s step, 4 ms of the 0.25 m/s² acceleration bound (issue 19).
_REF_STOPPED_M_S = 1e-3
_REF_ON_TARGET_M = 1e-3
#: Once landed, PX4's MulticopterLandDetector widens its movement limits by this factor (its
#: velocity estimate is poor on the ground and while the propellers spin up or down).
_LANDED_WIDENING = 2.5
#: A landing's reference has stopped on its target below the ground: within these (m, m/s).
_LAND_REF_SETTLED_M = 0.01
_LAND_REF_SETTLED_M_S = 0.01
#: ... and the target then moves this long at the landing speed further down, s.
_LAND_EXTEND_S = 4.0
#: Hold-time comparisons tolerate this much round-off of tick times, s.
_EPS_TIME_S = 1e-9


# --------------------------------------------------------------------------------------
# Events
# --------------------------------------------------------------------------------------
class EventKind(Enum):
    """What an :class:`Event` reports."""

    STATUSTEXT = "statustext"              # text, severity
    CURRENT_CHANGED = "current_changed"    # seq
    ITEM_REACHED = "item_reached"          # seq
    MISSION_FINISHED = "mission_finished"  # text
    MISSION_FAILED = "mission_failed"      # seq, text
    COMMAND_PROGRESS = "command_progress"  # command, progress (0..100)
    COMMAND_DONE = "command_done"          # command, result (MAV_RESULT), text


@dataclass(frozen=True)
class Event:
    """Something the ground station should hear about.

    Attributes
    ----------
    kind : EventKind
    text : str
        Human-readable message ("" if none); sent as STATUSTEXT where it matters.
    severity : Severity
    seq : int or None
        Mission item, for CURRENT_CHANGED, ITEM_REACHED, MISSION_FAILED.
    command : int or None
        MAV_CMD of a long-running command, for COMMAND_PROGRESS / COMMAND_DONE.
    result : int or None
        MAV_RESULT for COMMAND_DONE.
    progress : int or None
        Percent 0..100 for COMMAND_PROGRESS.
    """

    kind: EventKind
    text: str = ""
    severity: Severity = Severity.INFO
    seq: int | None = None
    command: int | None = None
    result: int | None = None
    progress: int | None = None


def statustext(text: str, severity: Severity = Severity.INFO) -> Event:
    """Shorthand for a STATUSTEXT event."""
    return Event(EventKind.STATUSTEXT, text=text, severity=severity)


# --------------------------------------------------------------------------------------
# Configuration, land detector
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlightTaskConfig:
    """How the flight tasks fly (loaded from ``configs/gcs.yaml``, section ``commander``).

    Attributes
    ----------
    default_acceptance_radius_m : float
        Waypoint acceptance radius when an item gives none, m (> 0).
    takeoff_speed_m_s : float
        Climb speed of a take-off, m/s (> 0).
    land_speed_m_s : float
        Descent speed of a landing, m/s (> 0).
    land_target_below_ground_m : float
        The landing reference ends this far below the ground, m (≥ 0), so the position
        MPC keeps the thrust below the weight after touch-down.
    rtl_altitude_m : float
        Lowest altitude above home of the return leg of RTL, m (> 0).
    landed_altitude_m : float
        Land detector: altitude above the ground (home level) below which the vehicle
        may be landed, m.
    landed_speed_m_s : float
        Land detector: largest speed of a landed vehicle, m/s.
    landed_time_s : float
        Land detector: the conditions of either verdict must hold this long, s
        (``LNDMC_TRIG_TIME``).
    landed_z_speed_m_s : float
        Land detector, ground contact: largest vertical speed |v_z| of a vehicle that has
        stopped descending, m/s (``LNDMC_Z_VEL_MAX``; below ``land_speed_m_s``).
    landed_xy_speed_m_s : float
        Land detector, ground contact: largest horizontal speed, m/s (``LNDMC_XY_VEL_MAX``).
    landed_rotation_deg_s : float
        Land detector, ground contact: largest roll/pitch rate √(p² + q²), deg/s
        (``LNDMC_ROT_MAX``).
    landed_thrust_ratio : float
        Land detector, ground contact: the thrust sent to the motors is below this
        fraction of the hover thrust (the nominal weight), 1 (``FQ_LNDMC_THR``).
    formation_margin_s : float
        A formation change fails if the arms are not within tolerance this long after
        the end of the transition time, s.
    """

    default_acceptance_radius_m: float = tunable(0.1, unit="m", min=0.02, max=10.0, param="NAV_ACC_RAD",
                                                 description="default waypoint acceptance radius")
    takeoff_speed_m_s: float = tunable(0.7, unit="m/s", min=0.1, max=3.0, param="MPC_TKO_SPEED",
                                       description="take-off climb speed")
    land_speed_m_s: float = tunable(0.5, unit="m/s", min=0.1, max=2.0, param="MPC_LAND_SPEED",
                                    description="landing descent speed")
    land_target_below_ground_m: float = tunable(0.3, unit="m", min=0.0, max=5.0,
                                                description="the landing reference ends this far below "
                                                            "the ground")
    rtl_altitude_m: float = tunable(2.0, unit="m", min=0.5, max=50.0, param="RTL_RETURN_ALT",
                                    description="lowest altitude of the RTL return leg")
    landed_altitude_m: float = tunable(0.1, unit="m", min=0.0, min_exclusive=True, max=1000.0,
                                       description="land detector: below this altitude above home")
    landed_speed_m_s: float = tunable(0.15, unit="m/s", min=0.0, min_exclusive=True, max=1000.0,
                                      description="land detector: slower than this")
    landed_time_s: float = tunable(1.0, unit="s", min=0.0, min_exclusive=True, max=1000.0, param="LNDMC_TRIG_TIME",
                                   description="land detector: either verdict's conditions for this long")
    landed_z_speed_m_s: float = tunable(0.25, unit="m/s", min=0.0, min_exclusive=True, max=2.0,
                                        param="LNDMC_Z_VEL_MAX",
                                        description="land detector, ground contact: vertical speed below this "
                                                    "(< MPC_LAND_SPEED)")
    landed_xy_speed_m_s: float = tunable(1.5, unit="m/s", min=0.0, min_exclusive=True, max=10.0,
                                         param="LNDMC_XY_VEL_MAX",
                                         description="land detector, ground contact: horizontal speed "
                                                     "below this")
    landed_rotation_deg_s: float = tunable(20.0, unit="deg/s", min=0.0, min_exclusive=True, max=360.0,
                                           param="LNDMC_ROT_MAX",
                                           description="land detector, ground contact: roll/pitch rate "
                                                       "below this")
    landed_thrust_ratio: float = tunable(0.85, unit="", min=0.05, max=0.99, param="FQ_LNDMC_THR",
                                         description="land detector, ground contact: thrust below this "
                                                     "fraction of hover")
    formation_margin_s: float = tunable(1.0, unit="s", min=0.0, max=60.0, param="FRM_MARGIN_T",
                                        description="a formation change fails this long after its time limit")

    def __post_init__(self) -> None:
        validate(self)
        if not self.landed_z_speed_m_s < self.land_speed_m_s:
            # PX4 enforces the same: a vehicle descending at the landing speed must not look stopped
            raise ConfigError("<FlightTaskConfig>", "landed_z_speed_m_s", self.landed_z_speed_m_s,
                              f"LNDMC_Z_VEL_MAX must be below MPC_LAND_SPEED ({self.land_speed_m_s:g} m/s)")


class LandDetector:
    """Landed, by either of two verdicts, each held for ``landed_time_s`` (``LNDMC_TRIG_TIME``).

    * **Near the ground and slow**: less than ``landed_altitude_m`` above home (NED z = 0)
      and slower than ``landed_speed_m_s``. It ends as soon as either stops holding. It is
      the only verdict outside a landing descent (on the ground before take-off, an
      OFFBOARD or reposition descent to the ground then ``COM_DISARM_LAND``). In a landing
      descent the estimate must also be less than ``landed_altitude_m`` *below* home: an
      estimate under the ground is not evidence of being on it (GPS: the vehicle held
      0.32 m up in the air, its estimate 0.25 m underground, and was disarmed there).
    * **Ground contact** (PX4's MulticopterLandDetector, whatever the estimated altitude):
      a landing descent is commanded (``descending``: a :class:`LandTask` past its approach)
      and the vehicle has stopped descending — |v_z| < ``landed_z_speed_m_s``, horizontal
      speed < ``landed_xy_speed_m_s``, roll/pitch rate < ``landed_rotation_deg_s`` — with
      the thrust sent to the motors below ``landed_thrust_ratio`` × the hover thrust. On
      the GPS the height is the barometer's, whose drift puts the estimate 0.4–0.5 m above
      the ground at touchdown, where the first verdict never comes. In flight the descent
      is at ``land_speed_m_s``; where it starts (from a hover, |v_z| still small) the
      thrust dips only a few per cent below hover. This verdict is kept, once given, until
      a take-off starts (:meth:`reset_airborne`) or the motors push (thrust at or above the
      limit) while the vehicle moves (|v_z| or horizontal speed above 2.5 × its limit, PX4's
      widening once landed), so a vehicle landed and disarmed on a drifted height stays on
      the ground (pre-arm check, MAV_LANDED_STATE) whatever the estimate's velocity does
      there. Not caught: an OFFBOARD climb from such a landing slower than 2.5 ×
      ``landed_z_speed_m_s`` without a take-off command stays "landed".

    Parameters
    ----------
    config : FlightTaskConfig
    hover_thrust_n : float
        The collective thrust that holds the vehicle's weight, N (> 0; the nominal
        airframe's ``hover_thrust_n``, the weight the controller flies with).
    """

    def __init__(self, config: FlightTaskConfig, hover_thrust_n: float) -> None:
        if not (math.isfinite(hover_thrust_n) and hover_thrust_n > 0.0):
            raise ValueError(f"LandDetector: hover_thrust_n must be a finite thrust > 0 N (got {hover_thrust_n!r})")
        self.config = config
        self.hover_thrust_n = float(hover_thrust_n)
        self.landed = True   # the vehicle starts on the ground unless the first estimate says not
        #: True while the landed verdict is the ground contact's (kept until the vehicle moves)
        self.by_ground_contact = False
        self._since_s: float | None = None
        self._contact_since_s: float | None = None

    def update(self, t_s: float, estimate: StateEstimate, thrust_n: float = math.nan,
               descending: bool = False) -> bool:
        """Feed one tick and return the landed flag.

        Parameters
        ----------
        t_s : float
            Simulation time, s.
        estimate : StateEstimate
        thrust_n : float
            Collective thrust sent to the motors on this tick, N (0 disarmed; NaN unknown:
            no ground-contact verdict).
        descending : bool
            A landing descent is commanded (see :func:`landing_descent`).
        """
        p, v = estimate.position_ned_m, estimate.velocity_ned_m_s
        w = estimate.angular_velocity_frd_rad_s
        if not (all_finite(p) and all_finite(v)):
            return self.landed   # no information: keep the last verdict
        c = self.config
        vz = abs(float(v[2]))
        vxy = math.hypot(float(v[0]), float(v[1]))
        still = vz < c.landed_z_speed_m_s and vxy < c.landed_xy_speed_m_s
        low_thrust = float(thrust_n) < c.landed_thrust_ratio * self.hover_thrust_n   # NaN: False
        if self.by_ground_contact and self.landed:
            # Kept until the motors push (thrust at or above the limit) *and* the vehicle moves
            # beyond PX4's widened limits: the EKF's vertical velocity on the ground swings by up
            # to 0.5 m/s for a few tenths of a second after touchdown and at the disarm (GPS).
            moving = (vz >= _LANDED_WIDENING * c.landed_z_speed_m_s
                      or vxy >= _LANDED_WIDENING * c.landed_xy_speed_m_s)
            pushing = math.isfinite(thrust_n) and not low_thrust
            if not (moving and pushing):
                self._since_s = self._contact_since_s = None
                return True
        self.by_ground_contact = False
        # In a landing descent "near the ground" is within landed_altitude_m of home level on
        # either side: an estimate below the ground (the barometer's drift, GPS) held a vehicle
        # 0.32 m up in the air "low and slow" (hover_mission on GPS, seed 3: disarmed there).
        near = -float(p[2]) < c.landed_altitude_m and (not descending or float(p[2]) < c.landed_altitude_m)
        low_and_slow = near and float(np.linalg.norm(v)) < c.landed_speed_m_s
        rotation = math.hypot(float(w[0]), float(w[1])) if all_finite(w[:2]) else math.inf
        contact = descending and still and rotation < math.radians(c.landed_rotation_deg_s) and low_thrust
        self._since_s = _held_since(self._since_s, low_and_slow, t_s)
        self._contact_since_s = _held_since(self._contact_since_s, contact, t_s)
        by_altitude = self._since_s is not None and t_s - self._since_s >= c.landed_time_s - _EPS_TIME_S
        by_contact = (self._contact_since_s is not None
                      and t_s - self._contact_since_s >= c.landed_time_s - _EPS_TIME_S)
        if by_altitude or by_contact:
            self.landed = True
            self.by_ground_contact = by_contact and not by_altitude
        elif not (low_and_slow or contact):
            self.landed = False
        return self.landed

    def reset_airborne(self) -> None:
        """Forget the landed verdict (a take-off or a landing descent is starting)."""
        self.landed = False
        self.by_ground_contact = False
        self._since_s = None
        self._contact_since_s = None


def _held_since(since_s: float | None, condition: bool, t_s: float) -> float | None:
    """Start time of a condition that holds now (``t_s`` if it just started), None if it does not."""
    if not condition:
        return None
    return t_s if since_s is None else since_s


def landing_descent(task: object) -> bool:
    """True when ``task`` is flying a landing's descent (what the land detector's ground
    contact needs): a :class:`LandTask` past its approach leg, or an :class:`RtlTask` in its
    final landing descent."""
    return isinstance(task, (LandTask, RtlTask)) and task.descending


# --------------------------------------------------------------------------------------
# Flight tasks
# --------------------------------------------------------------------------------------
class TaskStatus(Enum):
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


class GotoTask:
    """Fly to a point, then hold it for ``hold_time_s``.

    ``reached`` turns True on the tick the vehicle enters the acceptance radius.
    """

    def __init__(self, ctrl: FlightController, target_ned_m: tuple[float, float, float],
                 hold_time_s: float = 0.0, acceptance_radius_m: float = 0.1,
                 speed_m_s: float | None = None) -> None:
        self.ctrl = ctrl
        self.target = np.asarray(target_ned_m, dtype=float)
        self.hold_time_s = float(hold_time_s)
        ctrl.set_waypoints([RefWaypoint(tuple(self.target), hold_time_s=self.hold_time_s,
                                        acceptance_radius_m=acceptance_radius_m, speed_m_s=speed_m_s)])
        self.reached = False
        self._reached_t: float | None = None
        self.reason = ""

    def update(self, t_s: float, estimate: StateEstimate, actuators: ActuatorStatus) -> TaskStatus:
        tel = self.ctrl.last
        if tel is None:
            return TaskStatus.RUNNING
        if not self.reached and 0 in tel.newly_reached:
            self.reached = True
            self._reached_t = t_s
        if not self.reached:
            return TaskStatus.RUNNING
        # Done only once the reference itself has stopped on the point, as the reference
        # generator does between waypoints: the next leg then starts without a velocity step.
        ref_p, ref_v = tel.reference_position_ned_m, tel.reference_velocity_ned_m_s
        stopped = (float(np.linalg.norm(ref_v)) < _REF_STOPPED_M_S
                   and float(np.linalg.norm(ref_p - self.target)) < _REF_ON_TARGET_M)
        if stopped and t_s - self._reached_t >= self.hold_time_s - _EPS_TIME_S:
            return TaskStatus.DONE
        return TaskStatus.RUNNING


class LandTask:
    """Optionally fly to a landing point at the current altitude, then descend and land.

    On landing the controller is disarmed (``ctrl.armed = False``). The descent's target is
    ``land_target_below_ground_m`` below home; when the reference has stopped on it and the
    vehicle is still not landed (an estimate lower than the truth: it holds in the air), the
    target moves 4 s at ``land_speed_m_s`` further down, again and again, as PX4 descends at
    ``MPC_LAND_SPEED`` until its land detector says landed.
    """

    def __init__(self, ctrl: FlightController, config: FlightTaskConfig, detector: LandDetector,
                 estimate: StateEstimate, horizontal_ned_m: tuple[float, float] | None = None) -> None:
        self.ctrl = ctrl
        self.config = config
        self.detector = detector
        p = np.asarray(estimate.position_ned_m, dtype=float)
        if not all_finite(p):
            p = np.zeros(3)
        self._north_east = (float(p[0]), float(p[1])) if horizontal_ned_m is None else \
            (float(horizontal_ned_m[0]), float(horizontal_ned_m[1]))
        self._goto: GotoTask | None = None
        if horizontal_ned_m is not None and math.hypot(p[0] - self._north_east[0], p[1] - self._north_east[1]) \
                > config.default_acceptance_radius_m:
            self._goto = GotoTask(ctrl, (*self._north_east, float(p[2])),
                                  acceptance_radius_m=config.default_acceptance_radius_m)
        else:
            self._descend()
        self.reason = ""

    def _descend(self) -> None:
        self._goto = None
        self._set_target(self.config.land_target_below_ground_m)
        self.detector.reset_airborne()

    def _set_target(self, down_m: float) -> None:
        # The target is underground on purpose: it is never "reached"; the land detector ends the task.
        c = self.config
        self._target_down_m = down_m
        self.ctrl.set_waypoints([RefWaypoint((*self._north_east, down_m),
                                             acceptance_radius_m=c.default_acceptance_radius_m,
                                             speed_m_s=c.land_speed_m_s)])

    def _reference_settled(self) -> bool:
        tel = self.ctrl.last
        if tel is None:
            return False
        return (abs(float(tel.reference_position_ned_m[2]) - self._target_down_m) < _LAND_REF_SETTLED_M
                and float(np.linalg.norm(tel.reference_velocity_ned_m_s)) < _LAND_REF_SETTLED_M_S)

    @property
    def descending(self) -> bool:
        """True once the descent has begun (the approach leg, if any, is over)."""
        return self._goto is None

    def update(self, t_s: float, estimate: StateEstimate, actuators: ActuatorStatus) -> TaskStatus:
        if self._goto is not None:
            if self._goto.update(t_s, estimate, actuators) is TaskStatus.DONE:
                self._descend()
            return TaskStatus.RUNNING
        if self.detector.landed:
            self.ctrl.armed = False
            return TaskStatus.DONE
        if self._reference_settled():
            # The reference stopped on its target below the *estimated* ground and the vehicle is
            # not landed: the estimate is low (the barometer's drift on GPS; the vehicle holds in
            # the air above the real ground, or sits on it tracking a reference that creeps down
            # no faster than the estimate drifts). Go on down at MPC_LAND_SPEED, as PX4's landing
            # does until its land detector says landed: once on the ground the estimate falls
            # behind the reference and the thrust falls below FQ_LNDMC_THR x hover.
            self._set_target(self._target_down_m + self.config.land_speed_m_s * _LAND_EXTEND_S)
        return TaskStatus.RUNNING


class RtlTask:
    """Climb to the return altitude, fly above home (NED origin), land."""

    def __init__(self, ctrl: FlightController, config: FlightTaskConfig, detector: LandDetector,
                 estimate: StateEstimate) -> None:
        self.ctrl, self.config, self.detector = ctrl, config, detector
        p = np.asarray(estimate.position_ned_m, dtype=float)
        if not all_finite(p):
            p = np.zeros(3)
        self._down = min(float(p[2]), -config.rtl_altitude_m)
        self._legs = [(float(p[0]), float(p[1]), self._down), (0.0, 0.0, self._down)]
        if float(p[2]) <= self._down + config.default_acceptance_radius_m:
            # Already at the return altitude (within the acceptance radius): no climb leg.
            # Holding the current point first would wait ~3-4 s for the reference to settle
            # on it (GotoTask: 1e-3 m), time a low-battery return cannot spare; the home leg
            # flies at the return altitude anyway.
            self._legs.pop(0)
        self._task: GotoTask | LandTask = GotoTask(ctrl, self._legs.pop(0),
                                                   acceptance_radius_m=config.default_acceptance_radius_m)
        self.reason = ""

    def update(self, t_s: float, estimate: StateEstimate, actuators: ActuatorStatus) -> TaskStatus:
        st = self._task.update(t_s, estimate, actuators)
        if st is not TaskStatus.DONE or isinstance(self._task, LandTask):
            return st
        if self._legs:
            self._task = GotoTask(self.ctrl, self._legs.pop(0),
                                  acceptance_radius_m=self.config.default_acceptance_radius_m)
        else:
            self._task = LandTask(self.ctrl, self.config, self.detector, estimate)
        return TaskStatus.RUNNING

    @property
    def landing(self) -> bool:
        """True once the final descent has begun."""
        return isinstance(self._task, LandTask)

    @property
    def descending(self) -> bool:
        """True once the final landing's descent has begun."""
        return isinstance(self._task, LandTask) and self._task.descending


class FormationTask:
    """Move the arms to a formation (by name) or to arbitrary angles, and watch them arrive.

    Parameters
    ----------
    ctrl : FlightController
    t_s : float
        Start time (simulation), s.
    margin_s : float
        Grace time after the transition time before the change counts as failed, s.
    name : str, optional
        Target formation.
    angles_rad : ndarray, shape (4,), optional
        Target arm angles (instead of ``name``); flown with the LPV model.
    transition_time_s : float, optional
        Ramp time of the servo targets, s; None = the formation manager's default.

    Raises
    ------
    ValueError, UnknownFormationError
        From the controller, for a bad target.
    """

    def __init__(self, ctrl: FlightController, t_s: float, margin_s: float, *, name: str | None = None,
                 angles_rad: np.ndarray | None = None, transition_time_s: float | None = None) -> None:
        self.ctrl = ctrl
        self.start_rad = np.asarray(ctrl.servo_targets_rad, dtype=float).copy()
        duration = transition_time_s if transition_time_s else ctrl.tuning.formation.transition_time_s
        if name is not None:
            ctrl.command_formation(name, duration)
            self.label = name
        else:
            ctrl.command_arm_angles(np.asarray(angles_rad, dtype=float))
            duration = ctrl.tuning.formation.transition_time_s
            self.label = "arms " + "/".join(f"{math.degrees(a):.0f}" for a in ctrl.final_servo_targets_rad)
        self.name = name
        self.target_rad = np.asarray(ctrl.final_servo_targets_rad, dtype=float).copy()
        self.duration_s = float(duration)
        self.margin_s = float(margin_s)
        self.commanded_s = float(t_s)
        # a law that previews the change starts the servos this much later (the default
        # cascade's MPC_MORPH_DLY): the arms are due that much later too
        self.lead_s = ctrl.formation_lead_s
        self.deadline_s = t_s + self.lead_s + self.duration_s + self.margin_s
        self.progress = 0
        self.reason = ""

    def update(self, t_s: float, estimate: StateEstimate, actuators: ActuatorStatus) -> TaskStatus:
        measured = np.asarray(actuators.arm_angles_rad, dtype=float)
        span = float(np.max(np.abs(self.target_rad - self.start_rad)))
        err = float(np.max(np.abs(self.target_rad - measured))) if all_finite(measured) else math.inf
        self.progress = 100 if span <= 0.0 else int(np.clip(100.0 * (1.0 - err / span), 0.0, 99.0))
        # a law flying per-formation models must have switched to the commanded one; a law
        # without them (pid: its model label is no formation) has nothing to switch
        model_ok = (self.name is None or self.ctrl.model_mode != "switching"
                    or self.ctrl.model == self.name or self.ctrl.model not in self.ctrl.airframe.formation_names)
        failed_arms = self.ctrl.failed_arms
        if not failed_arms and self.ctrl.formation_reached(measured) and model_ok:
            self.progress = 100
            return TaskStatus.DONE
        if failed_arms or t_s > self.deadline_s + _EPS_TIME_S:
            tol = self.ctrl.tuning.formation.arrival_tolerance_rad
            off = failed_arms or tuple(i + 1 for i in range(4) if not abs(measured[i] - self.target_rad[i]) <= tol)
            arms = ", ".join(f"arm {i} at {math.degrees(measured[i - 1]):.1f} deg (target "
                             f"{math.degrees(self.target_rad[i - 1]):.1f})" for i in off)
            why = "not following its servo" if failed_arms else "not within tolerance"
            self.reason = (f"formation {self.label} failed: {arms or 'arms'} {why} "
                           f"{t_s - self.commanded_s:.1f} s after the command")
            return TaskStatus.FAILED
        return TaskStatus.RUNNING


FlightTask = GotoTask | LandTask | RtlTask | FormationTask


def arm_targets_from_normalised(current_rad: np.ndarray,
                                normalised: tuple[float | None, ...]) -> np.ndarray:
    """DO_SET_ACTUATOR values → arm angle targets, rad, shape (4,); None keeps ``current_rad[i]``."""
    out = np.asarray(current_rad, dtype=float).copy()
    for i, v in enumerate(normalised[:4]):
        if v is not None:
            out[i] = normalised_to_arm_angle_rad(float(v))
    return out


# --------------------------------------------------------------------------------------
# The executor
# --------------------------------------------------------------------------------------
class MissionExecutor:
    """Runs a :class:`Mission` on the controller, one item at a time.

    Parameters
    ----------
    ctrl : FlightController
    config : FlightTaskConfig
    detector : LandDetector
        Shared with the commander, which updates it every tick.
    default_cruise_speed_m_s : float
        What DO_CHANGE_SPEED "default" (-2) restores, m/s.
    """

    def __init__(self, ctrl: FlightController, config: FlightTaskConfig, detector: LandDetector,
                 default_cruise_speed_m_s: float) -> None:
        self.ctrl = ctrl
        self.config = config
        self.detector = detector
        self.default_cruise_speed_m_s = float(default_cruise_speed_m_s)
        self.mission: Mission | None = None
        self.current_seq = 0
        self.state = MissionState.NO_MISSION
        self.task: FlightTask | None = None
        self._jumps_taken: dict[int, int] = {}
        self._reported_reached: int | None = None
        self.reached_log: list[int] = []
        self.last_failure = ""

    # -- control ---------------------------------------------------------------------
    def load(self, mission: Mission) -> None:
        """A new mission was accepted: it replaces the old one, not started."""
        self.mission = mission
        self.current_seq = 0
        self.task = None
        self._jumps_taken.clear()
        self.state = MissionState.NO_MISSION if mission.count == 0 else MissionState.NOT_STARTED

    @property
    def active(self) -> bool:
        return self.state is MissionState.ACTIVE

    @property
    def formation_busy(self) -> bool:
        """A formation item is moving the arms."""
        return self.active and isinstance(self.task, FormationTask)

    def start(self, seq: int | None = None) -> None:
        """Run from ``seq`` (default: the current item; from 0 after completion)."""
        if self.mission is None or self.mission.count == 0:
            raise ValueError("no mission")
        if seq is None:
            seq = 0 if self.state is MissionState.COMPLETE else self.current_seq
        if not 0 <= seq < self.mission.count:
            raise ValueError(f"item {seq} is not in the mission (0..{self.mission.count - 1})")
        if seq == 0:
            self._jumps_taken.clear()
        self.current_seq = seq
        self.task = None
        self.state = MissionState.ACTIVE

    def set_current(self, seq: int) -> None:
        """Make ``seq`` current; if running, the item is (re)started."""
        if self.mission is None or not 0 <= seq < self.mission.count:
            raise ValueError(f"item {seq} is not in the mission")
        self.current_seq = seq
        self.task = None

    def pause(self) -> None:
        """Stop executing (the mode's own hold takes over); the current item is kept."""
        if self.state is MissionState.ACTIVE:
            self.state = MissionState.PAUSED
        self.task = None

    # -- loop ------------------------------------------------------------------------
    def update(self, t_s: float, estimate: StateEstimate, actuators: ActuatorStatus) -> list[Event]:
        """Advance the mission after a controller tick; return the events of this tick."""
        events: list[Event] = []
        if self.state is not MissionState.ACTIVE or self.mission is None:
            return events
        items = self.mission.items
        # Bounded: instantaneous items (speed, jump) may chain, but a jump loop without a
        # nav item in it must not hang the tick.
        for _ in range(2 * len(items) + 2):
            if self.current_seq >= len(items):
                self.state = MissionState.COMPLETE
                self.task = None
                events.append(Event(EventKind.MISSION_FINISHED, text="mission complete"))
                return events
            item = items[self.current_seq]
            if self.task is None:
                outcome = self._start_item(item, t_s, estimate, events)
                if outcome is None:            # a task was started: continue next tick
                    return events
            else:
                outcome = self.task.update(t_s, estimate, actuators)
                if outcome is TaskStatus.RUNNING:
                    return events
            if outcome is TaskStatus.FAILED:
                reason = getattr(self.task, "reason", "") or "item failed"
                self.last_failure = reason
                self.task = None
                self.state = MissionState.PAUSED
                self.ctrl.hold_at(None)
                events.append(Event(EventKind.MISSION_FAILED, seq=item.seq,
                                    text=f"mission item {item.seq} failed: {reason}",
                                    severity=Severity.ERROR))
                return events
            # DONE
            self.task = None
            self.reached_log.append(item.seq)
            events.append(Event(EventKind.ITEM_REACHED, seq=item.seq))
            nxt = self._next_seq(item)
            if nxt != self.current_seq:
                self.current_seq = nxt
                if nxt < len(items):
                    events.append(Event(EventKind.CURRENT_CHANGED, seq=nxt))
            if not item.autocontinue and self.current_seq < len(items):
                self.state = MissionState.PAUSED
                events.append(statustext(f"mission paused after item {item.seq} (autocontinue 0)"))
                return events
        return events

    def _next_seq(self, item: MissionItem) -> int:
        if isinstance(item, Jump):
            taken = self._jumps_taken.get(item.seq, 0)
            if taken < item.repeat_count:
                self._jumps_taken[item.seq] = taken + 1
                return item.target_seq
        return item.seq + 1

    def _start_item(self, item: MissionItem, t_s: float, estimate: StateEstimate,
                    events: list[Event]) -> TaskStatus | None:
        """Start ``item``: None if a task now runs, else the outcome of an instant item."""
        c = self.config
        ctrl = self.ctrl
        p = np.asarray(estimate.position_ned_m, dtype=float)
        if isinstance(item, Waypoint):
            self.task = GotoTask(ctrl, item.position_ned_m, item.hold_time_s,
                                 item.acceptance_radius_m or c.default_acceptance_radius_m)
        elif isinstance(item, LoiterTime):
            self.task = GotoTask(ctrl, item.position_ned_m, item.loiter_time_s, c.default_acceptance_radius_m)
        elif isinstance(item, Takeoff):
            self.detector.reset_airborne()
            self.task = GotoTask(ctrl, (float(p[0]), float(p[1]), item.down_m),
                                 acceptance_radius_m=c.default_acceptance_radius_m,
                                 speed_m_s=c.takeoff_speed_m_s)
        elif isinstance(item, Land):
            self.task = LandTask(ctrl, c, self.detector, estimate, item.horizontal_ned_m)
        elif isinstance(item, ReturnToLaunch):
            self.task = RtlTask(ctrl, c, self.detector, estimate)
        elif isinstance(item, ChangeSpeed):
            ctrl.reference.set_cruise_speed(item.speed_m_s or self.default_cruise_speed_m_s)
            return TaskStatus.DONE
        elif isinstance(item, Jump):
            return TaskStatus.DONE
        elif isinstance(item, ChangeFormation):
            self.task = FormationTask(ctrl, t_s, c.formation_margin_s, name=item.formation_name,
                                      transition_time_s=item.transition_time_limit_s)
            events.append(statustext(f"formation change to {item.formation_name} (mission item {item.seq})"))
        elif isinstance(item, SetArmActuators):
            if ctrl.model_mode == "switching":
                self.task = None
                self.last_failure = ("DO_SET_ACTUATOR needs the LPV attitude model "
                                     "(start foldquad-fc with --mode lpv)")
                events.append(Event(EventKind.MISSION_FAILED, seq=item.seq,
                                    text=f"mission item {item.seq} failed: {self.last_failure}",
                                    severity=Severity.ERROR))
                self.state = MissionState.PAUSED
                ctrl.hold_at(None)
                return None
            targets = arm_targets_from_normalised(ctrl.final_servo_targets_rad, item.normalised_angles)
            self.task = FormationTask(ctrl, t_s, c.formation_margin_s, angles_rad=targets)
        else:  # pragma: no cover - validate_item produces only the types above
            raise TypeError(f"unknown mission item {item!r}")
        return None


__all__ = ["Event", "EventKind", "FlightTaskConfig", "FormationTask", "GotoTask", "LandDetector",
           "LandTask", "MissionExecutor", "RtlTask", "Severity", "TaskStatus",
           "arm_targets_from_normalised", "landing_descent", "statustext"]
