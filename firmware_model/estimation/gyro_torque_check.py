"""The gyro against the motor torques: a check that needs no attitude reference (issue 17).

With GPS aiding nothing measures the attitude fast enough to check the gyro against (the
magnetometer sees two axes, GPS velocity the tilt over seconds), and a gyro that reads
plausible but wrong rates (FAILURE_TYPE WRONG: mounted turned 90° about body z) makes the
attitude loop unstable: the vehicle tumbles within half a second. The physics still checks
it: the change of the gyro's reading over a short window must be the angular acceleration
the measured motor thrusts give, α = I⁻¹ M(θ) f (the allocation matrix's torque rows and the
inertia of the controller's airframe at the measured arm angles, as the gyro fallback's
:class:`~firmware_model.estimation.mocap_rates.TorqueModel`, without its gyroscopic term
I⁻¹ (ω × I ω): at most 0.14 rad/s² in the healthy GPS flights measured, |ω_xy| ≤ 0.76 rad/s,
|ω_z| ≤ 0.29 rad/s; left out for the cost, a 2x4 product a tick). A gyro turned about z reads
the roll acceleration on the pitch axis and the pitch acceleration on the roll axis; the
residual is √2 |α|.

Per IMU sample k (the mean rate over the tick that ends at t_k, PX4's delta-angle convention)
the difference g_k − g_{k−1} is the integral of α against a triangle centred on t_{k−1};
with α known at the tick instants (the thrusts of ACTUATOR_OUTPUT_STATUS) that is
dt·(α_{k−2}/6 + 2 α_{k−1}/3 + α_k/6). The residual e_k = (g_k − g_{k−1}) − that, on the roll
and pitch axes (yaw's torque is the rotors' drag, less well known, and a turned gyro leaves
it alone), is summed over ``window_s``; the statistic is |Σ e| / window, in rad/s².

What the model leaves out is slow: a CoG off the nominal one makes the thrusts that hold the
attitude read as a torque (10 mm at 10 N: 0.1 N·m, 23 rad/s² on this inertia), and so do
wind and drag. That part is learned as a bias, a first-order low-pass of the residual with
time constant ``bias_tau_s``, and taken off; a turned gyro's residual grows within tens of
milliseconds, far faster.

On the ground the ground holds the vehicle still against whatever torque the motors make (on
a spin-up the model reads up to 20 rad/s² that the gyro rightly does not). The bias is learned
while the motors carry at least half the weight, and the statistic is judged only after
``3 · bias_tau_s`` of that (what the last of the spin-up on the ground taught the bias, 0.2–0.3 s
in the SITL, has decayed to 5 %; a CoG error's bias has been learned to 5 %) and only while the
gyro reads a rotation on every sample of the window (a window that holds the last
ground samples, or a calm hover whose rates are noise, says nothing; so a gyro that reads
nothing while the vehicle turns — STUCK near zero — is not caught here, the attitude failure
detector remains for it). The gyro fails when the statistic stays above ``gate_rad_s2`` for
``trigger_s``.

Pure floats, no I/O; :class:`~firmware_model.estimation.ekf.ErrorStateEkf` runs it without
motion capture (with it, the gyro is checked against the motion-capture attitude and rates).
"""

from __future__ import annotations

import math
from collections import deque

from foldquad_core.airframe import Airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import GeometryConstants, arms_moved, formation_residuals_kgm2, geometry_snapshot_scalar
from foldquad_core.small_linalg import inverse_3x3


class GyroTorqueCheck:
    """The gyro's angular acceleration against the torque model (module docstring).

    Parameters
    ----------
    airframe : Airframe
        The controller's (nominal) airframe: allocation, inertia, mass.
    gate_rad_s2 : float
        Residual angular acceleration (roll/pitch, bias removed, window mean) above which the
        gyro fails, rad/s².
    window_s : float
        Window of the residual's mean, s.
    trigger_s : float
        Time the statistic must stay above the gate, s.
    bias_tau_s : float
        Time constant of the residual's bias (what the model leaves out slowly), s.
    min_rate_rad_s : float
        The statistic is judged only while the gyro reads at least this roll/pitch rate on every
        sample of the window, rad/s.

    Attributes
    ----------
    statistic_max : float
        Largest statistic judged so far, rad/s².
    judged : int
        Samples whose window was judged.
    """

    def __init__(self, airframe: Airframe, gate_rad_s2: float, window_s: float, trigger_s: float,
                 bias_tau_s: float, min_rate_rad_s: float) -> None:
        for name, v in (("gate_rad_s2", gate_rad_s2), ("window_s", window_s), ("bias_tau_s", bias_tau_s)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"GyroTorqueCheck: {name} must be > 0, got {v!r}")
        if not (math.isfinite(trigger_s) and trigger_s >= 0.0 and math.isfinite(min_rate_rad_s)
                and min_rate_rad_s >= 0.0):
            raise ValueError(f"GyroTorqueCheck: trigger_s {trigger_s!r} and min_rate_rad_s {min_rate_rad_s!r} "
                             "must be >= 0")
        self._constants = GeometryConstants.from_airframe(airframe, formation_residuals_kgm2(airframe))
        self._theta: tuple | None = None
        self._j: tuple = ()
        self.gate_rad_s2 = float(gate_rad_s2)
        self.window_us = int(round(window_s * 1e6))
        self.trigger_us = int(round(trigger_s * 1e6))
        self.bias_tau_s = float(bias_tau_s)
        self.min_rate_rad_s = float(min_rate_rad_s)
        self._half_weight_n = 0.5 * airframe.mass_kg * GRAVITY_M_S2
        self._nominal_dt_us: int | None = None
        self._settle_us = int(round(3.0 * bias_tau_s * 1e6))
        self._flying_since_us: int | None = None
        self.reset()

    def _refresh(self, theta: tuple) -> None:
        """J = the roll and pitch rows of I⁻¹ M(θ) (torque rows), 2x4 row-major, at the arm angles θ."""
        _, alloc, inertia = geometry_snapshot_scalar(theta, self._constants)
        i = inverse_3x3(inertia)
        m = alloc[4:16]
        self._j = tuple(i[3 * r] * m[c] + i[3 * r + 1] * m[4 + c] + i[3 * r + 2] * m[8 + c]
                        for r in (0, 1) for c in range(4))
        self._theta = theta

    def reset(self) -> None:
        """Forget the history (a gap in the IMU stream, a restart); the bias is kept."""
        self._t: int | None = None
        self._g: tuple | None = None
        self._alpha: tuple | None = None           # α (x, y) at the previous two sample instants, 4 floats
        self._res: deque = deque()                 # (t_us, e_x, e_y, gyro still) in the window
        self._sx = self._sy = 0.0                  # Σ e over the window
        self._still = 0                            # samples in the window whose |ω_xy| < min_rate
        self._above_since_us: int | None = None
        if not hasattr(self, "bias"):
            self.bias = (0.0, 0.0)
            self.statistic = 0.0
            self.statistic_max = 0.0
            self.judged = 0

    def update(self, t_us: int, gyro: tuple, thrusts_n, theta: tuple, thrust_sum_n: float | None = None) -> bool:
        """One IMU sample that passed the gyro's own checks, with the measured motor thrusts (4, N; their sum
        ``thrust_sum_n`` if the caller has it) and arm angles (4, rad) at its time. Returns True when the gyro
        fails the check."""
        t_prev = self._t
        if t_prev is not None:
            dt_us = t_us - t_prev
            if self._nominal_dt_us is None:
                self._nominal_dt_us = dt_us
            if dt_us <= 0 or dt_us > 2 * self._nominal_dt_us:
                self.reset()                       # a gap: the differences would span it
                t_prev = None
        if arms_moved(theta, self._theta):
            self._refresh(theta)
        f0, f1, f2, f3 = thrusts_n.tolist() if hasattr(thrusts_n, "tolist") else thrusts_n
        j = self._j
        ax = j[0] * f0 + j[1] * f1 + j[2] * f2 + j[3] * f3
        ay = j[4] * f0 + j[5] * f1 + j[6] * f2 + j[7] * f3
        hist = self._alpha
        g_prev = self._g
        self._t, self._g = t_us, gyro
        self._alpha = (ax, ay) if hist is None else (hist[-2], hist[-1], ax, ay)
        if t_prev is None or hist is None or len(hist) < 4:
            return False
        a0x, a0y, a1x, a1y = hist
        dt = (t_us - t_prev) * 1e-6
        ex = (gyro[0] - g_prev[0]) - dt * (a0x / 6.0 + 2.0 * a1x / 3.0 + ax / 6.0)
        ey = (gyro[1] - g_prev[1]) - dt * (a0y / 6.0 + 2.0 * a1y / 3.0 + ay / 6.0)
        if thrust_sum_n is None:
            thrust_sum_n = float(sum(thrusts_n))
        if thrust_sum_n < self._half_weight_n:
            self._flying_since_us = None
        elif self._flying_since_us is None:
            self._flying_since_us = t_us
        # the bias, in rad/s² (a residual over dt), learned while flying
        bx, by = self.bias
        if self._flying_since_us is not None:
            k = min(1.0, dt / self.bias_tau_s)
            bx += (ex / dt - bx) * k
            by += (ey / dt - by) * k
            self.bias = (bx, by)
        ex -= bx * dt
        ey -= by * dt
        res = self._res
        still = gyro[0] * gyro[0] + gyro[1] * gyro[1] < self.min_rate_rad_s ** 2
        res.append((t_us, ex, ey, still))
        self._sx += ex
        self._sy += ey
        self._still += still
        while t_us - res[0][0] >= self.window_us:
            _, ox, oy, o_still = res.popleft()
            self._sx -= ox
            self._sy -= oy
            self._still -= o_still
        span_us = t_us - res[0][0] + (t_us - t_prev)
        if (span_us < self.window_us or self._still or self._flying_since_us is None
                or t_us - self._flying_since_us < self._settle_us):
            self._above_since_us = None
            return False
        stat = math.hypot(self._sx, self._sy) / (span_us * 1e-6)
        self.statistic = stat
        self.judged += 1
        if stat > self.statistic_max:
            self.statistic_max = stat
        if stat <= self.gate_rad_s2:
            self._above_since_us = None
            return False
        if self._above_since_us is None:
            self._above_since_us = t_us
        return t_us - self._above_since_us >= self.trigger_us


__all__ = ["GyroTorqueCheck"]
