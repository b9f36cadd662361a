"""Motor and arm-servo dynamics: pure, exactly discretised update functions.

Both are integrated outside the rigid-body RK4 (operator splitting): their
first-order lags are advanced exactly over the step with a zero-order-hold input,
then held constant while the rigid body is integrated.
"""

from __future__ import annotations

import math


def lag_factor(dt_s: float, time_constant_s: float) -> float:
    """Exact first-order-lag blend factor 1 − exp(−dt/τ) (1 for τ = 0)."""
    if time_constant_s <= 0.0:
        return 1.0
    return 1.0 - math.exp(-dt_s / time_constant_s)


def motor_step(thrust_n: list[float], command_n: list[float], alpha: float,
               thrust_min_n: float, thrust_max_n: float, armed: bool) -> list[float]:
    """Advance four motor thrusts one step: saturate the command, then a first-order lag.

    Parameters
    ----------
    thrust_n : list of 4 float
        Current thrusts, N.
    command_n : list of 4 float
        Commanded thrusts, N (saturated to [thrust_min_n, thrust_max_n]; 0 when disarmed).
    alpha : float
        :func:`lag_factor` for the step and the motor time constant.
    """
    f0, f1, f2, f3 = thrust_n
    if not armed:
        return [f0 + alpha * (0.0 - f0), f1 + alpha * (0.0 - f1), f2 + alpha * (0.0 - f2),
                f3 + alpha * (0.0 - f3)]
    lo, hi = thrust_min_n, thrust_max_n
    c0, c1, c2, c3 = command_n
    # unrolled (1 kHz hot path): min/max calls and the loop cost more than the arithmetic
    c0 = lo if c0 < lo else (hi if c0 > hi else c0)
    c1 = lo if c1 < lo else (hi if c1 > hi else c1)
    c2 = lo if c2 < lo else (hi if c2 > hi else c2)
    c3 = lo if c3 < lo else (hi if c3 > hi else c3)
    return [f0 + alpha * (c0 - f0), f1 + alpha * (c1 - f1), f2 + alpha * (c2 - f2), f3 + alpha * (c3 - f3)]


def servo_step(angle_rad: list[float], setpoint_rad: list[float], target_rad: list[float],
               dt_s: float, rate_limit_rad_s: float, alpha: float, min_rad: float,
               max_rad: float) -> tuple[list[float], list[float]]:
    """Advance four arm servos one step.

    Model: an internal setpoint moves towards the (clamped) target at most at the
    rate limit; the arm angle follows the setpoint through a first-order lag
    (factor ``alpha``) and is clamped to the servo range.

    Returns
    -------
    (angles_rad, setpoints_rad) : lists of 4 float
    """
    max_step = rate_limit_rad_s * dt_s
    new_angles, new_sp = [], []
    for a, sp, tgt in zip(angle_rad, setpoint_rad, target_rad):
        tgt = min(max(tgt, min_rad), max_rad)
        d = tgt - sp
        if d > max_step:
            d = max_step
        elif d < -max_step:
            d = -max_step
        sp += d
        a += alpha * (sp - a)
        new_sp.append(sp)
        new_angles.append(min(max(a, min_rad), max_rad))
    return new_angles, new_sp
