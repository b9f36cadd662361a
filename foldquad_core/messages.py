"""Typed, timestamped messages between the SITL (plant side) and the controller.

These are the payloads the HIL link carries; the in-process closed loop passes the
same objects directly, so both paths run identical controller code. Frames: world
NED, body FRD (as MAVLink and PX4). Times are simulation time in microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ActuatorCommand:
    """Controller → SITL: wrench setpoint and arm servo targets (HIL_ACTUATOR_CONTROLS).

    Attributes
    ----------
    time_us : int
        Simulation time of the sensor tick this command answers.
    torque_nm : ndarray, shape (3,)
        Body torque setpoint about the CoG, FRD (roll, pitch, yaw), N·m.
    thrust_n : float
        Collective thrust setpoint, N (along body −z).
    arm_angle_targets_rad : ndarray, shape (4,)
        Servo targets for arms 1..4, rad, in [0, π/2].
    armed : bool
        False stops the motors.
    """

    time_us: int
    torque_nm: np.ndarray
    thrust_n: float
    arm_angle_targets_rad: np.ndarray
    armed: bool = True


@dataclass(frozen=True)
class StateEstimate:
    """SITL → controller: the (noisy) state estimate the controller flies on (ODOMETRY).

    Attributes
    ----------
    time_us : int
        Simulation time, µs.
    position_ned_m : ndarray, shape (3,)
        Body geometric-centre position, world NED, m.
    velocity_ned_m_s : ndarray, shape (3,)
        Velocity, world NED, m/s.
    quaternion_wxyz : ndarray, shape (4,)
        Attitude, body FRD → world NED, Hamilton, scalar first.
    angular_velocity_frd_rad_s : ndarray, shape (3,)
        Body rates, FRD, rad/s.
    """

    time_us: int
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    quaternion_wxyz: np.ndarray
    angular_velocity_frd_rad_s: np.ndarray


@dataclass(frozen=True)
class ActuatorStatus:
    """SITL → controller: measured actuator state (ACTUATOR_OUTPUT_STATUS).

    Attributes
    ----------
    time_us : int
        Simulation time, µs.
    motor_thrust_n : ndarray, shape (4,)
        Actual motor thrusts 1..4 (paper numbering), N.
    arm_angles_rad : ndarray, shape (4,)
        Measured servo angles 1..4, rad.
    """

    time_us: int
    motor_thrust_n: np.ndarray
    arm_angles_rad: np.ndarray


@dataclass(frozen=True)
class ImuSample:
    """SITL → controller: raw sensors (HIL_SENSOR); drives the controller clock.

    Attributes
    ----------
    time_us : int
        Simulation time, µs.
    accel_frd_m_s2 : ndarray, shape (3,)
        Specific force, body FRD, m/s².
    gyro_frd_rad_s : ndarray, shape (3,)
        Angular rate, body FRD, rad/s.
    abs_pressure_hpa : float
        Static pressure, hPa.
    pressure_alt_m : float
        Barometric altitude, m (up).
    temperature_c : float
        Temperature, °C.
    mag_frd_gauss : ndarray, shape (3,), or None
        Magnetic field, body FRD, gauss; None when the sample carries none.
    fields_updated : int or None
        HIL_SENSOR ``fields_updated`` bits of a decoded sample (a sensor that is off has
        its bits clear and NaN values); None for a sample built in process (all valid).
    """

    time_us: int
    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float = 15.0
    mag_frd_gauss: np.ndarray | None = None
    fields_updated: int | None = None


@dataclass(frozen=True)
class GroundTruth:
    """SITL → outside: true vehicle state (HIL_STATE_QUATERNION), for logs and tools.

    Attributes
    ----------
    time_us : int
        Simulation time, µs.
    position_ned_m : ndarray, shape (3,)
        Position, world NED, m.
    velocity_ned_m_s : ndarray, shape (3,)
        Velocity, world NED, m/s.
    quaternion_wxyz : ndarray, shape (4,)
        Attitude, body FRD → world NED, Hamilton, scalar first.
    angular_velocity_frd_rad_s : ndarray, shape (3,)
        Body rates, FRD, rad/s.
    specific_force_frd_m_s2 : ndarray, shape (3,)
        What an ideal accelerometer reads, body FRD, m/s² (hover: (0, 0, −g)).
    """

    time_us: int
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    quaternion_wxyz: np.ndarray
    angular_velocity_frd_rad_s: np.ndarray
    specific_force_frd_m_s2: np.ndarray


@dataclass(frozen=True)
class BatteryStatus:
    """SITL → controller: what the battery monitor measures (BATTERY_STATUS on the HIL link).

    Attributes
    ----------
    time_us : int
        Simulation time, µs.
    voltage_v : float
        Terminal (loaded) pack voltage, V.
    current_a : float
        Pack current, A (≥ 0 while discharging).
    consumed_mah : float
        Charge drawn since start-up, mAh.
    energy_consumed_j : float
        Energy drawn since start-up, J.
    remaining : float
        State of charge, fraction in [0, 1].
    cells : int
        Cells in series.
    """

    time_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    energy_consumed_j: float
    remaining: float
    cells: int
