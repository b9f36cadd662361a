"""foldquad_sitl/sitl_process.py: SitlServer's lockstep tick in process (no socket)."""

from __future__ import annotations

import dataclasses
import time

from foldquad_core.airframe import load_airframe
from foldquad_core.hil import codec as hc
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.scenario import load_scenario
from foldquad_sitl.sitl_process import SitlServer, load_sitl_config
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.fc_process import FcProcess
from firmware_model.mission.scenario_driver import ScenarioDriver

mav = hc.mavlink2


def _server(duration_s: float = 2.0):
    link, root = load_link_config()
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=duration_s)
    return link, af, sc, SitlServer(link, load_sitl_config(root, link), sc, af, 7, log=lambda text: None)


def test_an_unanswered_lockstep_tick_freewheels_one_tick():
    link, _, _, sitl = _server()
    seen: list[list[int]] = []
    # WHEN a tick is answered with nothing
    got = sitl.lockstep_tick(lambda msgs: seen.append([type(m).id for m in msgs]) or [])
    # THEN it is a freewheel tick: not answered, counted, the physics one tick (10 ms) on
    assert got is False and sitl.counters["freewheel_ticks"] == 1
    assert sitl.tick == 1 and abs(sitl.sim.time_s - link.tick_us * 1e-6) < 1e-12
    assert sitl.lockstep_start_tick is None
    # the controller was sent the tick's estimate, actuator status and IMU sample
    assert {mav.MAVLINK_MSG_ID_ODOMETRY, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
            mav.MAVLINK_MSG_ID_HIL_SENSOR} <= set(seen[0])


def test_answered_lockstep_ticks_fly_the_controllers_commands():
    link, af, sc, sitl = _server(3.0)
    ctrl = FlightController(af, ControllerTuning.load(), link.hil_rate_hz, "X")
    fc = FcProcess(ctrl, ScenarioDriver(sc, ctrl, log=lambda text: None), link.scaling, tick_us=link.tick_us)
    # WHEN 300 ticks (3 s) are answered by the controller process
    answered = [sitl.lockstep_tick(lambda msgs: fc.handle(msgs, time.perf_counter())) for _ in range(300)]
    # THEN every tick was answered in lockstep from tick 0, no reply was stale or refused
    assert all(answered) and sitl.lockstep_start_tick == 0 and sitl.counters["freewheel_ticks"] == 0
    assert sitl.counters["replies"] == 300 and sitl.counters["stale_replies"] == 0
    assert sitl.ticks_done == 300 and fc.counters["ticks"] == 300
    # and the vehicle climbs towards the hover waypoint at 2 m (NED down < 0): above 0.5 m at 3 s
    assert sitl.sim.truth_tuple()[1][2] < -0.5
