"""The EKF on the ground while the motors spin up, and its at-rest (zero-velocity) update.

The square on ``--estimator ekf`` (docs/estimation.md, "Flying the square on the EKF") started with
the accelerometer refused against the thrust model while the motors spun up on the ground (the model
ignored the ground's support) and the thrust model integrated instead: +65 mm/s of downward
velocity per tick. These tests fly the first 1.5 s of such a start on hand-made samples.
"""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.airframe import load_airframe
from foldquad_core.messages import ImuSample
from firmware_model.estimation.ekf import AT_REST_GROUND_FORCE_N, ErrorStateEkf
from firmware_model.estimation.params import load_ekf_params
from firmware_model.estimation.quaternion import exp_rotvec

AF = load_airframe()
G = 9.80665
DT_US = 10_000
#: The SITL's sensors (configs/sitl.yaml): BMI088 white noise per 100 Hz sample, 1 mm / 0.1 deg mocap.
ACC_SD, GYRO_SD, POS_SD, ATT_SD = 0.0157, 2.44e-3, 1e-3, math.radians(0.1)


def _fly(thrust_n, specific_force_z, seed: int = 3):
    """A vehicle held level at the origin: per tick the thrust sum ``thrust_n(k)`` and the
    accelerometer's body-z reading ``specific_force_z(k)``; mocap 10 ms late. Returns the EKF and
    the estimated velocity norm per tick."""
    rng = np.random.default_rng(seed)
    p = load_ekf_params()
    ekf = ErrorStateEkf(p, AF, aiding=("mocap",), initial_position_ned_m=(0.0, 0.0, 0.0))
    delay_us = int(round(p.ev_delay_ms * 1000))
    speeds = []
    for k in range(150):
        t = k * DT_US
        if t >= delay_us:                      # the pose taken delay_us ago arrives now
            q = exp_rotvec(rng.normal(0.0, ATT_SD, 3))
            ekf.update_mocap(t, rng.normal(0.0, POS_SD, 3), q)
        acc = np.array((0.0, 0.0, specific_force_z(k))) + rng.normal(0.0, ACC_SD, 3)
        gyro = rng.normal(0.0, GYRO_SD, 3)
        ekf.predict(ImuSample(t, acc, gyro, 1013.25, 0.0), np.zeros(4), np.full(4, thrust_n(k) / 4.0))
        speeds.append(float(np.linalg.norm(ekf.estimate().velocity_ned_m_s)))
    return ekf, np.array(speeds)


def test_motors_spinning_up_on_the_ground_keep_the_accelerometer_and_a_still_estimate():
    # GIVEN the motors' thrust rising from 0 to 9 N over 10 ticks (the square's start: 3.2 N at the
    # first tick, 9.6 N at the tenth) and holding there, below the 9.81 N weight: the ground carries
    # the rest and the accelerometer reads -g
    ekf, speed = _fly(lambda k: min(0.9 * k, 9.0), lambda k: -G)
    # THEN no sample is refused against the thrust model (before: the two first ticks above 2 N, each
    # replaced by the model's -T/m, +65 mm/s of velocity per tick, the IMU suspect for 0.5 s) ...
    assert ekf.health["accel"].refused == 0
    assert ekf.stats["imu_held"] == 0
    # ... the at-rest update holds the velocity while the ground carries more than 3 N (thrust < 6.8 N:
    # ticks 0-7; 7 updates) and the estimate stays nearly still: over seeds 0-19 at most 3.1-6.6 mm/s
    # in the 1.5 s (this seed 3.8), where the code and tuning before gave 204-241 mm/s; 10 mm/s is
    # 1.5x the worst seed
    assert ekf.stats["at_rest_updates"] >= 6
    assert float(speed.max()) < 10e-3, float(speed.max())


def test_no_at_rest_update_in_a_hover_of_a_lighter_vehicle():
    # GIVEN a hover of a vehicle 10 % lighter than the nominal 1 kg (campaign mass_error -0.1): thrust
    # 0.9 m g, the accelerometer reads -g, so the nominal mass sees 0.98 N of apparent ground support
    ekf, speed = _fly(lambda k: 0.9 * AF.mass_kg * G, lambda k: -G)
    assert AF.mass_kg * G - 0.9 * AF.mass_kg * G < AT_REST_GROUND_FORCE_N
    # THEN the zero-velocity update never fires (it would pin a flying vehicle's velocity to 0)
    assert ekf.stats["at_rest_updates"] == 0
    # and the thrust model check passes the samples (0.98 m/s^2 off the model, under its 3 m/s^2)
    assert ekf.health["accel"].refused == 0


def _refusals(params, n_ticks: int = 150, seed: int = 3):
    """A vehicle disarmed on the ground (motors off, accelerometer -g), mocap 10 ms late: per tick
    the EKF's ``convergence_refusal()`` and its largest angle standard deviation, rad."""
    rng = np.random.default_rng(seed)
    ekf = ErrorStateEkf(params, AF, aiding=("mocap",), initial_position_ned_m=(0.0, 0.0, 0.0))
    delay_us = int(round(params.ev_delay_ms * 1000))
    out = []
    for k in range(n_ticks):
        t = k * DT_US
        if t >= delay_us:
            ekf.update_mocap(t, rng.normal(0.0, POS_SD, 3), exp_rotvec(rng.normal(0.0, ATT_SD, 3)))
        acc = np.array((0.0, 0.0, -G)) + rng.normal(0.0, ACC_SD, 3)
        ekf.predict(ImuSample(t, acc, rng.normal(0.0, GYRO_SD, 3), 1013.25, 0.0), np.zeros(4), np.zeros(4))
        out.append((ekf.convergence_refusal(), float(np.sqrt(np.diag(ekf.P)[6:9].max()))))
    return ekf, out


def test_not_armable_before_the_filter_has_aligned_and_converged():
    # GIVEN the shipped FQ_ARM_ATT_SD 0.0005 rad (0.029 deg) and FQ_ARM_VEL_SD 5 mm/s, disarmed on
    # the ground
    p = load_ekf_params()
    assert p.arm_att_sd_rad == 0.0005 and p.arm_vel_sd_m_s == 0.005
    ekf, out = _refusals(p)
    # THEN before the first pose it is not aligned; the first pose alone leaves the sensor's noise
    # (the filter's 0.002 rad): not converged ...
    assert out[0][0] == "EKF not aligned: no motion-capture pose yet"
    assert out[1][0].startswith("EKF not converged: attitude sd") and "FQ_ARM_ATT_SD 0.029 deg" in out[1][0]
    # ... and it becomes armable once the angles' sd is below 0.0005 rad. The covariance does not
    # depend on the noise draws: tick 65 (0.65 s) for seeds 0-5, as on the square in process (armed
    # at t = 0.65 s); +-5 ticks leave room for a changed order of float operations
    first = next(k for k, (why, _) in enumerate(out) if why == "")
    assert 60 <= first <= 70, first
    assert all(why == "" for why, _ in out[first:])
    assert out[first][1] <= p.arm_att_sd_rad < out[first - 1][1]
    # the velocity's sd is then far below FQ_ARM_VEL_SD (the at-rest update holds it)
    assert math.sqrt(np.diag(ekf.P)[3:6].max()) < p.arm_vel_sd_m_s


def test_convergence_checks_off_and_gps_aiding():
    # GIVEN both thresholds 0 THEN armable at the first pose (the check of before: aligned only)
    import dataclasses
    p = dataclasses.replace(load_ekf_params(), arm_att_sd_rad=0.0, arm_vel_sd_m_s=0.0)
    _, out = _refusals(p, n_ticks=3)
    assert out[0][0] != "" and out[1][0] == ""
    # GIVEN GPS aiding THEN no convergence check here (the origin's checks come first, gps_origin.py)
    ekf = ErrorStateEkf(load_ekf_params(), AF, aiding=("gps", "baro", "mag"))
    assert ekf.convergence_refusal() == ""
