"""The accelerometer at the geometric centre: the lever-arm terms of a CoG that moves as the
arms fold (foldquad_sitl.lever_arm, Simulator.imu_gc_tuple, geometry.cog_offset_scalar)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import GeometryConstants, cog_offset_m, cog_offset_scalar
from foldquad_core.messages import ActuatorCommand
from foldquad_sitl.lever_arm import gc_specific_force, lever_arm_acceleration
from foldquad_sitl.rigid_body import rotation_matrix
from foldquad_sitl.simulator import Simulator, SimulatorConfig, _interval_mean_imu


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def test_lever_arm_equals_the_second_derivative_of_the_gc_position():
    # GIVEN a body turning about a fixed axis n with ω(t) = (w0 + a t) n, the CoG offset
    # moving as c(t) = c0 + c1 t + c2 t², and the CoG itself accelerating uniformly
    n = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w0, a = 1.7, 4.0
    c0, c1, c2 = np.array([0.004, -0.002, 0.01]), np.array([0.02, 0.01, 0.0]), np.array([-0.05, 0.08, 0.01])
    acc_cog = np.array([0.3, -0.1, -2.0])

    def p_gc(t: float) -> np.ndarray:
        r = _rot(n, w0 * t + 0.5 * a * t * t)
        return 0.5 * acc_cog * t * t - r @ (c0 + c1 * t + c2 * t * t)

    t, h = 0.37, 1e-4
    # the GC's acceleration by a 5-point central difference (truncation ~h⁴·p⁽⁶⁾ ≈ 1e-14,
    # rounding ~1e-16/h² ≈ 1e-8 m/s²)
    acc_gc = (-p_gc(t + 2 * h) + 16 * p_gc(t + h) - 30 * p_gc(t) + 16 * p_gc(t - h) - p_gc(t - 2 * h)) / (12 * h * h)
    r = _rot(n, w0 * t + 0.5 * a * t * t)
    w, alpha = (w0 + a * t) * n, a * n
    c, cd, cdd = c0 + c1 * t + c2 * t * t, c1 + 2 * c2 * t, 2 * c2
    # WHEN the specific force at the GC is formed from the CoG's (gravity left out: it is the
    # same at both points) and the lever-arm terms in the body frame
    f_gc = gc_specific_force(tuple(r.T @ acc_cog), tuple(w), tuple(alpha), tuple(c), tuple(cd), tuple(cdd))
    # THEN it is the body-frame acceleration of the GC (to the difference's 1e-7 m/s²)
    assert np.array(f_gc) == pytest.approx(r.T @ acc_gc, abs=1e-7)
    # and the terms are not negligible here (the check is not of a zero)
    assert np.linalg.norm(lever_arm_acceleration(tuple(w), tuple(alpha), tuple(c), tuple(cd), tuple(cdd))) > 0.1


def test_scalar_cog_equals_the_reference_function(airframe):
    k = GeometryConstants.from_airframe(airframe)
    rng = np.random.default_rng(2)
    for _ in range(100):
        th = rng.uniform(0.0, math.pi / 2, 4)
        # a few ulp of a ~1 cm offset
        assert cog_offset_scalar(th, k) == pytest.approx(cog_offset_m(th, airframe), abs=1e-15)


def _hovering_sim(airframe, formation: str = "X") -> Simulator:
    sim = Simulator(airframe, SimulatorConfig(initial_position_ned_m=(0.0, 0.0, -5.0)), np.random.default_rng(0),
                    formation)
    sim.on_ground = False
    return sim


def test_imu_reads_the_gc_during_a_formation_change(airframe):
    # GIVEN the vehicle in the air (no ground contact at 5 m) with hover thrust, a roll and yaw
    # torque, commanded X → T at once: the servos swing 90° in ~0.2 s, the CoG moves 7.2 mm
    # and, uncontrolled, the body starts to tumble (ω up to ~4 rad/s): every term is exercised
    sim = _hovering_sim(airframe)
    k = GeometryConstants.from_airframe(airframe)
    weight = airframe.mass_kg * GRAVITY_M_S2
    sim.apply(ActuatorCommand(0, np.array([0.02, 0.0, 0.01]), weight, np.array(formation_angles(airframe, "T")), True))
    dt, tick = sim.dt_s, 0.01
    states, offsets, samples = [], [], {}

    def record() -> None:
        s = sim.state
        r = np.array(rotation_matrix(s[6], s[7], s[8], s[9])).reshape(3, 3)
        states.append(s)
        # the GC relative to the CoG in the world, −R·c(θ), with the exact c of this step's arms
        offsets.append(-r @ np.array(cog_offset_scalar(sim.arm_angles_rad, k)))

    record()
    samples[0] = sim.imu_gc_tuple()
    for i in range(1, 401):
        sim.step()
        record()
        if i % 10 == 0:
            samples[i] = sim.imu_gc_tuple()   # WHEN the IMU is read once per 10 ms tick
    zero = (0.0, 0.0, 0.0)
    peak = 0.0
    for j in range(20, 401, 10):
        s0, s1 = states[j - 10], states[j]
        # the IMU's lever-arm part: its sample minus the CoG's interval mean (the same mean with c = 0)
        cog_part, _ = _interval_mean_imu(s0, zero, zero, s1, zero, zero, tick)
        lever = np.array(samples[j][1]) - np.array(cog_part)
        # THEN it is the mean acceleration of the GC about the CoG by an independent route: the
        # world offset's velocity (backward differences, as the IMU's ċ) at both ends of the
        # tick, differenced, rotated into the body at mid-interval
        q = np.array(s0[6:10]) + np.array(s1[6:10])
        r = np.array(rotation_matrix(*(q / np.linalg.norm(q)))).reshape(3, 3)
        reference = r.T @ (((offsets[j] - offsets[j - 1]) - (offsets[j - 10] - offsets[j - 11])) / (dt * tick))
        # The IMU forms the terms from the ends' ω, c and ċ, the reference rotates the whole
        # offset: they differ at second order in ωT (ωT = 0.04 here): measured ≤ 1.3 % of the
        # term + 0.2 mm/s², so 2 % + 1e-3 m/s²
        assert np.max(np.abs(lever - reference)) <= 0.02 * np.max(np.abs(lever)) + 1e-3, (j, lever, reference)
        peak = max(peak, float(np.max(np.abs(lever))))
    # AND the term is large here (servo start and stop: c̈ ~ 2 m/s²), not a check of a zero,
    # and at the end still carries the centripetal ω×(ω×c) of the tumbling T
    assert peak > 1.0, peak
    assert float(np.max(np.abs(lever))) > 0.05


def test_imu_at_rest_on_the_ground_reads_minus_g(airframe):
    sim = Simulator(airframe, SimulatorConfig(), np.random.default_rng(0), "X")
    sim.apply(ActuatorCommand(0, np.zeros(3), 0.0, np.array(formation_angles(airframe, "T")), True))
    for _ in range(50):
        sim.step()   # the arms swing on the ground: the ground holds the GC, the CoG moves
    _, acc, gyro, _, _ = sim.imu_gc_tuple()
    assert acc == pytest.approx((0.0, 0.0, -GRAVITY_M_S2), abs=1e-12) and gyro == (0.0, 0.0, 0.0)
