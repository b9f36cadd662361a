"""Typed, timestamped messages between the SITL (plant side) and the controller.

These are the payloads the HIL link carries; the in-process closed loop passes the
same objects directly, so both paths run identical controller code. Frames: world
NED, body FRD (as MAVLink and PX4). Times are simulation time in microseconds.
"""

from __future__ import annotations

import math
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

    The IMU sits at the body's geometric centre (GC), axes FRD: when the arms fold the CoG
    moves away from it and the accelerometer reads the lever-arm terms too
    (:mod:`foldquad_sitl.lever_arm`). :meth:`baro` and :meth:`mag` split the sample into the
    typed measurements an estimator fuses.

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

    @property
    def has_imu(self) -> bool:
        """Accelerometer and gyro both present and finite (a sensor that is off reads NaN)."""
        a, g = self.accel_frd_m_s2, self.gyro_frd_rad_s
        # one float sum: NaN or inf anywhere makes it non-finite (the per-tick path: ~1 µs)
        return math.isfinite(float(a[0]) + float(a[1]) + float(a[2]) + float(g[0]) + float(g[1]) + float(g[2]))

    def baro(self) -> "BaroSample | None":
        """The barometer part of this sample, or None when absent (bits clear, NaN)."""
        p, alt = float(self.abs_pressure_hpa), float(self.pressure_alt_m)
        if not math.isfinite(p + alt):
            return None
        return BaroSample(self.time_us, p, alt, float(self.temperature_c))

    def mag(self) -> "MagSample | None":
        """The magnetometer part of this sample, or None when the sample carries none."""
        m = self.mag_frd_gauss
        if m is None or not math.isfinite(float(m[0]) + float(m[1]) + float(m[2])):
            return None
        return MagSample(self.time_us, m)


@dataclass(frozen=True)
class BaroSample:
    """Barometer reading (part of HIL_SENSOR).

    Attributes
    ----------
    time_us : int
        Time of validity, simulation µs.
    abs_pressure_hpa : float
        Static pressure, hPa.
    pressure_alt_m : float
        ISA pressure altitude (up), m: not referenced to home; an estimator references it
        to its first reading (a turn-on offset of the sensor stays in it).
    temperature_c : float
        °C.
    """

    time_us: int
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float = 15.0


@dataclass(frozen=True)
class MagSample:
    """Magnetometer reading (part of HIL_SENSOR).

    Attributes
    ----------
    time_us : int
        Time of validity, simulation µs.
    field_frd_gauss : ndarray, shape (3,)
        Magnetic field, body FRD, gauss (earth field + hard-iron bias + noise).
    """

    time_us: int
    field_frd_gauss: np.ndarray


#: GPS_FIX_TYPE values (MAVLink common.xml) a GpsFix can carry.
GPS_FIX_NONE = 1
GPS_FIX_2D = 2
GPS_FIX_3D = 3


@dataclass(frozen=True)
class GpsFix:
    """SITL → controller: one GNSS receiver solution (HIL_GPS).

    Attributes
    ----------
    time_us : int
        Time of validity (the receiver's measurement epoch), simulation µs. The fix arrives
        ``received_us − time_us`` later (the receiver's latency, ``sitl.gps.latency_ms``).
    fix_type : int
        GPS_FIX_TYPE (0/1 no fix, 2 2D, 3 3D, …); only ≥ 3 carries a usable position.
    lat_deg, lon_deg : float
        WGS-84, degrees (1e-7° on the wire).
    alt_m : float
        Altitude above mean sea level, m (mm on the wire).
    position_ned_m : ndarray, shape (3,)
        The same position in the local NED frame about the home position
        (``sitl.home``), m.
    velocity_ned_m_s : ndarray, shape (3,)
        Velocity, world NED, m/s (cm/s on the wire).
    eph_m, epv_m : float or None
        The receiver's 1-σ horizontal / vertical position accuracy, m (None: unknown).
    satellites_visible : int
        255 = unknown.
    received_us : int or None
        Simulation time of the tick that delivered it (None for a fix built in process
        before delivery).
    """

    time_us: int
    fix_type: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    eph_m: float | None
    epv_m: float | None
    satellites_visible: int = 255
    received_us: int | None = None


@dataclass(frozen=True)
class MocapPose:
    """SITL → controller: one motion-capture pose of the body (VISION_POSITION_ESTIMATE).

    Attributes
    ----------
    time_us : int
        Time of validity (the camera exposure), simulation µs; it arrives
        ``sitl.mocap.latency_ms`` later.
    position_ned_m : ndarray, shape (3,)
        Geometric-centre position, world NED, m.
    quaternion_wxyz : ndarray, shape (4,)
        Attitude, body FRD → world NED (unit; roll/pitch/yaw on the wire).
    position_std_m : float or None
        1-σ position noise per axis the system reports, m (None: unknown).
    attitude_std_rad : float or None
        1-σ attitude noise per axis the system reports, rad (None: unknown).
    reset_counter : int
        Incremented by the sender when its frame jumps (0..255).
    received_us : int or None
        Simulation time of the tick that delivered it.
    """

    time_us: int
    position_ned_m: np.ndarray
    quaternion_wxyz: np.ndarray
    position_std_m: float | None
    attitude_std_rad: float | None
    reset_counter: int = 0
    received_us: int | None = None


@dataclass(frozen=True)
class SensorFrame:
    """Everything an onboard estimator gets at one controller tick, typed.

    Built by the controller process from the HIL messages of one tick
    (:class:`firmware_model.sensor_inbox.SensorInbox`), and in process by the SITL's
    sensor suite (:class:`foldquad_sitl.sensor_suite.SensorSuite`): the same objects
    either way.

    Attributes
    ----------
    time_us : int
        The tick (the HIL_SENSOR that drives the clock), simulation µs.
    imu : ImuSample or None
        This tick's IMU sample at the GC (None when accelerometer or gyro is absent).
    baro : BaroSample or None
    mag : MagSample or None
    gps : tuple of GpsFix
        Fixes delivered since the previous frame, oldest first (usually 0 or 1).
    mocap : tuple of MocapPose
        Poses delivered since the previous frame, oldest first.
    arm_angles_rad : ndarray, shape (4,), or None
        Measured servo angles 1..4 (ACTUATOR_OUTPUT_STATUS), rad: the CoG offset of the
        lever arm follows them (``foldquad_core.geometry``).
    """

    time_us: int
    imu: ImuSample | None
    baro: BaroSample | None
    mag: MagSample | None
    gps: tuple = ()
    mocap: tuple = ()
    arm_angles_rad: np.ndarray | None = None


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
