"""The EKF as the controller wires it: one object per flight, fed one SensorFrame per tick.

:class:`OnboardEstimator` holds the :class:`~firmware_model.estimation.ekf.ErrorStateEkf`,
turns its sensor events into one line each (the controller process sends them as
STATUSTEXT, ``foldquad sim`` prints them), times every tick's update (in constant memory: the
vehicle runs until it is stopped) and reports what ``summary.json``'s ``estimator`` section
needs. The controller process and the in-process loop build it the same way
(:meth:`OnboardEstimator.build`), so both fly the same code.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geo import HomePosition
from foldquad_core.messages import GPS_FIX_3D, SensorFrame, StateEstimate
from foldquad_core.streaming_stats import LogHistogram
from firmware_model.estimation.ekf import ErrorStateEkf
from firmware_model.estimation.gps_origin import GpsOrigin
from firmware_model.estimation.params import EkfParams, load_ekf_params

#: ``aiding`` → the sensors the EKF fuses besides the IMU.
AIDING_SENSORS = {"mocap": ("mocap", "baro", "mag"), "gps": ("gps", "baro", "mag")}
#: Names the ground station sees for the EKF's sensors (STATUSTEXT).
SENSOR_LABELS = {"gyro": "gyro", "accel": "accelerometer", "mocap": "motion capture", "gps": "GPS",
                 "baro": "barometer", "mag": "magnetometer"}
#: The first updates are left out of the cost figures: they warm caches and allocate.
WARM_UP_UPDATES = 10


class OnboardEstimator:
    """The EKF, its events and its cost per tick.

    Parameters
    ----------
    ekf : ErrorStateEkf
    aiding : str
        ``mocap`` or ``gps`` (for the report).
    report : callable, optional
        ``report(text)`` for each sensor event ("EKF: magnetometer no longer trusted (...)").
    home : HomePosition, optional
        Where the local frame is on the earth when the aiding source is local (motion capture:
        the capture volume's configured home). With ``gps`` the origin is set at the first fix
        that passes the GPS checks (:class:`~firmware_model.estimation.gps_origin.GpsOrigin`).

    Attributes
    ----------
    origin : GpsOrigin
        The local frame's origin (``origin.origin`` None until it is known).
    update_us : LogHistogram
        Wall time of each tick's update after the first ``WARM_UP_UPDATES``, µs: percentiles to
        ±0.5 % in a fixed ~20 kB (a list of them grew by ~35 bytes a tick, ~12.6 MB an hour at 100 Hz).
    """

    def __init__(self, ekf: ErrorStateEkf, aiding: str, report: Callable[[str], None] | None = None,
                 home: HomePosition | None = None) -> None:
        self.ekf = ekf
        self.aiding = aiding
        self._report = report or (lambda text: None)
        self.events: list[dict] = []
        self.update_us = LogHistogram()
        self._updates = 0
        self._degraded_told = False
        ekf.on_event = self._on_event
        #: gps: fixes are fused about an origin set from the fixes themselves
        self.origin_from_gps = aiding == "gps"
        self.origin = GpsOrigin(lambda: self.ekf.params, None if self.origin_from_gps else home)
        self.counters = {"gps_before_origin": 0}

    @classmethod
    def build(cls, airframe: Airframe, aiding: str, start_position_ned_m, dt_s: float,
              params: EkfParams | None = None, report: Callable[[str], None] | None = None,
              home: HomePosition | None = None) -> "OnboardEstimator":
        """The EKF for ``aiding`` from ``configs/tuning/estimator.yaml`` (or ``params``); ``home``: the
        local frame's place on the earth with motion capture (with GPS the first good fix sets it)."""
        if aiding not in AIDING_SENSORS:
            raise ValueError(f"aiding must be one of {', '.join(AIDING_SENSORS)}, got {aiding!r}")
        ekf = ErrorStateEkf(params or load_ekf_params(), airframe, aiding=AIDING_SENSORS[aiding],
                            initial_position_ned_m=tuple(start_position_ned_m), nominal_dt_s=dt_s)
        return cls(ekf, aiding, report, home)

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
        if self.origin_from_gps and frame.gps:
            frame = self._about_origin(frame)
        self.ekf.update_frame(frame, motor_thrust_n)
        est = self.ekf.estimate()
        self._updates += 1
        if self._updates > WARM_UP_UPDATES:
            self.update_us.add((time.perf_counter() - t0) * 1e6)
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

    def _about_origin(self, frame: SensorFrame) -> SensorFrame:
        """The frame with its 3D fixes in NED about the origin; until a fix has set the origin they
        are only checked (a fix without a 3D solution goes on, for the EKF to count it)."""
        fixes = []
        for fix in frame.gps:
            if fix.fix_type >= GPS_FIX_3D:
                if not self.origin.is_set:
                    was_set = self.origin.offer(fix, self.ekf.estimate().position_ned_m)
                    if not was_set:
                        self.counters["gps_before_origin"] += 1
                        continue
                    o = self.origin.origin
                    self._report(f"EKF: origin set at the GPS fix of t = {fix.time_us * 1e-6:.2f} s: "
                                 f"lat {o.latitude_deg:.7f} lon {o.longitude_deg:.7f} alt {o.altitude_amsl_m:.2f} m")
                fix = dataclasses.replace(fix, position_ned_m=np.array(
                    self.origin.to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m)))
            fixes.append(fix)
        return dataclasses.replace(frame, gps=tuple(fixes))

    def origin_refusal(self) -> str:
        """Why the vehicle may not arm for want of an origin ("" when it has one or needs none)."""
        return self.origin.refusal() if self.origin_from_gps else ""

    def arming_refusal(self) -> str:
        """Why the vehicle may not arm for want of an estimate ("" when it may): the origin (GPS), then
        the filter's alignment and convergence (motion capture,
        :meth:`~firmware_model.estimation.ekf.ErrorStateEkf.convergence_refusal`)."""
        return self.origin_refusal() or self.ekf.convergence_refusal()

    def healthy(self) -> dict[str, bool]:
        """Per sensor: trusted (its health bit set)."""
        return {s: h.trusted for s, h in self.ekf.health.items()}

    def report(self) -> dict:
        """What ``summary.json``'s ``estimator`` section takes from the EKF: ``update_p50_us`` /
        ``update_p99_us`` the median and 99th percentile of an update's cost, µs (None before the
        first ``WARM_UP_UPDATES`` have passed)."""
        h = self.update_us
        p50, p99 = h.percentile(50), h.percentile(99)
        return {"kind": "ekf", "aiding": self.aiding,
                "update_p50_us": None if p50 is None else round(p50, 1),
                "update_p99_us": None if p99 is None else round(p99, 1),
                "innovation_rejections": self.ekf.rejections(), "trusted": self.healthy(),
                "events": list(self.events), "stats": dict(self.ekf.stats), **self._origin_report()}

    def _origin_report(self) -> dict:
        if not self.origin_from_gps:
            return {}
        o, g = self.origin.origin, self.origin
        return {"origin": None if o is None else {
            "lat_deg": o.latitude_deg, "lon_deg": o.longitude_deg, "alt_m": round(o.altitude_amsl_m, 3),
            "set_at_s": round(g.set_at_us * 1e-6, 3)},
            "gps_checks": {"fixes_checked": g.fixes_checked, "fixes_failed": g.fixes_failed,
                           "fixes_before_origin": self.counters["gps_before_origin"]}}


__all__ = ["AIDING_SENSORS", "OnboardEstimator", "SENSOR_LABELS"]
