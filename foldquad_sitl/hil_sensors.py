"""The magnetometer of HIL_SENSOR: the earth's field at home rotated into the body, a per-run
hard-iron bias and white noise.

The IMU and the barometer of the same message are :mod:`foldquad_sitl.imu_model` and
:mod:`foldquad_sitl.baro_model`; :mod:`foldquad_sitl.sensor_suite` samples them all. The
magnetometer keeps the stream it always had (``default_rng([seed, 2])``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section
from foldquad_sitl.baro_model import pressure_altitude_m  # noqa: F401 (re-exported: its old home)
from foldquad_sitl.noise_processes import DrawBlock


@dataclass(frozen=True)
class MagnetometerConfig:
    """The simulated magnetometer (the ``sitl.magnetometer`` section).

    Attributes
    ----------
    earth_field_ned_gauss : tuple of 3 float
        The earth's field at home, world NED, gauss (north, east, down). The default is
        the World Magnetic Model's field at PX4's default home (Zurich, 47.40° N 8.55° E,
        2025: declination ≈ +3°, inclination ≈ +63.6°, total ≈ 0.48 G), rounded.
    noise_gauss : float
        White noise per sample and axis, gauss.
    bias_gauss : float
        σ of the turn-on (hard-iron) bias per axis, drawn once per run, gauss.
    """

    earth_field_ned_gauss: tuple[float, float, float] = (0.2131, 0.0112, 0.4299)
    noise_gauss: float = 0.002
    bias_gauss: float = 0.005

    @classmethod
    def from_section(cls, sec: Section) -> "MagnetometerConfig":
        """Read ``earth_field_ned_gauss``, ``noise_gauss``, ``bias_gauss`` (ConfigError names the key)."""
        sec.check_known(("earth_field_ned_gauss", "noise_gauss", "bias_gauss"))
        d = cls()
        # the earth's field is 0.25..0.65 G everywhere; 2 G bounds any plausible entry
        field = sec.floats("earth_field_ned_gauss", 3, list(d.earth_field_ned_gauss), min=-2.0, max=2.0)
        if math.sqrt(sum(f * f for f in field)) < 0.05:
            raise sec.error("earth_field_ned_gauss", list(field),
                            "the earth's field is 0.25..0.65 gauss; |B| < 0.05 G gives no heading")
        return cls(earth_field_ned_gauss=(field[0], field[1], field[2]),
                   noise_gauss=sec.float("noise_gauss", d.noise_gauss, min=0.0, max=1.0),
                   bias_gauss=sec.float("bias_gauss", d.bias_gauss, min=0.0, max=1.0))


def body_field_gauss(field_ned_gauss: tuple[float, float, float],
                     q_wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The earth's field seen in the body frame, B_b = R(q)ᵀ B_n (pure).

    Parameters
    ----------
    field_ned_gauss : 3 floats, world NED, gauss
    q_wxyz : 4 floats, attitude body FRD → world NED (unit)

    Returns
    -------
    3 floats, body FRD, gauss
    """
    w, x, y, z = q_wxyz
    bn, be, bd = field_ned_gauss
    # columns of R(q) dotted with B_n (R maps body → world, so Rᵀ maps world → body)
    return ((1 - 2 * (y * y + z * z)) * bn + 2 * (x * y + w * z) * be + 2 * (x * z - w * y) * bd,
            2 * (x * y - w * z) * bn + (1 - 2 * (x * x + z * z)) * be + 2 * (y * z + w * x) * bd,
            2 * (x * z + w * y) * bn + 2 * (y * z - w * x) * be + (1 - 2 * (x * x + y * y)) * bd)


class MagnetometerModel:
    """Body-frame field plus a turn-on bias and white noise, per tick.

    Parameters
    ----------
    config : MagnetometerConfig
    rng : numpy.random.Generator
        Its own stream (the SITL passes ``default_rng([seed, 2])``): the other sensors'
        streams and the estimate stream ``seed`` are not touched by it. The bias is
        drawn from it at construction.
    """

    def __init__(self, config: MagnetometerConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.bias_gauss = tuple((config.bias_gauss * rng.standard_normal(3)).tolist())
        self._draws = DrawBlock(rng, 3)   # measure's 3 normals per reading (none when noise_gauss is 0)

    def measure(self, q_wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """Magnetometer reading for the true attitude ``q_wxyz``, body FRD, gauss."""
        b = body_field_gauss(self.config.earth_field_ned_gauss, q_wxyz)
        s = self.config.noise_gauss
        bias = self.bias_gauss
        if s == 0.0:
            return (b[0] + bias[0], b[1] + bias[1], b[2] + bias[2])
        d = self._draws.take()
        return (b[0] + bias[0] + s * d[0], b[1] + bias[1] + s * d[1], b[2] + bias[2] + s * d[2])


__all__ = ["MagnetometerConfig", "MagnetometerModel", "body_field_gauss"]
