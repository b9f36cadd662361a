"""Body rates from the motion capture's attitude stream: the gyro's fallback (issue 17).

When the gyro cannot be trusted, the EKF (:mod:`firmware_model.estimation.ekf`) predicts the
attitude with the rates of :class:`MocapRateFilter` instead. The filter is a multiplicative
steady-state Kalman filter on each body axis, state (attitude, body rate):

* **prediction** over the interval to the next pose with the angular acceleration the
  measured motor thrusts give, α = I⁻¹ (M(θ) f − ω × I ω) (:class:`TorqueModel`: the
  allocation matrix and inertia of the controller's airframe at the measured arm angles), so
  the rate does not lag the torque; what the model leaves out (drag, inertia error, the arms'
  reaction) is white angular-acceleration noise ``accel_noise_rad_s2``;
* **correction** with the body-frame attitude innovation e = Log(q̂⁻¹ ⊗ q_m) of each pose:
  q̂ ← q̂ ⊗ exp(k_θ e), ω̂ ← ω̂ + k_ω e, the gains the Kalman filter's steady state for the
  pose period and the pose's angle noise (``EKF2_EVA_NOISE``) (:func:`steady_state_gains`).

Each pose is stamped with its time of validity (the arrival minus ``EKF2_EV_DELAY``);
:meth:`MocapRateFilter.rate_at` brings the rate to a later time with the same α (the
10 ms between the exposure and the present). Quaternion differences of 100 Hz poses with
0.1° noise would give 0.25 rad/s of rate noise; the filter gives ~0.01 rad/s and no lag
(``tests/test_mocap_rates.py``). Pure floats, no I/O.
"""

from __future__ import annotations

import math

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import GeometryConstants, arms_moved, formation_residuals_kgm2, geometry_snapshot_scalar
from foldquad_core.small_linalg import inverse_3x3
from firmware_model.estimation.quaternion import conjugate_f, exp_rotvec_f, log_quaternion_f, multiply_f, normalized_f

_ZERO3 = (0.0, 0.0, 0.0)


def steady_state_gains(dt_s: float, angle_noise_rad: float, accel_noise_rad_s2: float
                       ) -> tuple[float, float, float, float]:
    """Steady-state Kalman gains of one axis (angle measured, rate driven by white angular
    acceleration) for the period ``dt_s``.

    Returns (k_angle, k_rate in 1/s, posterior angle SD in rad, posterior rate SD in rad/s).
    The discrete Riccati recursion on 2x2 floats, iterated until the gains settle.
    """
    if not (dt_s > 0.0 and angle_noise_rad > 0.0 and accel_noise_rad_s2 > 0.0):
        raise ValueError(f"steady_state_gains: dt {dt_s!r}, angle noise {angle_noise_rad!r} and acceleration "
                         f"noise {accel_noise_rad_s2!r} must all be > 0")
    r = angle_noise_rad ** 2
    q = accel_noise_rad_s2 ** 2
    g0, g1 = 0.5 * dt_s * dt_s, dt_s
    p00, p01, p11 = r, 0.0, (angle_noise_rad / dt_s) ** 2       # after one pose: angle known, rate not
    k0 = k1 = 0.0
    for _ in range(10_000):
        # predict: P ← F P Fᵀ + G q Gᵀ, F = [[1, dt], [0, 1]]
        a00 = p00 + 2.0 * dt_s * p01 + dt_s * dt_s * p11 + g0 * g0 * q
        a01 = p01 + dt_s * p11 + g0 * g1 * q
        a11 = p11 + g1 * g1 * q
        s = a00 + r
        n0, n1 = a00 / s, a01 / s
        p00, p01, p11 = (1.0 - n0) * a00, (1.0 - n0) * a01, a11 - n1 * a01
        if abs(n0 - k0) < 1e-13 and abs(n1 - k1) < 1e-11:
            break
        k0, k1 = n0, n1
    return n0, n1, math.sqrt(p00), math.sqrt(p11)


class TorqueModel:
    """Angular acceleration from the measured motor thrusts and arm angles (body FRD, rad/s²).

    α = I⁻¹ (M(θ) f − ω × I ω), M the allocation matrix's torque rows and I the inertia about
    the CoG of the airframe at θ (:mod:`foldquad_core.geometry`'s scalar snapshot, the same model
    as :func:`~foldquad_core.geometry.allocation_matrix` and
    :func:`~foldquad_core.geometry.inertia_blended_kgm2` to a few ulp), recomputed when θ moves by
    more than 1 mrad (~15 µs of floats then, while the arms move; 1–2 µs otherwise).
    """

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe
        self._constants = GeometryConstants.from_airframe(airframe, formation_residuals_kgm2(airframe))
        self._theta: tuple | None = None
        self._m: tuple = ()
        self._i: tuple = ()
        self._i_inv: tuple = ()

    def _refresh(self, theta: tuple) -> None:
        _, alloc, inertia = geometry_snapshot_scalar(theta, self._constants)
        self._m = alloc[4:16]
        self._i = inertia
        self._i_inv = inverse_3x3(inertia)
        self._theta = theta

    def alpha(self, thrusts_n, theta: tuple, omega: tuple) -> tuple:
        """α for motor thrusts ``thrusts_n`` (4, N), arm angles ``theta`` (4, rad), body rate ``omega``."""
        if arms_moved(theta, self._theta):
            self._refresh(theta)
        f0, f1, f2, f3 = thrusts_n.tolist() if hasattr(thrusts_n, "tolist") else thrusts_n
        m = self._m
        tau = (m[0] * f0 + m[1] * f1 + m[2] * f2 + m[3] * f3, m[4] * f0 + m[5] * f1 + m[6] * f2 + m[7] * f3,
               m[8] * f0 + m[9] * f1 + m[10] * f2 + m[11] * f3)
        i = self._i
        w0, w1, w2 = omega
        h = (i[0] * w0 + i[1] * w1 + i[2] * w2, i[3] * w0 + i[4] * w1 + i[5] * w2, i[6] * w0 + i[7] * w1 + i[8] * w2)
        x = (tau[0] - (w1 * h[2] - w2 * h[1]), tau[1] - (w2 * h[0] - w0 * h[2]), tau[2] - (w0 * h[1] - w1 * h[0]))
        j = self._i_inv
        return (j[0] * x[0] + j[1] * x[1] + j[2] * x[2], j[3] * x[0] + j[4] * x[1] + j[5] * x[2],
                j[6] * x[0] + j[7] * x[1] + j[8] * x[2])


class MocapRateFilter:
    """Attitude and body rate from motion-capture poses (module docstring).

    Parameters
    ----------
    pose_period_s : float
        The poses' nominal period (the gains are the steady state for it).
    angle_noise_rad : float
        Angle noise of a pose per body axis (``EKF2_EVA_NOISE``).
    accel_noise_rad_s2 : float
        White angular acceleration the torque model leaves out (``FQ_GYR_FB_ACC``).
    """

    def __init__(self, pose_period_s: float, angle_noise_rad: float, accel_noise_rad_s2: float) -> None:
        self.k_angle, self.k_rate, self.angle_sd_rad, self.rate_sd_rad_s = steady_state_gains(
            pose_period_s, angle_noise_rad, accel_noise_rad_s2)
        self.accel_noise_rad_s2 = accel_noise_rad_s2
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.omega = _ZERO3
        self.alpha = _ZERO3
        self.time_us: int | None = None
        self.poses = 0

    def reset(self, time_us: int, q) -> None:
        """Start at a pose (rate unknown: 0)."""
        self.q = tuple(q)
        self.omega = _ZERO3
        self.time_us = int(time_us)
        self.poses = 1

    def update(self, time_us: int, q_m, alpha: tuple = _ZERO3) -> tuple:
        """One pose valid at ``time_us``; ``alpha`` the angular acceleration over the interval since the
        previous one. Returns the innovation (rad, body). A pose not newer than the last is ignored."""
        t_prev = self.time_us
        if t_prev is None:
            self.reset(time_us, q_m)
            return _ZERO3
        dt = (time_us - t_prev) * 1e-6
        if dt <= 0.0:
            return _ZERO3
        w0, w1, w2 = self.omega
        a0, a1, a2 = alpha
        h = 0.5 * dt
        q = multiply_f(self.q, exp_rotvec_f((w0 + h * a0) * dt, (w1 + h * a1) * dt, (w2 + h * a2) * dt))
        w0, w1, w2 = w0 + a0 * dt, w1 + a1 * dt, w2 + a2 * dt
        e = log_quaternion_f(multiply_f(conjugate_f(q), q_m))
        ka, kr = self.k_angle, self.k_rate
        self.q = normalized_f(multiply_f(q, exp_rotvec_f(ka * e[0], ka * e[1], ka * e[2])))
        self.omega = (w0 + kr * e[0], w1 + kr * e[1], w2 + kr * e[2])
        self.alpha = alpha
        self.time_us = int(time_us)
        self.poses += 1
        return e

    def rate_at(self, time_us: int, alpha: tuple | None = None) -> tuple:
        """The body rate at ``time_us`` (at or after the last pose), extrapolated with ``alpha``
        (default: the last interval's), rad/s."""
        a = self.alpha if alpha is None else alpha
        dt = 0.0 if self.time_us is None else max(0.0, (time_us - self.time_us) * 1e-6)
        w = self.omega
        return (w[0] + a[0] * dt, w[1] + a[1] * dt, w[2] + a[2] * dt)

    def rate_sd_at(self, time_us: int) -> float:
        """1-σ of :meth:`rate_at` per axis: the steady state's plus the extrapolation's, rad/s."""
        dt = 0.0 if self.time_us is None else max(0.0, (time_us - self.time_us) * 1e-6)
        return math.hypot(self.rate_sd_rad_s, self.accel_noise_rad_s2 * math.sqrt(dt) if dt else 0.0)


__all__ = ["MocapRateFilter", "TorqueModel", "steady_state_gains"]
