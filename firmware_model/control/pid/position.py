"""mc_pos_control: position P → velocity PID → acceleration setpoint → collective thrust + tilt.

PX4's ``PositionControl`` (``_positionControl``, ``_velocityControl``, ``_accelerationControl``)
and ``ControlMath`` (``constrainXY``, ``limitTilt``, ``bodyzToAttitude``), in N instead of
normalised thrust: the hover thrust is the nominal airframe's m·g, as PX4's MPC_THR_HOVER
(PX4 estimates it online; here the vertical integrator takes up a mass error). Acceleration
and tilt are decoupled (PX4's default ``MPC_ACC_DECOUPLE = 1``): the tilt is built from the
horizontal acceleration against g alone. Frames: world NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_model.control.pid.filters import FilteredDerivative
from firmware_model.control.pid.tuning import PositionPidTuning

_Z_UP = np.array([0.0, 0.0, 1.0])

# The loops work on plain floats: numpy's per-call cost on 3-vectors (~1 µs a ufunc) was
# most of a PID tick (244 µs against the attitude MPC's 49 µs). The public functions take and
# give arrays; the ``_s`` helpers are their scalar cores.


def cross3(a, b) -> np.ndarray:
    """a × b of two 3-vectors."""
    return np.array(_cross_s(a[0], a[1], a[2], b[0], b[1], b[2]))


def norm3(a) -> float:
    """Euclidean norm of a 3-vector."""
    return math.sqrt(float(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))


def _cross_s(a0, a1, a2, b0, b1, b2) -> tuple[float, float, float]:
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def _constrain_xy_s(v0x: float, v0y: float, v1x: float, v1y: float, max_norm: float) -> tuple[float, float]:
    vx, vy = v0x + v1x, v0y + v1y
    if math.hypot(vx, vy) <= max_norm:
        return vx, vy
    n0 = math.hypot(v0x, v0y)
    if n0 >= max_norm:
        return v0x / n0 * max_norm, v0y / n0 * max_norm
    if math.hypot(v1x - v0x, v1y - v0y) < 1e-3:
        return (v0x / n0 * max_norm, v0y / n0 * max_norm) if n0 > 0.0 else (0.0, 0.0)
    n1 = math.hypot(v1x, v1y)
    if n0 < 1e-3:
        return v1x / n1 * max_norm, v1y / n1 * max_norm
    ux, uy = v1x / n1, v1y / n1
    m = ux * v0x + uy * v0y
    c = v0x * v0x + v0y * v0y - max_norm * max_norm
    k = -m + math.sqrt(m * m - c)
    return v0x + ux * k, v0y + uy * k


def constrain_xy(v0: np.ndarray, v1: np.ndarray, max_norm: float) -> np.ndarray:
    """PX4's ``ControlMath::constrainXY``: v0 + v1 limited to ``max_norm``, keeping v0 first.

    v0 (the position-error part) is kept whole if it fits; of v1 (the feed-forward) only as much
    as fits along its direction. Shapes (2,), m/s.
    """
    return np.array(_constrain_xy_s(float(v0[0]), float(v0[1]), float(v1[0]), float(v1[1]), max_norm))


def _position_p_s(p, p_sp, v_ff, t: PositionPidTuning) -> tuple[float, float, float]:
    ex, ey, ez = float(p_sp[0]) - float(p[0]), float(p_sp[1]) - float(p[1]), float(p_sp[2]) - float(p[2])
    vx, vy = _constrain_xy_s(t.xy_p * ex, t.xy_p * ey, float(v_ff[0]), float(v_ff[1]), t.xy_vel_max_m_s)
    vz = min(max(t.z_p * ez + float(v_ff[2]), -t.z_vel_max_up_m_s), t.z_vel_max_dn_m_s)
    return vx, vy, vz


def position_p(position_ned_m: np.ndarray, position_sp_ned_m: np.ndarray, velocity_ff_ned_m_s: np.ndarray,
               tuning: PositionPidTuning) -> np.ndarray:
    """Velocity setpoint, NED m/s: P on the position error plus the feed-forward, limited as PX4.

    Horizontal: ``MPC_XY_P``·e + v_ff within ``MPC_XY_VEL_MAX`` (:func:`constrain_xy`);
    vertical: ``MPC_Z_P``·e + v_ff within [−MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN] (NED: up is −z).
    """
    return np.array(_position_p_s(position_ned_m, position_sp_ned_m, velocity_ff_ned_m_s, tuning))


def _limit_tilt_s(bx: float, by: float, bz: float, max_angle_rad: float) -> tuple[float, float, float]:
    dot = min(max(bz, -1.0), 1.0)
    angle = min(math.acos(dot), max_angle_rad)
    rx, ry, rz = bx, by, bz - dot
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    if n * n < 1e-12:
        rx, ry, rz, n = 1.0, 0.0, 0.0, 1.0
    c, s = math.cos(angle), math.sin(angle)
    return s * rx / n, s * ry / n, c + s * rz / n


def limit_tilt(body_z: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """PX4's ``ControlMath::limitTilt``: the unit vector ``body_z`` turned towards world z until
    its angle from it is at most ``max_angle_rad`` (unchanged if already within)."""
    return np.array(_limit_tilt_s(float(body_z[0]), float(body_z[1]), float(body_z[2]), max_angle_rad))


def _body_z_to_quaternion_s(zx: float, zy: float, zz: float, yaw_rad: float) -> tuple[float, float, float, float]:
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    xx, xy, xz = _cross_s(-math.sin(yaw_rad), math.cos(yaw_rad), 0.0, zx, zy, zz)
    if zz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = _cross_s(zx, zy, zz, xx, xy, xz)
    return _rotation_to_quaternion_s(xx, yx, zx, xy, yy, zy, xz, yz, zz)


def body_z_to_quaternion(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4's ``ControlMath::bodyzToAttitude``: the attitude (w, x, y, z; FRD → NED) whose body z
    axis is ``body_z`` (unit, NED) and whose heading is ``yaw_rad``."""
    return np.array(_body_z_to_quaternion_s(float(body_z[0]), float(body_z[1]), float(body_z[2]), yaw_rad))


def _rotation_to_quaternion_s(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> tuple[float, float, float, float]:
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[0] < 0.0 else 1.0
    return (sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n)


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    return np.array(_rotation_to_quaternion_s(*(float(v) for v in np.asarray(r, dtype=float).ravel())))


def _acceleration_to_thrust_s(ax: float, ay: float, az: float, tilt_max_rad: float, mass_kg: float,
                              gravity_m_s2: float, thrust_min_n: float) -> tuple[float, float, float]:
    n = math.sqrt(ax * ax + ay * ay + gravity_m_s2 * gravity_m_s2)
    bx, by, bz = _limit_tilt_s(-ax / n, -ay / n, gravity_m_s2 / n, tilt_max_rad)
    thrust_n = max(mass_kg * (gravity_m_s2 - az) / bz, thrust_min_n)
    return -thrust_n * bx, -thrust_n * by, -thrust_n * bz


def acceleration_to_thrust(acc_sp_ned_m_s2: np.ndarray, tilt_max_rad: float, mass_kg: float,
                           gravity_m_s2: float, thrust_min_n: float = 0.0) -> np.ndarray:
    """PX4's ``_accelerationControl``: the thrust vector (NED, N) for an acceleration setpoint.

    The body z axis points along (−a_x, −a_y, g) (decoupled: the vertical acceleration does not
    tilt), limited to ``tilt_max_rad``; the collective thrust m(g − a_z) is projected onto it
    and kept at least ``thrust_min_n`` (PX4: ``min(thrust_ned_z / cos, −MPC_THR_MIN)``).
    Returns F = −T·body_z (NED: pointing up for hover).
    """
    a = acc_sp_ned_m_s2
    return np.array(_acceleration_to_thrust_s(float(a[0]), float(a[1]), float(a[2]), tilt_max_rad, mass_kg,
                                              gravity_m_s2, thrust_min_n))


@dataclass(frozen=True)
class PositionOutput:
    """What the position loop hands the attitude loop.

    Attributes
    ----------
    thrust_n : float
        Collective thrust setpoint, N (≥ the MPC_THR_MIN floor).
    quaternion_sp_wxyz : tuple of 4 float
        Attitude setpoint, FRD → NED.
    velocity_sp_ned_m_s, acceleration_sp_ned_m_s2 : tuple of 3 float
    thrust_ned_n : tuple of 3 float
        The saturated thrust vector, N.
    """

    thrust_n: float
    quaternion_sp_wxyz: tuple[float, float, float, float]
    velocity_sp_ned_m_s: tuple[float, float, float]
    acceleration_sp_ned_m_s2: tuple[float, float, float]
    thrust_ned_n: tuple[float, float, float]


class VelocityPid:
    """PX4's velocity PID with its anti-windup (vertical: stop integrating into a saturated
    thrust; horizontal: tracking anti-windup with gain 2/P) and the thrust saturation.

    Parameters
    ----------
    tuning : PositionPidTuning
    mass_kg, gravity_m_s2 : float
        Nominal mass (hover thrust m·g, PX4's MPC_THR_HOVER in N).
    max_total_thrust_n : float
        The motors' total (4 × full thrust): MPC_THR_MIN/MAX are fractions of it.
    dt_s : float
        Loop period.
    """

    def __init__(self, tuning: PositionPidTuning, mass_kg: float, gravity_m_s2: float,
                 max_total_thrust_n: float, dt_s: float) -> None:
        self.tuning = tuning
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self.max_total_thrust_n = max_total_thrust_n
        self.dt_s = dt_s
        self.integral = np.zeros(3)          # acceleration, m/s²
        self._vel_dot = FilteredDerivative(tuning.vel_deriv_cutoff_hz, dt_s)

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._vel_dot.reset()

    def step(self, velocity_ned_m_s, velocity_sp_ned_m_s, acceleration_ff_ned_m_s2, yaw_sp_rad: float,
             integrate: bool = True) -> PositionOutput:
        """One tick: acceleration setpoint, thrust vector, attitude setpoint; then the integral.

        ``integrate=False`` (on the ground, disarmed) holds the integral, as PX4 does while landed.
        """
        t = self.tuning
        g, m = self.gravity_m_s2, self.mass_kg
        v0, v1, v2 = float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1]), float(velocity_ned_m_s[2])
        s0, s1, s2 = float(velocity_sp_ned_m_s[0]), float(velocity_sp_ned_m_s[1]), float(velocity_sp_ned_m_s[2])
        f0, f1, f2 = (float(acceleration_ff_ned_m_s2[0]), float(acceleration_ff_ned_m_s2[1]),
                      float(acceleration_ff_ned_m_s2[2]))
        i0, i1, i2 = float(self.integral[0]), float(self.integral[1]), float(self.integral[2])
        d0, d1, d2 = self._vel_dot.update3(v0, v1, v2)
        e0, e1, e2 = s0 - v0, s1 - v1, s2 - v2
        pxy, pz, dxy, dz = t.xy_vel_p_acc, t.z_vel_p_acc, t.xy_vel_d_acc, t.z_vel_d_acc
        # D on the measurement (−D·v̇): a velocity-setpoint step gives no derivative kick.
        a0 = f0 + pxy * e0 + i0 - dxy * d0
        a1 = f1 + pxy * e1 + i1 - dxy * d1
        a2 = f2 + pz * e2 + i2 - dz * d2
        thr_min = t.thrust_min * self.max_total_thrust_n
        thr_max = t.thrust_max * self.max_total_thrust_n
        t0, t1, t2 = _acceleration_to_thrust_s(a0, a1, a2, t.tilt_max_rad, m, g, thr_min)
        # vertical anti-windup: no integration further into a saturated vertical thrust
        if (t2 >= -thr_min and e2 >= 0.0) or (t2 <= -thr_max and e2 <= 0.0):
            e2 = 0.0
        t2 = min(max(t2, -thr_max), -thr_min)
        xy_max = math.sqrt(max(thr_max * thr_max - t2 * t2, 0.0))
        nxy = math.hypot(t0, t1)
        if nxy > xy_max:
            t0, t1 = t0 * xy_max / nxy, t1 * xy_max / nxy
        # horizontal tracking anti-windup (Rundqwist): only while the output is saturated
        px, py = t0 / m, t1 / m
        if a0 * a0 + a1 * a1 > px * px + py * py:
            k = 2.0 / pxy
            e0, e1 = e0 - k * (a0 - px), e1 - k * (a1 - py)
        if integrate:
            dt = self.dt_s
            i0 += e0 * t.xy_vel_i_acc * dt
            i1 += e1 * t.xy_vel_i_acc * dt
            # the vertical integral never exceeds g (PX4)
            i2 = max(-g, min(g, i2 + e2 * t.z_vel_i_acc * dt))
            self.integral = np.array([i0, i1, i2])
        thrust_n = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        q_sp = _body_z_to_quaternion_s(-t0 / thrust_n, -t1 / thrust_n, -t2 / thrust_n, yaw_sp_rad)
        return PositionOutput(thrust_n, q_sp, (s0, s1, s2), (a0, a1, a2), (t0, t1, t2))


__all__ = ["PositionOutput", "VelocityPid", "acceleration_to_thrust", "body_z_to_quaternion", "constrain_xy",
           "cross3", "limit_tilt", "norm3", "position_p", "rotation_to_quaternion"]
