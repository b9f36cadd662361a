"""The gyro against the motor torques (firmware_model/estimation/gyro_torque_check.py): a synthetic rigid
body driven by known thrusts, read by a good gyro, a gyro turned 90 deg about z (the SITL's WRONG), and held
still by the ground."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.geometry import allocation_matrix, formation_residuals_kgm2, inertia_blended_kgm2
from firmware_model.estimation.gyro_torque_check import GyroTorqueCheck
from firmware_model.estimation.params import load_ekf_params

AF = load_airframe()
DT_US = 10_000           # the 100 Hz IMU / HIL tick
SUB = 20                 # plant sub-steps per tick (the gyro sample is their mean)


def _check(**kw) -> GyroTorqueCheck:
    p = load_ekf_params()
    args = dict(gate_rad_s2=p.gyro_torque_gate_rad_s2, window_s=p.gyro_torque_window_s,
                trigger_s=p.gyro_torque_trigger_s, bias_tau_s=p.gyro_torque_bias_tau_s, min_rate_rad_s=0.05)
    args.update(kw)
    return GyroTorqueCheck(AF, **args)


def _fly(seconds: float, torque_nm, *, turned_after_s: float | None = None, ground: bool = False,
         torque_bias_nm=(0.0, 0.0, 0.0), seed: int = 1, check: GyroTorqueCheck | None = None):
    """Fly the rigid body (formation X) with the motor thrusts that make ``torque_nm(t)`` (hover thrust
    besides) plus a torque the model does not know (``torque_bias_nm``: a CoG error); the gyro reads the
    mean rate over each tick plus the BMI088's 2.4 mrad/s noise. Returns (check, first failure time or
    None, max |omega_xy|)."""
    theta = tuple(formation_angles(AF, "X").tolist())
    M = allocation_matrix(np.array(theta), AF)
    I = inertia_blended_kgm2(np.array(theta), AF, formation_residuals_kgm2(AF))
    I_inv = np.linalg.inv(I)
    rng = np.random.default_rng(seed)
    c = check or _check()
    w = np.zeros(3)
    first = None
    wmax = 0.0
    bias = np.asarray(torque_bias_nm, float)

    def thrusts(t):
        return np.linalg.solve(M, np.r_[AF.hover_thrust_n, torque_nm(t)])

    n = int(round(seconds * 1e6 / DT_US))
    for k in range(1, n + 1):
        t0, t1 = (k - 1) * DT_US * 1e-6, k * DT_US * 1e-6
        acc = np.zeros(3)
        h = (t1 - t0) / SUB
        for j in range(SUB):
            t = t0 + (j + 0.5) * h
            f = thrusts(t)
            tau = M[1:4] @ f + bias
            if not ground:
                w = w + h * (I_inv @ (tau - np.cross(w, I @ w)))
            acc += w
        g = acc / SUB + rng.normal(0.0, 0.0024, 3)
        if turned_after_s is not None and t1 > turned_after_s:
            g = np.array([g[1], -g[0], g[2]])          # foldquad_sitl.fault_injection._turned
        wmax = max(wmax, math.hypot(w[0], w[1]))
        if c.update(k * DT_US, tuple(g.tolist()), tuple(thrusts(t1).tolist()), theta) and first is None:
            first = t1
    return c, first, wmax


def _maneuver(t):
    """Roll/pitch torques of a few cN m (a GPS hover's corrections are 1-3 cN m), 0.7 / 1.1 Hz, and a little
    yaw (|omega_z| <= 0.13 rad/s: the gyroscopic term the check leaves out stays under 0.1 rad/s^2)."""
    return np.array([0.02 * math.sin(2 * math.pi * 0.7 * t), 0.015 * math.cos(2 * math.pi * 1.1 * t),
                     0.002 * math.sin(2 * math.pi * 0.3 * t)])


def test_a_good_gyro_agrees_with_the_torque_model():
    # GIVEN a flight of 10 s with roll/pitch torques of 1.5-2 cN m (rates up to 2.2 rad/s, three times a healthy
    # GPS flight's), a good gyro
    c, first, wmax = _fly(10.0, _maneuver)
    # THEN the check judged (the rates are above 0.05 rad/s) and never failed: the statistic is the gyro noise
    # through the 50 ms window (2.4 mrad/s x sqrt(2) / 0.05 s = 0.07 rad/s^2) plus the gyroscopic term the check
    # leaves out (~0.1 rad/s^2 per rad/s of roll/pitch rate at this yaw rate): measured 0.45, < 0.6 allowed
    assert wmax > 2.0
    assert c.judged > 300 and first is None
    assert c.statistic_max < 0.6, c.statistic_max


def test_a_gyro_turned_about_z_fails_within_a_tenth_of_a_second():
    # GIVEN the same flight, the gyro read turned 90 deg about body z from 5 s on
    c, first, _ = _fly(6.0, _maneuver, turned_after_s=5.0)
    # THEN it fails within 0.1 s (its residual is sqrt(2) |alpha| ~ 5-7 rad/s^2 here against the 5 rad/s^2 gate:
    # the window fills in 50 ms, the trigger time is 20 ms)
    assert first is not None and 5.0 < first <= 5.1, first


def test_the_ground_holding_the_vehicle_is_not_judged():
    # GIVEN motors that make 5 cN m of roll torque (12 rad/s^2 on the model) while the ground holds the vehicle
    c, first, _ = _fly(6.0, lambda t: np.array([0.05, -0.03, 0.0]), ground=True)
    # THEN nothing is judged (the gyro reads no rotation) and the gyro never fails
    assert c.judged == 0 and first is None


def test_a_cog_error_is_learned_and_a_turned_gyro_still_fails():
    # GIVEN a CoG 5 mm off the nominal one along x (a 0.049 N m pitch torque at hover thrust the model does not
    # know: 11 rad/s^2, twice the gate) and the flight's manoeuvres
    bias = (0.0, -0.005 * AF.hover_thrust_n, 0.0)
    trim = lambda t: _maneuver(t) - np.asarray(bias)     # the controller's integrator holds it: trim torque
    c, first, _ = _fly(10.0, trim, torque_bias_nm=bias)
    # THEN after the 3 s the bias needs (3 tau) the check never fails and its bias is the model's error: the
    # unknown torque over the inertia (-11.2 rad/s^2 on pitch, to 5 %)
    assert first is None, first
    alpha_bias = bias[1] / inertia_blended_kgm2(formation_angles(AF, "X"), AF, formation_residuals_kgm2(AF))[1, 1]
    assert c.bias[1] == pytest.approx(alpha_bias, rel=0.05) and abs(c.bias[0]) < 0.5, c.bias
    # ... and with the gyro turned at 8 s it still fails within 0.1 s
    c, first, _ = _fly(9.0, trim, torque_bias_nm=bias, turned_after_s=8.0)
    assert first is not None and 8.0 < first <= 8.1, first


def test_nothing_is_judged_before_three_bias_time_constants_of_flight():
    # GIVEN a gyro turned from the start (the take-off's first seconds: what the spin-up on the ground taught
    # the bias must decay first)
    c, first, _ = _fly(2.9, _maneuver, turned_after_s=0.0)
    # THEN nothing was judged in the first 3 s (FQ_GYR_TQ_TAU 1 s; the attitude failure detector covers them)
    assert c.judged == 0 and first is None


@pytest.mark.parametrize("field, value", [("gate_rad_s2", 0.0), ("window_s", -0.01), ("bias_tau_s", math.nan),
                                          ("trigger_s", -1.0), ("min_rate_rad_s", -0.1)])
def test_bad_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        _check(**{field: value})
