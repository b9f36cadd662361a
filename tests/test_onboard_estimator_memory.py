"""The onboard EKF's cost figures take constant memory (issue 19: the vehicle runs until stopped).

``OnboardEstimator`` kept every tick's update time in a list: ~35 bytes a tick (173 kB over the
5000 ticks below), ~12.6 MB an hour at 100 Hz in a controller process that runs until it is stopped. It now counts them in a
``LogHistogram`` (fixed size, percentiles to ±0.5 %).
"""

from __future__ import annotations

import tracemalloc

import numpy as np

from foldquad_core.airframe import load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.messages import ImuSample, SensorFrame
from firmware_model.estimation.onboard import WARM_UP_UPDATES, OnboardEstimator

ARMS_RAD = np.full(4, np.pi / 4)


def _frame(k: int) -> SensorFrame:
    """Tick k (10 ms) of a vehicle at rest: an IMU sample alone (the filter predicts on it)."""
    t_us = 10_000 * (k + 1)
    imu = ImuSample(t_us, np.array((0.0, 0.0, -GRAVITY_M_S2)), np.zeros(3), 1013.25, 0.0)
    return SensorFrame(time_us=t_us, imu=imu, baro=None, mag=None, arm_angles_rad=ARMS_RAD)


def test_update_cost_figures_do_not_grow_with_the_flight():
    onboard = OnboardEstimator.build(load_airframe(), "mocap", (0.0, 0.0, -1.0), 0.01)
    frames = [_frame(k) for k in range(6000)]     # built first: their own memory is not measured
    for f in frames[:1000]:                       # past the warm-up and every first allocation
        onboard.step(f)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for f in frames[1000:]:
        onboard.step(f)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    # 5000 ticks: a list of the times grew 173 kB (measured on the old code); what may grow now is
    # the EKF's small buffers' jitter (160 B measured). 20 kB separates the two by 8x.
    assert grown < 20_000, f"the estimator grew by {grown} B over 5000 ticks"
    r = onboard.report()
    assert onboard.update_us.count == 6000 - WARM_UP_UPDATES
    assert "update_us" not in r
    # the percentiles are the histogram's: between the fastest and the slowest update, ordered
    h = onboard.update_us
    assert h.min <= r["update_p50_us"] <= r["update_p99_us"] <= h.max + 0.05   # (rounded to 0.1 us)


def test_report_before_the_warm_up_has_no_cost_figures():
    onboard = OnboardEstimator.build(load_airframe(), "mocap", (0.0, 0.0, -1.0), 0.01)
    for k in range(WARM_UP_UPDATES):
        onboard.step(_frame(k))
    r = onboard.report()
    assert r["update_p50_us"] is None and r["update_p99_us"] is None
