"""Closed-form inverses of 3×3 and 4×4 matrices held as row-major float tuples.

The plant inverts its inertia (3×3) and allocation matrix (4×4) at every geometry
refresh while the arms move, the controller's morphing preview the allocation matrix once per
control step of a change; ``numpy.linalg.inv`` spends ~10 µs per call in overhead on
matrices this small, the cofactor formulas below ~1–2 µs. Both matrices are well
conditioned (inertia: positive definite, cond < 10; allocation: cond ~ 10² at the
formations), so cofactor expansion loses nothing measurable against LU (tested against
``numpy.linalg.inv`` to 1e-12 relative).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from numpy.linalg import LinAlgError


def inverse_3x3(a: Sequence[float]) -> tuple[float, ...]:
    """Inverse of a 3×3 matrix, row-major 9 floats in and out.

    Raises
    ------
    numpy.linalg.LinAlgError
        Singular (zero or non-finite determinant), as ``numpy.linalg.inv`` would.
    """
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        raise LinAlgError(f"singular 3x3 matrix (det {det!r})")
    r = 1.0 / det
    return (c00 * r, (a02 * a21 - a01 * a22) * r, (a01 * a12 - a02 * a11) * r,
            c01 * r, (a00 * a22 - a02 * a20) * r, (a02 * a10 - a00 * a12) * r,
            c02 * r, (a01 * a20 - a00 * a21) * r, (a00 * a11 - a01 * a10) * r)


def inverse_4x4(a: Sequence[float]) -> tuple[float, ...]:
    """Inverse of a 4×4 matrix, row-major 16 floats in and out (Laplace expansion by 2×2 minors).

    Raises
    ------
    numpy.linalg.LinAlgError
        Singular (zero or non-finite determinant).
    """
    (a00, a01, a02, a03, a10, a11, a12, a13,
     a20, a21, a22, a23, a30, a31, a32, a33) = a
    s0 = a00 * a11 - a10 * a01
    s1 = a00 * a12 - a10 * a02
    s2 = a00 * a13 - a10 * a03
    s3 = a01 * a12 - a11 * a02
    s4 = a01 * a13 - a11 * a03
    s5 = a02 * a13 - a12 * a03
    c5 = a22 * a33 - a32 * a23
    c4 = a21 * a33 - a31 * a23
    c3 = a21 * a32 - a31 * a22
    c2 = a20 * a33 - a30 * a23
    c1 = a20 * a32 - a30 * a22
    c0 = a20 * a31 - a30 * a21
    det = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    if det == 0.0 or not math.isfinite(det):
        raise LinAlgError(f"singular 4x4 matrix (det {det!r})")
    r = 1.0 / det
    return (
        (a11 * c5 - a12 * c4 + a13 * c3) * r, (-a01 * c5 + a02 * c4 - a03 * c3) * r,
        (a31 * s5 - a32 * s4 + a33 * s3) * r, (-a21 * s5 + a22 * s4 - a23 * s3) * r,
        (-a10 * c5 + a12 * c2 - a13 * c1) * r, (a00 * c5 - a02 * c2 + a03 * c1) * r,
        (-a30 * s5 + a32 * s2 - a33 * s1) * r, (a20 * s5 - a22 * s2 + a23 * s1) * r,
        (a10 * c4 - a11 * c2 + a13 * c0) * r, (-a00 * c4 + a01 * c2 - a03 * c0) * r,
        (a30 * s4 - a31 * s2 + a33 * s0) * r, (-a20 * s4 + a21 * s2 - a23 * s0) * r,
        (-a10 * c3 + a11 * c1 - a12 * c0) * r, (a00 * c3 - a01 * c1 + a02 * c0) * r,
        (-a30 * s3 + a31 * s1 - a32 * s0) * r, (a20 * s3 - a21 * s1 + a22 * s0) * r,
    )


__all__ = ["inverse_3x3", "inverse_4x4"]
