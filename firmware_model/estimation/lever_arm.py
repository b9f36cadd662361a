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


class CogLeverArm:
    """r = c(θ) − r_imu and its finite-difference rates, updated once per IMU sample.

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
        self._theta: np.ndarray | None = None
        self.cog_m = np.zeros(3)          # c(θ), from the GC
        self.r = -self.imu_position_m     # CoG relative to the IMU
        self.r_dot = np.zeros(3)
        self.r_ddot = np.zeros(3)
        self._omega_prev: np.ndarray | None = None
        self.alpha = np.zeros(3)
        self.moving = False
        self._still_at_cog = False

    def update(self, arm_angles_rad: np.ndarray, omega: np.ndarray, dt_s: float) -> None:
        """Advance to this sample's arm angles and rates."""
        theta = np.asarray(arm_angles_rad, dtype=float)
        if self._theta is None:
            self._theta = theta.copy()
            self.cog_m = self.model.offset_m(theta)
            self.r = self.cog_m - self.imu_position_m
        elif dt_s > 0.0:
            if np.max(np.abs(theta - self._theta)) > _ANGLE_EPS_RAD:
                cog = self.model.offset_m(theta)
                r_new = cog - self.imu_position_m
                r_dot = (r_new - self.r) / dt_s
                self.r_ddot = (r_dot - self.r_dot) / dt_s
                self.r_dot = r_dot
                self.r = r_new
                self.cog_m = cog
                self._theta = theta.copy()
                self.moving = True
            elif self.moving:
                # the arms stopped: the rate falls to zero over this step
                self.r_ddot = -self.r_dot / dt_s
                self.r_dot = np.zeros(3)
                self.moving = False
            else:
                self.r_ddot = np.zeros(3)
        if self._omega_prev is not None and dt_s > 0.0:
            self.alpha = (omega - self._omega_prev) / dt_s
        self._omega_prev = np.array(omega, dtype=float)
        self._still_at_cog = not (self.r.any() or self.r_ddot.any() or self.r_dot.any())

    def correct(self, f_imu: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """The CoG's specific force for this sample (see the module docstring)."""
        if self._still_at_cog and not self.moving:
            return f_imu                # IMU at the CoG, arms still: nothing to add
        return cog_specific_force(f_imu, omega, self.alpha, self.r, self.r_dot, self.r_ddot)


__all__ = ["CogLeverArm", "CogModel", "cog_specific_force"]
