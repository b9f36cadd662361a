"""An error-state EKF on a delayed fusion horizon with an output predictor, as PX4's EKF2.

States (nominal): CoG position p and velocity v (world NED), attitude q (body FRD →
NED), gyro bias b_g and accelerometer bias b_a (body); the 15-element error state is
(δp, δv, δθ, δb_g, δb_a) with the attitude error in the body frame (q_true = q ⊗ exp(δθ)).

* **Prediction** with each IMU sample: the specific force is first moved from the IMU to
  the CoG with the lever-arm terms of r = c(θ) − r_imu from the measured arm angles
  (:mod:`firmware_model.estimation.lever_arm`); then strapdown and P ← F P Fᵀ + Q with
  EKF2's noise semantics (δθ variance (σ_g dt)², δv (σ_a dt)², biases (σ_b dt)²).
* **Delayed horizon**: the filter runs ``EKF2_DELAY_MAX`` behind the newest IMU sample.
  A measurement is stamped when it reaches the controller; its time of validity is that
  minus its sensor's delay (``EKF2_EV_DELAY``, ``EKF2_GPS_DELAY`` …). It waits in its
  sensor's queue until the horizon reaches that time and is fused there, at the IMU
  sample nearest to it (EKF2 does the same).
* **Output predictor** (EKF2's ``calculateOutputStates``): the same IMU samples
  integrated at the present, pulled towards the delayed filter's state through the
  attitude error (gain 0.5·dt / delay) and position/velocity PI corrections
  (``EKF2_TAU_POS``, ``EKF2_TAU_VEL``) applied to the whole output buffer. With a zero
  horizon the output *is* the filter's state.
* **Fusion**: motion capture (GC position through the lever arm −R c(θ), and attitude),
  GPS (GC position and velocity), barometer (height, with an offset learned against the
  other height source), magnetometer (3-axis field, earth field known). Sequential 3-axis
  (1-axis for the baro) updates, each behind its innovation gate (test ratio
  innovation² / (gate² · S) on the worst axis, > 1 = rejected, EKF2's convention).
* **Checks**: NaN / out-of-range samples refused and counted; a gyro sample that jumps
  more than the vehicle can rotate in a tick refused; an accelerometer sample far from
  the specific force the measured motor thrusts produce refused (airborne only); the gyro
  compared over windows with the motion-capture attitude change. Per-sensor trust from
  those and the gates (:mod:`firmware_model.estimation.sensor_checks`); a distrusted
  sensor is not fused; a distrusted accelerometer is replaced by the thrust model.

No I/O, no clock: :meth:`ErrorStateEkf.predict` and ``update_<sensor>`` take typed,
timestamped values; the controller process and ``foldquad sim`` wire the same object.

**Cost** (issue 17: p99 ≤ 100 µs per tick, ``foldquad bench estimator``). numpy's per-call
overhead (~0.3–1 µs) dominates 3-vectors, so the nominal state (p, v, q, b_g, b_a), the IMU
samples, the lever arm, the innovations and the output predictor are tuples of Python floats
(``*_f`` helpers of :mod:`~firmware_model.estimation.quaternion`); ``p``, ``v``, ``q``,
``bg``, ``ba`` read as ndarrays. Only the 15-state covariance work stays in numpy: the
prediction F P Fᵀ as two dense 15x15 products (F's changing blocks written in one
assignment, its dt blocks only when dt changes, Q cached as a dense diagonal), each 3-axis update
as K = S⁻¹ H P from the few non-zero blocks of H, S⁻¹ in closed form on floats, into kept buffers;
the barometer's 1-axis update as the rank-1 (hP/S) ⊗ hP and GPS's 2-axis one written out, each
tested equal to the last bit to the general vector update :meth:`ErrorStateEkf._fuse` (their
reference). numba was measured and not added (docs/estimation.md, "Cost").
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.messages import GPS_FIX_3D, ImuSample, SensorFrame, StateEstimate
from firmware_model.estimation.gyro_torque_check import GyroTorqueCheck
from firmware_model.estimation.lever_arm import CogLeverArm
from firmware_model.estimation.mocap_rates import MocapRateFilter, TorqueModel
from firmware_model.estimation.params import SENSORS, EkfParams
from firmware_model.estimation.quaternion import (conjugate_f, exp_rotvec_f, log_quaternion_f, multiply_f,
                                                  normalized_f, rotated_by_f, rotation, rotation_f, yaw_quaternion)
from firmware_model.estimation.sensor_checks import SensorHealth

#: The sensors with health bookkeeping (``innovation_rejections`` in summary.json).
HEALTH_SENSORS = ("gyro", "accel", "mocap", "gps", "baro", "mag")
#: Largest change of the body rate between two gyro samples this vehicle can make, rad/s
#: (|τ| ≤ 0.1 N·m on I ≥ 0.008 kg·m² is 12 rad/s², 0.12 rad/s per 10 ms tick; 1 rad/s is 8x that).
GYRO_MAX_STEP_RAD_S = 1.0
#: An airborne accelerometer sample farther than this from the thrust model's specific force is
#: refused, m/s² (the model leaves out drag and the lever arm: < 0.3 m/s² in this envelope).
ACCEL_MODEL_TOLERANCE_M_S2 = 3.0
#: Largest change of the specific force between two accelerometer samples, m/s² (the motors' 25 ms
#: lag limits a thrust step to ~10 m/s² per 10 ms tick on this 1 kg vehicle; 30 is 3x that).
ACCEL_MAX_STEP_M_S2 = 30.0
#: After an IMU sample is refused or the gyro check fails, the IMU stays suspect this long: the
#: aiding sensors' failed innovations are not held against them and the prediction noise is raised.
IMU_SUSPECT_US = 500_000
#: Prediction noise multiplier while the IMU is suspect (the aiding sensors pull the state).
IMU_SUSPECT_NOISE_GAIN = 30.0
#: Motion-capture attitude rejected this long while its position passes: the attitude is reset to it
#: (EKF2 resets a source's states on a fusion timeout), µs.
ATTITUDE_RESET_US = 200_000
#: Motion-capture position rejected this long while the sensor is still trusted: position and velocity
#: are reset to it (EKF2's reset to vision on a fusion timeout), µs. What the prediction missed is then
#: the velocity: a touchdown whose impact the accelerometer check refused (or an IMU that lacks it)
#: leaves the filter descending through the floor with a velocity it is sure of.
POSITION_RESET_US = 200_000
#: Summed motor thrust above which the vehicle is taken as airborne for the accel model check, N.
_AIRBORNE_THRUST_N = 2.0
#: The vehicle is at rest on the ground when the ground carries at least this much of it, N: the
#: accelerometer's support m·|f_z| exceeds the measured thrusts by it and the gyro is still. In flight
#: the difference is drag, noise and the mass error of the nominal airframe (−10 % mass: +1 N in a
#: hover), so 3 N (30 % of this 1 kg vehicle's weight) is never met airborne.
AT_REST_GROUND_FORCE_N = 3.0
#: Largest body rate at rest, rad/s (the BMI088's noise is 2.4 mrad/s per sample).
AT_REST_RATE_RAD_S = 0.05
#: Noise of the zero-velocity update at rest, m/s (EKF2's ZeroVelocityUpdate; the SITL holds the GC
#: exactly, a real skid settles to mm/s).
AT_REST_VELOCITY_NOISE_M_S = 0.01
#: After the fallback flew for a suspect gyro, the gyro flies again on probation this long, µs, with the
#: fallback beside it: a disagreement then is the gyro's second strike.
GYRO_PROBATION_US = 2_000_000
#: A gyro that made the attitude fail this many times in a row (engaged, probation, engaged again) is
#: distrusted at once: on this vehicle a turned gyro tips it over within ~0.3 s of flying on it.
GYRO_FALLBACK_STRIKES = 2
#: This many gyro samples refused in a row (out of range, NaN, jumps) distrust it at once: a glitch of k
#: samples is k + 1 refusals (the jump back is one too), a broken gyro refuses every sample (GARBAGE lands
#: in range and within a step of the last one with probability ~2e-6 per sample). 50 ms at 100 Hz, before
#: the vehicle, flying the last good sample, has tilted (without motion capture nothing replaces it).
GYRO_REFUSALS_DISTRUST = 5
#: Motion-capture poses kept to warm-start the fallback (0.2 s at 100 Hz: its gains settle in ~10).
FALLBACK_POSE_HISTORY = 20
_G = GRAVITY_M_S2
_I3 = np.eye(3)
_ZERO3 = (0.0, 0.0, 0.0)
#: Flat indices of F's entries that change every sample: rows 3-5 at columns 6-8 (−R[a]× dt) and
#: 12-14 (−R dt), rows 6-8 at columns 6-8 (R(dq)ᵀ), row by row.
_F_IDX = np.array([15 * r + c for r in (3, 4, 5) for c in (6, 7, 8, 12, 13, 14)]
                  + [15 * r + c for r in (6, 7, 8) for c in (6, 7, 8)])
#: Flat indices of the R[c]x block (columns 6-8) of the 3x15 H of a GC position.
_H_IDX = np.array([15 * r + c for r in (0, 1, 2) for c in (6, 7, 8)])
_UNIT_Q = (1.0, 0.0, 0.0, 0.0)
_FLOAT64 = np.dtype(np.float64)


def _inv_sym(S: list) -> list:
    """Inverse of a symmetric positive 1x1, 2x2 or 3x3 matrix (nested lists of floats) in closed
    form (numpy's general solver costs several times this on 3x3); a matrix that is not positive
    falls back to numpy's inverse."""
    if len(S) == 1:
        return [[1.0 / S[0][0]]]
    if len(S) == 2:
        a, b, d = S[0][0], S[0][1], S[1][1]
        det = a * d - b * b
        if not det > 0.0:
            return np.linalg.inv(np.array(S)).tolist()
        return [[d / det, -b / det], [-b / det, a / det]]
    (a, b, c), (_, e, f), (_, _, i) = S
    A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * A + b * B + c * C
    if not det > 0.0:
        return np.linalg.inv(np.array(S)).tolist()
    k = 1.0 / det
    E, F, I = a * i - c * c, b * c - a * f, a * e - b * b
    return [[A * k, B * k, C * k], [B * k, E * k, F * k], [C * k, F * k, I * k]]


def _floats(value, n: int) -> tuple | None:
    """``value`` as a tuple of ``n`` Python floats, or None when it is not ``n`` numbers."""
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == (n,):
        return tuple(value.tolist())               # the usual input, without asarray's checks
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if a.shape != (n,):
        return None
    return tuple(a.tolist())


def _finite(t: tuple) -> bool:
    """All finite (x − x is 0 for a finite float, NaN for ±inf and NaN)."""
    s = 0.0
    for x in t:
        s += x - x
    return s == 0.0


def _max_nan(a: float, b: float, c: float) -> float:
    """The largest of three floats, NaN if any is (as np.max; Python's max keeps a leading NaN only)."""
    m = max(a, b, c)
    return m if a == a and b == b and c == c else math.nan


def _rotate(R: tuple, x: float, y: float, z: float) -> tuple:
    """R (9 floats, row-major) times (x, y, z)."""
    return (R[0] * x + R[1] * y + R[2] * z, R[3] * x + R[4] * y + R[5] * z, R[6] * x + R[7] * y + R[8] * z)


def _rotate_t(R: tuple, x: float, y: float, z: float) -> tuple:
    """Rᵀ (x, y, z)."""
    return (R[0] * x + R[3] * y + R[6] * z, R[1] * x + R[4] * y + R[7] * z, R[2] * x + R[5] * y + R[8] * z)


def _cross(a, b) -> tuple:
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def _ratio_of(y, d, gate_sd: float) -> float:
    """Test ratio max(yᵢ² / dᵢ) / gate² (NaN when any term is)."""
    worst = 0.0
    nan = False
    for yi, di in zip(y, d):
        if not di > 0.0:
            return math.inf                         # no variance left: nothing can pass
        r = yi * yi / di
        if r > worst:
            worst = r
        elif not r <= worst:
            nan = True
    return math.nan if nan else worst / (gate_sd * gate_sd)


@dataclass(frozen=True)
class EkfStatus:
    """What ESTIMATOR_STATUS and the failsafes need (a snapshot).

    Attributes
    ----------
    attitude_valid, velocity_valid, position_valid : bool
    test_ratios : dict
        Latest innovation test ratio per sensor (1 = at its gate).
    trusted : dict
        Per sensor: fused (True) or left out (False).
    position_sd_m, velocity_sd_m_s, attitude_sd_rad : float
        Largest 1-σ of the filter's covariance over the axes.
    """

    attitude_valid: bool
    velocity_valid: bool
    position_valid: bool
    test_ratios: dict
    trusted: dict
    position_sd_m: float
    velocity_sd_m_s: float
    attitude_sd_rad: float


class ErrorStateEkf:
    """The estimator (see the module docstring).

    Parameters
    ----------
    params : EkfParams
    airframe : Airframe
        The controller's airframe (c(θ), mass for the thrust model).
    initial_position_ned_m : sequence of 3 float
        Geometric-centre position until an aiding source resets it (EKF2 starts at its origin).
    initial_yaw_rad : float
    initial_arm_angles_rad : sequence of 4 float, optional
        The arm angles at start (default: read from the first :meth:`predict`).
    nominal_dt_s : float
        The IMU period assumed for the first sample.
    aiding : sequence of str
        The aiding sensors to fuse (of ``mocap``, ``gps``, ``baro``, ``mag``); samples of the
        others are ignored. The horizon is the largest of their delays, at most
        ``EKF2_DELAY_MAX`` (a longer delay is cut to it).
    on_event : callable, optional
        ``on_event(sensor, kind, time_us, reason)`` when a sensor is distrusted / trusted again.
    """

    def __init__(self, params: EkfParams, airframe: Airframe, *, aiding=("mocap", "baro", "mag"),
                 initial_position_ned_m=(0.0, 0.0, 0.0),
                 initial_yaw_rad: float = 0.0, nominal_dt_s: float = 0.01,
                 on_event: Callable[[str, str, int, str], None] | None = None) -> None:
        self.params = params
        self.airframe = airframe
        self.mass_kg = float(airframe.mass_kg)
        self.on_event = on_event
        self.lever = CogLeverArm(airframe, params.imu_position_m)
        self.nominal_dt_s = nominal_dt_s
        p = params
        # nominal state at the delayed horizon (floats; the properties p, v, q, bg, ba give arrays)
        self.p = initial_position_ned_m
        self._v = _ZERO3
        self.q = yaw_quaternion(initial_yaw_rad)
        self._bg = _ZERO3
        self._ba = _ZERO3
        self.P = np.diag(np.r_[np.full(3, 1.0), np.full(3, 0.5), np.full(2, p.angle_err_init_rad), [math.pi],
                               np.full(3, p.gyro_bias_init_rad_s), np.full(3, p.accel_bias_init_m_s2)] ** 2)
        self._F = np.eye(15)
        self._F_dt: float | None = None             # the dt of F's constant blocks
        self._tmp = np.empty((15, 15))
        self._tmp2 = np.empty((15, 15))
        self._unsymmetric = False                   # a fusion since P was last symmetrised
        self._H = np.zeros((3, 15))                 # H of a GC position: [I, 0, R[c]x, 0, 0]
        self._H[:, 0:3] = _I3
        self._M = np.empty((3, 3))                  # [R^T B]x of the magnetometer's H
        self._ks = np.empty((4, 3))                 # a 3-axis update's S⁻¹ and S⁻¹ y ...
        self._ktx = np.empty((4, 15))               # ... times H P: Kᵀ and δx
        self._earth_field: tuple = (None, None)     # (params, B as floats)
        self._qd_key: tuple | None = None           # (params, dt, gain, arms moving) of the cached Q
        self._qd = np.zeros((15, 15))               # Q as a dense diagonal (a 15x15 add costs less than a strided one)
        self.time_us: int | None = None           # the horizon's time (last predicted IMU sample)
        self._cog = _ZERO3                         # c(θ) at the horizon
        self._omega_h = _ZERO3                     # corrected body rate at the horizon
        # the delayed horizon
        unknown = [a for a in aiding if a not in SENSORS]
        if unknown:
            raise ValueError(f"aiding: unknown sensor(s) {unknown} (known: {', '.join(SENSORS)})")
        self.aiding = tuple(aiding)
        cap = p.delay_max_ms
        self._delays_us = {s: int(round(min(p.delay_ms(s), cap) * 1000.0)) for s in SENSORS}
        self.delay_us = max([self._delays_us[s] for s in self.aiding], default=0)
        # EKF2 fuses the barometer and magnetometer at most at EKF2_BARO_RATE / EKF2_MAG_RATE
        # (a tick's worth of slack so that 100 Hz samples give exactly 20 / ~14 Hz)
        slack = int(0.5e6 * nominal_dt_s)
        self._min_period_us = {"baro": int(1e6 / p.baro_rate_hz) - slack, "mag": int(1e6 / p.mag_rate_hz) - slack}
        self._last_enqueued_us: dict[str, int] = {}
        self._imu_buffer: list[tuple] = []
        self._queues: dict[str, list] = {s: [] for s in ("mocap", "gps", "baro", "mag")}
        # output predictor (the present)
        self.out_time_us: int | None = None
        self.out_q = self._q
        self.out_v = _ZERO3
        self.out_p = self._p
        # (t_us, q, v, p, Cv, Cp) per IMU sample not yet at the horizon; Cv, Cp: the sums of the output
        # corrections at its time (its v and p now are v + (Cv_now − Cv), p + (Cp_now − Cp): EKF2 adds
        # each correction to the whole buffer, which costs a loop over it every tick)
        self._out_buffer: list[tuple] = []
        self._out_cv = _ZERO3
        self._out_cp = _ZERO3
        self._out_gains: tuple = (None, None, None)   # (params, horizon µs, dt, then the gains)
        self._dang_corr = _ZERO3
        self._vel_err_integ = _ZERO3
        self._pos_err_integ = _ZERO3
        self.omega_now = _ZERO3
        self.cog_now = _ZERO3
        # IMU inputs and checks (3-tuples of floats)
        self._last_gyro: tuple | None = None
        self._last_accel: tuple | None = None
        self._prev_accel_raw: tuple | None = None
        self._prev_gyro_raw: tuple | None = None
        self._imu_suspect_until_us = -1
        self._att_fail_since_us: int | None = None
        self._pos_fail_since: tuple | None = None   # (t_us, GC position) of the first rejected mocap position
        self._gyro_window: list | None = None       # [q_gyro, t0_us, q_mocap0, n]
        # aiding bookkeeping
        us = lambda s: int(round(s * 1e6))  # noqa: E731
        self.health = {s: SensorHealth(s, us(p.fault_time_s), us(p.recover_time_s)) for s in HEALTH_SENSORS}
        self._aligned = {"mocap": False, "gps": False, "mag": False}
        self._baro_offset_m: float | None = None
        self._last_height_ref_us: int | None = None
        self._last_pos_fused_us: int | None = None
        self._last_att_fused_us: int | None = None
        self._nis_acc = 0.0                         # NIS of the sample being fused (all its parts)
        self._nis_dof = 0
        self.stats = {"predictions": 0, "fusions": 0, "too_old": 0, "imu_held": 0, "imu_missing": 0, "decimated": 0,
                      "attitude_resets": 0, "position_resets": 0, "at_rest_updates": 0}
        self._fusers = {s: getattr(self, "_fuse_" + s) for s in self._queues}
        # the gyro's fallback (motion capture): poses and measured thrusts are kept (two appends a tick)
        # so that a suspect gyro is replaced at once by a filter warm-started on them
        self._fb_enabled = bool(p.gyro_fallback) and "mocap" in self.aiding
        self._fb_mode = 0                   # 0: the gyro flies; 1: the fallback flies; 2: the gyro on probation
        self._fb: MocapRateFilter | None = None
        self._fb_torque = TorqueModel(airframe) if self._fb_enabled else None
        self._fb_strikes = 0
        self._fb_last_fail_us = -1
        self._fb_probation_until_us = -1
        self._pose_hist: deque = deque(maxlen=FALLBACK_POSE_HISTORY)
        self._gyro_pass_due_us: int | None = None if "mocap" in self.aiding else -1
        self._gyro_refused_run = 0
        self._act_hist: deque = deque(maxlen=2 * FALLBACK_POSE_HISTORY)
        self.stats["gyro_fallback_ticks"] = 0
        self.stats["gyro_fallback_engaged"] = 0
        # without motion capture the gyro is checked against the motor torques (issue 17: a WRONG gyro)
        self._tq_check = None if "mocap" in self.aiding else GyroTorqueCheck(
            airframe, max(p.gyro_torque_gate_rad_s2, 1e-9), p.gyro_torque_window_s, p.gyro_torque_trigger_s,
            p.gyro_torque_bias_tau_s, AT_REST_RATE_RAD_S)
        # a gyro that failed the torque check has shown it is wrong: the pass per window that stands in for
        # the motion capture's check no longer counts for it (on the ground, after the termination, a turned
        # gyro reads what a good one reads and would be trusted again after FQ_EKF_RECOV_T)
        self._gyro_tq_failed = False
        if self._tq_check is not None:
            self.stats["gyro_torque_judged"] = 0
            self.stats["gyro_torque_max_rad_s2"] = 0.0

    # -- the nominal state as arrays (kept as floats inside) ---------------------------------
    @property
    def p(self) -> np.ndarray:
        """CoG position at the horizon, NED, m (a copy)."""
        return np.array(self._p)

    @p.setter
    def p(self, value) -> None:
        self._p = tuple(np.asarray(value, dtype=float).reshape(3).tolist())

    @property
    def v(self) -> np.ndarray:
        """CoG velocity at the horizon, NED, m/s (a copy)."""
        return np.array(self._v)

    @v.setter
    def v(self, value) -> None:
        self._v = tuple(np.asarray(value, dtype=float).reshape(3).tolist())

    @property
    def q(self) -> np.ndarray:
        """Attitude at the horizon, FRD → NED, wxyz (a copy)."""
        return np.array(self._q)

    @q.setter
    def q(self, value) -> None:
        self._q = tuple(np.asarray(value, dtype=float).reshape(4).tolist())

    @property
    def bg(self) -> np.ndarray:
        """Gyro bias, body, rad/s (a copy)."""
        return np.array(self._bg)

    @bg.setter
    def bg(self, value) -> None:
        self._bg = tuple(np.asarray(value, dtype=float).reshape(3).tolist())

    @property
    def ba(self) -> np.ndarray:
        """Accelerometer bias, body, m/s² (a copy)."""
        return np.array(self._ba)

    @ba.setter
    def ba(self, value) -> None:
        self._ba = tuple(np.asarray(value, dtype=float).reshape(3).tolist())

    # ------------------------------------------------------------------ inputs --
    def predict(self, imu: ImuSample, arm_angles_rad, motor_thrust_n=None) -> None:
        """One IMU sample (the newest): output predictor at its time, filter at the horizon.

        Parameters
        ----------
        imu : ImuSample
            Its gyro and accelerometer (body FRD at the IMU) and time stamp.
        arm_angles_rad : array of 4
            Measured arm angles at this sample (ACTUATOR_OUTPUT_STATUS).
        motor_thrust_n : array of 4, optional
            Measured motor thrusts: the accelerometer's plausibility check and its fallback.
        """
        t_us = int(imu.time_us)
        if self.out_time_us is not None and t_us <= self.out_time_us:
            return                                 # a repeated or older sample: nothing new
        dt = self.nominal_dt_s if self.out_time_us is None else (t_us - self.out_time_us) * 1e-6
        gyro = self._checked_gyro(t_us, imu.gyro_frd_rad_s)
        thrust_sum = None
        if motor_thrust_n is not None:
            m = _floats(motor_thrust_n, 4)
            # four floats summed left to right: np.sum's floats (it adds fewer than 8 in order), without its call
            s = m[0] + m[1] + m[2] + m[3] if m is not None else float(np.sum(motor_thrust_n))
            thrust_sum = s if math.isfinite(s) else None
        accel = self._checked_accel(t_us, imu.accel_frd_m_s2, thrust_sum)
        if gyro is None or accel is None:
            self.stats["imu_held"] += 1
        checked_gyro = gyro
        gyro = self._last_gyro if gyro is None else gyro
        accel = self._last_accel if accel is None else accel
        if gyro is None:
            gyro = _ZERO3
        if accel is None:
            accel = (0.0, 0.0, -GRAVITY_M_S2)
        theta = _floats(arm_angles_rad, 4)
        if theta is None or not _finite(theta):
            theta = self.lever._theta if self.lever._theta is not None else (0.0, 0.0, 0.0, 0.0)
        if self._tq_check is not None and checked_gyro is not None and thrust_sum is not None:
            self._gyro_torque_check(t_us, checked_gyro, motor_thrust_n, theta, thrust_sum)
        if self._fb_enabled:
            self._act_hist.append((t_us, motor_thrust_n, theta))
            if self._fb_mode:
                gyro = self._fallback_gyro(t_us, checked_gyro, gyro, theta, motor_thrust_n)
        lever = self.lever
        lever.update(theta, gyro, dt)
        f_cog = tuple(lever.correct(accel, gyro))
        cog = lever.cog_m
        at_rest = False
        if thrust_sum is not None and accel is not None and self.health["accel"].trusted:
            g0, g1, g2 = gyro
            at_rest = (-accel[2] * self.mass_kg - thrust_sum > AT_REST_GROUND_FORCE_N
                       and g0 * g0 + g1 * g1 + g2 * g2 < AT_REST_RATE_RAD_S ** 2)
        sample = (t_us, dt, gyro, f_cog, cog, lever.moving, at_rest)
        self.out_time_us = t_us
        self.cog_now = cog
        if self.time_us is None and not self._imu_buffer:
            self._cog = cog
        if self.delay_us == 0:
            if self.time_us is None:
                self._start(sample)
            else:
                self._ekf_predict(sample)
                self._fuse_at_rest(sample)
            self._fuse_due()
            self.out_q, self.out_v, self.out_p = self._q, self._v, self._p
            bg = self._bg
            self.omega_now = (gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2])
            return
        buf = self._imu_buffer
        buf.append(sample)
        self._output_step(sample)
        due = t_us - self.delay_us
        while buf and buf[0][0] <= due:
            s = buf.pop(0)
            if self.time_us is None:
                self._start(s)
            else:
                self._ekf_predict(s)
                if self._fb_mode == 1:
                    self._fallback_covariance(s[1])
                self._fuse_at_rest(s)
            self._fuse_due()
            self._correct_output(s[0])

    def update_mocap(self, time_us: int, position_ned_m, quaternion_wxyz) -> bool:
        """A motion-capture sample (GC position, NED m; attitude FRD → NED) received at ``time_us``.

        Returns False if refused (NaN, not a unit quaternion, absurd position).
        """
        pos = _floats(position_ned_m, 3)
        q = _floats(quaternion_wxyz, 4)
        if pos is None or q is None or not (_finite(pos) and _finite(q)):
            return self._refuse("mocap", time_us, "not a number")
        qq = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
        if max(abs(pos[0]), abs(pos[1]), abs(pos[2])) > 1e4 or abs(qq - 1.0) > 0.01:
            return self._refuse("mocap", time_us, "out of range")
        q = normalized_f(q)
        if self._fb_enabled:
            t_valid = int(time_us) - self._delays_us["mocap"]
            self._pose_hist.append((t_valid, q))
            if self._fb_mode:
                self._fallback_pose(t_valid, q)
        return self._enqueue("mocap", time_us, (pos, q))

    def update_gps(self, time_us: int, position_ned_m, velocity_ned_m_s) -> bool:
        """A GNSS fix (GC position and velocity in the local NED frame) received at ``time_us``."""
        pos = _floats(position_ned_m, 3)
        vel = _floats(velocity_ned_m_s, 3)
        if pos is None or vel is None or not (_finite(pos) and _finite(vel)):
            return self._refuse("gps", time_us, "not a number")
        if max(map(abs, pos)) > 1e5 or max(map(abs, vel)) > 100.0:
            return self._refuse("gps", time_us, "out of range")
        return self._enqueue("gps", time_us, (pos, vel))

    def update_baro(self, time_us: int, altitude_m: float) -> bool:
        """A barometric altitude (m, up; any offset) received at ``time_us``."""
        try:
            alt = float(altitude_m)
        except (TypeError, ValueError):
            return self._refuse("baro", time_us, "not a number")
        if not math.isfinite(alt):
            return self._refuse("baro", time_us, "not a number")
        if not -1000.0 <= alt <= 12000.0:
            return self._refuse("baro", time_us, "out of range")
        return self._enqueue("baro", time_us, alt)

    def update_mag(self, time_us: int, field_frd_gauss) -> bool:
        """A magnetometer sample (body FRD, gauss) received at ``time_us``."""
        m = _floats(field_frd_gauss, 3)
        if m is None or not _finite(m):
            return self._refuse("mag", time_us, "not a number")
        n = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        if not 0.05 <= n <= 2.0:
            return self._refuse("mag", time_us, "out of range")
        return self._enqueue("mag", time_us, m)

    def update_frame(self, frame: SensorFrame, motor_thrust_n=None) -> None:
        """One controller tick's measurements (:class:`~foldquad_core.messages.SensorFrame`).

        The aiding samples are stamped with the tick that delivered them (``received_us``),
        as a flight computer without the sender's clock would; the sensor's delay
        parameter is taken off that. Then the IMU sample is predicted (none: the clock
        waits for the next one, counted).
        """
        t = int(frame.time_us)
        for pose in frame.mocap:
            self.update_mocap(t if pose.received_us is None else pose.received_us, pose.position_ned_m,
                              pose.quaternion_wxyz)
        for fix in frame.gps:
            arrival = t if fix.received_us is None else fix.received_us
            if fix.fix_type < GPS_FIX_3D:
                if "gps" in self.aiding:
                    self._refuse("gps", arrival, "no 3D fix")
                continue
            self.update_gps(arrival, fix.position_ned_m, fix.velocity_ned_m_s)
        if frame.baro is not None:
            self.update_baro(frame.baro.time_us, frame.baro.pressure_alt_m)
        if frame.mag is not None:
            self.update_mag(frame.mag.time_us, frame.mag.field_frd_gauss)
        if frame.imu is None:
            self.stats["imu_missing"] += 1
            return
        arms = frame.arm_angles_rad
        if arms is None:
            arms = self.lever._theta if self.lever._theta is not None else np.zeros(4)
        self.predict(frame.imu, arms, motor_thrust_n)

    # ----------------------------------------------------------------- outputs --
    def ready(self) -> bool:
        """An aiding source has set the position (before that the estimate is the prior)."""
        return self._aligned["mocap"] or self._aligned["gps"]

    def convergence_refusal(self) -> str:
        """Why the vehicle may not arm yet for want of a converged filter ("" when it may).

        With motion capture: until the first pose has aligned the filter, and then until the angle
        and velocity standard deviations are below ``FQ_ARM_ATT_SD`` / ``FQ_ARM_VEL_SD`` (PX4 does not
        arm before its EKF has aligned and converged). The first pose alone sets the attitude to within
        the sensor's noise (0.1 deg per axis; the yaw loop answers 0.3 deg with 0.02 N m), the first
        poses teach the velocity; on the ground, disarmed, the zero-velocity update and the next poses
        bring both down within a fraction of a second. GPS aiding: no check here (its origin's checks,
        :class:`~firmware_model.estimation.gps_origin.GpsOrigin`, come first)."""
        if "mocap" not in self.aiding:
            return ""
        if not self._aligned["mocap"]:
            return "EKF not aligned: no motion-capture pose yet"
        p = self.params
        d = self.P.diagonal()
        att_sd = math.sqrt(max(d[6], d[7], d[8]))
        if p.arm_att_sd_rad > 0.0 and att_sd > p.arm_att_sd_rad:
            return (f"EKF not converged: attitude sd {math.degrees(att_sd):.3f} deg > FQ_ARM_ATT_SD "
                    f"{math.degrees(p.arm_att_sd_rad):.3f} deg")
        vel_sd = math.sqrt(max(d[3], d[4], d[5]))
        if p.arm_vel_sd_m_s > 0.0 and vel_sd > p.arm_vel_sd_m_s:
            return f"EKF not converged: velocity sd {vel_sd * 1e3:.1f} mm/s > FQ_ARM_VEL_SD {p.arm_vel_sd_m_s * 1e3:.1f} mm/s"
        return ""

    def estimate(self) -> StateEstimate:
        """The present estimate of the geometric centre, as the controller reads it."""
        q = self.out_q
        R = rotation_f(q)
        c = self.cog_now
        w = self.omega_now
        rc = _rotate(R, *c)
        rwc = _rotate(R, *_cross(w, c))
        p, v = self.out_p, self.out_v
        # one array, four disjoint views (one allocation instead of four)
        a = np.array((p[0] - rc[0], p[1] - rc[1], p[2] - rc[2], v[0] - rwc[0], v[1] - rwc[1], v[2] - rwc[2],
                      q[0], q[1], q[2], q[3], w[0], w[1], w[2]))
        return StateEstimate(time_us=int(self.out_time_us or 0), position_ned_m=a[0:3], velocity_ned_m_s=a[3:6],
                             quaternion_wxyz=a[6:10], angular_velocity_frd_rad_s=a[10:13])

    def _validity(self) -> tuple[bool, bool]:
        """(position fused recently, attitude held: gyro trusted and fused recently)."""
        t = self.time_us or 0
        timeout = int(round(max(self.params.fault_time_s, 0.5) * 1e6))
        pos_ok = self._last_pos_fused_us is not None and t - self._last_pos_fused_us <= timeout
        att_ok = ((self.health["gyro"].trusted or self._fb_mode == 1)
                  and (self._last_att_fused_us is not None and t - self._last_att_fused_us <= 10 * timeout))
        return bool(pos_ok), bool(att_ok)

    def status(self) -> EkfStatus:
        """Validity flags, test ratios and covariance figures."""
        pos_ok, att_ok = self._validity()
        d = self.P.diagonal().tolist()
        return EkfStatus(attitude_valid=bool(att_ok), velocity_valid=bool(pos_ok and att_ok),
                         position_valid=bool(pos_ok and att_ok),
                         test_ratios={s: h.test_ratio for s, h in self.health.items()},
                         trusted={s: h.trusted for s, h in self.health.items()},
                         position_sd_m=float(math.sqrt(max(d[0:3]))), velocity_sd_m_s=float(math.sqrt(max(d[3:6]))),
                         attitude_sd_rad=float(math.sqrt(max(d[6:9]))))

    def can_hold_estimate(self) -> bool:
        """Whether what is still trusted can hold a position estimate (else: the failsafe):
        ``status()``'s position_valid and attitude_valid, without the rest of the snapshot (the
        controller asks every tick)."""
        pos_ok, att_ok = self._validity()
        return pos_ok and att_ok

    def rejections(self) -> dict:
        """Per sensor: samples refused (NaN / out of range) plus rejected at the gate."""
        return {s: h.refused + h.rejected for s, h in self.health.items()}

    # ---------------------------------------------------------------- IMU checks --
    def _checked_gyro(self, t_us: int, g) -> tuple | None:
        g = _floats(g, 3)
        if g is None or not _finite(g):
            self._imu_refuse("gyro", t_us, "not a number")
            return None
        g0, g1, g2 = g
        if g0 * g0 + g1 * g1 + g2 * g2 > self.params.gyro_max_rad_s ** 2:
            self._imu_refuse("gyro", t_us, "out of range")
            return None
        prev = self._prev_gyro_raw
        self._prev_gyro_raw = g              # a sensor that jumps once and stays is refused once
        if prev is not None and max(abs(g0 - prev[0]), abs(g1 - prev[1]), abs(g2 - prev[2])) > GYRO_MAX_STEP_RAD_S:
            self._imu_refuse("gyro", t_us, "jumps faster than the vehicle can rotate")
            return None
        # (a passing sample is not recorded: the gyro's trust rests on its refusals and on the
        # window check against the motion capture, which per-sample passes would outvote; without
        # motion capture one pass per window stands in for the check, else the first refusal -- one
        # jump -- would be the gyro's only outcome and distrust it at once)
        if self._gyro_pass_due_us is not None and t_us >= self._gyro_pass_due_us and not self._gyro_tq_failed:
            self._gyro_pass_due_us = t_us + int(self.params.imu_check_window_s * 1e6)
            self._event("gyro", self.health["gyro"].record(t_us, True), t_us)
        self._last_gyro = g
        self._gyro_refused_run = 0
        # a distrusted gyro is still integrated (nothing replaces it; the status says the attitude is
        # not valid) so that the window check can see it agree again
        return g

    def _gyro_torque_check(self, t_us: int, gyro: tuple, thrusts, theta: tuple, thrust_sum_n: float) -> None:
        """The gyro's angular acceleration against the motor torques
        (:class:`~firmware_model.estimation.gyro_torque_check.GyroTorqueCheck`); failing it distrusts
        the gyro at once (a wrong gyro tips this vehicle over within half a second)."""
        p = self.params
        h = self.health["gyro"]
        if p.gyro_torque_gate_rad_s2 <= 0.0 or not h.trusted:
            return
        c = self._tq_check
        c.gate_rad_s2 = p.gyro_torque_gate_rad_s2
        c.trigger_us = int(round(p.gyro_torque_trigger_s * 1e6))
        failed = c.update(t_us, gyro, thrusts, theta, thrust_sum_n)
        st = self.stats
        st["gyro_torque_judged"] = c.judged
        st["gyro_torque_max_rad_s2"] = round(c.statistic_max, 3)
        if failed:
            self._gyro_tq_failed = True
            h.rejected += 1
            h.share = 1.0                          # broken, not noisy: the window is the evidence
            self._event("gyro", h.record(t_us, False, (
                f"angular acceleration {c.statistic:.1f} rad/s^2 off the motor torques' > FQ_GYR_TQ_GATE "
                f"{p.gyro_torque_gate_rad_s2:g} for {p.gyro_torque_trigger_s:g} s")), t_us)

    def _checked_accel(self, t_us: int, a, thrust_sum_n: float | None) -> tuple | None:
        a = _floats(a, 3)
        h = self.health["accel"]
        model = None
        if thrust_sum_n is not None and thrust_sum_n > _AIRBORNE_THRUST_N:
            model = (0.0, 0.0, -thrust_sum_n / self.mass_kg)
        if a is None or not _finite(a):
            self._imu_refuse("accel", t_us, "not a number")
            return model
        a0, a1, a2 = a
        if a0 * a0 + a1 * a1 + a2 * a2 > self.params.accel_max_m_s2 ** 2:
            self._imu_refuse("accel", t_us, "out of range")
            return model
        # the thrust model leaves out the ground: while the thrust is below the weight (spinning up on
        # the ground, landing) the ground may carry the rest, so body z may read down to -g (at rest)
        if model is not None and (max(abs(a0), abs(a1), a2 - model[2]) > ACCEL_MODEL_TOLERANCE_M_S2
                                  or min(model[2], -_G) - a2 > ACCEL_MODEL_TOLERANCE_M_S2):
            self._imu_refuse("accel", t_us, "disagrees with the motor thrusts")
            return model
        prev = self._prev_accel_raw
        self._prev_accel_raw = a
        if prev is not None and max(abs(a0 - prev[0]), abs(a1 - prev[1]), abs(a2 - prev[2])) > ACCEL_MAX_STEP_M_S2:
            self._imu_refuse("accel", t_us, "jumps faster than the thrust can change")
            return model
        self._event("accel", h.record(t_us, True), t_us)
        self._last_accel = a
        if not h.trusted:
            return model
        return a

    # ------------------------------------------------------------------ filter --
    def _start(self, sample: tuple) -> None:
        """The first sample at the horizon starts the filter's clock (it covers the time before)."""
        self.time_us = sample[0]
        self._cog = sample[4]
        g, bg = sample[2], self._bg
        self._omega_h = (g[0] - bg[0], g[1] - bg[1], g[2] - bg[2])

    def _ekf_predict(self, sample: tuple) -> None:
        t_us, dt, gyro, f_cog, cog, arms_moving = sample[:6]     # (the 7th: at rest)
        p = self.params
        bg, ba = self._bg, self._ba
        w0, w1, w2 = gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2]
        a0, a1, a2 = f_cog[0] - ba[0], f_cog[1] - ba[1], f_cog[2] - ba[2]
        q = self._q
        R = rotation_f(q)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        acc0 = r00 * a0 + r01 * a1 + r02 * a2
        acc1 = r10 * a0 + r11 * a1 + r12 * a2
        acc2 = r20 * a0 + r21 * a1 + r22 * a2 + _G
        (p0, p1, p2), (v0, v1, v2) = self._p, self._v
        h = 0.5 * dt * dt
        self._p = (p0 + v0 * dt + h * acc0, p1 + v1 * dt + h * acc1, p2 + v2 * dt + h * acc2)
        self._v = (v0 + acc0 * dt, v1 + acc1 * dt, v2 + acc2 * dt)
        dq = exp_rotvec_f(w0 * dt, w1 * dt, w2 * dt)
        self._q = normalized_f(multiply_f(q, dq))
        # F = I + the blocks below: δp ← δv dt; δv ← −R[a]× dt δθ − R dt δb_a; δθ ← R(dq)ᵀ δθ − dt δb_g
        F = self._F
        m = -dt
        if dt != self._F_dt:                   # the blocks of dt alone
            F[0:3, 3:6] = _I3 * dt
            F[6:9, 9:12] = _I3 * m
            self._F_dt = dt
        d0, d1, d2, d3, d4, d5, d6, d7, d8 = rotation_f(dq)
        F.flat[_F_IDX] = (
            (r01 * a2 - r02 * a1) * m, (r02 * a0 - r00 * a2) * m, (r00 * a1 - r01 * a0) * m, r00 * m, r01 * m, r02 * m,
            (r11 * a2 - r12 * a1) * m, (r12 * a0 - r10 * a2) * m, (r10 * a1 - r11 * a0) * m, r10 * m, r11 * m, r12 * m,
            (r21 * a2 - r22 * a1) * m, (r22 * a0 - r20 * a2) * m, (r20 * a1 - r21 * a0) * m, r20 * m, r21 * m, r22 * m,
            d0, d3, d6, d1, d4, d7, d2, d5, d8)
        P = self.P
        np.dot(F, P, out=self._tmp)
        np.dot(self._tmp, F.T, out=P)
        gain = IMU_SUSPECT_NOISE_GAIN if self.imu_suspect(t_us) else 1.0
        key = self._qd_key
        qd = self._qd
        if key is None or key[0] is not p or key[1] != dt or key[2] != gain or key[3] != arms_moving:
            acc_noise = max(p.accel_noise_m_s2, p.accel_noise_arms_moving_m_s2) if arms_moving else p.accel_noise_m_s2
            d = np.zeros(15)
            d[0:3] = 0.0
            d[3:6] = (gain * acc_noise * dt) ** 2
            d[6:9] = (gain * p.gyro_noise_rad_s * dt) ** 2
            d[9:12] = (p.gyro_bias_noise_rad_s2 * dt) ** 2
            d[12:15] = (p.accel_bias_noise_m_s3 * dt) ** 2
            np.fill_diagonal(qd, d)           # (its off-diagonal zeros add nothing: the same floats)
            self._qd_key = (p, dt, gain, arms_moving)
        np.add(P, qd, out=P)
        self.time_us = t_us
        self._cog = cog
        self._omega_h = (w0, w1, w2)
        self.stats["predictions"] += 1
        gw = self._gyro_window
        if gw is not None:
            gw[0] = multiply_f(gw[0], dq)
            gw[3] += 1

    def _fuse_at_rest(self, sample: tuple) -> None:
        """On the ground at rest (the sample's flag): the CoG's velocity is zero (EKF2's zero-velocity
        update). Without it the first seconds learn the velocity (initial σ 0.5 m/s) from
        differences of millimetre-noisy poses 10 ms apart while the controller already flies on it."""
        if len(sample) < 7 or not sample[6]:
            return
        v = self._v
        HP, S = self._hp_block(3)
        nis = self._nis_acc, self._nis_dof              # not a sensor's: kept out of its NIS
        if self._fuse((-v[0], -v[1], -v[2]), HP, S, AT_REST_VELOCITY_NOISE_M_S ** 2, 1e6)[0]:
            self.stats["at_rest_updates"] += 1
        self._nis_acc, self._nis_dof = nis

    def _enqueue(self, sensor: str, time_us: int, value) -> bool:
        if sensor not in self.aiding:
            return False
        t_valid = int(time_us) - self._delays_us[sensor]
        period = self._min_period_us.get(sensor)
        if period is not None:
            last = self._last_enqueued_us.get(sensor)
            if last is not None and t_valid - last < period:
                self.stats["decimated"] += 1            # EKF2_BARO_RATE / EKF2_MAG_RATE: not an error
                return True
            self._last_enqueued_us[sensor] = t_valid
        if self.time_us is not None and t_valid < self.time_us - int(0.5e6 * self.nominal_dt_s):
            self.stats["too_old"] += 1
            return self._refuse(sensor, time_us, "older than the fusion horizon")
        self._queues[sensor].append((t_valid, value))
        if self.delay_us == 0:
            self._fuse_due()
        return True

    def _fuse_due(self) -> None:
        if self.time_us is None:
            return
        due = self.time_us + int(0.5e6 * self.nominal_dt_s)
        fusers = self._fusers
        for sensor, queue in self._queues.items():
            while queue and queue[0][0] <= due:
                t_valid, value = queue.pop(0)
                fusers[sensor](t_valid, value)
        if self._unsymmetric:
            P = self.P
            np.add(P, P.T, out=self._tmp2)
            np.multiply(self._tmp2, 0.5, out=P)
            self._unsymmetric = False

    def _fuse(self, y: tuple, HP: np.ndarray, S: np.ndarray, r_var: float,
              gate_sd: float) -> tuple[bool, float]:
        """One vector update behind its gate; ``y`` the innovation (floats), ``HP`` = H P,
        ``S`` = H P Hᵀ (without the noise; ndarray or nested lists).

        Returns (fused, test ratio). The callers form H P from the few non-zero blocks of H.
        """
        m = len(y)
        if m == 3 and isinstance(S, np.ndarray):
            return self._fuse3(y, HP, S, r_var, gate_sd)
        S = S.tolist() if isinstance(S, np.ndarray) else [list(row) for row in S]
        for i in range(m):
            S[i][i] += r_var
        ratio = _ratio_of(y, [S[i][i] for i in range(m)], gate_sd)
        if not ratio <= 1.0:
            return False, ratio
        Sinv = _inv_sym(S)
        if m == 3:
            y0, y1, y2 = y
            Siy = [r[0] * y0 + r[1] * y1 + r[2] * y2 for r in Sinv]
            nis = y0 * Siy[0] + y1 * Siy[1] + y2 * Siy[2]
        elif m == 2:
            y0, y1 = y
            Siy = [r[0] * y0 + r[1] * y1 for r in Sinv]
            nis = y0 * Siy[0] + y1 * Siy[1]
        else:
            Siy = [Sinv[0][0] * y[0]]
            nis = y[0] * Siy[0]
        self._nis_acc += nis
        self._nis_dof += m
        Sinv.append(Siy)
        KtX = np.dot(Sinv, HP)                               # one product: Kᵀ = S⁻¹ H P (S symmetric), δx = (S⁻¹ y)ᵀ H P
        Kt = KtX[0:m]
        self._inject(KtX[m].tolist())
        P = self.P
        P -= np.dot(Kt.T, HP, out=self._tmp2)
        self._unsymmetric = True                             # symmetrised once after the tick's fusions
        self.stats["fusions"] += 1
        return True, ratio

    def _fuse3(self, y: tuple, HP: np.ndarray, S: np.ndarray, r_var: float, gate_sd: float) -> tuple[bool, float]:
        """:meth:`_fuse` of a 3-axis measurement written out (the same operations as the general
        path's :func:`_ratio_of`, :func:`_inv_sym` and S⁻¹ y, without their calls and lists)."""
        (a, b, c), (_, e, f), (_, _, i) = S.tolist()
        a += r_var
        e += r_var
        i += r_var
        y0, y1, y2 = y
        if not (a > 0.0 and e > 0.0 and i > 0.0):
            return False, math.inf                          # no variance left: nothing can pass
        t0, t1, t2 = y0 * y0 / a, y1 * y1 / e, y2 * y2 / i
        worst = t0 if t0 > t1 else t1
        if t2 > worst:
            worst = t2
        g2 = gate_sd * gate_sd
        ratio = worst / g2 if t0 + t1 + t2 == t0 + t1 + t2 else math.nan
        if not ratio <= 1.0:
            return False, ratio
        A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
        det = a * A + b * B + c * C
        if not det > 0.0:
            return self._fuse_general(y, HP, [[a, b, c], [b, e, f], [c, f, i]], ratio)
        k = 1.0 / det
        E, F, I = a * i - c * c, b * c - a * f, a * e - b * b
        A, B, C, E, F, I = A * k, B * k, C * k, E * k, F * k, I * k
        s0, s1, s2 = A * y0 + B * y1 + C * y2, B * y0 + E * y1 + F * y2, C * y0 + F * y1 + I * y2
        self._nis_acc += y0 * s0 + y1 * s1 + y2 * s2
        self._nis_dof += 3
        ks, KtX = self._ks, self._ktx                        # [S⁻¹; (S⁻¹ y)ᵀ] and its product with H P
        ks[...] = ((A, B, C), (B, E, F), (C, F, I), (s0, s1, s2))
        np.dot(ks, HP, out=KtX)
        self._inject(KtX[3].tolist())
        P = self.P
        np.subtract(P, np.dot(KtX[0:3].T, HP, out=self._tmp2), out=P)
        self._unsymmetric = True
        self.stats["fusions"] += 1
        return True, ratio

    def _fuse2(self, y: tuple, HP: np.ndarray, S: np.ndarray, r_var: float, gate_sd: float) -> tuple[bool, float]:
        """:meth:`_fuse` of a 2-axis measurement written out (the floats of its general path:
        :func:`_ratio_of`, :func:`_inv_sym`'s 2x2 and S⁻¹ y, without their lists)."""
        (a, b), (_, d) = S.tolist()
        a += r_var
        d += r_var
        y0, y1 = y
        if not (a > 0.0 and d > 0.0):
            return False, math.inf                          # no variance left: nothing can pass
        t0, t1 = y0 * y0 / a, y1 * y1 / d
        worst = t0 if t0 > 0.0 else 0.0
        nan = not t0 <= worst
        if t1 > worst:
            worst = t1
        elif not t1 <= worst:
            nan = True
        ratio = math.nan if nan else worst / (gate_sd * gate_sd)
        if not ratio <= 1.0:
            return False, ratio
        det = a * d - b * b
        if not det > 0.0:
            return self._fuse_general(y, HP, [[a, b], [b, d]], ratio)
        A, B, D = d / det, -b / det, a / det
        s0, s1 = A * y0 + B * y1, B * y0 + D * y1
        self._nis_acc += y0 * s0 + y1 * s1
        self._nis_dof += 2
        KtX = np.dot(((A, B), (B, D), (s0, s1)), HP)
        self._inject(KtX[2].tolist())
        P = self.P
        np.subtract(P, np.dot(KtX[0:2].T, HP, out=self._tmp2), out=P)
        self._unsymmetric = True
        self.stats["fusions"] += 1
        return True, ratio

    def _fuse_general(self, y: tuple, HP: np.ndarray, S: list, ratio: float) -> tuple[bool, float]:
        """The update of :meth:`_fuse` after its gate passed (S with the noise, nested lists)."""
        m = len(y)
        Sinv = _inv_sym(S)
        Siy = [sum(r[j] * y[j] for j in range(m)) for r in Sinv]
        self._nis_acc += sum(y[j] * Siy[j] for j in range(m))
        self._nis_dof += m
        Sinv.append(Siy)
        KtX = np.dot(Sinv, HP)
        self._inject(KtX[m].tolist())
        P = self.P
        P -= np.dot(KtX[0:m].T, HP, out=self._tmp2)
        self._unsymmetric = True
        self.stats["fusions"] += 1
        return True, ratio

    @staticmethod
    def _ratio(y, S: np.ndarray, r_var: float, gate_sd: float) -> float:
        """The test ratio without fusing (a distrusted sensor is still tested)."""
        return _ratio_of(y, [d + r_var for d in np.diagonal(S).tolist()], gate_sd)

    def _hp_position(self, R: tuple, rows: slice = slice(0, 3)) -> tuple[np.ndarray, np.ndarray]:
        """H P and H P Hᵀ of a GC position (h = p − R c: H = [I, 0, R[c]×, 0, 0]), its ``rows`` axes
        only; ``R`` 9 floats.

        Views of P where H picks states (:meth:`_fuse` reads them before it changes P)."""
        P = self.P
        c = self._cog
        if not (c[0] or c[1] or c[2]):
            return P[rows], P[rows, rows]
        H = self._H
        c0, c1, c2 = c                              # R [c]x: row i of R crossed with c
        H.flat[_H_IDX] = (R[1] * c2 - R[2] * c1, R[2] * c0 - R[0] * c2, R[0] * c1 - R[1] * c0,
                          R[4] * c2 - R[5] * c1, R[5] * c0 - R[3] * c2, R[3] * c1 - R[4] * c0,
                          R[7] * c2 - R[8] * c1, R[8] * c0 - R[6] * c2, R[6] * c1 - R[7] * c0)
        H = H[rows]
        HP = np.dot(H, P)
        return HP, np.dot(HP, H.T)

    def _hp_block(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """H P and H P Hᵀ of a direct 3-state measurement (H = I on states i..i+2): views of P."""
        P = self.P
        return P[i:i + 3], P[i:i + 3, i:i + 3]

    def _inject(self, dx: list) -> None:
        p = self.params
        P0, P1, P2 = self._p
        self._p = (P0 + dx[0], P1 + dx[1], P2 + dx[2])
        V0, V1, V2 = self._v
        self._v = (V0 + dx[3], V1 + dx[4], V2 + dx[5])
        self._q = rotated_by_f(self._q, dx[6], dx[7], dx[8])
        lim = p.gyro_bias_limit_rad_s
        b = self._bg
        b0, b1, b2 = b[0] + dx[9], b[1] + dx[10], b[2] + dx[11]
        if not (-lim <= b0 <= lim and -lim <= b1 <= lim and -lim <= b2 <= lim):
            b0, b1, b2 = (min(max(x, -lim), lim) for x in (b0, b1, b2))
        self._bg = (b0, b1, b2)
        lim = p.accel_bias_limit_m_s2
        b = self._ba
        b0, b1, b2 = b[0] + dx[12], b[1] + dx[13], b[2] + dx[14]
        if not (-lim <= b0 <= lim and -lim <= b1 <= lim and -lim <= b2 <= lim):
            b0, b1, b2 = (min(max(x, -lim), lim) for x in (b0, b1, b2))
        self._ba = (b0, b1, b2)

    def _outcome(self, sensor: str, t_us: int, fused: bool, ratio: float, trusted_before: bool) -> None:
        h = self.health[sensor]
        h.test_ratio = ratio
        if ratio > 1.0:
            h.rejected += 1
        elif trusted_before:
            h.fused += 1
            h.nis_sum += self._nis_acc
            h.nis_dof += self._nis_dof
        self._nis_acc = 0.0
        self._nis_dof = 0
        if ratio > 1.0 and self.imu_suspect(t_us):
            return                     # the prediction is suspect, not this sensor
        self._event(sensor, h.record(t_us, ratio <= 1.0, "innovations beyond the gate"), t_us)

    # -- per-sensor fusion (at the horizon) ------------------------------------------
    def _gc_position(self, R: tuple) -> tuple:
        """The filter's GC position p − R c (floats)."""
        rc = _rotate(R, *self._cog)
        p = self._p
        return (p[0] - rc[0], p[1] - rc[1], p[2] - rc[2])

    def _fuse_mocap(self, t_us: int, value) -> None:
        pos, qm = value
        p = self.params
        h = self.health["mocap"]
        if not self._aligned["mocap"]:
            self._reset_position(pos, qm)
            self._aligned["mocap"] = True
            self._last_pos_fused_us = self._last_att_fused_us = t_us
            self._last_height_ref_us = t_us
            return
        self._gyro_check(t_us, qm)
        R = rotation_f(self._q)
        g = self._gc_position(R)
        y_p = (pos[0] - g[0], pos[1] - g[1], pos[2] - g[2])
        r_p = p.ev_pos_noise_m ** 2
        r_a = p.ev_att_noise_rad ** 2
        trusted = h.trusted
        HP, S = self._hp_position(R)
        if trusted:
            ok_p, ratio_p = self._fuse3(y_p, HP, S, r_p, p.ev_pos_gate_sd)
            # the attitude innovation after the position's update (its δθ moved q), or before it
            y_a = log_quaternion_f(multiply_f(conjugate_f(self._q), qm))
            P = self.P
            if ok_p:
                ok_a, ratio_a = self._fuse3(y_a, P[6:9], P[6:9, 6:9], r_a, p.ev_att_gate_sd)
            else:
                ok_a, ratio_a = False, self._ratio(y_a, P[6:9, 6:9], r_a, p.ev_att_gate_sd)
        else:
            y_a = log_quaternion_f(multiply_f(conjugate_f(self._q), qm))
            ratio_p = self._ratio(y_p, S, r_p, p.ev_pos_gate_sd)
            ratio_a = self._ratio(y_a, self.P[6:9, 6:9], r_a, p.ev_att_gate_sd)
            ok_p = ok_a = False
        if ok_p:
            self._last_pos_fused_us = t_us
            self._last_height_ref_us = t_us
            self._pos_fail_since = None
        elif trusted:
            since = self._pos_fail_since
            if since is None:
                self._pos_fail_since = (t_us, pos)
            elif t_us - since[0] >= POSITION_RESET_US:
                self._reset_to_mocap_position(pos, since, t_us)
        if ok_a:
            self._last_att_fused_us = t_us
            self._att_fail_since_us = None
        elif ok_p:
            # position agrees, attitude does not: the attitude prediction (the gyro) is suspect
            self._imu_suspect_until_us = max(self._imu_suspect_until_us, t_us + IMU_SUSPECT_US)
            if self._fb_enabled and self._fb_mode != 1:
                self._fallback_engage(t_us, qm)       # the fallback flies, the attitude reset to the pose
            elif self._att_fail_since_us is None:
                self._att_fail_since_us = t_us
            elif t_us - self._att_fail_since_us >= ATTITUDE_RESET_US:
                self._reset_attitude(qm)
                self._last_att_fused_us = t_us
                self._att_fail_since_us = None
        # the sensor's health is its position test (an attitude-only disagreement blames the gyro)
        self._outcome("mocap", t_us, ok_p, ratio_p, trusted)

    def _fuse_gps(self, t_us: int, value) -> None:
        pos, vel = value
        p = self.params
        h = self.health["gps"]
        R = rotation_f(self._q)
        if not self._aligned["gps"]:
            if not self._aligned["mocap"]:
                if "baro" in self.aiding:
                    # the height stays the barometer's (referenced to the start): only north and east reset
                    pos = (pos[0], pos[1], self._gc_position(R)[2])
                self._reset_position(pos, None, vel)
                self._last_pos_fused_us = t_us
            self._aligned["gps"] = True
            return
        rwc = _rotate(R, *_cross(self._omega_h, self._cog))
        v = self._v
        y_v = (vel[0] - (v[0] - rwc[0]), vel[1] - (v[1] - rwc[1]), vel[2] - (v[2] - rwc[2]))
        r_p = p.gps_pos_noise_m ** 2
        r_v = p.gps_vel_noise_m_s ** 2
        trusted = h.trusted
        if trusted:
            P = self.P
            ok_v, ratio_v = self._fuse3(y_v, P[3:6], P[3:6, 3:6], r_v, p.gps_vel_gate_sd)
            R = rotation_f(self._q)
            g = self._gc_position(R)
            y_p = (pos[0] - g[0], pos[1] - g[1])
            HP, S = self._hp_position(R, slice(0, 2))
            # horizontal position only: the barometer is the height reference (EKF2_HGT_REF = baro, GPS
            # altitude fusion off): a receiver's vertical drift is the largest of its errors
            ok_p, ratio_p = self._fuse2(y_p, HP, S, r_p, p.gps_pos_gate_sd)
        else:
            g = self._gc_position(R)
            y_p = (pos[0] - g[0], pos[1] - g[1])
            ratio_v = self._ratio(y_v, self.P[3:6, 3:6], r_v, p.gps_vel_gate_sd)
            ratio_p = self._ratio(y_p, self._hp_position(R, slice(0, 2))[1], r_p, p.gps_pos_gate_sd)
            ok_p = ok_v = False
        if ok_p:
            self._last_pos_fused_us = t_us
        if ok_p and not self._aligned["mocap"]:
            self._last_att_fused_us = t_us      # GPS velocity observes the tilt
        self._outcome("gps", t_us, ok_p and ok_v, max(ratio_p, ratio_v), trusted)

    def _fuse_baro(self, t_us: int, alt: float) -> None:
        p = self.params
        h = self.health["baro"]
        R = rotation_f(self._q)
        height = -self._gc_position(R)[2]
        if self._baro_offset_m is None:
            self._baro_offset_m = alt - height
            return
        y = alt - self._baro_offset_m - height
        # height = −(GC down): H = −[0, 0, 1, 0, 0, 0, (R[c]×)₂, 0 …]; hp = H P and s = H P Hᵀ of the GC's
        # down (the sign is exact: it is carried by the innovation's gain below, see :meth:`_fuse_scalar`)
        P = self.P
        c0, c1, c2 = self._cog
        if c0 or c1 or c2:
            H = self._H
            H[2, 6:9] = (R[7] * c2 - R[8] * c1, R[8] * c0 - R[6] * c2, R[6] * c1 - R[7] * c0)
            H = H[2:3]
            hp = np.dot(H, P)
            s = float(np.dot(hp, H.T)[0, 0])
        else:
            hp = P[2:3]
            s = float(hp[0, 2])
        r = p.baro_noise_m ** 2
        trusted = h.trusted
        ref_recent = (self._last_height_ref_us is not None and t_us - self._last_height_ref_us < 500_000)
        if trusted:
            ok, ratio = self._fuse_scalar(y, hp, s, r, p.baro_gate_sd, True)
        else:
            ok, ratio = False, _ratio_of((y,), (s + r,), p.baro_gate_sd)
        if ref_recent and ratio <= 1.0:
            # learn the offset against the other height source (EKF2's height bias estimator, first order)
            self._baro_offset_m += y * min(1.0, self.nominal_dt_s / p.baro_offset_tau_s)
        self._outcome("baro", t_us, ok, ratio, trusted)

    def _fuse_scalar(self, y: float, hp: np.ndarray, s: float, r_var: float, gate_sd: float,
                     negated: bool) -> tuple[bool, float]:
        """A 1-axis update behind its gate: ``hp`` = h P (1x15; −h P when ``negated``: the measurement
        is the negative of the states ``hp`` was formed from), ``s`` = h P hᵀ without the noise.

        The same floats as :meth:`_fuse`'s general path (K = h P / S, δx = K y, P −= Kᵀ h P, each entry
        one product) without its lists and 2x15 product: P −= (hp / S) ⊗ hp is sign-free, and the
        sign moves to δx (an exact negation)."""
        S = s + r_var
        if not S > 0.0:
            return False, math.inf                          # no variance left: nothing can pass
        t = y * y / S
        ratio = t / (gate_sd * gate_sd) if t >= 0.0 else math.nan
        if not ratio <= 1.0:
            return False, ratio
        k = 1.0 / S
        ky = k * y
        self._nis_acc += y * ky
        self._nis_dof += 1
        self._inject((hp[0] * (-ky if negated else ky)).tolist())
        P = self.P
        tmp = self._tmp2
        np.multiply((hp * k).T, hp, out=tmp)
        np.subtract(P, tmp, out=P)
        self._unsymmetric = True
        self.stats["fusions"] += 1
        return True, ratio

    def _fuse_mag(self, t_us: int, m: tuple) -> None:
        p = self.params
        h = self.health["mag"]
        if self._earth_field[0] is not p:
            self._earth_field = (p, tuple(float(x) for x in p.earth_field_ned_gauss))
        B = self._earth_field[1]
        if not self._aligned["mag"]:
            self._aligned["mag"] = True
            if not self._aligned["mocap"]:
                self._reset_yaw_from_mag(m, B)
                return
        R = rotation_f(self._q)
        pred = _rotate_t(R, *B)
        y = (m[0] - pred[0], m[1] - pred[1], m[2] - pred[2])
        x0, x1, x2 = pred
        M = self._M
        M[...] = ((0.0, -x2, x1), (x2, 0.0, -x0), (-x1, x0, 0.0))   # H = [0, 0, [R^T B]x, 0, 0]
        HP = np.dot(M, self.P[6:9])
        S = np.dot(HP[:, 6:9], M.T)
        r = p.mag_noise_gauss ** 2
        trusted = h.trusted
        if trusted:
            ok, ratio = self._fuse3(y, HP, S, r, p.mag_gate_sd)
        else:
            ok, ratio = False, self._ratio(y, S, r, p.mag_gate_sd)
        if ok and not self._aligned["mocap"]:
            self._last_att_fused_us = t_us
        self._outcome("mag", t_us, ok, ratio, trusted)

    # -- resets and the gyro check -------------------------------------------------------
    def _reset_position(self, pos_gc, q, vel=None) -> None:
        """Reset to an aiding source's first sample (EKF2 resets when it starts a source)."""
        p = self.params
        if q is not None:
            self.q = q
            self.P[6:9, :] = 0.0
            self.P[:, 6:9] = 0.0
            self.P[6:9, 6:9] = _I3 * max(p.ev_att_noise_rad, 1e-3) ** 2
        rc = _rotate(rotation_f(self._q), *self._cog)
        self._p = (pos_gc[0] + rc[0], pos_gc[1] + rc[1], pos_gc[2] + rc[2])
        self.P[0:3, :] = 0.0
        self.P[:, 0:3] = 0.0
        self.P[0:3, 0:3] = _I3 * (p.ev_pos_noise_m if q is not None else p.gps_pos_noise_m) ** 2
        if vel is not None:
            self.v = vel
            self.P[3:6, :] = 0.0
            self.P[:, 3:6] = 0.0
            self.P[3:6, 3:6] = _I3 * p.gps_vel_noise_m_s ** 2
        self._resync_output()

    def _reset_to_mocap_position(self, pos, since: tuple, t_us: int) -> None:
        """Position reset to the pose, velocity to the poses' mean velocity since the first rejected one."""
        p = self.params
        t0, p0 = since
        dt = max((t_us - t0) * 1e-6, self.nominal_dt_s)
        rc = _rotate(rotation_f(self._q), *self._cog)
        self._p = (pos[0] + rc[0], pos[1] + rc[1], pos[2] + rc[2])
        self._v = ((pos[0] - p0[0]) / dt, (pos[1] - p0[1]) / dt, (pos[2] - p0[2]) / dt)
        P = self.P
        P[0:6, :] = 0.0
        P[:, 0:6] = 0.0
        P[0:3, 0:3] = _I3 * p.ev_pos_noise_m ** 2
        P[3:6, 3:6] = _I3 * (2.0 * p.ev_pos_noise_m / dt) ** 2
        self._pos_fail_since = None
        self._last_pos_fused_us = t_us
        self.stats["position_resets"] += 1
        self._resync_output()

    def _reset_attitude(self, q) -> None:
        """The attitude reset to the motion capture's (its angle covariance to the sensor's)."""
        self.q = q
        self.P[6:9, :] = 0.0
        self.P[:, 6:9] = 0.0
        self.P[6:9, 6:9] = _I3 * self.params.ev_att_noise_rad ** 2
        self.stats["attitude_resets"] += 1
        self._resync_output()

    def _reset_yaw_from_mag(self, m, B) -> None:
        mw = _rotate(rotation_f(self._q), *m)
        dyaw = math.atan2(B[1], B[0]) - math.atan2(mw[1], mw[0])
        self._q = multiply_f(tuple(yaw_quaternion(dyaw).tolist()), self._q)
        self.P[8, :] = 0.0
        self.P[:, 8] = 0.0
        self.P[8, 8] = (self.params.mag_noise_gauss / max(1e-3, math.hypot(B[0], B[1]))) ** 2
        self._resync_output()

    def _resync_output(self) -> None:
        """After a reset the output predictor restarts from the filter's state."""
        self.out_q, self.out_v, self.out_p = self._q, self._v, self._p
        self._out_buffer.clear()
        self._out_cv = self._out_cp = _ZERO3
        self._vel_err_integ = _ZERO3
        self._pos_err_integ = _ZERO3
        self._dang_corr = _ZERO3
        # re-integrate the samples between the horizon and the present
        pending = list(self._imu_buffer)
        for s in pending:
            self._output_step(s)

    def _gyro_check(self, t_us: int, qm) -> None:
        """Over each window, the gyro's rotation against the motion capture's (body frame)."""
        p = self.params
        gw = self._gyro_window
        if gw is None:
            self._gyro_window = [_UNIT_Q, t_us, qm, 0]
            return
        if t_us - gw[1] < int(p.imu_check_window_s * 1e6):
            return
        if self._fb_mode == 1:
            # the window integrated the fallback's rates, not the gyro: the fallback's own comparison
            # (_fallback_gyro) judges the gyro meanwhile
            self._gyro_window = [_UNIT_Q, t_us, qm, 0]
            return
        d_ref = log_quaternion_f(multiply_f(conjugate_f(gw[2]), qm))
        d_gyro = log_quaternion_f(gw[0])
        n = max(gw[3], 1)
        dt_w = (t_us - gw[1]) * 1e-6
        var = (2.0 * p.ev_att_noise_rad ** 2 + n * (p.gyro_noise_rad_s * self.nominal_dt_s) ** 2
               + (math.sqrt(_max_nan(self.P.item(9, 9), self.P.item(10, 10), self.P.item(11, 11))) * dt_w) ** 2)
        ratio = max((a - b) * (a - b) for a, b in zip(d_gyro, d_ref)) / (p.imu_check_gate_sd ** 2 * var)
        h = self.health["gyro"]
        h.test_ratio = ratio
        if ratio > 1.0:
            h.rejected += 1
            self._imu_suspect_until_us = max(self._imu_suspect_until_us, t_us + IMU_SUSPECT_US)
        self._event("gyro", h.record(t_us, ratio <= 1.0, "disagrees with the motion-capture attitude"), t_us)
        if ratio > 1.0 and self._fb_enabled:
            self._fallback_engage(t_us)
        self._gyro_window = [_UNIT_Q, t_us, qm, 0]

    # ------------------------------------------------------------ the gyro's fallback --
    @property
    def gyro_fallback_active(self) -> bool:
        """Whether the attitude is propagated with the motion capture's rates instead of the gyro."""
        return self._fb_mode == 1

    def _fallback_engage(self, t_us: int, qm=None) -> None:
        """The gyro is suspect (refused, failed its window check, or the motion-capture attitude
        rejected while its position passed): the fallback flies, warm-started on the kept poses."""
        if not self._aligned["mocap"] or len(self._pose_hist) < 2:
            return
        self._fb_last_fail_us = t_us
        mode = self._fb_mode
        if mode == 1:
            return
        if mode == 2:
            self._fb_strikes += 1
            if self._fb_strikes >= GYRO_FALLBACK_STRIKES and self.health["gyro"].trusted:
                h = self.health["gyro"]
                h.share = 1.0                       # twice unstable: no second second of evidence needed
                self._event("gyro", h.record(t_us, False, "disagrees with the motion-capture rates"), t_us)
        else:
            self._fb_strikes = 1
            self._fb = self._fallback_filter()
        self._fb_mode = 1
        self.stats["gyro_fallback_engaged"] += 1
        if qm is not None:
            self._reset_attitude(qm)
            self._last_att_fused_us = t_us
            self._att_fail_since_us = None

    def _fallback_filter(self) -> MocapRateFilter:
        """A :class:`MocapRateFilter` replayed over the kept poses and thrusts."""
        p = self.params
        poses = list(self._pose_hist)
        period_us = max(1, (poses[-1][0] - poses[0][0]) // (len(poses) - 1))
        fb = MocapRateFilter(period_us * 1e-6, p.ev_att_noise_rad, p.gyro_fallback_accel_noise_rad_s2)
        self._fb_period_us = period_us
        fb.reset(*poses[0])
        for t_valid, q in poses[1:]:
            fb.update(t_valid, q, self._fallback_interval_alpha(t_valid, fb.omega))
        return fb

    def _fallback_alpha(self, t_us: int, omega: tuple) -> tuple:
        """The torque model's angular acceleration from the thrusts measured at the tick nearest
        before ``t_us`` (0 without them)."""
        tol = int(0.5e6 * self.nominal_dt_s)
        for t, thrust, theta in reversed(self._act_hist):
            if t <= t_us + tol:
                if thrust is None:
                    break
                return self._fb_torque.alpha(thrust, theta, omega)
        return _ZERO3

    def _fallback_pose(self, t_valid: int, q) -> None:
        fb = self._fb
        fb.update(t_valid, q, self._fallback_interval_alpha(t_valid, fb.omega))

    def _fallback_interval_alpha(self, t_valid: int, omega: tuple) -> tuple:
        """The mean angular acceleration over the pose interval ending at ``t_valid``: the torque model
        at both ends (the motors' lag moves the thrust inside it)."""
        a = self._fallback_alpha(t_valid - self._fb_period_us, omega)
        b = self._fallback_alpha(t_valid, omega)
        return (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2]))

    def _fallback_gyro(self, t_us: int, checked, gyro: tuple, theta: tuple, thrust) -> tuple:
        """This sample's rate while the fallback runs (engaged or on probation): the gyro compared
        with it, the state changes, and what the filter predicts with (the fallback's + b_g, so that
        the prediction's ω − b_g is the fallback's) or the gyro on probation."""
        fb = self._fb
        h = self.health["gyro"]
        a = _ZERO3 if thrust is None else self._fb_torque.alpha(thrust, theta, fb.omega)
        t_mid = t_us - int(0.5e6 * self.nominal_dt_s)          # the sample's mean rate is the mid-interval's
        w = fb.rate_at(t_mid, a)
        bg = self._bg
        if checked is not None:
            thr = self.params.imu_check_gate_sd * math.hypot(fb.rate_sd_at(t_mid), self.params.gyro_noise_rad_s)
            e = max(abs(checked[0] - bg[0] - w[0]), abs(checked[1] - bg[1] - w[1]), abs(checked[2] - bg[2] - w[2]))
            if e > thr:
                h.rejected += 1
                h.test_ratio = (e / thr) ** 2
                self._event("gyro", h.record(t_us, False, "disagrees with the motion-capture rates"), t_us)
                self._fallback_engage(t_us)
            elif w[0] * w[0] + w[1] * w[1] + w[2] * w[2] > 4.0 * thr * thr:
                # a pass only counts where the test could fail: at rates well beyond its threshold (in a
                # calm hover a gyro turned about z reads what a good one reads)
                self._event("gyro", h.record(t_us, True), t_us)
        mode = self._fb_mode
        if mode == 1 and h.trusted and t_us - self._fb_last_fail_us >= IMU_SUSPECT_US:
            self._fb_mode = mode = 2
            self._fb_probation_until_us = t_us + GYRO_PROBATION_US
        elif mode == 2 and t_us >= self._fb_probation_until_us:
            self._fb_mode = mode = 0
            self._fb = None
            self._fb_strikes = 0
            g = self.params.gyro_bias_init_rad_s ** 2     # the bias, frozen meanwhile, is learnt again
            self.P[9, 9] = self.P[10, 10] = self.P[11, 11] = g
        if mode == 1:
            self.stats["gyro_fallback_ticks"] += 1
            return (w[0] + bg[0], w[1] + bg[1], w[2] + bg[2])
        return gyro

    def _fallback_covariance(self, dt: float) -> None:
        """While the fallback flies: the gyro bias frozen (not observable without the gyro) and the
        attitude's prediction noise the fallback's rate error."""
        P = self.P
        P[9:12, :] = 0.0
        P[:, 9:12] = 0.0
        fb = self._fb
        extra = (fb.rate_sd_rad_s * dt) ** 2
        P[6, 6] += extra
        P[7, 7] += extra
        P[8, 8] += extra

    # ---------------------------------------------------------------- output predictor --
    def _output_step(self, sample: tuple) -> None:
        t_us, dt, gyro, f_cog, cog = sample[:5]
        bg, ba, dc = self._bg, self._ba, self._dang_corr
        w = (gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2])
        q = rotated_by_f(self.out_q, w[0] * dt + dc[0], w[1] * dt + dc[1], w[2] * dt + dc[2])
        self.out_q = q
        acc = _rotate(rotation_f(q), f_cog[0] - ba[0], f_cog[1] - ba[1], f_cog[2] - ba[2])
        v0, v1, v2 = self.out_v
        n0, n1, n2 = v0 + acc[0] * dt, v1 + acc[1] * dt, v2 + (acc[2] + _G) * dt
        self.out_v = (n0, n1, n2)
        p = self.out_p
        self.out_p = (p[0] + 0.5 * (v0 + n0) * dt, p[1] + 0.5 * (v1 + n1) * dt, p[2] + 0.5 * (v2 + n2) * dt)
        self.omega_now = w
        self._out_buffer.append((t_us, q, self.out_v, self.out_p, self._out_cv, self._out_cp))

    def _correct_output(self, t_us: int) -> None:
        """EKF2's correction of the output states towards the delayed filter at ``t_us``."""
        buf = self._out_buffer
        while buf and buf[0][0] < t_us:
            buf.pop(0)
        if not buf or buf[0][0] != t_us:
            return
        _, q_o, v_o, p_o, cv, cp = buf.pop(0)
        Cv, Cp = self._out_cv, self._out_cp
        if Cv is not cv:
            v_o = (v_o[0] + (Cv[0] - cv[0]), v_o[1] + (Cv[1] - cv[1]), v_o[2] + (Cv[2] - cv[2]))
        if Cp is not cp:
            p_o = (p_o[0] + (Cp[0] - cp[0]), p_o[1] + (Cp[1] - cp[1]), p_o[2] + (Cp[2] - cp[2]))
        p = self.params
        gains = self._out_gains
        dt = self.nominal_dt_s
        if gains[0] is not p or gains[1] != self.delay_us or gains[2] != dt:     # kept while these hold
            vel_gain = dt / max(p.tau_vel_s, dt)
            pos_gain = dt / max(p.tau_pos_s, dt)
            gains = self._out_gains = (p, self.delay_us, dt, 0.5 * dt / max(self.delay_us * 1e-6, dt),
                                       vel_gain, vel_gain * vel_gain * 0.1, pos_gain, pos_gain * pos_gain * 0.1)
        _, _, _, k, vel_gain, vg, pos_gain, pg = gains
        q_err = multiply_f(conjugate_f(self._q), q_o)
        scalar = -2.0 if q_err[0] >= 0.0 else 2.0
        self._dang_corr = (scalar * q_err[1] * k, scalar * q_err[2] * k, scalar * q_err[3] * k)
        (v0, v1, v2), (p0, p1, p2) = self._v, self._p
        ve0, ve1, ve2 = v0 - v_o[0], v1 - v_o[1], v2 - v_o[2]
        pe0, pe1, pe2 = p0 - p_o[0], p1 - p_o[1], p2 - p_o[2]
        vi0, vi1, vi2 = self._vel_err_integ
        pi0, pi1, pi2 = self._pos_err_integ
        vi0, vi1, vi2 = vi0 + ve0, vi1 + ve1, vi2 + ve2
        pi0, pi1, pi2 = pi0 + pe0, pi1 + pe1, pi2 + pe2
        self._vel_err_integ = (vi0, vi1, vi2)
        self._pos_err_integ = (pi0, pi1, pi2)
        c0, c1, c2 = ve0 * vel_gain + vi0 * vg, ve1 * vel_gain + vi1 * vg, ve2 * vel_gain + vi2 * vg
        e0, e1, e2 = pe0 * pos_gain + pi0 * pg, pe1 * pos_gain + pi1 * pg, pe2 * pos_gain + pi2 * pg
        self._out_cv = (Cv[0] + c0, Cv[1] + c1, Cv[2] + c2)     # the whole buffer corrected at once
        self._out_cp = (Cp[0] + e0, Cp[1] + e1, Cp[2] + e2)
        x = self.out_v
        self.out_v = (x[0] + c0, x[1] + c1, x[2] + c2)
        x = self.out_p
        self.out_p = (x[0] + e0, x[1] + e1, x[2] + e2)

    # ------------------------------------------------------------------- helpers --
    def _imu_refuse(self, sensor: str, t_us: int, reason: str) -> None:
        """An IMU sample refused: counted, and the IMU suspect for a while."""
        self._imu_suspect_until_us = max(self._imu_suspect_until_us, t_us + IMU_SUSPECT_US)
        h = self.health[sensor]
        if sensor == "gyro":
            self._gyro_refused_run += 1
            if self._gyro_refused_run >= GYRO_REFUSALS_DISTRUST and h.trusted:
                h.share = 1.0                      # broken, not glitching: no second of evidence needed
        self._event(sensor, h.refuse(t_us, reason), t_us)
        if sensor == "gyro" and self._fb_enabled:
            self._fallback_engage(t_us)

    def imu_suspect(self, t_us: int | None = None) -> bool:
        """Whether the IMU has been refused / failed a check lately or is distrusted."""
        t = self.out_time_us if t_us is None else t_us
        return (t is not None and t < self._imu_suspect_until_us) or not (
            (self.health["gyro"].trusted or self._fb_mode == 1) and self.health["accel"].trusted)

    def _refuse(self, sensor: str, time_us: int, reason: str) -> bool:
        self._event(sensor, self.health[sensor].refuse(int(time_us), reason), int(time_us))
        return False

    def _event(self, sensor: str, change: str | None, t_us: int) -> None:
        if change is not None and self.on_event is not None:
            self.on_event(sensor, change, t_us, self.health[sensor].reason)


__all__ = ["ACCEL_MODEL_TOLERANCE_M_S2", "EkfStatus", "ErrorStateEkf", "GYRO_MAX_STEP_RAD_S", "HEALTH_SENSORS"]
