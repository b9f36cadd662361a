"""The FlightLogic contract (firmware_model/mission/flight_logic.py): the commander and the
scenario driver honour one interface, and the controller process calls only that interface."""

from __future__ import annotations

import dataclasses
import inspect
import time

import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.scenario import load_scenario
from foldquad_sitl.sitl_process import SitlServer, load_sitl_config
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.fc_process import FcProcess
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import load_commander_config
from firmware_model.mission.flight_logic import FlightLogic
from firmware_model.mission.scenario_driver import ScenarioDriver
from firmware_model.mission.settings import load_mission_settings

#: The protocol's methods and properties (what a control loop may call).
METHODS = ("observe", "before_tick", "after_tick", "on_blind_touchdown", "on_estimator_degraded", "finish")
PROPERTIES = ("blind_descent", "failsafe_events", "reached", "waypoints_total", "flight_mode")


def _logics():
    af = load_airframe()
    ctrl = FlightController(af, ControllerTuning.load(), 100, "X")
    com = Commander(ctrl, load_mission_settings().home, load_commander_config(), af.formation_names)
    ctrl2 = FlightController(af, ControllerTuning.load(), 100, "X")
    drv = ScenarioDriver(load_scenario("hover", af.formation_names), ctrl2, log=lambda text: None)
    return {"commander": com, "scenario_driver": drv}


@pytest.mark.parametrize("name", ["commander", "scenario_driver"])
def test_both_flight_logics_honour_one_signature(name):
    logic = _logics()[name]
    assert isinstance(logic, FlightLogic)
    for m in METHODS:
        want = list(inspect.signature(getattr(FlightLogic, m)).parameters)
        got = list(inspect.signature(getattr(type(logic), m)).parameters)
        # the same parameter names in the same order (a loop calls them positionally)
        assert got == want, f"{name}.{m}{got} differs from FlightLogic.{m}{want}"
    for p in PROPERTIES:
        assert hasattr(logic, p)
    # before any tick: nothing failed, nothing reached, not flying blind
    assert logic.blind_descent is False and logic.failsafe_events == [] and logic.reached == set()


def test_waypoints_total_counts_the_scenario_or_the_mission():
    logics = _logics()
    assert logics["scenario_driver"].waypoints_total == 1     # hover.yaml: one waypoint
    assert logics["commander"].waypoints_total == 0           # no mission uploaded


def test_flight_mode_is_the_px4_name_or_scenario():
    logics = _logics()
    assert logics["commander"].flight_mode == "AUTO.LOITER"     # the commander starts in hold
    assert logics["scenario_driver"].flight_mode == "scenario"


class RecordingLogic:
    """A FlightLogic around a ScenarioDriver that records every call, and every attribute the
    process asks for beyond the protocol (a ``getattr(logic, x, default)`` would show here)."""

    def __init__(self, inner: ScenarioDriver) -> None:
        self._inner = inner
        self.calls: list[tuple] = []
        self.asked: list[str] = []

    def __getattr__(self, name: str):
        self.__dict__.setdefault("asked", []).append(name)
        raise AttributeError(name)

    @property
    def blind_descent(self) -> bool:
        return self._inner.blind_descent

    @property
    def failsafe_events(self) -> list[dict]:
        return self._inner.failsafe_events

    @property
    def reached(self) -> set[int]:
        return self._inner.reached

    @property
    def waypoints_total(self) -> int:
        return self._inner.waypoints_total

    @property
    def flight_mode(self) -> str:
        return self._inner.flight_mode

    @property
    def armed_at_s(self) -> float:
        return self._inner.armed_at_s

    def observe(self, estimate, actuators, battery) -> None:
        self.calls.append(("observe", estimate, actuators, battery))
        self._inner.observe(estimate, actuators, battery)

    def before_tick(self, t_s: float) -> None:
        self.calls.append(("before_tick", t_s))
        self._inner.before_tick(t_s)

    def after_tick(self, t_s: float) -> None:
        self.calls.append(("after_tick", t_s))
        self._inner.after_tick(t_s)

    def on_blind_touchdown(self) -> None:
        self.calls.append(("on_blind_touchdown",))
        self._inner.on_blind_touchdown()

    def on_estimator_degraded(self, sensor: str, detail: str, estimate_held: bool) -> None:
        self.calls.append(("on_estimator_degraded", sensor, detail, estimate_held))
        self._inner.on_estimator_degraded(sensor, detail, estimate_held)

    def finish(self, t_s: float) -> list[dict]:
        self.calls.append(("finish", t_s))
        return self._inner.finish(t_s)


def test_fc_process_drives_the_logic_through_the_interface_only():
    # GIVEN the SITL and the controller process in lockstep in process, the hover scenario
    link, root = load_link_config()
    af = load_airframe()
    scenario = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=1.0)
    sitl = SitlServer(link, load_sitl_config(root, link), scenario, af, 7, log=lambda text: None)
    ctrl = FlightController(af, ControllerTuning.load(), link.hil_rate_hz, "X")
    logic = RecordingLogic(ScenarioDriver(scenario, ctrl, log=lambda text: None))
    fc = FcProcess(ctrl, logic, link.scaling, tick_us=link.tick_us)
    # WHEN 50 ticks (0.5 s) are flown and the summary is taken
    for _ in range(50):
        assert sitl.lockstep_tick(lambda msgs: fc.handle(msgs, time.perf_counter()))
    summary = fc.summary(final=True)
    # THEN every tick was observe -> before_tick -> after_tick at t = k * 10 ms
    ticks = [c for c in logic.calls if c[0] != "finish"]
    assert len(ticks) == 3 * 50
    for k in range(50):
        obs, before, after = ticks[3 * k: 3 * k + 3]
        assert obs[0] == "observe" and obs[1] is not None and obs[2] is not None
        assert before == ("before_tick", pytest.approx(k * 0.01, abs=1e-9))
        assert after == ("after_tick", pytest.approx(k * 0.01, abs=1e-9))
    # the estimate handed on is the newest decoded one (a new object each tick in lockstep)
    assert len({id(c[1]) for c in ticks if c[0] == "observe"}) == 50
    # BATTERY_STATUS comes at 10 Hz: the first from tick 0 on, handed on every tick after
    assert all(c[3] is not None for c in ticks if c[0] == "observe")
    assert logic.calls[-1] == ("finish", pytest.approx(0.5, abs=1e-9))
    # the summary's flight-logic figures come from the interface, and nothing else was asked
    assert summary["waypoints_total"] == 1 and summary["waypoints_reached"] == 0
    assert summary["failsafe_events"] == [] and summary["counters"]["blind_ticks"] == 0
    assert logic.asked == []
