"""firmware_model/mavlink/telemetry_streams.py: the stream schedule and builders, without a socket."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from foldquad_core.airframe import load_airframe
from foldquad_core.messages import ActuatorStatus, StateEstimate
from foldquad_core.px4_vocabulary import Mode
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.mavlink.mission_protocol import MissionProtocol, mavlink2
from firmware_model.mavlink.telemetry_streams import STREAM_BY_ID, STREAM_MESSAGE_IDS, TelemetryStreams
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import load_commander_config
from firmware_model.mission.settings import load_mission_settings

mav_ = mavlink2


def _streams(rates_hz: dict, max_rate_hz: float = 50.0, now_s: float = 0.0):
    af = load_airframe()
    com = Commander(FlightController(af, ControllerTuning.load(), 100, "X"), load_mission_settings().home,
                    load_commander_config(), af.formation_names)
    mav = mav_.MAVLink(None, srcSystem=1, srcComponent=1)
    protocol = MissionProtocol(mav, home=com.home, formation_names=af.formation_names)
    return com, TelemetryStreams(mav, com, protocol, instance=3, rates_hz=rates_hz, max_rate_hz=max_rate_hz,
                                 now_s=now_s)


def _poll(tel: TelemetryStreams, seconds: float, step_s: float = 0.001, t0: float = 0.0) -> Counter:
    """Count the message types ``due`` returns, polled every ``step_s`` for ``seconds``."""
    got: Counter = Counter()
    for k in range(int(round(seconds / step_s))):
        got.update(m.get_type() for m in tel.due(t0 + k * step_s))
    return got


def test_stream_ids_are_one_to_one():
    assert len(STREAM_BY_ID) == len(STREAM_MESSAGE_IDS)
    assert all(STREAM_BY_ID[mid] == key for key, mid in STREAM_MESSAGE_IDS.items())


def test_each_stream_is_sent_at_its_rate():
    # GIVEN heartbeat 1 Hz, sys_status 5 Hz, home 2 Hz, actuators 20 Hz, the rest off
    _, tel = _streams({"heartbeat": 1.0, "sys_status": 5.0, "home_position": 2.0, "actuator_output_status": 20.0})
    # WHEN polled every 1 ms for 10 s
    got = _poll(tel, 10.0)
    # THEN each was sent rate x 10 s times (the first at t = 0: exactly that many, no drift
    # from the 1 ms polling since the schedule advances by the interval, not by the poll)
    assert got["HEARTBEAT"] == 10 and got["SYS_STATUS"] == 50
    assert got["HOME_POSITION"] == 20 and got["ACTUATOR_OUTPUT_STATUS"] == 200
    # streams at 0 Hz are never sent; ATTITUDE etc. have no estimate yet either
    assert set(got) == {"HEARTBEAT", "SYS_STATUS", "HOME_POSITION", "ACTUATOR_OUTPUT_STATUS"}


def test_the_cap_and_the_heartbeat_floor():
    # a 200 Hz stream is capped at max_rate_hz 25; a heartbeat configured off still beats at 0.2 Hz
    _, tel = _streams({"heartbeat": 0.0, "sys_status": 200.0}, max_rate_hz=25.0)
    got = _poll(tel, 10.0)
    assert got["SYS_STATUS"] == 250 and got["HEARTBEAT"] == 2


def test_no_catch_up_burst_after_a_stall():
    _, tel = _streams({"sys_status": 10.0})
    tel.streams["heartbeat"].rate_hz = 0.0      # left out of the count (set directly: the 0.2 Hz floor is the config's)

    def types(now):
        return [m.get_type() for m in tel.due(now)]

    assert types(0.0) == ["SYS_STATUS"]
    # WHEN the link is not polled for 2 s (20 intervals missed)
    # THEN one message, not 20, and the next one interval (0.1 s) later
    assert types(2.0) == ["SYS_STATUS"]
    assert types(2.05) == [] and types(2.1) == ["SYS_STATUS"]


def test_position_streams_wait_for_an_estimate_then_carry_it():
    com, tel = _streams({})
    assert tel.build("attitude") is None and tel.build("local_position_ned") is None
    assert tel.build("battery_status") is None           # no battery measured yet
    # GIVEN an estimate at 1.5 s: 2 m up, 30.5 deg of yaw, moving 1 m/s north
    yaw = math.radians(30.5)
    com.observe(StateEstimate(1_500_000, np.array([3.0, -1.0, -2.0]), np.array([1.0, 0.0, 0.0]),
                              np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]), np.zeros(3)),
                ActuatorStatus(1_500_000, np.array([1.0, 2.0, 3.0, 4.0]), np.radians([45.0, 40.0, 35.0, 30.0])),
                None)
    lp = tel.build("local_position_ned")
    assert lp.time_boot_ms == 1500 and (lp.x, lp.y, lp.z, lp.vx) == (3.0, -1.0, -2.0, 1.0)
    att = tel.build("attitude")
    assert abs(att.yaw - yaw) < 1e-6 and abs(att.roll) < 1e-9 and abs(att.pitch) < 1e-9
    hud = tel.build("vfr_hud")
    # VFR_HUD heading: whole degrees, truncated
    assert hud.heading == 30 and abs(hud.groundspeed - 1.0) < 1e-6
    # ACTUATOR_OUTPUT_STATUS: actuator[0:4] motor thrusts (N), [4:8] arm angles (rad), active 8
    act = tel.build("actuator_output_status")
    assert act.active == 8
    np.testing.assert_allclose(act.actuator[:4], [1.0, 2.0, 3.0, 4.0], rtol=1e-6)     # float32 on the wire
    np.testing.assert_allclose(act.actuator[4:8], np.radians([45.0, 40.0, 35.0, 30.0]), rtol=1e-6)


def test_heartbeat_says_mode_and_arming():
    com, tel = _streams({})
    hb = tel.heartbeat()
    assert hb.type == mav_.MAV_TYPE_QUADROTOR and hb.autopilot == mav_.MAV_AUTOPILOT_PX4
    assert com.mode is Mode.LOITER and hb.custom_mode == Mode.LOITER.custom_mode
    assert not hb.base_mode & mav_.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mav_.MAV_MODE_FLAG_AUTO_ENABLED           # hold is an auto mode
    assert hb.system_status == mav_.MAV_STATE_STANDBY
    com.ctrl.armed = True
    hb = tel.heartbeat()
    assert hb.base_mode & mav_.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mav_.MAV_STATE_ACTIVE


def test_autopilot_version_names_this_instance():
    _, tel = _streams({})
    v = tel.autopilot_version()
    assert v.uid == 0x464F4C44_0000_0003                              # "FOLD" + instance 3
    assert v.capabilities & mav_.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert v.flight_sw_version == (1 << 24) | (14 << 16) | 255        # PX4 v1.14.0 release
