"""Geometry: motor positions, CoG, allocation matrix, hover thrusts and inertia vs hand derivations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import (
    YAW_SIGNS,
    allocation_matrix,
    arm_directions,
    arm_pivots_m,
    cog_offset_m,
    hover_thrusts_n,
    inertia_blended_kgm2,
    inertia_geometry_kgm2,
    motor_positions_gc_m,
    motor_positions_m,
)

FORMATIONS = ("X", "H", "Y", "T")
# Rounding tolerance for quantities of order 0.1..1 built from a handful of flops.
EXACT = 1e-12


def _random_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.0, math.pi / 2, size=(n, 4))


# -- allocation matrix, by hand ---------------------------------------------------------
def test_x_allocation_matrix_by_hand(airframe):
    # GIVEN the X formation: every arm at 45°, CoG at the GC, so motor i sits at
    # (±(l + a/√2), ±(w + a/√2)) with signs 1 (+,+), 2 (−,+), 3 (−,−), 4 (+,−) in FRD.
    l, w, a = airframe.body_half_length_m, airframe.body_half_width_m, airframe.arm_length_m
    k = airframe.yaw_moment_coefficient_m
    lx, ly = l + a / math.sqrt(2.0), w + a / math.sqrt(2.0)
    x = np.array([lx, -lx, -lx, lx])
    y = np.array([ly, ly, -ly, -ly])
    # thrust along −z: τ = r × (0, 0, −f) = (−y·f, x·f, 0); yaw reaction (−κ, κ, −κ, κ)
    expected = np.array([[1.0, 1.0, 1.0, 1.0], -y, x, [-k, k, -k, k]])
    # WHEN the allocation matrix is built THEN it equals the hand derivation to rounding
    m = allocation_matrix(formation_angles(airframe, "X"), airframe)
    np.testing.assert_allclose(m, expected, rtol=0, atol=EXACT)


def test_h_and_t_motor_positions_by_hand(airframe):
    l, w, a = airframe.body_half_length_m, airframe.body_half_width_m, airframe.arm_length_m
    # H: all arms sideways (θ = 0) → motors at (±l, ±(w + a))
    h = motor_positions_gc_m(formation_angles(airframe, "H"), airframe)
    np.testing.assert_allclose(h[:, :2], [[l, w + a], [-l, w + a], [-l, -(w + a)], [l, -(w + a)]],
                               atol=EXACT)
    # T: front arms sideways, rear arms along the body (θ2 = θ3 = 90°) → rear motors at (−(l + a), ±w)
    t = motor_positions_gc_m(formation_angles(airframe, "T"), airframe)
    np.testing.assert_allclose(t[:, :2], [[l, w + a], [-(l + a), w], [-(l + a), -w], [l, -(w + a)]],
                               atol=EXACT)
    np.testing.assert_allclose(t[:, 2], airframe.motor_height_m, atol=0)


def test_t_cog_by_hand(airframe):
    # GIVEN T: the two rear arms point backwards. Along x: front arm mid-points and motors at +l,
    # rear arm mid-points at −(l + a/2), rear motors at −(l + a); body at the GC.
    l, a = airframe.body_half_length_m, airframe.arm_length_m
    ma, mm = airframe.mass_arm_kg, airframe.mass_motor_kg
    moment_x = ma * (2 * l - 2 * (l + a / 2)) + mm * (2 * l - 2 * (l + a))
    expected = np.array([moment_x / airframe.mass_kg, 0.0, 0.0])
    np.testing.assert_allclose(cog_offset_m(formation_angles(airframe, "T"), airframe), expected,
                               atol=1e-15)


@pytest.mark.parametrize("name", ["X", "H"])
def test_symmetric_formations_keep_the_cog_at_the_gc(airframe, name):
    c = cog_offset_m(formation_angles(airframe, name), airframe)
    assert np.linalg.norm(c) < 1e-12


@pytest.mark.parametrize("name,sign", [("Y", +1.0), ("T", -1.0)])
def test_y_and_t_move_the_cog_along_body_x_only(airframe, name, sign):
    c = cog_offset_m(formation_angles(airframe, name), airframe)
    assert abs(c[1]) < 1e-12 and abs(c[2]) < 1e-12
    # Y forward (+x), T backward (−x); millimetres, not rounding noise
    assert sign * c[0] > 1e-3


def test_cog_is_the_mass_weighted_centre(airframe):
    # For any arm angles the first mass moment about the returned CoG vanishes.
    rng = np.random.default_rng(1)
    for th in _random_angles(rng, 20):
        c = cog_offset_m(th, airframe)
        mid = arm_pivots_m(airframe) + 0.5 * airframe.arm_length_m * arm_directions(th)
        moment = (airframe.mass_body_kg * (0.0 - c) + airframe.mass_arm_kg * (mid - c).sum(axis=0)
                  + airframe.mass_motor_kg * (motor_positions_gc_m(th, airframe) - c).sum(axis=0))
        np.testing.assert_allclose(moment, 0.0, atol=1e-16)  # kg·m, rounding of ~0.1 kg·m terms


def test_allocation_equals_the_cross_product_wrench_for_any_angles(airframe):
    # Independent of the row formulas: T = Σf, τ = Σ rᵢ × (0, 0, −fᵢ) + yaw reactions.
    rng = np.random.default_rng(2)
    for th in _random_angles(rng, 50):
        f = rng.uniform(0.0, airframe.motor_thrust_max_n, 4)
        r = motor_positions_m(th, airframe)
        tau = sum(np.cross(r[i], [0.0, 0.0, -f[i]]) for i in range(4))
        tau[2] += airframe.yaw_moment_coefficient_m * float(YAW_SIGNS @ f)
        np.testing.assert_allclose(allocation_matrix(th, airframe) @ f, [f.sum(), *tau], atol=EXACT)


def test_allocation_is_well_conditioned_over_the_servo_range(airframe):
    # The mixer inverts M(θ) at every servo angle; a singular M would be a geometry bug.
    rng = np.random.default_rng(3)
    conds = [np.linalg.cond(allocation_matrix(th, airframe)) for th in _random_angles(rng, 200)]
    assert max(conds) < 1e3


# -- hover -----------------------------------------------------------------------------
def test_t_hover_thrusts_match_the_paper(airframe):
    f = hover_thrusts_n(formation_angles(airframe, "T"), airframe)
    # paper: motors 1,4 ≈ 3.5 N, 2,3 ≈ 1.4 N (±0.15 N: the paper quotes one decimal)
    assert f[0] == pytest.approx(3.5, abs=0.15) and f[3] == pytest.approx(3.5, abs=0.15)
    assert f[1] == pytest.approx(1.4, abs=0.15) and f[2] == pytest.approx(1.4, abs=0.15)
    assert f.sum() == pytest.approx(airframe.mass_kg * GRAVITY_M_S2, rel=1e-9)


@pytest.mark.parametrize("name", FORMATIONS)
def test_hover_thrusts_give_weight_and_no_torque(airframe, name):
    th = formation_angles(airframe, name)
    f = hover_thrusts_n(th, airframe)
    assert np.all(f > 0) and np.all(f < airframe.motor_thrust_max_n)
    np.testing.assert_allclose(allocation_matrix(th, airframe) @ f, [airframe.hover_thrust_n, 0, 0, 0],
                               atol=EXACT)
    if name in ("X", "H"):
        # CoG at the GC: the four motors share the weight equally
        np.testing.assert_allclose(f, airframe.hover_thrust_n / 4, rtol=1e-12)


# -- inertia -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", FORMATIONS)
def test_geometry_inertia_within_2_percent_of_the_cad_table(airframe, name):
    f = airframe.formation(name)
    inertia = inertia_geometry_kgm2(np.asarray(f.arm_angles_rad), airframe)
    rel = np.diag(inertia) / np.asarray(f.inertia_table_kgm2) - 1.0
    assert np.all(np.abs(rel) < 0.02), rel
    # left/right symmetric formations with motors in the body plane: no products of inertia
    np.testing.assert_allclose(inertia - np.diag(np.diag(inertia)), 0.0, atol=1e-15)


def test_geometry_inertia_equals_a_brute_force_point_cloud(airframe):
    # GIVEN an arbitrary (asymmetric) arm set and the arms cut into n point masses each
    # (midpoint rule: the rod's own inertia is reproduced up to a relative O(1/n²) error)
    th = np.radians([10.0, 80.0, 35.0, 60.0])
    n = 400
    c = cog_offset_m(th, airframe)
    piv, d = arm_pivots_m(airframe), arm_directions(th)
    s = (np.arange(n) + 0.5) / n * airframe.arm_length_m
    pts = [np.zeros((1, 3)) - c]
    masses = [np.array([airframe.mass_body_kg])]
    for i in range(4):
        pts.append(piv[i] + s[:, None] * d[i] - c)
        masses.append(np.full(n, airframe.mass_arm_kg / n))
    pts.append(motor_positions_gc_m(th, airframe) - c)
    masses.append(np.full(4, airframe.mass_motor_kg))
    r, m = np.vstack(pts), np.concatenate(masses)
    brute = np.diag(airframe.body_inertia_kgm2) + (
        np.sum(m * np.sum(r * r, axis=1)) * np.eye(3) - (r * m[:, None]).T @ r)
    model = inertia_geometry_kgm2(th, airframe)
    # THEN they agree to the discretisation error (rod term m·a²/12 ≈ 4e-5, 1/n² ≈ 6e-6 of it)
    np.testing.assert_allclose(model, brute, rtol=0, atol=1e-9)
    assert abs(model[0, 1]) > 1e-6  # the asymmetric case really has products of inertia


@pytest.mark.parametrize("name", FORMATIONS)
def test_blended_inertia_is_the_table_at_each_formation(airframe, name):
    f = airframe.formation(name)
    inertia = inertia_blended_kgm2(np.asarray(f.arm_angles_rad), airframe)
    # the table reproduced to rounding (geom + (table − geom): a couple of ulps)
    np.testing.assert_allclose(np.diag(inertia), f.inertia_table_kgm2, rtol=1e-14, atol=0)
    geom = inertia_geometry_kgm2(np.asarray(f.arm_angles_rad), airframe)
    np.testing.assert_array_equal(inertia - np.diag(np.diag(inertia)), geom - np.diag(np.diag(geom)))


def _max_jump_over_mean_jump(fn, airframe, base_deg, arms) -> float:
    """Sweep ``arms`` 0→90° in 0.1° steps (others at ``base_deg``): max ‖ΔI‖_F over mean ‖ΔI‖_F."""
    inertias = []
    for a in np.radians(np.arange(0, 901) / 10.0):
        th = np.radians(np.asarray(base_deg, dtype=float))
        th[list(arms)] = a
        inertias.append(fn(th, airframe))
    jumps = np.linalg.norm(np.diff(np.asarray(inertias), axis=0), axis=(1, 2))
    assert jumps.sum() > 1e-3  # the sweep really changes the inertia (kg·m², ~25 % of Izz)
    return float(jumps.max() / jumps.mean())


def _nearest_formation_inertia(th: np.ndarray, airframe) -> np.ndarray:
    """A deliberately discontinuous plant inertia: the residual of the nearest formation only."""
    best = min(airframe.formations, key=lambda f: float(np.sum((th - np.asarray(f.arm_angles_rad)) ** 2)))
    ang = np.asarray(best.arm_angles_rad)
    residual = np.asarray(best.inertia_table_kgm2) - np.diag(inertia_geometry_kgm2(ang, airframe))
    return inertia_geometry_kgm2(th, airframe) + np.diag(residual)


# Bound: for a continuous, piecewise-smooth I(θ) each 0.1° step changes I by ≈ |dI/dθ|·0.1°,
# so the largest step is the mean step times max|dI/dθ| / mean|dI/dθ| — 1.07..1.17 for these
# sweeps (the geometric model alone: 1.07..1.16). A jump where the correction switches between
# formations adds a step of the size of a table residual (~1 % of I, 2e-5..5e-5 kg·m², i.e.
# 6..22 mean steps). Two mean steps separates the two cases with margin on both sides.
JUMP_BOUND = 2.0
SWEEPS = [((0, 0, 0, 0), (0,)), ((0, 0, 0, 0), (1,)), ((0, 0, 0, 0), (2,)), ((0, 0, 0, 0), (3,)),
          ((45, 45, 45, 45), (0,)), ((45, 45, 45, 45), (2,)), ((0, 0, 0, 0), (0, 1, 2, 3))]


@pytest.mark.parametrize("base_deg,arms", SWEEPS)
def test_blended_inertia_is_continuous_across_a_sweep(airframe, base_deg, arms):
    assert _max_jump_over_mean_jump(inertia_blended_kgm2, airframe, base_deg, arms) < JUMP_BOUND


@pytest.mark.parametrize("base_deg,arms", [((0, 0, 0, 0), (1,)), ((0, 0, 0, 0), (0, 1, 2, 3))])
def test_the_continuity_criterion_rejects_a_nearest_formation_switch(airframe, base_deg, arms):
    # The same criterion fails on the piecewise correction, so the test above can fail.
    assert _max_jump_over_mean_jump(_nearest_formation_inertia, airframe, base_deg, arms) > 2 * JUMP_BOUND


def test_blended_inertia_is_symmetric_positive_definite_and_near_the_geometry(airframe):
    rng = np.random.default_rng(4)
    residuals = np.array([np.asarray(f.inertia_table_kgm2)
                          - np.diag(inertia_geometry_kgm2(np.asarray(f.arm_angles_rad), airframe))
                          for f in airframe.formations])
    assert np.all(np.abs(residuals) < 0.01 * np.asarray([f.inertia_table_kgm2 for f in airframe.formations]))
    for th in _random_angles(rng, 100):
        blend = inertia_blended_kgm2(th, airframe)
        geom = inertia_geometry_kgm2(th, airframe)
        np.testing.assert_array_equal(blend, blend.T)
        eig = np.linalg.eigvalsh(blend)
        assert eig.min() > 1e-4
        # physical: each principal moment below the sum of the other two (triangle inequality)
        assert eig[2] < eig[0] + eig[1]
        # the correction is a convex combination of the table residuals (each < 1 % of its entry):
        # per axis it lies between the smallest and largest residual (1e-18: rounding)
        corr = np.diag(blend - geom)
        assert np.all(corr >= residuals.min(axis=0) - 1e-18) and np.all(corr <= residuals.max(axis=0) + 1e-18)
        np.testing.assert_array_equal(blend - np.diag(np.diag(blend)), geom - np.diag(np.diag(geom)))


def test_geometry_responds_to_the_airframe_parameters(airframe):
    # Heavier motors at the tips raise every moment of inertia in X (a config change, not code).
    th = formation_angles(airframe, "X")
    heavier = dataclasses.replace(airframe, mass_motor_kg=airframe.mass_motor_kg + 0.01,
                                  mass_body_kg=airframe.mass_body_kg - 0.04)
    d = np.diag(inertia_geometry_kgm2(th, heavier) - inertia_geometry_kgm2(th, airframe))
    assert np.all(d > 0)
