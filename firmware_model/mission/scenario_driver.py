"""Scenario logic that is not a mission: arm at t = 0, fly the waypoints, change formations.

A :class:`~firmware_model.mission.flight_logic.FlightLogic`, used by the controller process
started with ``--scenario`` and by the in-process loop (``foldquad sim``); a mission
scenario goes through the ground-station interface (the commander) instead.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from foldquad_core.messages import ActuatorStatus, BatteryStatus, StateEstimate
from foldquad_core.scenario import Scenario
from firmware_model.control.flight_controller import FlightController
from firmware_model.control.reference_generator import Waypoint


def scenario_waypoints(scenario: Scenario) -> list[Waypoint]:
    return [Waypoint(position_ned_m=w.position_ned_m, hold_time_s=w.hold_time_s,
                     acceptance_radius_m=w.acceptance_radius_m, speed_m_s=w.speed_m_s)
            for w in scenario.waypoints]


#: ``flight_mode`` of a flight a scenario file scripts (no commander, so no PX4 mode).
SCENARIO_FLIGHT_MODE = "scenario"


class ScenarioDriver:
    """Scenario logic that is not a mission: arm at t = 0, waypoints, formation changes.

    (The MAVLink run does the same through the ground-station interface.)

    Parameters
    ----------
    scenario : Scenario
    controller : FlightController
    log : callable, optional
        Where the one-line failure records go (default: stderr, ``foldquad-fc: …``).
    """

    def __init__(self, scenario: Scenario, controller: FlightController,
                 log: Callable[[str], None] | None = None) -> None:
        self.scenario = scenario
        self.controller = controller
        self._log = log or (lambda text: print(f"foldquad-fc: {text}", file=sys.stderr, flush=True))
        self._notices_seen = len(controller.failure_notices)
        self.estimate: StateEstimate | None = None
        self.actuators: ActuatorStatus | None = None
        self.battery: BatteryStatus | None = None
        self.blind_descent = False
        self.failsafe_events: list[dict] = []
        self._next_change = 0
        self.segments: list[dict] = [{"name": scenario.initial_formation, "t_start_s": 0.0}]
        self.reached: set[int] = set()
        controller.armed = True
        if scenario.cruise_speed_m_s is not None:
            controller.reference.set_cruise_speed(scenario.cruise_speed_m_s)
        controller.set_waypoints(scenario_waypoints(scenario))

    def _change(self, t_s: float, name: str) -> None:
        if name == self.controller.formation:
            return
        self.controller.command_formation(name)
        self.segments[-1]["t_end_s"] = t_s
        self.segments.append({"name": name, "t_start_s": t_s})

    @property
    def waypoints_total(self) -> int:
        return len(self.scenario.waypoints)

    @property
    def flight_mode(self) -> str:
        return SCENARIO_FLIGHT_MODE

    def observe(self, estimate: StateEstimate | None, actuators: ActuatorStatus | None,
                battery: BatteryStatus | None) -> None:
        self.estimate, self.actuators, self.battery = estimate, actuators, battery

    def on_blind_touchdown(self) -> None:
        pass

    def before_tick(self, t_s: float) -> None:
        sched = self.scenario.formation_schedule
        while self._next_change < len(sched) and sched[self._next_change].time_s <= t_s + 1e-9:
            self._change(t_s, sched[self._next_change].formation)
            self._next_change += 1

    def after_tick(self, t_s: float) -> None:
        self._report_failures()
        tel = self.controller.last
        if tel is None:
            return
        for i in tel.newly_reached:
            self.reached.add(i)
            wp = self.scenario.waypoints[i] if 0 <= i < len(self.scenario.waypoints) else None
            if wp is not None and wp.formation is not None:
                self._change(t_s, wp.formation)

    def _report_failures(self) -> None:
        """What the controller's failure detector found, one line each (the commander sends STATUSTEXTs)."""
        notices = self.controller.failure_notices
        for t_n, text in notices[self._notices_seen:]:
            self._log(f"{text} at t={t_n:.2f} s")
        self._notices_seen = len(notices)

    def finish(self, t_s: float) -> list[dict]:
        self.segments[-1]["t_end_s"] = t_s
        return self.segments
