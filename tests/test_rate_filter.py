"""What `default`'s attitude MPC is handed between position-MPC ticks: the setpoint ramp
(``MPC_ATT_RAMP``) and the body-rate filter on the MPC's torque model (``MPC_RATE_KF_Q`` /
``MPC_RATE_KF_R``, :mod:`firmware_model.control.rate_filter`).

Numbers, not shapes: the filter's gain against its closed form and the Riccati recursion, its
noise against the steady-state theory on a known torque, no lag on a known acceleration; the ramp's
values tick by tick; the parameters over MAVLink; in closed loop the square on the EKF with motion
capture against the paper's 0.02 N·m (issue 17), with both parts off as the check that the test can
fail, and the paper's cascade untouched.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.messages import ActuatorStatus, StateEstimate
from foldquad_core.scenario import load_scenario
from foldquad.sim.closed_loop import run_closed_loop
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.control.mpc_cascade import CascadeParts
from firmware_model.control.rate_filter import RateFilter, steady_state_rate_gain

AF = load_airframe()
TS = 0.01
SIGMA_G = 0.0024          # the BMI088's gyro noise per 100 Hz sample, rad/s
INERTIA = (0.004233, 0.004380, 0.007834)   # X, kg m^2


def test_the_gain_is_the_riccati_fixed_point():
    # GIVEN the preset's 0.05 rad/s^2 and 2.4 mrad/s at 100 Hz: q = (0.05 * 0.01)^2 = 2.5e-7, r = 5.76e-6,
    # P = (q + sqrt(q^2 + 4 q r)) / 2 = 1.3315e-6, K = P / (P + r) = 0.18776 (by hand)
    k = steady_state_rate_gain(TS, 0.05, SIGMA_G)
    assert k == pytest.approx(0.18776, abs=2e-5)
    # THEN it is where the scalar recursion P- = P + q, K = P-/(P- + r), P = (1 - K) P- settles
    q, r, p = (0.05 * TS) ** 2, SIGMA_G ** 2, 1.0
    for _ in range(2000):
        pm = p + q
        kk = pm / (pm + r)
        p = (1.0 - kk) * pm
    assert k == pytest.approx(kk, rel=1e-9)
    # AND more model noise trusts the gyro more (0.5 rad/s^2: K 0.838), less trusts the model more
    assert steady_state_rate_gain(TS, 0.5, SIGMA_G) == pytest.approx(0.838, abs=1e-3)
    assert steady_state_rate_gain(TS, 0.005, SIGMA_G) < 0.07
    for args, name in (((0.0, 0.05, SIGMA_G), "Ts"), ((TS, -1.0, SIGMA_G), "acceleration noise"),
                       ((TS, 0.05, math.nan), "rate noise")):
        with pytest.raises(ValueError, match=name):
            steady_state_rate_gain(*args)


def _rates_on_a_known_torque(ticks: int, seed: int = 3):
    """The exact rates of a body driven by a known torque (3 sines), and the gyro's noisy readings."""
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) * TS
    tau = 0.01 * np.stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.3 * t), 0.5 * np.sin(2 * np.pi * 2.1 * t)], 1)
    w = np.cumsum(TS * tau / np.array(INERTIA), axis=0)   # w_k = w_{k-1} + Ts tau_k / I (the model, exactly)
    return tau, w, w + rng.normal(0.0, SIGMA_G, w.shape)


def test_on_a_known_torque_the_noise_falls_to_the_steady_state_theory_without_lag():
    # GIVEN the filter of the preset and a body driven by a known torque (rates up to 2-3 rad/s)
    f = RateFilter(TS, 0.05, SIGMA_G)
    tau, w, meas = _rates_on_a_known_torque(6000)
    out = np.array([f.update(m, tq, INERTIA, in_flight=True) for m, tq in zip(meas, tau)])
    err = out[500:] - w[500:]
    # THEN the error is the gyro noise times sqrt(K / (2 - K)) = 0.323 for K 0.1878: 0.78 mrad/s
    # (6 % for 5500 samples x 3 axes of sampling spread) against the 2.4 mrad/s read as it is
    rms = np.sqrt((err ** 2).mean(axis=0))
    theory = SIGMA_G * math.sqrt(f.gain / (2.0 - f.gain))
    np.testing.assert_allclose(rms, theory, rtol=0.06)
    # AND no lag: the mean error is zero within 3 standard errors (a 0.1 s low-pass would lag these
    # rates by up to 0.1 * 2 pi * 2.1 Hz * 0.01 N m / 0.0078 kg m^2 / (2 pi 2.1) ~ 0.1 rad/s)
    assert np.all(np.abs(err.mean(axis=0)) < 3 * theory * math.sqrt(2.0 / f.gain) / math.sqrt(err.shape[0]))


def test_a_model_that_is_wrong_by_a_constant_biases_the_rate_unless_the_bias_is_estimated():
    # GIVEN the body accelerating 1 rad/s^2 more than the model's torque says (a heavier vehicle's lag torque,
    # a CoG that moved), no noise
    def run(bias_noise):
        f = RateFilter(TS, 0.05, SIGMA_G, bias_noise_rad_s2_sqrt_s=bias_noise)
        w = 0.0
        for _ in range(3000):
            w += TS * 1.0
            out = f.update(np.array([w, 0.0, 0.0]), np.zeros(3), INERTIA, in_flight=True)
        return out[0] - w, f
    # THEN the rate-only filter lags by (1 - K) Ts da / K = 0.0433 rad/s (K 0.18776, by hand)
    err, f = run(0.0)
    assert err == pytest.approx(-(1.0 - f.gain) * TS * 1.0 / f.gain, rel=1e-6) and err == pytest.approx(-0.0433, abs=1e-4)
    # AND with the preset's bias state (0.03 (rad/s^2)/sqrt(s)) the bias is learnt (1 rad/s^2 within 1e-6) and
    # the rate has no error left (within 1e-9 rad/s after 30 s)
    err, f = run(0.03)
    assert abs(err) < 1e-9 and f.bias[0] == pytest.approx(1.0, abs=1e-6)


def test_on_the_ground_and_on_bad_readings_it_passes_the_measurement_and_restarts():
    f = RateFilter(TS, 0.05, SIGMA_G)
    m = np.array([0.01, -0.02, 0.003])
    # on the ground: the measurement as it is (the ground's torque is not in the model)
    np.testing.assert_array_equal(f.update(m, np.array([0.05, 0.0, 0.0]), INERTIA, in_flight=False), m)
    assert f.rate is None
    # in flight the first reading starts the filter, the next is predicted with the torque and corrected
    np.testing.assert_array_equal(f.update(m, np.zeros(3), INERTIA, in_flight=True), m)
    out = f.update(m, np.array([0.01, 0.0, 0.0]), INERTIA, in_flight=True)
    pred_x = m[0] + TS * 0.01 / INERTIA[0]
    assert out[0] == pytest.approx(pred_x + f.gain * (m[0] - pred_x), rel=1e-12)
    assert out[1] == pytest.approx(m[1], rel=1e-12)
    # a non-finite reading: handed on (the attitude MPC falls back on it) and the filter restarts
    bad = np.array([math.nan, 0.0, 0.0])
    assert math.isnan(f.update(bad, np.zeros(3), INERTIA, in_flight=True)[0]) and f.rate is None


def test_an_innovation_beyond_the_gate_passes_the_measurement_and_restarts_the_filter():
    # GIVEN the preset's filter (gate 0.1 rad/s) settled at rest
    f = RateFilter(TS, 0.05, SIGMA_G, gate_rad_s=0.1)
    for _ in range(50):
        f.update(np.zeros(3), np.zeros(3), INERTIA, in_flight=True)
    # WHEN the gyro jumps 0.05 rad/s (twice the largest innovation of any flight measured): filtered, K x 0.05
    out = f.update(np.array([0.05, 0.0, 0.0]), np.zeros(3), INERTIA, in_flight=True)
    assert out[0] == pytest.approx(f.gain * 0.05, rel=1e-9) and f.gated == 0
    # AND 0.3 rad/s on pitch (a gyro turned by a fault reads tens of rad/s): passed as it is, counted,
    # and the filter goes on from it
    m = np.array([0.0, 0.3, 0.0])
    np.testing.assert_array_equal(f.update(m, np.zeros(3), INERTIA, in_flight=True), m)
    assert f.gated == 1 and np.array_equal(f.rate, m)
    with pytest.raises(ValueError, match="gate_rad_s"):
        RateFilter(TS, 0.05, SIGMA_G, gate_rad_s=0.0)


def _ramp_controller(ramp_s: float) -> FlightController:
    tun = ControllerTuning.load(controller="default")
    parts = dataclasses.replace(tun.controller.parts, attitude_setpoint_ramp_s=ramp_s)
    tun = dataclasses.replace(tun, controller=dataclasses.replace(tun.controller, parts=parts))
    ctrl = FlightController(AF, tun, 100, "X")
    ctrl.armed = True
    ctrl.set_waypoints([])
    ctrl.hold_at(np.array([0.0, 0.0, -2.0]))
    return ctrl


def _setpoints(ctrl: FlightController, ticks: int) -> np.ndarray:
    """The roll/pitch setpoint the attitude MPC flies, per tick, with the vehicle 0.1 m off in x and y."""
    hover = AF.mass_kg * GRAVITY_M_S2 / 4
    out = []
    for k in range(ticks):
        est = StateEstimate(k * 10_000, np.array([0.1, -0.1, -2.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
                            np.zeros(3))
        ctrl.step(est, ActuatorStatus(k * 10_000, np.full(4, hover), ctrl.servo_targets_rad.copy()))
        out.append(ctrl.last.reference_euler_rad[:2].copy())
    return np.array(out)


def test_the_setpoint_ramps_linearly_over_a_position_period():
    # GIVEN the vehicle held 0.1 m off its point, ramp off (the paper's step) and 0.1 s (the preset)
    step = _setpoints(_ramp_controller(0.0), 30)
    ramp = _setpoints(_ramp_controller(0.1), 30)
    # THEN without the ramp the setpoint changes only at position-MPC ticks (0, 10, 20)
    changes = np.flatnonzero(np.any(np.diff(step, axis=0) != 0.0, axis=1)) + 1
    # (the reference smoother starts the correction gently: 0.84 mrad of roll at the first tick)
    assert set(changes) <= {10, 20} and abs(step[0]).max() > 5e-4 and abs(step[20] - step[10]).max() > 5e-4
    # AND with it the attitude MPC gets 1/10 of the way per tick from where it was to the new setpoint,
    # the new one exactly one position period later: at tick k of a period, from + (k + 1) / 10 (to - from)
    for p in (0, 1):
        start = 10 * p
        frm = np.zeros(2) if p == 0 else ramp[start - 1]
        to = step[start] if p == 0 else ramp[start + 9]
        for k in range(10):
            np.testing.assert_allclose(ramp[start + k], frm + (k + 1) / 10 * (to - frm), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ramp[9], step[0], rtol=0, atol=1e-12)     # the same first setpoint, 90 ms later


def test_the_parameters_are_declared_refused_out_of_range_and_act_over_mavlink():
    for field, bad in (("attitude_setpoint_ramp_s", -0.01), ("attitude_setpoint_ramp_s", 1.5),
                       ("rate_filter_noise_rad_s2", -1.0), ("rate_filter_gyro_noise_rad_s", 0.0),
                       ("rate_filter_gate_rad_s", 0.0), ("rate_filter_gate_rad_s", 20.0)):
        with pytest.raises(Exception, match=field):
            CascadeParts(**{field: bad})
    from test_commander import Loop
    from firmware_model.parameters import build_registry
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    # the preset's values are in force
    assert reg.get("MPC_ATT_RAMP") == pytest.approx(0.1) and reg.get("MPC_RATE_KF_Q") == pytest.approx(0.05)
    assert reg.get("MPC_RATE_KF_R") == pytest.approx(0.0024) and reg.get("MPC_RATE_KF_GATE") == pytest.approx(0.1)
    # out of range: refused, naming the bound, with the value in force echoed
    for name, value, why in (("MPC_ATT_RAMP", 2.0, "<= 1"), ("MPC_RATE_KF_Q", -0.1, ">= 0"),
                             ("MPC_RATE_KF_R", math.nan, "finite"), ("MPC_RATE_KF_GATE", 0.0, ">= 0.001")):
        in_force = reg.get(name)
        r = reg.set(name, value)
        assert not r.accepted and why in r.reason and r.value == in_force, (name, r)
    # accepted: the gain follows MPC_RATE_KF_Q (0.5 rad/s^2 beside the preset's bias state: the rate gain of
    # the two-state filter, 0.839), 0 takes the filter out, the ramp its ticks
    assert reg.set("MPC_RATE_KF_Q", 0.5).accepted
    assert lp.ctrl.law.rate_filter.gain == pytest.approx(RateFilter(TS, 0.5, SIGMA_G, 0.1, 0.03).gain, rel=1e-12)
    assert lp.ctrl.law.rate_filter.gain == pytest.approx(0.839, abs=1e-3)
    assert reg.set("MPC_RATE_KF_QB", 0.0).accepted and lp.ctrl.law.rate_filter.bias_gain == 0.0
    assert reg.set("MPC_RATE_KF_Q", 0.0).accepted and lp.ctrl.law.rate_filter is None
    assert reg.set("MPC_ATT_RAMP", 0.05).accepted and lp.ctrl.law._ramp_ticks == 5
    assert reg.set("MPC_RATE_KF_Q", 0.05).accepted and reg.set("MPC_RATE_KF_GATE", 0.5).accepted
    assert lp.ctrl.law.rate_filter.gate_rad_s == 0.5


def _square_tau(seed: int, **parts) -> np.ndarray:
    tun = ControllerTuning.load(controller="default")
    if parts:
        p = dataclasses.replace(tun.controller.parts, **parts)
        tun = dataclasses.replace(tun, controller=dataclasses.replace(tun.controller, parts=p))
    log = run_closed_loop(load_scenario("square", AF.formation_names), AF, tun, seed=seed, apply_faults=True,
                          estimator="ekf", aiding="mocap")
    return np.array([np.abs(log.data[f"torque_cmd_{a}_nm"]).max() for a in "xyz"])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 6])
def test_the_square_on_the_ekf_keeps_the_papers_torque_bound(seed):
    # GIVEN the square on the EKF with motion capture, default (seeds 1 and 6: the worst of 1-6 before,
    # y 0.0274 at the Y -> T change, and after, 0.0175)
    tau = _square_tau(seed)
    # THEN max |tau_x|, |tau_y| stay under the paper's 0.02 N m, tau_z under 0.01 (measured seeds 1-6:
    # x 0.0060-0.0106, y 0.0168-0.0175, z 0.0048-0.0070; the truth loop needs y 0.0158 at the change)
    assert tau[0] < 0.0125 and tau[1] < 0.019 and tau[2] < 0.01, tau


@pytest.mark.slow
def test_without_the_ramp_and_the_rate_filter_the_square_on_the_ekf_breaks_the_bound():
    # GIVEN the same flight, seed 1, with both parts off (the cascade as it was): y 0.0274, x 0.0219
    tau = _square_tau(1, attitude_setpoint_ramp_s=0.0, rate_filter_noise_rad_s2=0.0)
    assert tau[0] > 0.02 and tau[1] > 0.025, tau
