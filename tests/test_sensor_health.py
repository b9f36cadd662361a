"""The controller's checks of the raw sensors (HIL_SENSOR): no data, stuck, implausible, recovery."""

from __future__ import annotations

import math

import numpy as np

from foldquad_core.hil import codec as hc
from foldquad_core.messages import ImuSample
from firmware_model.sensor_health import SensorHealthConfig, SensorHealthMonitor

ALL = hc.FIELDS_ACCEL | hc.FIELDS_GYRO | hc.FIELDS_MAG | hc.FIELDS_BARO


def _sample(k: int, rng, *, fields=ALL, gyro=None, mag=None, p_hpa=None, alt=None) -> ImuSample:
    n = rng.standard_normal(9) * 1e-3          # the SITL's noise: no two readings alike
    g = np.array(gyro) if gyro is not None else n[0:3]
    m = np.array(mag) if mag is not None else np.array([0.21, 0.01, 0.43]) + n[6:9]
    p = p_hpa if p_hpa is not None else 1013.0 + n[3]
    return ImuSample(k * 10_000, np.array([0.0, 0.0, -9.81]) + n[3:6], g, p,
                     alt if alt is not None else 2.0 + n[4], 15.0, m, fields)


def _run(mon, n, start=0, rng=None, **kw):
    rng = rng or np.random.default_rng(start)
    for k in range(start, start + n):
        mon.update(_sample(k, rng, **kw), -2.0)


def test_healthy_noisy_sensors_stay_healthy():
    lines = []
    mon = SensorHealthMonitor(report=lines.append)
    _run(mon, 500)
    assert not mon.unhealthy and lines == []


def test_no_data_is_a_failure_after_absent_time_and_recovers():
    lines = []
    mon = SensorHealthMonitor(report=lines.append)
    _run(mon, 100)
    _run(mon, 9, start=100, fields=ALL & ~hc.FIELDS_GYRO)
    assert not mon.unhealthy                          # 0.08 s: under absent_time_s 0.1 s
    _run(mon, 5, start=109, fields=ALL & ~hc.FIELDS_GYRO)
    assert mon.failed == {"gyro": "no data"}
    assert lines == ["sensor failure: gyro no data at t=1.10 s"]
    _run(mon, 99, start=114)
    assert mon.unhealthy == {"gyro"}                  # 0.98 s of good data: not yet
    _run(mon, 2, start=213)
    assert not mon.unhealthy and lines[-1] == "sensor gyro healthy again at t=2.14 s"   # 1.14 + 1.0


def test_stuck_and_implausible_readings():
    mon = SensorHealthMonitor()
    _run(mon, 10)
    rng = np.random.default_rng(3)
    for k in range(10, 70):                            # the magnetometer repeats itself
        mon.update(_sample(k, rng, mag=(0.2, 0.0, 0.4)), -2.0)
    assert mon.failed == {"mag": "stuck (identical readings)"}
    mon2 = SensorHealthMonitor()
    _run(mon2, 10)
    _run(mon2, 1, start=10, gyro=(30.0, 0.0, 0.0))      # 30 rad/s: beyond gyro_max_rad_s
    assert "gyro" in mon2.unhealthy
    mon3 = SensorHealthMonitor()
    _run(mon3, 10)
    _run(mon3, 1, start=10, alt=2.0 - 100.0)            # 100 m below the estimate (baro WRONG)
    assert mon3.failed == {"baro": "implausible readings"}


def test_nan_values_count_as_no_data():
    mon = SensorHealthMonitor(SensorHealthConfig(absent_time_s=0.0))
    _run(mon, 5)
    mon.update(_sample(5, np.random.default_rng(0), gyro=(math.nan, 0.0, 0.0)), -2.0)
    assert mon.failed == {"gyro": "no data"}
