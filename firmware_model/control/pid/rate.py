"""mc_rate_control: body-rate PID with D on the measurement and an integrator limit.

PX4's ``RateControl::update`` / ``updateIntegral``, in PX4's normalised torque units:

    τ = P·(ω_sp − ω) + I_state − D·ω̇_filtered + FF·ω_sp

D acts on the measured rate only (a rate-setpoint step gives no derivative kick). The integral
grows by i_factor·I·e·dt, i_factor = max(0, 1 − (e / 400°/s)²) (PX4's softening after large
errors), is clamped to ±``MC_*R_INT_LIM``, does not grow while landed and, per axis, does not
grow further into a saturation the mixer reports (PX4 reads the allocator's saturation flags).
The yaw torque is low-passed (``MC_YAW_TQ_CUTOFF``). The caller scales the result to N·m.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.control.pid.filters import FilteredDerivative, lowpass_alpha
from firmware_model.control.pid.tuning import RatePidTuning

#: PX4's I-softening error scale (RateControl.cpp: 400 deg/s).
I_FACTOR_RATE_RAD_S = math.radians(400.0)


def rate_pid_output(rate_error: np.ndarray, integral: np.ndarray, rate_dot: np.ndarray, rate_sp: np.ndarray,
                    p: np.ndarray, d: np.ndarray, ff: np.ndarray) -> np.ndarray:
    """Normalised torque of the rate PID (pure): P·e + integral − D·ω̇ + FF·ω_sp."""
    return p * rate_error + integral - d * rate_dot + ff * rate_sp


def integral_update(integral: np.ndarray, rate_error: np.ndarray, i_gain: np.ndarray, limit: np.ndarray,
                    dt_s: float, saturated_positive: np.ndarray | None = None,
                    saturated_negative: np.ndarray | None = None) -> np.ndarray:
    """PX4's ``updateIntegral`` (pure): the next integral, shape (3,), within ±limit."""
    e = np.asarray(rate_error, dtype=float).copy()
    if saturated_positive is not None:
        e = np.where(saturated_positive, np.minimum(e, 0.0), e)
    if saturated_negative is not None:
        e = np.where(saturated_negative, np.maximum(e, 0.0), e)
    i_factor = np.maximum(0.0, 1.0 - (e / I_FACTOR_RATE_RAD_S) ** 2)
    nxt = integral + i_factor * i_gain * e * dt_s
    nxt = np.where(np.isfinite(nxt), nxt, integral)
    return np.clip(nxt, -limit, limit)


class RatePid:
    """The rate loop's state: integral, filtered rate derivative, yaw torque filter.

    Parameters
    ----------
    tuning : RatePidTuning
    dt_s : float
        Loop period (the controller tick).
    """

    def __init__(self, tuning: RatePidTuning, dt_s: float) -> None:
        self.tuning = tuning
        self.dt_s = dt_s
        self.p, self.i, self.d, self.ff, self.limit = tuning.gains()
        self._gains = tuple(tuple(float(v) for v in g) for g in (self.p, self.i, self.d, self.ff, self.limit))
        self.integral = np.zeros(3)
        self._rate_dot = FilteredDerivative(tuning.dgyro_cutoff_hz, dt_s)
        self._yaw_alpha = lowpass_alpha(tuning.yaw_torque_cutoff_hz, dt_s)
        self._yaw_torque: float | None = None

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._rate_dot.reset()
        self._yaw_torque = None

    def step(self, rate_frd_rad_s, rate_sp_frd_rad_s, landed: bool = False,
             saturated_positive=None, saturated_negative=None) -> np.ndarray:
        """Normalised torque (roll, pitch, yaw), shape (3,); then the integral update.

        The same arithmetic as :func:`rate_pid_output` and :func:`integral_update`, per axis in
        plain floats (numpy's per-call cost on 3-vectors was most of the loop's time).
        """
        p, i, d, ff, lim = self._gains
        w = (float(rate_frd_rad_s[0]), float(rate_frd_rad_s[1]), float(rate_frd_rad_s[2]))
        sp = (float(rate_sp_frd_rad_s[0]), float(rate_sp_frd_rad_s[1]), float(rate_sp_frd_rad_s[2]))
        wd = self._rate_dot.update3(*w)
        integ = [float(self.integral[0]), float(self.integral[1]), float(self.integral[2])]
        out = [0.0, 0.0, 0.0]
        for a in range(3):
            e = sp[a] - w[a]
            out[a] = p[a] * e + integ[a] - d[a] * wd[a] + ff[a] * sp[a]
            if landed:
                continue
            if saturated_positive is not None and saturated_positive[a]:
                e = min(e, 0.0)
            if saturated_negative is not None and saturated_negative[a]:
                e = max(e, 0.0)
            x = e / I_FACTOR_RATE_RAD_S
            nxt = integ[a] + max(0.0, 1.0 - x * x) * i[a] * e * self.dt_s
            if math.isfinite(nxt):
                integ[a] = min(max(nxt, -lim[a]), lim[a])
        if self._yaw_alpha < 1.0:
            y = out[2] if self._yaw_torque is None else self._yaw_torque + self._yaw_alpha * (out[2] - self._yaw_torque)
            self._yaw_torque = y
            out[2] = y
        if not landed:
            self.integral = np.array(integ)
        return np.array(out)


__all__ = ["I_FACTOR_RATE_RAD_S", "RatePid", "integral_update", "rate_pid_output"]
