"""Blind descent: land level on the IMU and the barometer when the state estimate is stale.

The stale-sensor failsafe (``sensor_timeout_ms``, :mod:`firmware_model.mission.failsafe`)
hands the vehicle to this controller. It has only what HIL_SENSOR still carries — gyro,
accelerometer, barometric altitude — and flies:

* **attitude**: the last good estimate's attitude, propagated with the gyro
  (q ← q ⊗ exp(½ ω dt)). No accelerometer tilt correction: on a multirotor the
  accelerometer reads the thrust direction (body −z) whatever the tilt, so it would pull
  the estimate to "level" while the body is tilted. The gyro's bias (the BMI088's turn-on
  offset, 2.6 mrad/s 1 σ in configs/sitl.yaml: 1.5° in 10 s) is taken out with the bias
  learnt while the estimate was fresh (:class:`GyroBiasLearner`: the mean of gyro minus the
  estimate's rates), so what is left is the drift since then.
  The setpoint is level with the yaw held; the attitude MPC flies it.
* **vertical speed**: a second-order complementary filter of the barometric altitude and
  the vertical specific force rotated to NED (``baro_time_constant_s``); the collective
  thrust tracks ``descent_speed_m_s`` down, tilt-compensated, with the vertical
  acceleration command bounded by ``max_vertical_accel_m_s2``.
* **touchdown**: after the descent has been under way (the filtered speed reached half the
  descent speed), the vertical speed stays under ``touchdown_speed_m_s`` for
  ``touchdown_time_s`` while descent is commanded — the ground stopped it. The caller
  disarms.

Pure arithmetic on floats; the only state is the filter (:class:`BlindDescent`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.airframe import GRAVITY_M_S2


@dataclass(frozen=True)
class BlindDescentTuning:
    """Blind descent settings (defaults chosen for this 1 kg airframe, see the module docstring).

    Attributes
    ----------
    descent_speed_m_s : float
        Commanded descent speed, m/s (PX4's MPC_LAND_SPEED default 0.7; 0.5 here, as a
        landing of this vehicle).
    speed_gain_1_s : float
        Vertical acceleration command per m/s of speed error, 1/s.
    max_vertical_accel_m_s2 : float
        Bound of the vertical acceleration command, m/s².
    baro_time_constant_s : float
        Complementary filter time constant (baro vs integrated accelerometer), s.
    touchdown_speed_m_s, touchdown_time_s : float
        Touchdown = slower than this, for this long, once the descent was under way.
    """

    descent_speed_m_s: float = 0.5
    speed_gain_1_s: float = 2.0
    max_vertical_accel_m_s2: float = 2.0
    baro_time_constant_s: float = 0.5
    touchdown_speed_m_s: float = 0.1
    touchdown_time_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("descent_speed_m_s", "speed_gain_1_s", "max_vertical_accel_m_s2", "baro_time_constant_s",
                     "touchdown_speed_m_s", "touchdown_time_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"BlindDescentTuning.{name} must be a finite number > 0, got {v!r}")
        if self.touchdown_speed_m_s >= 0.5 * self.descent_speed_m_s:
            raise ValueError("touchdown_speed_m_s must be below half the descent speed")


def propagate_quaternion(q: tuple[float, float, float, float], gyro_frd_rad_s, dt_s: float
                         ) -> tuple[float, float, float, float]:
    """q ⊗ exp(½ ω dt), renormalised (body FRD → NED, scalar first)."""
    wx, wy, wz = (float(gyro_frd_rad_s[0]), float(gyro_frd_rad_s[1]), float(gyro_frd_rad_s[2]))
    angle = math.sqrt(wx * wx + wy * wy + wz * wz) * dt_s
    if not math.isfinite(angle) or angle < 1e-12:
        return q   # no gyro (a sensor OFF arrives as NaN): hold the attitude
    s = math.sin(0.5 * angle) / (angle / dt_s)
    d0, d1, d2, d3 = math.cos(0.5 * angle), wx * s, wy * s, wz * s
    q0, q1, q2, q3 = q
    r = (q0 * d0 - q1 * d1 - q2 * d2 - q3 * d3, q0 * d1 + q1 * d0 + q2 * d3 - q3 * d2,
         q0 * d2 - q1 * d3 + q2 * d0 + q3 * d1, q0 * d3 + q1 * d2 - q2 * d1 + q3 * d0)
    n = math.sqrt(sum(c * c for c in r))
    return (r[0] / n, r[1] / n, r[2] / n, r[3] / n)


def vertical_specific_force_down(q: tuple[float, float, float, float], accel_frd_m_s2) -> float:
    """NED-down component of the body specific force, m/s² (hover: −g)."""
    q0, q1, q2, q3 = q
    ax, ay, az = (float(accel_frd_m_s2[0]), float(accel_frd_m_s2[1]), float(accel_frd_m_s2[2]))
    # third row of R(q)
    return (2.0 * (q1 * q3 - q0 * q2) * ax + 2.0 * (q2 * q3 + q0 * q1) * ay
            + (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3) * az)


def descent_thrust_n(mass_kg: float, vertical_speed_down_m_s: float, roll_rad: float, pitch_rad: float,
                     tuning: BlindDescentTuning, max_thrust_n: float) -> float:
    """Collective thrust that tracks the descent speed, tilt-compensated, N (within [0, max])."""
    a_down = tuning.speed_gain_1_s * (tuning.descent_speed_m_s - vertical_speed_down_m_s)
    a_down = min(tuning.max_vertical_accel_m_s2, max(-tuning.max_vertical_accel_m_s2, a_down))
    tilt = max(0.5, math.cos(roll_rad) * math.cos(pitch_rad))   # no more than 2x for a wild tilt
    return min(max_thrust_n, max(0.0, mass_kg * (GRAVITY_M_S2 - a_down) / tilt))


class GyroBiasLearner:
    """The gyro's bias, learnt while a fresh state estimate says what the rates are.

    An exponential mean of (gyro − estimated body rates) with time constant
    ``time_constant_s`` (a running mean until that much time has been seen, so it starts
    fast); non-finite samples (a sensor that is off) are skipped. :meth:`corrected` is the
    gyro reading minus the bias, for flying on the gyro alone.

    Parameters
    ----------
    time_constant_s : float
        Averaging time, s (default 2 s: 200 samples at 100 Hz average the estimate's rate
        noise down by ~14; the BMI088's bias drifts by far less over it).
    """

    def __init__(self, time_constant_s: float = 2.0) -> None:
        if not (math.isfinite(time_constant_s) and time_constant_s > 0.0):
            raise ValueError(f"time_constant_s must be finite and > 0, got {time_constant_s!r}")
        self.time_constant_s = float(time_constant_s)
        self.bias_rad_s = (0.0, 0.0, 0.0)
        self.seen_s = 0.0

    def update(self, gyro_frd_rad_s, estimated_rates_frd_rad_s, dt_s: float) -> None:
        """One tick with a fresh estimate: gyro and the estimate's body rates (FRD, rad/s)."""
        d = [float(gyro_frd_rad_s[i]) - float(estimated_rates_frd_rad_s[i]) for i in range(3)]
        if not (math.isfinite(d[0] + d[1] + d[2]) and dt_s > 0.0):
            return
        self.seen_s += dt_s
        a = dt_s / min(self.seen_s, self.time_constant_s)
        b = self.bias_rad_s
        self.bias_rad_s = (b[0] + a * (d[0] - b[0]), b[1] + a * (d[1] - b[1]), b[2] + a * (d[2] - b[2]))

    def corrected(self, gyro_frd_rad_s) -> tuple[float, float, float]:
        """The gyro reading minus the learnt bias (NaN stays NaN)."""
        b = self.bias_rad_s
        return (float(gyro_frd_rad_s[0]) - b[0], float(gyro_frd_rad_s[1]) - b[1], float(gyro_frd_rad_s[2]) - b[2])


class BlindDescent:
    """State of one blind descent (created when the failsafe starts).

    Parameters
    ----------
    quaternion_wxyz : sequence of 4 float
        Attitude of the last good estimate.
    velocity_down_m_s : float
        Vertical speed of the last good estimate (NED down), m/s.
    baro_alt_m : float
        Barometric altitude at the start, m (up).
    tuning : BlindDescentTuning
    """

    def __init__(self, quaternion_wxyz, velocity_down_m_s: float, baro_alt_m: float,
                 tuning: BlindDescentTuning = BlindDescentTuning()) -> None:
        q = tuple(float(v) for v in quaternion_wxyz)
        n = math.sqrt(sum(c * c for c in q))
        self.q = tuple(c / n for c in q) if math.isfinite(n) and n > 0.5 else (1.0, 0.0, 0.0, 0.0)
        self.yaw_hold_rad = quaternion_to_euler(*self.q)[2]
        self.down_m = -float(baro_alt_m)
        self.v_down_m_s = float(velocity_down_m_s) if math.isfinite(velocity_down_m_s) else 0.0
        self.tuning = tuning
        self.t_us: int | None = None
        self.descending = False
        self._slow_s = 0.0
        self.touchdown = False

    def update(self, t_us: int, gyro_frd_rad_s, accel_frd_m_s2, baro_alt_m: float) -> None:
        """Feed one HIL_SENSOR sample (simulation time ``t_us``)."""
        dt = 0.0 if self.t_us is None else (t_us - self.t_us) * 1e-6
        self.t_us = t_us
        if dt <= 0.0:
            return
        self.q = propagate_quaternion(self.q, gyro_frd_rad_s, dt)
        a_down = vertical_specific_force_down(self.q, accel_frd_m_s2) + GRAVITY_M_S2
        if not math.isfinite(a_down):
            a_down = 0.0   # no accelerometer: the baro alone corrects the speed
        # complementary filter: predict with the accelerometer, correct with the baro
        w = 1.0 / self.tuning.baro_time_constant_s
        self.v_down_m_s += a_down * dt
        self.down_m += self.v_down_m_s * dt
        if math.isfinite(baro_alt_m):
            err = -float(baro_alt_m) - self.down_m
            self.down_m += 2.0 * w * dt * err
            self.v_down_m_s += w * w * dt * err
        t = self.tuning
        if self.v_down_m_s > 0.5 * t.descent_speed_m_s:
            self.descending = True
        if self.descending and abs(self.v_down_m_s) < t.touchdown_speed_m_s:
            self._slow_s += dt
            if self._slow_s >= t.touchdown_time_s - 1e-9:
                self.touchdown = True
        else:
            self._slow_s = 0.0

    def attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(euler [roll, pitch, yaw] of the propagated attitude, level setpoint with the yaw held), rad."""
        eul = np.array(quaternion_to_euler(*self.q))
        return eul, np.array([0.0, 0.0, self.yaw_hold_rad])

    def thrust_n(self, mass_kg: float, max_thrust_n: float) -> float:
        eul, _ = self.attitude()
        return descent_thrust_n(mass_kg, self.v_down_m_s, float(eul[0]), float(eul[1]), self.tuning, max_thrust_n)


__all__ = ["BlindDescent", "BlindDescentTuning", "descent_thrust_n", "propagate_quaternion",
           "vertical_specific_force_down"]
