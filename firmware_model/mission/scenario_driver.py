"""Scenario logic that is not a mission: arm at t = 0, fly the waypoints, change formations.

Used by the controller process started with ``--scenario`` and by the in-process loop
(``foldquad sim``); a mission scenario goes through the ground-station interface instead.
"""

from __future__ import annotations

from foldquad_core.scenario import Scenario
from firmware_model.control.flight_controller import FlightController
from firmware_model.control.reference_generator import Waypoint


def scenario_waypoints(scenario: Scenario) -> list[Waypoint]:
    return [Waypoint(position_ned_m=w.position_ned_m, hold_time_s=w.hold_time_s,
                     acceptance_radius_m=w.acceptance_radius_m, speed_m_s=w.speed_m_s)
            for w in scenario.waypoints]


class ScenarioDriver:
    """Scenario logic that is not a mission: arm at t = 0, waypoints, formation changes.

    (The MAVLink run does the same through the ground-station interface.)
    """

    def __init__(self, scenario: Scenario, controller: FlightController) -> None:
        self.scenario = scenario
        self.controller = controller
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

    def before_tick(self, t_s: float) -> None:
        sched = self.scenario.formation_schedule
        while self._next_change < len(sched) and sched[self._next_change].time_s <= t_s + 1e-9:
            self._change(t_s, sched[self._next_change].formation)
            self._next_change += 1

    def after_tick(self, t_s: float) -> None:
        tel = self.controller.last
        if tel is None:
            return
        for i in tel.newly_reached:
            self.reached.add(i)
            wp = self.scenario.waypoints[i] if 0 <= i < len(self.scenario.waypoints) else None
            if wp is not None and wp.formation is not None:
                self._change(t_s, wp.formation)

    def finish(self, t_s: float) -> list[dict]:
        self.segments[-1]["t_end_s"] = t_s
        return self.segments
