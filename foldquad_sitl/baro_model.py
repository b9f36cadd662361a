"""The barometer's errors: a TE Connectivity MS5611-01BA03 (the Pixhawk family's barometer).

    pressure = truth + turn-on offset + d(t) + white noise;  altitude = ISA(pressure)

* **white noise**: the data sheet's RMS resolution at OSR 4096, 0.012 mbar (≈ 10 cm), per
  reading (one per HIL tick);
* **drift** d(t): a first-order Gauss–Markov process (σ 0.06 hPa ≈ 0.5 m, τ 300 s) for
  what moves a barometer's altitude in flight over minutes — the sensor's temperature,
  the weather, the propellers' pressure field; not a data-sheet figure: the size of the
  slow wander of a hovering PX4 vehicle's barometric altitude (an assumption);
* **turn-on offset**: the data sheet's absolute accuracy, ±1.5 mbar at 25 °C (≈ 12 m),
  constant per run; estimators reference the barometer to its first reading, so only
  its difference to GPS altitude shows it.

The pressure altitude is recomputed from the noisy pressure (both agree, as on a real
board). Randomness: its own generator (the SITL passes ``default_rng([seed, 7])``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section
from foldquad_sitl.noise_processes import DrawBlock, gauss_markov_coefficients


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA troposphere altitude (up) of a static pressure, m (inverse of the plant's formula)."""
    return (1.0 - (pressure_hpa / 1013.25) ** (1.0 / 5.25588)) / 2.25577e-5


@dataclass(frozen=True)
class BaroConfig:
    """The ``sitl.baro`` section (hPa = mbar).

    Attributes
    ----------
    part : str
        The modelled part (documentation only).
    noise_hpa : float
        White noise per reading, hPa.
    drift_hpa : float
        Stationary σ of the Gauss–Markov drift, hPa.
    drift_correlation_time_s : float
        Its correlation time, s.
    turn_on_offset_hpa : float
        1-σ of the constant per-run offset, hPa.
    temperature_c : float
        Air temperature reported, °C.
    """

    part: str = "TE MS5611-01BA03"
    noise_hpa: float = 0.012
    drift_hpa: float = 0.06
    drift_correlation_time_s: float = 300.0
    turn_on_offset_hpa: float = 1.5
    temperature_c: float = 15.0

    KEYS = ("part", "noise_hpa", "drift_hpa", "drift_correlation_time_s", "turn_on_offset_hpa", "temperature_c")

    @classmethod
    def from_section(cls, sec: Section) -> "BaroConfig":
        """Read ``sitl.baro`` (ConfigError names file, key and value)."""
        sec.check_known(cls.KEYS)
        d = cls()
        return cls(part=sec.str("part", d.part),
                   noise_hpa=sec.float("noise_hpa", d.noise_hpa, min=0.0, max=10.0),
                   drift_hpa=sec.float("drift_hpa", d.drift_hpa, min=0.0, max=10.0),
                   drift_correlation_time_s=sec.float("drift_correlation_time_s", d.drift_correlation_time_s,
                                                      min=0.0, min_exclusive=True, max=1e6),
                   turn_on_offset_hpa=sec.float("turn_on_offset_hpa", d.turn_on_offset_hpa, min=0.0, max=50.0),
                   temperature_c=sec.float("temperature_c", d.temperature_c, min=-60.0, max=60.0))


class BaroModel:
    """Offset, drift state and generator; :meth:`measure` corrupts one reading.

    Parameters
    ----------
    config : BaroConfig
    rate_hz : float
        Readings per second (one :meth:`measure` per 1/rate_hz).
    rng : numpy.random.Generator
        Its own stream; the offset and the initial drift are drawn at construction.
    """

    def __init__(self, config: BaroConfig, rate_hz: float, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        d = rng.standard_normal(2).tolist()
        self.turn_on_offset_hpa = config.turn_on_offset_hpa * d[0]
        self.drift_hpa = config.drift_hpa * d[1]
        self._phi, self._w = gauss_markov_coefficients(1.0 / rate_hz, config.drift_hpa,
                                                       config.drift_correlation_time_s)
        self._draws = DrawBlock(rng, 2)   # measure's 2 normals per reading

    def measure(self, pressure_hpa: float) -> tuple[float, float, float]:
        """(pressure hPa, pressure altitude m, temperature °C) for the true static pressure."""
        d = self._draws.take()
        self.drift_hpa = self._phi * self.drift_hpa + self._w * d[0]
        p = pressure_hpa + self.turn_on_offset_hpa + self.drift_hpa + self.config.noise_hpa * d[1]
        return p, pressure_altitude_m(p), self.config.temperature_c


__all__ = ["BaroConfig", "BaroModel", "pressure_altitude_m"]
