"""Disturbance observers for offset-free MPC: an external acceleration per world axis (position
loop) and an external torque per body axis (attitude loop).

As ``mav_control_rw``'s ``KFDisturbanceObserver``, the state of each axis is augmented with a
constant (random-walk) disturbance and estimated by a Kalman filter from the innovations of
the measured state against the model driven by the commands actually applied; the MPCs read
the estimate and recompute their steady-state targets from it (offset-free tracking needs one
disturbance state per tracked output and a detectable augmented pair: Pannocchia & Rawlings
2003, Maeder, Borrelli & Morari 2009). The filters here are steady-state Kalman filters (the
gain from the discrete Riccati equation, built once), one per axis, all axes alike.

**Position** (per world NED axis, sample ``Ts`` = the control period)::

    p_{k+1} = p_k + Ts v_k + Ts²/2 (a_k + d_k)
    v_{k+1} = v_k + Ts (a_k + d_k)
    d_{k+1} = d_k + w_d                       (random walk, σ_d² Ts per step)
    y_k     = [p_k, v_k] + noise

with ``a_k`` the acceleration the board's model predicts from the applied collective thrust
(passed through the motor lag) along the measured attitude, gravity and the position MPC's
linear drag: ``a = g e3 − (T/m) R e3 − k_D [v_N, v_E, 0]``. ``d`` is then everything else —
wind, a mass or thrust-scale error, a CoG error's tilt. **Torque** (per body axis, on the
attitude MPC's model)::

    ω_{k+1} = ω_k + Ts (τ_k + d_k) / I        (τ: the MPC's own lagged torque estimate)
    d_{k+1} = d_k + w_d
    y_k     = ω_k + noise                     (Euler rates)

Both are **bounded** (each component clipped to its limit), **frozen** while the loop they
feed is saturated (anti-windup: no correction of ``d`` on those ticks), held at zero until the
vehicle is airborne, and **reset** on arming and on a mode change.

**What the MPC is handed** (the loop's bandwidth). The estimate ``d`` is fed forward into a
loop that sees its effect a loop delay ``L`` later: the residual disturbance is
``(1 − F(z) z^−D) d`` with ``F`` the filter's transfer from ``d`` to the estimate. A fast ``F``
(the torque filter at ``MPC_TOB_Q`` 0.05 tracks within two ticks, −3 dB near 20 Hz) doubles what
lies where ``z^−D`` turns the phase by 180° (10 Hz at 50 ms) and closes a loop around the delay
with the MPC. So each observer hands its MPC ``d`` through a first-order low-pass
(:func:`handover_time_constant_s`)::

    d_out+ = a d_out + (1 − a) d,   a = exp(−Ts / τ),   τ = max(τ_0, k·L)

``τ_0`` its own floor (``MPC_TOB_TAU``, ``MPC_DOB_TAU``), ``k`` the delay factor
(``MPC_OBS_DLYK``), ``L`` the known loop delay. The filter itself is unchanged (its model is
driven by the commands actually applied, so it stays consistent whatever the MPC is handed);
``τ = 0`` hands ``d`` over as it is (the behaviour before the low-pass existed, to the bit).
"""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.finite import all_finite
from firmware_model.control.matrix_functions import solve_discrete_are


def steady_state_kalman_gain(f: np.ndarray, h: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The steady-state Kalman gain ``K`` of ``x+ = F x + w, y = H x + v`` (Q, R covariances).

    The a-priori covariance ``P`` solves the filter DARE (the control DARE of ``(Fᵀ, Hᵀ)``);
    ``K = P Hᵀ (H P Hᵀ + R)⁻¹`` corrects the predicted state: ``x̂ = x̂⁻ + K (y − H x̂⁻)``.
    """
    p = solve_discrete_are(f.T, h.T, q, r)
    s = h @ p @ h.T + r
    return p @ h.T @ np.linalg.inv(s)


def position_observer_matrices(ts_s: float, sigma_d_m_s2_sqrt_s: float, sigma_a_m_s2: float,
                               sigma_p_m: float, sigma_v_m_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F, B, K)`` of one axis of the position observer: state ``[p, v, d]``, input ``a``."""
    t = ts_s
    f = np.array([[1.0, t, 0.5 * t * t], [0.0, 1.0, t], [0.0, 0.0, 1.0]])
    b = np.array([0.5 * t * t, t, 0.0])
    h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    # acceleration noise on p, v (discrete white acceleration) + the random walk of d
    g = np.array([0.5 * t * t, t, 0.0])
    q = sigma_a_m_s2 ** 2 * np.outer(g, g) + np.diag([0.0, 0.0, sigma_d_m_s2_sqrt_s ** 2 * t])
    q += 1e-12 * np.eye(3)     # keeps the DARE well posed
    r = np.diag([sigma_p_m ** 2, sigma_v_m_s ** 2])
    return f, b, steady_state_kalman_gain(f, h, q, r)


def handover_time_constant_s(floor_s: float, delay_factor: float, loop_delay_s: float) -> float:
    """Time constant of the low-pass between an observer and its MPC, ``max(τ_0, k·L)``, s.

    Raises
    ------
    ValueError
        For a negative or non-finite argument (naming it).
    """
    for name, v in (("floor_s", floor_s), ("delay_factor", delay_factor), ("loop_delay_s", loop_delay_s)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
            raise ValueError(f"handover_time_constant_s: {name} = {v!r} must be a finite number >= 0")
    return max(float(floor_s), float(delay_factor) * float(loop_delay_s))


def _lowpass_factor(ts_s: float, time_constant_s: float) -> float:
    """``exp(−Ts/τ)`` of the exact first-order low-pass (0 for τ = 0: no filter)."""
    if not (math.isfinite(time_constant_s) and time_constant_s >= 0.0):
        raise ValueError(f"time_constant_s = {time_constant_s!r} must be a finite number >= 0")
    return math.exp(-ts_s / time_constant_s) if time_constant_s > 0.0 else 0.0


class AccelerationDisturbanceObserver:
    """External acceleration per world NED axis (m/s²), for the position MPC's targets.

    Parameters
    ----------
    ts_s : float
        Update period (the control tick), s.
    sigma_d_m_s2_sqrt_s : float
        Random-walk density of the disturbance, (m/s²)/√s: larger = faster, noisier.
    sigma_a_m_s2, sigma_p_m, sigma_v_m_s : float
        Unmodelled acceleration noise and the estimate's position and velocity noise.
    limit_m_s2 : float
        Bound of every component of the estimate.
    motor_time_constant_s : float
        The motors' lag: the applied thrust follows the command through it.
    drag_coefficient_1_s : float
        The position MPC's horizontal linear drag (the observer models what the MPC models).
    handover_time_constant_s : float
        Time constant of the low-pass the MPC reads the estimate through, s (0: none;
        :func:`handover_time_constant_s`).
    """

    def __init__(self, ts_s: float, sigma_d_m_s2_sqrt_s: float, sigma_a_m_s2: float, sigma_p_m: float,
                 sigma_v_m_s: float, limit_m_s2: float, motor_time_constant_s: float,
                 drag_coefficient_1_s: float, gravity_m_s2: float, handover_time_constant_s: float = 0.0) -> None:
        self.ts_s = ts_s
        self.limit_m_s2 = limit_m_s2
        self.set_handover_time_constant(handover_time_constant_s)
        self.f, self.b, self.gain = position_observer_matrices(ts_s, sigma_d_m_s2_sqrt_s, sigma_a_m_s2,
                                                               sigma_p_m, sigma_v_m_s)
        self._thrust_alpha = math.exp(-ts_s / motor_time_constant_s)
        self.kd = drag_coefficient_1_s
        self.g = gravity_m_s2
        self.reset()

    def reset(self) -> None:
        """Forget everything (arming, mode change): the next update starts from the measurement."""
        self.x: np.ndarray | None = None       # (3 axes, [p, v, d])
        self._out = np.zeros(3)                # what the MPC is handed (low-passed d)
        self._thrust_n = 0.0
        self._accel = np.zeros(3)
        self.frozen_updates = 0
        # (x, accel, the prediction from them): the next update's predict step made ahead (prepare)
        self._predicted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def set_handover_time_constant(self, time_constant_s: float) -> None:
        """The low-pass between the estimate and the MPC, s (0: none); the filter keeps its state."""
        self.handover_time_constant_s = float(time_constant_s)
        self._out_alpha = _lowpass_factor(self.ts_s, self.handover_time_constant_s)

    @property
    def estimate_m_s2(self) -> np.ndarray:
        """The external acceleration, world NED, m/s², shape (3,) (zeros before the first update)."""
        return np.zeros(3) if self.x is None else self.x[:, 2].copy()

    @property
    def output_m_s2(self) -> np.ndarray:
        """What the MPC is handed: the estimate through the hand-over low-pass, NED, m/s², shape (3,)."""
        return self._out.copy() if self._out_alpha else self.estimate_m_s2

    def update(self, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, learn: bool) -> np.ndarray:
        """One tick: predict with the acceleration applied since the last tick, correct with the
        measurement; ``learn`` False (saturated, on the ground) corrects p and v but not d.
        Returns what the MPC is handed (:attr:`output_m_s2`, m/s², NED). A non-finite measurement
        is skipped."""
        p = np.asarray(position_ned_m, dtype=float)
        v = np.asarray(velocity_ned_m_s, dtype=float)
        if not (all_finite(p) and all_finite(v)):
            return self.output_m_s2
        if self.x is None:
            self.x = np.stack([p, v, np.zeros(3)], axis=1)
            return self.output_m_s2
        pred, self._predicted = self._predicted, None
        if pred is not None and pred[0] is self.x and pred[1] is self._accel:
            x = pred[2]                                              # made by prepare() from these
        else:
            x = self.x @ self.f.T + np.outer(self._accel, self.b)  # predict, per axis
        innov = np.stack([p - x[:, 0], v - x[:, 1]], axis=1)       # (3, 2)
        corr = innov @ self.gain.T                                   # (3, 3)
        if not learn:
            corr[:, 2] = 0.0
            self.frozen_updates += 1
        x = x + corr
        np.clip(x[:, 2], -self.limit_m_s2, self.limit_m_s2, out=x[:, 2])
        self.x = x
        a = self._out_alpha
        if a:
            self._out = a * self._out + (1.0 - a) * x[:, 2]
        return self.output_m_s2

    def prepare(self) -> None:
        """Make the next :meth:`update`'s predict step now, from the state and the acceleration
        :meth:`command` left: the controller process calls it after its reply has left, while
        the SITL steps. The same arithmetic on the same arrays; an update whose state or
        acceleration is not the one it was made from (a reset, another command) predicts anew."""
        pred = self._predicted
        if self.x is not None and (pred is None or pred[0] is not self.x or pred[1] is not self._accel):
            self._predicted = (self.x, self._accel, self.x @ self.f.T + np.outer(self._accel, self.b))

    def command(self, thrust_cmd_n: float, mass_kg: float, quaternion_wxyz: np.ndarray,
                velocity_ned_m_s: np.ndarray) -> None:
        """The collective thrust commanded this tick: the model's acceleration until the next one
        (thrust through the motor lag, along the measured attitude)."""
        a = self._thrust_alpha
        self._thrust_n = a * self._thrust_n + (1.0 - a) * float(thrust_cmd_n)
        w, x, y, z = (float(c) for c in quaternion_wxyz)
        # R e3 (third column of body->world) for q = (w, x, y, z)
        r13, r23, r33 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
        at = self._thrust_n / mass_kg
        v = velocity_ned_m_s
        self._accel = np.array([-at * r13 - self.kd * float(v[0]), -at * r23 - self.kd * float(v[1]),
                                self.g - at * r33])


class TorqueDisturbanceObserver:
    """External torque per body axis (N·m), for the attitude MPC's steady-state input.

    Per axis the state is ``[ω, d]`` (Euler rate, torque); the model's torque is the attitude
    MPC's own estimate of the applied torque and the inertia the active model's (so the
    estimate keeps its meaning across a formation switch). ``handover_time_constant_s``: the
    low-pass the MPC reads the estimate through (0: none; :func:`handover_time_constant_s`).
    """

    def __init__(self, ts_s: float, sigma_d_nm_sqrt_s: float, sigma_rate_rad_s: float, sigma_alpha_rad_s2: float,
                 limit_nm: float, handover_time_constant_s: float = 0.0) -> None:
        t = ts_s
        self.ts_s = ts_s
        self.set_handover_time_constant(handover_time_constant_s)
        self.limit_nm = limit_nm
        f = np.array([[1.0, t], [0.0, 1.0]])     # in units where d is an angular acceleration
        h = np.array([[1.0, 0.0]])
        q = np.diag([(sigma_alpha_rad_s2 * t) ** 2, 0.0]) + 1e-14 * np.eye(2)
        self._sigma_d = sigma_d_nm_sqrt_s
        self._f, self._h, self._q0, self._r = f, h, q, np.array([[sigma_rate_rad_s ** 2]])
        self._gains: dict[tuple[float, float, float], np.ndarray] = {}
        self.reset()

    def reset(self) -> None:
        self.rate: np.ndarray | None = None
        self.d_nm = np.zeros(3)
        self._out = np.zeros(3)
        self.frozen_updates = 0

    def set_handover_time_constant(self, time_constant_s: float) -> None:
        """The low-pass between the estimate and the MPC, s (0: none); the filter keeps its state."""
        self.handover_time_constant_s = float(time_constant_s)
        self._out_alpha = _lowpass_factor(self.ts_s, self.handover_time_constant_s)

    @property
    def output_nm(self) -> np.ndarray:
        """What the MPC is handed: ``d`` through the hand-over low-pass, N·m, body FRD, shape (3,)."""
        return self._out.copy() if self._out_alpha else self.d_nm.copy()

    def _gain(self, inertia: tuple[float, float, float]) -> np.ndarray:
        """Gains (3 axes, [K_ω, K_d in N·m per rad/s]) for these inertias (cached per model)."""
        g = self._gains.get(inertia)
        if g is None:
            rows = []
            for j in inertia:
                # d as an angular acceleration d/I: its random walk scales with 1/I
                q = self._q0 + np.diag([0.0, (self._sigma_d / j) ** 2 * self.ts_s])
                k = steady_state_kalman_gain(self._f, self._h, q, self._r)[:, 0]
                rows.append((k[0], k[1] * j))
            g = self._gains[inertia] = np.array(rows)
        return g

    def update(self, euler_rates_rad_s: np.ndarray, torque_applied_nm: np.ndarray,
               inertia_kgm2: tuple[float, float, float], learn: bool) -> np.ndarray:
        """One tick: ``torque_applied_nm`` is the torque acting since the last tick (the MPC's lag
        estimate at its start); returns what the MPC is handed (:attr:`output_nm`, N·m, body FRD)."""
        w = np.asarray(euler_rates_rad_s, dtype=float)
        if not all_finite(w):
            return self.output_nm
        if self.rate is None:
            self.rate = w.copy()
            return self.output_nm
        inertia = np.asarray(inertia_kgm2, dtype=float)
        pred = self.rate + self.ts_s * (np.asarray(torque_applied_nm, dtype=float) + self.d_nm) / inertia
        innov = w - pred
        k = self._gain(tuple(float(v) for v in inertia_kgm2))
        self.rate = pred + k[:, 0] * innov
        if learn:
            self.d_nm = np.clip(self.d_nm + k[:, 1] * innov, -self.limit_nm, self.limit_nm)
        else:
            self.frozen_updates += 1
        a = self._out_alpha
        if a:
            self._out = a * self._out + (1.0 - a) * self.d_nm
        return self.output_nm


__all__ = ["AccelerationDisturbanceObserver", "TorqueDisturbanceObserver", "handover_time_constant_s",
           "position_observer_matrices", "steady_state_kalman_gain"]
