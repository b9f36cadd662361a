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
the change, each tick only ``v = P g`` (40 × 3 × 4).
"""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import GeometryConstants, geometry_snapshot_scalar
from firmware_model.control.control_law import ArmTrajectory


def servo_substep(angles: list[float], setpoints: list[float], targets: list[float], max_step: float,
                  alpha: float, lo: float, hi: float) -> None:
    """One servo sub-step in place: the setpoint moves to the target at the rate limit, the arm
    follows it through the first-order lag, clamped to the range (the SITL's servo model)."""
    for i in range(4):
        tgt = min(max(targets[i], lo), hi)
        d = tgt - setpoints[i]
        if d > max_step:
            d = max_step
        elif d < -max_step:
            d = -max_step
        setpoints[i] += d
        a = angles[i] + alpha * (setpoints[i] - angles[i])
        angles[i] = min(max(a, lo), hi)


def _allocation(arms: list[float], geo: GeometryConstants) -> np.ndarray:
    return np.array(geometry_snapshot_scalar(arms, geo)[1]).reshape(4, 4)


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
        Servo sub-steps per control step (10: 1 ms, the SITL's physics step).
    reseed_tolerance_rad : float
        A measured arm further than this from the preview restarts it from the measurement.
    """

    def __init__(self, airframe: Airframe, control_rate_hz: int, horizon_steps: int, substeps: int = 10,
                 reseed_tolerance_rad: float = 2e-3) -> None:
        self._geo = GeometryConstants.from_airframe(airframe)
        self._ts = 1.0 / control_rate_hz
        self._n = int(substeps)
        self._np = int(horizon_steps)
        dt = self._ts / self._n
        self._tau_m = float(airframe.motor_time_constant_s)
        tc = float(airframe.servo_time_constant_s)
        self._alpha = 1.0 if tc <= 0.0 else 1.0 - math.exp(-dt / tc)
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
        self._arms: list[tuple[float, ...]] = []       # arm angles at each control step t0 + j Ts
        self._m: list[np.ndarray] = []                 # M(θ) at those steps
        self._p: list[np.ndarray] = []                 # P_j (3, 4): torque rows of τ_m Ṁ M⁻¹ over step j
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
        self._arms = [tuple(self._ang)]
        self._m = [_allocation(self._ang, self._geo)]
        self._p = []

    def _extend(self, steps: int) -> None:
        """Preview the arms until ``steps`` control steps after the seed."""
        traj = self._traj
        assert traj is not None
        half = self._n // 2
        while len(self._p) < steps:
            j = len(self._p)
            targets = [float(v) for v in traj.at(self._t0 + j * self._ts)]
            mid = None
            for s in range(self._n):
                servo_substep(self._ang, self._sp, targets, self._max_step, self._alpha, self._lo, self._hi)
                if s + 1 == half:
                    mid = list(self._ang)
            m1 = _allocation(self._ang, self._geo)
            mhalf = _allocation(mid if mid is not None else self._ang, self._geo)
            dm = (m1 - self._m[-1])[1:4]
            self._p.append((self._tau_m / self._ts) * (dm @ np.linalg.inv(mhalf)))
            self._arms.append(tuple(self._ang))
            self._m.append(m1)

    def update(self, t_s: float, trajectory: ArmTrajectory | None, measured_rad: np.ndarray,
               servo_targets_rad: np.ndarray) -> int | None:
        """Follow the change of this tick; the control step index into the preview (None: none).

        A new trajectory starts a preview from the measured arms; once the ramp is over the
        preview runs on with the final targets until the arms have settled over a whole
        horizon (the servos' lag outlasts the ramp), then it is dropped.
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
        if max(abs(float(a) - b) for a, b in zip(measured_rad, self._arms[k])) > self._tol:
            self.reseeds += 1     # the arms do not follow the preview (a slow or stuck servo)
            traj = self._traj
            self._seed(t_s, traj, measured_rad)
            k = 0
            self._extend(self._np)
        if trajectory is None and all(not p.any() for p in self._p[k:k + self._np]):
            self.clear()
            return None
        return k

    def offsets(self, k: int, thrust_n: float, torque_nm: np.ndarray, gain: float = 1.0) -> np.ndarray:
        """``v_k .. v_{k+Np-1}``, shape (Np, 3), N·m, for the wrench ``[T, τ]`` in force."""
        g = np.array([thrust_n, float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2])])
        v = np.stack(self._p[k:k + self._np]) @ g
        return v * gain if gain != 1.0 else v

    def arms_at(self, k: int, ahead_steps: int) -> np.ndarray:
        """The previewed arm angles ``ahead_steps`` control steps after step ``k``, rad, shape (4,)."""
        j = min(k + max(0, ahead_steps), len(self._arms) - 1)
        return np.array(self._arms[j])


def _key(traj: ArmTrajectory) -> tuple:
    return (traj.t_start_s, traj.duration_s, traj.profile, tuple(np.asarray(traj.start_rad).tolist()),
            tuple(np.asarray(traj.end_rad).tolist()))


__all__ = ["MorphPreview", "servo_substep"]
