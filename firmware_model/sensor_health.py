"""Health of the raw sensors (HIL_SENSOR), judged from what they report.

The controller flies on the state estimate (ODOMETRY); HIL_SENSOR's gyro, accelerometer,
magnetometer and barometer are checked here so that a failed sensor shows where ground
stations look (SYS_STATUS health bits, the PREARM bit, a STATUSTEXT), as PX4's sensor
checks do. A sensor is *failed* when, for the times below:

* **no data** — its ``fields_updated`` bits are clear (or its values NaN) for
  ``absent_time_s``;
* **stuck** — it repeats a bit-identical reading for ``stuck_time_s`` (a real MEMS part,
  and the SITL's with its configured noise, never does; a noise-free SITL configuration
  would be flagged);
* **implausible** — a reading outside what this vehicle can produce: |ω| above
  ``gyro_max_rad_s``, |a| above ``accel_max_m_s2``, |B| outside ``mag_range_gauss``, or a
  barometric altitude that disagrees with the estimate's by more than ``baro_disagree_m``
  (the offset is learned on the first sample).

A failed sensor is healthy again after ``recover_time_s`` of good readings. A *wrong*
gyro/accelerometer/magnetometer (plausible values in the wrong axes) is not detected: that
needs an estimator's innovation checks, which this controller does not run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from foldquad_core.hil.codec import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG
from foldquad_core.messages import ImuSample

SENSORS = ("gyro", "accel", "mag", "baro")
_BITS = {"gyro": FIELDS_GYRO, "accel": FIELDS_ACCEL, "mag": FIELDS_MAG, "baro": FIELDS_BARO}


@dataclass(frozen=True)
class SensorHealthConfig:
    """Thresholds of the sensor checks (see the module docstring); SI units."""

    absent_time_s: float = 0.1
    stuck_time_s: float = 0.5
    recover_time_s: float = 1.0
    gyro_max_rad_s: float = 20.0          # 1150 deg/s: far beyond this vehicle's rates
    accel_max_m_s2: float = 80.0          # 8 g
    mag_range_gauss: tuple[float, float] = (0.15, 1.5)   # the earth's field is 0.25-0.65 G
    baro_disagree_m: float = 10.0


def _norm(v) -> float:
    return math.sqrt(sum(float(x) * float(x) for x in v))


def implausible(name: str, value: tuple, config: SensorHealthConfig) -> bool:
    """Whether one reading is outside what the vehicle can produce (pure; baro: see monitor)."""
    if name == "gyro":
        return _norm(value) > config.gyro_max_rad_s
    if name == "accel":
        return _norm(value) > config.accel_max_m_s2
    if name == "mag":
        lo, hi = config.mag_range_gauss
        return not lo <= _norm(value) <= hi
    return False


class SensorHealthMonitor:
    """Per-sensor timers over the HIL_SENSOR samples.

    Parameters
    ----------
    config : SensorHealthConfig
    report : callable
        ``report(text)`` on every change (failed / healthy again).
    """

    def __init__(self, config: SensorHealthConfig = SensorHealthConfig(),
                 report: Callable[[str], None] | None = None) -> None:
        self.config = config
        self._report = report or (lambda text: None)
        self.failed: dict[str, str] = {}          # sensor -> reason
        self.estimator_failed: dict[str, str] = {}   # sensor -> reason, from the onboard EKF
        self._last: dict[str, tuple] = {}
        self._bad_since: dict[str, tuple[float, str]] = {}
        self._good_since: dict[str, float] = {}
        self._baro_offset_m: float | None = None

    @property
    def unhealthy(self) -> frozenset[str]:
        return frozenset(self.failed) | frozenset(self.estimator_failed)

    def set_estimator_verdict(self, name: str, reason: str | None) -> None:
        """The onboard EKF stopped (``reason``) or resumed (None) trusting ``name`` (its own checks:
        innovations, consistency — firmware_model.estimation); the health bit follows either verdict."""
        if reason is None:
            self.estimator_failed.pop(name, None)
        else:
            self.estimator_failed[name] = reason

    def _values(self, imu: ImuSample) -> dict[str, tuple | None]:
        f = imu.fields_updated
        out: dict[str, tuple | None] = {}
        for name, group in (("gyro", imu.gyro_frd_rad_s), ("accel", imu.accel_frd_m_s2),
                            ("mag", imu.mag_frd_gauss), ("baro", (imu.abs_pressure_hpa, imu.pressure_alt_m))):
            flagged = f is None or f & _BITS[name] == _BITS[name]
            vals = None if group is None else tuple(float(x) for x in group)
            out[name] = vals if flagged and vals is not None and all(math.isfinite(x) for x in vals) else None
        return out

    def update(self, imu: ImuSample, estimate_down_m: float | None = None) -> None:
        """One HIL_SENSOR sample (and the estimate's down position at that time, m, if any)."""
        t = imu.time_us * 1e-6
        c = self.config
        for name, v in self._values(imu).items():
            if v is None:
                problem, hold = "no data", c.absent_time_s
            elif v == self._last.get(name):
                problem, hold = "stuck (identical readings)", c.stuck_time_s
            elif implausible(name, v, c) or (name == "baro" and self._baro_bad(v[1], estimate_down_m)):
                problem, hold = "implausible readings", 0.0
            else:
                problem, hold = "", 0.0
            if v is not None:
                self._last[name] = v
            self._judge(name, t, problem, hold)

    def _baro_bad(self, alt_m: float, down_m: float | None) -> bool:
        if down_m is None or not math.isfinite(down_m):
            return False
        if self._baro_offset_m is None:
            self._baro_offset_m = alt_m + down_m   # baro altitude - estimated height, at start
            return False
        return abs(alt_m - self._baro_offset_m + down_m) > self.config.baro_disagree_m

    def _judge(self, name: str, t: float, problem: str, hold_s: float) -> None:
        if problem:
            self._good_since.pop(name, None)
            since = self._bad_since.setdefault(name, (t, problem))
            if name not in self.failed and t - since[0] >= hold_s - 1e-9:
                self.failed[name] = problem
                self._report(f"sensor failure: {name} {problem} at t={t:.2f} s")
            return
        self._bad_since.pop(name, None)
        if name in self.failed:
            g = self._good_since.setdefault(name, t)
            if t - g >= self.config.recover_time_s - 1e-9:
                del self.failed[name]
                self._good_since.pop(name, None)
                self._report(f"sensor {name} healthy again at t={t:.2f} s")


__all__ = ["SENSORS", "SensorHealthConfig", "SensorHealthMonitor", "implausible"]
