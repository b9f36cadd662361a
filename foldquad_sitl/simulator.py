"""The SITL plant: rigid body + motors + arm servos + mixer, stepped at the physics rate.

This class holds state and wiring only; the physics lives in pure functions
(:mod:`foldquad_sitl.rigid_body`, :mod:`foldquad_sitl.actuators`,
:mod:`foldquad_core.mixer`, :mod:`foldquad_core.geometry`).

Order inside one physics step (dt = 1/physics_rate):
1. servos advance towards their targets (rate limit + lag);
2. if the arm angles moved, the geometry (CoG, M(θ), inertia) is recomputed;
3. the mixer turns the wrench setpoint into motor commands with the *measured*
   servo angles (cached while neither changes);
4. motors advance (first-order lag, saturation);
5. the true wrench from the actual motor thrusts and the true geometry is held
   over one RK4 step of the rigid body about the CoG;
6. ground contact (the ground plane is world z = 0 at the geometric centre).

The body frame is reported at the geometric centre (GC), as in the paper: the
integrated point is the CoG, and p_GC = p_CoG − R·c(θ), v_GC = v_CoG − R·(ω × c).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe, formation_angles
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import (GeometryConstants, cog_offset_scalar, formation_residuals_kgm2,
                                    geometry_snapshot_scalar)
from foldquad_core.scenario import EstimateNoise  # noqa: F401 (re-export)
from foldquad_core.messages import ActuatorCommand, ActuatorStatus, ImuSample, StateEstimate
from foldquad_sitl.actuators import lag_factor, motor_step, servo_step
from foldquad_sitl.lever_arm import backward_derivatives, gc_specific_force
from foldquad_core.mixer import MixerResult, mix, mix_unsaturated
from foldquad_sitl.rigid_body import RigidBodyParams, rk4_step, rotation_matrix
from foldquad_core.small_linalg import inverse_3x3, inverse_4x4
from foldquad_core.finite import all_finite

#: Arm-angle change (rad) since the last geometry refresh that triggers a new one. 0.5 mrad
#: moves a motor by at most 0.075 mm (a torque error below 0.3 mN·m at hover thrust,
#: against commands of 10–100 mN·m) and refreshes about every other step while the arms
#: ramp between formations (the refresh costs ~10x a physics step); on arrival the
#: geometry is always refreshed, so every formation's geometry is exact.
_GEOMETRY_EPS_RAD = 5e-4


@dataclass(frozen=True)
class SimulatorConfig:
    """Rates and environment of the plant.

    Attributes
    ----------
    physics_rate_hz : int
        RK4 rate (default 1 kHz); must be an integer multiple of the control tick.
    control_rate_hz : int
        The tick at which commands arrive and estimates are published.
    wind_ned_m_s : tuple of 3 float
    estimate_noise : EstimateNoise
    initial_position_ned_m : tuple of 3 float
        Geometric-centre start position.
    initial_yaw_rad : float
    """

    physics_rate_hz: int = 1000
    control_rate_hz: int = 100
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    estimate_noise: EstimateNoise = EstimateNoise()
    initial_position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.physics_rate_hz <= 0 or self.control_rate_hz <= 0:
            raise ValueError("physics_rate_hz and control_rate_hz must be positive")
        if self.physics_rate_hz % self.control_rate_hz:
            raise ValueError(
                f"physics_rate_hz ({self.physics_rate_hz}) must be an integer multiple of "
                f"control_rate_hz ({self.control_rate_hz})")

    @property
    def steps_per_tick(self) -> int:
        return self.physics_rate_hz // self.control_rate_hz


class Simulator:
    """Nonlinear plant of the foldable quadrotor at the servo/motor level.

    Parameters
    ----------
    airframe : Airframe
        The "true" airframe.
    config : SimulatorConfig
    rng : numpy.random.Generator
        Source of all noise (estimate noise); seeded by the caller.
    initial_formation : str
        Formation the arms start in.
    mixer_airframe : Airframe, optional
        The airframe the board's mixer is configured with (the nominal file, as a real
        board's mixer takes its geometry from its parameters): the mixer allocates with its
        M(θ_measured) while the plant flies ``airframe``'s. None or an equal airframe: the
        mixer allocates with the true geometry (a perfectly configured board).
    """

    def __init__(self, airframe: Airframe, config: SimulatorConfig, rng: np.random.Generator,
                 initial_formation: str = "X", mixer_airframe: Airframe | None = None) -> None:
        self.airframe = airframe
        #: The mixer's own airframe when it differs from the plant's (None: the plant's).
        self.mixer_airframe = None if mixer_airframe is None or mixer_airframe == airframe else mixer_airframe
        self._mixer_constants = (None if self.mixer_airframe is None else
                                 GeometryConstants.from_airframe(self.mixer_airframe,
                                                                 formation_residuals_kgm2(self.mixer_airframe)))
        self.config = config
        self.rng = rng
        self.dt_s = 1.0 / config.physics_rate_hz
        self.step_count = 0
        self._residuals = formation_residuals_kgm2(airframe)
        self._geometry_constants = GeometryConstants.from_airframe(airframe, self._residuals)
        self._arrays: dict[str, np.ndarray] = {}
        self._truth_cache: tuple | None = None
        self.rejected_commands = 0
        self._motor_alpha = lag_factor(self.dt_s, airframe.motor_time_constant_s)
        self._servo_alpha = lag_factor(self.dt_s, airframe.servo_time_constant_s)

        angles = formation_angles(airframe, initial_formation)
        self.arm_angles_rad = [float(a) for a in angles]
        self._servo_setpoint = list(self.arm_angles_rad)
        self.servo_targets_rad = list(self.arm_angles_rad)
        #: the true arm angles after the last three physics steps (oldest first): the IMU's
        #: lever arm differentiates the CoG offset over them
        self._arm_hist = (self.arm_angles_rad, self.arm_angles_rad, self.arm_angles_rad)
        self.motor_thrust_n = [0.0] * 4
        self.armed = False
        self.wrench_setpoint = np.zeros(4)
        self._geometry_angles: list[float] | None = None
        self._geometry_version = 0
        self._update_geometry()

        c = self._cog
        q = (math.cos(0.5 * config.initial_yaw_rad), 0.0, 0.0, math.sin(0.5 * config.initial_yaw_rad))
        r = rotation_matrix(*q)
        p_gc = config.initial_position_ned_m
        p_cog = tuple(p_gc[i] + r[3 * i] * c[0] + r[3 * i + 1] * c[1] + r[3 * i + 2] * c[2] for i in range(3))
        self.state: tuple[float, ...] = (*p_cog, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)
        self._mix_key: tuple | None = None
        self._mix_result: MixerResult | None = None
        self._motor_cmd = [0.0] * 4
        self.on_ground = True
        self._accel_states: tuple | None = None
        #: the IMU's last sample: (time_us, state, c, ċ, sample) — the start of the next interval
        self._imu_prev: tuple | None = None
        # Injected actuator faults (foldquad_sitl.fault_injection sets them); all off by default.
        self.motor_failed = [False] * 4
        self.servo_stuck_rad: list[float | None] = [None] * 4
        self.servo_rate_scale = [1.0] * 4
        self._motor_faults = False
        self._servo_faults = False

    # -- geometry -----------------------------------------------------------
    def _update_geometry(self) -> None:
        """Recompute CoG, allocation and inertia for the current (measured = true) angles."""
        # Scalar geometry and closed-form inverses (~10 us in all, against ~100 us with
        # numpy on 4-element arrays): this runs every other step while the arms move.
        af = self.airframe
        cog, alloc, inertia = geometry_snapshot_scalar(self.arm_angles_rad, self._geometry_constants)
        self._cog = cog
        self._cog_norm = math.sqrt(cog[0] * cog[0] + cog[1] * cog[1] + cog[2] * cog[2])
        self._alloc_flat = alloc
        self._alloc_inv_flat = inverse_4x4(alloc)
        if self._mixer_constants is None:
            self._mix_alloc_flat, self._mix_alloc_inv_flat = alloc, self._alloc_inv_flat
        else:   # the configured geometry at the measured (= true) arm angles
            mix_alloc = geometry_snapshot_scalar(self.arm_angles_rad, self._mixer_constants)[1]
            self._mix_alloc_flat, self._mix_alloc_inv_flat = mix_alloc, inverse_4x4(mix_alloc)
        self._inertia_flat = inertia
        self._arrays = {}   # numpy views for callers, built on first access
        self._body = RigidBodyParams(
            mass_kg=af.mass_kg,
            inertia_kgm2=inertia,
            inertia_inv=inverse_3x3(inertia),
            drag_n_s_m=af.drag_coefficient_n_s_m,
            wind_ned_m_s=self.config.wind_ned_m_s,
            gravity_m_s2=GRAVITY_M_S2,
        )
        self._geometry_angles = list(self.arm_angles_rad)
        self._geometry_version += 1

    def _array(self, name: str, flat: tuple[float, ...], n: int) -> np.ndarray:
        arr = self._arrays.get(name)
        if arr is None:
            arr = self._arrays[name] = np.array(flat).reshape(n, n)
        return arr

    @property
    def allocation(self) -> np.ndarray:
        """M(θ) of the current geometry, shape (4, 4) (a new array after each refresh)."""
        return self._array("allocation", self._alloc_flat, 4)

    @property
    def allocation_inv(self) -> np.ndarray:
        """M(θ)⁻¹, shape (4, 4)."""
        return self._array("allocation_inv", self._alloc_inv_flat, 4)

    @property
    def mixer_allocation(self) -> np.ndarray:
        """The mixer's M(θ) (the configured airframe's at the measured angles), shape (4, 4)."""
        return self._array("mixer_allocation", self._mix_alloc_flat, 4)

    @property
    def mixer_allocation_inv(self) -> np.ndarray:
        """The mixer's M(θ)⁻¹, shape (4, 4)."""
        return self._array("mixer_allocation_inv", self._mix_alloc_inv_flat, 4)

    @property
    def inertia_kgm2(self) -> np.ndarray:
        """Inertia about the CoG, body FRD, kg·m², shape (3, 3)."""
        return self._array("inertia", self._inertia_flat, 3)

    @property
    def body_params(self) -> RigidBodyParams:
        return self._body

    @property
    def cog_offset_m(self) -> tuple[float, float, float]:
        return self._cog  # type: ignore[return-value]

    # -- inputs -------------------------------------------------------------
    def apply(self, command: ActuatorCommand) -> None:
        """Take a controller command.

        The link validates and clamps commands; as a last guard, a command with any
        non-finite value is rejected whole (counted in ``rejected_commands``) and the
        previous one stays in force, so no NaN ever reaches the mixer or the motors.
        """
        wrench = np.array([command.thrust_n, *command.torque_nm], dtype=float)
        arms = np.asarray(command.arm_angle_targets_rad, dtype=float)
        if wrench.shape != (4,) or arms.shape != (4,) or not (all_finite(wrench)
                                                              and all_finite(arms)):
            self.rejected_commands += 1
            return
        self.armed = bool(command.armed)
        self.wrench_setpoint = wrench
        targets = [min(max(float(a), self.airframe.servo_min_rad), self.airframe.servo_max_rad)
                   for a in arms]
        if targets != self.servo_targets_rad:
            self.servo_targets_rad = targets

    # -- injected faults ----------------------------------------------------
    def set_motor_failed(self, index: int, failed: bool) -> None:
        """Motor ``index`` (0-based) stops producing thrust (its ESC is off); it spins down with
        the motor lag and ignores every command until cleared."""
        self.motor_failed[index] = bool(failed)
        self._motor_faults = any(self.motor_failed)

    def set_servo_stuck(self, index: int, stuck: bool) -> None:
        """Arm ``index`` (0-based) keeps the angle it has now, whatever it is commanded."""
        if stuck:
            a = self.arm_angles_rad[index]
            self.servo_stuck_rad[index] = a
            sp = list(self._servo_setpoint)
            sp[index] = a   # no lag tail either: the arm stops where it is
            self._servo_setpoint = sp
        else:
            self.servo_stuck_rad[index] = None
        self._servo_faults = any(x is not None for x in self.servo_stuck_rad) or self.servo_rate_scale != [1.0] * 4

    def set_servo_rate_scale(self, index: int, scale: float) -> None:
        """Arm ``index`` (0-based) moves at ``scale`` × the servo rate limit (SLOW; 1 = healthy)."""
        if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
            raise ValueError(f"servo rate scale must be in (0, 1], got {scale!r}")
        self.servo_rate_scale[index] = float(scale)
        self._servo_faults = any(x is not None for x in self.servo_stuck_rad) or self.servo_rate_scale != [1.0] * 4

    def _servo_targets_in_force(self) -> list[float]:
        if not self._servo_faults:
            return self.servo_targets_rad
        return [t if s is None else s for t, s in zip(self.servo_targets_rad, self.servo_stuck_rad)]

    def _servo_step_faulted(self, targets: list[float], dt: float) -> tuple[list[float], list[float]]:
        af = self.airframe
        angles, sps = [], []
        for i in range(4):
            a, sp = servo_step([self.arm_angles_rad[i]], [self._servo_setpoint[i]], [targets[i]], dt,
                               af.servo_rate_limit_rad_s * self.servo_rate_scale[i], self._servo_alpha,
                               af.servo_min_rad, af.servo_max_rad)
            angles.append(a[0])
            sps.append(sp[0])
        return angles, sps

    # -- stepping -----------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.step_count * self.dt_s

    @property
    def time_us(self) -> int:
        return (self.step_count * 1_000_000) // self.config.physics_rate_hz

    def step(self) -> None:
        """Advance one physics step (see the module docstring for the order)."""
        af = self.airframe
        dt = self.dt_s
        targets = self._servo_targets_in_force()
        if not (self.arm_angles_rad == self._servo_setpoint == targets):
            # Servos only run while they have somewhere to go (bit-exact settled check).
            if self._servo_faults:
                self.arm_angles_rad, self._servo_setpoint = self._servo_step_faulted(targets, dt)
            else:
                self.arm_angles_rad, self._servo_setpoint = servo_step(
                    self.arm_angles_rad, self._servo_setpoint, targets, dt,
                    af.servo_rate_limit_rad_s, self._servo_alpha, af.servo_min_rad, af.servo_max_rad)
            ga = self._geometry_angles
            th = self.arm_angles_rad
            if (abs(th[0] - ga[0]) > _GEOMETRY_EPS_RAD or abs(th[1] - ga[1]) > _GEOMETRY_EPS_RAD
                    or abs(th[2] - ga[2]) > _GEOMETRY_EPS_RAD or abs(th[3] - ga[3]) > _GEOMETRY_EPS_RAD):
                self._update_geometry_keep_cog_fixed()
            elif all(abs(a - t) < 1e-12 for a, t in zip(th, targets)):
                # Arrived: snap to the target so the settled check above holds exactly.
                self.arm_angles_rad = list(targets)
                self._servo_setpoint = list(targets)
                # ... and refresh the geometry once, so a formation's geometry is exact.
                self._update_geometry_keep_cog_fixed()
        h = self._arm_hist
        if h[2] is not self.arm_angles_rad or h[0] is not h[2]:
            self._arm_hist = (h[1], h[2], self.arm_angles_rad)

        w = self.wrench_setpoint
        # Cache key by value, not id(): a freed array's id is reused by the next one
        # (two apply() calls between steps gave a stale mix), and in-place edits keep it.
        key = (w.tolist(), self._geometry_version)
        if key != self._mix_key:
            fast = mix_unsaturated(key[0], self._mix_alloc_inv_flat, af.motor_thrust_min_n,
                                   af.motor_thrust_max_n)
            if fast is None:   # saturation: the full priority logic
                self._mix_result = mix(w, self.mixer_allocation_inv, self.mixer_allocation,
                                       af.motor_thrust_min_n, af.motor_thrust_max_n)
                self._motor_cmd = [float(v) for v in self._mix_result.thrust_n]
            else:
                self._mix_result = None   # built on demand by last_mix
                self._motor_cmd = list(fast)
            self._mix_key = key
        f = motor_step(self.motor_thrust_n, self._motor_cmd, self._motor_alpha,
                       af.motor_thrust_min_n, af.motor_thrust_max_n, self.armed)
        if self._motor_faults:
            # a failed motor spins down with its lag whatever it is commanded
            al = self._motor_alpha
            f = [self.motor_thrust_n[i] * (1.0 - al) if self.motor_failed[i] else f[i] for i in range(4)]
        self.motor_thrust_n = f
        f0, f1, f2, f3 = f
        # M·f; row 0 of M is exactly 1.0, so 1.0·fᵢ is fᵢ (bit-exact)
        _, _, _, _, a10, a11, a12, a13, a20, a21, a22, a23, a30, a31, a32, a33 = self._alloc_flat
        thrust = f0 + f1 + f2 + f3
        tx = a10 * f0 + a11 * f1 + a12 * f2 + a13 * f3
        ty = a20 * f0 + a21 * f1 + a22 * f2 + a23 * f3
        tz = a30 * f0 + a31 * f1 + a32 * f2 + a33 * f3
        old = self.state
        new = rk4_step(old, dt, thrust, tx, ty, tz, self._body)
        self._accel_states = (old, new)   # the IMU's acceleration, differenced when asked
        self.state = self._ground_contact(new, thrust)
        self.step_count += 1

    @property
    def _last_accel_ned(self) -> tuple[float, float, float]:
        """CoG acceleration over the last step (before ground contact), world NED, m/s²."""
        if self._accel_states is None:
            return (0.0, 0.0, 0.0)
        old, new = self._accel_states
        dt = self.dt_s
        return ((new[3] - old[3]) / dt, (new[4] - old[4]) / dt, (new[5] - old[5]) / dt)

    def _update_geometry_keep_cog_fixed(self) -> None:
        # Moving arms shift the CoG inside the body, but with no external force the
        # CoG does not move in the world: the body (GC) moves instead. Keeping the
        # integrated CoG state unchanged across the geometry update models exactly that.
        self._update_geometry()

    def _ground_contact(self, s: tuple[float, ...], thrust_n: float) -> tuple[float, ...]:
        """Keep the GC on or above the ground plane z = 0 (NED).

        On contact the vehicle rests level (yaw kept) with zero velocity and rates
        until the thrust exceeds its weight.
        """
        c = self._cog
        if s[2] < -self._cog_norm - 1e-3:
            # Clearly airborne: the GC is at most |c| from the CoG.
            self.on_ground = False
            return s
        r = rotation_matrix(s[6], s[7], s[8], s[9])
        z_gc = s[2] - (r[6] * c[0] + r[7] * c[1] + r[8] * c[2])
        weight = self.airframe.mass_kg * GRAVITY_M_S2
        if z_gc < 0.0 or (thrust_n > weight and s[5] < 0.0):
            self.on_ground = False
            return s
        # Resting: level attitude, yaw kept, CoG above the ground at the GC's x, y.
        yaw = math.atan2(2.0 * (s[6] * s[9] + s[7] * s[8]), 1.0 - 2.0 * (s[8] * s[8] + s[9] * s[9]))
        q = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        rl = rotation_matrix(*q)
        x_gc = s[0] - (r[0] * c[0] + r[1] * c[1] + r[2] * c[2])
        y_gc = s[1] - (r[3] * c[0] + r[4] * c[1] + r[5] * c[2])
        p = (x_gc + rl[0] * c[0] + rl[1] * c[1], y_gc + rl[3] * c[0] + rl[4] * c[1], c[2])
        self.on_ground = True
        return (*p, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)

    def advance(self, n_steps: int) -> None:
        """Run ``n_steps`` physics steps."""
        for _ in range(n_steps):
            self.step()

    # -- outputs ------------------------------------------------------------
    def truth(self) -> StateEstimate:
        """True state of the geometric centre (no noise); computed once per physics step."""
        cached = self._truth_cache
        if cached is not None and cached[0] == self.step_count and cached[1] is self.state:
            if cached[3] is None:
                t_us, p, v, q, w = cached[2]
                cached[3] = StateEstimate(time_us=t_us, position_ned_m=np.array(p), velocity_ned_m_s=np.array(v),
                                          quaternion_wxyz=np.array(q), angular_velocity_frd_rad_s=np.array(w))
            return cached[3]
        self.truth_tuple()
        return self.truth()

    def truth_tuple(self) -> tuple:
        """:meth:`truth` as plain floats: (time_us, position (3), velocity (3), q wxyz (4), rates (3)).

        Cached per physics step like :meth:`truth` (the SITL encodes from floats; building
        the arrays of the typed message is left to callers that want it).
        """
        cached = self._truth_cache
        if cached is not None and cached[0] == self.step_count and cached[1] is self.state:
            return cached[2]
        s = self.state
        c0, c1, c2 = self._cog
        r = rotation_matrix(s[6], s[7], s[8], s[9])
        wx, wy, wz = s[10], s[11], s[12]
        wc0, wc1, wc2 = wy * c2 - wz * c1, wz * c0 - wx * c2, wx * c1 - wy * c0
        t = (self.time_us,
             (s[0] - (r[0] * c0 + r[1] * c1 + r[2] * c2), s[1] - (r[3] * c0 + r[4] * c1 + r[5] * c2),
              s[2] - (r[6] * c0 + r[7] * c1 + r[8] * c2)),
             (s[3] - (r[0] * wc0 + r[1] * wc1 + r[2] * wc2), s[4] - (r[3] * wc0 + r[4] * wc1 + r[5] * wc2),
              s[5] - (r[6] * wc0 + r[7] * wc1 + r[8] * wc2)),
             (s[6], s[7], s[8], s[9]), (wx, wy, wz))
        self._truth_cache = [self.step_count, self.state, t, None]
        return t

    def estimate(self) -> StateEstimate:
        """The noisy state estimate the controller flies on (additive Gaussian noise)."""
        n = self.config.estimate_noise
        if n.position_m == n.velocity_m_s == n.attitude_rad == n.rate_rad_s == 0.0:
            return self.truth()
        t_us, p, v, q, w = self.estimate_tuple()
        return StateEstimate(time_us=t_us, position_ned_m=np.array(p), velocity_ned_m_s=np.array(v),
                             quaternion_wxyz=np.array(q), angular_velocity_frd_rad_s=np.array(w))

    def estimate_tuple(self) -> tuple:
        """:meth:`estimate` as plain floats (same layout as :meth:`truth_tuple`); one noise draw.

        Scalar arithmetic, element for element the operations of the array form, so the
        noise stream and the values are those of ``foldquad sim`` (which calls
        :meth:`estimate`, i.e. this).
        """
        return self.add_estimate_noise(self.truth_tuple())

    def add_estimate_noise(self, truth: tuple) -> tuple:
        """One noise draw added to a :meth:`truth_tuple` (the current one, or a delayed one)."""
        t_us, p, v, q, w = truth
        n = self.config.estimate_noise
        if n.position_m == n.velocity_m_s == n.attitude_rad == n.rate_rad_s == 0.0:
            return t_us, p, v, q, w
        e = self.rng.standard_normal(12).tolist()
        ha = 0.5 * n.attitude_rad
        d0, d1, d2 = ha * e[6], ha * e[7], ha * e[8]
        q0, q1, q2, q3 = q
        # q ⊗ (1, δ/2): a small body-frame rotation error.
        a0 = q0 - q1 * d0 - q2 * d1 - q3 * d2
        a1 = q1 + q0 * d0 + q2 * d2 - q3 * d1
        a2 = q2 + q0 * d1 - q1 * d2 + q3 * d0
        a3 = q3 + q0 * d2 + q1 * d1 - q2 * d0
        nq = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3)
        sp, sv, sw = n.position_m, n.velocity_m_s, n.rate_rad_s
        return (t_us, (p[0] + sp * e[0], p[1] + sp * e[1], p[2] + sp * e[2]),
                (v[0] + sv * e[3], v[1] + sv * e[4], v[2] + sv * e[5]),
                (a0 / nq, a1 / nq, a2 / nq, a3 / nq),
                (w[0] + sw * e[9], w[1] + sw * e[10], w[2] + sw * e[11]))

    def actuator_status(self) -> ActuatorStatus:
        """Actual motor thrusts and measured servo angles."""
        return ActuatorStatus(self.time_us, np.array(self.motor_thrust_n), np.array(self.arm_angles_rad))

    def imu(self) -> ImuSample:
        """Ideal IMU/baro sample at the CoG (noise and bias are added by the HIL sensor model)."""
        t_us, acc_b, gyro, p_hpa, alt = self.imu_tuple()
        return ImuSample(t_us, np.array(acc_b), np.array(gyro), p_hpa, alt)

    def imu_tuple(self) -> tuple:
        """:meth:`imu` as plain floats: (time_us, specific force FRD (3), rates FRD (3), hPa, m)."""
        s = self.state
        r = rotation_matrix(s[6], s[7], s[8], s[9])
        a = self._last_accel_ned
        if self.on_ground:
            a = (0.0, 0.0, 0.0)
        sf = (a[0], a[1], a[2] - GRAVITY_M_S2)  # specific force, world
        acc_b = (r[0] * sf[0] + r[3] * sf[1] + r[6] * sf[2],
                 r[1] * sf[0] + r[4] * sf[1] + r[7] * sf[2],
                 r[2] * sf[0] + r[5] * sf[1] + r[8] * sf[2])
        alt = -self.truth_tuple()[1][2]
        # ISA troposphere, sea-level home.
        p_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return self.time_us, acc_b, (s[10], s[11], s[12]), float(p_hpa), float(alt)

    def imu_gc_tuple(self) -> tuple:
        """The IMU's sample at the geometric centre, as the mean over the interval since the last call.

        Called once per HIL tick (a second call at the same time returns the same sample). A
        real IMU's output at the control rate is its delta angle and delta velocity over the
        interval divided by it (PX4's integrator), so this is the *mean* over
        [t_prev, t_now] (second order, from the two instants' states): the gyro
        (ω_prev + ω_now)/2; the CoG's specific force from its velocity change, rotated into
        the body with the mid-interval attitude; minus the lever-arm terms
        α×c + ω×(ω×c) + 2ω×ċ + c̈ (:mod:`foldquad_sitl.lever_arm`) of the true CoG offset
        c(θ) with α = Δω/T, ċ = Δc/T, c̈ = Δċ/T (exact means) and ω, c at mid-interval.
        The mean does not alias the one-step jolts of a servo reaching its rate limit, which
        an instantaneous sample would. Resting on the ground, the GC is held and the IMU
        reads −g in the body. The first call (no interval yet) gives the instantaneous
        values at the GC.

        Returns
        -------
        (time_us, specific force at the GC FRD (3), rates FRD (3), hPa, m)
        """
        t_us = self.time_us
        prev = self._imu_prev
        if prev is not None and prev[0] == t_us:
            return prev[4]
        t_us, acc_b, gyro, p_hpa, alt = self.imu_tuple()
        s = self.state
        h0, h1, h2 = self._arm_hist
        k = self._geometry_constants
        c = cog_offset_scalar(h2, k)
        zero = (0.0, 0.0, 0.0)
        if h0 == h1 == h2:
            c_rate, c_acc = zero, zero
        else:
            c_rate, c_acc = backward_derivatives(cog_offset_scalar(h0, k), cog_offset_scalar(h1, k), c, self.dt_s)
        if self.on_ground or self._accel_states is None:
            out = (t_us, acc_b, gyro, p_hpa, alt)
        elif prev is None or prev[0] > t_us:
            old, new = self._accel_states
            inv = 1.0 / self.dt_s
            alpha = ((new[10] - old[10]) * inv, (new[11] - old[11]) * inv, (new[12] - old[12]) * inv)
            out = (t_us, gc_specific_force(acc_b, gyro, alpha, c, c_rate, c_acc), gyro, p_hpa, alt)
        else:
            out = (t_us, *_interval_mean_imu(prev[1], prev[2], prev[3], s, c, c_rate, (t_us - prev[0]) * 1e-6),
                   p_hpa, alt)
        self._imu_prev = (t_us, s, c, c_rate, out)
        return out

    @property
    def last_mix(self) -> MixerResult | None:
        """The mixer's last result (None before the first step)."""
        if self._mix_result is None and self._mix_key is not None:
            self._mix_result = MixerResult(np.array(self._motor_cmd), np.zeros(4), False)
        return self._mix_result


def _interval_mean_imu(s0: tuple, c0: tuple, c_rate0: tuple, s1: tuple, c1: tuple, c_rate1: tuple,
                       interval_s: float) -> tuple[tuple, tuple]:
    """Mean specific force at the GC and mean rates over an interval, from its two ends (pure).

    ``s0``/``s1`` the rigid-body states (CoG) at the start and end, ``c``/``ċ`` the CoG offset
    and its rate there. Returns (specific force FRD, rates FRD).
    """
    inv = 1.0 / interval_s
    w = (0.5 * (s0[10] + s1[10]), 0.5 * (s0[11] + s1[11]), 0.5 * (s0[12] + s1[12]))
    alpha = ((s1[10] - s0[10]) * inv, (s1[11] - s0[11]) * inv, (s1[12] - s0[12]) * inv)
    # mid-interval attitude: the normalised mean of the two quaternions (same hemisphere)
    sign = 1.0 if s0[6] * s1[6] + s0[7] * s1[7] + s0[8] * s1[8] + s0[9] * s1[9] >= 0.0 else -1.0
    qw, qx, qy, qz = (s1[6] + sign * s0[6], s1[7] + sign * s0[7], s1[8] + sign * s0[8], s1[9] + sign * s0[9])
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    r = rotation_matrix(qw / n, qx / n, qy / n, qz / n)
    sf = ((s1[3] - s0[3]) * inv, (s1[4] - s0[4]) * inv, (s1[5] - s0[5]) * inv - GRAVITY_M_S2)
    f_cog = (r[0] * sf[0] + r[3] * sf[1] + r[6] * sf[2], r[1] * sf[0] + r[4] * sf[1] + r[7] * sf[2],
             r[2] * sf[0] + r[5] * sf[1] + r[8] * sf[2])
    c_mid = (0.5 * (c0[0] + c1[0]), 0.5 * (c0[1] + c1[1]), 0.5 * (c0[2] + c1[2]))
    c_rate = ((c1[0] - c0[0]) * inv, (c1[1] - c0[1]) * inv, (c1[2] - c0[2]) * inv)
    c_acc = ((c_rate1[0] - c_rate0[0]) * inv, (c_rate1[1] - c_rate0[1]) * inv, (c_rate1[2] - c_rate0[2]) * inv)
    return gc_specific_force(f_cog, w, alpha, c_mid, c_rate, c_acc), w
