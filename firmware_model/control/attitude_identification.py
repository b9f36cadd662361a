"""Identify the first-order closed-loop attitude model used by the position MPC.

The position MPC models each closed attitude axis as ``d(y)/dt = (K u(t - d) - y) / tau``
(time constant ``tau``, DC gain ``K``, optional dead time ``d``). This module fits
``(tau, K, d)`` and an output offset to a recorded response (time, command, response) by
least squares on the *output error*, with numpy only:

* The command is taken as piecewise constant between samples (zero-order hold, how a
  controller applies it). For the system at rest at the initial command, the exact
  response is then::

      y(t) = b + K [u_0 + sum_j du_j h(t - t_j - d)],   h(s) = 1 - exp(-s / tau) for s > 0

  with ``du_j`` the command changes at the sample times ``t_j``. This is exact for any
  sampling (also non-uniform) and any real-valued delay.
* For fixed ``(tau, d)`` the model is linear in ``(K, b)``, solved by linear least squares
  (variable projection); the remaining 2-D search over ``(log tau, d)`` is a grid
  followed by successive zoomed grids around the best point.

Output-error least squares is unbiased under measurement noise on the response, unlike an
ARX (equation-error) fit ``y_{k+1} = a y_k + b u_k``, which is biased towards a faster
``tau`` when the response is noisy. The cost per evaluation is O(samples x command
changes): intended for steps, doublets or short multi-step records, not for dense
continuously varying commands.

The closed attitude loop (attitude MPC + motors + rigid body) is not exactly first order;
the fit returns the best first-order approximation together with its RMS residual and
R^2 so that the quality of that approximation can be judged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FirstOrderFit:
    """Result of :func:`fit_first_order_step`.

    Attributes
    ----------
    time_constant_s : float
        tau, s.
    gain : float
        K (response units per command unit).
    delay_s : float
        Dead time d, s (0 when not estimated).
    offset : float
        Output bias b (response units).
    rms_residual : float
        RMS of response minus fitted model (response units).
    r_squared : float
        1 - SSE / SST of the response.
    n_samples : int
    """

    time_constant_s: float
    gain: float
    delay_s: float
    offset: float
    rms_residual: float
    r_squared: float
    n_samples: int


def simulate_first_order(t_s: np.ndarray, command: np.ndarray, time_constant_s: float,
                         gain: float, delay_s: float = 0.0, offset: float = 0.0) -> np.ndarray:
    """Exact response of the delayed first-order model to a zero-order-held command.

    The system is at rest at ``gain * command[0] + offset`` before ``t_s[0]``.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Strictly increasing sample times, s.
    command : ndarray, shape (n,)
        Command samples, held until the next sample.
    time_constant_s, gain, delay_s, offset : float

    Returns
    -------
    ndarray, shape (n,)
        Model response at ``t_s``.
    """
    t = np.asarray(t_s, dtype=float)
    u = np.asarray(command, dtype=float)
    return offset + gain * (u[0] + _step_basis(t, u, time_constant_s, delay_s))


def _step_basis(t: np.ndarray, u: np.ndarray, tau: float, delay: float) -> np.ndarray:
    """``sum_j du_j h(t - t_j - d)`` for the command changes of ``u``."""
    du = np.diff(u)
    idx = np.nonzero(du)[0]
    if idx.size == 0:
        return np.zeros_like(t)
    # A change between samples j and j+1 is applied at t_{j+1} (ZOH of sample j+1).
    t_change = t[idx + 1] + delay
    s = t[:, None] - t_change[None, :]
    h = np.where(s > 0.0, -np.expm1(-np.maximum(s, 0.0) / tau), 0.0)
    return h @ du[idx]


def _linear_fit(t: np.ndarray, u: np.ndarray, y: np.ndarray, tau: float, delay: float
                ) -> tuple[float, float, float]:
    """Best ``(K, b)`` for fixed ``(tau, d)``; returns (K, b, SSE)."""
    phi = u[0] + _step_basis(t, u, tau, delay)
    reg = np.column_stack([phi, np.ones_like(phi)])
    coef, *_ = np.linalg.lstsq(reg, y, rcond=None)
    r = y - reg @ coef
    return float(coef[0]), float(coef[1]), float(r @ r)


def fit_first_order_step(t_s: np.ndarray, command: np.ndarray, response: np.ndarray, *,
                         estimate_delay: bool = True, max_delay_s: float | None = None,
                         time_constant_bounds_s: tuple[float, float] = (1e-3, 5.0),
                         grid_points: int = 41, zoom_rounds: int = 10) -> FirstOrderFit:
    """Fit ``tau``, ``K`` (and a delay, and an offset) to a recorded step response.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Strictly increasing sample times, s (n >= 10).
    command : ndarray, shape (n,)
        Commanded angle (or any input), held between samples; must change at least once.
    response : ndarray, shape (n,)
        Measured response (same units as ``gain * command``).
    estimate_delay : bool
        Fit a dead time in ``[0, max_delay_s]``; otherwise it is 0.
    max_delay_s : float, optional
        Upper bound of the delay search; default a quarter of the record after the first
        command change.
    time_constant_bounds_s : (float, float)
        Search interval of tau, s.
    grid_points : int
        Points per axis of the initial search grid over the whole box.
    zoom_rounds : int
        Number of refinements on an 11 x 11 grid spanning two cells either side of the
        best point so far (each shrinks the box by 2.5; ten rounds resolve ~1e-4 of the
        initial cell).
        

    Returns
    -------
    FirstOrderFit

    Raises
    ------
    ValueError
        Inconsistent shapes, non-finite data, non-increasing time, or no command change
        (an offline tool: bad records must be reported, not guessed).
    """
    t = np.asarray(t_s, dtype=float)
    u = np.asarray(command, dtype=float)
    y = np.asarray(response, dtype=float)
    if t.ndim != 1 or t.shape != u.shape or t.shape != y.shape:
        raise ValueError(f"t, command, response must be 1-D of equal length; got {t.shape}, "
                         f"{u.shape}, {y.shape}")
    if t.size < 10:
        raise ValueError(f"need at least 10 samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise ValueError("t, command and response must be finite")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    changes = np.nonzero(np.diff(u))[0]
    if changes.size == 0:
        raise ValueError("the command never changes: tau and K are not identifiable")
    tau_lo, tau_hi = time_constant_bounds_s
    if not (0 < tau_lo < tau_hi):
        raise ValueError(f"bad time_constant_bounds_s {time_constant_bounds_s!r}")
    if max_delay_s is None:
        max_delay_s = 0.25 * (t[-1] - t[changes[0] + 1])
    d_hi = max(0.0, float(max_delay_s)) if estimate_delay else 0.0

    def sse(log_tau: float, d: float) -> float:
        return _linear_fit(t, u, y, math.exp(log_tau), d)[2]

    lt_lo, lt_hi = math.log(tau_lo), math.log(tau_hi)
    box = (lt_lo, lt_hi, 0.0, d_hi)
    best = (math.inf, 0.5 * (lt_lo + lt_hi), 0.0)
    n_grid = grid_points
    for _ in range(zoom_rounds + 1):
        lts = np.linspace(box[0], box[1], n_grid)
        ds = np.linspace(box[2], box[3], n_grid) if d_hi > 0 else np.array([0.0])
        for lt in lts:
            for d in ds:
                e = sse(float(lt), float(d))
                if e < best[0]:
                    best = (e, float(lt), float(d))
        # Zoom: keep two grid cells either side of the best point, inside the bounds.
        wl = 2.0 * (box[1] - box[0]) / (n_grid - 1)
        wd = 2.0 * (box[3] - box[2]) / (n_grid - 1)
        box = (max(lt_lo, best[1] - wl), min(lt_hi, best[1] + wl),
               max(0.0, best[2] - wd), min(d_hi, best[2] + wd))
        n_grid = 11
    tau = math.exp(best[1])
    k, b, e = _linear_fit(t, u, y, tau, best[2])
    sst = float(np.sum((y - y.mean()) ** 2))
    return FirstOrderFit(
        time_constant_s=tau, gain=k, delay_s=best[2], offset=b,
        rms_residual=math.sqrt(e / y.size),
        r_squared=1.0 - e / sst if sst > 0 else float("nan"),
        n_samples=int(y.size),
    )
