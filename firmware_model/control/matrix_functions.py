"""The controller's build-time matrix functions on numpy alone: ``expm`` and ``solve_discrete_are``.

Both MPCs and the reference prefilter discretise their models with a matrix exponential, and
the position MPC takes its terminal weight from the discrete Riccati equation — once, at
start-up. ``scipy.linalg`` would do both, but importing it costs the controller process
~27 MB of its peak RSS (of ~100) and ~0.2 s of its start-up, for a few calls on matrices
of at most 16×16. These two functions do the same on numpy; ``tests/test_offline_numerics.py``
holds them to ``scipy.linalg.expm`` / ``solve_discrete_are`` (1e-13 / 1e-10 relative to the
largest entry) and to the recorded golden models.
"""

from __future__ import annotations

import math

import numpy as np

# Padé(13) coefficients and scaling threshold of Higham (2005), "The scaling and squaring
# method for the matrix exponential revisited": backward error below double precision
# for a 1-norm up to theta_13 (the algorithm of scipy.linalg.expm for larger norms).
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
           1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
           33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152

#: The doubling iteration of :func:`solve_discrete_are` stops at this relative change.
DARE_RTOL = 1e-14
DARE_MAX_ITERATIONS = 100


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a [13/13] Padé approximant.

    Parameters
    ----------
    m : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
        ``exp(m)``.
    """
    m = np.asarray(m, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"expm needs a square matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("expm: the matrix has non-finite entries")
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


def solve_discrete_are(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The stabilising solution X of ``X = AᵀXA − AᵀXB (R + BᵀXB)⁻¹ BᵀXA + Q``.

    The structure-preserving doubling algorithm (Chu, Fan, Lin & Wang 2004): with
    ``G = B R⁻¹ Bᵀ``, each step squares the closed loop, so the error falls quadratically
    (a dozen steps for the position MPC's model) to round-off.

    Parameters
    ----------
    a : ndarray, shape (n, n)
    b : ndarray, shape (n, m)
    q : ndarray, shape (n, n), symmetric positive semi-definite
    r : ndarray, shape (m, m), symmetric positive definite

    Raises
    ------
    ValueError
        Shapes that do not fit, non-finite entries, or no convergence (the pair (A, B) not
        stabilisable or (A, Q) with an unobservable mode on the unit circle).
    """
    a, b, q, r = (np.asarray(x, dtype=float) for x in (a, b, q, r))
    n, m = b.shape
    if a.shape != (n, n) or q.shape != (n, n) or r.shape != (m, m):
        raise ValueError(f"solve_discrete_are: shapes A {a.shape}, B {b.shape}, Q {q.shape}, R {r.shape} do not fit")
    if not all(np.all(np.isfinite(x)) for x in (a, b, q, r)):
        raise ValueError("solve_discrete_are: non-finite entries")
    ident = np.eye(n)
    ak = a.copy()
    gk = b @ np.linalg.solve(r, b.T)
    gk = 0.5 * (gk + gk.T)
    hk = 0.5 * (q + q.T)
    with np.errstate(over="ignore", invalid="ignore"):   # a diverging case ends in the check below
        for _ in range(DARE_MAX_ITERATIONS):
            w = ident + gk @ hk
            try:
                v1 = np.linalg.solve(w, ak)      # W⁻¹ A
                v2 = np.linalg.solve(w, gk)      # W⁻¹ G
            except np.linalg.LinAlgError:
                break
            h_next = hk + v1.T @ hk @ ak         # H + Aᵀ H W⁻¹ A  (H W⁻¹ = W⁻ᵀ H)
            gk = gk + ak @ v2 @ ak.T
            gk = 0.5 * (gk + gk.T)
            ak = ak @ v1
            h_next = 0.5 * (h_next + h_next.T)
            if not np.all(np.isfinite(h_next)):
                break
            change = float(np.max(np.abs(h_next - hk)))
            hk = h_next
            if change <= DARE_RTOL * max(1.0, float(np.max(np.abs(hk)))):
                return hk
    raise ValueError("solve_discrete_are: the doubling iteration did not converge (is (A, B) stabilisable?)")


__all__ = ["expm", "solve_discrete_are"]
