"""MAV_CMD_INJECT_FAILURE (420) on the controller: the PX4 gate, and where each fault goes.

As PX4, the command is refused (MAV_RESULT_DENIED) unless the parameter
``SYS_FAILURE_EN`` is 1. An accepted fault is not applied by the controller:

* plant and sensor faults (motors, arm servos, gyro, accel, magnetometer, baro) are
  forwarded to the SITL on the HIL link (:attr:`FailureInjector.outbox`, sent by the
  controller process as a COMMAND_LONG before its next HIL_ACTUATOR_CONTROLS; see
  docs/mavlink.md, "Failure injection"), which makes the hardware fail. The controller's
  logic learns of it only through what it measures;
* ``SYSTEM_MAVLINK_SIGNAL`` OFF is a fault of the radio, which is the controller's
  ground-station link: :attr:`FailureInjector.gcs_signal_lost` makes the link drop every
  message it receives, except MAV_CMD_INJECT_FAILURE itself (so that a ground station can
  send OK to end the test, as PX4 keeps handling commands to the failure injector).
  The vehicle's logic sees only the heartbeats stop.

Each accepted fault is one line on stderr (``fault: motor 2 off at t=12.34 s``) and a
STATUSTEXT. No pymavlink here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from foldquad_core.faults import Fault, FailureType, FailureUnit, FaultRefused, fault_log_line, make_fault
from foldquad_core.tunables import tunable, validate
from firmware_model.mission.commander import CommandResult
from foldquad_core.px4_vocabulary import MavResult


@dataclass(frozen=True)
class FailureInjectionConfig:
    """The failure injector's gate (a MAVLink parameter; PX4's default is off)."""

    enabled: int = tunable(0, unit="", min=0, max=1, param="SYS_FAILURE_EN",
                           description="accept MAV_CMD_INJECT_FAILURE (1); 0 = DENIED, as PX4")

    def __post_init__(self) -> None:
        validate(self)


class FailureInjector:
    """Validates MAV_CMD_INJECT_FAILURE and routes the fault (see the module docstring).

    Parameters
    ----------
    config : FailureInjectionConfig
    report : callable
        ``report(text)`` — the fault's line: printed on stderr and sent as a STATUSTEXT
        by the caller's wiring.
    clock : callable
        Simulation time, s (the time the fault line names).
    """

    def __init__(self, config: FailureInjectionConfig, report: Callable[[str], None],
                 clock: Callable[[], float]) -> None:
        self.config = config
        self._report = report
        self._clock = clock
        #: Faults accepted but not yet sent to the SITL (the process drains it each tick).
        self.outbox: list[Fault] = []
        self.gcs_signal_lost = False
        self.injected: list[tuple[float, str]] = []

    def inject(self, unit: float, failure_type: float, instance: float) -> CommandResult:
        """MAV_CMD_INJECT_FAILURE params 1–3 → COMMAND_ACK result."""
        if not self.config.enabled:
            return CommandResult(MavResult.DENIED, "failure injection is disabled (set SYS_FAILURE_EN to 1)")
        try:
            fault = make_fault(unit, failure_type, instance)
        except FaultRefused as exc:
            return CommandResult(MavResult.UNSUPPORTED if exc.unsupported else MavResult.DENIED, str(exc))
        t_s = self._clock()
        if fault.unit is FailureUnit.SYSTEM_MAVLINK_SIGNAL:
            self.gcs_signal_lost = fault.type is FailureType.OFF
        else:
            self.outbox.append(fault)
        self.injected.append((t_s, fault.describe()))
        self._report(fault_log_line(fault, t_s))
        return CommandResult(MavResult.ACCEPTED)

    def drain(self) -> list[Fault]:
        """The faults to forward to the SITL now (oldest first)."""
        out, self.outbox = self.outbox, []
        return out


__all__ = ["FailureInjectionConfig", "FailureInjector"]
