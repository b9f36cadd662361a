"""First-order low-pass and filtered derivative, as the PID loops use them (pure + tiny state).

PX4 filters the D terms with a second-order Butterworth (``IMU_DGYRO_CUTOFF``) and the velocity
derivative with a first-order low-pass (``MPC_VELD_LP``); here both are first-order (one pole at
the cutoff, exact zero-order-hold discretisation), which keeps the hand-derived step responses of
the tests exact. A cutoff of 0 turns the filter off (PX4's convention). Three axes as plain
floats: numpy's per-call cost on 3-vectors is most of a PID tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Blend factor of a first-order low-pass: y ← y + α(x − y), α = 1 − exp(−2π f_c dt); 1 when off."""
    if cutoff_hz <= 0.0:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


class LowPass:
    """First-order low-pass of a 3-vector; the first sample initialises it (no start-up transient)."""

    def __init__(self, cutoff_hz: float, dt_s: float) -> None:
        self.alpha = lowpass_alpha(cutoff_hz, dt_s)
        self.value: list[float] | None = None

    def reset(self) -> None:
        self.value = None

    def update3(self, x0: float, x1: float, x2: float) -> list[float]:
        v = self.value
        if v is None or not (math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])):
            self.value = [x0, x1, x2]
        else:
            a = self.alpha
            self.value = [v[0] + a * (x0 - v[0]), v[1] + a * (x1 - v[1]), v[2] + a * (x2 - v[2])]
        return self.value

    def update(self, x: Sequence[float]) -> np.ndarray:
        return np.array(self.update3(float(x[0]), float(x[1]), float(x[2])))


class FilteredDerivative:
    """d/dt of a measured 3-vector by backward difference, low-passed; zero on the first sample."""

    def __init__(self, cutoff_hz: float, dt_s: float) -> None:
        self.dt_s = dt_s
        self._lp = LowPass(cutoff_hz, dt_s)
        self._last: tuple[float, float, float] | None = None

    def reset(self) -> None:
        self._last = None
        self._lp.reset()

    def update3(self, x0: float, x1: float, x2: float) -> list[float]:
        last = self._last
        self._last = (x0, x1, x2)
        if last is None:
            raw = (0.0, 0.0, 0.0)
        else:
            inv = 1.0 / self.dt_s
            raw = ((x0 - last[0]) * inv, (x1 - last[1]) * inv, (x2 - last[2]) * inv)
        if self._lp.value is None:
            self._lp.value = list(raw)
            return self._lp.value
        return self._lp.update3(*raw)

    def update(self, x: Sequence[float]) -> np.ndarray:
        return np.array(self.update3(float(x[0]), float(x[1]), float(x[2])))


__all__ = ["FilteredDerivative", "LowPass", "lowpass_alpha"]
