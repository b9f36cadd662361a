"""Motor mixer of the airframe's low-level board: wrench setpoint → motor thrusts (pure).

Shared by both processes: the SITL's board mixes with it (on the *true* airframe), and the
controller's motor-failure detector uses it to know what each motor was asked for, as
PX4's failure detector reads the control allocator's output (on the *nominal* airframe).
Uses M(θ_measured)⁻¹ from :func:`foldquad_core.geometry.allocation_matrix` with the
*measured* servo angles. Saturation priority (PX4-style, documented in the README):

1. roll/pitch torque — kept in full whenever some collective thrust makes it fit;
   otherwise scaled down (direction kept) as little as possible;
2. collective thrust — shifted (scaled) to make room for roll/pitch, kept as close
   to the setpoint as the bounds allow;
3. yaw torque — gets whatever headroom is left, scaled down (not clipped per motor).

Whatever cannot be allocated is reported as the unallocated wrench
(setpoint − M·f), so nothing is lost silently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MixerResult:
    """Output of :func:`mix`.

    Attributes
    ----------
    thrust_n : ndarray, shape (4,)
        Motor thrust commands, N, within [f_min, f_max].
    unallocated : ndarray, shape (4,)
        Setpoint minus achieved [T (N), τx, τy, τz (N·m)].
    saturated : bool
        True when any channel was reduced.
    """

    thrust_n: np.ndarray
    unallocated: np.ndarray
    saturated: bool


def _scale_limit(base: np.ndarray, direction: np.ndarray, f_min: float, f_max: float) -> float:
    """Largest k in [0, 1] with f_min ≤ base + k·direction ≤ f_max (base assumed inside)."""
    k = 1.0
    for b, d in zip(base, direction):
        if d > 1e-15:
            k = min(k, (f_max - b) / d)
        elif d < -1e-15:
            k = min(k, (f_min - b) / d)
    return max(0.0, k)


def _thrust_interval(k_rp: float, a: np.ndarray, b: np.ndarray, f_min: float, f_max: float) -> tuple[float, float]:
    """Interval of thrust scale k_T with f_min ≤ k_T·a + k_rp·b ≤ f_max (a > 0)."""
    lo = float(np.max((f_min - k_rp * b) / a))
    hi = float(np.min((f_max - k_rp * b) / a))
    return lo, hi


def mix_unsaturated(wrench: tuple[float, float, float, float], allocation_inv: tuple[float, ...],
                    f_min: float, f_max: float) -> tuple[float, float, float, float] | None:
    """Fast path of :func:`mix` in scalar floats: the motor thrusts if no channel saturates.

    Parameters
    ----------
    wrench : tuple of 4 float
        [T (N), τx, τy, τz (N·m)].
    allocation_inv : tuple of 16 float
        M(θ_measured)⁻¹, row-major.
    f_min, f_max : float
        Motor thrust bounds, N.

    Returns
    -------
    tuple of 4 float or None
        ``mix(...).thrust_n`` when the unsaturated allocation fits the bounds (the
        usual case in flight; same sums in the same order), else None: the caller runs
        :func:`mix` for the saturation logic. A non-finite wrench also gives None.
    """
    w0, w1, w2, w3 = wrench
    out = []
    lo, hi = f_min - 1e-12, f_max + 1e-12
    for i in (0, 4, 8, 12):
        # (thrust part + roll/pitch part) + yaw part, the grouping of mix()
        f = (allocation_inv[i] * w0 + (allocation_inv[i + 1] * w1 + allocation_inv[i + 2] * w2)
             + allocation_inv[i + 3] * w3)
        if not (lo <= f <= hi):
            return None
        out.append(f_min if f < f_min else (f_max if f > f_max else f))
    return (out[0], out[1], out[2], out[3])


def mix(wrench: np.ndarray, allocation_inv: np.ndarray, allocation: np.ndarray,
        f_min: float, f_max: float) -> MixerResult:
    """Allocate a wrench setpoint [T (N), τx, τy, τz (N·m)] to four motor thrusts.

    Parameters
    ----------
    wrench : ndarray, shape (4,)
    allocation_inv, allocation : ndarray, shape (4, 4)
        M(θ_measured)⁻¹ and M(θ_measured).
    f_min, f_max : float
        Motor thrust bounds, N.
    """
    w = np.asarray(wrench, dtype=float)
    col_t = allocation_inv[:, 0]          # thrust distribution (positive: hover about the CoG)
    u_t = col_t * w[0]
    u_rp = allocation_inv[:, 1:3] @ w[1:3]
    u_y = allocation_inv[:, 3] * w[3]
    f = u_t + u_rp + u_y
    if np.all(f >= f_min - 1e-12) and np.all(f <= f_max + 1e-12):
        return MixerResult(np.clip(f, f_min, f_max), np.zeros(4), False)

    # Collective scale k_T (free, lowest priority after yaw) and roll/pitch scale k_rp.
    a = col_t
    k_rp = 1.0
    lo, hi = _thrust_interval(1.0, a, u_rp, f_min, f_max)
    if lo > hi:
        # Bisection on k_rp: feasibility is monotone (k_rp = 0 is feasible).
        lo_k, hi_k = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo_k + hi_k)
            l_, h_ = _thrust_interval(mid, a, u_rp, f_min, f_max)
            if l_ <= h_:
                lo_k = mid
            else:
                hi_k = mid
        k_rp = lo_k
        lo, hi = _thrust_interval(k_rp, a, u_rp, f_min, f_max)
    k_t = min(max(w[0], lo), hi)
    base = k_t * a + k_rp * u_rp
    base = np.clip(base, f_min, f_max)
    k_y = _scale_limit(base, u_y, f_min, f_max)
    f = np.clip(base + k_y * u_y, f_min, f_max)
    return MixerResult(f, w - allocation @ f, True)
