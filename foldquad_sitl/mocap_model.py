"""The motion-capture system: the body's pose at 100 Hz with millimetre noise and its latency.

An indoor optical system (Vicon / OptiTrack class) tracks markers on the body and reports
the pose of the body frame (origin at the GC): position NED and attitude. Per pose:

* position: truth + white noise, 1 mm per axis (such systems quote sub-millimetre to
  millimetre noise for a calibrated volume; 1 mm is the conservative end);
* attitude: truth rotated by a small body-frame error, white, 0.1° per axis;
* **latency**: the pose reaches the vehicle ``latency_ms`` after the exposure (camera
  processing + the radio link to the vehicle; 10 ms); the message carries the time of
  validity.

Sent as VISION_POSITION_ESTIMATE (102), the external-vision message PX4's EKF2 fuses
(``vehicle_visual_odometry``), distinct from the truth ODOMETRY the ``truth`` estimator
flies on. Randomness: its own generator (the SITL passes ``default_rng([seed, 9])``),
6 draws per pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.config import Section

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class MocapConfig:
    """The ``sitl.mocap`` section.

    Attributes
    ----------
    system : str
        Documentation only.
    rate_hz : int
        Poses per second (divides the HIL rate).
    latency_ms : float
        Exposure → delivery (a multiple of the HIL tick).
    position_noise_m : float
        White noise per axis, m.
    attitude_noise_rad : float
        White noise per body axis, rad.
    """

    system: str = "optical motion capture (Vicon/OptiTrack class)"
    rate_hz: int = 100
    latency_ms: float = 10.0
    position_noise_m: float = 0.001
    attitude_noise_rad: float = 0.00175

    KEYS = ("system", "rate_hz", "latency_ms", "position_noise_m", "attitude_noise_rad")

    @classmethod
    def from_section(cls, sec: Section) -> "MocapConfig":
        """Read ``sitl.mocap`` (ConfigError names file, key and value)."""
        sec.check_known(cls.KEYS)
        d = cls()
        return cls(system=sec.str("system", d.system),
                   rate_hz=sec.int("rate_hz", d.rate_hz, min=1, max=1000),
                   latency_ms=sec.float("latency_ms", d.latency_ms, min=0.0, max=1000.0),
                   position_noise_m=sec.float("position_noise_m", d.position_noise_m, min=0.0, max=1.0),
                   attitude_noise_rad=sec.float("attitude_noise_rad", d.attitude_noise_rad, min=0.0, max=0.5))


@dataclass(frozen=True)
class MocapReading:
    """One pose as floats (the typed form is :class:`foldquad_core.messages.MocapPose`)."""

    time_us: int
    position_ned_m: Vec3
    quaternion_wxyz: Quat
    position_std_m: float
    attitude_std_rad: float


def perturb_attitude(q_wxyz: Quat, delta_frd_rad: Vec3) -> Quat:
    """q ⊗ exp(δ/2): the attitude turned by the small body-frame rotation δ, normalised (pure)."""
    d0, d1, d2 = 0.5 * delta_frd_rad[0], 0.5 * delta_frd_rad[1], 0.5 * delta_frd_rad[2]
    q0, q1, q2, q3 = q_wxyz
    a0 = q0 - q1 * d0 - q2 * d1 - q3 * d2
    a1 = q1 + q0 * d0 + q2 * d2 - q3 * d1
    a2 = q2 + q0 * d1 - q1 * d2 + q3 * d0
    a3 = q3 + q0 * d2 + q1 * d1 - q2 * d0
    n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3)
    return (a0 / n, a1 / n, a2 / n, a3 / n)


class MocapModel:
    """The generator; :meth:`measure` makes one pose.

    Parameters
    ----------
    config : MocapConfig
    rng : numpy.random.Generator
        Its own stream.
    """

    def __init__(self, config: MocapConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng

    def measure(self, time_us: int, position_ned_m: Vec3, quaternion_wxyz: Quat) -> MocapReading:
        """The pose valid at ``time_us`` for the true GC position and attitude."""
        d = self.rng.standard_normal(6).tolist()
        c = self.config
        sp, sa = c.position_noise_m, c.attitude_noise_rad
        p = (position_ned_m[0] + sp * d[0], position_ned_m[1] + sp * d[1], position_ned_m[2] + sp * d[2])
        q = perturb_attitude(quaternion_wxyz, (sa * d[3], sa * d[4], sa * d[5]))
        return MocapReading(time_us, p, q, sp, sa)


__all__ = ["MocapConfig", "MocapModel", "MocapReading", "perturb_attitude"]
