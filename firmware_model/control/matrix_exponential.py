"""Matrix exponential for exact zero-order-hold discretisation (numpy only).

scipy is not a dependency of the project; both MPCs and the reference prefilter use this
one function to discretise their continuous models.
"""

from __future__ import annotations

import math

import numpy as np


# Padé(13) coefficients and scaling threshold of Higham (2005), "The scaling and squaring
# method for the matrix exponential revisited": backward error below double precision
# for a 1-norm up to theta_13.
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
           1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
           33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def matrix_exponential(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a [13/13] Padé approximant.

    Parameters
    ----------
    m : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
        ``exp(m)`` (numpy only; scipy is not a dependency of the project).
    """
    m = np.asarray(m, dtype=float)
    n = m.shape[0]
    norm = float(np.max(np.sum(np.abs(m), axis=0))) if m.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / _THETA13)))) if norm > _THETA13 else 0
    a = m / (2.0 ** s)
    b = _PADE13
    ident = np.eye(n)
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2)
             + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * ident)
    v = (a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2)
         + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * ident)
    r = np.linalg.solve(v - u, v + u)
    for _ in range(s):
        r = r @ r
    return r
