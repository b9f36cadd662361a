"""GPS and motion capture through the SITL's tick, the HIL framing and the controller's inbox:
each at exactly its rate and latency in lockstep; the typed in-process frames are the same."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from foldquad_core.hil import codec as hc
from foldquad_core.hil.stream import MavlinkFramer
from firmware_model.sensor_inbox import SensorInbox

mav = hc.mavlink2
TICK_US = 10_000


def _server(seed: int = 1, **sensor_changes):
    from tests.test_fast_paths import _sitl_server
    s = _sitl_server(seed)
    if sensor_changes:
        cfg = dataclasses.replace(s.config.sensors, **sensor_changes)
        from foldquad_sitl.sensor_suite import SensorSuite
        s.sensors = SensorSuite(cfg, s.config.home, s.link.hil_rate_hz, seed, faults=s.faults.sensors)
    return s


def _fly_ticks(server, n: int):
    """Ticks 0..n-1 through the framing into an inbox, as the controller process takes them."""
    out, back = MavlinkFramer(1, 25), MavlinkFramer(1, 1)
    inbox = SensorInbox(server.config.home)
    frames = []
    for k in range(n):
        for m in back.feed(out.encode_many(server._tick_messages(k))):
            mid = type(m).id
            if mid in (mav.MAVLINK_MSG_ID_HIL_GPS, mav.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE):
                inbox.offer(m)
            elif mid == mav.MAVLINK_MSG_ID_HIL_SENSOR:
                frames.append(inbox.take(hc.decode_hil_sensor(m), None, int(m.time_usec)))
        server.sim.advance(server.steps)
    return frames, inbox


def test_gps_and_mocap_arrive_at_their_rate_after_exactly_their_latency():
    # GIVEN configs/sitl.yaml: GPS 10 Hz 110 ms, motion capture 100 Hz 10 ms, 10 ms ticks
    server = _server()
    frames, inbox = _fly_ticks(server, 60)
    for k, f in enumerate(frames):
        assert f.time_us == k * TICK_US
        # THEN a pose arrives every tick from tick 1 on, valid exactly 10 ms before it
        assert [p.time_us for p in f.mocap] == ([] if k < 1 else [(k - 1) * TICK_US]), k
        # AND a fix every 10th tick from tick 11 on, valid exactly 110 ms before it
        expect = [(k - 11) * TICK_US] if k >= 11 and (k - 11) % 10 == 0 else []
        assert [g.time_us for g in f.gps] == expect, k
        assert all(x.received_us == f.time_us for x in (*f.gps, *f.mocap))
    assert inbox.counters["gps_refused"] == inbox.counters["mocap_refused"] == 0
    assert inbox.counters["gps_fixes"] == 5 and inbox.counters["mocap_poses"] == 59


def test_latency_and_rate_follow_the_configuration():
    # GIVEN GPS at 5 Hz with 200 ms, motion capture at 50 Hz with no latency
    from foldquad_sitl.gps_model import GpsConfig
    from foldquad_sitl.mocap_model import MocapConfig
    server = _server(gps=GpsConfig(rate_hz=5, latency_ms=200.0), mocap=MocapConfig(rate_hz=50, latency_ms=0.0))
    frames, _ = _fly_ticks(server, 80)
    gps_at = [(f.time_us, g.time_us) for f in frames for g in f.gps]
    mocap_at = [(f.time_us, p.time_us) for f in frames for p in f.mocap]
    # THEN fixes every 200 ms, each delivered 200 ms after it was valid; poses every 20 ms, at once
    assert gps_at == [(t + 200_000, t) for t in range(0, 600_000, 200_000)]
    assert mocap_at == [(t, t) for t in range(0, 800_000, 20_000)]


def test_the_wire_carries_the_models_values():
    # GIVEN the suite's own readings of the same seed (a second server)
    server, twin = _server(seed=4), _server(seed=4)
    frames, _ = _fly_ticks(server, 30)
    typed = []
    for k in range(30):
        typed.append(twin.sensors.frame(twin.sim, k))
        twin.sim.advance(twin.steps)
    for f, t in zip(frames, typed):
        # THEN the decoded measurements are the models' to the wire's resolution: float32 for
        # the IMU and the pose (1e-6 relative), 1e-7 deg / 1 mm / 1 cm/s for GPS (≤ 1.2 cm in NED)
        assert f.imu.accel_frd_m_s2 == pytest.approx(t.imu.accel_frd_m_s2, rel=1e-6, abs=1e-6)
        assert f.imu.gyro_frd_rad_s == pytest.approx(t.imu.gyro_frd_rad_s, rel=1e-6, abs=1e-7)
        assert f.baro.abs_pressure_hpa == pytest.approx(t.baro.abs_pressure_hpa, rel=1e-7)
        assert len(f.mocap) == len(t.mocap) and len(f.gps) == len(t.gps)
        for a, b in zip(f.mocap, t.mocap):
            assert a.position_ned_m == pytest.approx(b.position_ned_m, abs=1e-6)
            assert a.quaternion_wxyz == pytest.approx(b.quaternion_wxyz, abs=1e-6)
        for a, b in zip(f.gps, t.gps):
            assert a.position_ned_m == pytest.approx(b.position_ned_m, abs=0.012)
            assert a.velocity_ned_m_s == pytest.approx(b.velocity_ned_m_s, abs=0.0051)


def test_new_sensor_streams_leave_the_estimate_stream_alone():
    # GIVEN two SITL servers of one seed, one whose GPS and motion capture draw at other rates
    # (half as many draws from their streams) and whose IMU is noise-free
    from foldquad_sitl.gps_model import GpsConfig
    from foldquad_sitl.imu_model import ImuConfig
    from foldquad_sitl.mocap_model import MocapConfig
    a = _server(seed=9)
    b = _server(seed=9, imu=ImuConfig(gyro_noise_density_rad_s_sqrt_hz=0.0),
                gps=GpsConfig(rate_hz=5, horizontal_noise_m=0.0), mocap=MocapConfig(rate_hz=50, position_noise_m=0.0))
    for k in range(20):
        ma = [m for m in a._tick_messages(k) if type(m).id == mav.MAVLINK_MSG_ID_ODOMETRY][0]
        mb = [m for m in b._tick_messages(k) if type(m).id == mav.MAVLINK_MSG_ID_ODOMETRY][0]
        # THEN the truth+noise ODOMETRY the `truth` estimator flies on is bit-identical
        assert (ma.x, ma.y, ma.z, list(ma.q)) == (mb.x, mb.y, mb.z, list(mb.q))
        for s in (a, b):
            s.sim.advance(s.steps)


@pytest.mark.mavlink
def test_two_processes_deliver_every_fix_and_pose(tmp_path):
    # GIVEN the two processes in lockstep for 4 s
    from foldquad.run.orchestrator import run_mavlink
    from tests.test_sitl_link import short_scenario
    res = run_mavlink(short_scenario(tmp_path), tmp_path / "run")
    assert res.ok, res.message + res.details
    fc = json.loads((tmp_path / "run" / "fc_summary.json").read_text())["measurements"]
    sitl = json.loads((tmp_path / "run" / "sitl_summary.json").read_text())["sensors"]
    # THEN every fix (sampled at 0, 0.1, … 3.9 s, delivered 110 ms later: 39 inside 4 s) and
    # every pose (400 sampled, the last one due after the end) arrived and none was refused
    assert sitl == {"gps_sent": 39, "mocap_sent": 399}
    assert fc["gps_fixes"] == 39 and fc["mocap_poses"] == 399
    assert fc["gps_refused"] == fc["mocap_refused"] == fc["imu_absent"] == 0 and fc["refusals"] == []
