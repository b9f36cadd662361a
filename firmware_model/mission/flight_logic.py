"""The flight logic a control loop drives each tick: one interface for the commander and the scenario driver.

The controller process (:class:`~firmware_model.fc_process.FcProcess`) and the in-process
loop (:func:`foldquad.sim.closed_loop.run_closed_loop`) hold one :class:`FlightLogic` and
call it the same way, whatever it is:

* :class:`~firmware_model.mission.commander.Commander` — modes, arming and commands from a
  ground station (``foldquad-fc`` without ``--scenario``);
* :class:`~firmware_model.mission.scenario_driver.ScenarioDriver` — a scenario file's
  script: armed at t = 0, waypoints, formation changes (``--scenario`` runs, ``foldquad sim``).

Both carry the failsafes (:mod:`firmware_model.mission.failsafe`), so a failsafe acts in
every kind of run; the ones that need a ground station (data-link loss, offboard
setpoint loss) only in the commander (docs/failsafes.md).

One tick, at simulation time ``t_s`` (the HIL_SENSOR clock)::

    logic.observe(estimate, actuators, battery)   # the newest inputs (None until the first)
    logic.before_tick(t_s)                        # watchdogs, script changes due now
    if logic.blind_descent:                       # stale estimate: the process flies
        command = <BlindDescent step>             #   firmware_model.control.blind_descent
        if touchdown: logic.on_blind_touchdown()
    elif estimate is not None and actuators is not None:
        command = controller.step(estimate, actuators)
        logic.after_tick(t_s)                     # land detector, tasks, failsafe checks
    ...
    segments = logic.finish(t_end_s)              # once per summary (may be called again)
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from foldquad_core.messages import ActuatorStatus, BatteryStatus, StateEstimate


class ModeTellingTheController:
    """A flight logic's ``mode`` (PX4's :class:`~foldquad_core.px4_vocabulary.Mode`), kept in
    ``_mode``: setting another mode than the one in force calls ``flight_mode_changed()`` of the
    host's :class:`~firmware_model.control.flight_controller.FlightController` (the host's attribute
    ``controller_attr``). The host sets ``_mode`` itself for its first mode (nothing changed)."""

    def __init__(self, controller_attr: str) -> None:
        self._controller_attr = controller_attr

    def __get__(self, host, owner=None):
        return self if host is None else host._mode

    def __set__(self, host, mode) -> None:
        changed = mode is not host._mode
        host._mode = mode
        if changed:
            getattr(host, self._controller_attr).flight_mode_changed()


@runtime_checkable
class FlightLogic(Protocol):
    """What a control loop calls on the vehicle's flight logic (see the module docstring)."""

    @property
    def blind_descent(self) -> bool:
        """True while the stale-sensor failsafe wants the blind descent flown instead of the controller."""
        ...

    @property
    def failsafe_events(self) -> list[dict]:
        """Every failsafe event so far: {"event", "t_s", "action", "detail"} (fc_summary.json)."""
        ...

    @property
    def reached(self) -> set[int]:
        """Indices of the waypoints / mission items reached so far."""
        ...

    @property
    def waypoints_total(self) -> int:
        """How many waypoints / mission items the flight has (0 without a mission)."""
        ...

    @property
    def armed_at_s(self) -> float:
        """Simulation time of the flight's first arming, s (0 before it): the scenario driver's
        statistics start ``settle_time_s`` after it (the EKF holds it on the ground until it has
        converged); the commander's flights are evaluated from their mission's start instead."""
        ...

    @property
    def flight_mode(self) -> str:
        """The flight mode now, as the flight log records it: PX4's name (``AUTO.MISSION``, …)
        for the commander, ``scenario`` for a scenario file's script."""
        ...

    def observe(self, estimate: StateEstimate | None, actuators: ActuatorStatus | None,
                battery: BatteryStatus | None) -> None:
        """The newest inputs, before :meth:`before_tick` (an estimate handed on again is stale)."""
        ...

    def before_tick(self, t_s: float) -> None:
        """Before the controller runs at simulation time ``t_s``, s."""
        ...

    def after_tick(self, t_s: float) -> None:
        """After ``FlightController.step`` at ``t_s`` (not called on blind or input-less ticks)."""
        ...

    def on_blind_touchdown(self) -> None:
        """The blind descent sensed the ground (IMU and baro)."""
        ...

    def on_estimator_degraded(self, sensor: str, detail: str, estimate_held: bool) -> None:
        """The onboard estimator lost ``sensor``; ``estimate_held``: a fallback holds the estimate (the
        failsafe lands), else the failsafe terminates the flight."""
        ...

    def finish(self, t_s: float) -> list[dict]:
        """The formation segments [{"name", "t_start_s", "t_end_s"}], the last one closed at ``t_s``."""
        ...


__all__ = ["FlightLogic", "ModeTellingTheController"]
