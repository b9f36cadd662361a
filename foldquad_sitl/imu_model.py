"""The IMU's errors: a Bosch BMI088 (gyro + accelerometer) at the geometric centre.

The plant gives the true rates and the true specific force at the GC (lever arm included,
:mod:`foldquad_sitl.lever_arm`); this module adds, per axis and independently:

    reading = clip(truth + turn-on bias + b(t) + white noise, ±range)

* **white noise** of the data sheet's noise density, σ = N·√f per sample at the output
  rate f (the HIL rate: one sample per control tick, the average over the tick as a
  sensor's low-pass and the driver's averaging give);
* **bias instability**: a first-order Gauss–Markov drift b(t) whose Allan-deviation peak
  equals the data sheet's bias stability (:mod:`foldquad_sitl.noise_processes`);
* **turn-on bias**: a constant per run (power-up), drawn once. The data sheet's
  zero-rate / zero-g offsets (±1 °/s, ±20 mg typ.) are what an *uncalibrated* part shows;
  a flight controller stores a calibration, and what is left after it is the offset's
  temperature drift over the difference between calibration and flight temperature
  (configured as 10 K);
* **range**: the part's full scale (±2000 °/s, ±24 g), where a real sensor clips.

Figures (BMI088 data sheet, Bosch Sensortec BST-BMI088-DS001, tables 1–2, entered as printed
there; the copies this project's tools could reach lacked the specification pages, so check
them against the PDF if a result depends on them; docs/estimation.md "Sensor models" says how
each became a configuration value):

========================  =====================  =========================================
quantity                  data sheet             configuration (configs/sitl.yaml, sitl.imu)
========================  =====================  =========================================
gyro noise density        0.014 °/s/√Hz          gyro_noise_density_rad_s_sqrt_hz 2.44e-4
gyro bias stability       2 °/h                  gyro_bias_instability_rad_s 9.7e-6
gyro offset over temp.    0.015 °/s/K            gyro_turn_on_bias_rad_s 2.6e-3 (10 K)
accel noise density       160 µg/√Hz (±3 g)      accel_noise_density_m_s2_sqrt_hz 1.57e-3
accel offset over temp.   0.2 mg/K               accel_turn_on_bias_m_s2 0.0196 (10 K)
accel bias instability    (not specified)        accel_bias_instability_m_s2 3.9e-4 (40 µg,
                                                 a typical MEMS figure: an assumption)
========================  =====================  =========================================

Randomness: one generator of its own (the SITL passes ``default_rng([seed, 6])``): the
turn-on biases and the initial drift states are drawn at construction, then 12 normal
draws per sample (6 drift steps, 6 white).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section
from foldquad_sitl.noise_processes import (DrawBlock, gauss_markov_coefficients, gauss_markov_sigma_for_instability,
                                           white_sigma)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ImuConfig:
    """The ``sitl.imu`` section (units in the names; defaults = the BMI088, see the module docstring).

    Attributes
    ----------
    part : str
        The modelled part (documentation only).
    gyro_noise_density_rad_s_sqrt_hz, accel_noise_density_m_s2_sqrt_hz : float
        White-noise densities.
    gyro_bias_instability_rad_s, accel_bias_instability_m_s2 : float
        Allan-deviation floor (bias stability) of the drifting bias.
    bias_correlation_time_s : float
        τ of the Gauss–Markov drift (its Allan deviation peaks at ≈ 1.9 τ).
    gyro_turn_on_bias_rad_s, accel_turn_on_bias_m_s2 : float
        1-σ per axis of the constant per-run offset.
    gyro_range_rad_s, accel_range_m_s2 : float
        Full scale: readings clip here.
    """

    part: str = "Bosch BMI088"
    gyro_noise_density_rad_s_sqrt_hz: float = 2.44e-4
    gyro_bias_instability_rad_s: float = 9.7e-6
    gyro_turn_on_bias_rad_s: float = 2.6e-3
    gyro_range_rad_s: float = 34.9
    accel_noise_density_m_s2_sqrt_hz: float = 1.57e-3
    accel_bias_instability_m_s2: float = 3.9e-4
    accel_turn_on_bias_m_s2: float = 0.0196
    accel_range_m_s2: float = 235.4
    bias_correlation_time_s: float = 100.0

    KEYS = ("part", "gyro_noise_density_rad_s_sqrt_hz", "gyro_bias_instability_rad_s", "gyro_turn_on_bias_rad_s",
            "gyro_range_rad_s", "accel_noise_density_m_s2_sqrt_hz", "accel_bias_instability_m_s2",
            "accel_turn_on_bias_m_s2", "accel_range_m_s2", "bias_correlation_time_s")

    @classmethod
    def from_section(cls, sec: Section) -> "ImuConfig":
        """Read ``sitl.imu`` (ConfigError names file, key and value; bounds far outside any MEMS part)."""
        sec.check_known(cls.KEYS)
        d = cls()
        return cls(
            part=sec.str("part", d.part),
            gyro_noise_density_rad_s_sqrt_hz=sec.float("gyro_noise_density_rad_s_sqrt_hz",
                                                       d.gyro_noise_density_rad_s_sqrt_hz, min=0.0, max=0.1),
            gyro_bias_instability_rad_s=sec.float("gyro_bias_instability_rad_s", d.gyro_bias_instability_rad_s,
                                                  min=0.0, max=0.1),
            gyro_turn_on_bias_rad_s=sec.float("gyro_turn_on_bias_rad_s", d.gyro_turn_on_bias_rad_s, min=0.0, max=0.5),
            gyro_range_rad_s=sec.float("gyro_range_rad_s", d.gyro_range_rad_s, min=1.0, max=100.0),
            accel_noise_density_m_s2_sqrt_hz=sec.float("accel_noise_density_m_s2_sqrt_hz",
                                                       d.accel_noise_density_m_s2_sqrt_hz, min=0.0, max=1.0),
            accel_bias_instability_m_s2=sec.float("accel_bias_instability_m_s2", d.accel_bias_instability_m_s2,
                                                  min=0.0, max=1.0),
            accel_turn_on_bias_m_s2=sec.float("accel_turn_on_bias_m_s2", d.accel_turn_on_bias_m_s2, min=0.0, max=2.0),
            # the plant's 6 N x 4 motors give at most ~2.5 g: a range below 4 g would clip flight
            accel_range_m_s2=sec.float("accel_range_m_s2", d.accel_range_m_s2, min=39.0, max=2000.0),
            bias_correlation_time_s=sec.float("bias_correlation_time_s", d.bias_correlation_time_s,
                                              min=0.0, min_exclusive=True, max=1e6),
        )


def _clip(v: float, r: float) -> float:
    return r if v > r else (-r if v < -r else v)


class ImuModel:
    """Per-run biases, the drift states and the generator; :meth:`measure` corrupts one sample.

    Parameters
    ----------
    config : ImuConfig
    rate_hz : float
        Output rate (one :meth:`measure` call per 1/rate_hz).
    rng : numpy.random.Generator
        Its own stream; the turn-on biases and the initial drifts are drawn at construction.
    """

    def __init__(self, config: ImuConfig, rate_hz: float, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        c = config
        d = rng.standard_normal(12).tolist()
        #: constant per run, FRD: gyro rad/s, accel m/s²
        self.gyro_turn_on_bias_rad_s: Vec3 = tuple(c.gyro_turn_on_bias_rad_s * x for x in d[0:3])   # type: ignore[assignment]
        self.accel_turn_on_bias_m_s2: Vec3 = tuple(c.accel_turn_on_bias_m_s2 * x for x in d[3:6])   # type: ignore[assignment]
        sg = gauss_markov_sigma_for_instability(c.gyro_bias_instability_rad_s)
        sa = gauss_markov_sigma_for_instability(c.accel_bias_instability_m_s2)
        # drifts start stationary: N(0, σ²)
        self.gyro_drift_rad_s = [sg * x for x in d[6:9]]
        self.accel_drift_m_s2 = [sa * x for x in d[9:12]]
        step = 1.0 / rate_hz
        self._phi_g, self._wg = gauss_markov_coefficients(step, sg, c.bias_correlation_time_s)
        self._phi_a, self._wa = gauss_markov_coefficients(step, sa, c.bias_correlation_time_s)
        self.gyro_white_rad_s = white_sigma(c.gyro_noise_density_rad_s_sqrt_hz, rate_hz)
        self.accel_white_m_s2 = white_sigma(c.accel_noise_density_m_s2_sqrt_hz, rate_hz)
        self._draws = DrawBlock(rng, 12)   # measure's 12 normals per sample (rng.standard_normal(12))

    def gyro_bias_rad_s(self) -> Vec3:
        """The gyro's total bias now (turn-on + drift), FRD, rad/s (the truth an estimator tracks)."""
        t, b = self.gyro_turn_on_bias_rad_s, self.gyro_drift_rad_s
        return (t[0] + b[0], t[1] + b[1], t[2] + b[2])

    def accel_bias_m_s2(self) -> Vec3:
        """The accelerometer's total bias now, FRD, m/s²."""
        t, b = self.accel_turn_on_bias_m_s2, self.accel_drift_m_s2
        return (t[0] + b[0], t[1] + b[1], t[2] + b[2])

    def measure(self, accel_frd_m_s2: Vec3, gyro_frd_rad_s: Vec3) -> tuple[Vec3, Vec3]:
        """One sample: (accelerometer m/s², gyro rad/s), FRD; the drifts advance one step first."""
        d = self._draws.take()
        bg, ba = self.gyro_drift_rad_s, self.accel_drift_m_s2
        pg, wg, pa, wa = self._phi_g, self._wg, self._phi_a, self._wa
        for i in range(3):
            bg[i] = pg * bg[i] + wg * d[i]
            ba[i] = pa * ba[i] + wa * d[3 + i]
        tg, ta = self.gyro_turn_on_bias_rad_s, self.accel_turn_on_bias_m_s2
        sg, sa = self.gyro_white_rad_s, self.accel_white_m_s2
        rg, ra = self.config.gyro_range_rad_s, self.config.accel_range_m_s2
        g, a = gyro_frd_rad_s, accel_frd_m_s2
        gyro = (_clip(g[0] + tg[0] + bg[0] + sg * d[6], rg), _clip(g[1] + tg[1] + bg[1] + sg * d[7], rg),
                _clip(g[2] + tg[2] + bg[2] + sg * d[8], rg))
        acc = (_clip(a[0] + ta[0] + ba[0] + sa * d[9], ra), _clip(a[1] + ta[1] + ba[1] + sa * d[10], ra),
               _clip(a[2] + ta[2] + ba[2] + sa * d[11], ra))
        return acc, gyro


__all__ = ["ImuConfig", "ImuModel"]
