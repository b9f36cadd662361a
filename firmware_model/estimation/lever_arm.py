"""The lever arm of the moving CoG: what an accelerometer away from the CoG adds.

The plant integrates the CoG, which moves in the body as the arms fold (c(θ) from
:func:`foldquad_core.geometry.cog_offset_m`, relative to the geometric centre). An IMU
at ``r_imu`` (body FRD, from the GC) sits at r = c(θ) − r_imu *behind* the CoG, so

    p_imu = p_CoG − R r,
    f_imu = f_CoG − (α × r + ω × (ω × r) + 2 ω × ṙ + r̈)          (body FRD)

with ω, α the body rates and angular acceleration and ṙ, r̈ the CoG's motion in the body
while the arms move. The EKF integrates the CoG and so adds the bracket back to the
measured specific force (:func:`cog_specific_force`); :class:`CogLeverArm` holds the
finite differences of r and ω between ticks.
"""

from __future__ import annotations

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import cog_offset_m
from firmware_model.estimation.quaternion import cross

#: Arm-angle change (rad) below which c(θ) is not recomputed (1 µrad moves the CoG < 0.02 µm).
_ANGLE_EPS_RAD = 1e-6


def cog_specific_force(f_imu: np.ndarray, omega: np.ndarray, alpha: np.ndarray, r: np.ndarray,
                       r_dot: np.ndarray, r_ddot: np.ndarray) -> np.ndarray:
    """Specific force at the CoG from the one measured at the IMU (pure; all body FRD, SI)."""
    return (f_imu + cross(alpha, r) + cross(omega, cross(omega, r))
            + 2.0 * cross(omega, r_dot) + r_ddot)


class CogModel:
    """c(θ) as c0 + Σᵢ (aᵢ sin θᵢ + bᵢ cos θᵢ): the form of :func:`cog_offset_m` (each arm's mass
    and motor move along the arm's direction (±sin θ, ±cos θ, 0)), its coefficients fitted once
    to :func:`cog_offset_m` itself (exact up to rounding; ``tests/test_estimation_ekf.py``
    compares). The reference costs ~50 µs a call on 4-element arrays; this ~3 µs.
    """

    def __init__(self, airframe: Airframe) -> None:
        rng = np.random.default_rng(0)          # fixed sample points: a fit, not noise
        thetas = rng.uniform(0.0, 0.5 * np.pi, (24, 4))
        rows = np.hstack([np.ones((24, 1)), np.sin(thetas), np.cos(thetas)])
        target = np.array([cog_offset_m(t, airframe) for t in thetas])
        coef, *_ = np.linalg.lstsq(rows, target, rcond=None)
        self.coef = coef                        # shape (9, 3)

    def offset_m(self, arm_angles_rad: np.ndarray) -> np.ndarray:
        """c(θ) from the GC, body FRD, m."""
        t = np.asarray(arm_angles_rad, dtype=float)
        return self.coef[0] + np.sin(t) @ self.coef[1:5] + np.cos(t) @ self.coef[5:9]


def cog_specific_force_f(f_imu, omega, alpha, r, r_dot, r_ddot) -> tuple:
    """:func:`cog_specific_force` on 3-tuples of floats (the EKF's per-tick path; same terms)."""
    f0, f1, f2 = f_imu
    w0, w1, w2 = omega
    a0, a1, a2 = alpha
    r0, r1, r2 = r
    d0, d1, d2 = r_dot
    e0, e1, e2 = r_ddot
    u0, u1, u2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0          # ω × r
    return (f0 + (a1 * r2 - a2 * r1) + (w1 * u2 - w2 * u1) + 2.0 * (w1 * d2 - w2 * d1) + e0,
            f1 + (a2 * r0 - a0 * r2) + (w2 * u0 - w0 * u2) + 2.0 * (w2 * d0 - w0 * d2) + e1,
            f2 + (a0 * r1 - a1 * r0) + (w0 * u1 - w1 * u0) + 2.0 * (w0 * d1 - w1 * d0) + e2)


_ZERO3 = (0.0, 0.0, 0.0)


class CogLeverArm:
    """r = c(θ) − r_imu and its finite-difference rates, updated once per IMU sample.

    The vectors (``cog_m``, ``r``, ``r_dot``, ``r_ddot``, ``alpha``) are 3-tuples of floats:
    the EKF reads them every tick and a 3-element ndarray costs more to build than its sums.

    Parameters
    ----------
    airframe : Airframe
        The controller's (nominal) airframe.
    imu_position_m : sequence of 3 float
        IMU position from the GC, body FRD, m.
    """

    def __init__(self, airframe: Airframe, imu_position_m) -> None:
        self.airframe = airframe
        self.model = CogModel(airframe)
        self.imu_position_m = np.asarray(imu_position_m, dtype=float)
        self._imu = tuple(float(x) for x in self.imu_position_m)
        self._theta: tuple | None = None
        self.cog_m = _ZERO3               # c(θ), from the GC
        self.r = tuple(-x for x in self._imu)   # CoG relative to the IMU
        self.r_dot = _ZERO3
        self.r_ddot = _ZERO3
        self._omega_prev: tuple | None = None
        self.alpha = _ZERO3
        self.moving = False
        self._still_at_cog = False

    def _cog_of(self, theta: tuple) -> tuple:
        c = self.model.offset_m(np.array(theta)).tolist()
        return (c[0], c[1], c[2])

    def update(self, arm_angles_rad, omega, dt_s: float) -> None:
        """Advance to this sample's arm angles (4 floats) and body rates (3 floats)."""
        if type(arm_angles_rad) is tuple:
            theta = arm_angles_rad
        else:
            theta = tuple(np.asarray(arm_angles_rad, dtype=float).tolist())
        if self._theta is None:
            self._theta = theta
            self.cog_m = self._cog_of(theta)
            self.r = tuple(c - i for c, i in zip(self.cog_m, self._imu))
        elif dt_s > 0.0:
            old = self._theta
            if theta != old and max(abs(a - b) for a, b in zip(theta, old)) > _ANGLE_EPS_RAD:
                cog = self._cog_of(theta)
                r_new = tuple(c - i for c, i in zip(cog, self._imu))
                r_dot = tuple((a - b) / dt_s for a, b in zip(r_new, self.r))
                self.r_ddot = tuple((a - b) / dt_s for a, b in zip(r_dot, self.r_dot))
                self.r_dot = r_dot
                self.r = r_new
                self.cog_m = cog
                self._theta = theta
                self.moving = True
            elif self.moving:
                # the arms stopped: the rate falls to zero over this step
                self.r_ddot = tuple(-x / dt_s for x in self.r_dot)
                self.r_dot = _ZERO3
                self.moving = False
            else:
                self.r_ddot = _ZERO3
        w0, w1, w2 = omega
        prev = self._omega_prev
        if prev is not None and dt_s > 0.0:
            self.alpha = ((w0 - prev[0]) / dt_s, (w1 - prev[1]) / dt_s, (w2 - prev[2]) / dt_s)
        self._omega_prev = (float(w0), float(w1), float(w2))
        self._still_at_cog = not (any(self.r) or any(self.r_ddot) or any(self.r_dot))

    def correct(self, f_imu, omega):
        """The CoG's specific force for this sample (see the module docstring), 3 floats."""
        if self._still_at_cog and not self.moving:
            return f_imu                # IMU at the CoG, arms still: nothing to add
        return cog_specific_force_f(f_imu, omega, self.alpha, self.r, self.r_dot, self.r_ddot)


__all__ = ["CogLeverArm", "CogModel", "cog_specific_force", "cog_specific_force_f"]
