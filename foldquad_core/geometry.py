"""Airframe geometry as pure functions of the arm angles (paper eqs. 1–6).

Frame convention (project-wide): body FRD — x forward, y right, z down — with its
origin at the geometric centre (GC) of the body, as in the paper. The paper writes
the motor positions (eq. 4) in a frame with y to the *left* and the lateral
component first; mapped to FRD, with servo pivots at (±l, ±w) and the arm
direction set by the servo angle θ (0 = sideways, π/2 = along the body axis):

=====  ===========  ============================  ============================
motor  position     x (forward)                   y (right)
=====  ===========  ============================  ============================
1      front-right  +(l + a·sin θ1)               +(w + a·cos θ1)
2      rear-right   −(l + a·sin θ2)               +(w + a·cos θ2)
3      rear-left    −(l + a·sin θ3)               −(w + a·cos θ3)
4      front-left   +(l + a·sin θ4)               −(w + a·cos θ4)
=====  ===========  ============================  ============================

Thrust acts along body −z, so a motor at r (relative to the CoG) with thrust f
produces the moment r × (0, 0, −f) = (−y·f, x·f, 0): τx = −Σ yᵢfᵢ, τy = Σ xᵢfᵢ.
Yaw reaction torques keep the paper's sign row (−κ, +κ, −κ, +κ) in FRD (the
propeller spin directions are defined so that this holds: motors 1 and 3 turn
one way, 2 and 4 the other).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe

# Sign pattern of the servo pivots and arm directions, per motor (x sign, y sign).
_SIGN_X = np.array([1.0, -1.0, -1.0, 1.0])
_SIGN_Y = np.array([1.0, 1.0, -1.0, -1.0])
#: Yaw reaction sign per motor (paper eq. 5, bottom row).
YAW_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0])


def arm_pivots_m(airframe: Airframe) -> np.ndarray:
    """Servo pivot positions relative to the GC, FRD, m, shape (4, 3)."""
    l, w = airframe.body_half_length_m, airframe.body_half_width_m
    return np.stack([_SIGN_X * l, _SIGN_Y * w, np.zeros(4)], axis=1)


def arm_directions(arm_angles_rad: np.ndarray) -> np.ndarray:
    """Unit vectors from each pivot towards its motor, FRD, shape (4, 3)."""
    th = np.asarray(arm_angles_rad, dtype=float)
    return np.stack([_SIGN_X * np.sin(th), _SIGN_Y * np.cos(th), np.zeros(4)], axis=1)


def motor_positions_gc_m(arm_angles_rad: np.ndarray, airframe: Airframe) -> np.ndarray:
    """Motor (thrust point) positions relative to the GC, FRD, m, shape (4, 3)."""
    pos = arm_pivots_m(airframe) + airframe.arm_length_m * arm_directions(arm_angles_rad)
    pos[:, 2] = airframe.motor_height_m
    return pos


def cog_offset_m(arm_angles_rad: np.ndarray, airframe: Airframe) -> np.ndarray:
    """CoG relative to the GC, FRD, m, shape (3,) (paper eq. 3).

    Body mass at its own CoG (``body_cog_offset_m``, the GC unless set), each arm's mass at
    its mid-point, each motor+propeller at the arm tip.
    """
    piv = arm_pivots_m(airframe)
    d = arm_directions(arm_angles_rad)
    arm_mid = piv + 0.5 * airframe.arm_length_m * d
    motors = motor_positions_gc_m(arm_angles_rad, airframe)
    moment = airframe.mass_arm_kg * arm_mid.sum(axis=0) + airframe.mass_motor_kg * motors.sum(axis=0)
    moment = airframe.mass_body_kg * np.asarray(airframe.body_cog_offset_m, dtype=float) + moment
    return moment / airframe.mass_kg


def motor_positions_m(arm_angles_rad: np.ndarray, airframe: Airframe) -> np.ndarray:
    """Motor positions relative to the CoG, FRD, m, shape (4, 3) (paper eq. 4)."""
    return motor_positions_gc_m(arm_angles_rad, airframe) - cog_offset_m(arm_angles_rad, airframe)


def _point_inertia(r: np.ndarray, m: float) -> np.ndarray:
    """Inertia of point masses ``m`` at rows of ``r`` about the origin, kg·m², (3, 3)."""
    r = np.atleast_2d(r)
    return m * (np.sum(r * r) * np.eye(3) - r.T @ r)


def inertia_geometry_kgm2(arm_angles_rad: np.ndarray, airframe: Airframe) -> np.ndarray:
    """Inertia about the CoG from the component model (paper eq. 6), kg·m², (3, 3).

    Body: its own diagonal inertia about the GC plus the parallel-axis term for the
    GC–CoG offset. Arms: thin rods of length a (own inertia m·a²/12 about their
    mid-point, perpendicular to the rod). Motors+props: point masses at the tips.
    Valid for any arm angles.
    """
    c = cog_offset_m(arm_angles_rad, airframe)
    piv = arm_pivots_m(airframe)
    d = arm_directions(arm_angles_rad)
    a = airframe.arm_length_m
    arm_mid = piv + 0.5 * a * d - c
    motors = motor_positions_gc_m(arm_angles_rad, airframe) - c
    body = np.asarray(airframe.body_cog_offset_m, dtype=float) - c
    inertia = np.diag(airframe.body_inertia_kgm2) + _point_inertia(body, airframe.mass_body_kg)
    inertia += _point_inertia(arm_mid, airframe.mass_arm_kg)
    inertia += airframe.mass_arm_kg * a * a / 12.0 * (4.0 * np.eye(3) - d.T @ d)
    inertia += _point_inertia(motors, airframe.mass_motor_kg)
    return inertia


def formation_residuals_kgm2(airframe: Airframe) -> np.ndarray:
    """Δₖ = I_table,k − diag I_geom(θₖ) for every formation, kg·m², shape (n_formations, 3)."""
    return np.array([np.asarray(f.inertia_table_kgm2)
                     - np.diag(inertia_geometry_kgm2(np.asarray(f.arm_angles_rad), airframe))
                     for f in airframe.formations])


def inertia_blended_kgm2(arm_angles_rad: np.ndarray, airframe: Airframe,
                         residuals: np.ndarray | None = None) -> np.ndarray:
    """Inertia used by the plant: the CAD table at the formations, continuous between.

    I(θ) = I_geom(θ) + diag(Σₖ wₖ(θ)·Δₖ), with Δₖ = I_table,k − diag I_geom(θₖ) the
    model's residual at formation k and inverse-distance weights
    wₖ ∝ 1/‖θ − θₖ‖² (normalised, distance in rad over the four arm angles).
    At a formation the weight of that formation is 1, so the table is reproduced
    exactly; the weights are continuous away from the formations, and since the
    residuals are within ~2 % the blend never departs far from the geometric model.

    ``residuals`` (from :func:`formation_residuals_kgm2`) may be passed in to avoid
    recomputing them on every call (they depend on the airframe only).
    """
    theta = np.asarray(arm_angles_rad, dtype=float)
    geom = inertia_geometry_kgm2(theta, airframe)
    res = formation_residuals_kgm2(airframe) if residuals is None else residuals
    dist2_arr = np.array([float(np.sum((theta - np.asarray(f.arm_angles_rad)) ** 2))
                          for f in airframe.formations])
    k = int(np.argmin(dist2_arr))
    if dist2_arr[k] < 1e-18:
        corr = res[k]
    else:
        w = 1.0 / dist2_arr
        corr = (w[:, None] * res).sum(axis=0) / w.sum()
    return geom + np.diag(corr)


def allocation_matrix(arm_angles_rad: np.ndarray, airframe: Airframe) -> np.ndarray:
    """Allocation matrix M(θ) of paper eq. 5: [T, τx, τy, τz] = M·f, shape (4, 4).

    Rows: collective thrust (N), roll, pitch and yaw torque about the CoG (FRD, N·m);
    columns: motor thrusts f1..f4 (N).
    """
    r = motor_positions_m(arm_angles_rad, airframe)
    return np.array([
        np.ones(4),
        -r[:, 1],
        r[:, 0],
        YAW_SIGNS * airframe.yaw_moment_coefficient_m,
    ])


def hover_thrusts_n(arm_angles_rad: np.ndarray, airframe: Airframe) -> np.ndarray:
    """Motor thrusts that hold hover (T = m·g, zero torque about the CoG), N, shape (4,)."""
    wrench = np.array([airframe.hover_thrust_n, 0.0, 0.0, 0.0])
    return np.linalg.solve(allocation_matrix(arm_angles_rad, airframe), wrench)


# ======================================================================================
# Scalar fast path: CoG, allocation and inertia in one pass (the plant's refresh while the arms move)
# ======================================================================================
@dataclass(frozen=True)
class GeometryConstants:
    """Airframe numbers :func:`geometry_snapshot_scalar` needs, as plain floats.

    Built once per airframe (:meth:`from_airframe`): reading them from the airframe
    dataclass and its formations on every refresh would cost as much as the arithmetic.

    Attributes
    ----------
    arm_length_m, body_half_length_m, body_half_width_m, motor_height_m : float
    mass_body_kg, mass_arm_kg, mass_motor_kg, mass_kg : float
    body_inertia_kgm2 : tuple of 3 float
        Diagonal of the body's own inertia about the GC, kg·m².
    yaw_moment_coefficient_m : float
    formation_angles_rad : tuple of 4-tuples of float
        Arm angles of each formation, rad (airframe order).
    residuals_kgm2 : tuple of 3-tuples of float
        :func:`formation_residuals_kgm2`, per formation.
    """

    arm_length_m: float
    body_half_length_m: float
    body_half_width_m: float
    motor_height_m: float
    mass_body_kg: float
    mass_arm_kg: float
    mass_motor_kg: float
    mass_kg: float
    body_inertia_kgm2: tuple[float, float, float]
    yaw_moment_coefficient_m: float
    formation_angles_rad: tuple[tuple[float, float, float, float], ...]
    residuals_kgm2: tuple[tuple[float, float, float], ...]
    body_cog_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_airframe(cls, airframe: Airframe, residuals: np.ndarray | None = None) -> "GeometryConstants":
        res = formation_residuals_kgm2(airframe) if residuals is None else residuals
        af = airframe
        return cls(
            float(af.arm_length_m), float(af.body_half_length_m), float(af.body_half_width_m),
            float(af.motor_height_m), float(af.mass_body_kg), float(af.mass_arm_kg),
            float(af.mass_motor_kg), float(af.mass_kg),
            tuple(float(v) for v in af.body_inertia_kgm2),  # type: ignore[arg-type]
            float(af.yaw_moment_coefficient_m),
            tuple(tuple(float(v) for v in f.arm_angles_rad) for f in af.formations),  # type: ignore[misc]
            tuple(tuple(float(v) for v in r) for r in np.asarray(res)),  # type: ignore[misc]
            tuple(float(v) for v in af.body_cog_offset_m),  # type: ignore[arg-type]
        )


def cog_offset_scalar(arm_angles_rad: Sequence[float], k: GeometryConstants) -> tuple[float, float, float]:
    """:func:`cog_offset_m` in scalar floats (the CoG alone, without the rest of the snapshot).

    The SITL's accelerometer evaluates it at the last three physics steps while the arms
    move (the lever arm's ċ and c̈, :mod:`foldquad_sitl.lever_arm`); equal to the reference
    to a few ulp (``tests/test_lever_arm.py``).

    Returns
    -------
    tuple of 3 float
        CoG relative to the GC, FRD, m.
    """
    t0, t1, t2, t3 = (float(arm_angles_rad[0]), float(arm_angles_rad[1]), float(arm_angles_rad[2]),
                      float(arm_angles_rad[3]))
    a = k.arm_length_m
    ll, ww = k.body_half_length_m, k.body_half_width_m
    # sum over the arms of (pivot + s·a·direction), s = 1/2 for the arm's mid-point, 1 for the motor
    sdx = math.sin(t0) - math.sin(t1) - math.sin(t2) + math.sin(t3)
    sdy = math.cos(t0) + math.cos(t1) - math.cos(t2) - math.cos(t3)
    spx = ll - ll - ll + ll
    spy = ww + ww - ww - ww
    m_arm, m_mot, m_tot = k.mass_arm_kg, k.mass_motor_kg, k.mass_kg
    mb = k.mass_body_kg
    bx, by, bz = k.body_cog_offset_m
    cx = (mb * bx + (m_arm * (spx + 0.5 * a * sdx) + m_mot * (spx + a * sdx))) / m_tot
    cy = (mb * by + (m_arm * (spy + 0.5 * a * sdy) + m_mot * (spy + a * sdy))) / m_tot
    cz = (mb * bz + 4.0 * m_mot * k.motor_height_m) / m_tot
    return (cx, cy, cz)


def arms_moved(arm_angles_rad: Sequence[float], since: Sequence[float] | None, tol_rad: float = 1e-3) -> bool:
    """Whether 4 arm angles differ from ``since`` (None: nothing cached yet) by more than ``tol_rad``
    on any arm: when a cached :func:`geometry_snapshot_scalar` is due again (plain floats)."""
    if since is None:
        return True
    a, b = arm_angles_rad, since
    return a != b and max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2]), abs(a[3] - b[3])) > tol_rad


def geometry_snapshot_scalar(arm_angles_rad: Sequence[float], k: GeometryConstants,
                             ) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """CoG offset, allocation matrix and blended inertia in one pass, in scalar Python floats.

    The same model as :func:`cog_offset_m`, :func:`allocation_matrix` and
    :func:`inertia_blended_kgm2` (the references; ``tests/test_fast_paths.py`` compares),
    computed from one evaluation of the pivots and arm directions: the plant refreshes
    its geometry every physics step while the arms move, where the separate functions
    would recompute the same quantities many times and numpy on 4-element arrays spends
    its time in per-call overhead.

    Parameters
    ----------
    arm_angles_rad : sequence of 4 float
        θ1..θ4, rad.
    k : GeometryConstants

    Returns
    -------
    cog : tuple of 3 float
        CoG relative to the GC, FRD, m.
    allocation : tuple of 16 float
        M(θ), row-major (rows T, τx, τy, τz; columns f1..f4).
    inertia : tuple of 9 float
        Blended inertia about the CoG, row-major, kg·m².

    Notes
    -----
    Equal to the reference functions up to the order of the arithmetic (tested to a few
    ulp of the largest entry).
    """
    t0, t1, t2, t3 = (float(arm_angles_rad[0]), float(arm_angles_rad[1]), float(arm_angles_rad[2]),
                      float(arm_angles_rad[3]))
    a = k.arm_length_m
    ha = 0.5 * a
    ll, ww = k.body_half_length_m, k.body_half_width_m
    # arm directions (sign pattern as _SIGN_X / _SIGN_Y)
    dx0, dx1, dx2, dx3 = math.sin(t0), -math.sin(t1), -math.sin(t2), math.sin(t3)
    dy0, dy1, dy2, dy3 = math.cos(t0), math.cos(t1), -math.cos(t2), -math.cos(t3)
    px0, px1, px2, px3 = ll, -ll, -ll, ll
    py0, py1, py2, py3 = ww, ww, -ww, -ww
    mx0, mx1, mx2, mx3 = px0 + a * dx0, px1 + a * dx1, px2 + a * dx2, px3 + a * dx3
    my0, my1, my2, my3 = py0 + a * dy0, py1 + a * dy1, py2 + a * dy2, py3 + a * dy3
    hx0, hx1, hx2, hx3 = px0 + ha * dx0, px1 + ha * dx1, px2 + ha * dx2, px3 + ha * dx3
    hy0, hy1, hy2, hy3 = py0 + ha * dy0, py1 + ha * dy1, py2 + ha * dy2, py3 + ha * dy3
    m_arm, m_mot, m_tot = k.mass_arm_kg, k.mass_motor_kg, k.mass_kg
    zc = k.motor_height_m
    mb = k.mass_body_kg
    bx, by, bz = k.body_cog_offset_m
    cx = (mb * bx + (m_arm * (hx0 + hx1 + hx2 + hx3) + m_mot * (mx0 + mx1 + mx2 + mx3))) / m_tot
    cy = (mb * by + (m_arm * (hy0 + hy1 + hy2 + hy3) + m_mot * (my0 + my1 + my2 + my3))) / m_tot
    cz = (mb * bz + 4.0 * m_mot * zc) / m_tot
    rx0, rx1, rx2, rx3 = mx0 - cx, mx1 - cx, mx2 - cx, mx3 - cx
    ry0, ry1, ry2, ry3 = my0 - cy, my1 - cy, my2 - cy, my3 - cy
    rz = zc - cz
    kap = k.yaw_moment_coefficient_m
    alloc = (1.0, 1.0, 1.0, 1.0,
             -ry0, -ry1, -ry2, -ry3,
             rx0, rx1, rx2, rx3,
             -kap, kap, -kap, kap)   # YAW_SIGNS · κ
    ax0, ax1, ax2, ax3 = hx0 - cx, hx1 - cx, hx2 - cx, hx3 - cx
    ay0, ay1, ay2, ay3 = hy0 - cy, hy1 - cy, hy2 - cy, hy3 - cy
    az = -cz
    # point-mass sums: body (one point at its own CoG, relative to the vehicle's), arm mid-points, motors
    ex, ey, ez = bx - cx, by - cy, bz - cz
    ixx = mb * (ey * ey + ez * ez)
    iyy = mb * (ex * ex + ez * ez)
    izz = mb * (ex * ex + ey * ey)
    ixy = -mb * (ex * ey)
    ixz = -mb * (ex * ez)
    iyz = -mb * (ey * ez)
    xx = ax0 * ax0 + ax1 * ax1 + ax2 * ax2 + ax3 * ax3
    yy = ay0 * ay0 + ay1 * ay1 + ay2 * ay2 + ay3 * ay3
    zz = 4.0 * az * az
    xy = ax0 * ay0 + ax1 * ay1 + ax2 * ay2 + ax3 * ay3
    xz = (ax0 + ax1 + ax2 + ax3) * az
    yz = (ay0 + ay1 + ay2 + ay3) * az
    ixx += m_arm * (yy + zz)
    iyy += m_arm * (xx + zz)
    izz += m_arm * (xx + yy)
    ixy -= m_arm * xy
    ixz -= m_arm * xz
    iyz -= m_arm * yz
    xx = rx0 * rx0 + rx1 * rx1 + rx2 * rx2 + rx3 * rx3
    yy = ry0 * ry0 + ry1 * ry1 + ry2 * ry2 + ry3 * ry3
    zz = 4.0 * rz * rz
    xy = rx0 * ry0 + rx1 * ry1 + rx2 * ry2 + rx3 * ry3
    xz = (rx0 + rx1 + rx2 + rx3) * rz
    yz = (ry0 + ry1 + ry2 + ry3) * rz
    ixx += m_mot * (yy + zz)
    iyy += m_mot * (xx + zz)
    izz += m_mot * (xx + yy)
    ixy -= m_mot * xy
    ixz -= m_mot * xz
    iyz -= m_mot * yz
    rod = m_arm * a * a / 12.0
    ixx += rod * (4.0 - (dx0 * dx0 + dx1 * dx1 + dx2 * dx2 + dx3 * dx3))
    iyy += rod * (4.0 - (dy0 * dy0 + dy1 * dy1 + dy2 * dy2 + dy3 * dy3))
    izz += rod * 4.0
    ixy -= rod * (dx0 * dy0 + dx1 * dy1 + dx2 * dy2 + dx3 * dy3)
    bi = k.body_inertia_kgm2
    ixx += bi[0]
    iyy += bi[1]
    izz += bi[2]
    # residual blend (inertia_blended_kgm2): exact at a formation, inverse-distance between
    best = -1
    best_d2 = math.inf
    d2s = []
    for n, (f0, f1, f2, f3) in enumerate(k.formation_angles_rad):
        d2 = (f0 - t0) ** 2 + (f1 - t1) ** 2 + (f2 - t2) ** 2 + (f3 - t3) ** 2
        d2s.append(d2)
        if d2 < best_d2:
            best, best_d2 = n, d2
    res = k.residuals_kgm2
    if best_d2 < 1e-18:
        c0, c1, c2 = res[best]
    else:
        ws = c0 = c1 = c2 = 0.0
        for d2, (r0, r1, r2) in zip(d2s, res):
            wgt = 1.0 / d2
            ws += wgt
            c0 += wgt * r0
            c1 += wgt * r1
            c2 += wgt * r2
        c0, c1, c2 = c0 / ws, c1 / ws, c2 / ws
    ixx += c0
    iyy += c1
    izz += c2
    inertia = (ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)
    return (cx, cy, cz), alloc, inertia
