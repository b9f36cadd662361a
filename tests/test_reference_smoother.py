"""Second-order reference prefilter (firmware_model/control/reference_smoother.py)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_model.control.reference_smoother import ReferenceSmoother

TS = 0.1
N = 20


def raw_window(t0: float, accel: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """A reference that starts accelerating along x at t = 1 s (trapezoid start)."""
    t = t0 + TS * np.arange(N + 1)
    tt = np.clip(t - 1.0, 0.0, None)
    p = np.zeros((N + 1, 3))
    v = np.zeros((N + 1, 3))
    p[:, 0] = 0.5 * accel * tt ** 2
    v[:, 0] = accel * tt
    return p, v


def test_off_passes_the_window_through():
    f = ReferenceSmoother(0.0, TS)
    p, v = raw_window(0.0)
    fp, fv = f.filter(p, v)
    assert fp is p and fv is v


def test_constant_reference_is_unchanged():
    # GIVEN a hold at (1, 2, -3): the filter starts on it and must stay on it (1e-12: rounding)
    f = ReferenceSmoother(0.5, TS)
    p = np.tile([1.0, 2.0, -3.0], (N + 1, 1))
    for _ in range(30):
        fp, fv = f.filter(p, np.zeros_like(p))
    np.testing.assert_allclose(fp, p, atol=1e-12)
    np.testing.assert_allclose(fv, 0.0, atol=1e-12)


def test_acceleration_step_becomes_continuous_and_window_is_consistent():
    f = ReferenceSmoother(0.5, TS)
    windows = []
    for k in range(60):
        p, v = raw_window(k * TS)
        windows.append(f.filter(p, v))
    # THEN the filtered velocity's change per 0.1 s never exceeds the raw one's (0.025 m/s),
    # and its second difference (the acceleration change) is well below the raw step
    v0 = np.array([w[1][0, 0] for w in windows])
    dv = np.diff(v0)
    assert dv.max() <= 0.25 * TS + 1e-12
    assert np.abs(np.diff(dv)).max() < 0.5 * 0.25 * TS
    # AND each window's preview equals what the next updates return (causal, consistent)
    for k in range(len(windows) - 1):
        np.testing.assert_allclose(windows[k][0][1], windows[k + 1][0][0], atol=1e-12)


def test_constant_velocity_is_followed_with_the_documented_lag():
    f = ReferenceSmoother(0.5, TS)
    for k in range(200):
        t = k * TS + TS * np.arange(N + 1)
        p = np.zeros((N + 1, 3))
        p[:, 1] = 0.5 * t
        v = np.zeros((N + 1, 3))
        v[:, 1] = 0.5
        fp, fv = f.filter(p, v)
    # after 20 s the velocity matches (1e-6 m/s) and the position lags by v * 2/omega = 0.5 m
    assert fv[0, 1] == pytest.approx(0.5, abs=1e-6)
    assert p[0, 1] - fp[0, 1] == pytest.approx(0.5 * f.lag_s, abs=1e-4)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="time_constant_s"):
        ReferenceSmoother(-1.0, TS)
    with pytest.raises(ValueError, match="sample_time_s"):
        ReferenceSmoother(0.5, 0.0)


def _loop_reference(sm: ReferenceSmoother, state, raw_p):
    """The filter as the plain recursion over the window (the definition the matrices encode)."""
    p, v = state
    a, b0, b1 = sm._a, sm._b0, sm._b1
    out_p, out_v = np.empty_like(raw_p), np.empty_like(raw_p)
    for k in range(raw_p.shape[0]):
        out_p[k], out_v[k] = p, v
        if k < raw_p.shape[0] - 1:
            r0, dr = raw_p[k], raw_p[k + 1] - raw_p[k]
            p, v = (a[0, 0] * p + a[0, 1] * v + b0[0] * r0 + b1[0] * dr,
                    a[1, 0] * p + a[1, 1] * v + b0[1] * r0 + b1[1] * dr)
    return out_p, out_v


def test_window_products_equal_the_recursion_over_many_steps():
    # the cached-matrix form must be the recursion itself: 1e-12 m (summation order only),
    # checked on 30 consecutive updates of random windows, state carried between them
    sm = ReferenceSmoother(0.5, 0.1)
    rng = np.random.default_rng(11)
    state = None
    for _ in range(30):
        raw = np.cumsum(rng.normal(0.0, 0.05, (21, 3)), axis=0)
        vel = rng.normal(0.0, 0.5, (21, 3))
        if state is None:
            state = (raw[0].copy(), vel[0].copy())
        ref_p, ref_v = _loop_reference(sm, state, raw)
        got_p, got_v = sm.filter(raw, vel)
        assert np.allclose(got_p, ref_p, rtol=0.0, atol=1e-12)
        assert np.allclose(got_v, ref_v, rtol=0.0, atol=1e-12)
        state = (ref_p[1].copy(), ref_v[1].copy())
