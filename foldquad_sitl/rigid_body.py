"""Nonlinear 6-DOF rigid-body dynamics of the airframe about its (moving) CoG.

Pure functions on plain float tuples: this is the 1 kHz hot path, and scalar
Python arithmetic on 13 floats is several times faster than small numpy arrays.

State (13 floats): CoG position in world NED (m), CoG velocity in world NED (m/s),
attitude quaternion body FRD → world NED (w, x, y, z; Hamilton), body rates FRD (rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foldquad_core.attitude import euler_to_quaternion, quaternion_to_euler  # noqa: F401 (re-export)
from foldquad_core.constants import GRAVITY_M_S2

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
    gravity_m_s2: float = GRAVITY_M_S2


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

    This is :func:`rk4_step_reference` (four :func:`derivative` calls) with the
    derivative written out inline for each stage: the same floating-point operations
    in the same order, so the result is bit-identical (tested), at about half the cost —
    it runs 1000 times per simulated second, and the calls, the zips and the stage
    lists were half of its time.
    """
    m = p.mass_kg
    cd = p.drag_n_s_m
    wn, we, wd = p.wind_ned_m_s
    g = p.gravity_m_s2
    i0, i1, i2, i3, i4, i5, i6, i7, i8 = p.inertia_kgm2
    j0, j1, j2, j3, j4, j5, j6, j7, j8 = p.inertia_inv
    h = 0.5 * dt
    x0, y0, z0, vx0, vy0, vz0, qw0, qx0, qy0, qz0, wx0, wy0, wz0 = s
    r02 = 2.0 * (qx0 * qz0 + qw0 * qy0)
    r12 = 2.0 * (qy0 * qz0 - qw0 * qx0)
    r22 = 1.0 - 2.0 * (qx0 * qx0 + qy0 * qy0)
    ax1 = (-thrust_n * r02 - cd * (vx0 - wn)) / m
    ay1 = (-thrust_n * r12 - cd * (vy0 - we)) / m
    az1 = (-thrust_n * r22 - cd * (vz0 - wd)) / m + g
    hx = i0 * wx0 + i1 * wy0 + i2 * wz0
    hy = i3 * wx0 + i4 * wy0 + i5 * wz0
    hz = i6 * wx0 + i7 * wy0 + i8 * wz0
    mx = tx - (wy0 * hz - wz0 * hy)
    my = ty - (wz0 * hx - wx0 * hz)
    mz = tz - (wx0 * hy - wy0 * hx)
    dqw1 = 0.5 * (-qx0 * wx0 - qy0 * wy0 - qz0 * wz0)
    dqx1 = 0.5 * (qw0 * wx0 + qy0 * wz0 - qz0 * wy0)
    dqy1 = 0.5 * (qw0 * wy0 - qx0 * wz0 + qz0 * wx0)
    dqz1 = 0.5 * (qw0 * wz0 + qx0 * wy0 - qy0 * wx0)
    dwx1 = j0 * mx + j1 * my + j2 * mz
    dwy1 = j3 * mx + j4 * my + j5 * mz
    dwz1 = j6 * mx + j7 * my + j8 * mz
    # stage 2
    vx2 = vx0 + h * ax1
    vy2 = vy0 + h * ay1
    vz2 = vz0 + h * az1
    qw2 = qw0 + h * dqw1
    qx2 = qx0 + h * dqx1
    qy2 = qy0 + h * dqy1
    qz2 = qz0 + h * dqz1
    wx2 = wx0 + h * dwx1
    wy2 = wy0 + h * dwy1
    wz2 = wz0 + h * dwz1
    r02 = 2.0 * (qx2 * qz2 + qw2 * qy2)
    r12 = 2.0 * (qy2 * qz2 - qw2 * qx2)
    r22 = 1.0 - 2.0 * (qx2 * qx2 + qy2 * qy2)
    ax2 = (-thrust_n * r02 - cd * (vx2 - wn)) / m
    ay2 = (-thrust_n * r12 - cd * (vy2 - we)) / m
    az2 = (-thrust_n * r22 - cd * (vz2 - wd)) / m + g
    hx = i0 * wx2 + i1 * wy2 + i2 * wz2
    hy = i3 * wx2 + i4 * wy2 + i5 * wz2
    hz = i6 * wx2 + i7 * wy2 + i8 * wz2
    mx = tx - (wy2 * hz - wz2 * hy)
    my = ty - (wz2 * hx - wx2 * hz)
    mz = tz - (wx2 * hy - wy2 * hx)
    dqw2 = 0.5 * (-qx2 * wx2 - qy2 * wy2 - qz2 * wz2)
    dqx2 = 0.5 * (qw2 * wx2 + qy2 * wz2 - qz2 * wy2)
    dqy2 = 0.5 * (qw2 * wy2 - qx2 * wz2 + qz2 * wx2)
    dqz2 = 0.5 * (qw2 * wz2 + qx2 * wy2 - qy2 * wx2)
    dwx2 = j0 * mx + j1 * my + j2 * mz
    dwy2 = j3 * mx + j4 * my + j5 * mz
    dwz2 = j6 * mx + j7 * my + j8 * mz
    # stage 3
    vx3 = vx0 + h * ax2
    vy3 = vy0 + h * ay2
    vz3 = vz0 + h * az2
    qw3 = qw0 + h * dqw2
    qx3 = qx0 + h * dqx2
    qy3 = qy0 + h * dqy2
    qz3 = qz0 + h * dqz2
    wx3 = wx0 + h * dwx2
    wy3 = wy0 + h * dwy2
    wz3 = wz0 + h * dwz2
    r02 = 2.0 * (qx3 * qz3 + qw3 * qy3)
    r12 = 2.0 * (qy3 * qz3 - qw3 * qx3)
    r22 = 1.0 - 2.0 * (qx3 * qx3 + qy3 * qy3)
    ax3 = (-thrust_n * r02 - cd * (vx3 - wn)) / m
    ay3 = (-thrust_n * r12 - cd * (vy3 - we)) / m
    az3 = (-thrust_n * r22 - cd * (vz3 - wd)) / m + g
    hx = i0 * wx3 + i1 * wy3 + i2 * wz3
    hy = i3 * wx3 + i4 * wy3 + i5 * wz3
    hz = i6 * wx3 + i7 * wy3 + i8 * wz3
    mx = tx - (wy3 * hz - wz3 * hy)
    my = ty - (wz3 * hx - wx3 * hz)
    mz = tz - (wx3 * hy - wy3 * hx)
    dqw3 = 0.5 * (-qx3 * wx3 - qy3 * wy3 - qz3 * wz3)
    dqx3 = 0.5 * (qw3 * wx3 + qy3 * wz3 - qz3 * wy3)
    dqy3 = 0.5 * (qw3 * wy3 - qx3 * wz3 + qz3 * wx3)
    dqz3 = 0.5 * (qw3 * wz3 + qx3 * wy3 - qy3 * wx3)
    dwx3 = j0 * mx + j1 * my + j2 * mz
    dwy3 = j3 * mx + j4 * my + j5 * mz
    dwz3 = j6 * mx + j7 * my + j8 * mz
    # stage 4
    vx4 = vx0 + dt * ax3
    vy4 = vy0 + dt * ay3
    vz4 = vz0 + dt * az3
    qw4 = qw0 + dt * dqw3
    qx4 = qx0 + dt * dqx3
    qy4 = qy0 + dt * dqy3
    qz4 = qz0 + dt * dqz3
    wx4 = wx0 + dt * dwx3
    wy4 = wy0 + dt * dwy3
    wz4 = wz0 + dt * dwz3
    r02 = 2.0 * (qx4 * qz4 + qw4 * qy4)
    r12 = 2.0 * (qy4 * qz4 - qw4 * qx4)
    r22 = 1.0 - 2.0 * (qx4 * qx4 + qy4 * qy4)
    ax4 = (-thrust_n * r02 - cd * (vx4 - wn)) / m
    ay4 = (-thrust_n * r12 - cd * (vy4 - we)) / m
    az4 = (-thrust_n * r22 - cd * (vz4 - wd)) / m + g
    hx = i0 * wx4 + i1 * wy4 + i2 * wz4
    hy = i3 * wx4 + i4 * wy4 + i5 * wz4
    hz = i6 * wx4 + i7 * wy4 + i8 * wz4
    mx = tx - (wy4 * hz - wz4 * hy)
    my = ty - (wz4 * hx - wx4 * hz)
    mz = tz - (wx4 * hy - wy4 * hx)
    dqw4 = 0.5 * (-qx4 * wx4 - qy4 * wy4 - qz4 * wz4)
    dqx4 = 0.5 * (qw4 * wx4 + qy4 * wz4 - qz4 * wy4)
    dqy4 = 0.5 * (qw4 * wy4 - qx4 * wz4 + qz4 * wx4)
    dqz4 = 0.5 * (qw4 * wz4 + qx4 * wy4 - qy4 * wx4)
    dwx4 = j0 * mx + j1 * my + j2 * mz
    dwy4 = j3 * mx + j4 * my + j5 * mz
    dwz4 = j6 * mx + j7 * my + j8 * mz

    d6 = dt / 6.0
    qw = qw0 + d6 * (dqw1 + dqw4 + 2.0 * (dqw2 + dqw3))
    qx = qx0 + d6 * (dqx1 + dqx4 + 2.0 * (dqx2 + dqx3))
    qy = qy0 + d6 * (dqy1 + dqy4 + 2.0 * (dqy2 + dqy3))
    qz = qz0 + d6 * (dqz1 + dqz4 + 2.0 * (dqz2 + dqz3))
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (
        x0 + d6 * (vx0 + vx4 + 2.0 * (vx2 + vx3)),
        y0 + d6 * (vy0 + vy4 + 2.0 * (vy2 + vy3)),
        z0 + d6 * (vz0 + vz4 + 2.0 * (vz2 + vz3)),
        vx0 + d6 * (ax1 + ax4 + 2.0 * (ax2 + ax3)),
        vy0 + d6 * (ay1 + ay4 + 2.0 * (ay2 + ay3)),
        vz0 + d6 * (az1 + az4 + 2.0 * (az2 + az3)),
        qw * n, qx * n, qy * n, qz * n,
        wx0 + d6 * (dwx1 + dwx4 + 2.0 * (dwx2 + dwx3)),
        wy0 + d6 * (dwy1 + dwy4 + 2.0 * (dwy2 + dwy3)),
        wz0 + d6 * (dwz1 + dwz4 + 2.0 * (dwz2 + dwz3)),
    )


def rk4_step_reference(s: State, dt: float, thrust_n: float, tx: float, ty: float, tz: float,
                       p: RigidBodyParams) -> State:
    """:func:`rk4_step` written with four :func:`derivative` calls (the readable form)."""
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
