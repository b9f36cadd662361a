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


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b of two 3-vectors (numpy's ``cross`` costs ~70 µs a call; this ~2)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def norm3(a: np.ndarray) -> float:
    """Euclidean norm of a 3-vector."""
    return math.sqrt(float(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))


def constrain_xy(v0: np.ndarray, v1: np.ndarray, max_norm: float) -> np.ndarray:
    """PX4's ``ControlMath::constrainXY``: v0 + v1 limited to ``max_norm``, keeping v0 first.

    v0 (the position-error part) is kept whole if it fits; of v1 (the feed-forward) only as much
    as fits along its direction. Shapes (2,), m/s.
    """
    v = v0 + v1
    if float(np.hypot(*v)) <= max_norm:
        return v
    n0 = float(np.hypot(*v0))
    if n0 >= max_norm:
        return v0 / n0 * max_norm
    if float(np.hypot(*(v1 - v0))) < 1e-3:
        return v0 / n0 * max_norm if n0 > 0.0 else np.zeros(2)
    n1 = float(np.hypot(*v1))
    if n0 < 1e-3:
        return v1 / n1 * max_norm
    u1 = v1 / n1
    m = float(u1 @ v0)
    c = float(v0 @ v0) - max_norm * max_norm
    s = -m + math.sqrt(m * m - c)
    return v0 + u1 * s


def position_p(position_ned_m: np.ndarray, position_sp_ned_m: np.ndarray, velocity_ff_ned_m_s: np.ndarray,
               tuning: PositionPidTuning) -> np.ndarray:
    """Velocity setpoint, NED m/s: P on the position error plus the feed-forward, limited as PX4.

    Horizontal: ``MPC_XY_P``·e + v_ff within ``MPC_XY_VEL_MAX`` (:func:`constrain_xy`);
    vertical: ``MPC_Z_P``·e + v_ff within [−MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN] (NED: up is −z).
    """
    gains = np.array([tuning.xy_p, tuning.xy_p, tuning.z_p])
    v_pos = gains * (np.asarray(position_sp_ned_m, float) - np.asarray(position_ned_m, float))
    ff = np.asarray(velocity_ff_ned_m_s, dtype=float)
    out = np.empty(3)
    out[:2] = constrain_xy(v_pos[:2], ff[:2], tuning.xy_vel_max_m_s)
    out[2] = min(max(v_pos[2] + ff[2], -tuning.z_vel_max_up_m_s), tuning.z_vel_max_dn_m_s)
    return out


def limit_tilt(body_z: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """PX4's ``ControlMath::limitTilt``: the unit vector ``body_z`` turned towards world z until
    its angle from it is at most ``max_angle_rad`` (unchanged if already within)."""
    dot = float(np.clip(body_z @ _Z_UP, -1.0, 1.0))
    angle = min(math.acos(dot), max_angle_rad)
    rejection = body_z - dot * _Z_UP
    n = norm3(rejection)
    if n * n < 1e-12:
        rejection, n = np.array([1.0, 0.0, 0.0]), 1.0
    return math.cos(angle) * _Z_UP + math.sin(angle) * rejection / n


def body_z_to_quaternion(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4's ``ControlMath::bodyzToAttitude``: the attitude (w, x, y, z; FRD → NED) whose body z
    axis is ``body_z`` (unit, NED) and whose heading is ``yaw_rad``."""
    z = np.asarray(body_z, dtype=float) / norm3(body_z)
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    x = cross3(y_c, z)
    if z[2] < 0.0:
        x = -x
    if abs(z[2]) < 1e-6:
        x = np.array([0.0, 0.0, 1.0])
    x /= norm3(x)
    y = cross3(z, x)
    return rotation_to_quaternion(np.column_stack([x, y, z]))


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    tr = float(r[0, 0] + r[1, 1] + r[2, 2])
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2.0
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2.0
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2.0
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    q /= math.sqrt(float(q @ q))
    return -q if q[0] < 0.0 else q


def acceleration_to_thrust(acc_sp_ned_m_s2: np.ndarray, tilt_max_rad: float, mass_kg: float,
                           gravity_m_s2: float, thrust_min_n: float = 0.0) -> np.ndarray:
    """PX4's ``_accelerationControl``: the thrust vector (NED, N) for an acceleration setpoint.

    The body z axis points along (−a_x, −a_y, g) (decoupled: the vertical acceleration does not
    tilt), limited to ``tilt_max_rad``; the collective thrust m(g − a_z) is projected onto it
    and kept at least ``thrust_min_n`` (PX4: ``min(thrust_ned_z / cos, −MPC_THR_MIN)``).
    Returns F = −T·body_z (NED: pointing up for hover).
    """
    a = np.asarray(acc_sp_ned_m_s2, dtype=float)
    body_z = np.array([-a[0], -a[1], gravity_m_s2])
    body_z = limit_tilt(body_z / norm3(body_z), tilt_max_rad)
    thrust_n = max(mass_kg * (gravity_m_s2 - a[2]) / float(body_z @ _Z_UP), thrust_min_n)
    return -thrust_n * body_z


@dataclass(frozen=True)
class PositionOutput:
    """What the position loop hands the attitude loop.

    Attributes
    ----------
    thrust_n : float
        Collective thrust setpoint, N (≥ the MPC_THR_MIN floor).
    quaternion_sp_wxyz : ndarray, shape (4,)
        Attitude setpoint, FRD → NED.
    velocity_sp_ned_m_s, acceleration_sp_ned_m_s2 : ndarray, shape (3,)
    thrust_ned_n : ndarray, shape (3,)
        The saturated thrust vector, N.
    """

    thrust_n: float
    quaternion_sp_wxyz: np.ndarray
    velocity_sp_ned_m_s: np.ndarray
    acceleration_sp_ned_m_s2: np.ndarray
    thrust_ned_n: np.ndarray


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

    def step(self, velocity_ned_m_s: np.ndarray, velocity_sp_ned_m_s: np.ndarray,
             acceleration_ff_ned_m_s2: np.ndarray, yaw_sp_rad: float, integrate: bool = True) -> PositionOutput:
        """One tick: acceleration setpoint, thrust vector, attitude setpoint; then the integral.

        ``integrate=False`` (on the ground, disarmed) holds the integral, as PX4 does while landed.
        """
        t = self.tuning
        g, m = self.gravity_m_s2, self.mass_kg
        vel = np.asarray(velocity_ned_m_s, dtype=float)
        vel_sp = np.asarray(velocity_sp_ned_m_s, dtype=float)
        p = np.array([t.xy_vel_p_acc, t.xy_vel_p_acc, t.z_vel_p_acc])
        i = np.array([t.xy_vel_i_acc, t.xy_vel_i_acc, t.z_vel_i_acc])
        d = np.array([t.xy_vel_d_acc, t.xy_vel_d_acc, t.z_vel_d_acc])
        vel_dot = self._vel_dot.update(vel)
        err = vel_sp - vel
        # D on the measurement (−D·v̇): a velocity-setpoint step gives no derivative kick.
        acc_sp = np.asarray(acceleration_ff_ned_m_s2, dtype=float) + p * err + self.integral - d * vel_dot
        thr_min = t.thrust_min * self.max_total_thrust_n
        thr_max = t.thrust_max * self.max_total_thrust_n
        thr = acceleration_to_thrust(acc_sp, t.tilt_max_rad, m, g, thr_min)
        # vertical anti-windup: no integration further into a saturated vertical thrust
        if (thr[2] >= -thr_min and err[2] >= 0.0) or (thr[2] <= -thr_max and err[2] <= 0.0):
            err[2] = 0.0
        thr[2] = min(max(thr[2], -thr_max), -thr_min)
        xy_max = math.sqrt(max(thr_max * thr_max - thr[2] * thr[2], 0.0))
        nxy = float(np.hypot(thr[0], thr[1]))
        if nxy > xy_max:
            thr[:2] *= xy_max / nxy
        # horizontal tracking anti-windup (Rundqwist): only while the output is saturated
        acc_xy_produced = thr[:2] / m
        if float(acc_sp[:2] @ acc_sp[:2]) > float(acc_xy_produced @ acc_xy_produced):
            err[:2] -= (2.0 / t.xy_vel_p_acc) * (acc_sp[:2] - acc_xy_produced)
        if integrate:
            self.integral = self.integral + err * i * self.dt_s
            # the vertical integral never exceeds g (PX4)
            self.integral[2] = max(-g, min(g, self.integral[2]))
        thrust_n = norm3(thr)
        q_sp = body_z_to_quaternion(-thr / thrust_n, yaw_sp_rad)
        return PositionOutput(thrust_n, q_sp, vel_sp, acc_sp, thr)


__all__ = ["PositionOutput", "VelocityPid", "acceleration_to_thrust", "body_z_to_quaternion", "constrain_xy", "cross3", "norm3",
           "limit_tilt", "position_p", "rotation_to_quaternion"]
