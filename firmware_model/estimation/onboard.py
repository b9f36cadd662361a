"""The EKF as the controller wires it: one object per flight, fed one SensorFrame per tick.

:class:`OnboardEstimator` holds the :class:`~firmware_model.estimation.ekf.ErrorStateEkf`,
turns its sensor events into one line each (the controller process sends them as
STATUSTEXT, ``foldquad sim`` prints them), times every tick's update and reports what
``summary.json``'s ``estimator`` section needs. The controller process and the in-process
loop build it the same way (:meth:`OnboardEstimator.build`), so both fly the same code.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.messages import SensorFrame, StateEstimate
from firmware_model.estimation.ekf import ErrorStateEkf
from firmware_model.estimation.params import EkfParams, load_ekf_params

#: ``aiding`` → the sensors the EKF fuses besides the IMU.
AIDING_SENSORS = {"mocap": ("mocap", "baro", "mag"), "gps": ("gps", "baro", "mag")}
#: Names the ground station sees for the EKF's sensors (STATUSTEXT).
SENSOR_LABELS = {"gyro": "gyro", "accel": "accelerometer", "mocap": "motion capture", "gps": "GPS",
                 "baro": "barometer", "mag": "magnetometer"}


class OnboardEstimator:
    """The EKF, its events and its cost per tick.

    Parameters
    ----------
    ekf : ErrorStateEkf
    aiding : str
        ``mocap`` or ``gps`` (for the report).
    report : callable, optional
        ``report(text)`` for each sensor event ("EKF: magnetometer no longer trusted (...)").
    """

    def __init__(self, ekf: ErrorStateEkf, aiding: str, report: Callable[[str], None] | None = None) -> None:
        self.ekf = ekf
        self.aiding = aiding
        self._report = report or (lambda text: None)
        self.events: list[dict] = []
        self.update_us: list[float] = []
        self._degraded_told = False
        ekf.on_event = self._on_event

    @classmethod
    def build(cls, airframe: Airframe, aiding: str, start_position_ned_m, dt_s: float,
              params: EkfParams | None = None, report: Callable[[str], None] | None = None) -> "OnboardEstimator":
        """The EKF for ``aiding`` from ``configs/tuning/estimator.yaml`` (or ``params``)."""
        if aiding not in AIDING_SENSORS:
            raise ValueError(f"aiding must be one of {', '.join(AIDING_SENSORS)}, got {aiding!r}")
        ekf = ErrorStateEkf(params or load_ekf_params(), airframe, aiding=AIDING_SENSORS[aiding],
                            initial_position_ned_m=tuple(start_position_ned_m), nominal_dt_s=dt_s)
        return cls(ekf, aiding, report)

    def _on_event(self, sensor: str, kind: str, t_us: int, reason: str) -> None:
        label = SENSOR_LABELS.get(sensor, sensor)
        text = f"EKF: {label} {'no longer trusted' if kind == 'distrusted' else 'trusted again'}"
        if reason and kind == "distrusted":
            text += f" ({reason})"
        self.events.append({"t_s": round(t_us * 1e-6, 3), "sensor": sensor, "event": kind, "reason": reason})
        self._report(text)

    def step(self, frame: SensorFrame, motor_thrust_n=None) -> StateEstimate:
        """One tick: fuse the frame, predict, return the estimate the controller flies on."""
        t0 = time.perf_counter()
        self.ekf.update_frame(frame, motor_thrust_n)
        est = self.ekf.estimate()
        self.update_us.append((time.perf_counter() - t0) * 1e6)
        return est

    def take_degraded(self) -> tuple[str, str, bool] | None:
        """Once per flight, (sensor, detail, estimate held) when the EKF no longer trusts the gyro: held
        when it flies on the motion capture's rates instead, not held without them (GPS aiding). The
        process hands it to the flight logic's failsafe
        (:meth:`~firmware_model.mission.failsafe.FailsafeManager.on_estimator_degraded`)."""
        ekf = self.ekf
        if self._degraded_told or ekf.health["gyro"].trusted:
            return None
        self._degraded_told = True
        if ekf.gyro_fallback_active:
            return "gyro", "gyro no longer trusted: attitude on the motion capture's rates", True
        return "gyro", "gyro no longer trusted and nothing measures the attitude fast enough to replace it", False

    def healthy(self) -> dict[str, bool]:
        """Per sensor: trusted (its health bit set)."""
        return {s: h.trusted for s, h in self.ekf.health.items()}

    def report(self) -> dict:
        """What ``summary.json``'s ``estimator`` section takes from the EKF."""
        return {"kind": "ekf", "aiding": self.aiding, "update_us": np.array(self.update_us),
                "innovation_rejections": self.ekf.rejections(), "trusted": self.healthy(),
                "events": list(self.events), "stats": dict(self.ekf.stats)}


__all__ = ["AIDING_SENSORS", "OnboardEstimator", "SENSOR_LABELS"]
