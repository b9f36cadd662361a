"""The PID baseline wired at the controller tick: PX4's cascade behind the cascade's interface.

Estimate + reference + arm state in, collective thrust + body torque out, like the MPC cascade
in :class:`~firmware_model.control.flight_controller.FlightController`: the commander, the
mixer and the campaigns never know which one flies. Every loop runs at the controller tick
(100 Hz; PX4 runs position ~50–100 Hz, attitude and rates faster). The position reference
arrives at the reference generator's 10 Hz (its window: positions and velocities at t + k·Ts);
between two windows it is interpolated linearly, and the window's velocity slope is the
acceleration feed-forward (PX4's trajectory generator feeds one too).

Formation-aware only through the mixer, as PX4 would fly this airframe: the gains and the
normalised-torque scaling are the stock-quadrotor formation's (X), the only thing that sees
the arms is the mixer (its saturation, which stops the rate integrators as PX4's allocator
feedback does, is predicted with the nominal airframe at the measured arm angles).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe, formation_angles
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import allocation_matrix
from foldquad_core.mixer import mix, mix_unsaturated
from foldquad_core.messages import StateEstimate
from foldquad_core.finite import all_finite
from firmware_model.control.pid.attitude import attitude_rate_setpoint
from firmware_model.control.pid.position import VelocityPid, position_p
from firmware_model.control.pid.rate import RatePid
from firmware_model.control.pid.tuning import PidTuning, px4_torque_scale_nm

#: The formation PX4's stock-quadrotor tuning stands for (its torque scaling is taken there).
STOCK_FORMATION = "X"


def reference_at(positions_ned_m: np.ndarray, velocities_ned_m_s: np.ndarray, window_step_s: float,
                 elapsed_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, velocity, acceleration feed-forward) of a reference window ``elapsed_s`` after
    its first sample (pure; linear between the first two samples, shapes (3,))."""
    p0, p1 = positions_ned_m[0], positions_ned_m[1]
    v0, v1 = velocities_ned_m_s[0], velocities_ned_m_s[1]
    f = min(max(elapsed_s / window_step_s, 0.0), 1.0)
    return p0 + f * (p1 - p0), v0 + f * (v1 - v0), (v1 - v0) / window_step_s


@dataclass(frozen=True)
class PidOutput:
    """One tick of the PID cascade.

    Attributes
    ----------
    thrust_n : float
        Collective thrust setpoint, N.
    torque_nm : ndarray, shape (3,)
        Body torque setpoint, FRD, N·m (normalised torque × :attr:`PidCascade.torque_scale_nm`).
    reference_euler_rad : ndarray, shape (3,)
        The attitude setpoint as roll, pitch, yaw (telemetry; the loop itself is quaternion).
    rate_sp_frd_rad_s : ndarray, shape (3,)
    velocity_sp_ned_m_s : ndarray, shape (3,)
    position_time_s : float
        Wall time of the position and velocity loops this tick, s.
    attitude_time_s : float
        Wall time of the attitude and rate loops and the mixer's saturation check, s.
    """

    thrust_n: float
    torque_nm: np.ndarray
    reference_euler_rad: np.ndarray
    rate_sp_frd_rad_s: np.ndarray
    velocity_sp_ned_m_s: np.ndarray
    position_time_s: float
    attitude_time_s: float


class PidCascade:
    """Position P → velocity PID → attitude P → rate PID, PX4's gains, one tick per call.

    Parameters
    ----------
    tuning : PidTuning
    airframe : Airframe
        The *nominal* airframe: mass (hover thrust), motor limits, the torque scaling at
        :data:`STOCK_FORMATION`, the mixer saturation check.
    control_rate_hz : int
    """

    def __init__(self, tuning: PidTuning, airframe: Airframe, control_rate_hz: int = 100,
                 gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.tuning = tuning
        self.airframe = airframe
        self.dt_s = 1.0 / control_rate_hz
        stock = formation_angles(airframe, STOCK_FORMATION) if STOCK_FORMATION in airframe.formation_names \
            else formation_angles(airframe, airframe.formation_names[0])
        self.torque_scale_nm = px4_torque_scale_nm(allocation_matrix(stock, airframe),
                                                   airframe.motor_thrust_max_n)
        self.velocity = VelocityPid(tuning.position, airframe.mass_kg, gravity_m_s2,
                                    airframe.max_total_thrust_n, self.dt_s)
        self.rate = RatePid(tuning.rate, self.dt_s)
        self._arms: np.ndarray | None = None
        self._alloc: tuple[np.ndarray, np.ndarray, tuple[float, ...]] | None = None
        self._sat_pos = np.zeros(3, dtype=bool)
        self._sat_neg = np.zeros(3, dtype=bool)

    def retune(self, tuning: PidTuning) -> None:
        """New gains (a parameter set), keeping the loop state (integrals, filters): no step."""
        vel_int, rate_int = self.velocity.integral.copy(), self.rate.integral.copy()
        vel_dot, rate_dot = self.velocity._vel_dot, self.rate._rate_dot
        yaw_tq = self.rate._yaw_torque
        self.tuning = tuning
        self.velocity = VelocityPid(tuning.position, self.velocity.mass_kg, self.velocity.gravity_m_s2,
                                    self.velocity.max_total_thrust_n, self.dt_s)
        self.rate = RatePid(tuning.rate, self.dt_s)
        self.velocity.integral = vel_int
        self.rate.integral = np.clip(rate_int, -self.rate.limit, self.rate.limit)
        # keep the derivative history; the new cutoff applies from the next sample
        vel_dot._lp.alpha = self.velocity._vel_dot._lp.alpha
        rate_dot._lp.alpha = self.rate._rate_dot._lp.alpha
        self.velocity._vel_dot, self.rate._rate_dot = vel_dot, rate_dot
        self.rate._yaw_torque = yaw_tq

    def reset(self) -> None:
        """Integrals and filters to zero (disarmed: PX4 resets them on the ground)."""
        self.velocity.reset()
        self.rate.reset()
        self._sat_pos[:] = False
        self._sat_neg[:] = False

    def _saturation(self, thrust_n: float, torque_nm: np.ndarray, arm_angles_rad: np.ndarray) -> None:
        """Per-axis saturation of this command in the nominal mixer (for the next integral update)."""
        arms = np.asarray(arm_angles_rad, dtype=float)
        last = self._arms
        if (self._alloc is None or last is None
                or max(abs(float(arms[i]) - float(last[i])) for i in range(4)) > 1e-4):
            m = allocation_matrix(arms, self.airframe)
            inv = np.linalg.inv(m)
            self._alloc = (inv, m, tuple(float(x) for x in inv.ravel()))
            self._arms = arms.copy()
        inv, m, inv_flat = self._alloc
        f_min, f_max = self.airframe.motor_thrust_min_n, self.airframe.motor_thrust_max_n
        if mix_unsaturated((thrust_n, float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2])),
                           inv_flat, f_min, f_max) is not None:
            self._sat_pos[:] = False
            self._sat_neg[:] = False
            return
        res = mix(np.array([thrust_n, *torque_nm]), inv, m, f_min, f_max)
        tol = 1e-6
        self._sat_pos = res.unallocated[1:] > tol
        self._sat_neg = res.unallocated[1:] < -tol

    def step(self, estimate: StateEstimate, position_sp_ned_m: np.ndarray, velocity_ff_ned_m_s: np.ndarray,
             acceleration_ff_ned_m_s2: np.ndarray, yaw_sp_rad: float, arm_angles_rad: np.ndarray,
             armed: bool = True) -> PidOutput:
        """One tick: thrust (N) and torque (N·m) for the estimate against the reference."""
        t0 = time.perf_counter()
        if not armed:
            self.reset()
        vel_sp = position_p(estimate.position_ned_m, position_sp_ned_m, velocity_ff_ned_m_s,
                            self.tuning.position)
        pos = self.velocity.step(estimate.velocity_ned_m_s, vel_sp, acceleration_ff_ned_m_s2, yaw_sp_rad,
                                 integrate=armed)
        t1 = time.perf_counter()
        rate_sp = attitude_rate_setpoint(estimate.quaternion_wxyz, pos.quaternion_sp_wxyz, self.tuning.attitude)
        torque_norm = self.rate.step(estimate.angular_velocity_frd_rad_s, rate_sp, landed=not armed,
                                     saturated_positive=self._sat_pos, saturated_negative=self._sat_neg)
        torque = torque_norm * self.torque_scale_nm
        thrust = pos.thrust_n
        q = pos.quaternion_sp_wxyz
        if not (math.isfinite(float(torque[0])) and math.isfinite(float(torque[1])) and math.isfinite(float(torque[2]))
                and math.isfinite(thrust) and all(math.isfinite(v) for v in q)):
            # a non-finite estimate must not reach the motors or the integrals: hover thrust,
            # no torque, loops reset (they restart from the next finite sample)
            self.reset()
            torque, thrust, q = np.zeros(3), self.airframe.hover_thrust_n, np.array([1.0, 0.0, 0.0, 0.0])
        else:
            self._saturation(thrust, torque, arm_angles_rad)
        eul = np.array(quaternion_to_euler(float(q[0]), float(q[1]), float(q[2]), float(q[3])))
        return PidOutput(thrust, torque, eul, rate_sp, vel_sp, t1 - t0, time.perf_counter() - t1)

    def attitude_step(self, quaternion_wxyz: np.ndarray, rates_frd_rad_s: np.ndarray,
                      quaternion_sp_wxyz: np.ndarray, arm_angles_rad: np.ndarray) -> np.ndarray:
        """The attitude and rate loops alone towards an attitude setpoint: torque, N·m, shape (3,)
        (the blind descent's inner loop; the caller sets the thrust)."""
        rate_sp = attitude_rate_setpoint(quaternion_wxyz, quaternion_sp_wxyz, self.tuning.attitude)
        torque = self.rate.step(rates_frd_rad_s, rate_sp, saturated_positive=self._sat_pos,
                                saturated_negative=self._sat_neg) * self.torque_scale_nm
        if not all_finite(torque):
            self.rate.reset()
            return np.zeros(3)
        return torque


__all__ = ["PidCascade", "PidOutput", "STOCK_FORMATION", "reference_at"]
