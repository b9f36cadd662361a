"""All the vehicle's sensors, sampled at their rates and delivered after their latencies.

One :class:`SensorSuite` per run holds the models (IMU, barometer, magnetometer, GNSS
receiver, motion capture), each on its own seeded stream, the injected sensor faults, and
the queues that hold a GPS fix or a motion-capture pose until its latency has passed.
:meth:`SensorSuite.tick` is called once per HIL tick with the plant at the tick's time
t_k and returns what the controller gets at that tick:

* the IMU sample at the GC (HIL rate), barometer and magnetometer readings (HIL rate),
  all valid at t_k; faults applied (:class:`foldquad_sitl.fault_injection.SensorFaults`);
* the GPS fixes and poses *delivered* at t_k: sampled at t_s (every ``1/rate_hz``) and
  delivered at the first tick with t ≥ t_s + latency. Rates divide the HIL rate and
  latencies are whole ticks (checked on load), so in lockstep each arrives exactly
  ``latency_ms`` after its time of validity, at exactly its rate.

The SITL process encodes the result (HIL_SENSOR, HIL_GPS, VISION_POSITION_ESTIMATE); the
in-process loop takes :meth:`SensorSuite.frame`, the same measurements typed
(:class:`foldquad_core.messages.SensorFrame`).

Random streams (``numpy.random.default_rng([seed, n])``): magnetometer 2 (as before),
IMU 6, barometer 7, GPS 8, motion capture 9 — new streams, so the estimate noise (seed),
the faults (3) and the bus latencies (4, 5) draw exactly what they drew before.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from foldquad_core.config import Section
from foldquad_core.geo import HomePosition
from foldquad_core.hil import codec as hc
from foldquad_core.messages import GpsFix, ImuSample, MocapPose, SensorFrame
from foldquad_sitl.baro_model import BaroConfig, BaroModel
from foldquad_sitl.fault_injection import SensorFaults
from foldquad_sitl.gps_model import GpsConfig, GpsModel, GpsReading
from foldquad_sitl.hil_sensors import MagnetometerConfig, MagnetometerModel
from foldquad_sitl.imu_model import ImuConfig, ImuModel
from foldquad_sitl.mocap_model import MocapConfig, MocapModel, MocapReading
from foldquad_sitl.simulator import Simulator

#: Stream numbers of :func:`numpy.random.default_rng` ``([seed, n])`` (see the module docstring).
STREAM_MAG, STREAM_IMU, STREAM_BARO, STREAM_GPS, STREAM_MOCAP = 2, 6, 7, 8, 9


@dataclass(frozen=True)
class SensorSuiteConfig:
    """The sensor sections of ``configs/sitl.yaml`` (``sitl.imu``, ``baro``, ``magnetometer``, ``gps``, ``mocap``)."""

    imu: ImuConfig = ImuConfig()
    baro: BaroConfig = BaroConfig()
    magnetometer: MagnetometerConfig = MagnetometerConfig()
    gps: GpsConfig = GpsConfig()
    mocap: MocapConfig = MocapConfig()


def ticks_per_sample(rate_hz: int, hil_rate_hz: int) -> int:
    """HIL ticks between two samples of a sensor at ``rate_hz`` (ValueError unless it divides)."""
    if rate_hz > hil_rate_hz or hil_rate_hz % rate_hz:
        raise ValueError(f"must divide the HIL rate link.hil_rate_hz ({hil_rate_hz} Hz)")
    return hil_rate_hz // rate_hz


def latency_ticks(latency_ms: float, hil_rate_hz: int) -> int:
    """The latency in whole HIL ticks (ValueError unless it is one, to 1 µs)."""
    tick_ms = 1000.0 / hil_rate_hz
    n = round(latency_ms / tick_ms)
    if abs(n * tick_ms - latency_ms) > 1e-3:
        raise ValueError(f"must be a whole number of HIL ticks ({tick_ms:g} ms at link.hil_rate_hz "
                         f"{hil_rate_hz} Hz) so that it is exact in lockstep")
    return int(n)


def load_sensor_suite_config(sitl: Section, hil_rate_hz: int) -> SensorSuiteConfig:
    """Read the sensor sections of ``sitl`` and check rates and latencies against the HIL tick.

    Raises
    ------
    ConfigError
        Naming the file, the key (``sitl.gps.rate_hz`` …) and the value.
    """
    cfg = SensorSuiteConfig(imu=ImuConfig.from_section(sitl.section("imu", {})),
                            baro=BaroConfig.from_section(sitl.section("baro", {})),
                            magnetometer=MagnetometerConfig.from_section(sitl.section("magnetometer", {})),
                            gps=GpsConfig.from_section(sitl.section("gps", {})),
                            mocap=MocapConfig.from_section(sitl.section("mocap", {})))
    for name, sensor in (("gps", cfg.gps), ("mocap", cfg.mocap)):
        sec = sitl.section(name, {})
        try:
            ticks_per_sample(sensor.rate_hz, hil_rate_hz)
        except ValueError as exc:
            raise sec.error("rate_hz", sensor.rate_hz, str(exc)) from None
        try:
            latency_ticks(sensor.latency_ms, hil_rate_hz)
        except ValueError as exc:
            raise sec.error("latency_ms", sensor.latency_ms, str(exc)) from None
    return cfg


@dataclass
class SensorTick:
    """What the controller gets at one tick, as floats (the SITL's encoding path).

    ``omit`` = the ``FIELDS_*`` bits of HIL_SENSOR groups that are off (an injected OFF
    fault); ``gps`` / ``mocap`` the readings delivered at this tick, oldest first.
    """

    time_us: int
    accel_frd_m_s2: tuple
    gyro_frd_rad_s: tuple
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float
    mag_frd_gauss: tuple
    omit: int = 0
    gps: list = field(default_factory=list)
    mocap: list = field(default_factory=list)


def gps_fix(reading: GpsReading, received_us: int | None = None) -> GpsFix:
    """The typed fix of a reading (exact floats: no wire rounding)."""
    return GpsFix(time_us=reading.time_us, fix_type=reading.fix_type, lat_deg=reading.lat_deg,
                  lon_deg=reading.lon_deg, alt_m=reading.alt_m, position_ned_m=np.array(reading.position_ned_m),
                  velocity_ned_m_s=np.array(reading.velocity_ned_m_s), eph_m=reading.eph_m, epv_m=reading.epv_m,
                  satellites_visible=reading.satellites_visible, received_us=received_us)


def mocap_pose(reading: MocapReading, received_us: int | None = None) -> MocapPose:
    """The typed pose of a reading."""
    return MocapPose(time_us=reading.time_us, position_ned_m=np.array(reading.position_ned_m),
                     quaternion_wxyz=np.array(reading.quaternion_wxyz), position_std_m=reading.position_std_m,
                     attitude_std_rad=reading.attitude_std_rad, received_us=received_us)


class SensorSuite:
    """The sensors of one run (see the module docstring).

    Parameters
    ----------
    config : SensorSuiteConfig
    home : HomePosition
        NED origin (GPS latitude/longitude/altitude).
    hil_rate_hz : int
        The tick: :meth:`tick` is called once per 1/hil_rate_hz.
    seed : int
        Run seed; each sensor draws from ``default_rng([seed, n])``.
    faults : SensorFaults, optional
        Injected sensor faults (the SITL's :attr:`SitlFaults.sensors`), applied to the IMU,
        barometer and magnetometer readings.
    """

    def __init__(self, config: SensorSuiteConfig, home: HomePosition, hil_rate_hz: int, seed: int,
                 faults: SensorFaults | None = None) -> None:
        self.config = config
        self.hil_rate_hz = hil_rate_hz
        self.faults = faults
        rng = np.random.default_rng
        self.imu = ImuModel(config.imu, hil_rate_hz, rng([seed, STREAM_IMU]))
        self.baro = BaroModel(config.baro, hil_rate_hz, rng([seed, STREAM_BARO]))
        self.mag = MagnetometerModel(config.magnetometer, rng([seed, STREAM_MAG]))
        self.gps = GpsModel(config.gps, home, rng([seed, STREAM_GPS]))
        self.mocap = MocapModel(config.mocap, rng([seed, STREAM_MOCAP]))
        self.gps_every = ticks_per_sample(config.gps.rate_hz, hil_rate_hz)
        self.mocap_every = ticks_per_sample(config.mocap.rate_hz, hil_rate_hz)
        self.gps_delay = latency_ticks(config.gps.latency_ms, hil_rate_hz)
        self.mocap_delay = latency_ticks(config.mocap.latency_ms, hil_rate_hz)
        self._gps_queue: deque = deque()     # (delivery tick, GpsReading)
        self._mocap_queue: deque = deque()   # (delivery tick, MocapReading)
        self.counters = {"gps_sent": 0, "mocap_sent": 0}
        # a reading taken at a tick, to be measured by measure_deferred: (delivery tick, t_us, truth...)
        self._deferred_gps: tuple | None = None
        self._deferred_mocap: tuple | None = None
        #: the last tick's ideal specific force at the GC, FRD (HIL_STATE_QUATERNION's accelerations)
        self.ideal_accel_frd_m_s2: tuple = (0.0, 0.0, 0.0)

    def tick(self, sim: Simulator, k: int, *, defer: bool = False) -> SensorTick:
        """The measurements of tick ``k`` (the plant at t_k, before it steps on).

        ``defer``: the GPS fix and motion-capture pose taken at this tick but delivered at a later
        one (latency of a tick or more) are measured by :meth:`measure_deferred` instead, which
        the caller runs before the next tick (the SITL: after this tick's messages have left).
        Each sensor has its own noise stream, so the readings are the same either way.
        """
        t_us, acc, gyro, p_hpa, _alt = sim.imu_gc_tuple()
        self.ideal_accel_frd_m_s2 = acc
        _, tp, tv, tq, _ = sim.truth_tuple()
        m_acc, m_gyro = self.imu.measure(acc, gyro)
        m_p, m_alt, m_temp = self.baro.measure(p_hpa)
        m_mag = self.mag.measure(tq)
        omit = 0
        faults = self.faults
        if faults is not None and faults.active:
            f_acc, f_gyro, f_mag, f_baro = faults.apply(m_acc, m_gyro, m_mag, (m_p, m_alt))
            omit = ((hc.FIELDS_ACCEL if f_acc is None else 0) | (hc.FIELDS_GYRO if f_gyro is None else 0)
                    | (hc.FIELDS_MAG if f_mag is None else 0) | (hc.FIELDS_BARO if f_baro is None else 0))
            m_acc, m_gyro, m_mag = f_acc or m_acc, f_gyro or m_gyro, f_mag or m_mag
            m_p, m_alt = f_baro or (m_p, m_alt)
        out = SensorTick(t_us, m_acc, m_gyro, m_p, m_alt, m_temp, m_mag, omit)
        self.measure_deferred()
        if k % self.gps_every == 0:
            if defer and self.gps_delay > 0:
                self._deferred_gps = (k + self.gps_delay, t_us, tp, tv)
            else:
                self._gps_queue.append((k + self.gps_delay, self.gps.measure(t_us, tp, tv)))
        if k % self.mocap_every == 0:
            if defer and self.mocap_delay > 0:
                self._deferred_mocap = (k + self.mocap_delay, t_us, tp, tq)
            else:
                self._mocap_queue.append((k + self.mocap_delay, self.mocap.measure(t_us, tp, tq)))
        gq, mq = self._gps_queue, self._mocap_queue
        while gq and gq[0][0] <= k:
            out.gps.append(gq.popleft()[1])
        while mq and mq[0][0] <= k:
            out.mocap.append(mq.popleft()[1])
        self.counters["gps_sent"] += len(out.gps)
        self.counters["mocap_sent"] += len(out.mocap)
        return out

    def measure_deferred(self) -> None:
        """The GPS fix and motion-capture pose :meth:`tick` deferred, into their delivery queues."""
        if self._deferred_gps is not None:
            due, t_us, tp, tv = self._deferred_gps
            self._deferred_gps = None
            self._gps_queue.append((due, self.gps.measure(t_us, tp, tv)))
        if self._deferred_mocap is not None:
            due, t_us, tp, tq = self._deferred_mocap
            self._deferred_mocap = None
            self._mocap_queue.append((due, self.mocap.measure(t_us, tp, tq)))

    def frame(self, sim: Simulator, k: int) -> SensorFrame:
        """:meth:`tick` as the typed :class:`~foldquad_core.messages.SensorFrame` (the in-process loop)."""
        s = self.tick(sim, k)
        return sensor_frame(s, sim.arm_angles_rad)


def sensor_frame(s: SensorTick, arm_angles_rad) -> SensorFrame:
    """A :class:`SensorTick` typed as the controller gets it (groups that are off → None)."""
    omit = s.omit
    imu_ok = not omit & (hc.FIELDS_ACCEL | hc.FIELDS_GYRO)
    nan3 = np.full(3, np.nan)
    sample = ImuSample(s.time_us, np.array(s.accel_frd_m_s2) if not omit & hc.FIELDS_ACCEL else nan3,
                       np.array(s.gyro_frd_rad_s) if not omit & hc.FIELDS_GYRO else nan3,
                       s.abs_pressure_hpa if not omit & hc.FIELDS_BARO else float("nan"),
                       s.pressure_alt_m if not omit & hc.FIELDS_BARO else float("nan"), s.temperature_c,
                       None if omit & hc.FIELDS_MAG else np.array(s.mag_frd_gauss))
    return SensorFrame(time_us=s.time_us, imu=sample if imu_ok else None, baro=sample.baro(), mag=sample.mag(),
                       gps=tuple(gps_fix(r, s.time_us) for r in s.gps),
                       mocap=tuple(mocap_pose(r, s.time_us) for r in s.mocap),
                       arm_angles_rad=np.array(arm_angles_rad, dtype=float))


__all__ = ["SensorSuite", "SensorSuiteConfig", "SensorTick", "gps_fix", "latency_ticks",
           "load_sensor_suite_config", "mocap_pose", "sensor_frame", "ticks_per_sample"]
