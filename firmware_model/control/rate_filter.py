"""The attitude MPC's body rates: the measured rates through a Kalman filter on the MPC's own torque model.

Per axis (Euler rates, as the attitude MPC's model) the state is the rate ``ω``; over a tick it moves
by the torque the MPC applied plus the torque observer's external torque::

    ω⁻_k = ω_{k-1} + Ts (τ_applied + d) / I          (prediction, I the active model's inertia)
    ω_k  = ω⁻_k + K (ω_measured − ω⁻_k)              (correction)

with the steady-state gain of a scalar Kalman filter whose process noise is a white angular
acceleration ``σ_α`` (what the model leaves out: the lag of the torque estimate, drag, an inertia
error) and whose measurement noise is the gyro's ``σ_g`` per tick (:func:`steady_state_rate_gain`).
The measured rates on the onboard EKF carry the BMI088's 2.4 mrad/s white noise, which the attitude
MPC answers at ~1.2 N·m per rad/s tick to tick (docs/estimation.md); the filter takes most of it
out without the lag a low-pass has, as the torque that moves the rate is known.

On the ground (until the cascade calls the vehicle airborne) the ground's reaction is a torque the
model does not know, so the filter passes the measured rates through and starts from them; so it does
on a tick whose innovation is beyond ``gate_rad_s`` (in flight on the EKF at most 0.011 rad/s, on the
truth with the hover's estimate noise 0.025; a gyro turned by a fault, tens of rad/s).
Pure floats, no I/O (``MPC_RATE_KF_Q``, ``MPC_RATE_KF_R``; docs/control.md).
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.control.disturbance_observer import steady_state_kalman_gain


def steady_state_rate_gain(ts_s: float, accel_noise_rad_s2: float, rate_noise_rad_s: float) -> float:
    """The steady-state gain K of the scalar filter above (0 < K < 1).

    With ``q = (σ_α Ts)²`` and ``r = σ_g²`` the predicted variance solves ``P² − qP − qr = 0``,
    ``P = (q + √(q² + 4qr)) / 2``, and ``K = P / (P + r)``.
    """
    if not (ts_s > 0.0 and accel_noise_rad_s2 > 0.0 and rate_noise_rad_s > 0.0):
        raise ValueError(f"steady_state_rate_gain: Ts {ts_s!r}, acceleration noise {accel_noise_rad_s2!r} "
                         f"and rate noise {rate_noise_rad_s!r} must all be > 0")
    q = (accel_noise_rad_s2 * ts_s) ** 2
    r = rate_noise_rad_s ** 2
    p = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r))
    return p / (p + r)


class RateFilter:
    """Filtered Euler rates for the attitude MPC (three axes, rad/s).

    Parameters
    ----------
    ts_s : float
        The control period, s.
    accel_noise_rad_s2 : float
        σ_α, rad/s² (> 0).
    rate_noise_rad_s : float
        σ_g, rad/s (> 0).
    bias_noise_rad_s2_sqrt_s : float
        σ_β, random-walk density of an angular-acceleration bias the filter estimates beside the rate,
        (rad/s²)/√s (0: no bias state). What the model gets wrong slowly (a heavier vehicle's thrust
        redistribution, a CoG moving with the arms) would otherwise leave the rate biased by
        (1 − K) Ts Δα / K (0.043 s × Δα at K 0.19).
    gate_rad_s : float
        An innovation ``|ω_measured − ω⁻|`` beyond this on any axis passes the measurement and restarts
        the filter from it, rad/s (> 0; default none).

    Attributes
    ----------
    gated : int
        Ticks the gate passed the measurement.
    """

    def __init__(self, ts_s: float, accel_noise_rad_s2: float, rate_noise_rad_s: float,
                 gate_rad_s: float = math.inf, bias_noise_rad_s2_sqrt_s: float = 0.0) -> None:
        if not gate_rad_s > 0.0:
            raise ValueError(f"RateFilter: gate_rad_s {gate_rad_s!r} must be > 0")
        if not (bias_noise_rad_s2_sqrt_s >= 0.0 and math.isfinite(bias_noise_rad_s2_sqrt_s)):
            raise ValueError(f"RateFilter: bias_noise_rad_s2_sqrt_s {bias_noise_rad_s2_sqrt_s!r} must be >= 0")
        self.ts_s = ts_s
        self.gate_rad_s = float(gate_rad_s)
        if bias_noise_rad_s2_sqrt_s > 0.0:
            steady_state_rate_gain(ts_s, accel_noise_rad_s2, rate_noise_rad_s)     # checks the arguments
            f = np.array([[1.0, ts_s], [0.0, 1.0]])
            q = np.diag([(accel_noise_rad_s2 * ts_s) ** 2, bias_noise_rad_s2_sqrt_s ** 2 * ts_s])
            k = steady_state_kalman_gain(f, np.array([[1.0, 0.0]]), q, np.array([[rate_noise_rad_s ** 2]]))[:, 0]
            self.gain, self.bias_gain = float(k[0]), float(k[1])
        else:
            self.gain = steady_state_rate_gain(ts_s, accel_noise_rad_s2, rate_noise_rad_s)
            self.bias_gain = 0.0
        self.rate: np.ndarray | None = None
        self.bias = np.zeros(3)
        self.gated = 0

    def reset(self) -> None:
        """Start again from the next measurement (rate and bias)."""
        self.rate = None
        self.bias = np.zeros(3)

    def update(self, measured_rad_s: np.ndarray, torque_nm: np.ndarray, inertia_kgm2: tuple[float, float, float],
               in_flight: bool) -> np.ndarray:
        """One tick: ``torque_nm`` the torque acting since the last tick (applied plus external, N·m, body);
        returns the rates the MPC flies on (a new array). Not ``in_flight``, or a non-finite measurement:
        the measurement itself (and the filter starts again from the next one)."""
        w = np.asarray(measured_rad_s, dtype=float)
        if not in_flight or not math.isfinite(float(w.dot(w))):
            self.reset()
            return w.copy()
        if self.rate is None:
            self.rate = w.copy()
            return w.copy()
        # three axes in plain floats, unrolled (a dozen numpy calls on 3-vectors cost ~20 us a tick, the
        # list comprehensions ~3 us more than this: 8.2 -> 5.4 us a tick of thread CPU time in the square
        # flight); the same operations in the same order as the per-axis formulas above
        ts, k, kb = self.ts_s, self.gain, self.bias_gain
        w0, w1, w2 = w.tolist()
        r0, r1, r2 = self.rate.tolist()
        b0, b1, b2 = self.bias.tolist()
        t0, t1, t2 = np.asarray(torque_nm, dtype=float).tolist()
        j0, j1, j2 = inertia_kgm2
        p0 = r0 + ts * (t0 / j0 + b0)
        p1 = r1 + ts * (t1 / j1 + b1)
        p2 = r2 + ts * (t2 / j2 + b2)
        i0, i1, i2 = w0 - p0, w1 - p1, w2 - p2
        if max(abs(i0), abs(i1), abs(i2)) > self.gate_rad_s:
            # the gyro and the model disagree by far more than in any flight (a wrong gyro, a hit): the
            # measurement as it is, and the filter starts again from it
            self.rate = w.copy()
            self.bias = np.zeros(3)
            self.gated += 1
            return w.copy()
        self.rate = np.array([p0 + k * i0, p1 + k * i1, p2 + k * i2])
        if kb:
            self.bias = np.array([b0 + kb * i0, b1 + kb * i1, b2 + kb * i2])
        return self.rate.copy()


__all__ = ["RateFilter", "steady_state_rate_gain"]
