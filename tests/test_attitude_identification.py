"""First-order (tau, K, delay) identification from recorded step responses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.control.attitude_identification import fit_first_order_step, simulate_first_order


def euler_record(t, command_fn, tau, gain, delay, dt=1e-4):
    """An independent simulator (explicit Euler at 0.1 ms) of the delayed first order."""
    tf = np.arange(0.0, t[-1] + dt, dt)
    y = np.zeros_like(tf)
    for i in range(1, tf.size):
        y[i] = y[i - 1] + dt * (gain * command_fn(tf[i - 1] - delay) - y[i - 1]) / tau
    return np.interp(t, tf, y)


T = np.arange(0.0, 3.0, 0.01)       # 100 Hz, the attitude-loop rate
STEP = lambda s: 0.2 if s >= 0.5 else 0.0  # noqa: E731  0.2 rad step at 0.5 s
U = np.array([STEP(x) for x in T])


def test_simulate_matches_closed_form_step():
    y = simulate_first_order(T, U, 0.2, 0.9, 0.05, 0.01)
    s = T - 0.5 - 0.05
    expected = 0.01 + np.where(s > 0, 0.9 * 0.2 * (1 - np.exp(-s / 0.2)), 0.0)
    np.testing.assert_allclose(y, expected, atol=1e-15)


def test_exact_data_recovers_parameters():
    # GIVEN noise-free data from the exact model with a fractional-sample delay (23 ms)
    y = simulate_first_order(T, U, 0.24, 0.86, 0.023, 0.0)
    fit = fit_first_order_step(T, U, y)
    # THEN the search resolves it to well below 0.1 % (grid refined ~1e-4 of a cell)
    assert fit.time_constant_s == pytest.approx(0.24, rel=1e-3)
    assert fit.gain == pytest.approx(0.86, rel=1e-4)
    assert fit.delay_s == pytest.approx(0.023, abs=2e-4)
    assert fit.r_squared > 1 - 1e-8


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_delayed_step_from_independent_simulator(seed):
    # GIVEN tau 0.22 s, K 0.87, 30 ms delay simulated by explicit Euler, plus 2 mrad noise
    rng = np.random.default_rng(seed)
    y = euler_record(T, STEP, 0.22, 0.87, 0.03) + rng.normal(0.0, 0.002, T.size)
    fit = fit_first_order_step(T, U, y)
    # THEN (spread over 20 seeds measured as 1.7 ms on tau, 0.0017 on K, 1.3 ms on the
    # delay; tolerances are ~4 sigma plus the 2e-4 relative Euler error)
    assert fit.time_constant_s == pytest.approx(0.22, abs=0.008)
    assert fit.gain == pytest.approx(0.87, abs=0.008)
    assert fit.delay_s == pytest.approx(0.03, abs=0.006)
    assert fit.rms_residual == pytest.approx(0.002, rel=0.2)     # residual is the noise


def test_offset_and_nonzero_initial_command_and_doublet():
    # GIVEN a doublet around a 0.05 rad trim, a 0.01 rad sensor bias, 3 ms of noise
    def cmd(s):
        return 0.05 + (0.15 if 0.4 <= s < 1.4 else 0.0) - (0.1 if 1.4 <= s < 2.2 else 0.0)

    u = np.array([cmd(x) for x in T])
    rng = np.random.default_rng(5)
    y = 0.9 * 0.05 + 0.01 + euler_record(T, lambda s: cmd(s) - 0.05, 0.3, 0.9, 0.0) \
        + rng.normal(0, 0.003, T.size)
    fit = fit_first_order_step(T, u, y, estimate_delay=False)
    assert fit.delay_s == 0.0
    assert fit.time_constant_s == pytest.approx(0.3, abs=0.01)
    assert fit.gain == pytest.approx(0.9, abs=0.01)
    assert fit.offset == pytest.approx(0.01, abs=0.002)


def test_non_uniform_sampling():
    # GIVEN jittered sample times (controller ticks are not perfectly regular)
    rng = np.random.default_rng(9)
    t = np.cumsum(rng.uniform(0.005, 0.015, 300))
    u = np.where(t >= 0.6, -0.15, 0.0)
    y = simulate_first_order(t, u, 0.18, 0.95, 0.012) + rng.normal(0, 0.001, t.size)
    fit = fit_first_order_step(t, u, y)
    assert fit.time_constant_s == pytest.approx(0.18, abs=0.006)
    assert fit.gain == pytest.approx(0.95, abs=0.01)
    assert fit.delay_s == pytest.approx(0.012, abs=0.005)


def test_second_order_response_gets_first_order_approximation_with_quality():
    # A closed attitude loop is not first order: the fit still returns a sensible tau and
    # says (via R^2 < 1 and a residual above the noise) that the model is approximate.
    wn, zeta = 10.0, 0.7
    dt = 1e-4
    tf = np.arange(0.0, 3.0, dt)
    y = np.zeros_like(tf)
    yd = 0.0
    for i in range(1, tf.size):
        u = 0.2 if tf[i - 1] >= 0.5 else 0.0
        ydd = wn ** 2 * (u - y[i - 1]) - 2 * zeta * wn * yd
        yd += dt * ydd
        y[i] = y[i - 1] + dt * yd
    ys = np.interp(T, tf, y)
    fit = fit_first_order_step(T, U, ys)
    assert fit.gain == pytest.approx(1.0, abs=0.02)
    # rise behaviour of a zeta 0.7, wn 10 loop ~ a 0.1 s lag plus a short delay
    assert 0.05 < fit.time_constant_s < 0.2 and fit.delay_s > 0.0
    assert fit.rms_residual > 1e-4


@pytest.mark.parametrize("args,msg", [
    ((T, np.zeros_like(T), T), "never changes"),
    ((T, U, T[:-1]), "equal length"),
    ((T[::-1], U, U), "strictly increasing"),
    ((T[:5], U[:5], U[:5]), "at least 10"),
    ((T, U, np.where(T > 1, math.nan, 0.0)), "finite"),
])
def test_bad_records_are_rejected(args, msg):
    with pytest.raises(ValueError, match=msg):
        fit_first_order_step(*args)
