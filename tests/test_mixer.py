"""Mixer: exact inside the bounds, PX4-style priorities under saturation, measured angles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog  # osqp's dependency; an independent LP for the priority checks

from foldquad_core.airframe import formation_angles
from foldquad_core.geometry import allocation_matrix, hover_thrusts_n
from foldquad_core.messages import ActuatorCommand
from foldquad_core.mixer import mix

FORMATIONS = ("X", "H", "Y", "T")
# Rounding tolerance: wrench components of order 1..25 through a 4×4 solve and back.
EXACT = 1e-12
# Roll/pitch scale and thrust interval of the saturated path come from a 40-step bisection
# (2^-40 ≈ 1e-12 in scale) and an LP solved to ~1e-10: compare at 1e-8.
BISECT = 1e-8


def _mix(airframe, th, wrench, f_min=None, f_max=None):
    m = allocation_matrix(th, airframe)
    f_min = airframe.motor_thrust_min_n if f_min is None else f_min
    f_max = airframe.motor_thrust_max_n if f_max is None else f_max
    return mix(np.asarray(wrench, float), np.linalg.inv(m), m, f_min, f_max), m


def _x_arms(airframe):
    l, w, a = airframe.body_half_length_m, airframe.body_half_width_m, airframe.arm_length_m
    return l + a / math.sqrt(2.0), w + a / math.sqrt(2.0)


# -- inside the bounds: exact ------------------------------------------------------------
@pytest.mark.parametrize("name", FORMATIONS)
def test_inside_the_bounds_the_mix_is_exact(airframe, name):
    th = formation_angles(airframe, name)
    rng = np.random.default_rng(10)
    hover = airframe.hover_thrust_n
    n_checked = 0
    for _ in range(300):
        w = np.array([hover * rng.uniform(0.7, 1.3), *rng.normal(0.0, [0.05, 0.05, 0.01])])
        res, m = _mix(airframe, th, w)
        f_exact = np.linalg.solve(m, w)
        if np.any(f_exact < 0) or np.any(f_exact > airframe.motor_thrust_max_n):
            continue
        n_checked += 1
        np.testing.assert_allclose(m @ res.thrust_n, w, rtol=0, atol=EXACT)
        np.testing.assert_array_equal(res.unallocated, 0.0)
        assert not res.saturated
    assert n_checked > 200  # most of these small wrenches fit


def test_hover_wrench_gives_the_hover_thrusts(airframe):
    th = formation_angles(airframe, "T")
    res, _ = _mix(airframe, th, [airframe.hover_thrust_n, 0, 0, 0])
    np.testing.assert_allclose(res.thrust_n, hover_thrusts_n(th, airframe), atol=EXACT)


# -- saturation, by hand (X: motors at (±lx, ±ly), κ yaw arm) ---------------------------
def test_high_thrust_with_roll_keeps_roll_and_cuts_thrust(airframe):
    # GIVEN X, 23 N collective and +0.3 N·m roll: motors 3,4 need 23/4 + 0.3/(4·ly) > 6 N
    lx, ly = _x_arms(airframe)
    tx = 0.3
    res, m = _mix(airframe, formation_angles(airframe, "X"), [23.0, tx, 0.0, 0.0])
    achieved = m @ res.thrust_n
    # THEN roll and (zero) pitch/yaw are kept exactly and the collective drops until motors 3,4
    # touch f_max: T = 4·(f_max − τx/(4·ly))
    expected_t = 4.0 * (airframe.motor_thrust_max_n - tx / (4.0 * ly))
    np.testing.assert_allclose(achieved, [expected_t, tx, 0.0, 0.0], atol=EXACT)
    np.testing.assert_allclose(res.thrust_n[[2, 3]], airframe.motor_thrust_max_n, atol=EXACT)
    np.testing.assert_allclose(res.unallocated, [23.0 - expected_t, 0, 0, 0], atol=EXACT)
    assert res.saturated


def test_yaw_is_reduced_after_roll_and_thrust(airframe):
    # GIVEN X at hover thrust, a large roll that still fits, and a yaw that pushes motor 1 below 0
    _, ly = _x_arms(airframe)
    kappa = airframe.yaw_moment_coefficient_m
    hover = airframe.hover_thrust_n
    tx, tz = 1.8, 0.05
    res, m = _mix(airframe, formation_angles(airframe, "X"), [hover, tx, 0.0, tz])
    achieved = m @ res.thrust_n
    # THEN thrust and roll are kept, pitch stays 0, and yaw is scaled down until motor 1
    # (hover/4 − τx/(4·ly) before yaw, yaw sign −1) reaches 0: τz = 4·κ·f1_base
    f1_base = hover / 4.0 - tx / (4.0 * ly)
    assert 0.0 < f1_base < tz / (4.0 * kappa)  # the case really saturates through yaw only
    np.testing.assert_allclose(achieved, [hover, tx, 0.0, 4.0 * kappa * f1_base], atol=EXACT)
    assert res.thrust_n[0] == pytest.approx(0.0, abs=EXACT)
    np.testing.assert_allclose(res.unallocated, [0, 0, 0, tz - 4.0 * kappa * f1_base], atol=EXACT)


def test_roll_that_fits_no_collective_is_scaled_with_its_direction_kept(airframe):
    # GIVEN X and τ = (3, 1) N·m: more than any collective leaves room for (motors span only 0..6 N)
    th = formation_angles(airframe, "X")
    w = np.array([airframe.hover_thrust_n, 3.0, 1.0, 0.02])
    res, m = _mix(airframe, th, w)
    achieved = m @ res.thrust_n
    # THEN roll/pitch keep their direction, scaled by the largest feasible factor (an LP gives it)
    k = achieved[1] / w[1]
    assert 0.0 < k < 1.0
    assert achieved[2] == pytest.approx(k * w[2], abs=BISECT)
    a = np.linalg.inv(m)
    b = a[:, 1:3] @ w[1:3]
    lp = linprog(c=[0.0, -1.0], A_ub=np.vstack([np.c_[a[:, 0], b], -np.c_[a[:, 0], b]]),
                 b_ub=np.r_[np.full(4, airframe.motor_thrust_max_n), np.zeros(4)],
                 bounds=[(None, None), (0.0, 1.0)], method="highs")
    assert lp.status == 0
    assert k == pytest.approx(lp.x[1], abs=BISECT)
    # no room is left for yaw at the extreme roll/pitch
    assert achieved[3] == pytest.approx(0.0, abs=BISECT)
    assert res.thrust_n.min() == pytest.approx(0.0, abs=BISECT)
    assert res.thrust_n.max() == pytest.approx(airframe.motor_thrust_max_n, abs=BISECT)


def test_pure_roll_limit_by_hand(airframe):
    # X, pure roll: f_high − f_low = τx/(2·ly) ≤ f_max, so τx,max = 2·ly·f_max, reached at T = 2·f_max
    _, ly = _x_arms(airframe)
    res, m = _mix(airframe, formation_angles(airframe, "X"), [airframe.hover_thrust_n, 5.0, 0.0, 0.0])
    achieved = m @ res.thrust_n
    f_max = airframe.motor_thrust_max_n
    np.testing.assert_allclose(achieved, [2.0 * f_max, 2.0 * ly * f_max, 0.0, 0.0], atol=BISECT)


# -- properties over many wrenches and arm angles ----------------------------------------
def _thrust_interval_lp(a_t: np.ndarray, u: np.ndarray, f_min: float, f_max: float):
    """Collective range [lo, hi] with f_min ≤ T·a_t + u ≤ f_max, or None (independent LP)."""
    a_ub = np.r_[a_t, -a_t][:, None]
    b_ub = np.r_[f_max - u, u - f_min]
    lo = linprog([1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)], method="highs")
    if lo.status != 0:
        return None
    hi = linprog([-1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)], method="highs")
    return lo.x[0], hi.x[0]


@pytest.mark.parametrize("f_min", [0.0, 0.4])
def test_priorities_hold_for_random_wrenches_and_angles(airframe, f_min):
    rng = np.random.default_rng(11)
    f_max = airframe.motor_thrust_max_n
    counts = {"exact": 0, "rp_kept": 0, "rp_scaled": 0, "yaw_cut": 0}
    for i in range(400):
        th = rng.uniform(0.0, math.pi / 2, 4) if i % 2 else formation_angles(airframe, FORMATIONS[i % 8 // 2])
        w = np.array([rng.uniform(0.0, 26.0), *rng.normal(0.0, [0.8, 0.8, 0.1])])
        res, m = _mix(airframe, th, w, f_min, f_max)
        f = res.thrust_n
        achieved = m @ f
        # always: inside the bounds, finite, and the report is exactly setpoint − M·f
        assert np.all(np.isfinite(f)) and np.all(f >= f_min) and np.all(f <= f_max)
        np.testing.assert_allclose(res.unallocated, w - achieved, rtol=0, atol=EXACT)
        a_inv = np.linalg.inv(m)
        f_exact = a_inv @ w
        if np.all(f_exact >= f_min) and np.all(f_exact <= f_max):
            counts["exact"] += 1
            np.testing.assert_allclose(achieved, w, atol=EXACT)
            continue
        interval = _thrust_interval_lp(a_inv[:, 0], a_inv[:, 1:3] @ w[1:3], f_min, f_max)
        if interval is not None:
            # roll/pitch fit with some collective: kept in full, collective as close as possible
            counts["rp_kept"] += 1
            np.testing.assert_allclose(achieved[1:3], w[1:3], atol=1e-9)
            assert achieved[0] == pytest.approx(min(max(w[0], interval[0]), interval[1]), abs=1e-8)
        else:
            # no collective fits: roll/pitch scaled with the direction kept
            counts["rp_scaled"] += 1
            k = float(achieved[1:3] @ w[1:3] / (w[1:3] @ w[1:3]))
            assert 0.0 <= k < 1.0
            np.testing.assert_allclose(achieved[1:3], k * w[1:3], atol=BISECT)
        # yaw: same sign, not larger, and if cut then a motor sits at the bound it pushes against
        assert achieved[3] * w[3] >= -1e-12 and abs(achieved[3]) <= abs(w[3]) + 1e-12
        if abs(achieved[3]) < abs(w[3]) - 1e-9:
            counts["yaw_cut"] += 1
            u_y = a_inv[:, 3] * w[3]
            blocked = ((u_y > 1e-12) & (f >= f_max - 1e-9)) | ((u_y < -1e-12) & (f <= f_min + 1e-9))
            assert blocked.any()
    # the sample exercises every branch
    assert min(counts.values()) >= 20, counts


# -- measured angles -----------------------------------------------------------------------
def test_mixer_uses_the_passed_allocation(airframe):
    # GIVEN arms measured half-way between H and T (not a formation)
    th_meas = np.radians([0.0, 45.0, 45.0, 0.0])
    w = np.array([airframe.hover_thrust_n, 0.02, -0.01, 0.003])
    res, m = _mix(airframe, th_meas, w)
    # THEN the wrench is exact for the measured geometry, not for either formation
    np.testing.assert_allclose(m @ res.thrust_n, w, atol=EXACT)
    for name in ("H", "T"):
        m_f = allocation_matrix(formation_angles(airframe, name), airframe)
        assert np.max(np.abs(m_f @ res.thrust_n - w)) > 1e-3


def test_simulator_mixes_with_the_measured_angles_during_a_transition(airframe, make_sim):
    # GIVEN a hovering plant commanded from H to T
    sim = make_sim("H", initial_position_ned_m=(0.0, 0.0, -2.0))
    tgt = formation_angles(airframe, "T")
    sim.apply(ActuatorCommand(0, np.array([0.01, -0.02, 0.001]), airframe.hover_thrust_n, tgt, True))
    moved = 0
    for step in range(300):
        before = list(sim.arm_angles_rad)
        sim.step()
        if sim.arm_angles_rad != before:
            moved += 1
        # THEN each step's motor command is exactly the mix for the measured angles of the
        # latest geometry refresh ...
        ga = np.asarray(sim._geometry_angles)
        m = allocation_matrix(ga, airframe)
        expected = mix(sim.wrench_setpoint, np.linalg.inv(m), m, airframe.motor_thrust_min_n,
                       airframe.motor_thrust_max_n).thrust_n
        np.testing.assert_allclose(sim.last_mix.thrust_n, expected, atol=1e-12)
        # ... which is refreshed once an arm moved more than 0.5 mrad, so it lags the servos
        # by less than that, and the mix for the instantaneous angles differs by < 2 mN
        assert np.max(np.abs(np.asarray(sim.arm_angles_rad) - ga)) <= 5e-4
        m_now = allocation_matrix(np.asarray(sim.arm_angles_rad), airframe)
        now = mix(sim.wrench_setpoint, np.linalg.inv(m_now), m_now, airframe.motor_thrust_min_n,
                  airframe.motor_thrust_max_n).thrust_n
        np.testing.assert_allclose(sim.last_mix.thrust_n, now, atol=2e-3)
    assert moved > 200  # the servos really moved during the check


def test_simulator_remixes_on_every_new_setpoint(airframe, make_sim):
    # Regression: the mix cache was keyed by id(); a freed array's id is reused, so two
    # apply() calls between steps (or an in-place edit) used to leave a stale mix.
    sim = make_sim("X", initial_position_ned_m=(0.0, 0.0, -2.0))
    th = formation_angles(airframe, "X")
    for i in range(50):
        sim.apply(ActuatorCommand(0, np.array([0.01 * (i % 7), 0.0, 0.0]), 9.0, th, True))
        sim.apply(ActuatorCommand(0, np.array([0.0, 0.002 * (i % 5), 0.0]), 9.5, th, True))
        sim.step()
        np.testing.assert_allclose(sim.allocation @ sim.last_mix.thrust_n, sim.wrench_setpoint, atol=EXACT)
    sim.wrench_setpoint[1] = 0.05
    sim.step()
    np.testing.assert_allclose(sim.allocation @ sim.last_mix.thrust_n, sim.wrench_setpoint, atol=EXACT)
