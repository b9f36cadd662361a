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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.messages import GPS_FIX_3D, ImuSample, SensorFrame, StateEstimate
from firmware_model.estimation.lever_arm import CogLeverArm
from firmware_model.estimation.params import SENSORS, EkfParams
from firmware_model.estimation.quaternion import (conjugate, cross, exp_rotvec, log_quaternion, multiply, rotation,
                                                  skew, yaw_quaternion)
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
#: Summed motor thrust above which the vehicle is taken as airborne for the accel model check, N.
_AIRBORNE_THRUST_N = 2.0
_G = np.array((0.0, 0.0, GRAVITY_M_S2))
_I3 = np.eye(3)


def _inv_sym(S: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive 1x1, 2x2 or 3x3 matrix in closed form (numpy's general solver
    costs several times this on 3x3)."""
    if S.shape[0] == 1:
        return np.array(((1.0 / float(S[0, 0]),),))
    if S.shape[0] == 2:
        a, b, d = float(S[0, 0]), float(S[0, 1]), float(S[1, 1])
        det = a * d - b * b
        if not det > 0.0:
            return np.linalg.inv(S)
        return np.array(((d / det, -b / det), (-b / det, a / det)))
    a, b, c = float(S[0, 0]), float(S[0, 1]), float(S[0, 2])
    e, f, i = float(S[1, 1]), float(S[1, 2]), float(S[2, 2])
    A, B, C = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * A + b * B + c * C
    if not det > 0.0:
        return np.linalg.inv(S)
    k = 1.0 / det
    E, F, I = a * i - c * c, b * c - a * f, a * e - b * b
    return np.array(((A * k, B * k, C * k), (B * k, E * k, F * k), (C * k, F * k, I * k)))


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
        # nominal state at the delayed horizon
        self.p = np.asarray(initial_position_ned_m, dtype=float).copy()
        self.v = np.zeros(3)
        self.q = yaw_quaternion(initial_yaw_rad)
        self.bg = np.zeros(3)
        self.ba = np.zeros(3)
        self.P = np.diag(np.r_[np.full(3, 1.0), np.full(3, 0.5), np.full(2, p.angle_err_init_rad), [math.pi],
                               np.full(3, p.gyro_bias_init_rad_s), np.full(3, p.accel_bias_init_m_s2)] ** 2)
        self._F = np.eye(15)
        self._tmp = np.empty((15, 15))
        self._qd = np.empty(15)
        self.time_us: int | None = None           # the horizon's time (last predicted IMU sample)
        self._cog = np.zeros(3)                    # c(θ) at the horizon
        self._omega_h = np.zeros(3)                # corrected body rate at the horizon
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
        self.out_q = self.q.copy()
        self.out_v = np.zeros(3)
        self.out_p = self.p.copy()
        self._out_buffer: list[list] = []           # [t_us, q, v, p] per IMU sample not yet at the horizon
        self._dang_corr = np.zeros(3)
        self._vel_err_integ = np.zeros(3)
        self._pos_err_integ = np.zeros(3)
        self.omega_now = np.zeros(3)
        self.cog_now = np.zeros(3)
        # IMU inputs and checks
        self._last_gyro: np.ndarray | None = None
        self._last_accel: np.ndarray | None = None
        self._prev_accel_raw: np.ndarray | None = None
        self._prev_gyro_raw: np.ndarray | None = None
        self._imu_suspect_until_us = -1
        self._att_fail_since_us: int | None = None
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
                      "attitude_resets": 0}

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
            s = float(np.sum(motor_thrust_n))
            thrust_sum = s if math.isfinite(s) else None
        accel = self._checked_accel(t_us, imu.accel_frd_m_s2, thrust_sum)
        if gyro is None or accel is None:
            self.stats["imu_held"] += 1
        gyro = self._last_gyro if gyro is None else gyro
        accel = self._last_accel if accel is None else accel
        if gyro is None:
            gyro = np.zeros(3)
        if accel is None:
            accel = np.array((0.0, 0.0, -GRAVITY_M_S2))
        theta = np.asarray(arm_angles_rad, dtype=float)
        if not np.all(np.isfinite(theta)):
            theta = self.lever._theta if self.lever._theta is not None else np.zeros(4)
        self.lever.update(theta, gyro, dt)
        f_cog = self.lever.correct(accel, gyro)
        cog = self.lever.cog_m.copy()
        sample = (t_us, dt, gyro, f_cog, cog, self.lever.moving)
        self.out_time_us = t_us
        self.cog_now = cog
        if self.time_us is None and not self._imu_buffer:
            self._cog = cog
        if self.delay_us == 0:
            if self.time_us is None:
                self._start(sample)
            else:
                self._ekf_predict(sample)
            self._fuse_due()
            self.out_q, self.out_v, self.out_p = self.q, self.v, self.p
            self.omega_now = gyro - self.bg
            return
        self._imu_buffer.append(sample)
        self._output_step(sample)
        while self._imu_buffer and self._imu_buffer[0][0] <= t_us - self.delay_us:
            s = self._imu_buffer.pop(0)
            if self.time_us is None:
                self._start(s)
            else:
                self._ekf_predict(s)
            self._fuse_due()
            self._correct_output(s[0])

    def update_mocap(self, time_us: int, position_ned_m, quaternion_wxyz) -> bool:
        """A motion-capture sample (GC position, NED m; attitude FRD → NED) received at ``time_us``.

        Returns False if refused (NaN, not a unit quaternion, absurd position).
        """
        pos = np.asarray(position_ned_m, dtype=float)
        q = np.asarray(quaternion_wxyz, dtype=float)
        if not (pos.shape == (3,) and q.shape == (4,) and np.all(np.isfinite(pos)) and np.all(np.isfinite(q))):
            return self._refuse("mocap", time_us, "not a number")
        if np.max(np.abs(pos)) > 1e4 or abs(float(q @ q) - 1.0) > 0.01:
            return self._refuse("mocap", time_us, "out of range")
        return self._enqueue("mocap", time_us, (pos.copy(), q / math.sqrt(float(q @ q))))

    def update_gps(self, time_us: int, position_ned_m, velocity_ned_m_s) -> bool:
        """A GNSS fix (GC position and velocity in the local NED frame) received at ``time_us``."""
        pos = np.asarray(position_ned_m, dtype=float)
        vel = np.asarray(velocity_ned_m_s, dtype=float)
        if not (pos.shape == (3,) and vel.shape == (3,) and np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            return self._refuse("gps", time_us, "not a number")
        if np.max(np.abs(pos)) > 1e5 or np.max(np.abs(vel)) > 100.0:
            return self._refuse("gps", time_us, "out of range")
        return self._enqueue("gps", time_us, (pos.copy(), vel.copy()))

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
        m = np.asarray(field_frd_gauss, dtype=float)
        if not (m.shape == (3,) and np.all(np.isfinite(m))):
            return self._refuse("mag", time_us, "not a number")
        n = math.sqrt(float(m @ m))
        if not 0.05 <= n <= 2.0:
            return self._refuse("mag", time_us, "out of range")
        return self._enqueue("mag", time_us, m.copy())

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

    def estimate(self) -> StateEstimate:
        """The present estimate of the geometric centre, as the controller reads it."""
        q = self.out_q
        R = rotation(q)
        c = self.cog_now
        w = self.omega_now
        p_gc = self.out_p - R @ c
        v_gc = self.out_v - R @ cross(w, c)
        return StateEstimate(time_us=int(self.out_time_us or 0), position_ned_m=p_gc, velocity_ned_m_s=v_gc,
                             quaternion_wxyz=np.array(q), angular_velocity_frd_rad_s=np.array(w))

    def status(self) -> EkfStatus:
        """Validity flags, test ratios and covariance figures."""
        t = self.time_us or 0
        timeout = int(round(max(self.params.fault_time_s, 0.5) * 1e6))
        pos_ok = self._last_pos_fused_us is not None and t - self._last_pos_fused_us <= timeout
        att_ok = (self.health["gyro"].trusted and (self._last_att_fused_us is not None
                                                  and t - self._last_att_fused_us <= 10 * timeout))
        d = np.diag(self.P)
        return EkfStatus(attitude_valid=bool(att_ok), velocity_valid=bool(pos_ok and att_ok),
                         position_valid=bool(pos_ok and att_ok),
                         test_ratios={s: h.test_ratio for s, h in self.health.items()},
                         trusted={s: h.trusted for s, h in self.health.items()},
                         position_sd_m=float(math.sqrt(max(d[0:3]))), velocity_sd_m_s=float(math.sqrt(max(d[3:6]))),
                         attitude_sd_rad=float(math.sqrt(max(d[6:9]))))

    def can_hold_estimate(self) -> bool:
        """Whether what is still trusted can hold a position estimate (else: the failsafe)."""
        s = self.status()
        return s.position_valid and s.attitude_valid

    def rejections(self) -> dict:
        """Per sensor: samples refused (NaN / out of range) plus rejected at the gate."""
        return {s: h.refused + h.rejected for s, h in self.health.items()}

    # ---------------------------------------------------------------- IMU checks --
    def _checked_gyro(self, t_us: int, g) -> np.ndarray | None:
        g = np.asarray(g, dtype=float)
        h = self.health["gyro"]
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            self._imu_refuse("gyro", t_us, "not a number")
            return None
        if float(g @ g) > self.params.gyro_max_rad_s ** 2:
            self._imu_refuse("gyro", t_us, "out of range")
            return None
        prev = self._prev_gyro_raw
        self._prev_gyro_raw = g              # a sensor that jumps once and stays is refused once
        if prev is not None and np.max(np.abs(g - prev)) > GYRO_MAX_STEP_RAD_S:
            self._imu_refuse("gyro", t_us, "jumps faster than the vehicle can rotate")
            return None
        # (a passing sample is not recorded: the gyro's trust rests on its refusals and on the
        # window check against the motion capture, which per-sample passes would outvote)
        self._last_gyro = g
        # a distrusted gyro is still integrated (nothing replaces it; the status says the attitude is
        # not valid) so that the window check can see it agree again
        return g

    def _checked_accel(self, t_us: int, a, thrust_sum_n: float | None) -> np.ndarray | None:
        a = np.asarray(a, dtype=float)
        h = self.health["accel"]
        model = None
        if thrust_sum_n is not None and thrust_sum_n > _AIRBORNE_THRUST_N:
            model = np.array((0.0, 0.0, -thrust_sum_n / self.mass_kg))
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            self._imu_refuse("accel", t_us, "not a number")
            return model
        if float(a @ a) > self.params.accel_max_m_s2 ** 2:
            self._imu_refuse("accel", t_us, "out of range")
            return model
        if model is not None and np.max(np.abs(a - model)) > ACCEL_MODEL_TOLERANCE_M_S2:
            self._imu_refuse("accel", t_us, "disagrees with the motor thrusts")
            return model
        prev = self._prev_accel_raw
        self._prev_accel_raw = a
        if prev is not None and np.max(np.abs(a - prev)) > ACCEL_MAX_STEP_M_S2:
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
        self._omega_h = sample[2] - self.bg

    def _ekf_predict(self, sample: tuple) -> None:
        t_us, dt, gyro, f_cog, cog, arms_moving = sample
        p = self.params
        w = gyro - self.bg
        a = f_cog - self.ba
        R = rotation(self.q)
        acc = R @ a + _G
        self.p = self.p + self.v * dt + (0.5 * dt * dt) * acc
        self.v = self.v + acc * dt
        dq = exp_rotvec(w * dt)
        q = multiply(self.q, dq)
        self.q = q / math.sqrt(float(q @ q))
        F = self._F
        F[0:3, 3:6] = _I3 * dt
        Ra = R @ skew(a)
        F[3:6, 6:9] = -Ra * dt
        F[3:6, 12:15] = -R * dt
        F[6:9, 6:9] = rotation(dq).T
        F[6:9, 9:12] = -_I3 * dt
        np.dot(F, self.P, out=self._tmp)
        np.dot(self._tmp, F.T, out=self.P)
        qd = self._qd
        qd[0:3] = 0.0
        gain = IMU_SUSPECT_NOISE_GAIN if self.imu_suspect(t_us) else 1.0
        acc_noise = max(p.accel_noise_m_s2, p.accel_noise_arms_moving_m_s2) if arms_moving else p.accel_noise_m_s2
        qd[3:6] = (gain * acc_noise * dt) ** 2
        qd[6:9] = (gain * p.gyro_noise_rad_s * dt) ** 2
        qd[9:12] = (p.gyro_bias_noise_rad_s2 * dt) ** 2
        qd[12:15] = (p.accel_bias_noise_m_s3 * dt) ** 2
        self.P.flat[::16] += qd
        self.time_us = t_us
        self._cog = cog
        self._omega_h = w
        self.stats["predictions"] += 1
        gw = self._gyro_window
        if gw is not None:
            gw[0] = multiply(gw[0], dq)
            gw[3] += 1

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
        half = int(0.5e6 * self.nominal_dt_s)
        for sensor, queue in self._queues.items():
            while queue and queue[0][0] <= self.time_us + half:
                t_valid, value = queue.pop(0)
                getattr(self, "_fuse_" + sensor)(t_valid, value)

    def _fuse(self, y: np.ndarray, HP: np.ndarray, S: np.ndarray, r_var: float,
              gate_sd: float) -> tuple[bool, float]:
        """One vector update behind its gate; ``HP`` = H P, ``S`` = H P Hᵀ (without the noise).

        Returns (fused, test ratio). The callers form H P from the few non-zero blocks of H.
        """
        m = y.size
        S.flat[::m + 1] += r_var                             # S is the caller's copy
        d = S.diagonal()
        ratio = float((y * y / d).max()) / (gate_sd * gate_sd)
        if not ratio <= 1.0:
            return False, ratio
        Sinv = _inv_sym(S)
        Kt = Sinv @ HP                                       # (H P Hᵀ + R)⁻¹ H P = Kᵀ (S symmetric)
        Siy = Sinv @ y
        self._nis_acc += float(y @ Siy)
        self._nis_dof += m
        self._inject(y @ Kt)
        P = self.P
        P -= Kt.T @ HP
        P += P.T
        P *= 0.5
        self.stats["fusions"] += 1
        return True, ratio

    @staticmethod
    def _ratio(y: np.ndarray, S: np.ndarray, r_var: float, gate_sd: float) -> float:
        """The test ratio without fusing (a distrusted sensor is still tested)."""
        return float((y * y / (S.diagonal() + r_var)).max()) / (gate_sd * gate_sd)

    def _hp_position(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H P and H P Hᵀ of a GC position (h = p − R c: H = [I, 0, R[c]×, 0, 0])."""
        P = self.P
        c = self._cog
        if not np.any(c):
            return P[0:3].copy(), P[0:3, 0:3].copy()
        M = R @ skew(c)
        HP = P[0:3] + M @ P[6:9]
        return HP, HP[:, 0:3] + HP[:, 6:9] @ M.T

    def _hp_block(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """H P and H P Hᵀ of a direct 3-state measurement (H = I on states i..i+2)."""
        P = self.P
        return P[i:i + 3].copy(), P[i:i + 3, i:i + 3].copy()

    def _inject(self, dx: np.ndarray) -> None:
        p = self.params
        self.p = self.p + dx[0:3]
        self.v = self.v + dx[3:6]
        q = multiply(self.q, exp_rotvec(dx[6:9]))
        self.q = q / math.sqrt(float(q @ q))
        bg = self.bg + dx[9:12]
        if abs(bg).max() > p.gyro_bias_limit_rad_s:
            bg = np.clip(bg, -p.gyro_bias_limit_rad_s, p.gyro_bias_limit_rad_s)
        ba = self.ba + dx[12:15]
        if abs(ba).max() > p.accel_bias_limit_m_s2:
            ba = np.clip(ba, -p.accel_bias_limit_m_s2, p.accel_bias_limit_m_s2)
        self.bg, self.ba = bg, ba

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
        R = rotation(self.q)
        y_p = pos - (self.p - R @ self._cog)
        y_a = log_quaternion(multiply(conjugate(self.q), qm))
        r_p = p.ev_pos_noise_m ** 2
        r_a = p.ev_att_noise_rad ** 2
        trusted = h.trusted
        HP, S = self._hp_position(R)
        if trusted:
            ok_p, ratio_p = self._fuse(y_p, HP, S, r_p, p.ev_pos_gate_sd)
            if ok_p:
                y_a = log_quaternion(multiply(conjugate(self.q), qm))
            HP, S = self._hp_block(6)
            if ok_p:
                ok_a, ratio_a = self._fuse(y_a, HP, S, r_a, p.ev_att_gate_sd)
            else:
                ok_a, ratio_a = False, self._ratio(y_a, S, r_a, p.ev_att_gate_sd)
        else:
            ratio_p = self._ratio(y_p, S, r_p, p.ev_pos_gate_sd)
            ratio_a = self._ratio(y_a, self.P[6:9, 6:9], r_a, p.ev_att_gate_sd)
            ok_p = ok_a = False
        if ok_p:
            self._last_pos_fused_us = t_us
            self._last_height_ref_us = t_us
        if ok_a:
            self._last_att_fused_us = t_us
            self._att_fail_since_us = None
        elif ok_p:
            # position agrees, attitude does not: the attitude prediction (the gyro) is suspect
            self._imu_suspect_until_us = max(self._imu_suspect_until_us, t_us + IMU_SUSPECT_US)
            if self._att_fail_since_us is None:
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
        R = rotation(self.q)
        if not self._aligned["gps"]:
            if not self._aligned["mocap"]:
                if "baro" in self.aiding:
                    # the height stays the barometer's (referenced to the start): only north and east reset
                    pos = np.array((pos[0], pos[1], float((self.p - rotation(self.q) @ self._cog)[2])))
                self._reset_position(pos, None, vel)
                self._last_pos_fused_us = t_us
            self._aligned["gps"] = True
            return
        y_v = vel - (self.v - R @ cross(self._omega_h, self._cog))
        r_p = p.gps_pos_noise_m ** 2
        r_v = p.gps_vel_noise_m_s ** 2
        trusted = h.trusted
        if trusted:
            HP, S = self._hp_block(3)
            ok_v, ratio_v = self._fuse(y_v, HP, S, r_v, p.gps_vel_gate_sd)
            R = rotation(self.q)
            y_p = pos - (self.p - R @ self._cog)
            HP, S = self._hp_position(R)
            # horizontal position only: the barometer is the height reference (EKF2_HGT_REF = baro, GPS
            # altitude fusion off): a receiver's vertical drift is the largest of its errors
            ok_p, ratio_p = self._fuse(y_p[0:2], HP[0:2], S[0:2, 0:2].copy(), r_p, p.gps_pos_gate_sd)
        else:
            y_p = pos - (self.p - R @ self._cog)
            ratio_v = self._ratio(y_v, self.P[3:6, 3:6], r_v, p.gps_vel_gate_sd)
            ratio_p = self._ratio(y_p[0:2], self._hp_position(R)[1][0:2, 0:2], r_p, p.gps_pos_gate_sd)
            ok_p = ok_v = False
        if ok_p:
            self._last_pos_fused_us = t_us
        if ok_p and not self._aligned["mocap"]:
            self._last_att_fused_us = t_us      # GPS velocity observes the tilt
        self._outcome("gps", t_us, ok_p and ok_v, max(ratio_p, ratio_v), trusted)

    def _fuse_baro(self, t_us: int, alt: float) -> None:
        p = self.params
        h = self.health["baro"]
        R = rotation(self.q)
        height = -(self.p - R @ self._cog)[2]
        if self._baro_offset_m is None:
            self._baro_offset_m = alt - height
            return
        y = np.array((alt - self._baro_offset_m - height,))
        HP3, S3 = self._hp_position(R)
        HP = -HP3[2:3]                              # height = −(GC down)
        S = S3[2:3, 2:3].copy()
        r = p.baro_noise_m ** 2
        trusted = h.trusted
        ref_recent = (self._last_height_ref_us is not None and t_us - self._last_height_ref_us < 500_000)
        if trusted:
            ok, ratio = self._fuse(y, HP, S, r, p.baro_gate_sd)
        else:
            ok, ratio = False, self._ratio(y, S, r, p.baro_gate_sd)
        if ref_recent and ratio <= 1.0:
            # learn the offset against the other height source (EKF2's height bias estimator, first order)
            self._baro_offset_m += float(y[0]) * min(1.0, self.nominal_dt_s / p.baro_offset_tau_s)
        self._outcome("baro", t_us, ok, ratio, trusted)

    def _fuse_mag(self, t_us: int, m: np.ndarray) -> None:
        p = self.params
        h = self.health["mag"]
        B = np.asarray(p.earth_field_ned_gauss, dtype=float)
        if not self._aligned["mag"]:
            self._aligned["mag"] = True
            if not self._aligned["mocap"]:
                self._reset_yaw_from_mag(m, B)
                return
        R = rotation(self.q)
        pred = R.T @ B
        y = m - pred
        M = skew(pred)                              # H = [0, 0, [R^T B]x, 0, 0]
        HP = M @ self.P[6:9]
        S = HP[:, 6:9] @ M.T
        r = p.mag_noise_gauss ** 2
        trusted = h.trusted
        if trusted:
            ok, ratio = self._fuse(y, HP, S, r, p.mag_gate_sd)
        else:
            ok, ratio = False, self._ratio(y, S, r, p.mag_gate_sd)
        if ok and not self._aligned["mocap"]:
            self._last_att_fused_us = t_us
        self._outcome("mag", t_us, ok, ratio, trusted)

    # -- resets and the gyro check -------------------------------------------------------
    def _reset_position(self, pos_gc: np.ndarray, q: np.ndarray | None, vel: np.ndarray | None = None) -> None:
        """Reset to an aiding source's first sample (EKF2 resets when it starts a source)."""
        p = self.params
        if q is not None:
            self.q = q.copy()
            self.P[6:9, :] = 0.0
            self.P[:, 6:9] = 0.0
            self.P[6:9, 6:9] = _I3 * max(p.ev_att_noise_rad, 1e-3) ** 2
        R = rotation(self.q)
        self.p = pos_gc + R @ self._cog
        self.P[0:3, :] = 0.0
        self.P[:, 0:3] = 0.0
        self.P[0:3, 0:3] = _I3 * (p.ev_pos_noise_m if q is not None else p.gps_pos_noise_m) ** 2
        if vel is not None:
            self.v = vel.copy()
            self.P[3:6, :] = 0.0
            self.P[:, 3:6] = 0.0
            self.P[3:6, 3:6] = _I3 * p.gps_vel_noise_m_s ** 2
        self._resync_output()

    def _reset_attitude(self, q: np.ndarray) -> None:
        """The attitude reset to the motion capture's (its angle covariance to the sensor's)."""
        self.q = q.copy()
        self.P[6:9, :] = 0.0
        self.P[:, 6:9] = 0.0
        self.P[6:9, 6:9] = _I3 * self.params.ev_att_noise_rad ** 2
        self.stats["attitude_resets"] += 1
        self._resync_output()

    def _reset_yaw_from_mag(self, m: np.ndarray, B: np.ndarray) -> None:
        R = rotation(self.q)
        mw = R @ m
        dyaw = math.atan2(B[1], B[0]) - math.atan2(mw[1], mw[0])
        self.q = multiply(yaw_quaternion(dyaw), self.q)
        self.P[8, :] = 0.0
        self.P[:, 8] = 0.0
        self.P[8, 8] = (self.params.mag_noise_gauss / max(1e-3, math.hypot(B[0], B[1]))) ** 2
        self._resync_output()

    def _resync_output(self) -> None:
        """After a reset the output predictor restarts from the filter's state."""
        self.out_q, self.out_v, self.out_p = self.q.copy(), self.v.copy(), self.p.copy()
        self._out_buffer.clear()
        self._vel_err_integ[:] = 0.0
        self._pos_err_integ[:] = 0.0
        self._dang_corr[:] = 0.0
        # re-integrate the samples between the horizon and the present
        pending = list(self._imu_buffer)
        for s in pending:
            self._output_step(s)

    def _gyro_check(self, t_us: int, qm: np.ndarray) -> None:
        """Over each window, the gyro's rotation against the motion capture's (body frame)."""
        p = self.params
        gw = self._gyro_window
        if gw is None:
            self._gyro_window = [np.array((1.0, 0.0, 0.0, 0.0)), t_us, qm, 0]
            return
        if t_us - gw[1] < int(p.imu_check_window_s * 1e6):
            return
        d_ref = log_quaternion(multiply(conjugate(gw[2]), qm))
        d_gyro = log_quaternion(gw[0])
        n = max(gw[3], 1)
        dt_w = (t_us - gw[1]) * 1e-6
        var = (2.0 * p.ev_att_noise_rad ** 2 + n * (p.gyro_noise_rad_s * self.nominal_dt_s) ** 2
               + (float(np.sqrt(np.max(np.diag(self.P)[9:12]))) * dt_w) ** 2)
        e = d_gyro - d_ref
        ratio = float(np.max(e * e)) / (p.imu_check_gate_sd ** 2 * var)
        h = self.health["gyro"]
        h.test_ratio = ratio
        if ratio > 1.0:
            h.rejected += 1
            self._imu_suspect_until_us = max(self._imu_suspect_until_us, t_us + IMU_SUSPECT_US)
        self._event("gyro", h.record(t_us, ratio <= 1.0, "disagrees with the motion-capture attitude"), t_us)
        self._gyro_window = [np.array((1.0, 0.0, 0.0, 0.0)), t_us, qm, 0]

    # ---------------------------------------------------------------- output predictor --
    def _output_step(self, sample: tuple) -> None:
        t_us, dt, gyro, f_cog, cog, _ = sample
        w = gyro - self.bg
        dang = w * dt + self._dang_corr
        q = multiply(self.out_q, exp_rotvec(dang))
        self.out_q = q / math.sqrt(float(q @ q))
        acc = rotation(self.out_q) @ (f_cog - self.ba) + _G
        v_old = self.out_v
        self.out_v = v_old + acc * dt
        self.out_p = self.out_p + 0.5 * (v_old + self.out_v) * dt
        self.omega_now = w
        self._out_buffer.append([t_us, self.out_q, self.out_v, self.out_p])

    def _correct_output(self, t_us: int) -> None:
        """EKF2's correction of the output states towards the delayed filter at ``t_us``."""
        buf = self._out_buffer
        while buf and buf[0][0] < t_us:
            buf.pop(0)
        if not buf or buf[0][0] != t_us:
            return
        _, q_o, v_o, p_o = buf.pop(0)
        p = self.params
        dt = self.nominal_dt_s
        q_err = multiply(conjugate(self.q), q_o)
        scalar = -2.0 if q_err[0] >= 0.0 else 2.0
        dang_err = scalar * q_err[1:4]
        delay_s = max(self.delay_us * 1e-6, dt)
        self._dang_corr = dang_err * (0.5 * dt / delay_s)
        vel_gain = dt / max(p.tau_vel_s, dt)
        pos_gain = dt / max(p.tau_pos_s, dt)
        vel_err = self.v - v_o
        pos_err = self.p - p_o
        self._vel_err_integ += vel_err
        self._pos_err_integ += pos_err
        v_corr = vel_err * vel_gain + self._vel_err_integ * (vel_gain * vel_gain * 0.1)
        p_corr = pos_err * pos_gain + self._pos_err_integ * (pos_gain * pos_gain * 0.1)
        for entry in buf:
            entry[2] = entry[2] + v_corr
            entry[3] = entry[3] + p_corr
        self.out_v = self.out_v + v_corr
        self.out_p = self.out_p + p_corr

    # ------------------------------------------------------------------- helpers --
    def _imu_refuse(self, sensor: str, t_us: int, reason: str) -> None:
        """An IMU sample refused: counted, and the IMU suspect for a while."""
        self._imu_suspect_until_us = max(self._imu_suspect_until_us, t_us + IMU_SUSPECT_US)
        self._event(sensor, self.health[sensor].refuse(t_us, reason), t_us)

    def imu_suspect(self, t_us: int | None = None) -> bool:
        """Whether the IMU has been refused / failed a check lately or is distrusted."""
        t = self.out_time_us if t_us is None else t_us
        return (t is not None and t < self._imu_suspect_until_us) or not (
            self.health["gyro"].trusted and self.health["accel"].trusted)

    def _refuse(self, sensor: str, time_us: int, reason: str) -> bool:
        self._event(sensor, self.health[sensor].refuse(int(time_us), reason), int(time_us))
        return False

    def _event(self, sensor: str, change: str | None, t_us: int) -> None:
        if change is not None and self.on_event is not None:
            self.on_event(sensor, change, t_us, self.health[sensor].reason)


__all__ = ["ACCEL_MODEL_TOLERANCE_M_S2", "EkfStatus", "ErrorStateEkf", "GYRO_MAX_STEP_RAD_S", "HEALTH_SENSORS"]
