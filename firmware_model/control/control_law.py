"""The interface every controller stands behind: estimate + reference + arm state in,
collective thrust + body torque out.

The :class:`~firmware_model.control.flight_controller.FlightController` keeps what is the
same whichever controller flies — the formation manager (servo ramps), the reference
generator and its prefilter, the motor and servo failure detectors, arming — and asks its
:class:`ControlLaw` for the thrust and torque of each tick. The commander, the mixer, the
ground-station link and the campaigns never know which law flies; the laws themselves are
listed in :mod:`firmware_model.control.controllers` (the registry of names).

A law gets everything it may use in one :class:`ControlInput` per tick (100 Hz):

* the state estimate (position, velocity, attitude, rates; the EKF's or the SITL's),
  with its ZYX Euler angles and Euler rates already computed;
* the reference window of the position loop (positions and velocities over the position
  horizon), new on the ticks where ``new_reference`` is true (every
  ``position_ratio``-th tick, 10 Hz) and repeated in between;
* the arm state: measured angles, the servo targets of this tick, the commanded formation
  and the whole commanded arm trajectory of the change in progress
  (:class:`ArmTrajectory`, so a law can preview it);
* whether the vehicle is armed (a disarmed law still computes, the command is zeroed by
  the flight controller).

It answers one :class:`ControlOutput`. A law is a class holding state (solvers, observers,
plans); the control arithmetic lives in pure functions of its modules. Its ``formation_lead_s`` (s)
is how long after a formation command the flight controller starts that change's servo ramp (the
``default`` cascade's morphing preview: MPC_MORPH_DLY; 0 for a law that does not preview changes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from foldquad_core.dict_init import dict_init
from foldquad_core.messages import StateEstimate
from firmware_model.control.reference_generator import ReferenceWindow

RAMP_PROFILES = ("smoothstep", "linear")


def ramp_fraction(progress: float, profile: str) -> float:
    """Fraction of a formation change done at ``progress`` ∈ [0, 1] of its duration.

    ``linear``: constant servo speed. ``smoothstep``: 3p² − 2p³, zero speed at both ends,
    so the hover-thrust redistribution between the motors starts and ends gradually
    (the 25 ms motor lag then leaves a pitch-torque deficit that grows smoothly instead
    of stepping in; square, Y → T: |τy| peak 0.032 → 0.018 N·m at 3 s).
    """
    p = min(1.0, max(0.0, progress))
    return p * p * (3.0 - 2.0 * p) if profile == "smoothstep" else p


@dataclass(frozen=True)
class ArmTrajectory:
    """The servo targets of a commanded formation change, as a function of time.

    Attributes
    ----------
    start_rad, end_rad : ndarray, shape (4,)
        Servo targets at the start and at the end of the change, rad.
    t_start_s : float
        Controller time of the first tick of the change, s.
    duration_s : float
        Length of the ramp, s (0: a step).
    profile : str
        ``smoothstep`` or ``linear`` (:func:`ramp_fraction`).
    """

    start_rad: np.ndarray
    end_rad: np.ndarray
    t_start_s: float
    duration_s: float
    profile: str

    def fraction(self, t_s: float) -> float:
        """Share of the change done at ``t_s`` (0 before the start, 1 after the end)."""
        if self.duration_s <= 0.0:
            return 1.0 if t_s >= self.t_start_s else 0.0
        return ramp_fraction((t_s - self.t_start_s) / self.duration_s, self.profile)

    def at(self, t_s: float) -> np.ndarray:
        """Servo targets at controller time ``t_s``, rad, shape (4,)."""
        return self.start_rad + self.fraction(t_s) * (self.end_rad - self.start_rad)

    def done_at(self, t_s: float) -> bool:
        return self.duration_s <= 0.0 or (t_s - self.t_start_s) >= self.duration_s


@dict_init
@dataclass(frozen=True, init=False)
class ControlInput:
    """Everything a control law may use on one tick.

    Attributes
    ----------
    time_s : float
        Controller time (the estimate's stamp), s.
    estimate : StateEstimate
    euler_rad : ndarray, shape (3,)
        ZYX roll, pitch, yaw of the estimate, rad.
    euler_rates_rad_s : ndarray, shape (3,)
        Euler-angle rates of the estimate, rad/s.
    reference : ReferenceWindow or None
        The latest reference window of the position loop (None before the first one).
    new_reference : bool
        True on the ticks where ``reference`` was just computed (the position-loop ticks).
    arm_angles_rad : ndarray, shape (4,)
        Measured servo angles, rad.
    servo_targets_rad : ndarray, shape (4,)
        Servo targets commanded this tick, rad.
    arm_trajectory : ArmTrajectory or None
        The formation change in progress (None when the arms hold their targets).
    formation : str
        The commanded formation (``custom`` for arbitrary angles).
    armed : bool
    """

    time_s: float
    estimate: StateEstimate
    euler_rad: np.ndarray
    euler_rates_rad_s: np.ndarray
    reference: ReferenceWindow | None
    new_reference: bool
    arm_angles_rad: np.ndarray
    servo_targets_rad: np.ndarray
    arm_trajectory: ArmTrajectory | None
    formation: str
    armed: bool


@dict_init
@dataclass(frozen=True, init=False)
class ControlOutput:
    """What a control law commands on one tick.

    Attributes
    ----------
    thrust_n : float
        Collective thrust, N, in [0, the airframe's maximum].
    torque_nm : ndarray, shape (3,)
        Body torque demand (FRD), N·m.
    reference_euler_rad : ndarray, shape (3,)
        The attitude setpoint the law flew towards (for logs and plots), rad.
    model : str
        The attitude model in use (a formation name, ``LPV``, or the law's own label).
    attitude_solve_us, position_solve_us : float
        Compute time of the inner and outer loop this tick, µs (NaN when it did not run).
    attitude_fallback, position_fallback : bool
        The output is not this tick's optimum (a solver failure or bad input).
    """

    thrust_n: float
    torque_nm: np.ndarray
    reference_euler_rad: np.ndarray
    model: str
    attitude_solve_us: float
    position_solve_us: float = math.nan
    attitude_fallback: bool = False
    position_fallback: bool = False


class ControlLaw(Protocol):
    """A controller of the registry (:mod:`firmware_model.control.controllers`).

    Attributes
    ----------
    name : str
        Its registry name (``paper``, ``default``, ...): in ``summary.json`` and the logs.
    """

    name: str

    def step(self, inp: ControlInput) -> ControlOutput:
        """One control tick (never raises for bad numbers: a finite, bounded output)."""
        ...

    def attitude_step(self, euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray,
                      reference_euler_rad: np.ndarray, arm_angles_rad: np.ndarray) -> ControlOutput:
        """The attitude loop alone towards an attitude setpoint (the blind descent's inner loop);
        ``thrust_n`` of the answer is 0 (the caller sets the thrust)."""
        ...

    def formation_commanded(self, name: str) -> None:
        """A formation change was commanded (the paper's switching signal), or the vehicle
        now flies on the model of formation ``name`` (a failed servo)."""
        ...

    def reset(self) -> None:
        """Forget loop memory that must not carry over a new flight (arming): integrators,
        disturbance estimates."""
        ...

    def flight_mode_changed(self) -> None:
        """The flight logic changed its flight mode (in the air or on the ground): what the law
        forgets then is its own (``default``: ``MPC_DOB_RST``)."""
        ...

    def prepare_next_tick(self) -> None:
        """Optional work ahead: what the next :meth:`step` needs from this tick's state alone,
        computed now (``foldquad-fc`` calls it after its reply has left, while the SITL steps).
        It must not change any answer: the next step is the same to the bit whether it ran or
        not (a no-op is a valid implementation)."""
        ...

    @property
    def model(self) -> str:
        """The attitude model in use (a formation name, ``LPV``, or the law's own label)."""
        ...

    @property
    def solver_failures(self) -> tuple[int, int]:
        """(attitude, position) solver failures so far (0, 0 for a law without solvers)."""
        ...

    @property
    def formation_lead_s(self) -> float:
        """How long after a formation command its servo ramp starts, s (0: at once)."""
        ...


__all__ = ["ArmTrajectory", "ControlInput", "ControlLaw", "ControlOutput", "RAMP_PROFILES", "ramp_fraction"]
