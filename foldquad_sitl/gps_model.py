"""The GNSS receiver: a u-blox NEO-M9N, sent as HIL_GPS at a few Hz with its latency.

    position = truth(GC) + e(t) + white noise;  velocity = truth + white noise

* **e(t)**: the slowly wandering error of a GNSS solution (satellite geometry, ionosphere,
  multipath), a first-order Gauss–Markov process per axis. Its stationary σ is the data
  sheet's horizontal accuracy, 1.5 m CEP → σ = CEP / 1.1774 = 1.27 m per horizontal axis
  (CEP of a circular normal = σ·√(2 ln 2)); vertical twice that (2.5 m: GNSS vertical errors
  are ~2× horizontal); τ 600 s (an assumption: such errors change over minutes to tens of
  minutes). It starts stationary, so a run starts 1.27 m (1 σ) off the truth, and over a
  60 s hover it moves by ≈ σ·√(2(1 − e^(−60/600))) = 0.55 m;
* **white noise**: the epoch-to-epoch scatter, 0.1 m horizontal, 0.2 m vertical (an
  assumption: small against e(t), as a receiver's output is smooth);
* **velocity**: the data sheet's velocity accuracy 0.05 m/s (horizontal, per axis), 0.1 m/s
  vertical, white;
* **eph / epv**: the receiver's own 1-σ accuracy, √(σ_e² + σ_white²) — what it would
  report (PX4 reads HIL_GPS eph/epv in cm as metres of accuracy);
* **latency**: the fix is sent ``latency_ms`` after its time of validity (the receiver's
  processing and the serial link; 110 ms, the EKF2_GPS_DELAY default PX4 tunes for u-blox
  receivers); ``time_usec`` carries the time of validity.

Randomness: its own generator (the SITL passes ``default_rng([seed, 8])``): 3 initial
drift draws at construction, then 9 draws per fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section
from foldquad_core.geo import HomePosition, ned_to_global
from foldquad_sitl.noise_processes import gauss_markov_coefficients

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class GpsConfig:
    """The ``sitl.gps`` section.

    Attributes
    ----------
    receiver : str
        The modelled receiver (documentation only).
    rate_hz : int
        Fixes per second (divides the HIL rate).
    latency_ms : float
        Time of validity → delivery (a multiple of the HIL tick, so it is exact in lockstep).
    horizontal_drift_m, vertical_drift_m : float
        Stationary σ of the Gauss–Markov position error per axis, m.
    drift_correlation_time_s : float
    horizontal_noise_m, vertical_noise_m : float
        White noise per fix and axis, m.
    horizontal_velocity_noise_m_s, vertical_velocity_noise_m_s : float
        White velocity noise per fix and axis, m/s.
    satellites_visible : int
    """

    receiver: str = "u-blox NEO-M9N"
    rate_hz: int = 10
    latency_ms: float = 110.0
    horizontal_drift_m: float = 1.27
    vertical_drift_m: float = 2.5
    drift_correlation_time_s: float = 600.0
    horizontal_noise_m: float = 0.1
    vertical_noise_m: float = 0.2
    horizontal_velocity_noise_m_s: float = 0.05
    vertical_velocity_noise_m_s: float = 0.1
    satellites_visible: int = 16

    KEYS = ("receiver", "rate_hz", "latency_ms", "horizontal_drift_m", "vertical_drift_m",
            "drift_correlation_time_s", "horizontal_noise_m", "vertical_noise_m",
            "horizontal_velocity_noise_m_s", "vertical_velocity_noise_m_s", "satellites_visible")

    @classmethod
    def from_section(cls, sec: Section) -> "GpsConfig":
        """Read ``sitl.gps`` (ConfigError names file, key and value; the rate and latency are
        checked against the HIL tick by the SITL's config loader)."""
        sec.check_known(cls.KEYS)
        d = cls()
        return cls(
            receiver=sec.str("receiver", d.receiver),
            rate_hz=sec.int("rate_hz", d.rate_hz, min=1, max=50),
            latency_ms=sec.float("latency_ms", d.latency_ms, min=0.0, max=2000.0),
            horizontal_drift_m=sec.float("horizontal_drift_m", d.horizontal_drift_m, min=0.0, max=100.0),
            vertical_drift_m=sec.float("vertical_drift_m", d.vertical_drift_m, min=0.0, max=100.0),
            drift_correlation_time_s=sec.float("drift_correlation_time_s", d.drift_correlation_time_s,
                                               min=0.0, min_exclusive=True, max=1e6),
            horizontal_noise_m=sec.float("horizontal_noise_m", d.horizontal_noise_m, min=0.0, max=100.0),
            vertical_noise_m=sec.float("vertical_noise_m", d.vertical_noise_m, min=0.0, max=100.0),
            horizontal_velocity_noise_m_s=sec.float("horizontal_velocity_noise_m_s",
                                                    d.horizontal_velocity_noise_m_s, min=0.0, max=10.0),
            vertical_velocity_noise_m_s=sec.float("vertical_velocity_noise_m_s", d.vertical_velocity_noise_m_s,
                                                  min=0.0, max=10.0),
            satellites_visible=sec.int("satellites_visible", d.satellites_visible, min=0, max=254),
        )

    @property
    def eph_m(self) -> float:
        """The 1-σ horizontal accuracy the receiver reports, m."""
        return math.hypot(self.horizontal_drift_m, self.horizontal_noise_m)

    @property
    def epv_m(self) -> float:
        """The 1-σ vertical accuracy the receiver reports, m."""
        return math.hypot(self.vertical_drift_m, self.vertical_noise_m)


@dataclass(frozen=True)
class GpsReading:
    """One fix as floats (the SITL's path; :class:`foldquad_core.messages.GpsFix` is the typed form)."""

    time_us: int
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    lat_deg: float
    lon_deg: float
    alt_m: float
    eph_m: float
    epv_m: float
    satellites_visible: int
    fix_type: int = 3


class GpsModel:
    """Drift state and generator; :meth:`measure` makes one fix.

    Parameters
    ----------
    config : GpsConfig
    home : HomePosition
        The NED origin the plant's positions are about.
    rng : numpy.random.Generator
        Its own stream; the initial drift is drawn at construction.
    """

    def __init__(self, config: GpsConfig, home: HomePosition, rng: np.random.Generator) -> None:
        self.config = config
        self.home = home
        self.rng = rng
        c = config
        d = rng.standard_normal(3).tolist()
        self._sd = (c.horizontal_drift_m, c.horizontal_drift_m, c.vertical_drift_m)
        #: the wandering position error now, NED, m (the truth an estimator cannot see)
        self.drift_ned_m = [self._sd[i] * d[i] for i in range(3)]
        step = 1.0 / c.rate_hz
        self._coef = [gauss_markov_coefficients(step, s, c.drift_correlation_time_s) for s in self._sd]
        self._white = (c.horizontal_noise_m, c.horizontal_noise_m, c.vertical_noise_m)
        self._vel = (c.horizontal_velocity_noise_m_s, c.horizontal_velocity_noise_m_s, c.vertical_velocity_noise_m_s)

    def measure(self, time_us: int, position_ned_m: Vec3, velocity_ned_m_s: Vec3) -> GpsReading:
        """The fix valid at ``time_us`` for the true GC position and velocity (the drift advances one fix)."""
        d = self.rng.standard_normal(9).tolist()
        e = self.drift_ned_m
        for i in range(3):
            phi, w = self._coef[i]
            e[i] = phi * e[i] + w * d[i]
        p = tuple(position_ned_m[i] + e[i] + self._white[i] * d[3 + i] for i in range(3))
        v = tuple(velocity_ned_m_s[i] + self._vel[i] * d[6 + i] for i in range(3))
        lat, lon, alt = ned_to_global(p[0], p[1], p[2], self.home)
        c = self.config
        return GpsReading(time_us, p, v, lat, lon, alt, c.eph_m, c.epv_m, c.satellites_visible)  # type: ignore[arg-type]


__all__ = ["GpsConfig", "GpsModel", "GpsReading"]
