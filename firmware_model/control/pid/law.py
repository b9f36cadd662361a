"""``controller: pid`` — the PID cascade as a :class:`~firmware_model.control.control_law.ControlLaw`.

The flight controller hands every law the same :class:`ControlInput` (estimate, the position
loop's reference window, arm state, armed); this one flies PX4's cascade
(:class:`~firmware_model.control.pid.cascade.PidCascade`) on it. It ignores the commanded
formation (PX4 would fly this airframe as a stock quadrotor): ``formation_commanded`` changes
nothing, and the mixer alone knows the arms.
"""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.attitude import euler_to_quaternion
from foldquad_core.finite import all_finite
from firmware_model.control.control_law import ControlInput, ControlOutput
from firmware_model.control.pid.cascade import PidCascade, reference_at

#: What the telemetry's model column shows while the PID flies.
MODEL_LABEL = "PID"


def body_rates(euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray) -> np.ndarray:
    """Body rates (FRD, rad/s) from ZYX Euler angles and their rates: ω = W(η)·η̇ (pure)."""
    phi, theta = float(euler_rad[0]), float(euler_rad[1])
    dphi, dtheta, dpsi = (float(v) for v in euler_rates_rad_s)
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([dphi - st * dpsi, cp * dtheta + sp * ct * dpsi, -sp * dtheta + cp * ct * dpsi])


class PidLaw:
    """PX4's position → velocity → attitude → rate cascade behind the control-law interface.

    Parameters
    ----------
    airframe : Airframe
        The nominal airframe.
    tuning : PidTuning
        ``ControllerTuning.pid`` (configs/tuning/pid.yaml).
    control_rate_hz : int
    window_step_s : float
        Sample spacing of the reference window (the position loop's period, 0.1 s).
    """

    name = "pid"

    def __init__(self, airframe: Airframe, tuning, control_rate_hz: int, window_step_s: float) -> None:
        self.cascade = PidCascade(tuning, airframe, control_rate_hz)
        self.window_step_s = window_step_s
        self._window_t_s: float | None = None
        self._hold: np.ndarray | None = None

    @property
    def tuning(self):
        return self.cascade.tuning

    def retune(self, tuning) -> None:
        """New gains from a parameter set, keeping the loop state."""
        self.cascade.retune(tuning)

    def step(self, inp: ControlInput) -> ControlOutput:
        est = inp.estimate
        win = inp.reference
        if inp.new_reference or self._window_t_s is None:
            self._window_t_s = inp.time_s
        if win is None or not win.valid or win.positions_ned_m.shape[0] < 2:
            # no reference yet: hold where the vehicle is (a finite one) at zero velocity
            if self._hold is None and all_finite(est.position_ned_m):
                self._hold = np.asarray(est.position_ned_m, dtype=float).copy()
            p = self._hold if self._hold is not None else np.zeros(3)
            v = a = np.zeros(3)
        else:
            self._hold = None
            p, v, a = reference_at(win.positions_ned_m, win.velocities_ned_m_s, self.window_step_s,
                                   inp.time_s - self._window_t_s)
        out = self.cascade.step(est, p, v, a, 0.0, inp.arm_angles_rad, inp.armed)
        return ControlOutput(out.thrust_n, out.torque_nm, out.reference_euler_rad, MODEL_LABEL,
                             attitude_solve_us=out.attitude_time_s * 1e6,
                             position_solve_us=out.position_time_s * 1e6)

    def attitude_step(self, euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray,
                      reference_euler_rad: np.ndarray, arm_angles_rad: np.ndarray) -> ControlOutput:
        q = np.array(euler_to_quaternion(*(float(v) for v in euler_rad)))
        q_sp = np.array(euler_to_quaternion(*(float(v) for v in reference_euler_rad)))
        torque = self.cascade.attitude_step(q, body_rates(euler_rad, euler_rates_rad_s), q_sp, arm_angles_rad)
        return ControlOutput(0.0, torque, np.asarray(reference_euler_rad, dtype=float), MODEL_LABEL,
                             attitude_solve_us=math.nan)

    def formation_commanded(self, name: str) -> None:
        """Nothing: PX4's cascade does not know the formation (only the mixer sees the arms)."""

    def reset(self) -> None:
        """What PX4 does when position control (re)starts: the velocity integral and filter from
        zero. The rate integrals are PX4's in-air trim (CoG offset): they are kept in flight
        and cleared while disarmed (:meth:`PidCascade.step`), as PX4 clears them when landed."""
        self.cascade.velocity.reset()

    def flight_mode_changed(self) -> None:
        """Nothing: every mode of this vehicle is position-controlled, and PX4 keeps the
        velocity integral across a change between such modes."""

    def prepare_next_tick(self) -> None:
        """Nothing: the PID cascade has no work to make ahead."""

    @property
    def model(self) -> str:
        return MODEL_LABEL

    @property
    def solver_failures(self) -> tuple[int, int]:
        return (0, 0)

    @property
    def formation_lead_s(self) -> float:
        return 0.0          # no preview: the servos start a change at once, as PX4's would


__all__ = ["MODEL_LABEL", "PidLaw", "body_rates"]
