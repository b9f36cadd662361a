"""The flight battery: rotor power by momentum theory, a LiPo pack with internal resistance.

Pure functions plus one small state holder (:class:`Battery`). The SITL advances it once
per HIL tick from the motors' *actual* thrusts; it never changes the flight unless the
pack is depleted (then the ESCs lose power and the motors spin down).

Model
-----
* Hover (induced) power of one rotor, momentum theory with a figure of merit FM::

      P_i = T^1.5 / (FM · sqrt(2 ρ A)),    A = π r²

  The sum over the rotors is what the formation costs: at equal total thrust, unequal
  thrusts cost more, since T^1.5 is convex (T formation, 2 × 3.5 N + 2 × 1.4 N:
  Σ T^1.5 = 16.41 N^1.5 against 15.34 N^1.5 for X, 4 × 2.45 N: +7 %).
* Electrical power = Σ P_i / η_drive (motor and ESC efficiency) + avionics power.
* Pack: ``cells`` LiPo cells in series; open-circuit voltage per cell from a piecewise
  linear curve of the state of charge (:data:`LIPO_OCV_CURVE`); terminal voltage
  V = E − I·R. The current that delivers the power P solves V·I = P::

      I = (E − sqrt(E² − 4 R P)) / (2 R)

  If E² < 4 R P the pack cannot deliver the power (brown-out): the battery is depleted.
* Charge is counted in mAh; depleted when the state of charge reaches 0 or the loaded
  voltage falls under ``cutoff_v_per_cell`` (the ESCs' low-voltage cut-off).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from foldquad_core.config import Section
from foldquad_core.tunables import read_section, tunable, validate
from foldquad_core.messages import BatteryStatus

#: Open-circuit voltage of one LiPo cell against the state of charge (fraction, V): a
#: typical discharge curve (4.20 V full, a plateau near 3.7–3.8 V, a knee under 10 %).
LIPO_OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.00, 3.27), (0.05, 3.61), (0.10, 3.69), (0.15, 3.71), (0.20, 3.73), (0.30, 3.77), (0.40, 3.79),
    (0.50, 3.82), (0.60, 3.87), (0.70, 3.93), (0.80, 4.00), (0.90, 4.08), (1.00, 4.20))

#: Sea-level air density of the ISA, kg/m³.
AIR_DENSITY_KG_M3 = 1.225


@dataclass(frozen=True)
class BatteryConfig:
    """The ``sitl.battery`` section of ``configs/sitl.yaml``.

    Attributes
    ----------
    cells : int
        LiPo cells in series (3 = a 3S pack, 11.1 V nominal).
    capacity_mah : float
        Rated capacity, mAh.
    internal_resistance_ohm : float
        Pack internal resistance (all cells and leads), Ω.
    initial_charge : float
        State of charge at start-up, fraction in (0, 1].
    cutoff_v_per_cell : float
        Loaded cell voltage at which the ESCs cut the motors (low-voltage cut-off), V.
    rotor_radius_m : float
        Propeller radius (disc area A = π r²), m.
    figure_of_merit : float
        Rotor FM (ideal induced power / actual), in (0, 1].
    drive_efficiency : float
        Motor × ESC efficiency, mechanical / electrical power, in (0, 1].
    avionics_power_w : float
        Flight computer, receiver, servos at rest, W (drawn armed or not).
    status_rate_hz : int
        BATTERY_STATUS rate on the HIL link; divides the HIL tick rate.
    """

    cells: int = tunable(3, unit="", min=1, max=14, description="LiPo cells in series")
    capacity_mah: float = tunable(2200.0, unit="mAh", min=0.0, min_exclusive=True, max=1e6,
                                  description="rated capacity")
    internal_resistance_ohm: float = tunable(0.045, unit="Ohm", min=0.0, max=10.0,
                                             description="pack internal resistance (cells and leads)")
    initial_charge: float = tunable(1.0, unit="", min=0.0, min_exclusive=True, max=1.0,
                                    description="state of charge at start-up")
    cutoff_v_per_cell: float = tunable(3.0, unit="V", min=0.0, max=LIPO_OCV_CURVE[-1][1],
                                       description="ESC low-voltage cut-off, per cell under load")
    rotor_radius_m: float = tunable(0.0635, unit="m", min=0.001, max=2.0, description="propeller radius")
    figure_of_merit: float = tunable(0.65, unit="", min=0.0, min_exclusive=True, max=1.0,
                                     description="rotor figure of merit")
    drive_efficiency: float = tunable(0.8, unit="", min=0.0, min_exclusive=True, max=1.0,
                                      description="motor x ESC efficiency")
    avionics_power_w: float = tunable(2.0, unit="W", min=0.0, max=1e4, description="power drawn armed or not")
    status_rate_hz: int = tunable(10, unit="Hz", min=1, max=10_000, description="BATTERY_STATUS rate on the HIL link")

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_section(cls, sec: Section) -> "BatteryConfig":
        """Read and validate the section (ConfigError naming the file, key and value)."""
        return cls(**read_section(cls, sec))


# --------------------------------------------------------------------------------------
# Pure physics
# --------------------------------------------------------------------------------------
def rotor_induced_power_w(thrust_n: float, rotor_radius_m: float, figure_of_merit: float,
                          air_density_kg_m3: float = AIR_DENSITY_KG_M3) -> float:
    """Hover power of one rotor by momentum theory: T^1.5 / (FM · sqrt(2 ρ π r²)), W (0 for T ≤ 0)."""
    if thrust_n <= 0.0:
        return 0.0
    area = math.pi * rotor_radius_m * rotor_radius_m
    return thrust_n ** 1.5 / (figure_of_merit * math.sqrt(2.0 * air_density_kg_m3 * area))


def electrical_power_w(motor_thrust_n: Sequence[float], config: BatteryConfig, armed: bool = True) -> float:
    """Power drawn from the pack for these motor thrusts, W (avionics included)."""
    p = config.avionics_power_w
    if armed:
        mech = sum(rotor_induced_power_w(float(t), config.rotor_radius_m, config.figure_of_merit)
                   for t in motor_thrust_n)
        p += mech / config.drive_efficiency
    return p


def open_circuit_voltage_v(state_of_charge: float, cells: int) -> float:
    """Pack open-circuit voltage at a state of charge in [0, 1] (clamped), V."""
    s = min(1.0, max(0.0, state_of_charge))
    curve = LIPO_OCV_CURVE
    for (s0, v0), (s1, v1) in zip(curve, curve[1:]):
        if s <= s1:
            return cells * (v0 + (v1 - v0) * (s - s0) / (s1 - s0))
    return cells * curve[-1][1]   # pragma: no cover - s <= 1 is always inside the table


def pack_current_a(power_w: float, ocv_v: float, resistance_ohm: float) -> float | None:
    """Current that delivers ``power_w`` from a source E = ``ocv_v`` behind R, A; None if it cannot.

    V·I = P with V = E − I R → the smaller root I = (E − sqrt(E² − 4RP)) / 2R
    (I = P / E for R = 0).
    """
    if power_w <= 0.0:
        return 0.0
    if resistance_ohm <= 0.0:
        return power_w / ocv_v if ocv_v > 0.0 else None
    disc = ocv_v * ocv_v - 4.0 * resistance_ohm * power_w
    if disc < 0.0:
        return None
    return (ocv_v - math.sqrt(disc)) / (2.0 * resistance_ohm)


def hover_endurance_s(motor_thrust_n: Sequence[float], config: BatteryConfig, dt_s: float = 1.0) -> float:
    """Time to depletion holding these thrusts from ``initial_charge``, s (integrated at ``dt_s``)."""
    b = Battery(config)
    t = 0.0
    while not b.depleted:
        b.update(motor_thrust_n, True, dt_s)
        t += dt_s
        if t > 1e7:   # a draw below the avionics' cannot empty the pack in any sensible time
            return math.inf
    return t


# --------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------
class Battery:
    """The pack's state of charge, advanced by :meth:`update` (one call per HIL tick)."""

    def __init__(self, config: BatteryConfig) -> None:
        self.config = config
        self.consumed_mah = config.capacity_mah * (1.0 - config.initial_charge)
        self._start_mah = self.consumed_mah
        self.energy_consumed_j = 0.0
        self.depleted = False
        self.current_a = 0.0
        self.voltage_v = open_circuit_voltage_v(config.initial_charge, config.cells)

    @property
    def state_of_charge(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.config.capacity_mah)

    def update(self, motor_thrust_n: Sequence[float], armed: bool, dt_s: float) -> None:
        """Draw the power of these thrusts for ``dt_s`` seconds."""
        c = self.config
        if self.depleted:
            self.current_a = 0.0
            self.voltage_v = open_circuit_voltage_v(self.state_of_charge, c.cells)
            return
        power = electrical_power_w(motor_thrust_n, c, armed)
        ocv = open_circuit_voltage_v(self.state_of_charge, c.cells)
        current = pack_current_a(power, ocv, c.internal_resistance_ohm)
        if current is None:           # more power than the pack can give: brown-out
            self.depleted = True
            self.current_a = 0.0
            self.voltage_v = ocv
            return
        self.current_a = current
        self.voltage_v = ocv - current * c.internal_resistance_ohm
        self.consumed_mah += current * dt_s / 3.6      # A·s → mAh
        self.energy_consumed_j += self.voltage_v * current * dt_s
        if self.state_of_charge <= 0.0 or self.voltage_v < c.cutoff_v_per_cell * c.cells:
            self.depleted = True

    def reading(self, time_us: int) -> BatteryStatus:
        """The monitor's measurement now (for BATTERY_STATUS)."""
        return BatteryStatus(int(time_us), self.voltage_v, self.current_a, self.consumed_mah - self._start_mah,
                             self.energy_consumed_j, self.state_of_charge, self.config.cells)


__all__ = ["AIR_DENSITY_KG_M3", "Battery", "BatteryConfig", "LIPO_OCV_CURVE",
           "electrical_power_w", "hover_endurance_s", "open_circuit_voltage_v", "pack_current_a",
           "rotor_induced_power_w"]
