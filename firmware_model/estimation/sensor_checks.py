"""Per-sensor health of the EKF: refusals, innovation-gate rejections, trust and its loss.

Every sample of a sensor ends in one of three ways, counted here:

* **refused** — not a number, or outside what the sensor can read (the check is the
  caller's: :mod:`firmware_model.estimation.ekf`); never fused;
* **rejected** — its innovation test ratio (innovation² / (gate² · S), worst axis, as
  EKF2) is above 1; not fused;
* **passed** — fused (unless the sensor is distrusted).

A sensor's *failing share* is an exponential average of its outcomes (1 = failed) with
time constant ``fault_time_s / ln 2``: failing every sample it crosses ½ after
``fault_time_s``, a sensor that fails 90 % of its samples (garbage that now and then
lands in range) a little later. Above ½ the sensor is *distrusted*: left out of the
fusion, its health bit cleared, one event. A distrusted sensor keeps being tested
(innovations computed, not fused) and is trusted again once its share has stayed under
0.1 for ``recover_time_s``. A sample whose outcome says nothing about the sensor (its
innovation failed while the IMU itself is suspect) is not recorded. Pure bookkeeping on
simulation time.
"""

from __future__ import annotations

import math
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
    nis_sum: float = 0.0          # Σ yᵀ S⁻¹ y over the fused samples
    nis_dof: int = 0              # Σ of their dimensions (mean NIS per dof → 1 when consistent)
    reason: str = ""
    events: list = field(default_factory=list)

    share: float = 0.0
    _last_us: int | None = None
    _low_since_us: int | None = None

    def record(self, time_us: int, ok: bool, reason: str = "") -> str | None:
        """One sample's outcome; returns ``"distrusted"`` / ``"trusted"`` on a change, else None."""
        tau_us = self.fault_time_us / math.log(2.0)
        gain = 1.0 if self._last_us is None else min(1.0, max(0, time_us - self._last_us) / tau_us)
        self._last_us = time_us
        self.share += ((0.0 if ok else 1.0) - self.share) * gain
        if not ok:
            self._last_reason = reason
        if self.trusted:
            if self.share > 0.5:
                self.trusted = False
                self.reason = getattr(self, "_last_reason", reason)
                self._low_since_us = None
                self.events.append((time_us, "distrusted"))
                return "distrusted"
            return None
        if self.share < 0.1:
            if self._low_since_us is None:
                self._low_since_us = time_us
            if time_us - self._low_since_us >= self.recover_time_us:
                self.trusted = True
                self.reason = ""
                self.events.append((time_us, "trusted"))
                return "trusted"
        else:
            self._low_since_us = None
        return None

    def refuse(self, time_us: int, reason: str) -> str | None:
        self.refused += 1
        return self.record(time_us, False, reason)

    def summary(self) -> dict:
        return {"refused": self.refused, "rejected": self.rejected, "fused": self.fused,
                "trusted": self.trusted, "test_ratio": round(self.test_ratio, 4),
                "nis_per_dof": round(self.nis_sum / self.nis_dof, 4) if self.nis_dof else None}


__all__ = ["SensorHealth"]
