"""Small rotation helpers for the EKF (Hamilton quaternions, scalar first, body FRD → world NED).

Pure functions on numpy arrays of shape (3,), (4,) and (3, 3); kept scalar inside
where numpy's per-call overhead would dominate (the EKF calls them every tick).

The ``*_f`` twins take and return tuples of Python floats (a rotation matrix as 9 floats,
row-major): the EKF's per-tick path keeps its 3-vectors and quaternions as floats, where
building a 3-element ndarray (~0.3 µs) costs more than the arithmetic. Same formulas, same
operation order as the array versions (``tests/test_lever_arm.py`` compares them).
"""

from __future__ import annotations

import math

import numpy as np


def rotation(q: np.ndarray) -> np.ndarray:
    """R(q), body → world, shape (3, 3)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array((
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))))


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ b."""
    aw, ax, ay, az = float(a[0]), float(a[1]), float(a[2]), float(a[3])
    bw, bx, by, bz = float(b[0]), float(b[1]), float(b[2]), float(b[3])
    return np.array((aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw))


def exp_rotvec(v: np.ndarray) -> np.ndarray:
    """The unit quaternion of the rotation vector ``v`` (rad)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    a = math.sqrt(x * x + y * y + z * z)
    if a < 1e-9:
        return np.array((1.0, 0.5 * x, 0.5 * y, 0.5 * z))
    s = math.sin(0.5 * a) / a
    return np.array((math.cos(0.5 * a), s * x, s * y, s * z))


def log_quaternion(q: np.ndarray) -> np.ndarray:
    """The rotation vector (rad) of a unit quaternion, shortest way (|angle| ≤ π)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return np.array((2.0 * x, 2.0 * y, 2.0 * z))
    k = 2.0 * math.atan2(n, w) / n
    return np.array((k * x, k * y, k * z))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for 3-vectors (numpy's ``cross`` costs ~30x this on 3 elements)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def conjugate(q: np.ndarray) -> np.ndarray:
    return np.array((float(q[0]), -float(q[1]), -float(q[2]), -float(q[3])))


def skew(v: np.ndarray) -> np.ndarray:
    """[v]×, so that skew(a) @ b = a × b."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def yaw_quaternion(yaw_rad: float) -> np.ndarray:
    return np.array((math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)))


# -- the same on tuples of floats (the EKF's hot path) ------------------------------------------
def rotation_f(q) -> tuple:
    """R(q) as 9 floats, row-major (the entries of :func:`rotation`)."""
    w, x, y, z = q
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def multiply_f(a, b) -> tuple:
    """a ⊗ b on 4-tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def exp_rotvec_f(x: float, y: float, z: float) -> tuple:
    """:func:`exp_rotvec` of (x, y, z)."""
    a = math.sqrt(x * x + y * y + z * z)
    if a < 1e-9:
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * x, s * y, s * z)


def log_quaternion_f(q) -> tuple:
    """:func:`log_quaternion` on a 4-tuple."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(n, w) / n
    return (k * x, k * y, k * z)


def normalized_f(q) -> tuple:
    """q / |q| on a 4-tuple."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def conjugate_f(q) -> tuple:
    return (q[0], -q[1], -q[2], -q[3])


def rotated_by_f(q, x: float, y: float, z: float) -> tuple:
    """``normalized_f(multiply_f(q, exp_rotvec_f(x, y, z)))`` in one call: the same operations in the
    same order (the same floats), without two calls and two tuples (the EKF's injection and output
    predictor run it every tick)."""
    a = math.sqrt(x * x + y * y + z * z)
    if a < 1e-9:
        bw, bx, by, bz = 1.0, 0.5 * x, 0.5 * y, 0.5 * z
    else:
        s = math.sin(0.5 * a) / a
        bw, bx, by, bz = math.cos(0.5 * a), s * x, s * y, s * z
    aw, ax, ay, az = q
    w = aw * bw - ax * bx - ay * by - az * bz
    i = aw * bx + ax * bw + ay * bz - az * by
    j = aw * by - ax * bz + ay * bw + az * bx
    k = aw * bz + ax * by - ay * bx + az * bw
    n = math.sqrt(w * w + i * i + j * j + k * k)
    return (w / n, i / n, j / n, k / n)


__all__ = ["conjugate_f", "exp_rotvec_f", "log_quaternion_f", "multiply_f", "normalized_f", "rotated_by_f",
           "rotation_f",
           "conjugate", "cross", "exp_rotvec", "log_quaternion", "multiply", "rotation", "skew", "yaw_quaternion"]
