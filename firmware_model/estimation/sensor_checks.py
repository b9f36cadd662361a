"""Per-sensor health of the EKF: refusals, innovation-gate rejections, trust and its loss.

Every sample of a sensor ends in one of three ways, counted here:

* **refused** — not a number, or outside what the sensor can read (the check is the
  caller's: :mod:`firmware_model.estimation.ekf`); never fused;
* **rejected** — its innovation test ratio (innovation² / (gate² · S), worst axis, as
  EKF2) is above 1; not fused;
* **passed** — fused (unless the sensor is distrusted).

A sensor whose samples fail (refused or rejected) continuously for ``fault_time_s`` is
*distrusted*: left out of the fusion, its health bit cleared, one event. A distrusted
sensor keeps being tested (innovations computed, not fused) and is trusted again after
passing continuously for ``recover_time_s``. Pure bookkeeping on simulation time.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SensorHealth:
    """The bookkeeping of one sensor (times in µs of simulation time)."""

    name: str
    fault_time_us: int
    recover_time_us: int
    refused: int = 0
    rejected: int = 0
    fused: int = 0
    trusted: bool = True
    test_ratio: float = 0.0
    reason: str = ""
    _fail_since_us: int | None = None
    _pass_since_us: int | None = None
    events: list = field(default_factory=list)

    def record(self, time_us: int, ok: bool, reason: str = "") -> str | None:
        """One sample's outcome; returns ``"distrusted"`` / ``"trusted"`` on a change, else None."""
        if ok:
            self._fail_since_us = None
            if self._pass_since_us is None:
                self._pass_since_us = time_us
            if not self.trusted and time_us - self._pass_since_us >= self.recover_time_us:
                self.trusted = True
                self.reason = ""
                self.events.append((time_us, "trusted"))
                return "trusted"
            return None
        self._pass_since_us = None
        if self._fail_since_us is None:
            self._fail_since_us = time_us
        if self.trusted and time_us - self._fail_since_us >= self.fault_time_us:
            self.trusted = False
            self.reason = reason
            self.events.append((time_us, "distrusted"))
            return "distrusted"
        return None

    def refuse(self, time_us: int, reason: str) -> str | None:
        self.refused += 1
        return self.record(time_us, False, reason)

    def summary(self) -> dict:
        return {"refused": self.refused, "rejected": self.rejected, "fused": self.fused,
                "trusted": self.trusted, "test_ratio": round(self.test_ratio, 4)}


__all__ = ["SensorHealth"]
