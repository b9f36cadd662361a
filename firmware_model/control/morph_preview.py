"""Morphing preview: the torque a formation change's thrust redistribution loses in the motors' lag.

The arm trajectory of a formation change is known when it is commanded
(:class:`~firmware_model.control.control_law.ArmTrajectory`). The board's mixer allocates
every wrench with the allocation matrix of the *measured* arms, ``f_cmd = M(θ)⁻¹ w``, but the
motors follow with their first-order lag ``τ_m`` (25 ms), ``ḟ = (f_cmd − f)/τ_m``. The wrench
they produce, ``g = M(θ) f``, then obeys exactly (mixer unsaturated, configured = true geometry)::

    ġ = (w − g)/τ_m + Ṁ M⁻¹ g        ⇔        τ̇ = (τ_d + v − τ)/τ_m,   v = τ_m [Ṁ M⁻¹ g]_τ

so a moving geometry acts on the torque as an *input offset* ``v`` next to the demand ``τ_d``:
the redistribution of the collective thrust (and of the torque in force) that the lagging
motors cannot follow. ``v`` is zero while the arms hold and grows with the servo speed
(square of the change, a few ``τ_m·T·Δr/T_ramp``): at 0.25 s ramps Y → T asks for 0.19 N·m.

:class:`MorphPreview` predicts the arm angles over the attitude MPC's horizon (the servos'
rate limit and lag, as the airframe file gives them, simulated from the measured angles at the
trajectory's targets) and returns ``v_k`` per control step, averaged over the step::

    v_k = τ_m · (M(θ_{k+1}) − M(θ_k))/Ts · M(θ_{k+½})⁻¹ · [T, τ]

with the collective thrust ``T`` and the torque ``τ`` in force (held over the horizon). The
attitude MPC predicts with it (``AttitudeMpc.step(input_offsets_nm=...)``): its optimum
cancels ``v`` where the torque limit allows (a feed-forward of the torque the lag leaves out)
and spreads the rest over the horizon. The per-tick cost is a cache: the arm preview and the
matrices ``P_k = τ_m (M_{k+1} − M_k)/Ts · M_{k+½}⁻¹`` are computed once per control step of
the change (the servo lag in closed form wherever the rate limit does not bind, the allocation
matrices in one batch), each tick only ``v = P g`` (40 × 3 × 4).
"""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import GeometryConstants
from foldquad_core.small_linalg import inverse_4x4
from firmware_model.control.control_law import ArmTrajectory


def allocation_batch(arm_angles_rad: np.ndarray, geo: GeometryConstants) -> np.ndarray:
    """M(θ) of :func:`foldquad_core.geometry.allocation_matrix` for many arm states at once.

    Parameters
    ----------
    arm_angles_rad : ndarray, shape (N, 4)
    geo : GeometryConstants

    Returns
    -------
    ndarray, shape (N, 4, 4)
        Rows T, τx, τy, τz about the CoG; columns f1..f4 (the same model as
        :func:`~foldquad_core.geometry.geometry_snapshot_scalar`, to round-off).
    """
    th = np.asarray(arm_angles_rad, dtype=float)
    s, c = np.sin(th), np.cos(th)
    dx = s * np.array([1.0, -1.0, -1.0, 1.0])
    dy = c * np.array([1.0, 1.0, -1.0, -1.0])
    ll, ww, a = geo.body_half_length_m, geo.body_half_width_m, geo.arm_length_m
    px = np.array([ll, -ll, -ll, ll])
    py = np.array([ww, ww, -ww, -ww])
    mx, my = px + a * dx, py + a * dy
    hx, hy = px + 0.5 * a * dx, py + 0.5 * a * dy
    bx, by, _ = geo.body_cog_offset_m
    cx = (geo.mass_body_kg * bx + geo.mass_arm_kg * hx.sum(axis=1) + geo.mass_motor_kg * mx.sum(axis=1)) / geo.mass_kg
    cy = (geo.mass_body_kg * by + geo.mass_arm_kg * hy.sum(axis=1) + geo.mass_motor_kg * my.sum(axis=1)) / geo.mass_kg
    out = np.empty((th.shape[0], 4, 4))
    out[:, 0, :] = 1.0
    out[:, 1, :] = -(my - cy[:, None])
    out[:, 2, :] = mx - cx[:, None]
    out[:, 3, :] = geo.yaw_moment_coefficient_m * np.array([-1.0, 1.0, -1.0, 1.0])
    return out


def allocation_scalar(arms: list[float], geo: GeometryConstants) -> tuple[float, ...]:
    """M(θ) of one arm state, row-major 16 floats (:func:`allocation_batch` in scalar floats)."""
    t0, t1, t2, t3 = arms
    a, ll, ww = geo.arm_length_m, geo.body_half_length_m, geo.body_half_width_m
    s0, s1, s2, s3 = math.sin(t0), math.sin(t1), math.sin(t2), math.sin(t3)
    c0, c1, c2, c3 = math.cos(t0), math.cos(t1), math.cos(t2), math.cos(t3)
    mx0, mx1, mx2, mx3 = ll + a * s0, -ll - a * s1, -ll - a * s2, ll + a * s3
    my0, my1, my2, my3 = ww + a * c0, ww + a * c1, -ww - a * c2, -ww - a * c3
    h = 0.5 * a
    hxs = (ll + h * s0) + (-ll - h * s1) + (-ll - h * s2) + (ll + h * s3)
    hys = (ww + h * c0) + (ww + h * c1) + (-ww - h * c2) + (-ww - h * c3)
    bx, by, _ = geo.body_cog_offset_m
    cx = (geo.mass_body_kg * bx + geo.mass_arm_kg * hxs + geo.mass_motor_kg * (mx0 + mx1 + mx2 + mx3)) / geo.mass_kg
    cy = (geo.mass_body_kg * by + geo.mass_arm_kg * hys + geo.mass_motor_kg * (my0 + my1 + my2 + my3)) / geo.mass_kg
    kap = geo.yaw_moment_coefficient_m
    return (1.0, 1.0, 1.0, 1.0,
            cy - my0, cy - my1, cy - my2, cy - my3,
            mx0 - cx, mx1 - cx, mx2 - cx, mx3 - cx,
            -kap, kap, -kap, kap)


class MorphPreview:
    """The arm preview of a formation change and the lag's torque offset over a horizon.

    Parameters
    ----------
    airframe : Airframe
        The nominal airframe (geometry, motor time constant, servo rate limit and lag).
    control_rate_hz : int
        The attitude MPC's rate (its step ``Ts``).
    horizon_steps : int
        ``Np``: offsets returned per call.
    substeps : int
        Servo sub-steps per control step (10: 1 ms, the SITL's physics step); even.
    reseed_tolerance_rad : float
        A measured arm further than this from the preview restarts it from the measurement.
    """

    def __init__(self, airframe: Airframe, control_rate_hz: int, horizon_steps: int, substeps: int = 10,
                 reseed_tolerance_rad: float = 2e-3) -> None:
        if substeps < 2 or substeps % 2:
            raise ValueError(f"substeps must be even and >= 2, got {substeps!r}")
        self._geo = GeometryConstants.from_airframe(airframe)
        self._ts = 1.0 / control_rate_hz
        self._n = int(substeps)
        self._np = int(horizon_steps)
        dt = self._ts / self._n
        self._tau_m = float(airframe.motor_time_constant_s)
        tc = float(airframe.servo_time_constant_s)
        self._alpha = 1.0 if tc <= 0.0 else 1.0 - math.exp(-dt / tc)
        self._decay = [(1.0 - self._alpha) ** j for j in range(self._n + 1)]   # the lag over j sub-steps
        self._max_step = float(airframe.servo_rate_limit_rad_s) * dt
        self._lo, self._hi = float(airframe.servo_min_rad), float(airframe.servo_max_rad)
        self._tol = float(reseed_tolerance_rad)
        self.reseeds = 0
        self.clear()

    def clear(self) -> None:
        """Forget the change being previewed."""
        self._traj: ArmTrajectory | None = None
        self._key: tuple | None = None
        self._t0 = 0.0
        self._count = 0                          # control steps previewed
        self._pb = np.zeros((64, 3, 4))          # P_j: torque rows of τ_m Ṁ M⁻¹ over step j
        self._ab = np.zeros((65, 4))             # arm angles at each control step t0 + j Ts
        self._m_last: tuple[float, ...] = ()     # M(θ) at the last previewed step, row-major
        self._ang: list[float] = []
        self._sp: list[float] = []

    @property
    def active(self) -> bool:
        """A change is being previewed."""
        return self._traj is not None

    def _seed(self, t_s: float, traj: ArmTrajectory, measured: np.ndarray) -> None:
        self._traj = traj
        self._key = _key(traj)
        self._t0 = t_s
        self._ang = [float(a) for a in measured]
        self._sp = list(self._ang)
        self._count = 0
        self._ab[0] = self._ang
        self._m_last = allocation_scalar(self._ang, self._geo)

    def _servo_tick(self, targets: list[float]) -> list[float]:
        """Advance the previewed servos one control step; the angles at its middle.

        The setpoint reaches the target after ``r = ceil(|target − setpoint| / max_step)``
        sub-steps; those are sub-stepped as the servo does, the rest is the lag alone in closed
        form (``a_s = tgt + (1 − α)^s (a − tgt)``, between ``a`` and ``tgt``, so never clamped).
        """
        n, half = self._n, self._n // 2
        lo, hi, ms, al, dec = self._lo, self._hi, self._max_step, self._alpha, self._decay
        mid = []
        for i in range(4):
            tgt = min(max(targets[i], lo), hi)
            a, sp = self._ang[i], self._sp[i]
            r = 1 if abs(tgt - sp) <= ms else min(n, math.ceil(abs(tgt - sp) / ms))
            m = None
            for s in range(r):
                d = tgt - sp
                sp += ms if d > ms else (-ms if d < -ms else d)
                a = min(max(a + al * (sp - a), lo), hi)
                if s + 1 == half:
                    m = a
            if r < n:           # at the target (to round-off): the lag alone for the rest
                sp = tgt
                a_end = tgt + dec[n - r] * (a - tgt)
                if m is None:
                    m = tgt + dec[half - r] * (a - tgt)
                a = a_end
            mid.append(a if m is None else m)
            self._ang[i] = a
            self._sp[i] = sp
        return mid

    def _reserve(self, steps: int) -> None:
        if steps > self._pb.shape[0]:
            cap = max(steps, 2 * self._pb.shape[0])
            pb, ab = np.zeros((cap, 3, 4)), np.zeros((cap + 1, 4))
            pb[:self._count] = self._pb[:self._count]
            ab[:self._count + 1] = self._ab[:self._count + 1]
            self._pb, self._ab = pb, ab

    def _extend(self, steps: int) -> None:
        """Preview the arms until ``steps`` control steps after the seed.

        Many steps at once (a new change: a whole horizon) in one numpy batch; one step (every
        tick after that) in scalar floats, where numpy's per-call cost would be most of it.
        """
        traj = self._traj
        assert traj is not None
        j0 = self._count
        if steps <= j0:
            return
        self._reserve(steps)
        d = traj.end_rad - traj.start_rad
        s0 = traj.start_rad
        k = self._tau_m / self._ts
        if steps - j0 == 1:
            f = traj.fraction(self._t0 + j0 * self._ts)
            mid = self._servo_tick([float(s0[i] + f * d[i]) for i in range(4)])
            m1 = allocation_scalar(self._ang, self._geo)
            inv = inverse_4x4(allocation_scalar(mid, self._geo))
            m0 = self._m_last
            row = self._pb[j0]
            for r in range(3):
                dm = [m1[4 * (r + 1) + c] - m0[4 * (r + 1) + c] for c in range(4)]
                for c in range(4):
                    row[r, c] = k * (dm[0] * inv[c] + dm[1] * inv[4 + c] + dm[2] * inv[8 + c]
                                     + dm[3] * inv[12 + c])
            self._ab[j0 + 1] = self._ang
            self._m_last = m1
            self._count = steps
            return
        mids, ends = [], []
        for j in range(j0, steps):
            f = traj.fraction(self._t0 + j * self._ts)
            mids.append(self._servo_tick([float(s0[i] + f * d[i]) for i in range(4)]))
            ends.append(list(self._ang))
        n = len(ends)
        m = allocation_batch(np.array(ends + mids), self._geo)
        m_end, m_mid_inv = m[:n], np.linalg.inv(m[n:])
        m_start = np.concatenate([np.reshape(self._m_last, (1, 4, 4)), m_end[:-1]])
        self._pb[j0:steps] = k * np.matmul((m_end - m_start)[:, 1:4, :], m_mid_inv)
        self._ab[j0 + 1:steps + 1] = ends
        self._m_last = tuple(m_end[-1].ravel().tolist())
        self._count = steps

    def update(self, t_s: float, trajectory: ArmTrajectory | None, measured_rad: np.ndarray,
               servo_targets_rad: np.ndarray, measured_age_steps: int = 0) -> int | None:
        """Follow the change of this tick; the control step index into the preview (None: none).

        A new trajectory starts a preview from the measured arms; once the ramp is over the
        preview runs on with the final targets until the arms have settled over a whole
        horizon (the servos' lag outlasts the ramp), then it is dropped. Step ``k`` is when this
        tick's command (torque and servo targets together) starts to act; the measured arms are
        ``measured_age_steps`` older (a loop delay: they are checked against step ``k − age``).
        """
        if trajectory is not None:
            if self._traj is None or _key(trajectory) != self._key:
                self._seed(t_s, trajectory, measured_rad)
        elif self._traj is not None and not np.array_equal(np.asarray(servo_targets_rad, dtype=float),
                                                            self._traj.end_rad):
            self.clear()          # the targets were changed another way (a servo failure)
        if self._traj is None:
            return None
        k = int(round((t_s - self._t0) / self._ts))
        if k < 0:
            self._seed(t_s, self._traj, measured_rad)
            k = 0
        self._extend(k + self._np)
        ak = self._ab[max(0, k - int(measured_age_steps))]
        if max(abs(float(measured_rad[i]) - float(ak[i])) for i in range(4)) > self._tol:
            self.reseeds += 1     # the arms do not follow the preview (a slow or stuck servo)
            self._seed(t_s, self._traj, measured_rad)
            k = 0
            self._extend(self._np)
        if trajectory is None and not self._pb[k:k + self._np].any():
            self.clear()
            return None
        return k

    def offsets(self, k: int, thrust_n: float, torque_nm: np.ndarray, gain: float = 1.0) -> np.ndarray:
        """``v_k .. v_{k+Np-1}``, shape (Np, 3), N·m, for the wrench ``[T, τ]`` in force."""
        g = np.array([thrust_n, float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2])])
        v = self._pb[k:k + self._np] @ g
        return v * gain if gain != 1.0 else v

    def arms_at(self, k: int, ahead_steps: int) -> np.ndarray:
        """The previewed arm angles ``ahead_steps`` control steps after step ``k``, rad, shape (4,)."""
        j = min(k + max(0, ahead_steps), self._count)
        return self._ab[j].copy()


def _key(traj: ArmTrajectory) -> tuple:
    return (traj.t_start_s, traj.duration_s, traj.profile, tuple(np.asarray(traj.start_rad).tolist()),
            tuple(np.asarray(traj.end_rad).tolist()))


__all__ = ["MorphPreview", "allocation_batch", "allocation_scalar"]
