"""The gyro's fallback: body rates from the motion capture's attitudes (firmware_model/estimation/mocap_rates.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.geometry import allocation_matrix, hover_thrusts_n, inertia_blended_kgm2
from foldquad_core.scenario import load_scenario
from firmware_model.control.flight_controller import ControllerTuning
from firmware_model.estimation.mocap_rates import MocapRateFilter, TorqueModel, steady_state_gains
from firmware_model.estimation.params import load_ekf_params

AF = load_airframe()


@pytest.mark.parametrize("sd, acc", [(0.002, 1.0), (0.005, 0.3), (0.001, 10.0)])
def test_gains_are_the_kalman_steady_state(sd, acc):
    # GIVEN one axis: angle measured every 10 ms with noise sd, rate driven by white angular acceleration
    dt = 0.01
    F = np.array([[1.0, dt], [0.0, 1.0]])
    G = np.array([[0.5 * dt * dt], [dt]])
    H = np.array([[1.0, 0.0]])
    # WHEN the gains come from the float recursion and from scipy's discrete Riccati solution
    k_a, k_r, sd_a, sd_r = steady_state_gains(dt, sd, acc)
    P = solve_discrete_are(F.T, H.T, G @ G.T * acc ** 2, np.array([[sd ** 2]]))
    K = P @ H.T / (P[0, 0] + sd ** 2)
    post = (np.eye(2) - K @ H) @ P
    # THEN they agree (to the recursion's stopping tolerance, 1e-9 relative)
    assert k_a == pytest.approx(K[0, 0], rel=1e-9) and k_r == pytest.approx(K[1, 0], rel=1e-9)
    assert sd_a == pytest.approx(math.sqrt(post[0, 0]), rel=1e-6)
    assert sd_r == pytest.approx(math.sqrt(post[1, 1]), rel=1e-6)


def test_gains_refuse_bad_input():
    with pytest.raises(ValueError, match="angle noise 0"):
        steady_state_gains(0.01, 0, 1.0)
    with pytest.raises(ValueError, match="dt nan"):
        steady_state_gains(math.nan, 0.002, 1.0)


def test_torque_model_against_the_allocation_matrix():
    # GIVEN the X formation at rest: its hover thrusts give no torque, so no angular acceleration
    th = tuple(formation_angles(AF, "X").tolist())
    tm = TorqueModel(AF)
    f0 = hover_thrusts_n(np.array(th), AF)
    assert np.allclose(tm.alpha(f0, th, (0.0, 0.0, 0.0)), 0.0, atol=1e-9)
    # WHEN motor 1 gives 0.2 N more, the body spinning at 1 rad/s about z
    f = f0 + np.array([0.2, 0.0, 0.0, 0.0])
    w = (0.3, -0.2, 1.0)
    I = inertia_blended_kgm2(np.array(th), AF)
    tau = allocation_matrix(np.array(th), AF)[1:4] @ f - np.cross(w, I @ w)
    # THEN alpha = I^-1 (M f - w x I w) (numpy's solve as the reference, to 1e-9 rad/s^2)
    assert np.allclose(tm.alpha(f, th, w), np.linalg.solve(I, tau), atol=1e-9)


def test_rate_from_poses_against_truth_in_a_hover(monkeypatch):
    """Beside a healthy EKF hover (in process, the SITL's 100 Hz poses with 0.1 deg noise, 10 ms late,
    and its measured motor thrusts), the fallback's rate at each tick against the true body rate."""
    from foldquad.sim import closed_loop as cl

    p = load_ekf_params()
    filt = MocapRateFilter(0.01, p.ev_att_noise_rad, p.gyro_fallback_accel_noise_rad_s2)
    tm = TorqueModel(AF)
    acts: dict[int, tuple] = {}
    errors: list[tuple] = []

    def alpha(t_us):
        a = acts.get(t_us)
        return (0.0, 0.0, 0.0) if a is None else tm.alpha(a[0], a[1], filt.omega)

    def beside(self, sim, k, act):
        frame = self.suite.frame(sim, k)
        t = frame.time_us
        acts[t] = (tuple(act.motor_thrust_n), tuple(frame.arm_angles_rad))
        for pose in frame.mocap:
            tv = pose.received_us - 10_000                       # EKF2_EV_DELAY
            a0, a1 = alpha(tv - 10_000), alpha(tv)
            filt.update(tv, tuple(pose.quaternion_wxyz), tuple(0.5 * (x + y) for x, y in zip(a0, a1)))
        if t > 6_000_000:
            w = filt.rate_at(t, alpha(t))
            errors.append(np.subtract(w, sim.truth().angular_velocity_frd_rad_s))
        return self.onboard.step(frame, act.motor_thrust_n)

    monkeypatch.setattr(cl.SimulatedSensorsEstimator, "step", beside)
    # GIVEN the hover in X (14.9 s: before the first formation change, whose lag torque the model lacks)
    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=14.9)
    cl.run_closed_loop(sc, AF, ControllerTuning.load(), estimator="ekf", aiding="mocap")
    e = np.array(errors)
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    # THEN per axis the RMS error is within the filter's own posterior SD for 2 mrad poses (EKF2_EVA_NOISE,
    # the SITL's 1.75 mrad rounded up) and 1 rad/s^2 of unmodelled acceleration: 0.024 rad/s (measured
    # 0.011-0.013); differences of successive poses would give sqrt(2) 1.75 mrad / 10 ms = 0.25 rad/s
    assert e.shape[0] > 800
    assert np.all(rms <= filt.rate_sd_rad_s), rms
    assert filt.rate_sd_rad_s == pytest.approx(0.0242, abs=5e-4)
    assert np.abs(e).max() < 5 * filt.rate_sd_rad_s, np.abs(e).max(axis=0)
