"""The controller core: formation manager, reference, failure detectors, and the control law.

Both the in-process closed loop (``foldquad sim``) and the MAVLink controller
process run exactly this class, so their results can be compared tick for tick.
It never reads the wall clock for control: its only clock is the ``time_us`` of
the estimate it is given (in lockstep, HIL_SENSOR's simulation time).

The thrust and torque of each tick come from the control law named by the tuning's
``controller`` (:mod:`firmware_model.control.controllers`: ``paper``, the paper's position
MPC (10 Hz) → switching attitude MPC (100 Hz); ``default``, the same cascade with the parts
of issue 16), behind one interface (:mod:`firmware_model.control.control_law`). The
formation manager commands the arm servos and tells the law when a formation is commanded
(the paper's switching signal t_f).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.airframe import Airframe, UnknownFormationError, formation_angles
from foldquad_core.config import CONFIGS_DIR, load_yaml
from foldquad_core.dict_init import dict_init
from foldquad_core.tunables import read_section, tunable, validate
from foldquad_core.messages import ActuatorCommand, ActuatorStatus, StateEstimate
from foldquad_core.finite import all_finite
from firmware_model.control.attitude_mpc import AttitudeMpc, AttitudeMpcTuning, load_attitude_mpc_tuning
from firmware_model.control.control_law import (RAMP_PROFILES, ArmTrajectory, ControlInput, ControlLaw,
                                                ramp_fraction)
from firmware_model.control.controllers import (TUNING_FILE_CONTROLLER, ControllerSelection, controller_entry,
                                                load_controller_selection)
from firmware_model.control.pid.tuning import TUNING_FILE_PID, PidTuning, load_pid_tuning
from firmware_model.control.failure_detector import (ATTITUDE_ACTION_WARN, AttitudeFailure,
                                                     AttitudeFailureDetector, MOTOR_ACTION_NAMES, MOTOR_ACTION_TERMINATE,
                                                     FailureDetectorConfig, MotorFailure, MotorFailureDetector,
                                                     arms_off_target, nearest_formation)
from firmware_model.control.position_mpc import PositionMpc, PositionMpcTuning, load_position_mpc_tuning
from firmware_model.control.reference_smoother import ReferenceSmoother
from firmware_model.control.reference_generator import (ReferenceGenerator, ReferenceGeneratorTuning,
                                                ReferenceWindow, Waypoint,
                                                load_reference_generator_tuning)

TUNING_FILE_ATTITUDE = CONFIGS_DIR / "tuning" / "attitude_mpc.yaml"
TUNING_FILE_POSITION = CONFIGS_DIR / "tuning" / "position_mpc.yaml"
TUNING_FILE_FORMATION = CONFIGS_DIR / "tuning" / "formation.yaml"
#: The torque commanded while disarmed (the motors are off), N·m.
_NO_TORQUE = np.zeros(3)

@dataclass(frozen=True)
class FormationManagerTuning:
    """Formation changes: default ramp time of the servo targets and the arrival tolerance."""

    transition_time_s: float = tunable(3.0, unit="s", min=0.05, max=60.0, param="FRM_TRANS_T",
                                       description="default formation transition time (31010 param2 = 0)")
    arrival_tolerance_rad: float = tunable(math.radians(1.0), unit="deg", degrees=True, min=0.01, max=10.0,
                                           param="FRM_TOL",
                                           description="formation reached when every arm is within this")
    ramp_profile: str = tunable("smoothstep", unit="", choices=RAMP_PROFILES,
                                description="servo target ramp of a formation change")

    def __post_init__(self) -> None:
        validate(self)


def load_formation_tuning(path: str | Path = TUNING_FILE_FORMATION) -> FormationManagerTuning:
    return FormationManagerTuning(**read_section(FormationManagerTuning,
                                                 load_yaml(path).section("formation_manager")))


@dataclass(frozen=True)
class ControllerTuning:
    """Everything the controller is tuned with (loaded once, validated)."""

    attitude: AttitudeMpcTuning
    position: PositionMpcTuning
    reference: ReferenceGeneratorTuning
    formation: FormationManagerTuning = FormationManagerTuning()
    controller: ControllerSelection = ControllerSelection()
    #: The PID baseline's gains (``controller: pid``; configs/tuning/pid.yaml). The default is
    #: PX4's stock tuning; ``load`` reads this airframe's.
    pid: PidTuning = PidTuning()

    @staticmethod
    def load(attitude_path: str | Path = TUNING_FILE_ATTITUDE,
             position_path: str | Path = TUNING_FILE_POSITION,
             model_mode: str | None = None,
             formation_path: str | Path = TUNING_FILE_FORMATION,
             controller: str | None = None,
             controller_path: str | Path = TUNING_FILE_CONTROLLER,
             pid_path: str | Path = TUNING_FILE_PID) -> "ControllerTuning":
        """Every tuning file; ``model_mode`` and ``controller`` override the files' values.

        Raises
        ------
        ConfigError, UnknownControllerError
            A bad value, naming the file, key and value (a bad controller name lists the choices).
        """
        att = load_attitude_mpc_tuning(attitude_path)
        if model_mode is not None:
            att = dataclasses.replace(att, model_mode=model_mode)   # validated by the tuning
        return ControllerTuning(att, load_position_mpc_tuning(position_path),
                                load_reference_generator_tuning(position_path),
                                load_formation_tuning(formation_path),
                                load_controller_selection(controller_path, controller),
                                load_pid_tuning(pid_path))


@dict_init
@dataclass(frozen=True, init=False)
class ControllerTelemetry:
    """What the controller did on one tick (for logs, plots and the ground station)."""

    time_us: int
    reference_position_ned_m: np.ndarray
    reference_velocity_ned_m_s: np.ndarray
    reference_euler_rad: np.ndarray
    thrust_cmd_n: float
    torque_cmd_nm: np.ndarray
    model: str
    attitude_solve_us: float
    position_solve_us: float   # NaN on ticks where the position MPC did not run
    attitude_fallback: bool
    position_fallback: bool
    newly_reached: tuple[int, ...]


def euler_rates(euler_rad: tuple[float, float, float], rates_frd: np.ndarray) -> np.ndarray:
    """ZYX Euler-angle rates from body rates: η̇ = W(η)⁻¹·ω, rad/s, shape (3,)."""
    phi, theta, _ = euler_rad
    if isinstance(rates_frd, np.ndarray) and rates_frd.shape == (3,):
        p, q, r = rates_frd.tolist()       # the same floats as float() of each element, in one call
    else:
        p, q, r = float(rates_frd[0]), float(rates_frd[1]), float(rates_frd[2])
    sp, cp = math.sin(phi), math.cos(phi)
    ct = math.cos(theta)
    ct = ct if abs(ct) > 1e-6 else math.copysign(1e-6, ct)
    tt = math.sin(theta) / ct
    return np.array([p + sp * tt * q + cp * tt * r, cp * q - sp * r, (sp * q + cp * r) / ct])


class FlightController:
    """The control law of the tuning's ``controller`` with a formation manager.

    Parameters
    ----------
    airframe : Airframe
        The *nominal* airframe (formations, mass, servo range, LPV inertia model).
    tuning : ControllerTuning
    control_rate_hz : int
        Attitude-MPC tick (must match ``tuning.attitude.sample_time_s``).
    initial_formation : str
    failure_config : FailureDetectorConfig, optional
        Motor and servo failure detection (defaults: configs/tuning/failure_detector.yaml's).
    """

    def __init__(self, airframe: Airframe, tuning: ControllerTuning, control_rate_hz: int = 100,
                 initial_formation: str = "X", failure_config: FailureDetectorConfig | None = None) -> None:
        self.airframe = airframe
        self.tuning = tuning
        ts_att = tuning.attitude.sample_time_s
        if abs(ts_att * control_rate_hz - 1.0) > 1e-9:
            raise ValueError(f"attitude_mpc.sample_time_s ({ts_att}) must be 1/control_rate_hz "
                             f"(1/{control_rate_hz})")
        ratio = tuning.position.sample_time_s * control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"position_mpc.sample_time_s ({tuning.position.sample_time_s}) must be an "
                             f"integer multiple of the control period (1/{control_rate_hz} s)")
        self.position_ratio = int(round(ratio))
        self.control_rate_hz = control_rate_hz
        #: The control law that flies (the registry entry of ``tuning.controller.name``).
        self.law: ControlLaw = controller_entry(tuning.controller.name).make(
            airframe, tuning, control_rate_hz, initial_formation)
        self.reference = ReferenceGenerator.from_tuning(
            tuning.reference, tuning.position.horizon_steps, tuning.position.sample_time_s)
        self.smoother = ReferenceSmoother(tuning.reference.smoothing_time_constant_s,
                                          tuning.position.sample_time_s)
        self.formation = initial_formation
        self.servo_targets_rad = formation_angles(airframe, initial_formation)
        self.final_servo_targets_rad = self.servo_targets_rad.copy()
        self._ramp: tuple | None = None
        self.armed = False
        self.tick = 0
        self._window: ReferenceWindow | None = None
        self.last: ControllerTelemetry | None = None
        # Failure detection on measured actuator states (failure_detector.py).
        self.failure_config = failure_config or FailureDetectorConfig()
        self.motor_detector = MotorFailureDetector(airframe, self.failure_config, 1.0 / control_rate_hz)
        self.attitude_detector = AttitudeFailureDetector(self.failure_config)
        self._armed_since_s: float | None = None
        self.failed_arms: tuple[int, ...] = ()
        self._arms_off_since_s: float | None = None
        self._last_wrench: tuple[float, tuple[float, float, float]] | None = None
        #: (t_s, text) of every failure the controller detected, in order (append only:
        #: the commander turns them into STATUSTEXTs, the process prints them).
        self.failure_notices: list[tuple[float, str]] = []

    # -- the control law ------------------------------------------------------------
    @property
    def controller(self) -> str:
        """Name of the control law that flies (``paper``, ``default``, ...)."""
        return self.law.name

    def select_controller(self, name: str) -> None:
        """Fly with the registry's controller ``name`` from the next tick (only while disarmed).

        Raises
        ------
        UnknownControllerError
            For a name that is not in the registry.
        ValueError
            While armed (the ground station's PARAM_SET is DENIED with a STATUSTEXT).
        """
        entry = controller_entry(name)
        if self.armed:
            raise ValueError(f"DENIED while armed: the controller may change only while disarmed "
                             f"({name!r} refused, {self.law.name!r} stays)")
        if entry.name == self.law.name:
            return
        formation = self.model if self.model in self.airframe.formation_names else self.formation
        if formation not in self.airframe.formation_names:
            formation = self.tuning.attitude.initial_formation
        tuning = dataclasses.replace(self.tuning, controller=dataclasses.replace(self.tuning.controller,
                                                                                 name=entry.name))
        law = entry.make(self.airframe, tuning, self.control_rate_hz, formation)
        self.law = law
        self.tuning = tuning

    @property
    def model(self) -> str:
        """The attitude model in use (a formation name, ``LPV``, or the law's own label)."""
        return self.law.model

    @property
    def attitude_mpc(self) -> AttitudeMpc:
        """The attitude MPC of an MPC law (AttributeError for a law without one)."""
        return self.law.attitude_mpc   # type: ignore[attr-defined]

    @attitude_mpc.setter
    def attitude_mpc(self, mpc: AttitudeMpc) -> None:
        self.law.attitude_mpc = mpc    # type: ignore[attr-defined]

    @property
    def position_mpc(self) -> PositionMpc:
        """The position MPC of an MPC law (AttributeError for a law without one)."""
        return self.law.position_mpc   # type: ignore[attr-defined]

    @position_mpc.setter
    def position_mpc(self, mpc: PositionMpc) -> None:
        self.law.position_mpc = mpc    # type: ignore[attr-defined]

    # -- formation manager -------------------------------------------------------
    @property
    def model_mode(self) -> str:
        return self.tuning.attitude.model_mode

    def command_formation(self, name: str, transition_time_s: float | None = None) -> None:
        """Move the arms to formation ``name`` and switch the model (switching mode).

        The servo targets ramp from the current targets to the formation's angles over
        ``transition_time_s`` (None or 0: the configured default) along the tuning's
        ``formation.ramp_profile`` (default smoothstep, 3p² − 2p³; ``linear``: constant servo speed),
        starting at the next tick (plus the law's ``formation_lead_s``: the
        ``default`` cascade's morphing preview starts the servos ``MPC_MORPH_DLY`` later, so its
        attitude MPC meets the change's lag torque ahead; the ramp itself keeps its duration).
        """
        angles = formation_angles(self.airframe, name)  # raises UnknownFormationError
        duration = transition_time_s or self.tuning.formation.transition_time_s
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"transition_time_s must be finite and >= 0, got {transition_time_s!r}")
        self._ramp = (self.servo_targets_rad.copy(), angles, None, duration)
        self.final_servo_targets_rad = angles
        self.formation = name
        self.law.formation_commanded(name)

    def flight_mode_changed(self) -> None:
        """The flight logic (commander or scenario driver) changed its flight mode; the law
        decides what that resets (``default``: the observers with ``MPC_DOB_RST`` 1)."""
        self.law.flight_mode_changed()

    def prepare_next_tick(self) -> None:
        """The law's work ahead for the next :meth:`step` (:meth:`ControlLaw.prepare_next_tick`):
        called after a tick's reply has left; no answer depends on whether it ran."""
        self.law.prepare_next_tick()

    @property
    def formation_lead_s(self) -> float:
        """How long after a formation command its servo ramp starts, s: the law's
        ``formation_lead_s`` (the morphing preview's MPC_MORPH_DLY; 0 for paper and pid)."""
        return float(self.law.formation_lead_s)

    def _ramp_targets(self, t_s: float) -> None:
        if self._ramp is None:
            return
        start, end, t0, duration = self._ramp
        if t0 is None:
            # a law that previews the change may ask for the servos to start a little later
            # (MpcCascade.formation_lead_s, the morphing preview's MPC_MORPH_DLY; 0 for the others)
            t0 = t_s + self.formation_lead_s
            self._ramp = (start, end, t0, duration)
        progress = 1.0 if duration <= 0.0 else min(1.0, max(0.0, t_s - t0) / duration)
        self.servo_targets_rad = start + ramp_fraction(progress, self.tuning.formation.ramp_profile) * (end - start)
        if progress >= 1.0:
            self._ramp = None

    def command_arm_angles(self, angles_rad: np.ndarray) -> None:
        """Command an arbitrary morphology (flown with the LPV model)."""
        a = np.asarray(angles_rad, dtype=float)
        if a.shape != (4,) or not all_finite(a):
            raise ValueError(f"arm angles must be 4 finite values, got {angles_rad!r}")
        lo, hi = self.airframe.servo_min_rad, self.airframe.servo_max_rad
        if np.any(a < lo) or np.any(a > hi):
            raise ValueError(f"arm angles {np.degrees(a).round(2).tolist()} deg outside the servo range "
                             f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg")
        self._ramp = (self.servo_targets_rad.copy(), a, None, self.tuning.formation.transition_time_s)
        self.final_servo_targets_rad = a
        self.formation = "custom"

    def _check_arms(self, t_s: float, measured: np.ndarray) -> None:
        """Servo monitor: after a ramp, an arm still off target for servo_detect_time_s has failed."""
        if self._ramp is not None or self.failed_arms:
            self._arms_off_since_s = None
            return
        off = arms_off_target(measured, self.final_servo_targets_rad, self.tuning.formation.arrival_tolerance_rad)
        if not off:
            self._arms_off_since_s = None
            return
        if self._arms_off_since_s is None:
            self._arms_off_since_s = t_s
        if t_s - self._arms_off_since_s < self.failure_config.servo_detect_time_s - 1e-9:
            return
        self.failed_arms = off
        what = ", ".join(f"arm {i} at {math.degrees(measured[i - 1]):.1f} deg "
                         f"(target {math.degrees(self.final_servo_targets_rad[i - 1]):.1f})" for i in off)
        # Fly on what the arms do: hold every servo where it is measured, and in switching
        # mode take the model of the nearest formation (the LPV model follows the measured
        # angles anyway; the SITL mixer always uses them).
        self._ramp = None
        self.servo_targets_rad = np.asarray(measured, dtype=float).copy()
        self.final_servo_targets_rad = self.servo_targets_rad.copy()
        self.formation = "custom"
        model = "LPV"
        if self.model_mode == "switching":
            model = nearest_formation(measured, {f.name: formation_angles(self.airframe, f.name)
                                                 for f in self.airframe.formations})
            self.law.formation_commanded(model)
        self.failure_notices.append((t_s, f"servo failure: {what} not following; flying on the measured "
                                          f"arm angles, model {model}"))

    def _check_motors(self, t_s: float, actuators: ActuatorStatus) -> list[MotorFailure]:
        last = self._last_wrench
        if last is None:
            return []
        # the sample's own time: under sensor latency it is older than the tick
        new = self.motor_detector.update(t_s, self.armed, last[0], last[1], actuators.motor_thrust_n,
                                         actuators.arm_angles_rad, actuators.time_us * 1e-6)
        action = self.failure_config.motor_action
        for f in new:
            self.failure_notices.append((t_s, f"motor {f.motor} failure detected: {f.measured_n:.2f} N measured, "
                                              f"{f.expected_n:.2f} N expected; action: "
                                              f"{MOTOR_ACTION_NAMES[action]}"))
        if new and action == MOTOR_ACTION_TERMINATE and self.armed:
            self.armed = False   # flight termination: every motor stops (PX4's failure-detector action)
        return new

    def _check_attitude(self, t_s: float, roll_rad: float, pitch_rad: float) -> AttitudeFailure | None:
        """PX4's FD_FAIL_R/P check on the estimated attitude; its lockdown or termination cuts
        the motors at this tick (the flight logic then ends the flight's tasks)."""
        if not self.armed:
            self._armed_since_s = None
        elif self._armed_since_s is None:
            self._armed_since_s = t_s
        armed_for = 0.0 if self._armed_since_s is None else t_s - self._armed_since_s
        f = self.attitude_detector.update(t_s, self.armed, armed_for, roll_rad, pitch_rad)
        if f is None:
            return None
        self.failure_notices.append((t_s, f.text))
        if f.action != ATTITUDE_ACTION_WARN:
            self.armed = False   # lockdown or flight termination: every motor stops (PX4)
        return f

    @property
    def thrust_sent_n(self) -> float:
        """Collective thrust sent to the motors on the last tick, N (0 while disarmed; NaN before
        the first tick). The land detector's low-thrust test reads it."""
        return math.nan if self._last_wrench is None else self._last_wrench[0]

    @property
    def failed_motors(self) -> tuple[int, ...]:
        """1-based numbers of the motors detected as failed."""
        return tuple(sorted(self.motor_detector.failed))

    def formation_reached(self, measured_arm_angles_rad: np.ndarray) -> bool:
        """True once the ramp is over and every arm is within the arrival tolerance."""
        tol = self.tuning.formation.arrival_tolerance_rad
        return self._ramp is None and bool(
            np.all(np.abs(np.asarray(measured_arm_angles_rad) - self.final_servo_targets_rad) <= tol))

    # -- mission interface (used by the scenario runner and the mission logic) -----
    def set_waypoints(self, waypoints: list[Waypoint]) -> None:
        self.reference.set_waypoints(waypoints)

    def hold_at(self, position_ned_m: np.ndarray | None) -> None:
        self.reference.hold_at(position_ned_m)

    # -- the tick ------------------------------------------------------------------
    def arm_trajectory(self) -> ArmTrajectory | None:
        """The formation change in progress as a function of time (None when the arms hold)."""
        if self._ramp is None or self._ramp[2] is None:
            return None
        start, end, t0, duration = self._ramp
        return ArmTrajectory(start, end, t0, duration, self.tuning.formation.ramp_profile)

    def step(self, estimate: StateEstimate, actuators: ActuatorStatus) -> ActuatorCommand:
        """One control tick (at the loop rate this controller was built for, 100 Hz by default):
        (every Nth tick) the reference window, then the control law."""
        t_s = estimate.time_us * 1e-6
        self._check_motors(t_s, actuators)
        self._ramp_targets(t_s)
        arms = np.asarray(actuators.arm_angles_rad, dtype=float)
        self._check_arms(t_s, arms)
        q = estimate.quaternion_wxyz
        if isinstance(q, np.ndarray) and q.shape == (4,):
            eul = quaternion_to_euler(*q.tolist())
        else:
            eul = quaternion_to_euler(float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        self._check_attitude(t_s, eul[0], eul[1])
        newly: tuple[int, ...] = ()
        new_reference = self.tick % self.position_ratio == 0
        if new_reference:
            win = self.reference.update(t_s, estimate.position_ned_m)
            ref_p, ref_v = self.smoother.filter(win.positions_ned_m, win.velocities_ned_m_s)
            win = dataclasses.replace(win, positions_ned_m=ref_p, velocities_ned_m_s=ref_v)
            self._window = win
            newly = tuple(win.newly_reached)
        rates = euler_rates(eul, estimate.angular_velocity_frd_rad_s)
        out = self.law.step(ControlInput(t_s, estimate, np.array(eul), rates, self._window, new_reference,
                                         arms, self.servo_targets_rad, self.arm_trajectory(), self.formation,
                                         self.armed))
        self.tick += 1
        win = self._window
        self.last = ControllerTelemetry(
            time_us=estimate.time_us,
            reference_position_ned_m=win.positions_ned_m[0] if win is not None else np.full(3, math.nan),
            reference_velocity_ned_m_s=win.velocities_ned_m_s[0] if win is not None else np.full(3, math.nan),
            reference_euler_rad=out.reference_euler_rad,
            thrust_cmd_n=out.thrust_n,
            torque_cmd_nm=out.torque_nm,
            model=out.model,
            attitude_solve_us=out.attitude_solve_us,
            position_solve_us=out.position_solve_us,
            attitude_fallback=out.attitude_fallback,
            position_fallback=out.position_fallback,
            newly_reached=newly,
        )
        # disarmed, the motors are off (PX4's disarmed outputs): no thrust and no torque is commanded
        # (the law still runs, so its state at arming is what it was; an EKF converging on the ground
        # before the pre-arm check passes moves the attitude loop's answer, never the vehicle)
        thrust = out.thrust_n if self.armed else 0.0
        tq = np.asarray(out.torque_nm if self.armed else _NO_TORQUE, dtype=float)
        self._last_wrench = (thrust, tuple(tq.tolist()))
        return ActuatorCommand(estimate.time_us, tq, thrust, self.servo_targets_rad.copy(), self.armed)


def with_bus_delay(tuning: ControllerTuning, bus_latency_ms: float) -> ControllerTuning:
    """The tuning with the known bus latency added to the cascade's compensated delay (MPC_DELAY_MS).

    Raises
    ------
    ConfigError
        When the sum leaves MPC_DELAY_MS's range (naming the field and value).
    """
    if bus_latency_ms <= 0.0:
        return tuning
    parts = tuning.controller.parts
    parts = dataclasses.replace(parts, delay_ms=parts.delay_ms + bus_latency_ms)
    return dataclasses.replace(tuning, controller=dataclasses.replace(tuning.controller, parts=parts))


__all__ = ["ControllerTuning", "ControllerTelemetry", "FlightController", "RAMP_PROFILES", "UnknownFormationError",
           "euler_rates", "ramp_fraction", "with_bus_delay"]
