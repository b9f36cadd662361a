"""The PID baseline (firmware_model/control/pid/): each loop against hand-derived numbers.

Every expectation below is worked out by hand from PX4's control laws (the module docstrings
give them); tolerances are float rounding (1e-9) unless a comment says otherwise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.attitude import euler_to_quaternion, quaternion_to_euler
from foldquad_core.config import ConfigError
from foldquad_core.geometry import allocation_matrix, motor_positions_m
from firmware_model.control.pid.attitude import attitude_rate_setpoint
from firmware_model.control.pid.filters import FilteredDerivative, lowpass_alpha
from firmware_model.control.pid.position import (VelocityPid, acceleration_to_thrust, constrain_xy, limit_tilt,
                                                 position_p)
from firmware_model.control.pid.rate import I_FACTOR_RATE_RAD_S, RatePid, integral_update
from firmware_model.control.pid.tuning import (AttitudePTuning, PositionPidTuning, RatePidTuning, load_pid_tuning,
                                               px4_torque_scale_nm)

G = 9.81
DT = 0.01


def _rate_tuning(**kw) -> RatePidTuning:
    # one axis worked by hand: P 0.1, I 0.5, D 0.002, no filters
    base = dict(roll_rate_p=0.1, roll_rate_i=0.5, roll_rate_d=0.002, dgyro_cutoff_hz=0.0, yaw_torque_cutoff_hz=0.0)
    base.update(kw)
    return RatePidTuning(**base)


# -- rate loop ----------------------------------------------------------------------------
def test_rate_step_response_by_hand():
    pid = RatePid(_rate_tuning(), DT)
    sp = np.array([1.0, 0.0, 0.0])
    i_factor = 1.0 - (1.0 / I_FACTOR_RATE_RAD_S) ** 2          # PX4's softening at e = 1 rad/s
    out1 = pid.step(np.zeros(3), sp)
    assert out1[0] == pytest.approx(0.1, abs=1e-12)              # P·e, integral still 0, no D
    out2 = pid.step(np.zeros(3), sp)
    assert out2[0] == pytest.approx(0.1 + i_factor * 0.5 * 1.0 * DT, abs=1e-12)
    # the vehicle answers: the rate jumps to 0.4 rad/s; D on the measurement = −D·Δω/dt
    out3 = pid.step(np.array([0.4, 0.0, 0.0]), sp)
    integral = 2 * i_factor * 0.5 * DT                          # two ticks at e = 1
    assert out3[0] == pytest.approx(0.1 * 0.6 + integral - 0.002 * 0.4 / DT, abs=1e-12)


def test_rate_d_on_the_measurement_gives_no_derivative_kick():
    pid = RatePid(_rate_tuning(), DT)
    pid.step(np.zeros(3), np.zeros(3))
    out = pid.step(np.zeros(3), np.array([2.0, 0.0, 0.0]))     # setpoint step of 2 rad/s
    # D on the error would add D·2/dt = 0.4 (4× the P part); on the measurement it adds nothing
    assert out[0] == pytest.approx(0.1 * 2.0, abs=1e-12)


def test_rate_k_scales_p_i_and_d():
    p, i, d, ff, lim = _rate_tuning(roll_rate_k=0.35).gains()
    assert (p[0], i[0], d[0]) == pytest.approx((0.035, 0.175, 0.0007), abs=1e-15)
    assert lim[0] == 0.3                                       # the limit is not scaled


def test_rate_integrator_limit_holds():
    pid = RatePid(_rate_tuning(roll_int_lim=0.05), DT)
    for _ in range(1000):                                        # 10 s at e = 1 rad/s: 4.9 unclamped
        pid.step(np.zeros(3), np.array([1.0, -1.0, 0.0]))
    assert pid.integral[0] == pytest.approx(0.05, abs=1e-15)
    assert pid.integral[1] == pytest.approx(-0.3, abs=1e-15)    # pitch: PX4's default MC_PR_INT_LIM


def test_rate_integral_stops_into_a_saturation_and_while_landed():
    sat = np.array([True, False, False])
    nxt = integral_update(np.zeros(3), np.array([1.0, 1.0, 0.0]), np.full(3, 0.5), np.full(3, 0.3), DT,
                          saturated_positive=sat, saturated_negative=np.zeros(3, dtype=bool))
    assert nxt[0] == 0.0 and nxt[1] > 0.0
    # the error pointing out of the saturation still integrates
    out = integral_update(np.zeros(3), np.array([-1.0, 0.0, 0.0]), np.full(3, 0.5), np.full(3, 0.3), DT,
                          saturated_positive=sat)
    assert out[0] < 0.0
    pid = RatePid(_rate_tuning(), DT)
    pid.step(np.zeros(3), np.ones(3), landed=True)
    assert np.all(pid.integral == 0.0)


def test_filtered_derivative_first_order_by_hand():
    a = lowpass_alpha(20.0, DT)
    assert a == pytest.approx(1.0 - math.exp(-2 * math.pi * 20.0 * DT), abs=1e-15)
    f = FilteredDerivative(20.0, DT)
    assert np.all(f.update(np.zeros(3)) == 0.0)                 # no history: zero, not a spike
    y1 = f.update(np.array([0.01, 0.0, 0.0]))                   # raw 1 rad/s²
    assert y1[0] == pytest.approx(a * 1.0, abs=1e-12)
    y2 = f.update(np.array([0.01, 0.0, 0.0]))                   # raw 0
    assert y2[0] == pytest.approx(a * (1.0 - a), abs=1e-12)


# -- attitude loop ------------------------------------------------------------------------
def test_attitude_roll_step_by_hand():
    t = AttitudePTuning()                                       # MC_ROLL_P 4
    q_sp = np.array(euler_to_quaternion(0.1, 0.0, 0.0))
    rate = attitude_rate_setpoint(np.array([1.0, 0.0, 0.0, 0.0]), q_sp, t)
    # e = 2·sin(α/2) about x; rate = P·e
    assert rate == pytest.approx([4.0 * 2.0 * math.sin(0.05), 0.0, 0.0], abs=1e-12)


def test_attitude_yaw_weight_keeps_the_yaw_gain():
    t = AttitudePTuning()                                       # MC_YAW_P 2.8, MC_YAW_WEIGHT 0.4
    q_sp = np.array(euler_to_quaternion(0.0, 0.0, 0.2))
    rate = attitude_rate_setpoint(np.array([1.0, 0.0, 0.0, 0.0]), q_sp, t)
    # only 0.4 of the 0.2 rad yaw rotation is kept, the gain divided by 0.4: 7·2·sin(0.04)
    assert rate[2] == pytest.approx((2.8 / 0.4) * 2.0 * math.sin(0.4 * 0.1), abs=1e-12)
    assert rate[2] == pytest.approx(2.8 * 0.2, rel=2e-3)        # ≈ MC_YAW_P × error for small errors
    assert rate[:2] == pytest.approx([0.0, 0.0], abs=1e-12)


def test_attitude_rate_limit_holds():
    t = AttitudePTuning()
    q_sp = np.array(euler_to_quaternion(0.0, 1.2, 0.0))         # 1.2 rad pitch error: 4·2·sin(0.6) = 4.5 rad/s
    rate = attitude_rate_setpoint(np.array([1.0, 0.0, 0.0, 0.0]), q_sp, t)
    assert rate[1] == pytest.approx(math.radians(220.0), abs=1e-12)


# -- position and velocity loop -----------------------------------------------------------
def test_position_p_and_its_limits():
    t = PositionPidTuning()
    v = position_p(np.zeros(3), np.array([1.0, 0.0, -10.0]), np.zeros(3), t)
    assert v == pytest.approx([0.95, 0.0, -3.0], abs=1e-12)      # MPC_XY_P·1; climb capped at MPC_Z_VEL_MAX_UP
    v = position_p(np.zeros(3), np.array([0.0, 0.0, 10.0]), np.zeros(3), t)
    assert v[2] == pytest.approx(1.5, abs=1e-12)                 # descent capped at MPC_Z_VEL_MAX_DN
    # constrainXY keeps the position part whole and adds what fits of the feed-forward
    out = constrain_xy(np.array([3.0, 0.0]), np.array([0.0, 10.0]), 5.0)
    assert out == pytest.approx([3.0, 4.0], abs=1e-12)


def _vel_pid(**kw) -> VelocityPid:
    base = dict(xy_vel_i_acc=0.0, xy_vel_d_acc=0.1, z_vel_i_acc=0.2, vel_deriv_cutoff_hz=0.0)
    base.update(kw)
    return VelocityPid(PositionPidTuning(**base), 1.0, G, 24.0, DT)


def test_velocity_step_by_hand_thrust_and_tilt():
    pid = _vel_pid()
    out = pid.step(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0)
    assert out.acceleration_sp_ned_m_s2 == pytest.approx([1.8, 0.0, 0.0], abs=1e-12)   # P·e, no D kick
    tilt = math.atan2(1.8, G)
    assert out.thrust_n == pytest.approx(1.0 * G / math.cos(tilt), abs=1e-9)           # m·g / cos(tilt)
    roll, pitch, yaw = quaternion_to_euler(*out.quaternion_sp_wxyz)
    assert (roll, pitch, yaw) == pytest.approx((0.0, -tilt, 0.0), abs=1e-9)            # nose down to go north
    # the next tick the velocity moved by 0.1 m/s: D on the measurement takes D·Δv/dt off
    out = pid.step(np.array([0.1, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.zeros(3), 0.0)
    assert out.acceleration_sp_ned_m_s2[0] == pytest.approx(1.8 * 0.9 - 0.1 * 0.1 / DT, abs=1e-12)


def test_velocity_vertical_integral_and_its_anti_windup():
    pid = _vel_pid(z_vel_i_acc=2.0)
    pid.step(np.zeros(3), np.array([0.0, 0.0, -0.5]), np.zeros(3), 0.0)      # 0.5 m/s too slow upwards
    assert pid.integral[2] == pytest.approx(-0.5 * 2.0 * DT, abs=1e-15)
    # asking for a huge descent saturates at MPC_THR_MIN: no integration further down
    pid = _vel_pid(z_vel_i_acc=2.0, z_vel_p_acc=15.0)
    out = pid.step(np.zeros(3), np.array([0.0, 0.0, 3.0]), np.zeros(3), 0.0)
    assert out.thrust_n == pytest.approx(0.12 * 24.0, abs=1e-9)
    assert pid.integral[2] == 0.0


def test_tilt_limit_holds():
    body = limit_tilt(np.array([-1.0, 0.0, 0.01]) / math.hypot(1.0, 0.01), math.radians(45.0))
    assert math.degrees(math.acos(body[2])) == pytest.approx(45.0, abs=1e-9)
    thr = acceleration_to_thrust(np.array([100.0, 0.0, 0.0]), math.radians(30.0), 1.0, G)
    assert math.degrees(math.atan2(math.hypot(thr[0], thr[1]), -thr[2])) == pytest.approx(30.0, abs=1e-9)
    assert -thr[2] == pytest.approx(G, abs=1e-9)                # the vertical part still holds m·g
    pid = _vel_pid(tilt_max_rad=math.radians(20.0))
    out = pid.step(np.zeros(3), np.array([12.0, 5.0, 0.0]), np.zeros(3), 0.0)
    roll, pitch, _ = quaternion_to_euler(*out.quaternion_sp_wxyz)
    tilt = math.acos(math.cos(roll) * math.cos(pitch))
    assert math.degrees(tilt) == pytest.approx(20.0, abs=1e-9)


# -- torque scaling and the tuning file ---------------------------------------------------
def test_px4_torque_scale_by_hand():
    af = load_airframe()
    x = formation_angles(af, "X")
    r = motor_positions_m(x, af)
    s = px4_torque_scale_nm(allocation_matrix(x, af), af.motor_thrust_max_n)
    # symmetric X: one normalised unit moves each motor by 1/√2 of full thrust, on the smaller
    # lever arm (PX4 scales roll and pitch alike): 4·(1/√2)·T_max·min(|x|, |y|)
    lever = min(abs(r[0, 0]), abs(r[0, 1]))
    assert s[0] == s[1] == pytest.approx(2.0 * math.sqrt(2.0) * af.motor_thrust_max_n * lever, rel=1e-9)
    assert s[2] == pytest.approx(4.0 * af.motor_thrust_max_n * af.yaw_moment_coefficient_m, rel=1e-9)
    assert s[0] == pytest.approx(3.189, abs=1e-3)


def test_tuning_file_loads_and_a_bad_value_names_file_and_key(tmp_path):
    t = load_pid_tuning()
    assert 0.01 <= t.rate.roll_rate_p <= 0.5
    bad = tmp_path / "pid.yaml"
    bad.write_text("rate:\n  roll_rate_p: 0.9\n")
    with pytest.raises(ConfigError, match=r"pid.yaml.*rate.roll_rate_p.*0.9"):
        load_pid_tuning(bad)
    bad.write_text("rate:\n  roll_rate_q: 0.1\n")
    with pytest.raises(ConfigError, match="roll_rate_q"):
        load_pid_tuning(bad)
