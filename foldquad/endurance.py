"""Hover endurance per formation: the airframe's hover thrusts through the SITL's battery model.

``foldquad endurance`` prints, for each formation, the hover thrusts of the *true*
airframe (:func:`foldquad_core.geometry.hover_thrusts_n`), the rotor power by momentum
theory (Σ T^1.5, :func:`foldquad_sitl.battery.rotor_induced_power_w`), the electrical power
and pack current at full charge, and the hover time from ``initial_charge`` to the
battery's cut-off and to a remaining charge (default ``BAT_CRIT_THR`` = 7 %, where the
default ``COM_LOW_BAT_ACT`` returns). The figures in README.md come from this command.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from foldquad_core.airframe import Airframe, formation_angles
from foldquad_core.geometry import hover_thrusts_n
from foldquad_sitl.battery import (Battery, BatteryConfig, electrical_power_w, hover_endurance_s,
                                   open_circuit_voltage_v, pack_current_a)


@dataclass(frozen=True)
class FormationEndurance:
    """Hover figures of one formation (SI units)."""

    formation: str
    hover_thrusts_n: tuple[float, ...]
    sum_t_1_5: float
    power_w: float
    current_a: float
    endurance_s: float
    to_threshold_s: float


def _time_to_charge(thrusts, config: BatteryConfig, remaining: float, dt_s: float) -> float:
    b = Battery(config)
    t = 0.0
    while b.state_of_charge > remaining and not b.depleted:
        b.update(thrusts, True, dt_s)
        t += dt_s
    return t


def formation_endurance(airframe: Airframe, config: BatteryConfig, *, threshold: float = 0.07,
                        dt_s: float = 0.1) -> list[FormationEndurance]:
    """The hover figures of every formation of ``airframe`` on the pack ``config``."""
    out = []
    for f in airframe.formations:
        th = [float(v) for v in hover_thrusts_n(formation_angles(airframe, f.name), airframe)]
        p = electrical_power_w(th, config)
        i = pack_current_a(p, open_circuit_voltage_v(config.initial_charge, config.cells),
                           config.internal_resistance_ohm)
        out.append(FormationEndurance(f.name, tuple(th), float(np.sum(np.power(th, 1.5))), p,
                                      float("nan") if i is None else i, hover_endurance_s(th, config, dt_s),
                                      _time_to_charge(th, config, threshold, dt_s)))
    return out


def report(rows: list[FormationEndurance], config: BatteryConfig, threshold: float) -> str:
    """The printed table (one line per formation, T relative to X)."""
    base = next((r for r in rows if r.formation == "X"), rows[0])
    lines = [f"battery: {config.cells}S {config.capacity_mah:g} mAh, {1000 * config.internal_resistance_ohm:g} mOhm, "
             f"rotor r {config.rotor_radius_m} m, FM {config.figure_of_merit}, drive {config.drive_efficiency}, "
             f"avionics {config.avionics_power_w} W, from {100 * config.initial_charge:g} %",
             "formation  hover thrusts (N)          sum T^1.5  power W  current A  hover to cut-off  "
             f"to {100 * threshold:g} %   vs {base.formation}"]
    for r in rows:
        lines.append(f"{r.formation:<9}  {' '.join(f'{t:.3f}' for t in r.hover_thrusts_n):<25}  {r.sum_t_1_5:9.3f}  "
                     f"{r.power_w:7.1f}  {r.current_a:9.2f}  {r.endurance_s / 60:9.2f} min  "
                     f"{r.to_threshold_s / 60:6.2f} min  {100 * (r.endurance_s / base.endurance_s - 1):+6.1f} %")
    return "\n".join(lines)


def with_charge(config: BatteryConfig, initial_charge: float | None) -> BatteryConfig:
    return config if initial_charge is None else replace(config, initial_charge=initial_charge)


__all__ = ["FormationEndurance", "formation_endurance", "report", "with_charge"]
