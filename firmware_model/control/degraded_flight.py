"""Flying on a stale estimate: the coast on the gyro and the blind descent, for the controller process.

The process hands each tick's estimate and IMU/baro sample to one :class:`DegradedFlight`:

* while the estimate is new every tick, the gyro's bias is learnt against its rates
  (:class:`~firmware_model.control.blind_descent.GyroBiasLearner`);
* an estimate that did not come again is **coasted** (:meth:`DegradedFlight.coasted`):
  position and velocity held, attitude propagated on the bias-corrected gyro, so the
  attitude MPC does not fly on a frozen attitude while the stale-sensor watchdog counts down;
* once the flight logic's failsafe asks for it, the **blind descent**
  (:meth:`DegradedFlight.blind_step`, :class:`~firmware_model.control.blind_descent.BlindDescent`):
  level attitude on the gyro through the attitude stage of the control law, thrust from the
  baro and accelerometer, disarm on touchdown (docs/failsafes.md, ``FQ_SENS_TOUT``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from foldquad_core.messages import ActuatorCommand, ActuatorStatus, StateEstimate
from foldquad_core.finite import all_finite
from firmware_model.control.blind_descent import BlindDescent, GyroBiasLearner, propagate_quaternion
from firmware_model.control.flight_controller import FlightController, euler_rates


class DegradedFlight:
    """Coast and blind-descent state of one controller process (module docstring)."""

    def __init__(self) -> None:
        #: the gyro's bias learnt while the estimate is fresh; taken out when flying on the gyro
        self.gyro_bias = GyroBiasLearner()
        self._blind: BlindDescent | None = None
        #: attitude propagated with the gyro since the last fresh estimate (q, t_us), as an
        #: estimator's IMU prediction: a stale estimate is flown with it, not frozen
        self._coast: tuple[tuple[float, float, float, float], int] | None = None
        self._seen: StateEstimate | None = None

    def note_estimate(self, est: StateEstimate, imu, dt_s: float) -> bool:
        """This tick's estimate; True if it is a new one (the gyro bias then learns from it, ``dt_s`` s)."""
        new = est is not self._seen
        self._seen = est
        if new:
            self._coast = None
            if imu is not None:
                self.gyro_bias.update(imu.gyro_frd_rad_s, est.angular_velocity_frd_rad_s, dt_s)
        return new

    def coasted(self, est: StateEstimate, t_us: int, imu, last_t_us: int | None) -> StateEstimate:
        """A stale estimate restamped ``t_us``, its attitude and rates from the gyro since it was fresh.

        Position and velocity are held (nothing measures them); the attitude is propagated
        (q ⊗ exp(½ ω dt)) from ``last_t_us``, the tick the estimate was last new (without it
        the body rolled 3° in 200 ms).
        """
        if imu is None:
            return dataclasses.replace(est, time_us=t_us)
        if self._coast is None:
            # from the tick the estimate was last new (its own stamp may lie in the past: sensor latency)
            t0 = last_t_us if last_t_us is not None else int(est.time_us)
            self._coast = (tuple(float(v) for v in est.quaternion_wxyz), t0)
        q, t_prev = self._coast
        gyro = np.array(self.gyro_bias.corrected(imu.gyro_frd_rad_s))
        q = propagate_quaternion(q, gyro, (t_us - t_prev) * 1e-6)
        self._coast = (q, t_us)
        if not all_finite(gyro):
            gyro = np.asarray(est.angular_velocity_frd_rad_s, dtype=float)   # no gyro: keep the last rates
        return dataclasses.replace(est, time_us=t_us, quaternion_wxyz=np.array(q), angular_velocity_frd_rad_s=gyro)

    def end_blind(self) -> None:
        """The flight logic no longer wants the blind descent (a new one starts afresh)."""
        self._blind = None

    def blind_step(self, ctrl: FlightController, t_us: int, imu, est: StateEstimate, act: ActuatorStatus,
                   on_touchdown: Callable[[], None]) -> ActuatorCommand:
        """One tick of the blind descent: the attitude stage on the gyro, thrust on the baro.

        ``on_touchdown`` is called on the tick the descent senses the ground, before the
        command is built (the flight logic disarms: that tick already commands no thrust).
        """
        if self._blind is None:
            q = est.quaternion_wxyz if self._coast is None else self._coast[0]
            self._blind = BlindDescent(q, float(est.velocity_ned_m_s[2]), imu.pressure_alt_m)
        b = self._blind
        gyro = self.gyro_bias.corrected(imu.gyro_frd_rad_s)
        b.update(t_us, gyro, imu.accel_frd_m_s2, imu.pressure_alt_m)
        if b.touchdown:
            on_touchdown()
        eul, ref = b.attitude()
        att = ctrl.law.attitude_step(eul, euler_rates(tuple(eul), gyro), ref, act.arm_angles_rad)
        thrust = b.thrust_n(ctrl.airframe.mass_kg, ctrl.airframe.max_total_thrust_n) if ctrl.armed else 0.0
        return ActuatorCommand(t_us, np.asarray(att.torque_nm, dtype=float), thrust, ctrl.servo_targets_rad.copy(),
                               ctrl.armed)

    @property
    def blind_reference_euler_rad(self) -> tuple[float, float, float]:
        """The blind descent's attitude reference (roll, pitch, yaw), rad, for the flight log."""
        return tuple(self._blind.attitude()[1])


__all__ = ["DegradedFlight"]
