"""HIL-link latency in simulated time (pure, seeded): what the SITL delays in lockstep.

Two delays, each ``mean ± jitter`` (uniform, :class:`foldquad_core.targets.LatencySpec`):

* :class:`SensorDelayLine` — sensor → controller. The SITL records the plant's sample
  (truth, motor thrusts, arm angles) after every physics step; at tick t_k it sends the
  sample of time t_k − d_k (d_k drawn per tick) instead of the current one, so the state
  estimate and actuator feedback the controller flies on are d_k old. Resolution: one
  physics step (1 ms at 1 kHz). The sample sent is never older than the previous tick's:
  the controller keeps the newest sample that has arrived (a late one does not overwrite
  a newer one). HIL_SENSOR itself (the clock) is not delayed.
* :class:`ActuatorDelay` — controller → actuators: a command takes effect
  ``compute_time_scale × compute time + U(0, compute jitter) + actuator latency`` after its
  tick (the SITL's pending-command queue keeps commands in the order they were computed).

Both draw from their own ``numpy.random.Generator`` (the SITL seeds them
``[seed, 4]`` and ``[seed, 5]``; 1, 2 and 3 are the IMU, magnetometer and fault streams), one draw per tick or command whatever the values, so the
estimate-noise stream and thus a run without latency are unchanged.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from foldquad_core.streaming_stats import RunningStats

from foldquad_core.targets import LatencySpec
from foldquad_sitl.noise_processes import DrawBlock


class SensorDelayLine:
    """Recorded plant samples and the (delayed) one the controller sees at each tick.

    Parameters
    ----------
    spec : LatencySpec
    rng : numpy.random.Generator
    """

    def __init__(self, spec: LatencySpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._samples: deque[tuple[int, Any]] = deque()
        self._last_sent_us = -1
        # effective age of the sample sent at each tick, µs (constant memory: a session may run for hours)
        self.delays_us = RunningStats()

    def record(self, t_us: int, sample: Any) -> None:
        """Add the plant's sample of time ``t_us`` (non-decreasing times)."""
        self._samples.append((t_us, sample))

    def sample_at(self, t_us: int) -> tuple[int, Any]:
        """(sample time µs, sample) the controller has at tick time ``t_us``.

        The newest recorded sample not newer than ``t_us − d`` (the oldest one when the run is
        younger than d), and never older than the one returned the previous tick.
        """
        if not self._samples:
            raise RuntimeError("SensorDelayLine.sample_at before any record()")
        want = t_us - self.spec.delay_us(float(self.rng.random()))
        want = max(want, self._last_sent_us)
        s = self._samples
        # no tick wants a sample older than the last one sent: keep that one and newer
        while len(s) > 1 and s[1][0] <= self._last_sent_us:
            s.popleft()
        chosen = s[0]
        for item in s:
            if item[0] <= want:
                chosen = item
            else:
                break
        self._last_sent_us = chosen[0]
        self.delays_us.add(t_us - chosen[0])
        return chosen


class ActuatorDelay:
    """Delay of each command between the controller and the actuators.

    Parameters
    ----------
    latency : LatencySpec
        Bus latency, added to every command.
    rng : numpy.random.Generator
    compute_time_scale : float
        × the controller's reported compute time (0 = compute time not emulated).
    compute_jitter_ms : float
        + U(0, this) ms when the compute time is emulated.
    """

    def __init__(self, latency: LatencySpec, rng: np.random.Generator, *, compute_time_scale: float = 0.0,
                 compute_jitter_ms: float = 0.0) -> None:
        self.latency = latency
        self.rng = rng
        self.compute_time_scale = compute_time_scale
        self.compute_jitter_us = compute_jitter_ms * 1000.0
        self._draws = DrawBlock(rng, 2, "uniform")   # delay_us's 2 uniforms per command

    @property
    def active(self) -> bool:
        return self.latency.active or self.compute_time_scale > 0.0

    @property
    def min_delay_us(self) -> float:
        """The shortest delay any command can get, µs: the bus latency's ``mean − jitter``
        (the emulated compute time adds to it, ≥ 0)."""
        return self.latency.delay_us(0.0)

    def delay_us(self, compute_us: float | None) -> tuple[float, float]:
        """(total delay µs, emulated compute time µs) for one command; ``compute_us`` None = not reported."""
        u_lat, u_cj = self._draws.take()
        compute = 0.0
        if self.compute_time_scale > 0.0 and compute_us is not None:
            compute = compute_us * self.compute_time_scale + self.compute_jitter_us * u_cj
        return compute + self.latency.delay_us(u_lat), compute


__all__ = ["ActuatorDelay", "SensorDelayLine"]
