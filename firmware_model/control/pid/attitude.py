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


def attitude_rate_setpoint(q_wxyz: np.ndarray, q_sp_wxyz: np.ndarray, tuning: AttitudePTuning,
                           yaw_rate_ff_rad_s: float = 0.0) -> np.ndarray:
    """Body-rate setpoint (FRD, rad/s, shape (3,)) for attitude ``q`` towards setpoint ``q_sp``.

    Pure: PX4's ``AttitudeControl::update`` with ``MC_ROLL_P``, ``MC_PITCH_P``, ``MC_YAW_P``,
    ``MC_YAW_WEIGHT`` and the ``MC_*RATE_MAX`` limits (module docstring).
    """
    q = np.asarray(q_wxyz, dtype=float)
    qd = np.asarray(q_sp_wxyz, dtype=float)
    q = q / math.sqrt(float(q @ q))
    qd = qd / math.sqrt(float(qd @ qd))
    yaw_w = min(max(tuning.yaw_weight, 0.0), 1.0)
    gains = np.array([tuning.roll_p, tuning.pitch_p, tuning.yaw_p / yaw_w if yaw_w > 1e-4 else tuning.yaw_p])
    # reduced setpoint: only the rotation that aligns the thrust axes
    e_z, e_z_d = quat_dcm_z(q), quat_dcm_z(qd)
    qd_red = quat_from_two_vectors(e_z, e_z_d)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = qd                      # a (near) half turn about x or y: the full setpoint
    else:
        qd_red = quat_multiply(qd_red, q)
    # mix the full and the reduced setpoint: keep MC_YAW_WEIGHT of the yaw rotation left
    q_mix = canonical(quat_multiply(quat_conjugate(qd_red), qd))
    w0 = min(max(q_mix[0], -1.0), 1.0)
    w3 = min(max(q_mix[3], -1.0), 1.0)
    qd = quat_multiply(qd_red, np.array([math.cos(yaw_w * math.acos(w0)), 0.0, 0.0,
                                         math.sin(yaw_w * math.asin(w3))]))
    qe = canonical(quat_multiply(quat_conjugate(q), qd))
    eq = 2.0 * qe[1:]
    rate_sp = eq * gains
    # yaw-rate feed-forward, rotated into the body frame (PX4: along the world z axis)
    if yaw_rate_ff_rad_s != 0.0:
        rate_sp = rate_sp + quat_rotate_inverse(q, np.array([0.0, 0.0, yaw_rate_ff_rad_s]))
    lim = np.array([tuning.roll_rate_max_rad_s, tuning.pitch_rate_max_rad_s, tuning.yaw_rate_max_rad_s])
    return np.clip(rate_sp, -lim, lim)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v (world) expressed in the body frame of q."""
    p = quat_multiply(quat_multiply(quat_conjugate(q), np.array([0.0, *v])), q)
    return p[1:]


__all__ = ["attitude_rate_setpoint", "canonical", "quat_conjugate", "quat_dcm_z", "quat_from_two_vectors",
           "quat_multiply", "quat_rotate_inverse"]
