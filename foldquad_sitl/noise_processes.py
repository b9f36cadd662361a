"""The error processes of the simulated sensors: white noise from a noise density, and
first-order Gauss–Markov drifts (bias instability, GNSS and barometer drift).

Pure functions; the generators are the callers'. :class:`DrawBlock` hands a model its per-sample
draws from a block drawn ahead (the same numbers in the same order as one call per sample).

* White noise of density N (unit/√Hz) sampled at f Hz (each sample the average over its
  1/f interval, as a sensor's digital low-pass and the driver's averaging give) has
  σ = N·√f per sample; its Allan deviation is N/√T.
* A first-order Gauss–Markov process b with stationary σ and correlation time τ, stepped
  by Δ: b ← φ b + σ √(1 − φ²) w, φ = e^(−Δ/τ), w ~ N(0, 1). Started from N(0, σ²) it is
  stationary from the first sample. Its Allan deviation rises as a random walk, peaks
  at ≈ 0.62 σ near T ≈ 1.9 τ and falls as 1/√T: a data sheet's *bias instability* (the
  flat floor of the Allan deviation) is matched by σ = B / :data:`GM_ALLAN_PEAK`.
"""

from __future__ import annotations

import math


def white_sigma(density_per_sqrt_hz: float, rate_hz: float) -> float:
    """σ per sample of white noise of the given density sampled at ``rate_hz`` (N·√f)."""
    return density_per_sqrt_hz * math.sqrt(rate_hz)


def gauss_markov_coefficients(step_s: float, sigma: float, correlation_time_s: float) -> tuple[float, float]:
    """(φ, σ_w) of b ← φ b + σ_w w for a step of ``step_s`` (stationary σ kept exactly)."""
    phi = math.exp(-step_s / correlation_time_s)
    return phi, sigma * math.sqrt(1.0 - phi * phi)


def gauss_markov_allan_variance(averaging_time_s: float, sigma: float, correlation_time_s: float) -> float:
    """Allan variance of a stationary first-order Gauss–Markov process at averaging time T.

    σ_A²(T) = (σ²τ²/T²)·(2T/τ − 3 + 4e^(−T/τ) − e^(−2T/τ)) for the autocorrelation
    σ² e^(−|t|/τ): half the mean square difference of adjacent T-averages, E[ȳ²] − E[ȳ₀ȳ₁]
    with E[ȳ²] = (2σ²τ²/T²)(T/τ − 1 + e^(−T/τ)) and E[ȳ₀ȳ₁] = (σ²τ²/T²)(1 − e^(−T/τ))².
    """
    x = averaging_time_s / correlation_time_s
    return sigma * sigma / (x * x) * (2.0 * x - 3.0 + 4.0 * math.exp(-x) - math.exp(-2.0 * x))


def _allan_peak() -> float:
    # max over T of σ_A(T)/σ for σ = τ = 1: a 1-D golden-section search on x = T/τ in [0.5, 10]
    f = lambda x: -math.sqrt(gauss_markov_allan_variance(x, 1.0, 1.0))  # noqa: E731
    lo, hi = 0.5, 10.0
    g = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(200):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(a) < f(b):
            hi = b
        else:
            lo = a
    return -f(0.5 * (lo + hi))


#: Peak of a Gauss–Markov process's Allan deviation over its σ (≈ 0.62, at T ≈ 1.89 τ).
GM_ALLAN_PEAK = _allan_peak()


def gauss_markov_sigma_for_instability(bias_instability: float) -> float:
    """Stationary σ of the Gauss–Markov bias whose Allan-deviation peak is ``bias_instability``."""
    return bias_instability / GM_ALLAN_PEAK


class DrawBlock:
    """A generator's draws ``size`` at a time, taken from blocks of ``size × samples`` drawn ahead.

    ``take()`` returns the list ``rng.standard_normal(size).tolist()`` (``kind="normal"``) or
    ``rng.random(size).tolist()`` (``kind="uniform"``) would: numpy's Generator fills an array
    element by element from its bit generator, so a block of n·size values is the next n
    samples' draws in order (tests/test_sensor_models.py checks it). One numpy call per block
    instead of per sample: that call's fixed cost (~1–3 µs) dominated a per-tick draw of a few
    values. The generator must not be drawn from elsewhere while a block is in use.
    """

    def __init__(self, rng, size: int, kind: str = "normal", samples: int = 64) -> None:
        if size < 1 or samples < 1:
            raise ValueError(f"size and samples must be >= 1, got {size}, {samples}")
        if kind not in ("normal", "uniform"):
            raise ValueError(f"kind must be 'normal' or 'uniform', got {kind!r}")
        self._draw = rng.standard_normal if kind == "normal" else rng.random
        self._size = size
        self._block = size * samples
        self._buf: list[float] = []
        self._i = 0

    def take(self) -> list[float]:
        """The next sample's ``size`` draws."""
        i = self._i
        if i >= len(self._buf):
            self._buf = self._draw(self._block).tolist()
            i = 0
        self._i = j = i + self._size
        return self._buf[i:j]


__all__ = ["DrawBlock", "GM_ALLAN_PEAK", "gauss_markov_allan_variance", "gauss_markov_coefficients",
           "gauss_markov_sigma_for_instability", "white_sigma"]
