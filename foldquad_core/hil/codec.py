"""Typed payloads ↔ MAVLink HIL messages: the only place that knows the wire mapping.

Everything here is a pure function: typed payload (``foldquad_core.messages``) in, pymavlink
message object out, or the reverse. Framing, sequence numbers and sockets live in
:mod:`foldquad_core.hil.stream`; the field-by-field contract is written up in
``docs/mavlink.md``.

SITL → FC (PX4 simulator conventions):

=======================  ====  ==========================================================
message                  id    payload
=======================  ====  ==========================================================
HIL_SENSOR               107   :class:`~foldquad_core.messages.ImuSample`; ``time_usec`` is sim
                               time; sensor ``id`` 0 drives the controller clock
ODOMETRY                 331   :class:`~foldquad_core.messages.StateEstimate`; pose in
                               LOCAL_NED, twist in BODY_FRD (the spec puts the velocity in
                               ``child_frame_id``, so the NED velocity is rotated here)
ACTUATOR_OUTPUT_STATUS   375   :class:`~foldquad_core.messages.ActuatorStatus`; ``actuator[0..3]``
                               motor thrusts N, ``[4..7]`` arm angles rad, rest 0.0
HIL_STATE_QUATERNION     115   :class:`GroundTruth`, lat/lon/alt about a
                               :class:`~foldquad_core.geo.HomePosition` (foldquad_core.geo)
HEARTBEAT                0     :func:`encode_heartbeat`
BATTERY_STATUS           147   :class:`~foldquad_core.messages.BatteryStatus` (the SITL's
                               battery monitor, ``sitl.battery.status_rate_hz``)
HIL_GPS                  113   :class:`~foldquad_core.messages.GpsFix`; ``time_usec`` is the
                               fix's time of validity (it arrives ``sitl.gps.latency_ms``
                               later); eph/epv cm = the receiver's 1-σ accuracy (as PX4 reads)
VISION_POSITION_ESTIMATE 102   :class:`~foldquad_core.messages.MocapPose` (motion capture, the
                               message PX4's EKF2 fuses as external vision); ``usec`` = time
                               of validity; covariance diagonal = the reported variances
=======================  ====  ==========================================================

FC → SITL: HIL_ACTUATOR_CONTROLS (93), :class:`~foldquad_core.messages.ActuatorCommand`
normalised with :class:`HilLinkScaling`; :func:`decode_actuator_controls` is the single
saturation point and never produces a non-finite command.

The per-tick decoders (:func:`decode_hil_sensor`, :func:`decode_odometry`,
:func:`decode_actuator_status`, :func:`decode_actuator_controls`) take the pymavlink message or
its :class:`~foldquad_core.hil.stream.WireRecord` (the framer's unpacked payload, read by field
position): the same checks on the same values, the same result or error (:data:`RECORD_IDS`).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section
from foldquad_core.constants import STANDARD_GRAVITY_M_S2
from foldquad_core.geo import MAX_HOME_LATITUDE_DEG, HomePosition, global_to_ned, ned_to_global
from foldquad_core.attitude import euler_to_quaternion, quaternion_to_euler
from foldquad_core.messages import (GPS_FIX_3D, ActuatorCommand, ActuatorStatus, BatteryStatus,  # noqa: F401 (GroundTruth re-exported)
                                    GpsFix, GroundTruth, ImuSample, MocapPose, StateEstimate)

from foldquad_core.mavlink2 import mavlink2
from foldquad_core.hil.stream import wire_layout, wire_record_class

# --- HIL_SENSOR.fields_updated bits (HIL_SENSOR_UPDATED_FLAGS in common.xml) -------------
#: xacc | yacc | zacc (bits 0..2).
FIELDS_ACCEL = 0x7
#: xgyro | ygyro | zgyro (bits 3..5).
FIELDS_GYRO = 0x38
#: xmag | ymag | zmag (bits 6..8): set only when a magnetometer value is filled.
FIELDS_MAG = 0x1C0
#: abs_pressure (0x200) | pressure_alt (0x800) | temperature (0x1000); diff_pressure
#: (0x400, airspeed) is not simulated and its bit stays clear.
FIELDS_BARO = 0x1A00

#: HIL_ACTUATOR_CONTROLS channel layout.
CH_TORQUE = (0, 1, 2)
CH_THRUST = 3
CH_SERVO = (4, 5, 6, 7)
#: Channels 0..7 carry data; 8..15 are sent as 0.0.
N_USED_CHANNELS = 8

#: ACTUATOR_OUTPUT_STATUS.active: outputs 0..7 (four motors, four servos) are in use.
ACTUATOR_STATUS_ACTIVE_MASK = 0xFF


_INT16_MIN, _INT16_MAX = -32768, 32767
_UINT16_MAX = 65535
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
# Diagonal positions of a 6×6 symmetric matrix stored as its row-major upper triangle
# (21 floats, the layout of ODOMETRY.pose_covariance / velocity_covariance).
_COV_DIAGONAL_INDEX = (0, 6, 11, 15, 18, 20)
# ACTUATOR_OUTPUT_STATUS.actuator[8..31] (immutable: concatenated, never changed)
_ZEROS_24 = (0.0,) * 24


#: The messages the vehicle processes receive every tick, decoded from their WireRecord too
#: (``MavlinkStream(records=RECORD_IDS)``: no message object per message).
RECORD_IDS = (mavlink2.MAVLINK_MSG_ID_HIL_SENSOR, mavlink2.MAVLINK_MSG_ID_ODOMETRY,
              mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)


def _field_reader(msg_id: int, names: tuple[str, ...]):
    """``read(m)``: the fields ``names`` of message ``msg_id``, in that order, from the pymavlink
    message or its WireRecord (by position, :func:`wire_layout`)."""
    record = wire_record_class(msg_id)
    layout = wire_layout(mavlink2.mavlink_map[msg_id])
    from_record = operator.itemgetter(*(layout[n] for n in names))
    from_message = operator.attrgetter(*names)

    def read(m) -> tuple:
        return from_record(m) if type(m) is record else from_message(m)

    return read


_sensor_fields = _field_reader(mavlink2.MAVLINK_MSG_ID_HIL_SENSOR, (
    "id", "fields_updated", "time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag",
    "abs_pressure", "pressure_alt", "temperature"))
_odometry_fields = _field_reader(mavlink2.MAVLINK_MSG_ID_ODOMETRY, (
    "frame_id", "child_frame_id", "time_usec", "x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed",
    "yawspeed", "q"))
_status_fields = _field_reader(mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, ("active", "actuator", "time_usec"))
_controls_fields = _field_reader(mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
                                 ("controls", "time_usec", "mode", "flags"))


class HilDecodeError(ValueError):
    """A received HIL message cannot be turned into a typed payload.

    Raised for non-finite values, wrong frames or missing ``fields_updated`` bits. The
    caller counts it and drops the message; nothing half-decoded is returned.
    """


# ======================================================================================
# Parameters
# ======================================================================================
@dataclass(frozen=True)
class HilLinkScaling:
    """Normalisation of HIL_ACTUATOR_CONTROLS (both ends must use the same values).

    Attributes
    ----------
    torque_max_nm : tuple of 3 float
        Per-axis torque that maps to ±1.0 (roll, pitch, yaw, FRD), N·m, > 0.
    thrust_max_n : float
        Collective thrust that maps to 1.0, N, > 0.
    servo_min_rad, servo_max_rad : float
        Arm angles that map to −1.0 and +1.0, rad (default 0 and π/2: −1 ↔ 0°, +1 ↔ 90°).
    """

    torque_max_nm: tuple[float, float, float]
    thrust_max_n: float
    servo_min_rad: float = 0.0
    servo_max_rad: float = math.pi / 2

    def __post_init__(self) -> None:
        tq = tuple(float(x) for x in self.torque_max_nm)
        if len(tq) != 3 or not all(math.isfinite(x) and x > 0.0 for x in tq):
            raise ValueError(f"torque_max_nm must be 3 finite values > 0, got {self.torque_max_nm!r}")
        object.__setattr__(self, "torque_max_nm", tq)
        if not (math.isfinite(self.thrust_max_n) and self.thrust_max_n > 0.0):
            raise ValueError(f"thrust_max_n must be finite and > 0, got {self.thrust_max_n!r}")
        if not (math.isfinite(self.servo_min_rad) and math.isfinite(self.servo_max_rad)
                and self.servo_max_rad > self.servo_min_rad):
            raise ValueError("servo range must be finite with servo_max_rad > servo_min_rad, got "
                             f"{self.servo_min_rad!r}..{self.servo_max_rad!r}")

    @classmethod
    def from_section(cls, section: Section) -> "HilLinkScaling":
        """Read ``torque_max_nm: [x, y, z]``, ``thrust_max_n`` and ``servo_range_deg: [lo, hi]``.

        ``servo_range_deg`` is optional (default ``[0, 90]``). Errors are
        :class:`~foldquad_core.config.ConfigError` naming the file and key.
        """
        section.check_known(("torque_max_nm", "thrust_max_n", "servo_range_deg"))
        torque = section.floats("torque_max_nm", 3, min=0.0, min_exclusive=True)
        thrust = section.float("thrust_max_n", min=0.0, min_exclusive=True)
        lo, hi = section.floats("servo_range_deg", 2, [0.0, 90.0], min=-360.0, max=360.0)
        if hi <= lo:
            raise section.error("servo_range_deg", [lo, hi], "upper end must exceed lower end")
        return cls((torque[0], torque[1], torque[2]), thrust, math.radians(lo), math.radians(hi))


def home_from_section(section: Section) -> HomePosition:
    """The NED origin of HIL_STATE_QUATERNION from a ``home`` section (``lat_deg``, ``lon_deg``,
    ``alt_m`` AMSL): a :class:`~foldquad_core.geo.HomePosition` (ConfigError on bad values)."""
    section.check_known(("lat_deg", "lon_deg", "alt_m"))
    return HomePosition(section.float("lat_deg", min=-MAX_HOME_LATITUDE_DEG, max=MAX_HOME_LATITUDE_DEG),
                        section.float("lon_deg", min=-180.0, max=180.0),
                        section.float("alt_m", min=-1000.0, max=100_000.0))


@dataclass(frozen=True)
class EstimateNoiseStd:
    """1-σ noise of the state estimate, written as variances into ODOMETRY covariances.

    Attributes
    ----------
    position_m : tuple of 3 float
        x, y, z (NED), m.
    attitude_rad : tuple of 3 float
        roll, pitch, yaw, rad.
    velocity_m_s : tuple of 3 float
        vx, vy, vz, m/s. Written unrotated into the BODY_FRD twist covariance: exact for
        equal σ on the three axes, a diagonal approximation otherwise.
    angular_velocity_rad_s : tuple of 3 float
        Body rates, rad/s.
    """

    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]

    def __post_init__(self) -> None:
        for name in ("position_m", "attitude_rad", "velocity_m_s", "angular_velocity_rad_s"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"{name} must be 3 finite values >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    def pose_variances(self) -> tuple[float, ...]:
        """Diagonal of the pose covariance (x, y, z, roll, pitch, yaw), m² and rad²."""
        return tuple(s * s for s in self.position_m + self.attitude_rad)

    def twist_variances(self) -> tuple[float, ...]:
        """Diagonal of the twist covariance (vx, vy, vz, p, q, r), m²/s² and rad²/s²."""
        return tuple(s * s for s in self.velocity_m_s + self.angular_velocity_rad_s)


# ======================================================================================
# Extra typed payloads of the link
# ======================================================================================
@dataclass(frozen=True)
class DecodedActuators:
    """Result of :func:`decode_actuator_controls`.

    Attributes
    ----------
    command : ActuatorCommand
        Finite, saturated command, SI units.
    clamped : int
        Number of channels 0..7 that were outside their range and were saturated.
    rejected : int
        Number of channels 0..7 that were non-finite and were replaced by the previous
        command's value.
    clamped_mask, rejected_mask : int
        Same information per channel: bit i set ↔ ``controls[i]`` clamped / rejected.
    lockstep : bool
        ``flags`` bit 0 (HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP).
    """

    command: ActuatorCommand
    clamped: int
    rejected: int
    clamped_mask: int
    rejected_mask: int
    lockstep: bool


# ======================================================================================
# Small frame helpers (pure, float math: these run several times per tick)
# ======================================================================================
def _unit_quaternion(q: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (math.isfinite(n) and n > 0.5):
        # a quaternion this far from unit length is a bug upstream, not noise
        raise ValueError(f"quaternion norm {n!r} is not close to 1: {tuple(q)!r}")
    return (w / n, x / n, y / n, z / n)


def rotate_body_to_world(q_wxyz: Sequence[float], v_body: Sequence[float]) -> tuple[float, float, float]:
    """Rotate a body-FRD vector into world NED: ``v_n = R(q) · v_b``.

    Parameters
    ----------
    q_wxyz : sequence of 4 float
        Unit quaternion body FRD → world NED, scalar first.
    v_body : sequence of 3 float
        Vector in body FRD.

    Returns
    -------
    tuple of 3 float
        The vector in world NED.
    """
    w, x, y, z = q_wxyz
    vx, vy, vz = float(v_body[0]), float(v_body[1]), float(v_body[2])
    # v' = v + 2w(u×v) + 2u×(u×v), u = (x, y, z): cheaper than building R
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def rotate_world_to_body(q_wxyz: Sequence[float], v_world: Sequence[float]) -> tuple[float, float, float]:
    """Rotate a world-NED vector into body FRD: ``v_b = R(q)ᵀ · v_n`` (shapes as above)."""
    w, x, y, z = q_wxyz
    return rotate_body_to_world((w, -x, -y, -z), v_world)


def _finite(*values: float) -> bool:
    # one C-level sum is ~5x cheaper than a per-value isfinite loop; NaN/inf anywhere makes
    # the sum non-finite, and only then is each value checked (a sum can also overflow)
    if math.isfinite(sum(values)):
        return True
    return all(math.isfinite(v) for v in values)


def _require_finite(what: str, values: Sequence[float]) -> None:
    if not _finite(*values):
        raise ValueError(f"{what} must be finite, got {tuple(values)!r}")


def _clip_int(v: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(round(v))))


# ======================================================================================
# SITL → FC
# ======================================================================================
def encode_hil_sensor(imu: ImuSample, *, sensor_id: int = 0,
                      mag_frd_gauss: Sequence[float] | None = None) -> mavlink2.MAVLink_hil_sensor_message:
    """ImuSample → HIL_SENSOR (107).

    Parameters
    ----------
    imu : ImuSample
        Sim-time stamped IMU and baro sample (must be finite).
    sensor_id : int
        HIL_SENSOR ``id``; only 0 drives the controller clock.
    mag_frd_gauss : sequence of 3 float, optional
        Magnetic field, body FRD, gauss. When given, the mag fields are filled and
        ``FIELDS_MAG`` is set; otherwise they are 0.0 and their bits stay clear.

    Raises
    ------
    ValueError
        A non-finite input value.
    """
    a, g = imu.accel_frd_m_s2, imu.gyro_frd_rad_s
    return hil_sensor_message(int(imu.time_us), (float(a[0]), float(a[1]), float(a[2])),
                              (float(g[0]), float(g[1]), float(g[2])), float(imu.abs_pressure_hpa),
                              float(imu.pressure_alt_m), float(imu.temperature_c),
                              sensor_id=sensor_id, mag_frd_gauss=mag_frd_gauss)


def hil_sensor_message(time_us: int, accel_frd_m_s2: tuple[float, float, float],
                       gyro_frd_rad_s: tuple[float, float, float], abs_pressure_hpa: float,
                       pressure_alt_m: float, temperature_c: float, *, sensor_id: int = 0,
                       mag_frd_gauss: Sequence[float] | None = None,
                       omit: int = 0) -> mavlink2.MAVLink_hil_sensor_message:
    """:func:`encode_hil_sensor` from plain floats (the SITL's per-tick path; same message).

    ``omit`` = ``FIELDS_*`` bits of sensors that are off (an injected fault): their
    fields are sent as 0.0 with their ``fields_updated`` bits clear.

    Raises
    ------
    ValueError
        A non-finite input value.
    """
    return mavlink2.MAVLink_hil_sensor_message(*hil_sensor_args(time_us, accel_frd_m_s2, gyro_frd_rad_s,
        abs_pressure_hpa, pressure_alt_m, temperature_c, sensor_id=sensor_id, mag_frd_gauss=mag_frd_gauss,
        omit=omit))


def hil_sensor_args(time_us: int, accel_frd_m_s2: tuple[float, float, float],
                    gyro_frd_rad_s: tuple[float, float, float], abs_pressure_hpa: float,
                    pressure_alt_m: float, temperature_c: float, *, sensor_id: int = 0,
                    mag_frd_gauss: Sequence[float] | None = None,
                    omit: int = 0) -> tuple:
    """The constructor arguments of :func:`hil_sensor_message`'s message (every field, in its class's
    ``fieldnames`` order): ``MavlinkFramer.encode_args`` frames them without building it (the
    SITL's per-tick path). Same arguments, same errors."""
    a, g = accel_frd_m_s2, gyro_frd_rad_s
    if omit:
        z3 = (0.0, 0.0, 0.0)
        a = z3 if omit & FIELDS_ACCEL else a
        g = z3 if omit & FIELDS_GYRO else g
        if omit & FIELDS_BARO:
            abs_pressure_hpa = pressure_alt_m = temperature_c = 0.0
        if omit & FIELDS_MAG:
            mag_frd_gauss = None
    values = (a[0], a[1], a[2], g[0], g[1], g[2], abs_pressure_hpa, pressure_alt_m, temperature_c)
    _require_finite("ImuSample", values)
    fields = (FIELDS_ACCEL | FIELDS_GYRO | FIELDS_BARO) & ~omit
    mx = my = mz = 0.0
    if mag_frd_gauss is not None:
        mx, my, mz = (float(mag_frd_gauss[0]), float(mag_frd_gauss[1]), float(mag_frd_gauss[2]))
        _require_finite("mag_frd_gauss", (mx, my, mz))
        fields |= FIELDS_MAG
    return (
        time_us, values[0], values[1], values[2], values[3], values[4], values[5],
        mx, my, mz, values[6], 0.0, values[7], values[8], fields, int(sensor_id))


def decode_hil_sensor(msg: mavlink2.MAVLink_hil_sensor_message, *, expected_sensor_id: int = 0) -> ImuSample:
    """HIL_SENSOR (the message or its WireRecord) → ImuSample.

    A sensor group whose ``fields_updated`` bits are not all set (accel, gyro, mag, baro)
    is *absent* from the sample: NaN values (``mag_frd_gauss`` None), so that a sensor
    that failed off still lets the sample drive the clock and shows in ``fields_updated``.

    Raises
    ------
    HilDecodeError
        Sensor id other than ``expected_sensor_id``, or a non-finite value in a field
        flagged as updated.
    """
    (sensor_id, f, time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag,
     abs_pressure, pressure_alt, temperature) = _sensor_fields(msg)
    if sensor_id != expected_sensor_id:
        raise HilDecodeError(f"HIL_SENSOR id {sensor_id} (expected {expected_sensor_id})")
    f = int(f)
    nan3 = (math.nan, math.nan, math.nan)
    acc = (xacc, yacc, zacc) if f & FIELDS_ACCEL == FIELDS_ACCEL else nan3
    gyr = (xgyro, ygyro, zgyro) if f & FIELDS_GYRO == FIELDS_GYRO else nan3
    has_baro = f & FIELDS_BARO == FIELDS_BARO
    baro = (abs_pressure, pressure_alt, temperature) if has_baro else (math.nan,) * 3
    mag = (xmag, ymag, zmag) if f & FIELDS_MAG == FIELDS_MAG else None
    if ((f & FIELDS_ACCEL == FIELDS_ACCEL and not _finite(*acc))
            or (f & FIELDS_GYRO == FIELDS_GYRO and not _finite(*gyr))
            or (has_baro and not _finite(*baro)) or (mag is not None and not _finite(*mag))):
        raise HilDecodeError("HIL_SENSOR carries a non-finite value in an updated field")
    return ImuSample(
        time_us=int(time_usec),
        accel_frd_m_s2=np.array(acc),
        gyro_frd_rad_s=np.array(gyr),
        abs_pressure_hpa=float(baro[0]),
        pressure_alt_m=float(baro[1]),
        temperature_c=float(baro[2]),
        mag_frd_gauss=None if mag is None else np.array(mag),
        fields_updated=f,
    )


def _covariance(diagonal: Sequence[float] | None) -> list[float]:
    cov = [0.0] * 21
    if diagonal is None:
        cov[0] = math.nan  # the spec's "unknown" marker
        return cov
    for k, v in zip(_COV_DIAGONAL_INDEX, diagonal):
        cov[k] = float(v)
    return cov


def encode_odometry(est: StateEstimate, *, noise_std: EstimateNoiseStd | None = None,
                    reset_counter: int = 0, quality_percent: int = 100,
                    estimator_type: int = mavlink2.MAV_ESTIMATOR_TYPE_MOCAP,
                    ) -> mavlink2.MAVLink_odometry_message:
    """StateEstimate → ODOMETRY (331).

    Pose in ``frame_id`` = MAV_FRAME_LOCAL_NED; twist in ``child_frame_id`` =
    MAV_FRAME_BODY_FRD, so the NED velocity is rotated into the body with the message's
    own (normalised) quaternion; body rates are FRD already.

    Parameters
    ----------
    est : StateEstimate
        Estimate to send (must be finite; the quaternion is normalised).
    noise_std : EstimateNoiseStd, optional
        Configured noise; its variances fill the covariance diagonals. ``None`` sends
        "unknown" (first element NaN, as the spec says).
    reset_counter : int
        Incremented by the caller whenever the estimate jumps (0..255).
    quality_percent : int
        1..100 (0 = unknown, −1 = failed).
    estimator_type : int
        MAV_ESTIMATOR_TYPE; default MOCAP (6): truth plus configured noise behaves like
        an external motion-capture system.

    Raises
    ------
    ValueError
        Non-finite input or a quaternion far from unit length.
    """
    p, v, w = est.position_ned_m, est.velocity_ned_m_s, est.angular_velocity_frd_rad_s
    q = est.quaternion_wxyz
    pose_cov, twist_cov = odometry_covariances(noise_std)
    return odometry_message(int(est.time_us), (float(p[0]), float(p[1]), float(p[2])),
                            (float(v[0]), float(v[1]), float(v[2])),
                            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                            (float(w[0]), float(w[1]), float(w[2])), pose_cov, twist_cov,
                            reset_counter=reset_counter, quality_percent=quality_percent,
                            estimator_type=estimator_type)


def odometry_covariances(noise_std: EstimateNoiseStd | None) -> tuple[list[float], list[float]]:
    """ODOMETRY ``pose_covariance`` and ``velocity_covariance`` (21 floats each) for a noise.

    ``None`` gives the spec's "unknown" marker (first element NaN). A sender with a fixed
    noise computes these once and passes them to :func:`odometry_message`.
    """
    return (_covariance(None if noise_std is None else noise_std.pose_variances()),
            _covariance(None if noise_std is None else noise_std.twist_variances()))


def odometry_message(time_us: int, position_ned_m: tuple[float, float, float],
                     velocity_ned_m_s: tuple[float, float, float],
                     quaternion_wxyz: tuple[float, float, float, float],
                     rates_frd_rad_s: tuple[float, float, float], pose_covariance: list[float],
                     velocity_covariance: list[float], *, reset_counter: int = 0,
                     quality_percent: int = 100,
                     estimator_type: int = mavlink2.MAV_ESTIMATOR_TYPE_MOCAP,
                     ) -> mavlink2.MAVLink_odometry_message:
    """:func:`encode_odometry` from plain floats and precomputed covariances (same message).

    The covariance lists are referenced by the message, not copied: do not change them
    while it is alive.

    Raises
    ------
    ValueError
        Non-finite input or a quaternion far from unit length.
    """
    return mavlink2.MAVLink_odometry_message(*odometry_args(time_us, position_ned_m, velocity_ned_m_s,
        quaternion_wxyz, rates_frd_rad_s, pose_covariance, velocity_covariance, reset_counter=reset_counter,
        quality_percent=quality_percent, estimator_type=estimator_type))


def odometry_args(time_us: int, position_ned_m: tuple[float, float, float],
                  velocity_ned_m_s: tuple[float, float, float],
                  quaternion_wxyz: tuple[float, float, float, float],
                  rates_frd_rad_s: tuple[float, float, float], pose_covariance: list[float],
                  velocity_covariance: list[float], *, reset_counter: int = 0,
                  quality_percent: int = 100,
                  estimator_type: int = mavlink2.MAV_ESTIMATOR_TYPE_MOCAP,
                  ) -> tuple:
    """The constructor arguments of :func:`odometry_message`'s message (every field, in its class's
    ``fieldnames`` order): ``MavlinkFramer.encode_args`` frames them without building it (the
    SITL's per-tick path). Same arguments, same errors."""
    pos, vel, rate = position_ned_m, velocity_ned_m_s, rates_frd_rad_s
    _require_finite("StateEstimate", pos + vel + rate)
    q = _unit_quaternion(quaternion_wxyz)
    vb = rotate_world_to_body(q, vel)
    return (
        time_us, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
        pos[0], pos[1], pos[2], list(q), vb[0], vb[1], vb[2], rate[0], rate[1], rate[2],
        pose_covariance, velocity_covariance,
        int(reset_counter) & 0xFF, int(estimator_type), int(quality_percent))


def decode_odometry(msg: mavlink2.MAVLink_odometry_message) -> StateEstimate:
    """ODOMETRY (the message or its WireRecord) → StateEstimate (velocity back in world NED).

    Accepts ``frame_id`` LOCAL_NED with ``child_frame_id`` BODY_FRD (rotated with the
    message quaternion) or LOCAL_NED (taken as is).

    Raises
    ------
    HilDecodeError
        Other frames, non-finite values, or a quaternion far from unit length.
    """
    frame_id, child_frame_id, time_usec, x, y, z, vx, vy, vz, p, q_rate, r, q_wire = _odometry_fields(msg)
    if frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
        raise HilDecodeError(f"ODOMETRY frame_id {frame_id} (expected MAV_FRAME_LOCAL_NED=1)")
    if child_frame_id not in (mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_LOCAL_NED):
        raise HilDecodeError(f"ODOMETRY child_frame_id {child_frame_id} "
                             "(expected MAV_FRAME_BODY_FRD=12 or MAV_FRAME_LOCAL_NED=1)")
    if not _finite(x, y, z, vx, vy, vz, p, q_rate, r):
        raise HilDecodeError("ODOMETRY carries a non-finite value")
    try:
        q = _unit_quaternion(q_wire)
    except ValueError as exc:
        raise HilDecodeError(f"ODOMETRY {exc}") from None
    vel = (vx, vy, vz)
    if child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
        vel = rotate_body_to_world(q, vel)
    return StateEstimate(
        time_us=int(time_usec),
        position_ned_m=np.array((x, y, z)),
        velocity_ned_m_s=np.array(vel),
        quaternion_wxyz=np.array(q),
        angular_velocity_frd_rad_s=np.array((p, q_rate, r)),
    )


def odometry_variances(msg: mavlink2.MAVLink_odometry_message) -> tuple[np.ndarray, np.ndarray] | None:
    """Diagonals of ODOMETRY's pose and twist covariances, or None if marked unknown.

    Returns
    -------
    (pose_var, twist_var) : pair of ndarray, shape (6,)
        (x, y, z, roll, pitch, yaw) in m², rad² and (vx, vy, vz, p, q, r) in m²/s², rad²/s².
    """
    if not (math.isfinite(msg.pose_covariance[0]) and math.isfinite(msg.velocity_covariance[0])):
        return None
    return (np.array([msg.pose_covariance[k] for k in _COV_DIAGONAL_INDEX]),
            np.array([msg.velocity_covariance[k] for k in _COV_DIAGONAL_INDEX]))


def encode_actuator_status(status: ActuatorStatus) -> mavlink2.MAVLink_actuator_output_status_message:
    """ActuatorStatus → ACTUATOR_OUTPUT_STATUS (375).

    ``actuator[0..3]`` = motor thrusts 1..4, N; ``actuator[4..7]`` = measured arm angles
    1..4, rad; ``actuator[8..31]`` = 0.0; ``active`` = 0xFF.

    Raises
    ------
    ValueError
        A non-finite thrust or angle (the message must never carry NaN).
    """
    return actuator_status_message(int(status.time_us), [float(x) for x in status.motor_thrust_n],
                                   [float(x) for x in status.arm_angles_rad])


def actuator_status_message(time_us: int, motor_thrust_n: Sequence[float], arm_angles_rad: Sequence[float],
                            ) -> mavlink2.MAVLink_actuator_output_status_message:
    """:func:`encode_actuator_status` from plain floats (4 thrusts, 4 angles; same message).

    Raises
    ------
    ValueError
        Not 4 + 4 values, or a non-finite one.
    """
    return mavlink2.MAVLink_actuator_output_status_message(*actuator_status_args(time_us, motor_thrust_n,
        arm_angles_rad))


def actuator_status_args(time_us: int, motor_thrust_n: Sequence[float], arm_angles_rad: Sequence[float],
                         ) -> tuple:
    """The constructor arguments of :func:`actuator_status_message`'s message (every field, in its class's
    ``fieldnames`` order): ``MavlinkFramer.encode_args`` frames them without building it (the
    SITL's per-tick path). Same arguments, same errors."""
    values = [*motor_thrust_n, *arm_angles_rad]
    if len(values) != 8:
        raise ValueError(f"ActuatorStatus needs 4 thrusts and 4 angles, got {len(values)} values")
    _require_finite("ActuatorStatus", values)
    values += _ZEROS_24
    return (time_us, ACTUATOR_STATUS_ACTIVE_MASK, values)


def decode_actuator_status(msg: mavlink2.MAVLink_actuator_output_status_message) -> ActuatorStatus:
    """ACTUATOR_OUTPUT_STATUS (the message or its WireRecord) → ActuatorStatus.

    Raises
    ------
    HilDecodeError
        Outputs 0..7 not all marked active, or a non-finite value among them.
    """
    active, a, time_usec = _status_fields(msg)
    if active & ACTUATOR_STATUS_ACTIVE_MASK != ACTUATOR_STATUS_ACTIVE_MASK:
        raise HilDecodeError(f"ACTUATOR_OUTPUT_STATUS active 0x{active:x} lacks outputs 0..7")
    if not _finite(*a[:8]):
        raise HilDecodeError("ACTUATOR_OUTPUT_STATUS carries a non-finite value")
    return ActuatorStatus(time_us=int(time_usec),
                          motor_thrust_n=np.array(a[0:4]),
                          arm_angles_rad=np.array(a[4:8]))


#: BATTERY_STATUS: per-cell voltages in ``voltages[0..9]`` and ``voltages_ext[0..3]`` (mV);
#: an unused ``voltages`` slot is UINT16_MAX, an unused ``voltages_ext`` slot 0 (common.xml).
MAX_BATTERY_CELLS = 14
_BATTERY_UNUSED_CELL = 65535


def encode_battery_status(status: BatteryStatus, *, battery_id: int = 0,
                          charge_state: int = mavlink2.MAV_BATTERY_CHARGE_STATE_OK,
                          time_remaining_s: float | None = None) -> mavlink2.MAVLink_battery_status_message:
    """BatteryStatus → BATTERY_STATUS (147), the message PX4 sends (and ground stations show).

    Units on the wire: cell voltages mV (the pack voltage split equally over
    ``status.cells``), current cA, consumed mAh, energy hJ, remaining % (0..100),
    time_remaining s (0 = unknown). Temperature is unknown (INT16_MAX).

    Raises
    ------
    ValueError
        Non-finite values, or a cell count outside 1..14.
    """
    _require_finite("BatteryStatus", (status.voltage_v, status.current_a, status.consumed_mah,
                                      status.energy_consumed_j, status.remaining))
    n = int(status.cells)
    if not 1 <= n <= MAX_BATTERY_CELLS:
        raise ValueError(f"BatteryStatus.cells must be 1..{MAX_BATTERY_CELLS}, got {status.cells!r}")
    cell_mv = _clip_int(1000.0 * status.voltage_v / n, 0, _UINT16_MAX - 1)
    cells = [cell_mv if i < n else _BATTERY_UNUSED_CELL for i in range(10)]
    ext = [cell_mv if 10 + i < n else 0 for i in range(4)]
    remaining = _clip_int(100.0 * status.remaining, 0, 100)
    t_rem = 0 if time_remaining_s is None or not math.isfinite(time_remaining_s) else \
        _clip_int(time_remaining_s, 0, _INT32_MAX)
    return mavlink2.MAVLink_battery_status_message(
        int(battery_id), mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, _INT16_MAX, cells,
        _clip_int(100.0 * status.current_a, -1, _INT16_MAX), _clip_int(status.consumed_mah, 0, _INT32_MAX),
        _clip_int(status.energy_consumed_j / 100.0, 0, _INT32_MAX), remaining, t_rem, int(charge_state), ext,
        mavlink2.MAV_BATTERY_MODE_UNKNOWN, 0)


def decode_battery_status(msg: mavlink2.MAVLink_battery_status_message, time_us: int) -> BatteryStatus:
    """BATTERY_STATUS → BatteryStatus stamped ``time_us`` (the message has no time field).

    Raises
    ------
    HilDecodeError
        No cell voltage, unknown current or remaining (-1), or a remaining outside 0..100.
    """
    cells = [v for v in msg.voltages if v != _BATTERY_UNUSED_CELL]
    cells += [v for v in getattr(msg, "voltages_ext", ()) if v != 0]
    if not cells:
        raise HilDecodeError("BATTERY_STATUS carries no cell voltage")
    if msg.current_battery < 0 or not 0 <= msg.battery_remaining <= 100:
        raise HilDecodeError(f"BATTERY_STATUS current {msg.current_battery} cA / remaining "
                             f"{msg.battery_remaining} % unknown or out of range")
    return BatteryStatus(time_us=int(time_us), voltage_v=sum(cells) * 1e-3, current_a=msg.current_battery * 0.01,
                         consumed_mah=float(msg.current_consumed), energy_consumed_j=msg.energy_consumed * 100.0,
                         remaining=msg.battery_remaining * 0.01, cells=len(cells))


def encode_ground_truth(gt: GroundTruth, home: HomePosition) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """GroundTruth → HIL_STATE_QUATERNION (115).

    Units of the message: lat/lon degE7, alt mm (AMSL, up), vx/vy/vz cm/s NED (as PX4's
    simulators fill it), xacc/yacc/zacc mG of specific force FRD (1 mG = g0/1000),
    ind_airspeed = true_airspeed = ground speed in cm/s (no wind model). Integer fields
    saturate at their type limits (±327 m/s, ±32.7 g) instead of wrapping.

    Raises
    ------
    ValueError
        A non-finite input (integers cannot carry NaN) or a non-unit quaternion.
    """
    p, v = gt.position_ned_m, gt.velocity_ned_m_s
    w, f = gt.angular_velocity_frd_rad_s, gt.specific_force_frd_m_s2
    q = gt.quaternion_wxyz
    return ground_truth_message(int(gt.time_us), (float(p[0]), float(p[1]), float(p[2])),
                                (float(v[0]), float(v[1]), float(v[2])),
                                (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                                (float(w[0]), float(w[1]), float(w[2])),
                                (float(f[0]), float(f[1]), float(f[2])), home)


def ground_truth_message(time_us: int, position_ned_m: tuple[float, float, float],
                         velocity_ned_m_s: tuple[float, float, float],
                         quaternion_wxyz: tuple[float, float, float, float],
                         rates_frd_rad_s: tuple[float, float, float],
                         specific_force_frd_m_s2: tuple[float, float, float], home: HomePosition,
                         ) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """:func:`encode_ground_truth` from plain floats (same message, same errors)."""
    return mavlink2.MAVLink_hil_state_quaternion_message(*ground_truth_args(time_us, position_ned_m,
        velocity_ned_m_s, quaternion_wxyz, rates_frd_rad_s, specific_force_frd_m_s2, home))


def ground_truth_args(time_us: int, position_ned_m: tuple[float, float, float],
                      velocity_ned_m_s: tuple[float, float, float],
                      quaternion_wxyz: tuple[float, float, float, float],
                      rates_frd_rad_s: tuple[float, float, float],
                      specific_force_frd_m_s2: tuple[float, float, float], home: HomePosition,
                      ) -> tuple:
    """The constructor arguments of :func:`ground_truth_message`'s message (every field, in its class's
    ``fieldnames`` order): ``MavlinkFramer.encode_args`` frames them without building it (the
    SITL's per-tick path). Same arguments, same errors."""
    pos, vel, rates, force = position_ned_m, velocity_ned_m_s, rates_frd_rad_s, specific_force_frd_m_s2
    _require_finite("GroundTruth", pos + vel + rates + force)
    q = _unit_quaternion(quaternion_wxyz)
    lat, lon, alt = ned_to_global(pos[0], pos[1], pos[2], home)
    speed_cm_s = _clip_int(100.0 * math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2), 0, _UINT16_MAX)
    mg = 1000.0 / STANDARD_GRAVITY_M_S2
    return (
        time_us, list(q), rates[0], rates[1], rates[2],
        _clip_int(lat * 1e7, _INT32_MIN, _INT32_MAX), _clip_int(lon * 1e7, _INT32_MIN, _INT32_MAX),
        _clip_int(alt * 1000.0, _INT32_MIN, _INT32_MAX),
        _clip_int(vel[0] * 100.0, _INT16_MIN, _INT16_MAX),
        _clip_int(vel[1] * 100.0, _INT16_MIN, _INT16_MAX),
        _clip_int(vel[2] * 100.0, _INT16_MIN, _INT16_MAX),
        speed_cm_s, speed_cm_s,
        _clip_int(force[0] * mg, _INT16_MIN, _INT16_MAX),
        _clip_int(force[1] * mg, _INT16_MIN, _INT16_MAX),
        _clip_int(force[2] * mg, _INT16_MIN, _INT16_MAX))


def decode_ground_truth(msg: mavlink2.MAVLink_hil_state_quaternion_message, home: HomePosition) -> GroundTruth:
    """HIL_STATE_QUATERNION → GroundTruth (SI units, NED/FRD).

    Resolution of the wire format: ≈1.1 cm in latitude (1e-7°), 1 mm in altitude,
    1 cm/s, 1 mG ≈ 0.0098 m/s².

    Raises
    ------
    HilDecodeError
        Non-finite rates or a quaternion far from unit length.
    """
    if not _finite(msg.rollspeed, msg.pitchspeed, msg.yawspeed):
        raise HilDecodeError("HIL_STATE_QUATERNION carries a non-finite rate")
    try:
        q = _unit_quaternion(msg.attitude_quaternion)
    except ValueError as exc:
        raise HilDecodeError(f"HIL_STATE_QUATERNION {exc}") from None
    pos = global_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, home)
    g = STANDARD_GRAVITY_M_S2 / 1000.0
    return GroundTruth(
        time_us=int(msg.time_usec),
        position_ned_m=np.array(pos),
        velocity_ned_m_s=np.array((msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)),
        quaternion_wxyz=np.array(q),
        angular_velocity_frd_rad_s=np.array((msg.rollspeed, msg.pitchspeed, msg.yawspeed)),
        specific_force_frd_m_s2=np.array((msg.xacc * g, msg.yacc * g, msg.zacc * g)),
    )


# --- HIL_GPS (113) -----------------------------------------------------------------------
#: HIL_GPS eph/epv "unknown".
GPS_ACCURACY_UNKNOWN = _UINT16_MAX
#: Largest GPS_FIX_TYPE value (GPS_FIX_TYPE_PPP = 8).
MAX_GPS_FIX_TYPE = 8
#: Altitudes a decoded fix may carry, m AMSL (the Dead Sea shore to far above any multicopter).
GPS_ALT_RANGE_M = (-1000.0, 20_000.0)


def _accuracy_cm(value_m: float | None) -> int:
    if value_m is None:
        return GPS_ACCURACY_UNKNOWN
    return _clip_int(100.0 * value_m, 0, _UINT16_MAX - 1)


def hil_gps_message(time_us: int, lat_deg: float, lon_deg: float, alt_m: float,
                    velocity_ned_m_s: tuple[float, float, float], eph_m: float | None, epv_m: float | None,
                    satellites_visible: int = 255, fix_type: int = GPS_FIX_3D,
                    ) -> mavlink2.MAVLink_hil_gps_message:
    """One GNSS fix → HIL_GPS (113) from plain floats (the SITL's path).

    Units of the message: lat/lon degE7, alt mm AMSL, eph/epv cm (1-σ accuracy; 65535 =
    unknown), vel/vn/ve/vd cm/s, cog cdeg (course over ground, 65535 = unknown when
    standing still), yaw 0 (= not available).

    Raises
    ------
    ValueError
        A non-finite input (integers cannot carry NaN).
    """
    return mavlink2.MAVLink_hil_gps_message(*hil_gps_args(time_us, lat_deg, lon_deg, alt_m, velocity_ned_m_s,
        eph_m, epv_m, satellites_visible, fix_type))


def hil_gps_args(time_us: int, lat_deg: float, lon_deg: float, alt_m: float,
                 velocity_ned_m_s: tuple[float, float, float], eph_m: float | None, epv_m: float | None,
                 satellites_visible: int = 255, fix_type: int = GPS_FIX_3D,
                 ) -> tuple:
    """The constructor arguments of :func:`hil_gps_message`'s message (every field, in its class's
    ``fieldnames`` order): ``MavlinkFramer.encode_args`` frames them without building it (the
    SITL's per-tick path). Same arguments, same errors."""
    v = velocity_ned_m_s
    _require_finite("GpsFix", (lat_deg, lon_deg, alt_m, v[0], v[1], v[2]))
    ground_speed = math.hypot(v[0], v[1])
    cog = (_clip_int(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100.0, 0, 35999) if ground_speed >= 0.05
           else _UINT16_MAX)
    return (
        int(time_us), int(fix_type) & 0xFF,
        _clip_int(lat_deg * 1e7, _INT32_MIN, _INT32_MAX), _clip_int(lon_deg * 1e7, _INT32_MIN, _INT32_MAX),
        _clip_int(alt_m * 1000.0, _INT32_MIN, _INT32_MAX), _accuracy_cm(eph_m), _accuracy_cm(epv_m),
        _clip_int(ground_speed * 100.0, 0, _UINT16_MAX - 1),
        _clip_int(v[0] * 100.0, _INT16_MIN, _INT16_MAX), _clip_int(v[1] * 100.0, _INT16_MIN, _INT16_MAX),
        _clip_int(v[2] * 100.0, _INT16_MIN, _INT16_MAX), cog, int(satellites_visible) & 0xFF, 0, 0)


def encode_hil_gps(fix: GpsFix) -> mavlink2.MAVLink_hil_gps_message:
    """GpsFix → HIL_GPS (113) (its NED position is not sent: lat/lon/alt carry it)."""
    v = fix.velocity_ned_m_s
    return hil_gps_message(int(fix.time_us), float(fix.lat_deg), float(fix.lon_deg), float(fix.alt_m),
                           (float(v[0]), float(v[1]), float(v[2])), fix.eph_m, fix.epv_m,
                           int(fix.satellites_visible), int(fix.fix_type))


def decode_hil_gps(msg: mavlink2.MAVLink_hil_gps_message, home: HomePosition,
                   received_us: int | None = None) -> GpsFix:
    """HIL_GPS → GpsFix (position also in NED about ``home``).

    Resolution of the wire format: ≈1.1 cm in latitude, 1 mm in altitude, 1 cm/s.

    Raises
    ------
    HilDecodeError
        A fix type above GPS_FIX_TYPE_PPP (8), latitude/longitude outside ±90°/±180°, an
        altitude outside :data:`GPS_ALT_RANGE_M`, or a time of validity after
        ``received_us`` (a fix from the future).
    """
    fix_type = int(msg.fix_type)
    if fix_type > MAX_GPS_FIX_TYPE:
        raise HilDecodeError(f"HIL_GPS fix_type {fix_type} is not a GPS_FIX_TYPE (0..{MAX_GPS_FIX_TYPE})")
    lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise HilDecodeError(f"HIL_GPS position lat {lat:.7f} lon {lon:.7f} deg out of range")
    if not GPS_ALT_RANGE_M[0] <= alt <= GPS_ALT_RANGE_M[1]:
        raise HilDecodeError(f"HIL_GPS altitude {alt:.3f} m outside {GPS_ALT_RANGE_M[0]:g}..{GPS_ALT_RANGE_M[1]:g} m")
    t_us = int(msg.time_usec)
    if received_us is not None and t_us > received_us:
        raise HilDecodeError(f"HIL_GPS time of validity {t_us} us is after its arrival at {received_us} us")
    eph = None if msg.eph == GPS_ACCURACY_UNKNOWN else msg.eph * 0.01
    epv = None if msg.epv == GPS_ACCURACY_UNKNOWN else msg.epv * 0.01
    return GpsFix(time_us=t_us, fix_type=fix_type, lat_deg=lat, lon_deg=lon, alt_m=alt,
                  position_ned_m=np.array(global_to_ned(lat, lon, alt, home)),
                  velocity_ned_m_s=np.array((msg.vn * 0.01, msg.ve * 0.01, msg.vd * 0.01)),
                  eph_m=eph, epv_m=epv, satellites_visible=int(msg.satellites_visible), received_us=received_us)


# --- VISION_POSITION_ESTIMATE (102): motion capture ----------------------------------------
#: Largest position a decoded pose may carry, m per axis (a motion-capture volume is tens of m).
MOCAP_POSITION_LIMIT_M = 10_000.0
_ANGLE_SLACK_RAD = 1e-6   # float32 rounding of ±π on the wire


def vision_position_message(time_us: int, position_ned_m: tuple[float, float, float],
                            quaternion_wxyz: tuple[float, float, float, float], position_std_m: float | None,
                            attitude_std_rad: float | None, reset_counter: int = 0,
                            ) -> mavlink2.MAVLink_vision_position_estimate_message:
    """One motion-capture pose → VISION_POSITION_ESTIMATE (102) from plain floats.

    ``x, y, z`` NED m; ``roll, pitch, yaw`` rad (ZYX Euler of the attitude FRD → NED);
    ``covariance`` the row-major upper triangle of the 6×6 pose covariance with the
    reported variances on its diagonal (first element NaN = unknown, as the spec says).

    Raises
    ------
    ValueError
        Non-finite input or a quaternion far from unit length.
    """
    return mavlink2.MAVLink_vision_position_estimate_message(*vision_position_args(time_us, position_ned_m,
        quaternion_wxyz, position_std_m, attitude_std_rad, reset_counter))


def vision_position_args(time_us: int, position_ned_m: tuple[float, float, float],
                         quaternion_wxyz: tuple[float, float, float, float], position_std_m: float | None,
                         attitude_std_rad: float | None, reset_counter: int = 0,
                         ) -> tuple:
    """The constructor arguments of :func:`vision_position_message`'s message (every field, in its class's
    ``fieldnames`` order): ``MavlinkFramer.encode_args`` frames them without building it (the
    SITL's per-tick path). Same arguments, same errors."""
    p = position_ned_m
    _require_finite("MocapPose", p)
    q = _unit_quaternion(quaternion_wxyz)
    roll, pitch, yaw = quaternion_to_euler(*q)
    if position_std_m is None or attitude_std_rad is None:
        cov = _covariance(None)
    else:
        vp, va = position_std_m * position_std_m, attitude_std_rad * attitude_std_rad
        cov = _covariance((vp, vp, vp, va, va, va))
    return (int(time_us), p[0], p[1], p[2], roll, pitch, yaw,
                                                             cov, int(reset_counter) & 0xFF)


def encode_vision_position(pose: MocapPose) -> mavlink2.MAVLink_vision_position_estimate_message:
    """MocapPose → VISION_POSITION_ESTIMATE (102)."""
    p, q = pose.position_ned_m, pose.quaternion_wxyz
    return vision_position_message(int(pose.time_us), (float(p[0]), float(p[1]), float(p[2])),
                                   (float(q[0]), float(q[1]), float(q[2]), float(q[3])), pose.position_std_m,
                                   pose.attitude_std_rad, pose.reset_counter)


def decode_vision_position(msg: mavlink2.MAVLink_vision_position_estimate_message,
                           received_us: int | None = None) -> MocapPose:
    """VISION_POSITION_ESTIMATE → MocapPose.

    Raises
    ------
    HilDecodeError
        A non-finite position or angle; |x|, |y| or |z| above :data:`MOCAP_POSITION_LIMIT_M`;
        roll or yaw outside ±π, pitch outside ±π/2; a covariance diagonal that is negative
        or non-finite (other than the "unknown" marker); a time of validity after
        ``received_us``.
    """
    x, y, z, roll, pitch, yaw = msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw
    if not _finite(x, y, z, roll, pitch, yaw):
        raise HilDecodeError("VISION_POSITION_ESTIMATE carries a non-finite value")
    lim = MOCAP_POSITION_LIMIT_M
    if max(abs(x), abs(y), abs(z)) > lim:
        raise HilDecodeError(f"VISION_POSITION_ESTIMATE position ({x:g}, {y:g}, {z:g}) m beyond ±{lim:g} m")
    pi = math.pi + _ANGLE_SLACK_RAD
    if abs(roll) > pi or abs(yaw) > pi or abs(pitch) > 0.5 * math.pi + _ANGLE_SLACK_RAD:
        raise HilDecodeError(f"VISION_POSITION_ESTIMATE attitude ({roll:g}, {pitch:g}, {yaw:g}) rad out of range")
    t_us = int(msg.usec)
    if received_us is not None and t_us > received_us:
        raise HilDecodeError(f"VISION_POSITION_ESTIMATE time of validity {t_us} us is after its arrival at "
                             f"{received_us} us")
    cov = msg.covariance
    pos_std = att_std = None
    if math.isfinite(cov[0]):
        diag = [cov[k] for k in _COV_DIAGONAL_INDEX]
        if not (_finite(*diag) and min(diag) >= 0.0):
            raise HilDecodeError(f"VISION_POSITION_ESTIMATE covariance diagonal {diag!r} is not >= 0")
        pos_std = math.sqrt(max(diag[0:3]))
        att_std = math.sqrt(max(diag[3:6]))
    return MocapPose(time_us=t_us, position_ned_m=np.array((x, y, z)),
                     quaternion_wxyz=np.array(euler_to_quaternion(roll, pitch, yaw)),
                     position_std_m=pos_std, attitude_std_rad=att_std, reset_counter=int(msg.reset_counter),
                     received_us=received_us)


def encode_heartbeat(*, mav_type: int = mavlink2.MAV_TYPE_QUADROTOR,
                     autopilot: int = mavlink2.MAV_AUTOPILOT_INVALID, base_mode: int = 0,
                     custom_mode: int = 0, system_status: int = mavlink2.MAV_STATE_ACTIVE,
                     ) -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT (0), 1 Hz on each link. Defaults describe the simulator (not an autopilot)."""
    return mavlink2.MAVLink_heartbeat_message(int(mav_type), int(autopilot), int(base_mode),
                                              int(custom_mode), int(system_status), 3)


# ======================================================================================
# FC → SITL
# ======================================================================================
def normalise_actuator_command(cmd: ActuatorCommand, scaling: HilLinkScaling) -> list[float]:
    """ActuatorCommand → the 16 HIL_ACTUATOR_CONTROLS channels (no clamping).

    ``[0..2]`` torque / ``torque_max_nm``; ``[3]`` thrust / ``thrust_max_n``;
    ``[4..7]`` servo targets mapped ``servo_min_rad..servo_max_rad`` → −1..+1;
    ``[8..15]`` 0.0. Out-of-range values are sent as they are so that the SITL, the one
    saturation point, sees and counts them.
    """
    t = cmd.torque_nm
    a = cmd.arm_angle_targets_rad
    tq = scaling.torque_max_nm
    lo = scaling.servo_min_rad
    span = scaling.servo_max_rad - lo
    return [float(t[0]) / tq[0], float(t[1]) / tq[1], float(t[2]) / tq[2],
            float(cmd.thrust_n) / scaling.thrust_max_n,
            2.0 * (float(a[0]) - lo) / span - 1.0, 2.0 * (float(a[1]) - lo) / span - 1.0,
            2.0 * (float(a[2]) - lo) / span - 1.0, 2.0 * (float(a[3]) - lo) / span - 1.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


def encode_actuator_controls(cmd: ActuatorCommand, scaling: HilLinkScaling, *, lockstep: bool = True,
                             ) -> mavlink2.MAVLink_hil_actuator_controls_message:
    """ActuatorCommand → HIL_ACTUATOR_CONTROLS (93).

    ``time_usec`` = ``cmd.time_us`` (the sensor tick answered); ``mode`` =
    MAV_MODE_FLAG_SAFETY_ARMED (128) when armed, else 0; ``flags`` bit 0 = lockstep.
    Channels as in :func:`normalise_actuator_command`.
    """
    mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if cmd.armed else 0
    flags = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
    return mavlink2.MAVLink_hil_actuator_controls_message(
        int(cmd.time_us), normalise_actuator_command(cmd, scaling), mode, flags)


#: Component id of the SITL on the HIL link (MAV_COMP_ID_USER1; docs/mavlink.md section 1).
SITL_COMPONENT_ID = 25


def encode_inject_failure(unit: int, failure_type: int, instance: int) -> mavlink2.MAVLink_command_long_message:
    """A fault for the SITL: COMMAND_LONG MAV_CMD_INJECT_FAILURE (420) on the HIL link.

    The controller forwards a ground station's accepted MAV_CMD_INJECT_FAILURE this way
    (docs/mavlink.md, "Failure injection"): target system 1, component
    :data:`SITL_COMPONENT_ID`; ``param1`` FAILURE_UNIT, ``param2`` FAILURE_TYPE,
    ``param3`` instance (0 = all), ``param4..7`` 0; ``confirmation`` 0. The SITL applies it
    before its next physics step and sends no acknowledgement (TCP delivers it, in order).
    """
    return mavlink2.MAVLink_command_long_message(1, SITL_COMPONENT_ID, mavlink2.MAV_CMD_INJECT_FAILURE, 0,
                                                 float(unit), float(failure_type), float(instance),
                                                 0.0, 0.0, 0.0, 0.0)


def initial_command(arm_angle_targets_rad: Sequence[float], time_us: int = 0) -> ActuatorCommand:
    """The safe command the SITL holds before the first reply: zero wrench, disarmed.

    Pass it as ``previous`` to the first :func:`decode_actuator_controls` call, with the
    plant's current arm angles so that a rejected servo channel holds the arms still.
    """
    angles = [float(x) for x in arm_angle_targets_rad]
    if len(angles) != 4:
        raise ValueError(f"need 4 arm angles, got {len(angles)}")
    _require_finite("arm_angle_targets_rad", angles)
    return ActuatorCommand(time_us=int(time_us), torque_nm=np.zeros(3), thrust_n=0.0,
                           arm_angle_targets_rad=np.array(angles), armed=False)


def decode_actuator_controls(msg: mavlink2.MAVLink_hil_actuator_controls_message,
                             scaling: HilLinkScaling, previous: ActuatorCommand) -> DecodedActuators:
    """HIL_ACTUATOR_CONTROLS (the message or its WireRecord) → finite, saturated ActuatorCommand
    plus counts.

    Rules, per channel 0..7:

    * non-finite (NaN/±inf) → *rejected*: the channel keeps ``previous``'s value for it
      (torque axis, thrust, or that arm's servo target). Seed ``previous`` with
      :func:`initial_command` so that the first fallback is zero torque, zero thrust and
      the current arm angles;
    * outside its range → *clamped*: torque to [−1, 1]·``torque_max_nm``, thrust to
      [0, 1]·``thrust_max_n`` (a rotor cannot push), servo to the servo range;
    * channels 8..15 are ignored.

    The result never contains NaN or inf: should ``previous`` itself hold a non-finite
    value (a caller bug), the last-resort fallback is 0 torque, 0 thrust, ``servo_min_rad``.
    """
    c, time_usec, mode, flags = _controls_fields(msg)
    tq = scaling.torque_max_nm
    lo = scaling.servo_min_rad
    span = scaling.servo_max_rad - lo
    u0, u1, u2, u3, u4, u5, u6, u7 = c[0], c[1], c[2], c[CH_THRUST], c[4], c[5], c[6], c[7]
    if (-1.0 <= u0 <= 1.0 and -1.0 <= u1 <= 1.0 and -1.0 <= u2 <= 1.0 and 0.0 <= u3 <= 1.0
            and -1.0 <= u4 <= 1.0 and -1.0 <= u5 <= 1.0 and -1.0 <= u6 <= 1.0 and -1.0 <= u7 <= 1.0):
        # every channel finite and in range (a NaN fails every comparison): the rules below
        # clamp and reject nothing, so this is their result with the same arithmetic, without the
        # per-channel checks (the SITL decodes one of these every tick, on the lockstep's path)
        cmd = ActuatorCommand(
            time_us=int(time_usec),
            torque_nm=np.array((u0 * tq[0], u1 * tq[1], u2 * tq[2])),
            thrust_n=u3 * scaling.thrust_max_n,
            arm_angle_targets_rad=np.array((lo + 0.5 * (u4 + 1.0) * span, lo + 0.5 * (u5 + 1.0) * span,
                                            lo + 0.5 * (u6 + 1.0) * span, lo + 0.5 * (u7 + 1.0) * span)),
            armed=bool(mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
        )
        return DecodedActuators(command=cmd, clamped=0, rejected=0, clamped_mask=0, rejected_mask=0,
                                lockstep=bool(flags & mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))
    prev_t = previous.torque_nm
    prev_a = previous.arm_angle_targets_rad
    clamped_mask = 0
    rejected_mask = 0

    torque = [0.0, 0.0, 0.0]
    for i in range(3):
        u = c[i]
        if not math.isfinite(u):
            rejected_mask |= 1 << i
            p = float(prev_t[i])
            torque[i] = p if math.isfinite(p) else 0.0
            continue
        if u > 1.0 or u < -1.0:
            clamped_mask |= 1 << i
            u = 1.0 if u > 0.0 else -1.0
        torque[i] = u * tq[i]

    u = c[CH_THRUST]
    if not math.isfinite(u):
        rejected_mask |= 1 << CH_THRUST
        thrust = float(previous.thrust_n)
        if not math.isfinite(thrust):
            thrust = 0.0
    else:
        if u > 1.0 or u < 0.0:
            clamped_mask |= 1 << CH_THRUST
            u = 1.0 if u > 1.0 else 0.0
        thrust = u * scaling.thrust_max_n

    servo = [0.0, 0.0, 0.0, 0.0]
    for i in range(4):
        ch = CH_SERVO[i]
        u = c[ch]
        if not math.isfinite(u):
            rejected_mask |= 1 << ch
            p = float(prev_a[i])
            servo[i] = p if math.isfinite(p) else lo
            continue
        if u > 1.0 or u < -1.0:
            clamped_mask |= 1 << ch
            u = 1.0 if u > 0.0 else -1.0
        servo[i] = lo + 0.5 * (u + 1.0) * span

    cmd = ActuatorCommand(
        time_us=int(time_usec),
        torque_nm=np.array(torque),
        thrust_n=thrust,
        arm_angle_targets_rad=np.array(servo),
        armed=bool(mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
    )
    return DecodedActuators(command=cmd, clamped=bin(clamped_mask).count("1"),
                            rejected=bin(rejected_mask).count("1"), clamped_mask=clamped_mask,
                            rejected_mask=rejected_mask,
                            lockstep=bool(flags & mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))
