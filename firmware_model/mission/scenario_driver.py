"""Scenario logic that is not a mission: arm at t = 0, fly the waypoints, change formations.

A :class:`~firmware_model.mission.flight_logic.FlightLogic`, used by the controller process
started with ``--scenario`` and by the in-process loop (``foldquad sim``); a mission
scenario goes through the ground-station interface (the commander) instead.

The failsafes act here as in the commander (:class:`~firmware_model.mission.failsafe.FailsafeManager`,
docs/failsafes.md) except those that need a ground station (data-link loss, offboard
setpoint loss): battery, geofence, stale sensors (blind descent), auto-disarm after a
landing, and the failure detector's motor action. A failsafe's hold, return or landing
ends the script (no more waypoints or formation changes) and flies the commander's flight
task (:mod:`firmware_model.mission.executor`) instead.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np

from foldquad_core.messages import ActuatorStatus, BatteryStatus, StateEstimate
from foldquad_core.px4_vocabulary import Mode
from foldquad_core.scenario import Scenario
from foldquad_core.finite import all_finite
from firmware_model.control.failure_detector import CBRK_FLIGHTTERM_KEY
from firmware_model.control.flight_controller import FlightController
from firmware_model.control.reference_generator import Waypoint
from firmware_model.mission.executor import (FlightTaskConfig, LandDetector, LandTask, RtlTask, TaskStatus,
                                             landing_descent)
from firmware_model.mission.failsafe import FailsafeConfig, FailsafeManager
from firmware_model.mission.flight_logic import ModeTellingTheController


def scenario_waypoints(scenario: Scenario) -> list[Waypoint]:
    return [Waypoint(position_ned_m=w.position_ned_m, hold_time_s=w.hold_time_s,
                     acceptance_radius_m=w.acceptance_radius_m, speed_m_s=w.speed_m_s)
            for w in scenario.waypoints]


#: ``flight_mode`` of a flight a scenario file scripts (no commander, so no PX4 mode).
SCENARIO_FLIGHT_MODE = "scenario"


class ScenarioDriver:
    """Scenario logic that is not a mission: arm at t = 0, waypoints, formation changes.

    (The MAVLink run does the same through the ground-station interface.) While the script
    runs the mode is AUTO.MISSION; a failsafe puts it in AUTO.LOITER, AUTO.RTL or AUTO.LAND.

    Parameters
    ----------
    scenario : Scenario
    controller : FlightController
    failsafe : FailsafeConfig
        The failsafe parameters (``configs/gcs.yaml`` section ``failsafe`` in ``foldquad-fc``).
    tasks : FlightTaskConfig
        How a failsafe's return and landing fly, and the land detector.
    log : callable, optional
        Where the one-line failsafe and failure records go (default: stderr, ``foldquad-fc: …``).
    """

    #: the flight mode; setting another one tells the controller (FlightController.flight_mode_changed)
    mode = ModeTellingTheController("controller")

    def __init__(self, scenario: Scenario, controller: FlightController,
                 failsafe: FailsafeConfig = FailsafeConfig(), tasks: FlightTaskConfig = FlightTaskConfig(),
                 log: Callable[[str], None] | None = None) -> None:
        self.scenario = scenario
        self.controller = controller
        self.tasks = tasks
        self._log = log or (lambda text: print(f"foldquad-fc: {text}", file=sys.stderr, flush=True))
        self._notices_seen = len(controller.failure_notices)
        self.estimate: StateEstimate | None = None
        self.actuators: ActuatorStatus | None = None
        self.battery: BatteryStatus | None = None
        self.detector = LandDetector(tasks, controller.airframe.hover_thrust_n)
        # no ground station: nothing to notify beyond the log line
        self.failsafe = FailsafeManager(failsafe, self.detector, self, self._log, lambda text, severity: None)
        self._mode = Mode.MISSION
        #: the failsafe's flight task (return, landing), once one took over from the script
        self._task: LandTask | RtlTask | None = None
        self._next_change = 0
        self.segments: list[dict] = [{"name": scenario.initial_formation, "t_start_s": 0.0}]
        self.reached: set[int] = set()
        #: The onboard EKF (attach_estimator), or None (flying on the SITL's estimate)
        self.estimator = None
        #: armed at t = 0, or (onboard EKF) when the EKF may arm: its origin set (GPS) or its filter
        #: aligned and converged (motion capture): the pre-arm check of a ground-station run
        self._waiting_to_arm = False
        #: when the script armed, s (0 unless the onboard EKF held it on the ground)
        self.armed_at_s = 0.0
        controller.armed = True
        self.failsafe.on_armed()
        if scenario.cruise_speed_m_s is not None:
            controller.reference.set_cruise_speed(scenario.cruise_speed_m_s)
        controller.set_waypoints(scenario_waypoints(scenario))

    def attach_estimator(self, onboard) -> None:
        """The onboard EKF the controller flies on (before the first tick). One that must first set
        its origin from GPS, or align and converge on the motion capture, keeps the vehicle disarmed
        on the ground until it has (the commander's pre-arm check,
        :meth:`~firmware_model.estimation.onboard.OnboardEstimator.arming_refusal`); then the script
        arms and starts. Otherwise nothing changes (armed at t = 0)."""
        self.estimator = onboard
        if onboard is None or not onboard.arming_refusal():
            return
        self.controller.armed = False
        self.failsafe.on_disarmed()
        self.controller.set_waypoints([])        # hold where it stands until armed
        self._waiting_to_arm = True

    def _arm_when_ready(self, t_s: float) -> bool:
        """Arm once the EKF may (origin, convergence); True while still waiting."""
        if self.estimator.arming_refusal():
            return True
        self._waiting_to_arm = False
        self.armed_at_s = float(t_s)
        self.controller.armed = True
        self.failsafe.on_armed()
        self.controller.set_waypoints(scenario_waypoints(self.scenario))
        self._log(f"EKF ready: armed at t={t_s:.2f} s")
        return False

    # -- FlightLogic ---------------------------------------------------------------------
    @property
    def blind_descent(self) -> bool:
        return self.failsafe.blind_descent

    @property
    def failsafe_events(self) -> list[dict]:
        return self.failsafe.events

    @property
    def waypoints_total(self) -> int:
        return len(self.scenario.waypoints)

    @property
    def flight_mode(self) -> str:
        """``scenario`` while the script flies; PX4's name of the failsafe's mode once one ended it."""
        return SCENARIO_FLIGHT_MODE if self.mode is Mode.MISSION else self.mode.label

    def observe(self, estimate: StateEstimate | None, actuators: ActuatorStatus | None,
                battery: BatteryStatus | None) -> None:
        self.estimate, self.actuators, self.battery = estimate, actuators, battery

    def on_blind_touchdown(self) -> None:
        self.failsafe.on_blind_touchdown()

    def on_estimator_degraded(self, sensor: str, detail: str, estimate_held: bool) -> None:
        self.failsafe.on_estimator_degraded(sensor, detail, estimate_held,
                                            self.controller.failure_config.cbrk_flightterm != CBRK_FLIGHTTERM_KEY)

    def before_tick(self, t_s: float) -> None:
        self.failsafe.watch_estimate(t_s, self.estimate)
        if self._waiting_to_arm and self._arm_when_ready(t_s):
            return
        if self.mode is not Mode.MISSION:
            return   # a failsafe ended the script
        sched = self.scenario.formation_schedule
        while self._next_change < len(sched) and sched[self._next_change].time_s <= t_s + 1e-9:
            self._change(t_s, sched[self._next_change].formation)
            self._next_change += 1

    def after_tick(self, t_s: float) -> None:
        notices = self.controller.failure_notices
        if len(notices) > self._notices_seen:
            new = notices[self._notices_seen:]
            self._notices_seen = len(notices)
            self.failsafe.on_failure_notices(new, self.controller.failure_config.motor_action,
                                             self.controller.attitude_detector.failure)
        est, act = self.estimate, self.actuators
        if est is not None and act is not None and not self.blind_descent:
            self.detector.update(t_s, est, self.controller.thrust_sent_n, landing_descent(self._task))
            self.failsafe.check(t_s, est, self.battery)
            if self._task is not None and self.controller.armed:
                if self._task.update(t_s, est, act) is TaskStatus.DONE:   # landed: the task disarmed
                    self._task = None
                    self.mode = Mode.LOITER
                    self._log(f"landed, disarmed at t={t_s:.2f} s")
        tel = self.controller.last
        if tel is None or self.mode is not Mode.MISSION:
            return
        for i in tel.newly_reached:
            self.reached.add(i)
            wp = self.scenario.waypoints[i] if 0 <= i < len(self.scenario.waypoints) else None
            if wp is not None and wp.formation is not None:
                self._change(t_s, wp.formation)

    def finish(self, t_s: float) -> list[dict]:
        self.segments[-1]["t_end_s"] = t_s
        return self.segments

    # -- FailsafeHost: a failsafe ends the script and flies a flight task ----------------
    @property
    def armed(self) -> bool:
        return bool(self.controller.armed)

    def failsafe_hold(self) -> None:
        self._task = None
        self.mode = Mode.LOITER
        if self.armed:
            self.controller.hold_at(None)   # brake to a stop where it is

    def failsafe_return(self) -> None:
        self.mode = Mode.RTL
        self._task = RtlTask(self.controller, self.tasks, self.detector, self._estimate_or_home())

    def failsafe_land(self) -> None:
        self.mode = Mode.LAND
        self._task = LandTask(self.controller, self.tasks, self.detector, self._estimate_or_home())

    def failsafe_blind_descent(self) -> None:
        self._task = None
        self.mode = Mode.LAND

    def disarm(self, text: str) -> None:
        self.controller.armed = False
        self._task = None
        if self.mode is Mode.MISSION:
            self.mode = Mode.LOITER   # the script does not start again
        self.failsafe.on_disarmed()
        self._log(f"{text} at t={self.failsafe.t_s:.2f} s")

    def auto_disarm(self, text: str = "landed, disarmed") -> None:
        self.disarm(text)
        self.mode = Mode.LOITER

    # -- the script ----------------------------------------------------------------------
    def _change(self, t_s: float, name: str) -> None:
        if name == self.controller.formation:
            return
        self.controller.command_formation(name)
        self.segments[-1]["t_end_s"] = t_s
        self.segments.append({"name": name, "t_start_s": t_s})

    def _estimate_or_home(self) -> StateEstimate:
        if self.estimate is not None and all_finite(self.estimate.position_ned_m):
            return self.estimate
        z = np.zeros(3)
        return StateEstimate(0, z, z, np.array([1.0, 0.0, 0.0, 0.0]), z)
