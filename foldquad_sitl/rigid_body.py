"""Nonlinear 6-DOF rigid-body dynamics of the airframe about its (moving) CoG.

Pure functions on plain float tuples: this is the 1 kHz hot path, and scalar
Python arithmetic on 13 floats is several times faster than small numpy arrays.

State (13 floats): CoG position in world NED (m), CoG velocity in world NED (m/s),
attitude quaternion body FRD → world NED (w, x, y, z; Hamilton), body rates FRD (rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foldquad.attitude import euler_to_quaternion, quaternion_to_euler  # noqa: F401 (re-export)

State = tuple[float, ...]


@dataclass(frozen=True)
class RigidBodyParams:
    """Parameters of :func:`derivative`, valid while the arm angles do not change.

    Attributes
    ----------
    mass_kg : float
    inertia_kgm2 : tuple of 9 float
        Inertia about the CoG, body FRD, row-major.
    inertia_inv : tuple of 9 float
        Its inverse, row-major.
    drag_n_s_m : float
        Linear drag coefficient on the air-relative velocity, N·s/m.
    wind_ned_m_s : tuple of 3 float
        Constant wind, world NED, m/s.
    gravity_m_s2 : float
    """

    mass_kg: float
    inertia_kgm2: tuple[float, ...]
    inertia_inv: tuple[float, ...]
    drag_n_s_m: float = 0.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gravity_m_s2: float = 9.81


def rotation_matrix(qw: float, qx: float, qy: float, qz: float) -> tuple[float, ...]:
    """Body→world rotation matrix of a unit quaternion, row-major 9-tuple."""
    return (
        1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
        2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
        2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy),
    )


def derivative(s: State | list[float], thrust_n: float, tx: float, ty: float, tz: float,
               p: RigidBodyParams) -> State:
    """Time derivative of the state for collective thrust (body −z) and body torque.

    Newton–Euler about the CoG: m·v̇ = R·(0, 0, −T) + m·g·e_z − c_d·(v − v_wind);
    I·ω̇ = τ − ω × I·ω; q̇ = ½·q ⊗ (0, ω).
    """
    _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    m = p.mass_kg
    # Third column of R: the body z axis in world.
    r02 = 2.0 * (qx * qz + qw * qy)
    r12 = 2.0 * (qy * qz - qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    cd = p.drag_n_s_m
    wn, we, wd = p.wind_ned_m_s
    ax = (-thrust_n * r02 - cd * (vx - wn)) / m
    ay = (-thrust_n * r12 - cd * (vy - we)) / m
    az = (-thrust_n * r22 - cd * (vz - wd)) / m + p.gravity_m_s2
    i = p.inertia_kgm2
    hx = i[0] * wx + i[1] * wy + i[2] * wz
    hy = i[3] * wx + i[4] * wy + i[5] * wz
    hz = i[6] * wx + i[7] * wy + i[8] * wz
    mx = tx - (wy * hz - wz * hy)
    my = ty - (wz * hx - wx * hz)
    mz = tz - (wx * hy - wy * hx)
    j = p.inertia_inv
    return (
        vx, vy, vz,
        ax, ay, az,
        0.5 * (-qx * wx - qy * wy - qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
        j[0] * mx + j[1] * my + j[2] * mz,
        j[3] * mx + j[4] * my + j[5] * mz,
        j[6] * mx + j[7] * my + j[8] * mz,
    )


def rk4_step(s: State, dt: float, thrust_n: float, tx: float, ty: float, tz: float,
             p: RigidBodyParams) -> State:
    """One classical Runge–Kutta 4 step with thrust and torque held over ``dt``.

    The quaternion is renormalised after the step (an RK4 step does not preserve
    its norm exactly; the drift per step is O(dt⁵) and renormalising removes it).
    """
    k1 = derivative(s, thrust_n, tx, ty, tz, p)
    h = 0.5 * dt
    s2 = [a + h * b for a, b in zip(s, k1)]
    k2 = derivative(s2, thrust_n, tx, ty, tz, p)
    s3 = [a + h * b for a, b in zip(s, k2)]
    k3 = derivative(s3, thrust_n, tx, ty, tz, p)
    s4 = [a + dt * b for a, b in zip(s, k3)]
    k4 = derivative(s4, thrust_n, tx, ty, tz, p)
    d6 = dt / 6.0
    out = [a + d6 * (b1 + b4 + 2.0 * (b2 + b3)) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
    qw, qx, qy, qz = out[6], out[7], out[8], out[9]
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[6] = qw * n
    out[7] = qx * n
    out[8] = qy * n
    out[9] = qz * n
    return tuple(out)


def angular_momentum_world(s: State, p: RigidBodyParams) -> tuple[float, float, float]:
    """Angular momentum about the CoG in world axes, kg·m²/s (conserved when torque-free)."""
    wx, wy, wz = s[10], s[11], s[12]
    i = p.inertia_kgm2
    hx = i[0] * wx + i[1] * wy + i[2] * wz
    hy = i[3] * wx + i[4] * wy + i[5] * wz
    hz = i[6] * wx + i[7] * wy + i[8] * wz
    r = rotation_matrix(s[6], s[7], s[8], s[9])
    return (r[0] * hx + r[1] * hy + r[2] * hz, r[3] * hx + r[4] * hy + r[5] * hz,
            r[6] * hx + r[7] * hy + r[8] * hz)


def rotational_energy(s: State, p: RigidBodyParams) -> float:
    """½·ωᵀIω, J."""
    wx, wy, wz = s[10], s[11], s[12]
    i = p.inertia_kgm2
    return 0.5 * (wx * (i[0] * wx + i[1] * wy + i[2] * wz) + wy * (i[3] * wx + i[4] * wy + i[5] * wz)
                  + wz * (i[6] * wx + i[7] * wy + i[8] * wz))
