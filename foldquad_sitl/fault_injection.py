"""Injected faults, applied where the hardware would fail: motors, arm servos, sensors.

Faults reach the SITL two ways, both turned into :class:`~foldquad_core.faults.Fault`:

* from the controller, which received ``MAV_CMD_INJECT_FAILURE`` from a ground station
  and forwards it on the HIL link as a COMMAND_LONG (docs/mavlink.md, "Failure injection");
* from the scenario file's ``faults:`` list, at their simulation times.

What each fault does (docs/failsafes.md has the table):

* motor OFF — the ESC stops: the motor spins down with its lag and ignores commands;
* servo STUCK — the arm keeps the angle it had at the injection; SLOW — it moves at
  ``servo_slow_fraction`` × the rate limit;
* sensor OFF — its HIL_SENSOR fields are sent as 0.0 with their ``fields_updated`` bits
  clear; STUCK — the reading at the injection is repeated; GARBAGE — uniform noise over
  the sensor's full range; WRONG — plausible but wrong: gyro, accel and mag read as if
  the sensor were mounted turned 90° about body z, the barometer reads
  ``WRONG_BARO_OFFSET_HPA`` high (≈ 100 m low);
* OK clears the unit's faults (all instances, or the one named).

The controller is never told what happened: it sees only the measurements (motor
thrusts and arm angles in ACTUATOR_OUTPUT_STATUS, HIL_SENSOR) change.

Randomness for GARBAGE comes from its own generator (the SITL passes
``default_rng([seed, 3])``): no other noise stream moves when a fault is injected.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from foldquad_core.faults import Fault, FailureType, FailureUnit, SENSOR_UNITS, fault_log_line
from foldquad_core.scenario import ScheduledFault
from foldquad_sitl.baro_model import pressure_altitude_m
from foldquad_sitl.simulator import Simulator

#: Full-scale ranges used by GARBAGE (typical MEMS parts: ±2000 °/s, ±16 g, ±4 G; a
#: barometer's 300–1100 hPa).
GARBAGE_GYRO_RAD_S = 34.9
GARBAGE_ACCEL_M_S2 = 156.9
GARBAGE_MAG_GAUSS = 4.0
GARBAGE_BARO_HPA = (300.0, 1100.0)
#: WRONG barometer: +12 hPa reads ≈ 100 m lower at sea level (ISA, 8.3 m/hPa).
WRONG_BARO_OFFSET_HPA = 12.0

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class FaultConfig:
    """The ``sitl.faults`` section.

    Attributes
    ----------
    servo_slow_fraction : float
        Rate of a SLOW servo as a fraction of the healthy rate limit, in (0, 1).
    """

    servo_slow_fraction: float = 0.05


def _turned(v: Vec3) -> Vec3:
    """A vector read by a sensor mounted turned +90° about body z (x → y, y → −x)."""
    return (v[1], -v[0], v[2])


class SensorFaults:
    """Per-sensor fault mode and the held (STUCK) readings; :meth:`apply` corrupts one tick.

    Parameters
    ----------
    rng : numpy.random.Generator
        GARBAGE draws only.
    """

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.mode: dict[FailureUnit, FailureType] = {}
        self._held: dict[FailureUnit, tuple] = {}

    @property
    def active(self) -> bool:
        return bool(self.mode)

    def set(self, unit: FailureUnit, ftype: FailureType) -> None:
        self._held.pop(unit, None)
        if ftype is FailureType.OK:
            self.mode.pop(unit, None)
        else:
            self.mode[unit] = ftype

    def _one(self, unit: FailureUnit, value: tuple, garbage: Callable[[], tuple],
             wrong: Callable[[tuple], tuple]) -> tuple | None:
        m = self.mode.get(unit)
        if m is None:
            return value
        if m is FailureType.OFF:
            return None
        if m is FailureType.STUCK:
            return self._held.setdefault(unit, value)
        if m is FailureType.GARBAGE:
            return garbage()
        return wrong(value)

    def apply(self, acc: Vec3, gyro: Vec3, mag: Vec3, baro: tuple[float, float]
              ) -> tuple[Vec3 | None, Vec3 | None, Vec3 | None, tuple[float, float] | None]:
        """(accel, gyro, mag, (pressure hPa, pressure altitude m)) as the faulty sensors read
        them; None = the sensor is OFF (its fields are not updated)."""
        if not self.mode:
            return acc, gyro, mag, baro
        u = self.rng.uniform

        def vec(r: float) -> Callable[[], tuple]:
            return lambda: tuple(u(-r, r, 3).tolist())

        def baro_garbage() -> tuple[float, float]:
            p = float(u(*GARBAGE_BARO_HPA))
            return (p, pressure_altitude_m(p))

        def baro_wrong(v: tuple) -> tuple[float, float]:
            p = v[0] + WRONG_BARO_OFFSET_HPA
            return (p, pressure_altitude_m(p))

        return (self._one(FailureUnit.SENSOR_ACCEL, acc, vec(GARBAGE_ACCEL_M_S2), _turned),
                self._one(FailureUnit.SENSOR_GYRO, gyro, vec(GARBAGE_GYRO_RAD_S), _turned),
                self._one(FailureUnit.SENSOR_MAG, mag, vec(GARBAGE_MAG_GAUSS), _turned),
                self._one(FailureUnit.SENSOR_BARO, baro, baro_garbage, baro_wrong))


class SitlFaults:
    """Applies faults to the plant and the sensors, from the controller or from a schedule.

    Parameters
    ----------
    sim : Simulator
    config : FaultConfig
    schedule : sequence of ScheduledFault
        The scenario's ``faults:`` (sorted by time).
    rng : numpy.random.Generator
        For GARBAGE readings.
    log : callable
        Gets each fault event's line (``fault: motor 2 off at t=12.34 s``).
    """

    def __init__(self, sim: Simulator, config: FaultConfig, schedule: Sequence[ScheduledFault],
                 rng: np.random.Generator, log: Callable[[str], None]) -> None:
        self.sim = sim
        self.config = config
        self.schedule = list(schedule)
        self.sensors = SensorFaults(rng)
        self.log = log
        self.events: list[dict] = []

    def due(self, t_s: float) -> None:
        """Inject every scheduled fault whose time has come (call once per tick)."""
        while self.schedule and self.schedule[0].time_s <= t_s + 1e-9:
            self.inject(self.schedule.pop(0).fault, t_s, "scenario")

    def inject(self, fault: Fault, t_s: float, source: str) -> None:
        """Apply ``fault`` now; one log line."""
        sim = self.sim
        if fault.unit is FailureUnit.SYSTEM_MOTOR:
            for i in fault.instances:
                sim.set_motor_failed(i - 1, fault.type is FailureType.OFF)
        elif fault.unit is FailureUnit.SYSTEM_SERVO:
            for i in fault.instances:
                sim.set_servo_stuck(i - 1, fault.type is FailureType.STUCK)
                sim.set_servo_rate_scale(i - 1, self.config.servo_slow_fraction
                                         if fault.type is FailureType.SLOW else 1.0)
        elif fault.unit in SENSOR_UNITS:
            self.sensors.set(fault.unit, fault.type)
        else:
            # SYSTEM_MAVLINK_SIGNAL belongs to the controller's ground-station link
            self.log(f"fault: {fault.describe()} ignored at t={t_s:.2f} s (not a SITL fault)")
            return
        self.events.append({"t_s": round(t_s, 6), "fault": fault.describe(), "source": source})
        self.log(fault_log_line(fault, t_s) + f" ({source})")


__all__ = ["FaultConfig", "GARBAGE_ACCEL_M_S2", "GARBAGE_BARO_HPA", "GARBAGE_GYRO_RAD_S", "GARBAGE_MAG_GAUSS",
           "SensorFaults", "SitlFaults", "WRONG_BARO_OFFSET_HPA"]
