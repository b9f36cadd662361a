"""Failure injection vocabulary, shared by the controller (MAV_CMD_INJECT_FAILURE), the SITL
(which applies the faults) and scenario files (``faults:``).

Units, types and instances are those of MAVLink's ``MAV_CMD_INJECT_FAILURE`` (420) and
PX4's ``failure`` command: ``param1`` = FAILURE_UNIT, ``param2`` = FAILURE_TYPE,
``param3`` = instance (0 = all, 1… = motor or arm 1… in the paper's numbering). The enum
values are taken from pymavlink's common dialect, not retyped.

What this vehicle supports (:data:`SUPPORTED`):

================================  ============================================  ==========
unit                              types                                         instances
================================  ============================================  ==========
SYSTEM_MOTOR (101)                OK, OFF                                       0, 1–4
SYSTEM_SERVO (102)                OK, STUCK, SLOW                               0, 1–4
SENSOR_GYRO/ACCEL/MAG/BARO (0–3)  OK, OFF, STUCK, GARBAGE, WRONG                0, 1
SYSTEM_MAVLINK_SIGNAL (105)       OK, OFF                                       0, 1
================================  ============================================  ==========

The HIL sensor set has one sensor of each kind, so a sensor instance is 0 (all) or 1.
Anything else is refused with a reason (the controller answers MAV_RESULT_DENIED for a
bad instance, UNSUPPORTED for a unit/type pair it cannot simulate).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from foldquad_core.mavlink2 import mavlink2

_M = mavlink2


class FailureUnit(IntEnum):
    """FAILURE_UNIT (common.xml) entries this vehicle can fail."""

    SENSOR_GYRO = _M.FAILURE_UNIT_SENSOR_GYRO
    SENSOR_ACCEL = _M.FAILURE_UNIT_SENSOR_ACCEL
    SENSOR_MAG = _M.FAILURE_UNIT_SENSOR_MAG
    SENSOR_BARO = _M.FAILURE_UNIT_SENSOR_BARO
    SYSTEM_MOTOR = _M.FAILURE_UNIT_SYSTEM_MOTOR
    SYSTEM_SERVO = _M.FAILURE_UNIT_SYSTEM_SERVO
    SYSTEM_MAVLINK_SIGNAL = _M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL


class FailureType(IntEnum):
    """FAILURE_TYPE (common.xml) entries this vehicle can simulate."""

    OK = _M.FAILURE_TYPE_OK
    OFF = _M.FAILURE_TYPE_OFF
    STUCK = _M.FAILURE_TYPE_STUCK
    GARBAGE = _M.FAILURE_TYPE_GARBAGE
    WRONG = _M.FAILURE_TYPE_WRONG
    SLOW = _M.FAILURE_TYPE_SLOW


SENSOR_UNITS = (FailureUnit.SENSOR_GYRO, FailureUnit.SENSOR_ACCEL, FailureUnit.SENSOR_MAG,
                FailureUnit.SENSOR_BARO)
_SENSOR_TYPES = frozenset({FailureType.OK, FailureType.OFF, FailureType.STUCK, FailureType.GARBAGE,
                           FailureType.WRONG})

#: unit → (supported types, largest instance).
SUPPORTED: dict[FailureUnit, tuple[frozenset[FailureType], int]] = {
    FailureUnit.SYSTEM_MOTOR: (frozenset({FailureType.OK, FailureType.OFF}), 4),
    FailureUnit.SYSTEM_SERVO: (frozenset({FailureType.OK, FailureType.STUCK, FailureType.SLOW}), 4),
    FailureUnit.SYSTEM_MAVLINK_SIGNAL: (frozenset({FailureType.OK, FailureType.OFF}), 1),
    **{u: (_SENSOR_TYPES, 1) for u in SENSOR_UNITS},
}

#: Names used in scenario files and log lines.
UNIT_NAMES = {FailureUnit.SENSOR_GYRO: "gyro", FailureUnit.SENSOR_ACCEL: "accel", FailureUnit.SENSOR_MAG: "mag",
              FailureUnit.SENSOR_BARO: "baro", FailureUnit.SYSTEM_MOTOR: "motor",
              FailureUnit.SYSTEM_SERVO: "servo", FailureUnit.SYSTEM_MAVLINK_SIGNAL: "mavlink_signal"}
TYPE_NAMES = {t: t.name.lower() for t in FailureType}


class FaultRefused(ValueError):
    """A fault this vehicle cannot inject.

    ``unsupported`` tells MAV_RESULT_UNSUPPORTED (a unit/type it cannot simulate) from
    DENIED (a bad value); ``field`` names the offending part (``unit``, ``type``, ``instance``).
    """

    def __init__(self, reason: str, *, unsupported: bool, field: str) -> None:
        super().__init__(reason)
        self.unsupported = unsupported
        self.field = field


@dataclass(frozen=True)
class Fault:
    """One failure-injection request (also a scenario ``faults:`` entry without its time).

    Attributes
    ----------
    unit : FailureUnit
    type : FailureType
    instance : int
        0 = every instance of the unit, 1… = motor / arm / sensor 1…
    """

    unit: FailureUnit
    type: FailureType
    instance: int = 0

    @property
    def instances(self) -> tuple[int, ...]:
        """The 1-based instances this fault touches."""
        n = SUPPORTED[self.unit][1]
        return tuple(range(1, n + 1)) if self.instance == 0 else (self.instance,)

    def describe(self) -> str:
        """``motor 2 off``, ``servo all stuck``, ``gyro garbage``, ``mavlink_signal ok``."""
        n = SUPPORTED[self.unit][1]
        who = UNIT_NAMES[self.unit]
        if n > 1:
            who += " all" if self.instance == 0 else f" {self.instance}"
        return f"{who} {TYPE_NAMES[self.type]}"


def make_fault(unit: float | int, failure_type: float | int, instance: float | int) -> Fault:
    """Validate ``MAV_CMD_INJECT_FAILURE`` params 1–3 into a :class:`Fault`.

    Raises
    ------
    FaultRefused
        ``unsupported=True`` for a unit or unit/type pair this vehicle cannot simulate,
        ``unsupported=False`` for a bad value (non-integer, instance out of range).
    """
    for field, what, v in (("unit", "param1 (unit)", unit), ("type", "param2 (type)", failure_type),
                           ("instance", "param3 (instance)", instance)):
        if (isinstance(v, bool) or not isinstance(v, (int, float)) or v != v
                or v in (float("inf"), float("-inf")) or v != int(v)):
            raise FaultRefused(f"INJECT_FAILURE {what} = {v!r} is not an integer", unsupported=False, field=field)
    try:
        u = FailureUnit(int(unit))
    except ValueError:
        raise FaultRefused(f"INJECT_FAILURE unit {int(unit)} is not simulated (supported: "
                           f"{', '.join(f'{x.name} {int(x)}' for x in FailureUnit)})", unsupported=True,
                           field="unit") from None
    types, n = SUPPORTED[u]
    try:
        t = FailureType(int(failure_type))
    except ValueError:
        t = None
    if t is None or t not in types:
        raise FaultRefused(f"INJECT_FAILURE type {int(failure_type)} is not simulated for {u.name} (supported: "
                           f"{', '.join(f'{x.name} {int(x)}' for x in sorted(types))})", unsupported=True,
                           field="type")
    i = int(instance)
    if not 0 <= i <= n:
        raise FaultRefused(f"INJECT_FAILURE instance {i} out of range for {u.name} (0 = all, 1..{n})",
                           unsupported=False, field="instance")
    return Fault(u, t, i)


def fault_from_names(unit: str, failure_type: str, instance: int) -> Fault:
    """A fault from scenario-file names (``motor``/``off``/``2``); raises FaultRefused."""
    by_unit = {v: k for k, v in UNIT_NAMES.items()}
    by_type = {v: k for k, v in TYPE_NAMES.items()}
    if unit not in by_unit:
        raise FaultRefused(f"unit {unit!r} is not one of {', '.join(sorted(by_unit))}", unsupported=True,
                           field="unit")
    if failure_type not in by_type:
        raise FaultRefused(f"type {failure_type!r} is not one of {', '.join(sorted(by_type))}", unsupported=True,
                           field="type")
    return make_fault(int(by_unit[unit]), int(by_type[failure_type]), instance)


def fault_log_line(fault: Fault, t_s: float) -> str:
    """The one line each fault event gets on stderr and in the log: ``fault: motor 2 off at t=12.34 s``."""
    return f"fault: {fault.describe()} at t={t_s:.2f} s"


__all__ = ["Fault", "FaultRefused", "FailureType", "FailureUnit", "SENSOR_UNITS", "SUPPORTED", "TYPE_NAMES",
           "UNIT_NAMES", "fault_from_names", "fault_log_line", "make_fault"]
