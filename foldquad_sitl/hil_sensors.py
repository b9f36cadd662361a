"""IMU, barometer and magnetometer errors for HIL_SENSOR: white noise plus a per-run turn-on bias.

The plant gives an ideal sample (:meth:`foldquad_sitl.simulator.Simulator.imu`); this
module adds what a real MEMS IMU and barometer add. The controller of this project flies
on ODOMETRY, so these errors only shape what HIL_SENSOR carries (for logs, a future
estimator and outside tools).

Randomness comes from a ``numpy.random.Generator`` passed in by the caller. The SITL
gives it a stream of its own (not the estimate-noise stream), so enabling sensor noise
does not change the noise draws of the state estimate: a MAVLink run stays comparable
with ``foldquad sim`` of the same seed. The magnetometer has a third stream of its own
(:class:`MagnetometerModel`), so adding it left the IMU and baro draws unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section
from foldquad_core.messages import ImuSample


@dataclass(frozen=True)
class SensorNoise:
    """1-σ errors of the simulated sensors.

    Attributes
    ----------
    accel_noise_m_s2 : float
        White noise per sample and axis, m/s².
    accel_bias_m_s2 : float
        σ of the constant turn-on bias per axis (drawn once per run), m/s².
    gyro_noise_rad_s : float
        White noise per sample and axis, rad/s.
    gyro_bias_rad_s : float
        σ of the turn-on gyro bias per axis, rad/s.
    baro_noise_hpa : float
        White noise on the static pressure, hPa (the pressure altitude is derived from
        the noisy pressure, so both agree).
    baro_bias_hpa : float
        σ of the turn-on pressure offset, hPa.
    temperature_c : float
        Air temperature reported, °C.
    """

    accel_noise_m_s2: float = 0.0
    accel_bias_m_s2: float = 0.0
    gyro_noise_rad_s: float = 0.0
    gyro_bias_rad_s: float = 0.0
    baro_noise_hpa: float = 0.0
    baro_bias_hpa: float = 0.0
    temperature_c: float = 15.0

    @classmethod
    def from_section(cls, sec: Section) -> "SensorNoise":
        """Read the ``sensors`` section (ConfigError names file, key and value)."""
        keys = ("accel_noise_m_s2", "accel_bias_m_s2", "gyro_noise_rad_s", "gyro_bias_rad_s",
                "baro_noise_hpa", "baro_bias_hpa", "temperature_c")
        sec.check_known(keys)
        return cls(
            accel_noise_m_s2=sec.float("accel_noise_m_s2", 0.0, min=0.0, max=10.0),
            accel_bias_m_s2=sec.float("accel_bias_m_s2", 0.0, min=0.0, max=10.0),
            gyro_noise_rad_s=sec.float("gyro_noise_rad_s", 0.0, min=0.0, max=1.0),
            gyro_bias_rad_s=sec.float("gyro_bias_rad_s", 0.0, min=0.0, max=1.0),
            baro_noise_hpa=sec.float("baro_noise_hpa", 0.0, min=0.0, max=10.0),
            baro_bias_hpa=sec.float("baro_bias_hpa", 0.0, min=0.0, max=50.0),
            temperature_c=sec.float("temperature_c", 15.0, min=-60.0, max=60.0),
        )


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA troposphere altitude (up) of a static pressure, m (inverse of the plant's formula)."""
    return (1.0 - (pressure_hpa / 1013.25) ** (1.0 / 5.25588)) / 2.25577e-5


def corrupt_sample(ideal: ImuSample, noise: SensorNoise, accel_bias_m_s2: np.ndarray,
                   gyro_bias_rad_s: np.ndarray, baro_bias_hpa: float, draws: np.ndarray) -> ImuSample:
    """Add bias and white noise to an ideal sample (pure).

    Parameters
    ----------
    ideal : ImuSample
        Ideal specific force (FRD, m/s²), rates (FRD, rad/s), pressure (hPa).
    noise : SensorNoise
    accel_bias_m_s2, gyro_bias_rad_s : ndarray, shape (3,)
        Turn-on biases, FRD.
    baro_bias_hpa : float
    draws : ndarray, shape (7,)
        Standard-normal draws: accel x y z, gyro x y z, pressure.

    Returns
    -------
    ImuSample
        Same time stamp; pressure altitude recomputed from the noisy pressure.
    """
    acc = ideal.accel_frd_m_s2 + accel_bias_m_s2 + noise.accel_noise_m_s2 * draws[0:3]
    gyr = ideal.gyro_frd_rad_s + gyro_bias_rad_s + noise.gyro_noise_rad_s * draws[3:6]
    p = ideal.abs_pressure_hpa + baro_bias_hpa + noise.baro_noise_hpa * float(draws[6])
    alt = ideal.pressure_alt_m if p == ideal.abs_pressure_hpa else pressure_altitude_m(p)
    return ImuSample(ideal.time_us, acc, gyr, float(p), float(alt), noise.temperature_c)


class HilSensorModel:
    """Holds the per-run biases and the generator; :meth:`measure` corrupts one sample.

    Parameters
    ----------
    noise : SensorNoise
    rng : numpy.random.Generator
        Seeded by the caller; the biases are drawn from it at construction.
    """

    def __init__(self, noise: SensorNoise, rng: np.random.Generator) -> None:
        self.noise = noise
        self.rng = rng
        self.accel_bias_m_s2 = noise.accel_bias_m_s2 * rng.standard_normal(3)
        self.gyro_bias_rad_s = noise.gyro_bias_rad_s * rng.standard_normal(3)
        self.baro_bias_hpa = float(noise.baro_bias_hpa * rng.standard_normal())
        self._bias_floats = (tuple(self.accel_bias_m_s2.tolist()), tuple(self.gyro_bias_rad_s.tolist()))
        self._silent = (noise.accel_noise_m_s2 == noise.accel_bias_m_s2 == noise.gyro_noise_rad_s
                        == noise.gyro_bias_rad_s == noise.baro_noise_hpa == noise.baro_bias_hpa == 0.0)

    def measure(self, ideal: ImuSample) -> ImuSample:
        """The sample HIL_SENSOR carries for this tick."""
        if self._silent:
            return ImuSample(ideal.time_us, ideal.accel_frd_m_s2, ideal.gyro_frd_rad_s,
                             ideal.abs_pressure_hpa, ideal.pressure_alt_m, self.noise.temperature_c)
        return corrupt_sample(ideal, self.noise, self.accel_bias_m_s2, self.gyro_bias_rad_s,
                              self.baro_bias_hpa, self.rng.standard_normal(7))

    def measure_floats(self, accel_frd_m_s2: tuple[float, float, float],
                       gyro_frd_rad_s: tuple[float, float, float], abs_pressure_hpa: float,
                       pressure_alt_m: float) -> tuple:
        """:meth:`measure` on plain floats (the SITL's per-tick path).

        The same draws and the same float operations as :func:`corrupt_sample` (tested
        equal), without the 3-element arrays.

        Returns
        -------
        (accel (3), gyro (3), abs_pressure_hpa, pressure_alt_m, temperature_c)
        """
        nz = self.noise
        if self._silent:
            return accel_frd_m_s2, gyro_frd_rad_s, abs_pressure_hpa, pressure_alt_m, nz.temperature_c
        d = self.rng.standard_normal(7).tolist()
        ab, gb = self._bias_floats
        sa, sg = nz.accel_noise_m_s2, nz.gyro_noise_rad_s
        a, g = accel_frd_m_s2, gyro_frd_rad_s
        acc = (a[0] + ab[0] + sa * d[0], a[1] + ab[1] + sa * d[1], a[2] + ab[2] + sa * d[2])
        gyr = (g[0] + gb[0] + sg * d[3], g[1] + gb[1] + sg * d[4], g[2] + gb[2] + sg * d[5])
        p = abs_pressure_hpa + self.baro_bias_hpa + nz.baro_noise_hpa * d[6]
        alt = pressure_alt_m if p == abs_pressure_hpa else pressure_altitude_m(p)
        return acc, gyr, p, alt, nz.temperature_c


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
        Its own stream (the SITL passes ``default_rng([seed, 2])``): the IMU/baro stream
        ``[seed, 1]`` and the estimate stream ``seed`` are not touched by it. The bias is
        drawn from it at construction.
    """

    def __init__(self, config: MagnetometerConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.bias_gauss = tuple((config.bias_gauss * rng.standard_normal(3)).tolist())

    def measure(self, q_wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """Magnetometer reading for the true attitude ``q_wxyz``, body FRD, gauss."""
        b = body_field_gauss(self.config.earth_field_ned_gauss, q_wxyz)
        s = self.config.noise_gauss
        bias = self.bias_gauss
        if s == 0.0:
            return (b[0] + bias[0], b[1] + bias[1], b[2] + bias[2])
        d = self.rng.standard_normal(3).tolist()
        return (b[0] + bias[0] + s * d[0], b[1] + bias[1] + s * d[1], b[2] + bias[2] + s * d[2])


__all__ = ["SensorNoise", "HilSensorModel", "MagnetometerConfig", "MagnetometerModel", "body_field_gauss",
           "corrupt_sample", "pressure_altitude_m"]
