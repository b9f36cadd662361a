"""Second-order prefilter of the position reference (continuous acceleration for the MPC).

The waypoint reference generator produces trapezoidal speed profiles: the reference
acceleration steps at every segment start and end. The position MPC previews that step
and answers it with a roll/pitch command step (measured: ~3° at the square's segment
starts), which the attitude MPC can only follow with torque pulses near its limits. This
filter passes the reference through a critically damped second-order system

    p̈_f = ω²·(p_raw − p_f) − 2ω·ṗ_f,

run causally at the position MPC's step: each update returns the filtered window (the
filter run forward from its current state over the raw window), then advances its state
by one step. A constant raw reference is reached with zero error; a constant-velocity one
is followed with the same velocity and a time lag of 2/ω (``lag_s``). Measured on the
square (4 m, 0.5 m/s): with 1/ω = 0.5 s the roll-torque peak fell from 0.085 to 0.010 N·m
and the pitch-torque peak from 0.079 to 0.047 N·m, the path error stayed at 4.5 cm.
"""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.finite import all_finite
from firmware_model.control.matrix_functions import expm   # built once per smoother (numpy; no scipy in the process)


class ReferenceSmoother:
    """Critically damped second-order prefilter on a reference window.

    Parameters
    ----------
    time_constant_s : float
        1/ω, s (0 disables the filter: windows pass through unchanged).
    sample_time_s : float
        Spacing of the window samples (the position MPC's step), s.
    """

    def __init__(self, time_constant_s: float, sample_time_s: float) -> None:
        if not (math.isfinite(time_constant_s) and time_constant_s >= 0.0):
            raise ValueError(f"time_constant_s must be finite and >= 0, got {time_constant_s!r}")
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise ValueError(f"sample_time_s must be > 0, got {sample_time_s!r}")
        self.time_constant_s = float(time_constant_s)
        self.sample_time_s = float(sample_time_s)
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self._gain_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if time_constant_s > 0.0:
            # Exact discretisation of x' = [[0,1],[-w²,-2w]] x + [0, w²] r with r linear
            # between samples (first-order hold: the raw window is a sampled smooth path, and a
            # zero-order hold would add a half-step lag and a velocity ripple), by the
            # exponential of the augmented system [x; r; r'].
            w = 1.0 / time_constant_s
            h = sample_time_s
            aug = np.zeros((4, 4))
            aug[0, 1] = 1.0
            aug[1, 0], aug[1, 1], aug[1, 2] = -w * w, -2.0 * w, w * w
            aug[2, 3] = 1.0
            e = expm(aug * h)
            self._a = e[:2, :2]
            self._b0 = e[:2, 2]              # gain on r_k
            self._b1 = e[:2, 3] / h          # gain on (r_{k+1} - r_k)

    @property
    def lag_s(self) -> float:
        """Time lag of the filtered reference behind a constant-velocity raw reference, s."""
        return 2.0 * self.time_constant_s

    def reset(self) -> None:
        self._state = None

    def filter(self, positions: np.ndarray, velocities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filtered copies of a raw window (shapes (N+1, 3)); advances the state one step."""
        if self.time_constant_s <= 0.0:
            return positions, velocities
        raw_p = np.asarray(positions, dtype=float)
        if not all_finite(raw_p):
            return positions, velocities
        if self._state is None:
            self._state = (raw_p[0].copy(), np.asarray(velocities, dtype=float)[0].copy())
        p, v = self._state
        n = raw_p.shape[0]
        gp, gv = self._gains(n)
        stacked = np.vstack((p, v, raw_p))                # (n + 2, 3): [p0; v0; r_0..r_{n-1}]
        out_p = gp @ stacked
        out_v = gv @ stacked
        self._state = (out_p[1].copy(), out_v[1].copy()) if n > 1 else (p, v)
        return out_p, out_v

    def _gains(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Matrices (n, n + 2) mapping [p0; v0; r_0..r_{n-1}] to the filtered window.

        The recursion x_{k+1} = A x_k + b0 r_k + b1 (r_{k+1} − r_k) is linear and the same on
        each axis, so the window is one product per output; the matrices are the recursion
        run once on unit inputs, cached per window length (the horizon is fixed). Same
        arithmetic as the loop up to the summation order (tests/test_reference_smoother.py).
        """
        cached = self._gain_cache.get(n)
        if cached is not None:
            return cached
        a, b0, b1 = self._a, self._b0, self._b1
        gp = np.zeros((n, n + 2))
        gv = np.zeros((n, n + 2))
        for col in range(n + 2):
            u = np.zeros(n + 2)
            u[col] = 1.0
            p, v = u[0], u[1]
            raw = u[2:]
            for k in range(n):
                gp[k, col], gv[k, col] = p, v
                if k < n - 1:
                    r0, dr = raw[k], raw[k + 1] - raw[k]
                    p, v = (a[0, 0] * p + a[0, 1] * v + b0[0] * r0 + b1[0] * dr,
                            a[1, 0] * p + a[1, 1] * v + b0[1] * r0 + b1[1] * dr)
        self._gain_cache[n] = (gp, gv)
        return gp, gv
