"""Actuator failure detection from what the controller measures (never from an injected flag).

Two monitors, both fed with the controller's own command and ACTUATOR_OUTPUT_STATUS
(measured motor thrusts and arm angles), as real firmware would be fed by ESC
telemetry and servo feedback:

* **motors** (:class:`MotorFailureDetector`): the thrust each motor should give is what
  the board's mixer (:func:`foldquad_core.mixer.mix`, the one the SITL mixes with) makes
  of the commanded wrench on the measured arm angles — M(θ_measured)⁻¹·wrench when that
  fits the motor range, the mixer's saturation priority (roll/pitch, then thrust, then
  yaw) when not — passed through the nominal motor lag. A motor whose
  measured thrust stays below ``motor_thrust_ratio`` × that expectation, while the
  expectation is above ``motor_min_expected_n``, for ``motor_detect_time_s`` has failed.
  PX4's failure detector (``FD_ACT_EN``) compares ESC current with the commanded
  throttle in the same way. Two things make a healthy motor look failed, and the
  detector allows for both:

  - *a late measurement* (sensor latency: the thrust feedback is older than the command).
    ACTUATOR_OUTPUT_STATUS carries the time its sample was taken; the detector keeps
    the expectation's recent history (``motor_history_s``, one segment per command) and
    compares each sample with the expectation **at the sample's time**
    (:func:`expectation_at`). A sample is judged once.
  - *an interrupted command stream* (a controller stall). Real ESCs stop their motors
    when the signal is lost for their timeout (the SITL's ``esc_timeout_ms``, 100 ms, in
    real time) and follow the next command again; a motor that the ESC stopped is not a
    failed one. When two consecutive commands are more than ``motor_command_gap_s``
    apart (the controller knows when it commanded), the detector forgets its timers,
    re-starts the expectation from the measured thrusts and judges again only samples
    taken ``motor_resume_time_s`` after the stream is back (the motors' spin-up: 4
    motor time constants).
* **attitude** (:class:`AttitudeFailureDetector`, PX4's ``FD_FAIL_R`` / ``FD_FAIL_P``): the
  estimated roll or pitch (ZYX Euler angles of the estimate's attitude, as PX4's
  ``Eulerf(q)``) beyond its limit for ``FD_FAIL_R_TTRI`` / ``FD_FAIL_P_TTRI`` s while armed
  (PX4's hysteresis: the time counts from the first tick beyond the limit, a tick back
  within it starts again). Its action (:func:`attitude_failure_action`) is PX4's: a
  lockdown (disarm) within ``COM_LKDOWN_TKO`` s of arming, else flight termination
  (motors cut, no re-arming), or a warning only when ``CBRK_FLIGHTTERM`` = 121212.
* **arm servos** (:func:`arms_off_target`): after a formation ramp has ended, an arm
  still more than the arrival tolerance from its target after ``servo_detect_time_s``
  does not follow its servo (stuck or slow).

Pure functions carry the arithmetic; the classes hold the timers.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.config import CONFIGS_DIR, load_yaml
from foldquad_core.geometry import GeometryConstants, geometry_snapshot_scalar
from foldquad_core.mixer import mix
from foldquad_core.tunables import read_section, tunable, validate

FAILURE_DETECTOR_FILE = CONFIGS_DIR / "tuning" / "failure_detector.yaml"
#: FD_MOT_ACT values.
MOTOR_ACTION_WARN, MOTOR_ACTION_LAND, MOTOR_ACTION_TERMINATE = 0, 1, 2
#: M(θ)⁻¹ is recomputed when a measured arm angle moved by more than this, rad.
INVERSE_REFRESH_RAD = 1e-3
MOTOR_ACTION_NAMES = {MOTOR_ACTION_WARN: "warning only", MOTOR_ACTION_LAND: "land",
                      MOTOR_ACTION_TERMINATE: "terminate"}
#: CBRK_FLIGHTTERM's key (PX4's CBRK_FLIGHTTERM_KEY): this value disables flight termination.
CBRK_FLIGHTTERM_KEY = 121212
#: What an attitude failure does (:func:`attitude_failure_action`), PX4's three outcomes.
ATTITUDE_ACTION_WARN, ATTITUDE_ACTION_LOCKDOWN, ATTITUDE_ACTION_TERMINATE = "warn", "lockdown", "terminate"
ATTITUDE_ACTION_NAMES = {ATTITUDE_ACTION_WARN: "warning only (CBRK_FLIGHTTERM set)",
                         ATTITUDE_ACTION_LOCKDOWN: "lockdown (disarm, on take-off)",
                         ATTITUDE_ACTION_TERMINATE: "flight termination (motors off)"}


@dataclass(frozen=True)
class FailureDetectorConfig:
    """Settings of the failure detector (``configs/tuning/failure_detector.yaml``)."""

    motor_check_enabled: int = tunable(1, unit="", min=0, max=1, param="FD_ACT_EN",
                                       description="motor failure detection (1 on, 0 off), as PX4")
    motor_action: int = tunable(MOTOR_ACTION_TERMINATE, unit="", min=0, max=2, param="FD_MOT_ACT",
                                description="on a motor failure: 0 warn, 1 land, 2 terminate (disarm)")
    motor_thrust_ratio: float = tunable(0.2, unit="", min=0.0, min_exclusive=True, max=0.9,
                                        description="failed: measured below this x expected thrust")
    motor_min_expected_n: float = tunable(0.5, unit="N", min=0.0, min_exclusive=True, max=10.0,
                                          description="expected thrust below this is not judged")
    motor_detect_time_s: float = tunable(0.1, unit="s", min=0.01, max=5.0, param="FD_MOT_TOUT",
                                         description="motor failure: residual persistence before detection")
    servo_detect_time_s: float = tunable(1.0, unit="s", min=0.05, max=30.0, param="FD_SRV_TOUT",
                                         description="arm off its target this long after a ramp = failed")
    motor_command_gap_s: float = tunable(0.05, unit="s", min=0.005, max=1.0,
                                         description="commands further apart than this: the stream was "
                                                     "interrupted (ESCs may have cut the motors)")
    motor_resume_time_s: float = tunable(0.1, unit="s", min=0.0, max=5.0,
                                         description="after an interruption: samples this much younger "
                                                     "than the resumed stream are judged again")
    motor_history_s: float = tunable(1.0, unit="s", min=0.05, max=10.0,
                                     description="expectation history: older samples are not judged")
    fail_roll_deg: int = tunable(60, unit="deg", min=0, max=180, param="FD_FAIL_R",
                                 description="attitude failure: largest roll angle (0 = check off), as PX4")
    fail_pitch_deg: int = tunable(60, unit="deg", min=0, max=180, param="FD_FAIL_P",
                                  description="attitude failure: largest pitch angle (0 = check off), as PX4")
    fail_roll_trigger_s: float = tunable(0.3, unit="s", min=0.02, max=5.0, param="FD_FAIL_R_TTRI",
                                         description="attitude failure: time roll has to exceed FD_FAIL_R")
    fail_pitch_trigger_s: float = tunable(0.3, unit="s", min=0.02, max=5.0, param="FD_FAIL_P_TTRI",
                                          description="attitude failure: time pitch has to exceed FD_FAIL_P")
    lockdown_takeoff_s: float = tunable(3.0, unit="s", min=0.0, max=5.0, param="COM_LKDOWN_TKO",
                                        description="an attitude failure this soon after arming: lockdown "
                                                    "(disarm) instead of flight termination")
    cbrk_flightterm: int = tunable(0, unit="", min=0, max=CBRK_FLIGHTTERM_KEY, param="CBRK_FLIGHTTERM",
                                   description="circuit breaker: 121212 = no flight termination on an attitude "
                                               "failure after take-off (warning only); 0 = terminate")

    def __post_init__(self) -> None:
        validate(self)


def load_failure_detector_config(path: str | Path = FAILURE_DETECTOR_FILE) -> FailureDetectorConfig:
    """Read the ``failure_detector`` section (ConfigError names file, key and value)."""
    return FailureDetectorConfig(**read_section(FailureDetectorConfig, load_yaml(path).section("failure_detector")))


def allocation_inverse(arm_angles_rad: Sequence[float], geometry: GeometryConstants) -> np.ndarray:
    """M(θ)⁻¹, shape (4, 4): wrench [T, τx, τy, τz] → motor thrusts (pure)."""
    return np.linalg.inv(allocation(arm_angles_rad, geometry))


def allocation(arm_angles_rad: Sequence[float], geometry: GeometryConstants) -> np.ndarray:
    """M(θ), shape (4, 4): motor thrusts → wrench [T, τx, τy, τz] (pure)."""
    return np.array(geometry_snapshot_scalar([float(a) for a in arm_angles_rad], geometry)[1]).reshape(4, 4)


def expected_motor_thrusts_n(thrust_n: float, torque_nm: Sequence[float], allocation_inv: np.ndarray,
                             thrust_min_n: float, thrust_max_n: float) -> np.ndarray:
    """Per-motor thrust the commanded wrench asks for, N, shape (4,) (pure).

    f = M(θ)⁻¹ [T, τx, τy, τz], clipped to [thrust_min_n, thrust_max_n]: the mixer's output
    when nothing saturates. Under saturation the mixer keeps roll/pitch first and scales
    yaw into the headroom left, which can move a motor far from this clip (T = 0 with
    τx = τz = 0.1 N·m in X: clip 1.46 N, mixer 0.05 N on motor 2); the detector uses
    :func:`expected_motor_thrusts_mixed`.
    """
    rows = tuple(tuple(float(v) for v in row) for row in np.asarray(allocation_inv, dtype=float))
    return np.array(expected_motor_thrusts_scalar(thrust_n, torque_nm, rows, thrust_min_n, thrust_max_n))


def expected_motor_thrusts_scalar(thrust_n: float, torque_nm: Sequence[float],
                                  allocation_inv_rows: Sequence[Sequence[float]],
                                  thrust_min_n: float, thrust_max_n: float) -> tuple[float, float, float, float]:
    """:func:`expected_motor_thrusts_n` in Python floats, for the 100 Hz tick (pure).

    ``allocation_inv_rows`` is M(θ)⁻¹ as 4 rows of 4 floats. numpy on 4-vectors spends its
    time in per-call overhead (the detector was a quarter of the controller tick); this is
    the same arithmetic (tests/test_failure_detector.py compares the two).
    """
    w0, w1, w2, w3 = float(thrust_n), float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2])
    out = []
    for r in allocation_inv_rows:
        f = r[0] * w0 + r[1] * w1 + r[2] * w2 + r[3] * w3
        out.append(thrust_min_n if f < thrust_min_n else thrust_max_n if f > thrust_max_n else f)
    return out[0], out[1], out[2], out[3]


def expected_motor_thrusts_mixed(thrust_n: float, torque_nm: Sequence[float],
                                 allocation_inv_rows: Sequence[Sequence[float]], allocation_m: np.ndarray,
                                 thrust_min_n: float, thrust_max_n: float) -> tuple[float, float, float, float]:
    """What the board's mixer commands each motor for this wrench, N (pure).

    The scalar M(θ)⁻¹·wrench of :func:`expected_motor_thrusts_scalar` when it fits
    [thrust_min_n, thrust_max_n] (hover and ordinary flight); otherwise
    :func:`foldquad_core.mixer.mix`'s saturation logic, the same function the SITL's board
    runs (``allocation_m`` is M(θ), the matrix ``allocation_inv_rows`` inverts).
    """
    w0, w1, w2, w3 = float(thrust_n), float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2])
    r0, r1, r2, r3 = allocation_inv_rows
    # the sums of expected_motor_thrusts_scalar, unclipped (tests compare the two)
    f0 = r0[0] * w0 + r0[1] * w1 + r0[2] * w2 + r0[3] * w3
    f1 = r1[0] * w0 + r1[1] * w1 + r1[2] * w2 + r1[3] * w3
    f2 = r2[0] * w0 + r2[1] * w1 + r2[2] * w2 + r2[3] * w3
    f3 = r3[0] * w0 + r3[1] * w1 + r3[2] * w2 + r3[3] * w3
    lo, hi = thrust_min_n - 1e-12, thrust_max_n + 1e-12
    if lo <= f0 <= hi and lo <= f1 <= hi and lo <= f2 <= hi and lo <= f3 <= hi:
        lo, hi = thrust_min_n, thrust_max_n   # within 1e-12 of the range: onto it
        return (lo if f0 < lo else hi if f0 > hi else f0, lo if f1 < lo else hi if f1 > hi else f1,
                lo if f2 < lo else hi if f2 > hi else f2, lo if f3 < lo else hi if f3 > hi else f3)
    w = np.array([w0, w1, w2, w3])
    out = mix(w, np.array(allocation_inv_rows, dtype=float), allocation_m, thrust_min_n, thrust_max_n).thrust_n
    return float(out[0]), float(out[1]), float(out[2]), float(out[3])


def arms_moved(a_rad: Sequence[float], b_rad: Sequence[float] | None, tolerance_rad: float) -> bool:
    """True when any of the four arm angles differs by more than ``tolerance_rad`` (pure)."""
    return b_rad is None or any(abs(x - y) > tolerance_rad for x, y in zip(a_rad, b_rad))


def lag_toward(expected_n: Sequence[float], target_n: Sequence[float], dt_s: float, tau_s: float
               ) -> tuple[float, float, float, float]:
    """Four first-order lags after ``dt_s`` of a constant target, N (pure).

    e(t + dt) = e + (1 − exp(−dt/τ))·(target − e), exact for a target held over dt (the
    SITL's motors integrate the same lag at 1 kHz); τ ≤ 0 = no lag.
    """
    a = 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-max(0.0, dt_s) / tau_s)
    e0, e1, e2, e3 = expected_n
    g0, g1, g2, g3 = target_n
    return e0 + a * (g0 - e0), e1 + a * (g1 - e1), e2 + a * (g2 - e2), e3 + a * (g3 - e3)


#: One segment of the expectation's history: from ``t_s`` on, a healthy motor moves from
#: ``expected_n`` towards ``target_n`` (the command sent at ``t_s``) through its lag.
Segment = tuple[float, tuple[float, float, float, float], tuple[float, float, float, float]]


def expectation_at(history: Sequence[Segment], t_s: float, tau_s: float
                   ) -> tuple[float, float, float, float] | None:
    """The expected motor thrusts at time ``t_s`` from segments sorted by start time, N (pure).

    The segment that started last at or before ``t_s`` applies (a segment holds until the
    next starts, the newest for ever); None when ``t_s`` is older than the first segment
    (no longer known: not judged). The newest segments are searched first: a sample is
    at most the sensor latency old.
    """
    for t0, e0, target in reversed(history):
        if t0 <= t_s + 1e-9:
            return e0 if t_s <= t0 else lag_toward(e0, target, t_s - t0, tau_s)
    return None


def arms_off_target(measured_rad: Sequence[float], target_rad: Sequence[float], tolerance_rad: float
                    ) -> tuple[int, ...]:
    """1-based numbers of the arms further than ``tolerance_rad`` from their targets (pure)."""
    return tuple(i + 1 for i, (m, t) in enumerate(zip(measured_rad, target_rad))
                 if not (math.isfinite(m) and abs(m - t) <= tolerance_rad))


def nearest_formation(measured_rad: Sequence[float], formations: dict[str, np.ndarray]) -> str:
    """The formation whose arm angles are closest to ``measured_rad`` (Euclidean distance of
    the four angles; ties go to the first listed)."""
    m = np.asarray(measured_rad, dtype=float)
    return min(formations, key=lambda name: float(np.sum((formations[name] - m) ** 2)))


def attitude_beyond_limits(roll_rad: float, pitch_rad: float, max_roll_deg: float, max_pitch_deg: float
                           ) -> tuple[bool, bool]:
    """Whether |roll| > FD_FAIL_R and |pitch| > FD_FAIL_P (pure; a limit of 0 is off, a
    non-finite angle is not beyond, as PX4's comparisons with NaN)."""
    max_r, max_p = math.radians(abs(max_roll_deg)), math.radians(abs(max_pitch_deg))
    return (max_r > 0.0 and abs(roll_rad) > max_r), (max_p > 0.0 and abs(pitch_rad) > max_p)


def attitude_failure_action(armed_for_s: float, config: FailureDetectorConfig) -> str:
    """PX4's action on an attitude failure (commander's failsafe, pure).

    Within ``COM_LKDOWN_TKO`` s of arming: lockdown (disarm; PX4 adds its
    ``COM_SPOOLUP_TIME``, which these motors with a 25 ms lag do not have); later: flight
    termination, or a warning only when ``CBRK_FLIGHTTERM`` is 121212 (PX4's default).
    """
    if armed_for_s < config.lockdown_takeoff_s:
        return ATTITUDE_ACTION_LOCKDOWN
    if config.cbrk_flightterm == CBRK_FLIGHTTERM_KEY:
        return ATTITUDE_ACTION_WARN
    return ATTITUDE_ACTION_TERMINATE


@dataclass(frozen=True)
class AttitudeFailure:
    """A detected attitude failure (roll or pitch beyond its limit for its trigger time).

    Attributes
    ----------
    axis : str
        ``roll`` or ``pitch``.
    t_s : float
        Simulation time of the detection (the controller tick), s.
    angle_deg : float
        The angle at detection, deg (signed).
    limit_deg : int
        FD_FAIL_R or FD_FAIL_P, deg.
    beyond_s : float
        How long the angle had been beyond the limit, s (>= the trigger time).
    trigger_s : float
        FD_FAIL_R_TTRI or FD_FAIL_P_TTRI, s.
    action : str
        :func:`attitude_failure_action`'s answer.
    """

    axis: str
    t_s: float
    angle_deg: float
    limit_deg: int
    beyond_s: float
    trigger_s: float
    action: str

    @property
    def text(self) -> str:
        """The one-line notice (log line and STATUSTEXT)."""
        name = "FD_FAIL_R" if self.axis == "roll" else "FD_FAIL_P"
        return (f"attitude failure: {self.axis} {self.angle_deg:.1f} deg beyond {name} {self.limit_deg} deg "
                f"for {self.beyond_s:.2f} s ({name}_TTRI {self.trigger_s:.2f} s); action: "
                f"{ATTITUDE_ACTION_NAMES[self.action]}")


class AttitudeFailureDetector:
    """PX4's roll/pitch failure check with its trigger-time hysteresis, one timer per axis.

    A failure is reported once per arming (latched until :meth:`reset`, which the update
    does while disarmed). ``trips`` counts the failures over the detector's life.
    """

    def __init__(self, config: FailureDetectorConfig) -> None:
        self.config = config
        self._since: list[float | None] = [None, None]
        self.failure: AttitudeFailure | None = None
        self.trips = 0

    def reset(self) -> None:
        """Forget the timers and the latched failure (disarmed)."""
        self._since = [None, None]
        self.failure = None

    def update(self, t_s: float, armed: bool, armed_for_s: float, roll_rad: float, pitch_rad: float
               ) -> AttitudeFailure | None:
        """One tick at ``t_s`` with the estimated roll and pitch; the new failure, if one tripped now."""
        if not armed:
            self.reset()
            return None
        if self.failure is not None:
            return None
        c = self.config
        beyond = attitude_beyond_limits(roll_rad, pitch_rad, c.fail_roll_deg, c.fail_pitch_deg)
        if not (beyond[0] or beyond[1]):
            # the tick of (almost) every flight: both timers stop, nothing trips (what the loop below
            # does then, without building its two tuples)
            self._since[0] = self._since[1] = None
            return None
        for i, (axis, angle, limit, trigger) in enumerate(
                (("roll", roll_rad, c.fail_roll_deg, c.fail_roll_trigger_s),
                 ("pitch", pitch_rad, c.fail_pitch_deg, c.fail_pitch_trigger_s))):
            if not beyond[i]:
                self._since[i] = None
                continue
            if self._since[i] is None:
                self._since[i] = t_s
            held = t_s - self._since[i]
            if self.failure is None and held >= trigger - 1e-9:
                self.failure = AttitudeFailure(axis, t_s, math.degrees(angle), limit, held, trigger,
                                               attitude_failure_action(armed_for_s, c))
        if self.failure is not None:
            self.trips += 1
        return self.failure


@dataclass(frozen=True)
class MotorFailure:
    """A detected motor failure.

    Attributes
    ----------
    motor : int
        1-based, the paper's numbering.
    t_s : float
        Simulation time of the detection (the controller tick), s.
    measured_n, expected_n : float
        Thrusts at detection, N.
    sample_t_s : float
        Time the deciding sample was taken, s (earlier than ``t_s`` by the sensor latency).
    """

    motor: int
    t_s: float
    measured_n: float
    expected_n: float
    sample_t_s: float


class MotorFailureDetector:
    """Residual between expected and measured motor thrusts, with a persistence timer.

    Parameters
    ----------
    airframe : Airframe
        The nominal airframe (allocation, motor lag and range).
    config : FailureDetectorConfig
    control_period_s : float
        The controller's own command period, s: a stream gap is more than
        max(``motor_command_gap_s``, 1.5 periods) (a slower loop's period is no gap).

    Attributes
    ----------
    counters : dict
        ``stream_gaps`` (interruptions seen), ``samples_judged``, ``samples_held`` (not
        judged after an interruption), ``samples_too_old`` (older than the history),
        ``samples_repeated`` (a sample already judged, e.g. no new ACTUATOR_OUTPUT_STATUS).
    """

    def __init__(self, airframe: Airframe, config: FailureDetectorConfig, control_period_s: float = 0.01) -> None:
        self.config = config
        self._geometry = GeometryConstants.from_airframe(airframe)
        self._tau_s = airframe.motor_time_constant_s
        self._range = (airframe.motor_thrust_min_n, airframe.motor_thrust_max_n)
        self._period_s = float(control_period_s)
        self._history: deque[Segment] = deque()
        self._expected: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._since: list[float | None] = [None] * 4
        self._t_prev: float | None = None
        self._judged_t_s = -math.inf
        self._resume_t_s = -math.inf
        self._inv_key: list[float] | None = None
        self._inv: tuple[tuple[float, ...], ...] = ()
        self._alloc = np.eye(4)
        self.failed: dict[int, MotorFailure] = {}
        self.counters = {"stream_gaps": 0, "samples_judged": 0, "samples_held": 0, "samples_too_old": 0,
                         "samples_repeated": 0}

    def reset(self) -> None:
        """Forget timers and expectations (on disarm: the motors are stopped on purpose)."""
        self._expected = (0.0, 0.0, 0.0, 0.0)
        self._history.clear()
        self._since = [None] * 4
        self._t_prev = None
        self._judged_t_s = -math.inf
        self._resume_t_s = -math.inf

    @property
    def gap_s(self) -> float:
        """Commands further apart than this are an interrupted stream, s."""
        return max(self.config.motor_command_gap_s, 1.5 * self._period_s)

    def update(self, t_s: float, armed: bool, thrust_cmd_n: float, torque_cmd_nm: Sequence[float],
               measured_thrust_n: Sequence[float], arm_angles_rad: Sequence[float],
               sample_t_s: float | None = None) -> list[MotorFailure]:
        """One tick at ``t_s``: the command sent at the previous tick (``thrust_cmd_n``,
        ``torque_cmd_nm``), and the motor thrusts and arm angles of the sample taken at
        ``sample_t_s`` (None: at ``t_s``, no sensor latency).

        Returns the motors newly detected as failed (each is reported once).
        """
        if not self.config.motor_check_enabled or not armed:
            self.reset()
            return []
        meas = [float(v) for v in measured_thrust_n]
        arms = [float(a) for a in arm_angles_rad]
        torque = [float(v) for v in torque_cmd_nm]
        thrust = float(thrust_cmd_n)
        sample = t_s if sample_t_s is None else float(sample_t_s)
        if not (all(map(math.isfinite, meas)) and all(map(math.isfinite, arms))
                and math.isfinite(thrust) and all(map(math.isfinite, torque)) and math.isfinite(sample)):
            return []
        # The arms rarely move, and their measured angles wander by servo noise: one
        # inverse per geometry, refreshed when an arm moved by more than
        # INVERSE_REFRESH_RAD (1 mrad moves a motor by ~0.2 mm; the judgement is a 5x ratio).
        if arms_moved(arms, self._inv_key, INVERSE_REFRESH_RAD):
            self._alloc = allocation(arms, self._geometry)
            self._inv = tuple(tuple(float(v) for v in row) for row in np.linalg.inv(self._alloc))
            self._inv_key = arms
        c = self.config
        lo, hi = self._range
        t_prev = self._t_prev
        if t_prev is not None and t_s - t_prev > self.gap_s:
            # The command stream was interrupted: the ESCs may have stopped the motors for any
            # part of the gap, so nothing is known of it. Start again from what is measured
            # and let the motors spin up before judging.
            self.counters["stream_gaps"] += 1
            self._history.clear()
            self._expected = tuple(min(hi, max(lo, m)) for m in meas)   # type: ignore[assignment]
            self._since = [None] * 4
            self._resume_t_s = t_s + c.motor_resume_time_s
        elif t_prev is not None:
            # the motors followed the previous command through their lag: so does the expectation
            target = expected_motor_thrusts_mixed(thrust, torque, self._inv, self._alloc, lo, hi)
            hist = self._history
            hist.append((t_prev, self._expected, target))
            while len(hist) > 1 and hist[1][0] <= t_s - c.motor_history_s:
                hist.popleft()
            self._expected = lag_toward(self._expected, target, t_s - t_prev, self._tau_s)
        self._t_prev = t_s
        return self._judge(t_s, sample, meas)

    def _judge(self, t_s: float, sample: float, meas: list[float]) -> list[MotorFailure]:
        """Compare one new sample with the expectation of its time; the persistence timers
        run in sample time."""
        c = self.config
        if sample <= self._judged_t_s:
            self.counters["samples_repeated"] += 1
            return []
        self._judged_t_s = sample
        if sample < self._resume_t_s - 1e-9:
            self.counters["samples_held"] += 1
            return []
        expected = self._expected if sample >= t_s else expectation_at(self._history, sample, self._tau_s)
        if expected is None:
            self.counters["samples_too_old"] += 1
            return []
        self.counters["samples_judged"] += 1
        new = []
        for i in range(4):
            e = expected[i]
            if i + 1 in self.failed or e < c.motor_min_expected_n or meas[i] >= c.motor_thrust_ratio * e:
                if i + 1 not in self.failed:
                    self._since[i] = None
                continue
            if self._since[i] is None:
                self._since[i] = sample
            if sample - self._since[i] >= c.motor_detect_time_s - 1e-9:
                f = MotorFailure(i + 1, t_s, meas[i], e, sample)
                self.failed[i + 1] = f
                new.append(f)
        return new


__all__ = ["ATTITUDE_ACTION_LOCKDOWN", "ATTITUDE_ACTION_NAMES", "ATTITUDE_ACTION_TERMINATE", "ATTITUDE_ACTION_WARN",
           "AttitudeFailure", "AttitudeFailureDetector", "CBRK_FLIGHTTERM_KEY", "attitude_beyond_limits",
           "attitude_failure_action", "FAILURE_DETECTOR_FILE", "FailureDetectorConfig", "MOTOR_ACTION_LAND", "MOTOR_ACTION_NAMES",
           "MOTOR_ACTION_TERMINATE", "MOTOR_ACTION_WARN", "MotorFailure", "MotorFailureDetector",
           "INVERSE_REFRESH_RAD", "allocation", "allocation_inverse", "arms_moved", "arms_off_target", "expected_motor_thrusts_n",
           "expected_motor_thrusts_mixed", "expected_motor_thrusts_scalar", "expectation_at", "lag_toward", "load_failure_detector_config",
           "nearest_formation", "Segment"]
