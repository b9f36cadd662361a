"""mc_att_control: quaternion attitude P → body-rate setpoint (PX4's ``AttitudeControl::update``).

The error is the rotation from the estimate q to the setpoint q_d; its vector part, doubled
(2·sin(α/2)·axis), times the P gains gives the rate setpoint. Yaw is de-prioritised as PX4
does: the setpoint is first reduced to the shortest rotation that aligns the thrust axes
(roll/pitch only), then only ``MC_YAW_WEIGHT`` of the remaining yaw rotation is added back,
and the yaw gain is divided by the weight so the yaw response keeps ``MC_YAW_P``. Rates are
limited per axis (``MC_*RATE_MAX``). Quaternions (w, x, y, z), FRD → NED.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.control.pid.position import cross3, norm3
from firmware_model.control.pid.tuning import AttitudePTuning


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b, (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_dcm_z(q: np.ndarray) -> np.ndarray:
    """Third column of the rotation matrix of q: the body z axis in the world frame."""
    w, x, y, z = q
    return np.array([2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z])


def quat_from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The shortest rotation taking unit vector ``src`` onto ``dst`` (PX4's ``Quatf(src, dst)``)."""
    cr = cross3(src, dst)
    dt = float(src @ dst)
    if norm3(cr) < 1e-6 and dt < 0.0:
        # opposite vectors: a half turn about any axis normal to src
        axis = cross3(src, np.array([1.0, 0.0, 0.0]))
        if norm3(axis) < 1e-6:
            axis = cross3(src, np.array([0.0, 1.0, 0.0]))
        axis /= norm3(axis)
        return np.array([0.0, *axis])
    q = np.array([dt + math.sqrt(float(src @ src) * float(dst @ dst)), cr[0], cr[1], cr[2]])
    return q / math.sqrt(float(q @ q))


def canonical(q: np.ndarray) -> np.ndarray:
    """The same rotation with w ≥ 0 (the shorter way round)."""
    return -q if q[0] < 0.0 else q


def _qmul(a0, a1, a2, a3, b0, b1, b2, b3) -> tuple[float, float, float, float]:
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


def _dcm_z(w, x, y, z) -> tuple[float, float, float]:
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


def attitude_rate_setpoint(q_wxyz, q_sp_wxyz, tuning: AttitudePTuning,
                           yaw_rate_ff_rad_s: float = 0.0) -> np.ndarray:
    """Body-rate setpoint (FRD, rad/s, shape (3,)) for attitude ``q`` towards setpoint ``q_sp``.

    Pure: PX4's ``AttitudeControl::update`` with ``MC_ROLL_P``, ``MC_PITCH_P``, ``MC_YAW_P``,
    ``MC_YAW_WEIGHT`` and the ``MC_*RATE_MAX`` limits (module docstring). Plain floats inside
    (numpy's per-call cost on 4-vectors was most of the loop's time).
    """
    q0, q1, q2, q3 = (float(v) for v in q_wxyz)
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
    d0, d1, d2, d3 = (float(v) for v in q_sp_wxyz)
    n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3)
    d0, d1, d2, d3 = d0 / n, d1 / n, d2 / n, d3 / n
    yaw_w = min(max(tuning.yaw_weight, 0.0), 1.0)
    yaw_gain = tuning.yaw_p / yaw_w if yaw_w > 1e-4 else tuning.yaw_p
    # reduced setpoint: only the rotation that aligns the thrust axes
    ez = _dcm_z(q0, q1, q2, q3)
    ezd = _dcm_z(d0, d1, d2, d3)
    c0, c1, c2 = (ez[1] * ezd[2] - ez[2] * ezd[1], ez[2] * ezd[0] - ez[0] * ezd[2], ez[0] * ezd[1] - ez[1] * ezd[0])
    dot = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
    if math.sqrt(c0 * c0 + c1 * c1 + c2 * c2) < 1e-6 and dot < 0.0:
        r = quat_from_two_vectors(np.array(ez), np.array(ezd))       # opposite axes: the rare case
        t0, t1, t2, t3 = (float(v) for v in r)
    else:
        t0 = dot + math.sqrt((ez[0] ** 2 + ez[1] ** 2 + ez[2] ** 2) * (ezd[0] ** 2 + ezd[1] ** 2 + ezd[2] ** 2))
        n = math.sqrt(t0 * t0 + c0 * c0 + c1 * c1 + c2 * c2)
        t0, t1, t2, t3 = t0 / n, c0 / n, c1 / n, c2 / n
    if abs(t1) > 1.0 - 1e-5 or abs(t2) > 1.0 - 1e-5:
        r0, r1, r2, r3 = d0, d1, d2, d3          # a (near) half turn about x or y: the full setpoint
    else:
        r0, r1, r2, r3 = _qmul(t0, t1, t2, t3, q0, q1, q2, q3)
    # mix the full and the reduced setpoint: keep MC_YAW_WEIGHT of the yaw rotation left
    m0, m1, m2, m3 = _qmul(r0, -r1, -r2, -r3, d0, d1, d2, d3)
    if m0 < 0.0:
        m0, m3 = -m0, -m3
    w0 = min(max(m0, -1.0), 1.0)
    w3 = min(max(m3, -1.0), 1.0)
    f0, f1, f2, f3 = _qmul(r0, r1, r2, r3, math.cos(yaw_w * math.acos(w0)), 0.0, 0.0,
                           math.sin(yaw_w * math.asin(w3)))
    e0, e1, e2, e3 = _qmul(q0, -q1, -q2, -q3, f0, f1, f2, f3)
    if e0 < 0.0:
        e1, e2, e3 = -e1, -e2, -e3
    rx, ry, rz = 2.0 * e1 * tuning.roll_p, 2.0 * e2 * tuning.pitch_p, 2.0 * e3 * yaw_gain
    # yaw-rate feed-forward, rotated into the body frame (PX4: along the world z axis)
    if yaw_rate_ff_rad_s != 0.0:
        ff = quat_rotate_inverse(np.array([q0, q1, q2, q3]), np.array([0.0, 0.0, yaw_rate_ff_rad_s]))
        rx, ry, rz = rx + float(ff[0]), ry + float(ff[1]), rz + float(ff[2])
    lr, lp, ly = tuning.roll_rate_max_rad_s, tuning.pitch_rate_max_rad_s, tuning.yaw_rate_max_rad_s
    return np.array([min(max(rx, -lr), lr), min(max(ry, -lp), lp), min(max(rz, -ly), ly)])


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v (world) expressed in the body frame of q."""
    p = quat_multiply(quat_multiply(quat_conjugate(q), np.array([0.0, *v])), q)
    return p[1:]


__all__ = ["attitude_rate_setpoint", "canonical", "quat_conjugate", "quat_dcm_z", "quat_from_two_vectors",
           "quat_multiply", "quat_rotate_inverse"]
