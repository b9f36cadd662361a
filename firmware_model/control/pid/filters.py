"""First-order low-pass and filtered derivative, as the PID loops use them (pure + tiny state).

PX4 filters the D terms with a second-order Butterworth (``IMU_DGYRO_CUTOFF``) and the velocity
derivative with a first-order low-pass (``MPC_VELD_LP``); here both are first-order (one pole at
the cutoff, exact zero-order-hold discretisation), which keeps the hand-derived step responses of
the tests exact. A cutoff of 0 turns the filter off (PX4's convention).
"""

from __future__ import annotations

import math

import numpy as np


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Blend factor of a first-order low-pass: y ← y + α(x − y), α = 1 − exp(−2π f_c dt); 1 when off."""
    if cutoff_hz <= 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


class LowPass:
    """First-order low-pass of a vector; the first sample initialises it (no start-up transient)."""

    def __init__(self, cutoff_hz: float, dt_s: float, size: int = 3) -> None:
        self.alpha = lowpass_alpha(cutoff_hz, dt_s)
        self.size = size
        self.value: np.ndarray | None = None

    def reset(self) -> None:
        self.value = None

    def update(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self.value is None or not np.all(np.isfinite(self.value)):
            self.value = x.copy()
        else:
            self.value = self.value + self.alpha * (x - self.value)
        return self.value


class FilteredDerivative:
    """d/dt of a measured vector by backward difference, low-passed; zero on the first sample."""

    def __init__(self, cutoff_hz: float, dt_s: float, size: int = 3) -> None:
        self.dt_s = dt_s
        self._lp = LowPass(cutoff_hz, dt_s, size)
        self._last: np.ndarray | None = None
        self.size = size

    def reset(self) -> None:
        self._last = None
        self._lp.reset()

    def update(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        raw = np.zeros(self.size) if self._last is None else (x - self._last) / self.dt_s
        self._last = x.copy()
        if self._lp.value is None:
            self._lp.value = raw.copy()
            return self._lp.value
        return self._lp.update(raw)


__all__ = ["FilteredDerivative", "LowPass", "lowpass_alpha"]
