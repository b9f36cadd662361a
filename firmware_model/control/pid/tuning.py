"""Gains of the PID baseline, declared with PX4's parameter names and PX4's units.

The dataclass defaults are PX4's own (``src/modules/mc_pos_control/multicopter_position_control_gain_params.yaml``,
``..._limits_params.yaml``, ``src/modules/mc_att_control/mc_att_control_params.yaml``,
``src/modules/mc_rate_control/mc_rate_control_params.yaml``; bounds are PX4's ``min``/``max``
where it gives them). ``configs/tuning/pid.yaml`` holds this airframe's tuning
(``tools/tune_pid.py`` measures it; docs/control-pid.md shows the sweep).

PX4's rate-loop gains act on a *normalised* torque (the control allocator's input, −1..1).
:func:`px4_torque_scale_nm` gives the N·m that one normalised unit stands for on a given
allocation, exactly as PX4's ``ControlAllocationPseudoInverse`` normalises its mix: the
pseudo-inverse of the effectiveness (motors as 0..1 of full thrust), roll and pitch columns
scaled by one common factor (the larger of the two RMS column norms over half the motors
that act on the axis), yaw by its column's largest element. For the stock-quadrotor
formation X of this airframe: roll = pitch = 3.19 N·m, yaw = 0.384 N·m per unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foldquad_core.config import CONFIGS_DIR, load_yaml
from foldquad_core.tunables import read_section, tunable, validate

TUNING_FILE_PID = CONFIGS_DIR / "tuning" / "pid.yaml"


@dataclass(frozen=True)
class PositionPidTuning:
    """mc_pos_control: position P, velocity PID (acceleration units), limits."""

    xy_p: float = tunable(0.95, unit="1/s", min=0.0, max=2.0, param="MPC_XY_P",
                          description="horizontal position P: velocity per position error")
    z_p: float = tunable(1.0, unit="1/s", min=0.1, max=1.5, param="MPC_Z_P",
                         description="vertical position P: velocity per position error")
    xy_vel_p_acc: float = tunable(1.8, unit="1/s", min=1.2, max=5.0, param="MPC_XY_VEL_P_ACC",
                                  description="horizontal velocity P: acceleration per velocity error")
    xy_vel_i_acc: float = tunable(0.4, unit="1/s2", min=0.0, max=60.0, param="MPC_XY_VEL_I_ACC",
                                  description="horizontal velocity I: acceleration per velocity integral")
    xy_vel_d_acc: float = tunable(0.2, unit="", min=0.1, max=2.0, param="MPC_XY_VEL_D_ACC",
                                  description="horizontal velocity D (on the measured acceleration)")
    z_vel_p_acc: float = tunable(4.0, unit="1/s", min=2.0, max=15.0, param="MPC_Z_VEL_P_ACC",
                                 description="vertical velocity P: acceleration per velocity error")
    z_vel_i_acc: float = tunable(2.0, unit="1/s2", min=0.2, max=3.0, param="MPC_Z_VEL_I_ACC",
                                 description="vertical velocity I: acceleration per velocity integral")
    z_vel_d_acc: float = tunable(0.0, unit="", min=0.0, max=2.0, param="MPC_Z_VEL_D_ACC",
                                 description="vertical velocity D (on the measured acceleration)")
    xy_vel_max_m_s: float = tunable(12.0, unit="m/s", min=0.0, max=20.0, param="MPC_XY_VEL_MAX",
                                    description="horizontal velocity setpoint limit")
    z_vel_max_up_m_s: float = tunable(3.0, unit="m/s", min=0.5, max=8.0, param="MPC_Z_VEL_MAX_UP",
                                      description="ascent velocity setpoint limit")
    z_vel_max_dn_m_s: float = tunable(1.5, unit="m/s", min=0.5, max=4.0, param="MPC_Z_VEL_MAX_DN",
                                      description="descent velocity setpoint limit")
    tilt_max_rad: float = tunable(math.radians(45.0), unit="deg", degrees=True, min=20.0, max=89.0,
                                  param="MPC_TILTMAX_AIR", description="tilt limit of the thrust vector")
    thrust_min: float = tunable(0.12, unit="norm", min=0.05, max=0.5, param="MPC_THR_MIN",
                                description="collective thrust floor, fraction of the motors' total")
    thrust_max: float = tunable(1.0, unit="norm", min=0.0, max=1.0, min_exclusive=True, param="MPC_THR_MAX",
                                description="collective thrust ceiling, fraction of the motors' total")
    vel_deriv_cutoff_hz: float = tunable(5.0, unit="Hz", min=0.0, max=45.0, param="MPC_VELD_LP",
                                         description="low-pass of the velocity derivative (0 = off)")

    def __post_init__(self) -> None:
        validate(self)
        if self.thrust_min >= self.thrust_max:
            raise ValueError(f"MPC_THR_MIN ({self.thrust_min}) must be below MPC_THR_MAX ({self.thrust_max})")


@dataclass(frozen=True)
class AttitudePTuning:
    """mc_att_control: quaternion attitude P with yaw de-prioritised, rate-setpoint limits."""

    roll_p: float = tunable(4.0, unit="1/s", min=0.0, max=12.0, param="MC_ROLL_P",
                            description="roll attitude P: rate per attitude error")
    pitch_p: float = tunable(4.0, unit="1/s", min=0.0, max=12.0, param="MC_PITCH_P",
                             description="pitch attitude P: rate per attitude error")
    yaw_p: float = tunable(2.8, unit="1/s", min=0.0, max=5.0, param="MC_YAW_P",
                           description="yaw attitude P: rate per attitude error")
    yaw_weight: float = tunable(0.4, unit="", min=0.0, max=1.0, param="MC_YAW_WEIGHT",
                                description="yaw de-prioritised against roll/pitch (0..1)")
    roll_rate_max_rad_s: float = tunable(math.radians(220.0), unit="deg/s", degrees=True, min=0.0, max=1800.0,
                                         param="MC_ROLLRATE_MAX", description="roll rate setpoint limit")
    pitch_rate_max_rad_s: float = tunable(math.radians(220.0), unit="deg/s", degrees=True, min=0.0, max=1800.0,
                                          param="MC_PITCHRATE_MAX", description="pitch rate setpoint limit")
    yaw_rate_max_rad_s: float = tunable(math.radians(200.0), unit="deg/s", degrees=True, min=0.0, max=1800.0,
                                        param="MC_YAWRATE_MAX", description="yaw rate setpoint limit")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class RatePidTuning:
    """mc_rate_control: body-rate PID in PX4's normalised torque units (K scales P, I and D)."""

    roll_rate_p: float = tunable(0.15, unit="norm/(rad/s)", min=0.01, max=0.5, param="MC_ROLLRATE_P",
                                 description="roll rate P")
    roll_rate_i: float = tunable(0.2, unit="norm/rad", min=0.0, max=5.0, param="MC_ROLLRATE_I",
                                 description="roll rate I")
    roll_rate_d: float = tunable(0.003, unit="norm/(rad/s2)", min=0.0, max=0.01, param="MC_ROLLRATE_D",
                                 description="roll rate D (on the measured rate)")
    roll_rate_k: float = tunable(1.0, unit="", min=0.01, max=5.0, param="MC_ROLLRATE_K",
                                 description="roll rate controller gain (scales P, I, D)")
    roll_rate_ff: float = tunable(0.0, unit="norm/(rad/s)", min=0.0, max=1.0, param="MC_ROLLRATE_FF",
                                  description="roll rate feed-forward")
    roll_int_lim: float = tunable(0.3, unit="norm", min=0.0, max=1.0, param="MC_RR_INT_LIM",
                                  description="roll rate integrator limit")
    pitch_rate_p: float = tunable(0.15, unit="norm/(rad/s)", min=0.01, max=0.6, param="MC_PITCHRATE_P",
                                  description="pitch rate P")
    pitch_rate_i: float = tunable(0.2, unit="norm/rad", min=0.0, max=5.0, param="MC_PITCHRATE_I",
                                  description="pitch rate I")
    pitch_rate_d: float = tunable(0.003, unit="norm/(rad/s2)", min=0.0, max=0.01, param="MC_PITCHRATE_D",
                                  description="pitch rate D (on the measured rate)")
    pitch_rate_k: float = tunable(1.0, unit="", min=0.01, max=5.0, param="MC_PITCHRATE_K",
                                  description="pitch rate controller gain (scales P, I, D)")
    pitch_rate_ff: float = tunable(0.0, unit="norm/(rad/s)", min=0.0, max=1.0, param="MC_PITCHRATE_FF",
                                   description="pitch rate feed-forward")
    pitch_int_lim: float = tunable(0.3, unit="norm", min=0.0, max=1.0, param="MC_PR_INT_LIM",
                                   description="pitch rate integrator limit")
    yaw_rate_p: float = tunable(0.2, unit="norm/(rad/s)", min=0.0, max=0.6, param="MC_YAWRATE_P",
                                description="yaw rate P")
    yaw_rate_i: float = tunable(0.1, unit="norm/rad", min=0.0, max=5.0, param="MC_YAWRATE_I",
                                description="yaw rate I")
    yaw_rate_d: float = tunable(0.0, unit="norm/(rad/s2)", min=0.0, max=0.01, param="MC_YAWRATE_D",
                                description="yaw rate D (on the measured rate)")
    yaw_rate_k: float = tunable(1.0, unit="", min=0.01, max=5.0, param="MC_YAWRATE_K",
                                description="yaw rate controller gain (scales P, I, D)")
    yaw_rate_ff: float = tunable(0.0, unit="norm/(rad/s)", min=0.0, max=1.0, param="MC_YAWRATE_FF",
                                 description="yaw rate feed-forward")
    yaw_int_lim: float = tunable(0.3, unit="norm", min=0.0, max=1.0, param="MC_YR_INT_LIM",
                                 description="yaw rate integrator limit")
    dgyro_cutoff_hz: float = tunable(20.0, unit="Hz", min=0.0, max=45.0, param="IMU_DGYRO_CUTOFF",
                                     description="low-pass of the rate derivative, D term (0 = off)")
    yaw_torque_cutoff_hz: float = tunable(2.0, unit="Hz", min=0.0, max=10.0, param="MC_YAW_TQ_CUTOFF",
                                          description="low-pass of the yaw torque setpoint (0 = off)")

    def __post_init__(self) -> None:
        validate(self)

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(P, I, D, FF, integrator limit) per axis (roll, pitch, yaw), K applied as PX4 does."""
        k = np.array([self.roll_rate_k, self.pitch_rate_k, self.yaw_rate_k])
        p = k * np.array([self.roll_rate_p, self.pitch_rate_p, self.yaw_rate_p])
        i = k * np.array([self.roll_rate_i, self.pitch_rate_i, self.yaw_rate_i])
        d = k * np.array([self.roll_rate_d, self.pitch_rate_d, self.yaw_rate_d])
        ff = np.array([self.roll_rate_ff, self.pitch_rate_ff, self.yaw_rate_ff])
        lim = np.array([self.roll_int_lim, self.pitch_int_lim, self.yaw_int_lim])
        return p, i, d, ff, lim


@dataclass(frozen=True)
class PidTuning:
    """The three loops' gains (``PidTuning()`` is PX4's stock tuning; the file is this airframe's)."""

    position: PositionPidTuning = PositionPidTuning()
    attitude: AttitudePTuning = AttitudePTuning()
    rate: RatePidTuning = RatePidTuning()


def load_pid_tuning(path: str | Path = TUNING_FILE_PID) -> PidTuning:
    """Read ``configs/tuning/pid.yaml`` (sections ``position``, ``attitude``, ``rate``).

    Raises
    ------
    ConfigError
        Naming file, key and value, for an unknown key or a bad value.
    """
    sec = load_yaml(path)
    sec.check_known(("position", "attitude", "rate"))
    return PidTuning(PositionPidTuning(**read_section(PositionPidTuning, sec.section("position", {}))),
                     AttitudePTuning(**read_section(AttitudePTuning, sec.section("attitude", {}))),
                     RatePidTuning(**read_section(RatePidTuning, sec.section("rate", {}))))


def px4_torque_scale_nm(allocation: np.ndarray, motor_thrust_max_n: float) -> np.ndarray:
    """N·m per unit of PX4's normalised torque (roll, pitch, yaw) on an allocation matrix.

    Parameters
    ----------
    allocation : ndarray, shape (4, 4)
        M(θ): [T (N), τx, τy, τz (N·m)] = M·f (``foldquad_core.geometry.allocation_matrix``).
    motor_thrust_max_n : float
        Full thrust of one motor, N (PX4's ``CA_ROTORn_CT``: thrust at a command of 1).

    Returns
    -------
    ndarray, shape (3,)
        As PX4's allocator normalises (module docstring): a normalised roll torque of 1 moves
        the motors by the normalised mix column, which produces ``1/scale`` N·m.
    """
    effectiveness = np.asarray(allocation, dtype=float) * motor_thrust_max_n   # motors as 0..1
    mix = np.linalg.pinv(effectiveness)                                       # columns: T, τx, τy, τz
    n_roll = int(np.sum(np.abs(mix[:, 1]) > 1e-3 * np.max(np.abs(mix[:, 1]))))
    n_pitch = int(np.sum(np.abs(mix[:, 2]) > 1e-3 * np.max(np.abs(mix[:, 2]))))
    roll = math.sqrt(float(np.sum(mix[:, 1] ** 2)) / (n_roll / 2.0))
    pitch = math.sqrt(float(np.sum(mix[:, 2] ** 2)) / (n_pitch / 2.0))
    rp = max(roll, pitch)
    yaw = float(np.max(mix[:, 3]))
    return np.array([1.0 / rp, 1.0 / rp, 1.0 / yaw])


__all__ = ["AttitudePTuning", "PidTuning", "PositionPidTuning", "RatePidTuning", "TUNING_FILE_PID",
           "load_pid_tuning", "px4_torque_scale_nm"]
