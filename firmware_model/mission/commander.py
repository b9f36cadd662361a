"""The commander: flight modes and arming, the state machine the commands end in.

It is the vehicle-side logic behind the ground-station interface and is pure: no
sockets, no pymavlink. The MAVLink link (:mod:`firmware_model.mavlink.gcs_link`)
decodes a command, calls one entry point here and sends back the
:class:`CommandResult` it returns (a MAV_RESULT plus, for DENIED /
TEMPORARILY_REJECTED / FAILED, the reason it sends as STATUSTEXT). Things that happen
later (a formation change completing, a mission item reached, a failsafe) are queued
as :class:`~firmware_model.mission.executor.Event` objects that the link drains.

As PX4 splits its commander, the rooms beside this one: the command handlers
(:mod:`firmware_model.mission.commander_commands`: take-off, land, RTL, DO_SET_MODE, missions,
reposition, speed, formation changes and DO_SET_ACTUATOR; inherited, so called on the
commander as before, and :class:`CommandResult` lives there), the failsafe manager
(:mod:`firmware_model.mission.failsafe`, which acts through this commander's modes), the
OFFBOARD setpoint stream (:mod:`firmware_model.mission.offboard`), the settings
(:mod:`firmware_model.mission.commander_settings`) and the mission executor and flight
tasks (:mod:`firmware_model.mission.executor`).

It is a :class:`~firmware_model.mission.flight_logic.FlightLogic`, driven by the control
loop as the scenario driver is::

    commander.observe(estimate, actuators, battery)   # latest SITL inputs
    commander.before_tick(t_s)
    command = controller.step(estimate, actuators)
    commander.after_tick(t_s)

Clocks: flight logic runs on the controller's simulation time ``t_s``. The offboard
setpoint-stream timeout faces a companion computer on the other end of a socket and
counts *wall* time (``wall_clock``, default ``time.monotonic``, injected for tests).

Modes (PX4 custom modes, ``custom_mode = main << 16 | sub << 24``)
------------------------------------------------------------------
=================  ==========  ===================================================
mode               main/sub    behaviour
=================  ==========  ===================================================
POSCTL             3 / 0       hold the current position (there is no RC input)
AUTO.LOITER        4 / 3       hold (the default mode after boot, take-off, mission)
AUTO.TAKEOFF       4 / 2       climb vertically to the take-off altitude, then hold
AUTO.MISSION       4 / 4       run the uploaded mission from the current item
AUTO.RTL           4 / 5       climb to the RTL altitude, fly above home, land
AUTO.LAND          4 / 6       descend where the vehicle is, land, disarm
OFFBOARD           6 / 0       follow SET_POSITION_TARGET_LOCAL_NED setpoints
=================  ==========  ===================================================

A mode can be selected while disarmed (TAKEOFF and MISSION then start when the vehicle
is armed), as in PX4.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from foldquad_core.airframe import formation_angles
from foldquad_core.constants import FORCE_ARM_MAGIC, MAV_CMD_FORMATION
from foldquad_core.px4_vocabulary import LandedState, MavResult, Mode, mode_from_custom_mode, mode_from_px4
from foldquad_core.messages import ActuatorStatus, StateEstimate
from firmware_model.control.failure_detector import CBRK_FLIGHTTERM_KEY
from firmware_model.control.flight_controller import FlightController
from foldquad_core.geo import HomePosition
from firmware_model.mission.commander_commands import (ACCEPTED, CMD_DO_SET_ACTUATOR, CommandResult,
                                                     CommanderCommands, _denied)
from firmware_model.mission.commander_settings import CommanderConfig
from firmware_model.mission.executor import (Event, EventKind, FormationTask, GotoTask,
                                             LandDetector, LandTask, MissionExecutor, RtlTask, Severity,
                                             TaskStatus, landing_descent, statustext)
from firmware_model.mission.failsafe import (BatteryLevel, FailsafeAction, FailsafeManager, battery_level,
                                             geofence_violation, mission_geofence_rejection)
from firmware_model.mission.flight_logic import ModeTellingTheController
from firmware_model.mission.items import (DEFAULT_FORMATION_NAMES, Mission, MissionRejection, MissionState,
                                          Takeoff)
from firmware_model.mission.offboard import OffboardSetpoints
from foldquad_core.messages import BatteryStatus
from foldquad_core.finite import all_finite

# --------------------------------------------------------------------------------------
# The commander
# --------------------------------------------------------------------------------------
class Commander(CommanderCommands):
    """Modes and arming around a :class:`FlightController`; the command handlers are
    inherited (:class:`~firmware_model.mission.commander_commands.CommanderCommands`).

    Parameters
    ----------
    controller : FlightController
    home : HomePosition
        The configured NED origin (reported as HOME_POSITION; RTL returns above it). With an
        onboard EKF that sets its origin from GPS (``estimator``), :attr:`home` is that origin
        once it is set and the configured one is not used.
    config : CommanderConfig
    formation_names : sequence of str
        The formation list in the index order of the formation command (param1).
    wall_clock : callable
        Wall-clock seconds for the offboard stream timeout (default ``time.monotonic``).
    log : callable
        Where the one-line failsafe and failure records go (default: stderr, ``foldquad-fc: failsafe: …``).
    """

    #: the flight mode; setting another one tells the controller (FlightController.flight_mode_changed)
    mode = ModeTellingTheController("ctrl")

    def __init__(self, controller: FlightController, home: HomePosition,
                 config: CommanderConfig = CommanderConfig(),
                 formation_names: Sequence[str] = DEFAULT_FORMATION_NAMES,
                 wall_clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] | None = None) -> None:
        self.ctrl = controller
        #: firmware_model.sensor_health.SensorHealthMonitor of the raw sensors, if attached
        self.sensor_health = None
        #: The onboard EKF (firmware_model.estimation.onboard.OnboardEstimator) when the vehicle flies on
        #: it (--estimator ekf): ESTIMATOR_STATUS reads it. None: flying on the SITL's estimate.
        self.estimator = None
        self._notices_seen = len(controller.failure_notices)
        self._home = home
        self.config = config
        self.formation_names = tuple(formation_names)
        self._wall = wall_clock
        self.detector = LandDetector(config.tasks, controller.airframe.hover_thrust_n)
        self.executor = MissionExecutor(controller, config.tasks, self.detector,
                                        controller.tuning.reference.cruise_speed_m_s)
        self._mode = Mode.LOITER
        self.estimate: StateEstimate | None = None
        self.actuators: ActuatorStatus | None = None
        self.t_s = 0.0
        self._armed_at_s: float | None = None   # the first arming's simulation time
        self._task: GotoTask | LandTask | RtlTask | None = None
        self._task_is_takeoff = False
        self._takeoff_down_m = -config.takeoff_altitude_m
        self._formation: FormationTask | None = None
        self._formation_command = MAV_CMD_FORMATION
        self._formation_progress = -1
        self._events: deque[Event] = deque(maxlen=256)
        #: the OFFBOARD setpoint stream (firmware_model.mission.offboard)
        self.offboard = OffboardSetpoints(controller, wall_clock)
        self._log = log or (lambda text: print(f"foldquad-fc: {text}", file=sys.stderr, flush=True))
        self.battery: BatteryStatus | None = None
        #: The failsafes (battery, geofence, data link, stale sensors, auto-disarm, failure
        #: detector), carried out through this commander's modes (FailsafeHost)
        self.failsafe = FailsafeManager(config.failsafe, self.detector, self, self._log,
                                        lambda text, severity: self._emit(statustext(text, severity)),
                                        operator_clock=wall_clock)
        self.segments: list[dict] = [{"name": controller.formation, "t_start_s": 0.0}]
        self.counters = {"commands_accepted": 0, "commands_rejected": 0, "failsafes": 0,
                         "offboard_setpoints": 0, "events_dropped": 0}

    # -- wiring ----------------------------------------------------------------------
    def observe(self, estimate: StateEstimate | None, actuators: ActuatorStatus | None,
                battery: BatteryStatus | None) -> None:
        """The latest state estimate, actuator status and battery measurement (BATTERY_STATUS)."""
        self.estimate = estimate
        self.actuators = actuators
        self.battery = battery

    def before_tick(self, t_s: float) -> None:
        """Before ``FlightController.step``: the stale-sensor watchdog, failsafes on wall time."""
        self.t_s = t_s
        self.failsafe.watch_estimate(t_s, self.estimate)
        if self.mode is Mode.OFFBOARD and self._offboard_stale():
            self.counters["failsafes"] += 1
            self._emit(statustext(f"offboard setpoints lost for {self.config.offboard_loss_timeout_s:.1f} s: "
                                  f"holding position", Severity.WARNING))
            self._enter_hold()

    def after_tick(self, t_s: float) -> None:
        """After ``FlightController.step``: land detector, mode tasks, mission, formation change."""
        self.t_s = t_s
        est, act = self.estimate, self.actuators
        if est is None or act is None:
            return
        if self.blind_descent:
            return   # flown by the blind descent until touchdown (no estimate to act on)
        self.detector.update(t_s, est, self.ctrl.thrust_sent_n, landing_descent(self._active_task()))
        self.failsafe.check(t_s, est, self.battery)
        if self.ctrl.formation != self.segments[-1]["name"]:
            self.segments[-1]["t_end_s"] = t_s
            self.segments.append({"name": self.ctrl.formation, "t_start_s": t_s})
        if self._task is not None and self.ctrl.armed:
            st = self._task.update(t_s, est, act)
            if st is TaskStatus.DONE:
                self._task_done()
        if self.mode is Mode.MISSION and self.ctrl.armed:
            for ev in self.executor.update(t_s, est, act):
                self._emit(ev)
                if ev.kind is EventKind.MISSION_FINISHED:
                    self._mission_over(landed=not self.ctrl.armed)
                elif ev.kind is EventKind.MISSION_FAILED:
                    self._mission_over(landed=not self.ctrl.armed)
        elif self.mode is Mode.MISSION and not self.ctrl.armed and self.executor.active:
            # disarmed by a mission landing
            self.executor.pause()
        if self._formation is not None:
            self._update_formation(t_s, est, act)
        if len(self.ctrl.failure_notices) > self._notices_seen:
            self._on_failures()

    def _on_failures(self) -> None:
        """What the controller's failure detector found: the failsafe manager reports it and acts."""
        new = self.ctrl.failure_notices[self._notices_seen:]
        self._notices_seen = len(self.ctrl.failure_notices)
        self.failsafe.on_failure_notices(new, self.ctrl.failure_config.motor_action,
                                         self.ctrl.attitude_detector.failure)

    def report(self, text: str, severity: Severity = Severity.INFO) -> None:
        """A STATUSTEXT for ground stations and a line for the process log."""
        self._emit(statustext(text, severity))
        self._log(text)

    def finish(self, t_s: float) -> list[dict]:
        """Close the formation segments (``FlightLogic.finish``)."""
        self.segments[-1]["t_end_s"] = t_s
        return self.segments

    @property
    def reached(self) -> set[int]:
        """Mission items reached so far."""
        return set(self.executor.reached_log)

    @property
    def waypoints_total(self) -> int:
        """Items of the uploaded mission (0 without one)."""
        return self.executor.mission.count if self.executor.mission else 0

    def drain_events(self) -> list[Event]:
        """Events since the last call (oldest first)."""
        out = list(self._events)
        self._events.clear()
        return out

    def _emit(self, ev: Event) -> None:
        if len(self._events) == self._events.maxlen:
            self.counters["events_dropped"] += 1
        self._events.append(ev)

    # -- telemetry -------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self.ctrl.armed)

    @property
    def flight_mode(self) -> str:
        """PX4's name of the mode now (``AUTO.MISSION``, …; FlightLogic, the flight log)."""
        return self.mode.label

    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    @property
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE from the land detector and the running task."""
        if self.estimate is None:
            return LandedState.UNDEFINED
        landing = self.failsafe.blind_descent or isinstance(self._active_task(), LandTask) or (
            isinstance(self._active_task(), RtlTask) and self._active_task().landing)
        if self.armed and landing and not self.detector.landed:
            return LandedState.LANDING
        if self.armed and self._takeoff_running():
            return LandedState.TAKEOFF
        return LandedState.ON_GROUND if self.detector.landed else LandedState.IN_AIR

    @property
    def mission_seq(self) -> int:
        return self.executor.current_seq

    @property
    def mission_state(self) -> MissionState:
        return self.executor.state

    @property
    def formation(self) -> str:
        """Commanded formation name (``"custom"`` after DO_SET_ACTUATOR)."""
        return self.ctrl.formation

    @property
    def arm_angles_rad(self) -> np.ndarray:
        if self.actuators is None:
            return np.asarray(self.ctrl.servo_targets_rad, dtype=float)
        return np.asarray(self.actuators.arm_angles_rad, dtype=float)

    @property
    def motor_thrusts_n(self) -> np.ndarray:
        if self.actuators is None:
            return np.zeros(4)
        return np.asarray(self.actuators.motor_thrust_n, dtype=float)

    @property
    def home(self) -> HomePosition:
        """The local frame's origin on the earth (HOME_POSITION; missions, RTL, the global position are
        about it): the EKF's origin when it sets one from GPS, else the configured home."""
        est = self.estimator
        if est is not None and est.origin_from_gps and est.origin.origin is not None:
            return est.origin.origin
        return self._home

    @property
    def home_known(self) -> bool:
        """False while a GPS-aided EKF has no origin yet (no HOME_POSITION, no global position, not armable)."""
        est = self.estimator
        return est is None or not est.origin_from_gps or est.origin.origin is not None

    @property
    def formation_change_running(self) -> bool:
        return self._formation is not None or self.executor.formation_busy

    def prearm_check(self) -> tuple[bool, str]:
        """(ok, reason of the first failing check)."""
        est, act = self.estimate, self.actuators
        if est is None or act is None:
            return False, "no state estimate yet"
        fields = (est.position_ned_m, est.velocity_ned_m_s, est.quaternion_wxyz, est.angular_velocity_frd_rad_s)
        if not all(np.all(np.isfinite(np.asarray(f, dtype=float))) for f in fields):
            return False, "state estimate is not finite"
        if self.estimator is not None:
            why = self.estimator.arming_refusal()   # PX4: "EKF origin not set" / its GPS checks / not converged
            if why:
                return False, why
        sh = self.sensor_health
        if sh is not None and sh.unhealthy:
            return False, "sensor failure: " + ", ".join(f"{k} {v}" for k, v in sorted(sh.failed.items()))
        if not self.detector.landed:
            return False, "vehicle is not on the ground"
        if self.failsafe.sensor_watchdog.stale:
            return False, "state estimate is stale"
        if self.battery is not None and battery_level(self.battery.remaining, self.config.failsafe) \
                >= BatteryLevel.CRITICAL:
            return False, f"battery {100 * self.battery.remaining:.0f} % is at or below BAT_CRIT_THR"
        if self.formation_change_running or not self.ctrl.formation_reached(act.arm_angles_rad):
            return False, "arms are not at a formation (servos moving)"
        return True, ""

    # -- arming ------------------------------------------------------------------------
    @property
    def armed_at_s(self) -> float:
        """Simulation time of the first arming, s (0 before it; FlightLogic)."""
        return 0.0 if self._armed_at_s is None else self._armed_at_s

    def arm(self, arm: bool, force: bool = False) -> CommandResult:
        """MAV_CMD_COMPONENT_ARM_DISARM (param1 = 1 arm / 0 disarm, param2 = 21196 force)."""
        if arm:
            if self.failsafe.terminated:
                return self._reject(_denied("flight terminated: restart foldquad-fc to fly again"))
            if self.armed:
                if self.detector.landed:
                    return self._ok()
                return self._reject(_denied("already armed and flying"))
            if self.mode in (Mode.LAND, Mode.RTL) and not force:
                return self._reject(_denied(f"arming is not allowed in {self.mode.label}"))
            if self.mode is Mode.MISSION and (self.executor.mission is None
                                              or self.executor.mission.count == 0):
                return self._reject(_denied("AUTO.MISSION selected but no mission is uploaded"))
            if self.mode is Mode.OFFBOARD and self._offboard_stale():
                return self._reject(_denied("OFFBOARD selected but no setpoint stream"))
            if not force:
                ok, why = self.prearm_check()
                if not ok:
                    return self._reject(_denied(f"pre-arm check failed: {why}"))
            self.ctrl.armed = True
            self.failsafe.on_armed()
            if self._armed_at_s is None:
                self._armed_at_s = self.t_s
            self._emit(statustext("armed" + (" (forced)" if force else "")))
            self._start_mode_after_arming()
            return self._ok()
        if not self.armed:
            return self._ok()
        if not self.detector.landed and not force:
            return self._reject(_denied(f"in flight: land first (or force with param2 = {FORCE_ARM_MAGIC:g})"))
        self._disarm("disarmed" + (" (forced)" if force else ""))
        return self._ok()

    def _disarm(self, text: str) -> None:
        self.ctrl.armed = False
        self._task = None
        self.executor.pause()
        self.failsafe.on_disarmed()
        self._emit(statustext(text))

    def _start_mode_after_arming(self) -> None:
        if self.mode is Mode.TAKEOFF:
            self._start_takeoff()
        elif self.mode is Mode.MISSION:
            self.executor.start(None)
            self._emit(statustext(f"mission started at item {self.executor.current_seq}"))
        elif self.mode is Mode.OFFBOARD:
            self.offboard.applied = None
            self._apply_offboard()
        else:
            self._hold_here()

    # -- modes ---------------------------------------------------------------------------
    def set_mode(self, mode: Mode) -> CommandResult:
        """Switch flight mode (DO_SET_MODE, or the mode part of another command)."""
        if mode is Mode.MISSION and (self.executor.mission is None or self.executor.mission.count == 0):
            return self._reject(_denied("no mission uploaded"))
        if mode is Mode.MISSION and mode is not self.mode:
            # the fence may have shrunk since the upload
            bad = self.check_mission_geofence(self.executor.mission)
            if bad is not None:
                return self._reject(_denied(f"mission refused: {bad.reason}"))
        if self.failsafe.blind_descent and mode is not Mode.LAND:
            return self._reject(_denied("blind descent (stale state estimate): only LAND until touchdown"))
        if mode is Mode.OFFBOARD and self._offboard_stale():
            return self._reject(_denied("no offboard setpoint stream (send SET_POSITION_TARGET_LOCAL_NED first)"))
        if mode is Mode.RTL and self.armed and self.detector.landed:
            return self._reject(_denied("RTL: already on the ground"))
        if mode is self.mode and mode is not Mode.TAKEOFF:
            return self._ok()
        prev = self.mode
        if prev is Mode.MISSION:
            self.executor.pause()
        self._task = None
        self.mode = mode
        self._emit(statustext(f"mode {mode.label}"))
        if not self.armed:
            return self._ok()
        if mode in (Mode.LOITER, Mode.POSCTL):
            self._hold_here()
        elif mode is Mode.TAKEOFF:
            self._start_takeoff()
        elif mode is Mode.LAND:
            if not self.detector.landed:
                self._task = LandTask(self.ctrl, self.config.tasks, self.detector, self._estimate_or_home())
        elif mode is Mode.RTL:
            self._task = RtlTask(self.ctrl, self.config.tasks, self.detector, self._estimate_or_home())
        elif mode is Mode.MISSION:
            self.executor.start(None)
            self._emit(statustext(f"mission started at item {self.executor.current_seq}"))
        elif mode is Mode.OFFBOARD:
            self.offboard.applied = None
            self._apply_offboard()
        return self._ok()

    def _start_takeoff(self) -> None:
        est = self._estimate_or_home()
        p = np.asarray(est.position_ned_m, dtype=float)
        down = min(self._takeoff_down_m, float(p[2]))   # never a "take-off" downwards
        self.detector.reset_airborne()
        self._task = GotoTask(self.ctrl, (float(p[0]), float(p[1]), down),
                              acceptance_radius_m=self.config.tasks.default_acceptance_radius_m,
                              speed_m_s=self.config.tasks.takeoff_speed_m_s)
        self._task_is_takeoff = True

    def _task_done(self) -> None:
        task = self._task
        self._task = None
        if isinstance(task, (LandTask, RtlTask)):
            self._emit(statustext("landed, disarmed"))
            self.mode = Mode.LOITER
            self._hold_here()
        elif self._task_is_takeoff:
            self._emit(statustext("take-off complete: holding"))
            self.mode = Mode.LOITER
        self._task_is_takeoff = False

    def _takeoff_running(self) -> bool:
        if self._task is not None and self._task_is_takeoff:
            return True
        m = self.executor.mission
        return (self.mode is Mode.MISSION and self.executor.active and self.executor.task is not None
                and m is not None and self.executor.current_seq < m.count
                and isinstance(m.items[self.executor.current_seq], Takeoff))

    def _active_task(self):
        if self._task is not None:
            return self._task
        if self.mode is Mode.MISSION and self.executor.active:
            return self.executor.task
        return None

    def _mission_over(self, landed: bool) -> None:
        self.mode = Mode.LOITER
        self._emit(statustext("mode AUTO.LOITER"))
        self._hold_here()

    def _estimate_or_home(self) -> StateEstimate:
        if self.estimate is not None and all_finite(self.estimate.position_ned_m):
            return self.estimate
        z = np.zeros(3)
        return StateEstimate(0, z, z, np.array([1.0, 0.0, 0.0, 0.0]), z)

    def _hold_here(self) -> None:
        """Hold: brake to a stop in the air; on the ground keep the thrust below the weight."""
        if self.detector.landed and self.estimate is not None and all_finite(self.estimate.position_ned_m):
            p = self.estimate.position_ned_m
            self.ctrl.hold_at(np.array([p[0], p[1], self.config.tasks.land_target_below_ground_m]))
        else:
            self.ctrl.hold_at(None)

    def _enter_hold(self) -> None:
        if self.mode is Mode.MISSION:
            self.executor.pause()
        self._task = None
        self.mode = Mode.LOITER
        if self.armed:
            self._hold_here()

    # -- offboard (firmware_model.mission.offboard) ------------------------------------------
    def offboard_setpoint(self, position_ned_m: np.ndarray | None, velocity_ned_m_s: np.ndarray | None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: a position and/or velocity setpoint (None = ignored field)."""
        if self.offboard.setpoint(position_ned_m, velocity_ned_m_s):
            self.counters["offboard_setpoints"] += 1
            if self.mode is Mode.OFFBOARD and self.armed:
                self._apply_offboard()

    def _offboard_stale(self) -> bool:
        return self.offboard.stale(self.config.offboard_loss_timeout_s)

    def _apply_offboard(self) -> None:
        self.offboard.apply(self.config, self._estimate_or_home().position_ned_m,
                            lambda text: self._emit(statustext(text, Severity.WARNING)))

    # -- failsafes (firmware_model.mission.failsafe.FailsafeManager acts through these) ----------
    def failsafe_hold(self) -> None:
        prev = self.mode
        self._enter_hold()
        if prev is not Mode.LOITER:
            self._emit(statustext("mode AUTO.LOITER"))

    def failsafe_return(self) -> None:
        if not self.set_mode(Mode.RTL).ok:
            self.set_mode(Mode.LAND)

    def failsafe_land(self) -> None:
        self.set_mode(Mode.LAND)

    def failsafe_blind_descent(self) -> None:
        self._task = None
        if self.mode is Mode.MISSION:
            self.executor.pause()
        self.mode = Mode.LAND

    def disarm(self, text: str) -> None:
        self._disarm(text)

    def auto_disarm(self, text: str = "landed, disarmed") -> None:
        self._disarm(text)
        self.mode = Mode.LOITER
        self._hold_here()

    def on_blind_touchdown(self) -> None:
        """The blind descent sensed the ground: disarm (the stale-sensor failsafe ends here)."""
        self.failsafe.on_blind_touchdown()

    def on_estimator_degraded(self, sensor: str, detail: str, estimate_held: bool) -> None:
        """The onboard EKF lost a sensor it flies on: the failsafe lands (a fallback holds the estimate)
        or terminates."""
        self.failsafe.on_estimator_degraded(sensor, detail, estimate_held,
                                            self.ctrl.failure_config.cbrk_flightterm != CBRK_FLIGHTTERM_KEY)

    @property
    def blind_descent(self) -> bool:
        return self.failsafe.blind_descent

    @property
    def failsafe_events(self) -> list[dict]:
        return self.failsafe.events

    @property
    def failsafe_action(self) -> FailsafeAction:
        """The failsafe action in force (NONE once the ground station changed the mode)."""
        return self.failsafe.action

    @property
    def terminated(self) -> bool:
        return self.failsafe.terminated

    @property
    def datalink_lost(self) -> bool:
        return self.failsafe.datalink_lost

    # -- geofence on setpoints -------------------------------------------------------------
    def geofence_reason(self, position_ned_m) -> str:
        """Why a setpoint is outside the geofence ("" if it is inside or the fence is off)."""
        return geofence_violation(position_ned_m, self.config.failsafe)

    def check_mission_geofence(self, mission: Mission) -> MissionRejection | None:
        """The first mission item outside the geofence, as a MISSION_ACK rejection (or None)."""
        return mission_geofence_rejection(mission, self.config.failsafe)

    # -- data link -----------------------------------------------------------------------
    def on_datalink_lost(self, silent_s: float) -> None:
        """The ground station's heartbeat stopped (the link measures it on wall time): NAV_DLL_ACT."""
        self.failsafe.on_datalink_lost(silent_s)

    def on_datalink_regained(self) -> None:
        self.failsafe.on_datalink_regained()

    # -- bookkeeping ---------------------------------------------------------------------
    def update_config(self, config: CommanderConfig) -> None:
        """Replace the configuration (parameter changes); tasks started later use it."""
        self.config = config
        self.detector.config = config.tasks
        self.executor.config = config.tasks
        self.failsafe.config = config.failsafe

    def _ok(self) -> CommandResult:
        self.counters["commands_accepted"] += 1
        return ACCEPTED

    def _reject(self, r: CommandResult) -> CommandResult:
        self.counters["commands_rejected"] += 1
        return r

    def formation_angles_rad(self, name: str) -> np.ndarray:
        return formation_angles(self.ctrl.airframe, name)


__all__ = ["ACCEPTED", "CMD_DO_SET_ACTUATOR", "CommandResult", "Commander", "LandedState", "MavResult", "Mode",
           "mode_from_custom_mode", "mode_from_px4"]
