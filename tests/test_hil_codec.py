"""HIL codec: units, frames and normalisation of every message, both ways.

Each round trip goes through pymavlink's own packer and parser (not foldquad's framer),
so float32 quantisation of the wire format is part of what is tested and the wire
layout is checked against an independent implementation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core import geo
from foldquad_core.hil import codec as hc
from foldquad_core.config import ConfigError, Section
from foldquad_core.messages import ActuatorCommand, ActuatorStatus, ImuSample, StateEstimate
from foldquad_core.mavlink2 import mavlink2

# float32 has a 24-bit mantissa: relative rounding error ≤ 2^-24 ≈ 6e-8 per value;
# a few operations (normalise, rotate, de-normalise) stay well below 1e-6.
F32_REL = 1e-6

SCALING = hc.HilLinkScaling(torque_max_nm=(0.5, 0.5, 0.25), thrust_max_n=24.0)
HOME = geo.HomePosition(latitude_deg=47.397742, longitude_deg=8.545594, altitude_amsl_m=488.0)


def wire(msg):
    """Pack with pymavlink and parse back with a fresh pymavlink parser."""
    tx = mavlink2.MAVLink(None, 1, 1)
    rx = mavlink2.MAVLink(None)
    out = rx.parse_buffer(msg.pack(tx))
    assert out is not None and len(out) == 1
    return out[0]


def command(torque=(0.1, -0.2, 0.05), thrust=12.0, angles_deg=(45, 0, 90, 30), armed=True,
            time_us=1_230_000) -> ActuatorCommand:
    return ActuatorCommand(time_us=time_us, torque_nm=np.array(torque, dtype=float), thrust_n=thrust,
                           arm_angle_targets_rad=np.radians(angles_deg), armed=armed)


def yaw_quaternion(yaw_rad: float) -> np.ndarray:
    return np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


# ======================================================================================
# HIL_ACTUATOR_CONTROLS (FC → SITL)
# ======================================================================================
def test_thrust_12_of_24_n_encodes_as_half_and_decodes_back():
    # GIVEN max total thrust 24 N  WHEN 12 N is sent  THEN controls[3] = 0.5 exactly
    msg = hc.encode_actuator_controls(command(thrust=12.0), SCALING)
    assert msg.controls[3] == 0.5
    back = hc.decode_actuator_controls(wire(msg), SCALING, hc.initial_command([0.0] * 4))
    assert back.command.thrust_n == pytest.approx(12.0, rel=F32_REL)
    assert back.clamped == 0 and back.rejected == 0


@pytest.mark.parametrize("angle_deg, normalised", [(0.0, -1.0), (45.0, 0.0), (90.0, 1.0), (30.0, -1 / 3)])
def test_servo_angle_maps_0_90_deg_to_minus1_plus1(angle_deg, normalised):
    msg = hc.encode_actuator_controls(command(angles_deg=(angle_deg,) * 4), SCALING)
    assert msg.controls[4:8] == pytest.approx([normalised] * 4, abs=1e-12)
    back = hc.decode_actuator_controls(wire(msg), SCALING, hc.initial_command([0.0] * 4))
    # float32 of a value near 1 → absolute error ≤ 6e-8 · (π/2) rad
    assert back.command.arm_angle_targets_rad == pytest.approx([math.radians(angle_deg)] * 4, abs=1e-7)


def test_torque_normalised_per_axis_and_channel_layout():
    msg = hc.encode_actuator_controls(command(torque=(0.1, -0.2, 0.05)), SCALING)
    # per-axis maxima 0.5, 0.5, 0.25 N·m
    assert msg.controls[0:3] == pytest.approx([0.2, -0.4, 0.2], abs=1e-12)
    assert msg.controls[8:16] == [0.0] * 8
    assert len(msg.controls) == 16
    back = hc.decode_actuator_controls(wire(msg), SCALING, hc.initial_command([0.0] * 4)).command
    assert back.torque_nm == pytest.approx([0.1, -0.2, 0.05], rel=F32_REL)
    assert back.time_us == 1_230_000


@pytest.mark.parametrize("armed, lockstep, mode, flags", [(True, True, 128, 1), (False, False, 0, 0),
                                                          (True, False, 128, 0)])
def test_armed_is_mode_bit_128_and_lockstep_is_flag_bit_0(armed, lockstep, mode, flags):
    msg = hc.encode_actuator_controls(command(armed=armed), SCALING, lockstep=lockstep)
    assert (msg.mode, msg.flags) == (mode, flags)
    back = hc.decode_actuator_controls(wire(msg), SCALING, hc.initial_command([0.0] * 4))
    assert back.command.armed is armed
    assert back.lockstep is lockstep


def raw_controls(values, mode=128, flags=1, time_us=10_000):
    controls = list(values) + [0.0] * (16 - len(values))
    return mavlink2.MAVLink_hil_actuator_controls_message(time_us, controls, mode, flags)


def test_out_of_range_channels_are_clamped_and_counted():
    # torque x at 2× max, yaw at −3× max, thrust 1.5× max, servo 1 below range, servo 4 above
    msg = raw_controls([2.0, 0.5, -3.0, 1.5, -1.2, 0.0, 0.0, 1.01])
    d = hc.decode_actuator_controls(wire(msg), SCALING, hc.initial_command([0.0] * 4))
    assert d.clamped == 5 and d.rejected == 0
    assert d.clamped_mask == 0b1001_1101  # channels 0, 2, 3, 4, 7
    assert d.command.torque_nm == pytest.approx([0.5, 0.25, -0.25], rel=F32_REL)
    assert d.command.thrust_n == pytest.approx(24.0)
    assert d.command.arm_angle_targets_rad == pytest.approx([0.0, math.pi / 4, math.pi / 4, math.pi / 2],
                                                            abs=1e-7)


def test_negative_thrust_is_clamped_to_zero():
    d = hc.decode_actuator_controls(wire(raw_controls([0, 0, 0, -0.2])), SCALING,
                                    hc.initial_command([0.0] * 4))
    assert d.command.thrust_n == 0.0
    assert d.clamped_mask == 1 << 3


def test_non_finite_channels_fall_back_to_previous_command_and_are_counted():
    previous = command(torque=(0.01, 0.02, 0.03), thrust=9.0, angles_deg=(10, 20, 30, 40))
    msg = raw_controls([math.nan, 0.4, math.inf, -math.inf, 0.0, math.nan, 1.0, 0.0])
    d = hc.decode_actuator_controls(msg, SCALING, previous)
    assert d.rejected == 4 and d.clamped == 0
    assert d.rejected_mask == 0b0010_1101  # channels 0, 2, 3, 5
    assert d.command.torque_nm == pytest.approx([0.01, 0.2, 0.03])
    assert d.command.thrust_n == 9.0
    assert d.command.arm_angle_targets_rad == pytest.approx(np.radians([45, 20, 90, 45]))
    assert np.all(np.isfinite(d.command.torque_nm)) and np.all(np.isfinite(d.command.arm_angle_targets_rad))


def test_first_command_all_nan_gives_zero_wrench_and_holds_current_arm_angles():
    hold = np.radians([45, 45, 45, 45])
    d = hc.decode_actuator_controls(raw_controls([math.nan] * 8), SCALING, hc.initial_command(hold))
    assert d.rejected == 8
    assert d.command.torque_nm.tolist() == [0.0, 0.0, 0.0]
    assert d.command.thrust_n == 0.0
    assert d.command.arm_angle_targets_rad == pytest.approx(hold)


def test_non_finite_previous_still_yields_finite_command():
    bad_prev = ActuatorCommand(0, np.array([math.nan] * 3), math.nan, np.array([math.nan] * 4))
    d = hc.decode_actuator_controls(raw_controls([math.nan] * 8), SCALING, bad_prev)
    assert np.all(np.isfinite(d.command.torque_nm)) and math.isfinite(d.command.thrust_n)
    assert d.command.arm_angle_targets_rad.tolist() == [SCALING.servo_min_rad] * 4


def test_encoder_does_not_clamp_so_the_sitl_can_count():
    msg = hc.encode_actuator_controls(command(thrust=30.0), SCALING)
    assert msg.controls[3] == pytest.approx(1.25)


# ======================================================================================
# Parameters
# ======================================================================================
def test_scaling_from_section_reads_degrees_and_validates():
    s = hc.HilLinkScaling.from_section(Section({"torque_max_nm": [0.5, 0.5, 0.25], "thrust_max_n": 24,
                                                "servo_range_deg": [0, 90]}, "airframe.yaml", "hil"))
    assert s == SCALING
    with pytest.raises(ConfigError, match=r"airframe.yaml: hil.thrust_max_n"):
        hc.HilLinkScaling.from_section(Section({"torque_max_nm": [0.5, 0.5, 0.25], "thrust_max_n": 0},
                                               "airframe.yaml", "hil"))
    with pytest.raises(ConfigError, match=r"hil.servo_range_deg"):
        hc.HilLinkScaling.from_section(Section({"torque_max_nm": [1, 1, 1], "thrust_max_n": 20,
                                                "servo_range_deg": [90, 0]}, "airframe.yaml", "hil"))
    with pytest.raises(ConfigError, match=r"hil.thrust_max"):
        hc.HilLinkScaling.from_section(Section({"torque_max_nm": [1, 1, 1], "thrust_max": 20},
                                               "airframe.yaml", "hil"))


@pytest.mark.parametrize("kwargs", [dict(torque_max_nm=(1, 0, 1), thrust_max_n=1),
                                    dict(torque_max_nm=(1, 1), thrust_max_n=1),
                                    dict(torque_max_nm=(1, 1, 1), thrust_max_n=math.inf),
                                    dict(torque_max_nm=(1, 1, 1), thrust_max_n=1, servo_max_rad=-1.0)])
def test_scaling_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        hc.HilLinkScaling(**kwargs)


def test_home_from_section_rejects_pole():
    with pytest.raises(ConfigError, match="home.lat_deg"):
        hc.home_from_section(Section({"lat_deg": 90.0, "lon_deg": 0, "alt_m": 0}, "s.yaml", "home"))


# ======================================================================================
# HIL_SENSOR
# ======================================================================================
def imu_sample(time_us=2_500_000) -> ImuSample:
    return ImuSample(time_us=time_us, accel_frd_m_s2=np.array([0.12, -0.3, -9.79]),
                     gyro_frd_rad_s=np.array([0.01, -0.02, 0.5]), abs_pressure_hpa=1013.01,
                     pressure_alt_m=2.05, temperature_c=21.5)


def test_hil_sensor_round_trip_units_and_fields_updated():
    msg = hc.encode_hil_sensor(imu_sample())
    # accel 0x7 | gyro 0x38 | abs_pressure 0x200 | pressure_alt 0x800 | temperature 0x1000
    assert msg.fields_updated == 0x1A3F
    assert msg.id == 0 and msg.time_usec == 2_500_000
    assert (msg.xmag, msg.ymag, msg.zmag, msg.diff_pressure) == (0.0, 0.0, 0.0, 0.0)
    back = hc.decode_hil_sensor(wire(msg))
    assert back.time_us == 2_500_000
    assert back.accel_frd_m_s2 == pytest.approx([0.12, -0.3, -9.79], rel=F32_REL)
    assert back.gyro_frd_rad_s == pytest.approx([0.01, -0.02, 0.5], rel=F32_REL)
    assert back.abs_pressure_hpa == pytest.approx(1013.01, rel=F32_REL)
    assert back.pressure_alt_m == pytest.approx(2.05, rel=F32_REL)
    assert back.temperature_c == pytest.approx(21.5, rel=F32_REL)


def test_hil_sensor_mag_bits_only_when_mag_filled():
    msg = hc.encode_hil_sensor(imu_sample(), mag_frd_gauss=(0.21, 0.01, 0.43))
    assert msg.fields_updated == 0x1A3F | 0x1C0
    assert (msg.xmag, msg.ymag, msg.zmag) == pytest.approx((0.21, 0.01, 0.43))


def test_hil_sensor_decode_rejects_bad_messages():
    good = hc.encode_hil_sensor(imu_sample())
    with pytest.raises(hc.HilDecodeError, match="id 1"):
        hc.decode_hil_sensor(hc.encode_hil_sensor(imu_sample(), sensor_id=1))
    nan = wire(good)
    nan.ygyro = math.nan
    with pytest.raises(hc.HilDecodeError, match="non-finite"):
        hc.decode_hil_sensor(nan)


def test_hil_sensor_absent_groups_decode_as_nan_and_still_drive_the_clock():
    # GIVEN a sample whose gyro and baro are off (an injected fault: bits clear, zeros sent)
    msg = hc.encode_hil_sensor(imu_sample(), mag_frd_gauss=(0.21, 0.01, 0.43))
    off = hc.hil_sensor_message(2_500_000, (0.12, -0.3, -9.79), (0.01, -0.02, 0.5), 1013.01, 2.05, 21.5,
                                mag_frd_gauss=(0.21, 0.01, 0.43), omit=hc.FIELDS_GYRO | hc.FIELDS_BARO)
    # THEN the wire carries zeros with the bits clear ...
    assert off.fields_updated == msg.fields_updated & ~(0x38 | 0x1A00) == 0x1C7
    assert (off.xgyro, off.ygyro, off.zgyro, off.abs_pressure) == (0.0, 0.0, 0.0, 0.0)
    # ... and the decoder returns the time, the present groups, and NaN for the absent ones
    back = hc.decode_hil_sensor(wire(off))
    assert back.time_us == 2_500_000 and back.fields_updated == 0x1C7
    assert np.all(np.isnan(back.gyro_frd_rad_s)) and math.isnan(back.abs_pressure_hpa)
    assert back.accel_frd_m_s2 == pytest.approx([0.12, -0.3, -9.79], rel=F32_REL)
    assert back.mag_frd_gauss == pytest.approx([0.21, 0.01, 0.43], rel=F32_REL)
    # a NaN in a field that is *not* flagged updated is not an error (it is not read)
    m = wire(off)
    m.xgyro = math.nan
    assert hc.decode_hil_sensor(m).fields_updated == 0x1C7
    # mag omitted: no bits, decoded as None
    no_mag = hc.hil_sensor_message(0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), 1013.0, 0.0, 15.0,
                                   mag_frd_gauss=(0.2, 0.0, 0.4), omit=hc.FIELDS_MAG)
    assert no_mag.fields_updated == 0x1A3F and hc.decode_hil_sensor(wire(no_mag)).mag_frd_gauss is None


def test_hil_sensor_encode_refuses_nan():
    bad = ImuSample(0, np.array([0.0, math.nan, 0.0]), np.zeros(3), 1013.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        hc.encode_hil_sensor(bad)


# ======================================================================================
# ODOMETRY
# ======================================================================================
def estimate(q=None, vel=(1.0, 0.0, -0.5)) -> StateEstimate:
    return StateEstimate(time_us=3_000_000, position_ned_m=np.array([1.5, -2.0, -2.0]),
                         velocity_ned_m_s=np.array(vel),
                         quaternion_wxyz=yaw_quaternion(math.pi / 2) if q is None else np.asarray(q),
                         angular_velocity_frd_rad_s=np.array([0.1, -0.2, 0.3]))


NOISE = hc.EstimateNoiseStd(position_m=(0.01, 0.02, 0.03), attitude_rad=(0.001, 0.002, 0.003),
                            velocity_m_s=(0.05, 0.05, 0.05), angular_velocity_rad_s=(0.004, 0.005, 0.006))


def test_odometry_frames_and_velocity_in_body_frd():
    msg = hc.encode_odometry(estimate(), noise_std=NOISE)
    assert msg.frame_id == mavlink2.MAV_FRAME_LOCAL_NED == 1
    assert msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD == 12
    assert (msg.x, msg.y, msg.z) == (1.5, -2.0, -2.0)
    # yawed 90° the nose points east, the right wing south: 1 m/s north = −1 m/s along body y
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.0, -1.0, -0.5), abs=1e-12)
    assert (msg.rollspeed, msg.pitchspeed, msg.yawspeed) == (0.1, -0.2, 0.3)
    assert msg.q == pytest.approx([math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    assert (msg.estimator_type, msg.quality, msg.reset_counter) == (mavlink2.MAV_ESTIMATOR_TYPE_MOCAP, 100, 0)


def test_odometry_round_trip_restores_ned_velocity():
    q = np.array([0.9, 0.1, -0.2, 0.3])
    q = q / np.linalg.norm(q)
    est = estimate(q=q, vel=(0.7, -1.1, 0.4))
    back = hc.decode_odometry(wire(hc.encode_odometry(est)))
    assert back.time_us == est.time_us
    assert back.position_ned_m == pytest.approx(est.position_ned_m, rel=F32_REL)
    # rotate with a float32 quaternion and back: ≤ ~1e-7 per component for |v| ≈ 1 m/s
    assert back.velocity_ned_m_s == pytest.approx(est.velocity_ned_m_s, abs=1e-6)
    assert back.quaternion_wxyz == pytest.approx(q, abs=1e-7)
    assert back.angular_velocity_frd_rad_s == pytest.approx([0.1, -0.2, 0.3], rel=F32_REL)


def test_odometry_covariance_diagonals_from_noise_sigma():
    msg = wire(hc.encode_odometry(estimate(), noise_std=NOISE))
    pose_var, twist_var = hc.odometry_variances(msg)
    assert pose_var == pytest.approx([1e-4, 4e-4, 9e-4, 1e-6, 4e-6, 9e-6], rel=F32_REL)
    assert twist_var == pytest.approx([2.5e-3] * 3 + [1.6e-5, 2.5e-5, 3.6e-5], rel=F32_REL)
    # off-diagonal entries of the upper triangle are zero
    off = [k for k in range(21) if k not in (0, 6, 11, 15, 18, 20)]
    assert [msg.pose_covariance[k] for k in off] == [0.0] * 15


def test_odometry_without_noise_marks_covariance_unknown():
    msg = wire(hc.encode_odometry(estimate()))
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])
    assert hc.odometry_variances(msg) is None


def test_odometry_decode_accepts_ned_twist_and_rejects_other_frames():
    msg = wire(hc.encode_odometry(estimate()))
    msg.child_frame_id = mavlink2.MAV_FRAME_LOCAL_NED
    msg.vx, msg.vy, msg.vz = 1.0, 2.0, 3.0
    assert hc.decode_odometry(msg).velocity_ned_m_s.tolist() == [1.0, 2.0, 3.0]
    msg.frame_id = mavlink2.MAV_FRAME_LOCAL_ENU
    with pytest.raises(hc.HilDecodeError, match="frame_id"):
        hc.decode_odometry(msg)
    msg = wire(hc.encode_odometry(estimate()))
    msg.q = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(hc.HilDecodeError, match="quaternion"):
        hc.decode_odometry(msg)


# ======================================================================================
# ACTUATOR_OUTPUT_STATUS
# ======================================================================================
def test_actuator_status_layout_and_round_trip():
    status = ActuatorStatus(time_us=40_000, motor_thrust_n=np.array([3.5, 1.4, 1.4, 3.5]),
                            arm_angles_rad=np.radians([0, 90, 90, 0]))
    msg = hc.encode_actuator_status(status)
    assert msg.active == 0xFF
    assert msg.actuator[0:4] == [3.5, 1.4, 1.4, 3.5]
    assert msg.actuator[4:8] == pytest.approx([0, math.pi / 2, math.pi / 2, 0])
    assert msg.actuator[8:] == [0.0] * 24 and len(msg.actuator) == 32
    back = hc.decode_actuator_status(wire(msg))
    assert back.time_us == 40_000
    assert back.motor_thrust_n == pytest.approx([3.5, 1.4, 1.4, 3.5], rel=F32_REL)
    assert back.arm_angles_rad == pytest.approx(np.radians([0, 90, 90, 0]), abs=1e-7)


def test_actuator_status_never_carries_nan():
    bad = ActuatorStatus(0, np.array([1.0, math.nan, 1.0, 1.0]), np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        hc.encode_actuator_status(bad)


# ======================================================================================
# HIL_STATE_QUATERNION (ground truth)
# ======================================================================================
def ground_truth(pos=(10.0, 20.0, -2.0), vel=(1.5, -0.25, 0.1)) -> hc.GroundTruth:
    return hc.GroundTruth(time_us=5_000_000, position_ned_m=np.array(pos), velocity_ned_m_s=np.array(vel),
                          quaternion_wxyz=yaw_quaternion(0.3), angular_velocity_frd_rad_s=np.array([0.0, 0.1, -0.1]),
                          specific_force_frd_m_s2=np.array([0.0, 0.5, -hc.STANDARD_GRAVITY_M_S2]))


def test_ground_truth_units_degE7_mm_cm_s_mG():
    msg = hc.encode_ground_truth(ground_truth(), HOME)
    # WGS-84 radii at 47.4°, computed by hand: M = a(1−e²)/w³, N = a/w, w² = 1 − e² sin²φ,
    # both raised by the 488 m home altitude; 20 m east also shrunk by cos(latitude)
    e2 = 0.00669437999014
    w = math.sqrt(1 - e2 * math.sin(math.radians(HOME.latitude_deg)) ** 2)
    meridian, prime_vertical = 6378137.0 * (1 - e2) / w ** 3 + 488.0, 6378137.0 / w + 488.0
    dlat = math.degrees(10.0 / meridian)
    dlon = math.degrees(20.0 / (prime_vertical * math.cos(math.radians(HOME.latitude_deg))))
    assert msg.lat == round((HOME.latitude_deg + dlat) * 1e7)
    assert msg.lon == round((HOME.longitude_deg + dlon) * 1e7)
    assert msg.alt == 490_000  # 2 m above a 488 m home, mm
    assert (msg.vx, msg.vy, msg.vz) == (150, -25, 10)  # NED, cm/s
    assert (msg.xacc, msg.yacc, msg.zacc) == (0, 51, -1000)  # mG: 0.5 m/s² = 51 mG, −g = −1000 mG
    assert msg.true_airspeed == round(100 * math.sqrt(1.5 ** 2 + 0.25 ** 2 + 0.1 ** 2))
    assert msg.attitude_quaternion == pytest.approx(yaw_quaternion(0.3).tolist())


def test_ground_truth_round_trip_within_wire_resolution():
    gt = ground_truth(pos=(-123.4, 56.7, -30.0))
    back = hc.decode_ground_truth(wire(hc.encode_ground_truth(gt, HOME)), HOME)
    assert back.time_us == gt.time_us
    # 1e-7° of latitude ≈ 1.1 cm, so rounding is ≤ 0.56 cm per horizontal axis; alt 0.5 mm
    assert back.position_ned_m[:2] == pytest.approx(gt.position_ned_m[:2], abs=0.006)
    assert back.position_ned_m[2] == pytest.approx(gt.position_ned_m[2], abs=0.0005)
    assert back.velocity_ned_m_s == pytest.approx(gt.velocity_ned_m_s, abs=0.005)  # 1 cm/s steps
    assert back.specific_force_frd_m_s2 == pytest.approx(gt.specific_force_frd_m_s2, abs=0.005)  # 1 mG
    assert back.quaternion_wxyz == pytest.approx(gt.quaternion_wxyz, abs=1e-7)
    assert back.angular_velocity_frd_rad_s == pytest.approx(gt.angular_velocity_frd_rad_s, abs=1e-8)


def test_ground_truth_integer_fields_saturate_instead_of_wrapping():
    gt = ground_truth(vel=(400.0, -400.0, 0.0))
    msg = hc.encode_ground_truth(gt, HOME)
    assert (msg.vx, msg.vy) == (32767, -32768)
    wire(msg)  # packs without struct.error


def test_ground_truth_uses_the_mission_mapping():
    # ground truth shown by a GCS and mission waypoints use one mapping (foldquad_core.geo):
    # the degE7 / mm fields are the geo module's lat/lon/alt, rounded
    for ned in [(250.0, -180.0, -5.0), (-3000.0, 4000.0, 10.0), (0.0, 0.0, 0.0)]:
        msg = hc.encode_ground_truth(ground_truth(pos=ned), HOME)
        lat, lon, alt = geo.ned_to_global(*ned, HOME)
        assert (msg.lat, msg.lon, msg.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0))
        # decoding goes back through geo.global_to_ned: 1e-7 deg ~ 1.1 cm, 1 mm of altitude
        back = hc.decode_ground_truth(wire(msg), HOME).position_ned_m
        np.testing.assert_allclose(back, ned, atol=0.012)


def test_home_from_section_reads_the_sitl_keys():
    home = hc.home_from_section(Section({"lat_deg": 47.0, "lon_deg": 8.5, "alt_m": 400.0}, "s.yaml", "home"))
    assert home == geo.HomePosition(47.0, 8.5, 400.0)


# ======================================================================================
# HEARTBEAT
# ======================================================================================
def test_heartbeat_defaults_describe_the_simulator():
    msg = wire(hc.encode_heartbeat())
    assert (msg.type, msg.autopilot, msg.system_status, msg.mavlink_version) == (
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_INVALID, mavlink2.MAV_STATE_ACTIVE, 3)
    fc = wire(hc.encode_heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4, base_mode=128,
                                  custom_mode=3 << 16))
    assert (fc.autopilot, fc.base_mode, fc.custom_mode) == (12, 128, 3 << 16)


def test_rotation_helpers_are_inverse():
    q = hc._unit_quaternion((0.5, 0.5, -0.5, 0.5))
    v = (0.3, -1.2, 2.0)
    assert hc.rotate_world_to_body(q, hc.rotate_body_to_world(q, v)) == pytest.approx(v, abs=1e-12)
    # +90° roll about FRD x: R_x(90°)·(0, 0, 1) = (0, −1, 0), body down points world west
    qr = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)
    assert hc.rotate_body_to_world(qr, (0.0, 0.0, 1.0)) == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)
