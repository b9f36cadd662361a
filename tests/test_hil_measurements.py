"""HIL_GPS and VISION_POSITION_ESTIMATE: the codec's round trip, and malformed, NaN or
out-of-range measurements refused and counted by the controller's inbox, never passed on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.attitude import euler_to_quaternion
from foldquad_core.geo import HomePosition
from foldquad_core.hil import codec as hc
from foldquad_core.hil.stream import MavlinkFramer
from foldquad_core.messages import ActuatorStatus, GpsFix, ImuSample, MocapPose
from firmware_model.sensor_inbox import SensorInbox

HOME = HomePosition(47.397742, 8.545594, 488.0)
mav = hc.mavlink2


def _parse(data: bytes):
    """Frames as sent on the HIL link, parsed back by pymavlink's own parser (an independent decoder)."""
    p = mav.MAVLink(None)
    p.robust_parsing = True
    msgs = p.parse_buffer(data)
    assert msgs and len(msgs) == 1
    return msgs[0]


def _fix(**kw) -> GpsFix:
    d = dict(time_us=1_230_000, fix_type=3, lat_deg=47.3977521, lon_deg=8.5456123, alt_m=490.123,
             position_ned_m=np.zeros(3), velocity_ned_m_s=np.array([1.234, -0.567, 0.089]), eph_m=1.28,
             epv_m=2.51, satellites_visible=16)
    d.update(kw)
    return GpsFix(**d)


def test_gps_round_trip_within_the_wire_resolution():
    fix = _fix()
    got = hc.decode_hil_gps(_parse(MavlinkFramer(1, 25).encode_many([hc.encode_hil_gps(fix)])), HOME)
    # 1e-7 deg (≈ 1.1 cm), 1 mm, 1 cm/s, 1 cm of accuracy: half a unit of rounding each
    assert got.time_us == fix.time_us and got.fix_type == 3 and got.satellites_visible == 16
    assert got.lat_deg == pytest.approx(fix.lat_deg, abs=0.51e-7)
    assert got.lon_deg == pytest.approx(fix.lon_deg, abs=0.51e-7)
    assert got.alt_m == pytest.approx(fix.alt_m, abs=0.51e-3)
    assert got.velocity_ned_m_s == pytest.approx(fix.velocity_ned_m_s, abs=0.0051)
    assert (got.eph_m, got.epv_m) == pytest.approx((1.28, 2.51), abs=0.0051)
    # and the NED position is the lat/lon/alt about home (north ≈ 1.1 m per 1e-5 deg)
    assert got.position_ned_m == pytest.approx(np.array(hc.global_to_ned(got.lat_deg, got.lon_deg, got.alt_m, HOME)),
                                               abs=1e-9)
    # unknown accuracy travels as 65535 and comes back as None
    raw = hc.encode_hil_gps(_fix(eph_m=None, epv_m=None))
    assert raw.eph == raw.epv == 65535
    assert hc.decode_hil_gps(raw, HOME).eph_m is None


def test_mocap_round_trip_within_float32():
    q = euler_to_quaternion(0.1, -0.2, 2.9)
    pose = MocapPose(990_000, np.array([1.2345, -0.6789, -1.5]), np.array(q), 0.001, 0.00175)
    msg = _parse(MavlinkFramer(1, 25).encode_many([hc.encode_vision_position(pose)]))
    got = hc.decode_vision_position(msg)
    # float32 on the wire: ~1e-7 relative; 1e-6 m and 1e-6 of a quaternion component
    assert got.time_us == 990_000
    assert got.position_ned_m == pytest.approx(pose.position_ned_m, abs=1e-6)
    assert got.quaternion_wxyz == pytest.approx(pose.quaternion_wxyz, abs=1e-6)
    assert got.position_std_m == pytest.approx(0.001, rel=1e-6)
    assert got.attitude_std_rad == pytest.approx(0.00175, rel=1e-6)
    # the spec's "unknown covariance" marker → None
    unknown = hc.decode_vision_position(hc.encode_vision_position(
        MocapPose(0, np.zeros(3), np.array([1.0, 0, 0, 0]), None, None)))
    assert unknown.position_std_m is None and unknown.attitude_std_rad is None


def test_encoders_refuse_non_finite_input():
    with pytest.raises(ValueError):
        hc.encode_hil_gps(_fix(lat_deg=math.nan))
    with pytest.raises(ValueError):
        hc.encode_vision_position(MocapPose(0, np.array([math.nan, 0, 0]), np.array([1.0, 0, 0, 0]), 0.001, 0.001))


def _vision(**kw):
    d = dict(usec=10_000, x=1.0, y=2.0, z=-1.0, roll=0.0, pitch=0.0, yaw=0.0, covariance=[1e-6] + [0.0] * 20,
             reset_counter=0)
    d.update(kw)
    return mav.MAVLink_vision_position_estimate_message(**d)


def _gps(**kw):
    msg = hc.encode_hil_gps(_fix(time_us=10_000))
    for k, v in kw.items():
        setattr(msg, k, v)
    return msg


BAD_VISION = [
    dict(x=math.nan), dict(yaw=math.inf), dict(z=2e4), dict(pitch=1.7), dict(roll=-3.2),
    dict(covariance=[1e-6, 0, 0, 0, 0, 0, -1e-6] + [0.0] * 14), dict(covariance=[1e-6] + [0.0] * 5 + [math.nan] + [0.0] * 14),
]
BAD_GPS = [dict(fix_type=9), dict(lat=91 * 10**7), dict(lon=-181 * 10**7), dict(alt=-2_000_000), dict(alt=30_000_000)]


@pytest.mark.parametrize("kw", BAD_VISION)
def test_bad_vision_position_is_refused_by_the_decoder(kw):
    with pytest.raises(hc.HilDecodeError):
        hc.decode_vision_position(_vision(**kw))


@pytest.mark.parametrize("kw", BAD_GPS)
def test_bad_gps_is_refused_by_the_decoder(kw):
    with pytest.raises(hc.HilDecodeError):
        hc.decode_hil_gps(_gps(**kw), HOME)


def test_inbox_counts_refusals_and_never_passes_them_on():
    inbox = SensorInbox(HOME)
    imu = ImuSample(20_000, np.array([0.0, 0.0, -9.8]), np.zeros(3), 1000.0, 110.0, 15.0, np.array([0.2, 0.0, 0.4]),
                    hc.FIELDS_ACCEL | hc.FIELDS_GYRO | hc.FIELDS_BARO | hc.FIELDS_MAG)
    act = ActuatorStatus(20_000, np.full(4, 2.45), np.full(4, math.pi / 4))
    # GIVEN one good pose and fix, every bad one above, a no-fix, and two from the future
    inbox.offer(_vision())
    inbox.offer(_gps())
    for kw in BAD_VISION:
        inbox.offer(_vision(**kw))
    for kw in BAD_GPS:
        inbox.offer(_gps(**kw))
    inbox.offer(_gps(fix_type=1))
    inbox.offer(_vision(usec=30_000))
    inbox.offer(_gps(time_usec=30_000))
    # WHEN the tick at 20 ms takes the frame
    frame = inbox.take(imu, act, 20_000)
    # THEN only the good pose and fix are in it, stamped with their arrival
    assert len(frame.mocap) == 1 and frame.mocap[0].time_us == 10_000 and frame.mocap[0].received_us == 20_000
    assert len(frame.gps) == 1 and frame.gps[0].time_us == 10_000 and frame.gps[0].received_us == 20_000
    # AND every other one is counted, with its reason kept
    c = inbox.counters
    assert c["mocap_refused"] == len(BAD_VISION) + 1 and c["gps_refused"] == len(BAD_GPS) + 1
    assert c["gps_no_fix"] == 1 and c["gps_fixes"] == 1 and c["mocap_poses"] == 1
    assert len(inbox.refusals) == 10 and all(r.startswith(("gps:", "mocap:")) for r in inbox.refusals)
    # AND the tick's IMU, baro, mag and arm angles are split out typed
    assert frame.imu is imu and frame.baro.pressure_alt_m == 110.0 and frame.mag.field_frd_gauss[2] == 0.4
    assert frame.arm_angles_rad == pytest.approx(np.full(4, math.pi / 4))
    # AND the inbox is empty for the next tick
    nxt = inbox.take(imu, act, 30_000)
    assert nxt.gps == () and nxt.mocap == ()


def test_a_tick_without_accelerometer_or_gyro_has_no_imu():
    inbox = SensorInbox(HOME)
    off = ImuSample(0, np.full(3, math.nan), np.zeros(3), math.nan, math.nan, math.nan, None, hc.FIELDS_GYRO)
    frame = inbox.take(off, None, 0)
    assert frame.imu is None and frame.baro is None and frame.mag is None and frame.arm_angles_rad is None
    assert inbox.counters["imu_absent"] == 1
