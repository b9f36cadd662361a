"""Failsafe logic of the controller: PX4's parameters and actions as pure functions and
small state machines (no sockets, no clocks of their own; docs/failsafes.md).

* **Data-link loss** — ``NAV_DLL_ACT`` after ``COM_DL_LOSS_T`` s without a ground-station
  heartbeat (the link measures the silence on wall time).
* **Geofence** — a cylinder about home: ``GF_MAX_HOR_DIST`` (horizontal radius, m) and
  ``GF_MAX_VER_DIST`` (height above home, m), 0 = that limit off. Setpoints outside are
  refused (commands, missions) or clamped (offboard); a flown position outside triggers
  ``GF_ACTION`` once per breach.
* **Battery** — ``BAT_LOW_THR`` > ``BAT_CRIT_THR`` > ``BAT_EMERGEN_THR`` (remaining
  fractions) and ``COM_LOW_BAT_ACT``; the level only ever gets worse (as PX4's warning).
* **Stale sensors** — no fresh state estimate for ``sensor_timeout_ms`` (simulation time)
  → a blind descent (:mod:`firmware_model.control.blind_descent`).
* **Auto-disarm** — ``COM_DISARM_LAND`` s after a landing is detected.

Values and meanings are PX4's (v1.14); where this vehicle's default differs from PX4's
the field says why.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from foldquad_core.config import ConfigError
from foldquad_core.tunables import tunable, validate


class FailsafeAction(IntEnum):
    """What a failsafe does, ordered by severity (a running action is only replaced by a worse one)."""

    NONE = 0
    WARN = 1
    HOLD = 2
    RTL = 3
    LAND = 4
    DISARM = 5
    TERMINATE = 6


#: ``NAV_DLL_ACT`` value → action (PX4: 0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm).
NAV_DLL_ACT_ACTIONS = {0: FailsafeAction.NONE, 1: FailsafeAction.HOLD, 2: FailsafeAction.RTL,
                       3: FailsafeAction.LAND, 5: FailsafeAction.TERMINATE, 6: FailsafeAction.DISARM}
#: ``GF_ACTION`` value → action (PX4: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land).
GF_ACTION_ACTIONS = {0: FailsafeAction.NONE, 1: FailsafeAction.WARN, 2: FailsafeAction.HOLD,
                     3: FailsafeAction.RTL, 4: FailsafeAction.TERMINATE, 5: FailsafeAction.LAND}
#: ``COM_LOW_BAT_ACT`` values (PX4: 0 warning, 2 land at critical, 3 return at critical and
#: land at emergency; 1 is unused since PX4 v1.13).
COM_LOW_BAT_ACT_VALUES = (0, 2, 3)


class BatteryLevel(IntEnum):
    """Battery warning level, valued as MAV_BATTERY_CHARGE_STATE (BATTERY_STATUS.charge_state)."""

    OK = 1
    LOW = 2
    CRITICAL = 3
    EMERGENCY = 4


@dataclass(frozen=True)
class FailsafeConfig:
    """Failsafe parameters (``configs/gcs.yaml`` section ``failsafe``; PX4 names in brackets).

    Attributes
    ----------
    nav_dll_act : int
        [NAV_DLL_ACT] data-link loss action. Default 2 (return), where PX4 ships 0: this
        vehicle has no RC link to fall back on, so a vehicle that lost its only link and
        carried on would fly its mission or hover until the battery is empty; returning
        brings it back to the operator (home) and lands it there, and a mission that is
        already landing just lands.
    gf_action : int
        [GF_ACTION] geofence breach action (PX4 default 2, hold).
    gf_max_hor_dist_m : float
        [GF_MAX_HOR_DIST] largest horizontal distance from home, m; 0 = off. Default 100 m
        where PX4 ships 0 (off): a SITL vehicle flown by scripts gets a fence by default.
    gf_max_ver_dist_m : float
        [GF_MAX_VER_DIST] largest height above home, m; 0 = off. Default 50 m (the
        commander's altitude limit) where PX4 ships 0.
    bat_low_thr, bat_crit_thr, bat_emergen_thr : float
        [BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR] remaining-charge fractions of the
        three warning levels (PX4 defaults 0.15, 0.07, 0.05); low > critical > emergency.
    com_low_bat_act : int
        [COM_LOW_BAT_ACT] 0 warn only, 2 land at critical, 3 return at critical and land at
        emergency. Default 3 where PX4 ships 0: with 0 a vehicle left hovering flies on until
        the ESCs' low-voltage cut-off stops the motors in the air.
    sensor_timeout_ms : float
        No fresh state estimate for this long (simulation time) → blind descent, ms.
    com_disarm_land_s : float
        [COM_DISARM_LAND] disarm this long after a landing is detected, s; 0 = off
        (PX4 default 2 s).
    """

    nav_dll_act: int = tunable(2, unit="", min=0, max=6, param="NAV_DLL_ACT",
                               description="data-link loss action: 0 off, 1 hold, 2 return, 3 land, 5 terminate, "
                                           "6 disarm")
    gf_action: int = tunable(2, unit="", min=0, max=5, param="GF_ACTION",
                             description="geofence breach action: 0 none, 1 warning, 2 hold, 3 return, "
                                         "4 terminate, 5 land")
    gf_max_hor_dist_m: float = tunable(100.0, unit="m", min=0.0, max=10_000.0, param="GF_MAX_HOR_DIST",
                                       description="geofence: largest horizontal distance from home (0 = off)")
    gf_max_ver_dist_m: float = tunable(50.0, unit="m", min=0.0, max=10_000.0, param="GF_MAX_VER_DIST",
                                       description="geofence: largest height above home (0 = off)")
    bat_low_thr: float = tunable(0.15, unit="", min=0.0, max=1.0, param="BAT_LOW_THR",
                                 description="battery low level: remaining charge fraction (warning)")
    bat_crit_thr: float = tunable(0.07, unit="", min=0.0, max=1.0, param="BAT_CRIT_THR",
                                  description="battery critical level: remaining charge fraction (COM_LOW_BAT_ACT)")
    bat_emergen_thr: float = tunable(0.05, unit="", min=0.0, max=1.0, param="BAT_EMERGEN_THR",
                                     description="battery emergency level: remaining charge fraction "
                                                 "(COM_LOW_BAT_ACT)")
    com_low_bat_act: int = tunable(3, unit="", min=0, max=3, param="COM_LOW_BAT_ACT",
                                   description="low-battery action: 0 warning, 2 land at critical, 3 return at "
                                               "critical and land at emergency")
    sensor_timeout_ms: float = tunable(200.0, unit="ms", min=10.0, max=10_000.0, param="FQ_SENS_TOUT",
                                       description="no fresh state estimate this long: blind descent, disarm on "
                                                   "touchdown")
    com_disarm_land_s: float = tunable(2.0, unit="s", min=0.0, max=60.0, param="COM_DISARM_LAND",
                                       description="disarm this long after a landing is detected (0 = off)")

    def __post_init__(self) -> None:
        validate(self)
        for name, allowed in (("nav_dll_act", NAV_DLL_ACT_ACTIONS), ("gf_action", GF_ACTION_ACTIONS),
                              ("com_low_bat_act", COM_LOW_BAT_ACT_VALUES)):
            v = getattr(self, name)
            if v not in allowed:
                raise ConfigError("<FailsafeConfig>", name, v, f"{name.upper()} must be one of "
                                                               f"{sorted(allowed)} (docs/failsafes.md)")
        if not self.bat_low_thr > self.bat_crit_thr > self.bat_emergen_thr:
            raise ConfigError("<FailsafeConfig>", "bat_crit_thr", self.bat_crit_thr,
                              f"battery thresholds must satisfy BAT_LOW_THR > BAT_CRIT_THR > BAT_EMERGEN_THR "
                              f"(got {self.bat_low_thr}, {self.bat_crit_thr}, {self.bat_emergen_thr})")

    @property
    def datalink_action(self) -> FailsafeAction:
        return NAV_DLL_ACT_ACTIONS[self.nav_dll_act]

    @property
    def geofence_action(self) -> FailsafeAction:
        return GF_ACTION_ACTIONS[self.gf_action]


# --------------------------------------------------------------------------------------
# Battery
# --------------------------------------------------------------------------------------
def battery_level(remaining: float, config: FailsafeConfig) -> BatteryLevel:
    """Warning level of a remaining-charge fraction (a non-finite one counts as OK: no data)."""
    if not math.isfinite(remaining):
        return BatteryLevel.OK
    if remaining <= config.bat_emergen_thr:
        return BatteryLevel.EMERGENCY
    if remaining <= config.bat_crit_thr:
        return BatteryLevel.CRITICAL
    if remaining <= config.bat_low_thr:
        return BatteryLevel.LOW
    return BatteryLevel.OK


def low_battery_action(level: BatteryLevel, com_low_bat_act: int) -> FailsafeAction:
    """PX4's COM_LOW_BAT_ACT at a warning level."""
    if level is BatteryLevel.OK:
        return FailsafeAction.NONE
    if level is BatteryLevel.LOW or com_low_bat_act == 0:
        return FailsafeAction.WARN
    if com_low_bat_act == 2:
        return FailsafeAction.LAND
    return FailsafeAction.RTL if level is BatteryLevel.CRITICAL else FailsafeAction.LAND


class BatteryMonitor:
    """Latches the worst warning level seen; :meth:`update` returns a newly entered level."""

    def __init__(self) -> None:
        self.level = BatteryLevel.OK

    def update(self, remaining: float, config: FailsafeConfig) -> BatteryLevel | None:
        new = battery_level(remaining, config)
        if new > self.level:
            self.level = new
            return new
        return None


# --------------------------------------------------------------------------------------
# Geofence (a cylinder about home, NED origin)
# --------------------------------------------------------------------------------------
def geofence_violation(position_ned_m: Sequence[float], config: FailsafeConfig) -> str:
    """Why a position is outside the fence ("" if inside, or if the fence is off)."""
    n, e, d = (float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2]))
    hor = math.hypot(n, e)
    if config.gf_max_hor_dist_m > 0.0 and hor > config.gf_max_hor_dist_m:
        return f"{hor:.1f} m from home > GF_MAX_HOR_DIST {config.gf_max_hor_dist_m:g} m"
    if config.gf_max_ver_dist_m > 0.0 and -d > config.gf_max_ver_dist_m:
        return f"{-d:.1f} m above home > GF_MAX_VER_DIST {config.gf_max_ver_dist_m:g} m"
    return ""


def clamp_to_geofence(position_ned_m: Sequence[float], config: FailsafeConfig) -> tuple[tuple[float, float, float], bool]:
    """The nearest point inside the fence, and whether the position had to move."""
    n, e, d = (float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2]))
    moved = False
    hor = math.hypot(n, e)
    r = config.gf_max_hor_dist_m
    if r > 0.0 and hor > r:
        n, e = n * r / hor, e * r / hor
        moved = True
    h = config.gf_max_ver_dist_m
    if h > 0.0 and -d > h:
        d = -h
        moved = True
    return (n, e, d), moved


class GeofenceMonitor:
    """Reports a breach once when the flown position leaves the fence; re-arms once back inside."""

    def __init__(self) -> None:
        self.breached = False

    def update(self, position_ned_m: Sequence[float], config: FailsafeConfig) -> str:
        """The reason of a *new* breach, else ""."""
        if not all(math.isfinite(float(v)) for v in position_ned_m):
            return ""
        why = geofence_violation(position_ned_m, config)
        if why and not self.breached:
            self.breached = True
            return why
        if not why:
            self.breached = False
        return ""


# --------------------------------------------------------------------------------------
# Stale sensors
# --------------------------------------------------------------------------------------
class SensorWatchdog:
    """Tracks how long ago a new state estimate arrived, at each controller tick (simulation time).

    Freshness is "a new estimate arrived since the last tick", not "its stamp equals the
    tick": with the SITL's sensor-latency emulation every estimate is stamped in the past
    and is still fresh. :meth:`update` returns ``"lost"`` on the tick the last new, finite
    estimate is more than ``sensor_timeout_ms`` old, ``"regained"`` on the tick one is back,
    else "".
    """

    def __init__(self) -> None:
        self.stale = False
        self._last_fresh_us: int | None = None

    def update(self, t_us: int, new_estimate: bool, estimate_finite: bool, config: FailsafeConfig) -> str:
        if new_estimate and estimate_finite:
            self._last_fresh_us = t_us
            if self.stale:
                self.stale = False
                return "regained"
            return ""
        if self._last_fresh_us is None:
            return ""   # never had an estimate: nothing was flying on it (the pre-arm check refuses)
        if not self.stale and (t_us - self._last_fresh_us) * 1e-3 > config.sensor_timeout_ms:
            self.stale = True
            return "lost"
        return ""


__all__ = ["BatteryLevel", "BatteryMonitor", "COM_LOW_BAT_ACT_VALUES", "FailsafeAction", "FailsafeConfig",
           "GF_ACTION_ACTIONS", "GeofenceMonitor", "NAV_DLL_ACT_ACTIONS", "SensorWatchdog", "battery_level",
           "clamp_to_geofence", "geofence_violation", "low_battery_action"]
