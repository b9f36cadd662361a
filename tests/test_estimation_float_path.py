"""The EKF's per-tick path on Python floats (issue 17's cost) against the array formulas it replaced.

The EKF keeps 3-vectors and quaternions as tuples of floats (``*_f`` helpers, the lever arm's
``cog_specific_force_f``) and builds F's changing blocks on floats. Each is compared here with
the ndarray version of the same formula on random inputs; the tolerances are a few ulps of the
values (the operations are the same, only numpy's dot may sum in another order). The written-out
1-, 2- and 3-axis updates (barometer, GPS horizontal position, the 3-axis sensors) are compared
with the general vector update they replaced, which stays in the filter as their reference: the
same floats to the last bit, fused and gated out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.messages import ImuSample
from firmware_model.estimation.ekf import ErrorStateEkf
from firmware_model.estimation.lever_arm import cog_specific_force, cog_specific_force_f
from firmware_model.estimation.params import load_ekf_params
from firmware_model.estimation.quaternion import (conjugate, conjugate_f, exp_rotvec, exp_rotvec_f, log_quaternion,
                                                  log_quaternion_f, multiply, multiply_f, normalized_f, rotated_by_f,
                                                  rotation, rotation_f, skew)

RNG = np.random.default_rng(2026)


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q)


@pytest.mark.parametrize("k", range(20))
def test_float_quaternion_helpers_equal_the_array_ones(k):
    a, b = _unit(RNG.standard_normal(4)), _unit(RNG.standard_normal(4))
    v = RNG.standard_normal(3) * (1e-10 if k == 0 else 0.5)      # k = 0: the small-angle branch
    # same formulas in the same order: equal to the last bit except numpy's own rounding (1e-15)
    assert np.allclose(rotation_f(a), rotation(a).ravel(), rtol=0, atol=1e-15)
    assert np.allclose(multiply_f(tuple(a), tuple(b)), multiply(a, b), rtol=0, atol=1e-15)
    assert np.allclose(exp_rotvec_f(*v), exp_rotvec(v), rtol=0, atol=1e-15)
    assert np.allclose(log_quaternion_f(tuple(a)), log_quaternion(a), rtol=0, atol=1e-15)
    assert np.allclose(conjugate_f(tuple(a)), conjugate(a), rtol=0, atol=0)
    assert np.allclose(normalized_f(tuple(3.0 * a)), a, rtol=0, atol=1e-15)
    # the injection's one-call composition: the same operations in the same order, the same floats
    assert rotated_by_f(tuple(a), *v) == normalized_f(multiply_f(tuple(a), exp_rotvec_f(*v)))


@pytest.mark.parametrize("k", range(10))
def test_float_lever_arm_term_equals_the_array_one(k):
    f, w, al = RNG.standard_normal(3) * 9.0, RNG.standard_normal(3), RNG.standard_normal(3) * 10.0
    r, rd, rdd = RNG.standard_normal(3) * 0.01, RNG.standard_normal(3) * 0.05, RNG.standard_normal(3) * 0.5
    ref = cog_specific_force(f, w, al, r, rd, rdd)
    got = cog_specific_force_f(tuple(f), tuple(w), tuple(al), tuple(r), tuple(rd), tuple(rdd))
    # the same terms summed in the same order: identical floats
    assert np.array_equal(np.array(got), ref)


def test_covariance_prediction_equals_the_dense_reference():
    """P ← F P Fᵀ + Q with F built on floats against F built from rotation()/skew() as before."""
    af, params = load_airframe(), load_ekf_params()
    ekf = ErrorStateEkf(params, af, aiding=("mocap",), initial_position_ned_m=(0.0, 0.0, -2.0))
    A = RNG.standard_normal((15, 15)) * 0.01
    ekf.P[:] = A @ A.T + np.eye(15) * 1e-4
    ekf.q = _unit(np.array((0.9, 0.1, -0.2, 0.3)))
    ekf.bg, ekf.ba = (0.01, -0.02, 0.005), (0.1, 0.05, -0.2)
    ekf.time_us = 1_000_000
    P0, q0, bg, ba = ekf.P.copy(), ekf.q, ekf.bg, ekf.ba
    dt = 0.01
    gyro, f_cog = np.array((0.3, -0.2, 0.1)), np.array((0.4, -0.3, -9.7))
    ekf._ekf_predict((1_010_000, dt, tuple(gyro), tuple(f_cog), (0.0, 0.0, 0.0), False))
    # the reference: the dense F of the array code
    w, a = gyro - bg, f_cog - ba
    R, dq = rotation(q0), exp_rotvec(w * dt)
    F = np.eye(15)
    F[0:3, 3:6] = np.eye(3) * dt
    F[3:6, 6:9] = -(R @ skew(a)) * dt
    F[3:6, 12:15] = -R * dt
    F[6:9, 6:9] = rotation(dq).T
    F[6:9, 9:12] = -np.eye(3) * dt
    qd = np.r_[np.zeros(3), np.full(3, (params.accel_noise_m_s2 * dt) ** 2), np.full(3, (params.gyro_noise_rad_s * dt) ** 2),
               np.full(3, (params.gyro_bias_noise_rad_s2 * dt) ** 2), np.full(3, (params.accel_bias_noise_m_s3 * dt) ** 2)]
    P_ref = F @ P0 @ F.T + np.diag(qd)
    # same products: within rounding of entries ~1e-3 (1e-15 relative)
    assert np.max(np.abs(ekf.P - P_ref)) < 1e-15 * np.max(np.abs(P_ref)) * 15
    q_ref = multiply(q0, dq)
    assert np.allclose(ekf.q, q_ref / np.linalg.norm(q_ref), rtol=0, atol=1e-15)


def test_bad_arm_angles_and_imu_shapes_are_held_not_crashed():
    """A wrong-shaped or NaN input at the boundary: refused or held, never a NaN estimate."""
    af, params = load_airframe(), load_ekf_params()
    ekf = ErrorStateEkf(params, af, aiding=("mocap",), initial_position_ned_m=(0.0, 0.0, -2.0))
    g = np.zeros(3)
    f = np.array((0.0, 0.0, -9.81))
    ekf.predict(ImuSample(10_000, f, g, 1013.25, 0.0), np.full(4, math.pi / 4))
    ekf.predict(ImuSample(20_000, f, g, 1013.25, 0.0), (0.1, 0.2))              # 2 arm angles: the last held
    ekf.predict(ImuSample(30_000, f[:2], g, 1013.25, 0.0), np.full(4, math.nan))  # 2-axis accel: refused
    assert ekf.health["accel"].refused == 1 and ekf.stats["imu_held"] == 1
    assert ekf.update_mocap(30_000, (0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) is False     # 2-axis position: refused
    assert ekf.health["mocap"].refused == 1
    est = ekf.estimate()
    assert np.all(np.isfinite(est.position_ned_m)) and np.all(np.isfinite(est.quaternion_wxyz))


def _two_filters():
    """Two filters in the same random state (P positive definite, a tilted attitude, biases)."""
    af, params = load_airframe(), load_ekf_params()
    out = []
    A = RNG.standard_normal((15, 15)) * 0.01
    P = A @ A.T + np.eye(15) * 1e-4
    q = _unit(RNG.standard_normal(4))
    for _ in range(2):
        ekf = ErrorStateEkf(params, af, aiding=("gps", "baro", "mag"), initial_position_ned_m=(1.0, -2.0, -3.0))
        ekf.P[:] = P
        ekf.q, ekf.bg, ekf.ba = q, (0.01, -0.02, 0.005), (0.1, 0.05, -0.2)
        out.append(ekf)
    return out


def _state(ekf):
    return (ekf.P.copy(), ekf._p, ekf._v, ekf._q, ekf._bg, ekf._ba, ekf._nis_acc, ekf._nis_dof)


def _assert_same(a, b):
    sa, sb = _state(a), _state(b)
    assert np.array_equal(sa[0], sb[0])
    assert sa[1:] == sb[1:]


@pytest.mark.parametrize("k", range(8))
def test_scalar_update_gives_the_general_paths_floats(k):
    """The barometer's 1-axis path (_fuse_scalar: P −= (hP/S) ⊗ hP, the sign of h carried by δx)
    against the general vector update (_fuse with m = 1) on −hP: the same products, so the same
    floats to the last bit (each entry of K, δx and Kᵀ h P is one product either way)."""
    a, b = _two_filters()
    h = np.zeros((1, 15))
    h[0, 2] = 1.0
    h[0, 6:9] = RNG.standard_normal(3) * 0.05                # a lever arm's R[c]x row
    hp = np.dot(h, a.P)
    s = float(np.dot(hp, h.T)[0, 0])
    y = float(RNG.standard_normal()) * (0.05 if k < 6 else 5.0)   # k >= 6: far beyond the gate
    got = a._fuse_scalar(y, hp, s, 0.01, 5.0, True)
    ref = b._fuse((y,), -hp, [[s]], 0.01, 5.0)
    assert got == ref
    _assert_same(a, b)


@pytest.mark.parametrize("k", range(8))
def test_two_axis_update_gives_the_general_paths_floats(k):
    """GPS's horizontal position (_fuse2, written out) against the general path (_fuse, m = 2):
    the same operations in the same order, equal to the last bit."""
    a, b = _two_filters()
    h = np.zeros((2, 15))
    h[:, 0:2] = np.eye(2)
    h[:, 6:9] = RNG.standard_normal((2, 3)) * 0.05
    HP = np.dot(h, a.P)
    S = np.dot(HP, h.T)
    y = tuple((RNG.standard_normal(2) * (0.02 if k < 6 else 3.0)).tolist())
    got = a._fuse2(y, HP, S, 0.0025, 5.0)
    ref = b._fuse(y, HP, S.tolist(), 0.0025, 5.0)
    assert got == ref
    _assert_same(a, b)


@pytest.mark.parametrize("k", range(8))
def test_three_axis_update_gives_the_general_paths_floats(k):
    """The 3-axis update into the kept buffers (_fuse3) against the general path (_fuse with S as
    lists: _ratio_of, _inv_sym, one product of the stacked [S⁻¹; (S⁻¹ y)ᵀ]): equal to the last bit."""
    a, b = _two_filters()
    HP = a.P[6:9].copy()
    S = a.P[6:9, 6:9].copy()
    y = tuple((RNG.standard_normal(3) * (0.002 if k < 6 else 1.0)).tolist())
    got = a._fuse3(y, HP, S, 1e-6, 5.0)
    ref = b._fuse(y, HP, S.tolist(), 1e-6, 5.0)
    assert got == ref
    _assert_same(a, b)


def test_gyro_check_bias_sd_as_numpy_reduction():
    """The gyro check's gyro-bias spread on floats (_max_nan) is np.max's, NaN included wherever it sits
    (Python's max alone would drop a NaN that is not first)."""
    from firmware_model.estimation.ekf import _max_nan
    for v in ((1e-6, 3e-6, 2e-6), (math.nan, 1.0, 2.0), (1.0, math.nan, 2.0), (1.0, 2.0, math.nan), (4.0, 4.0, 4.0)):
        ref = float(np.max(np.array(v)))
        got = _max_nan(*v)
        assert (math.isnan(ref) and math.isnan(got)) or got == ref
