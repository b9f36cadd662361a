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
* **Auto-disarm** — ``COM_DISARM_LAND`` s after a landing is detected, and
  ``COM_DISARM_PRFLT`` s after arming when the vehicle never took off.
* **Failure detector** — a detected motor failure: ``FD_MOT_ACT`` (warn, land, terminate).
* **Estimator degraded** — the EKF distrusted a sensor it flies on: held on a fallback (a gyro
  replaced by the motion capture's rates) → land where the vehicle is; nothing to replace it (the
  gyro with GPS aiding) → flight termination (:meth:`FailsafeManager.on_estimator_degraded`).
* **Attitude failure** — roll or pitch beyond ``FD_FAIL_R`` / ``FD_FAIL_P`` for
  ``FD_FAIL_R_TTRI`` / ``FD_FAIL_P_TTRI`` s (the controller's detector,
  :class:`firmware_model.control.failure_detector.AttitudeFailureDetector`, cuts the motors
  at that tick; the manager records the event, :func:`attitude_failure_event`, and ends the
  flight: a termination latches, a lockdown on take-off only disarms, a warning does neither).

Values and meanings are PX4's (v1.14); where this vehicle's default differs from PX4's
the field says why.

:class:`FailsafeManager` runs them for one vehicle, as PX4's commander runs its failsafe
state machine: it watches, records each event (log line, STATUSTEXT, ``failsafe_events``),
keeps the action in force (only a worse one replaces it) and has its host carry the action
out (:class:`FailsafeHost`: the commander by modes, the scenario driver by flight tasks).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np

from foldquad_core.config import ConfigError
from foldquad_core.messages import BatteryStatus, StateEstimate
from foldquad_core.px4_vocabulary import Mode, Severity
from foldquad_core.tunables import tunable, validate
from foldquad_core.finite import all_finite
from firmware_model.control.failure_detector import (ATTITUDE_ACTION_LOCKDOWN, ATTITUDE_ACTION_TERMINATE,
                                                     MOTOR_ACTION_LAND, MOTOR_ACTION_TERMINATE, AttitudeFailure)
from firmware_model.mission.executor import LandDetector
from firmware_model.mission.items import Land, LoiterTime, Mission, MissionRejection, MissionResult, Takeoff, Waypoint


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
    com_disarm_prflt_s : float
        [COM_DISARM_PRFLT] disarm this long after arming when no take-off was detected
        since, s; <= 0 = off (PX4: default 10 s, negative off).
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
    com_disarm_prflt_s: float = tunable(10.0, unit="s", min=-1.0, max=20.0, param="COM_DISARM_PRFLT",
                                        description="disarm this long after arming if the vehicle has not taken "
                                                    "off (<= 0 = off)")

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
# Attitude failure (FD_FAIL_R / FD_FAIL_P)
# --------------------------------------------------------------------------------------
def attitude_failure_failsafe_action(failure: AttitudeFailure) -> FailsafeAction:
    """The failsafe action of an attitude failure: termination, lockdown (disarm) or warning (pure)."""
    if failure.action == ATTITUDE_ACTION_TERMINATE:
        return FailsafeAction.TERMINATE
    if failure.action == ATTITUDE_ACTION_LOCKDOWN:
        return FailsafeAction.DISARM
    return FailsafeAction.WARN


def attitude_failure_event(failure: AttitudeFailure) -> dict:
    """The ``failsafe_events`` entry of an attitude failure (fc_summary.json, summary.json)."""
    return {"event": "attitude_failure", "t_s": round(failure.t_s, 4),
            "action": attitude_failure_failsafe_action(failure).name.lower(),
            "detail": f"{failure.axis} {failure.angle_deg:.1f} deg beyond {failure.limit_deg} deg for "
                      f"{failure.beyond_s:.2f} s"}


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


def mission_geofence_rejection(mission: Mission, config: FailsafeConfig) -> MissionRejection | None:
    """The first mission item whose target is outside the geofence, as a MISSION_ACK rejection.

    MAV_MISSION_INVALID_PARAM5_X/6_Y (horizontal) or 7 (altitude) names the coordinate.
    """
    for item in mission.items:
        if isinstance(item, (Waypoint, LoiterTime)):
            p = item.position_ned_m
        elif isinstance(item, Takeoff):
            p = (0.0, 0.0, item.down_m)
        elif isinstance(item, Land) and item.horizontal_ned_m is not None:
            p = (*item.horizontal_ned_m, 0.0)
        else:
            continue
        why = geofence_violation(p, config)
        if why:
            if "GF_MAX_VER_DIST" in why:
                result = MissionResult.INVALID_PARAM7
            else:
                result = MissionResult.INVALID_PARAM5_X if abs(p[0]) >= abs(p[1]) else MissionResult.INVALID_PARAM6_Y
            return MissionRejection(result, item.seq, f"geofence: item {item.seq} is {why}")
    return None


# --------------------------------------------------------------------------------------
# The failsafe manager
# --------------------------------------------------------------------------------------
class FailsafeHost(Protocol):
    """What the failsafe manager acts on: the commander (modes) or the scenario driver (tasks)."""

    @property
    def armed(self) -> bool: ...

    @property
    def mode(self) -> Mode:
        """The flight mode; an action stays in force while the mode it set holds."""
        ...

    def failsafe_hold(self) -> None:
        """Hold where the vehicle is (AUTO.LOITER)."""
        ...

    def failsafe_return(self) -> None:
        """Return home and land (AUTO.RTL), or land here if a return is refused."""
        ...

    def failsafe_land(self) -> None:
        """Land where the vehicle is (AUTO.LAND)."""
        ...

    def failsafe_blind_descent(self) -> None:
        """Stop every task: the process flies the blind descent from now on (mode AUTO.LAND)."""
        ...

    def disarm(self, text: str) -> None:
        """Motors off, tasks ended (calls :meth:`FailsafeManager.on_disarmed`); ``text`` says why."""
        ...

    def auto_disarm(self, text: str = "landed, disarmed") -> None:
        """COM_DISARM_LAND / COM_DISARM_PRFLT: disarm on the ground and hold there (AUTO.LOITER);
        ``text`` says why (log line and STATUSTEXT)."""
        ...


class FailsafeManager:
    """The failsafes of one vehicle (module docstring, docs/failsafes.md).

    Parameters
    ----------
    config : FailsafeConfig
        Replaced by the host on a parameter change (``manager.config = ...``).
    detector : LandDetector
        The host's land detector (hold/return/land do nothing on the ground; auto-disarm).
    host : FailsafeHost
    log : callable
        One line per event (``failsafe: <event> at t=… s (detail) -> action``).
    notify : callable
        ``(text, severity)`` for ground stations (STATUSTEXT); a no-op without one.
    operator_clock : callable, optional
        The clock of whoever is expected to act (the ground station's: wall time), s. With
        one, COM_DISARM_PRFLT waits its time on both clocks: at ``--speed`` 20 ten simulated
        seconds are half a second of the operator's (and a script's arm-then-take-off spans a
        heartbeat of wall time), in a slowed simulation the vehicle still spins 10 simulated
        seconds. None (a scenario: no operator): simulation time only.
    """

    def __init__(self, config: FailsafeConfig, detector: LandDetector, host: FailsafeHost,
                 log: Callable[[str], None], notify: Callable[[str, Severity], None],
                 operator_clock: Callable[[], float] | None = None) -> None:
        self.config = config
        self.detector = detector
        self.host = host
        self._log = log
        self._notify = notify
        self.battery_monitor = BatteryMonitor()
        self.geofence_monitor = GeofenceMonitor()
        self.sensor_watchdog = SensorWatchdog()
        self._watched_estimate: StateEstimate | None = None
        #: The failsafe action in force and the mode it put the vehicle in (a mode change by
        #: the ground station ends it); a later failsafe only replaces it by a worse action.
        self._action = FailsafeAction.NONE
        self._mode: Mode | None = None
        self.terminated = False
        self.blind_descent = False
        self.datalink_lost = False
        self._airborne_since_arming = False
        self._landed_since_s: float | None = None
        self._armed_at_s: float | None = None
        self._operator_clock = operator_clock
        self._armed_at_operator_s: float | None = None
        self.t_s = 0.0
        #: Every failsafe event: {"event", "t_s", "action", "detail"} (fc_summary.json).
        self.events: list[dict] = []
        #: Events whose action was carried out (more than a warning).
        self.actions_taken = 0

    # -- recording and acting ------------------------------------------------------------
    def trigger(self, event: str, action: FailsafeAction, detail: str,
                severity: Severity = Severity.WARNING) -> None:
        """Record a failsafe event (log line, STATUSTEXT, ``events``) and apply its action."""
        t = self.t_s
        act = "" if action is FailsafeAction.NONE else action.name.lower()
        # an action that will not be taken is named as such: "-> rtl" on a disarmed vehicle
        # (a ground station gone after the landing) would say it returns when nothing flies
        skip = self._not_taken(action) if action > FailsafeAction.WARN else ""
        outcome = "" if not act else (f" -> {act}" if not skip else f" ({act} not taken: {skip})")
        self.events.append({"event": event, "t_s": round(t, 4), "action": act, "detail": detail})
        self._log(f"failsafe: {event} at t={t:.2f} s" + (f" ({detail})" if detail else "") + outcome)
        self._notify(f"failsafe: {event.replace('_', ' ')}: {detail}" + outcome, severity)
        if action > FailsafeAction.WARN:
            self.actions_taken += 1
            self._apply(action)

    def _not_taken(self, action: FailsafeAction) -> str:
        """Why :meth:`_apply` will not take ``action`` now ("" when it will)."""
        if not self.host.armed:
            return "disarmed"
        if action <= self.action:
            return f"{self.action.name.lower()} already under way"
        if action in (FailsafeAction.HOLD, FailsafeAction.RTL, FailsafeAction.LAND) and self.detector.landed:
            return "on the ground"
        return ""

    @property
    def action(self) -> FailsafeAction:
        """The failsafe action in force (NONE once the mode was changed from the one it set)."""
        return self._action if self.host.mode is self._mode else FailsafeAction.NONE

    def _apply(self, action: FailsafeAction) -> None:
        host = self.host
        if self._not_taken(action):
            # nothing flies, something at least as severe is already under way, or on the ground
            # (auto-disarm takes care of it): _record named the reason
            return
        if action is FailsafeAction.HOLD:
            host.failsafe_hold()
        elif action is FailsafeAction.RTL:
            host.failsafe_return()
        elif action is FailsafeAction.LAND:
            host.failsafe_land()
        elif action is FailsafeAction.DISARM:
            host.disarm("disarmed by failsafe")
            return
        elif action is FailsafeAction.TERMINATE:
            self.terminate()
            return
        self._action, self._mode = action, host.mode

    def terminate(self) -> None:
        """Flight termination (PX4): motors off at once, no re-arming until a restart."""
        self.host.disarm("flight terminated: motors off")
        self.terminated = True

    # -- the host's arming -----------------------------------------------------------------
    def on_armed(self) -> None:
        """The vehicle was armed: COM_DISARM_LAND counts only after this flight's take-off,
        COM_DISARM_PRFLT from the next check on (the arming time is that check's)."""
        self._airborne_since_arming = False
        self._landed_since_s = None
        self._armed_at_s = None
        self._armed_at_operator_s = None
        self._action, self._mode = FailsafeAction.NONE, None

    def on_disarmed(self) -> None:
        """The vehicle was disarmed (any reason): no action in force, no blind descent."""
        self._action, self._mode = FailsafeAction.NONE, None
        self._airborne_since_arming = False
        self._landed_since_s = None
        self._armed_at_s = None
        self._armed_at_operator_s = None
        self.blind_descent = False

    # -- checks, each tick -------------------------------------------------------------------
    def watch_estimate(self, t_s: float, estimate: StateEstimate | None) -> None:
        """Before the controller runs: the stale-sensor watchdog (FQ_SENS_TOUT)."""
        self.t_s = t_s
        est = estimate
        finite = est is not None and bool(all_finite(est.position_ned_m)
                                          and all_finite(est.quaternion_wxyz))
        # a new estimate is a new object (each decoded ODOMETRY is one; a stale one is handed on again)
        new = est is not None and est is not self._watched_estimate
        self._watched_estimate = est
        change = self.sensor_watchdog.update(int(round(t_s * 1e6)), new, finite, self.config)
        timeout = self.config.sensor_timeout_ms
        if change == "lost":
            if self.host.armed and not self.detector.landed:
                self.blind_descent = True
                self.trigger("sensors_stale", FailsafeAction.NONE,
                             f"no fresh state estimate for {timeout:g} ms: blind descent, disarm on touchdown",
                             Severity.CRITICAL)
                self.host.failsafe_blind_descent()
                self._action, self._mode = FailsafeAction.LAND, self.host.mode
            else:
                self.trigger("sensors_stale", FailsafeAction.NONE, f"no fresh state estimate for {timeout:g} ms",
                             Severity.CRITICAL)
        elif change == "regained":
            self.trigger("sensors_regained", FailsafeAction.NONE, "state estimate fresh again"
                         + (": blind descent continues to the ground" if self.blind_descent else ""))

    def check(self, t_s: float, estimate: StateEstimate, battery: BatteryStatus | None) -> None:
        """After the controller ran (and the land detector was fed): battery, geofence, auto-disarm."""
        self.t_s = t_s
        self._check_battery(battery)
        self._check_geofence(estimate)
        self._check_auto_disarm(t_s)

    def _check_battery(self, b: BatteryStatus | None) -> None:
        if b is None:
            return
        level = self.battery_monitor.update(b.remaining, self.config)
        if level is None:
            return
        action = low_battery_action(level, self.config.com_low_bat_act)
        sev = Severity.WARNING if level is BatteryLevel.LOW else Severity.CRITICAL
        self.trigger(f"battery_{level.name.lower()}", action,
                     f"{100 * b.remaining:.0f} % remaining, {b.voltage_v:.2f} V", sev)

    def _check_geofence(self, est: StateEstimate) -> None:
        why = self.geofence_monitor.update(est.position_ned_m, self.config)
        if why and self.host.armed:
            self.trigger("geofence_breach", self.config.geofence_action, why, Severity.CRITICAL)

    def _check_auto_disarm(self, t_s: float) -> None:
        """COM_DISARM_LAND: disarm this long after the land detector says landed (after a flight);
        COM_DISARM_PRFLT: disarm this long after arming when the vehicle never left the ground."""
        if not self.host.armed:
            return
        if self._armed_at_s is None:
            self._armed_at_s = t_s
            if self._operator_clock is not None:
                self._armed_at_operator_s = self._operator_clock()
        if not self.detector.landed:
            self._airborne_since_arming = True
            self._landed_since_s = None
            return
        if not self._airborne_since_arming:
            prflt = self.config.com_disarm_prflt_s
            waited = t_s - self._armed_at_s >= prflt - 1e-9 and (
                self._armed_at_operator_s is None
                or self._operator_clock() - self._armed_at_operator_s >= prflt - 1e-9)
            if prflt > 0.0 and waited:
                self.trigger("preflight_disarm", FailsafeAction.NONE,
                             f"no take-off {prflt:g} s after arming (COM_DISARM_PRFLT)", Severity.INFO)
                self.host.auto_disarm("disarmed: no take-off")
            return
        delay = self.config.com_disarm_land_s
        if delay <= 0.0:
            return
        if self._landed_since_s is None:
            self._landed_since_s = t_s
        elif t_s - self._landed_since_s >= delay - 1e-9:
            self.trigger("auto_disarm", FailsafeAction.NONE, f"landed for {delay:g} s (COM_DISARM_LAND)",
                         Severity.INFO)
            self.host.auto_disarm()

    # -- events from outside ------------------------------------------------------------------
    def on_blind_touchdown(self) -> None:
        """The blind descent sensed the ground: disarm (the stale-sensor failsafe ends here)."""
        if self.blind_descent:
            self.trigger("blind_touchdown", FailsafeAction.NONE, "touchdown sensed by the IMU and baro: disarmed",
                         Severity.CRITICAL)
            self.host.disarm("landed (blind), disarmed")
            self.detector.landed = True

    def on_failure_notices(self, notices: Sequence[tuple[float, str]], motor_action: int,
                           attitude_failure: AttitudeFailure | None = None) -> None:
        """New findings of the controller's failure detector: report each, take the motor action
        and the attitude failure's (``attitude_failure``: the detector's latched one, if any)."""
        for t_n, text in notices:
            self.actions_taken += 1
            self._log(f"{text} at t={t_n:.2f} s")
            self._notify(f"{text} at t={t_n:.2f} s", Severity.CRITICAL)
        if any(text.startswith("motor ") for _, text in notices):
            if motor_action == MOTOR_ACTION_TERMINATE:
                # the controller already stopped the motors; end the flight's tasks too
                self.host.disarm("flight terminated (motor failure)")
            elif motor_action == MOTOR_ACTION_LAND and self.host.armed and not self.detector.landed:
                self.host.failsafe_land()
        fa = attitude_failure
        if fa is not None and any(text.startswith("attitude failure") for _, text in notices):
            # FD_FAIL_R/P: the controller already cut the motors (lockdown or termination)
            self.events.append(attitude_failure_event(fa))
            if fa.action == ATTITUDE_ACTION_TERMINATE:
                self.terminate()
            elif fa.action == ATTITUDE_ACTION_LOCKDOWN:
                self.host.disarm("lockdown: attitude failure on take-off, disarmed")

    def on_estimator_degraded(self, sensor: str, detail: str, estimate_held: bool = True,
                              termination_allowed: bool = True) -> None:
        """The onboard estimator stopped trusting ``sensor``, one it flies on.

        ``estimate_held``: a fallback holds the estimate (the gyro: rates from the motion capture's
        attitudes): land where the vehicle is, as PX4 lands when its EKF can only hold a degraded
        solution. Not held (the gyro with GPS aiding: nothing measures the attitude fast enough): flight
        termination, so that the vehicle falls where it is instead of flying a garbage gyro under power
        (the blind descent would); a warning only when ``termination_allowed`` is False
        (``CBRK_FLIGHTTERM``). Once per flight (the caller's), the action latches."""
        if not self.host.armed or self.detector.landed:
            self.trigger(f"{sensor}_lost", FailsafeAction.NONE, detail, Severity.CRITICAL)
            return
        if estimate_held:
            self.trigger(f"{sensor}_lost", FailsafeAction.LAND, detail, Severity.CRITICAL)
        elif termination_allowed:
            self.trigger(f"{sensor}_lost", FailsafeAction.TERMINATE, detail, Severity.EMERGENCY)
        else:
            self.trigger(f"{sensor}_lost", FailsafeAction.WARN, detail + " (CBRK_FLIGHTTERM: no termination)",
                         Severity.EMERGENCY)

    def on_datalink_lost(self, silent_s: float) -> None:
        """The ground station's heartbeat stopped (the link measures it on wall time): NAV_DLL_ACT."""
        if self.datalink_lost:
            return
        self.datalink_lost = True
        self.trigger("datalink_lost", self.config.datalink_action,
                     f"{silent_s:.1f} s without a ground-station heartbeat", Severity.CRITICAL)

    def on_datalink_regained(self) -> None:
        if self.datalink_lost:
            self.datalink_lost = False
            self.trigger("datalink_regained", FailsafeAction.NONE, "ground-station heartbeat back", Severity.INFO)


__all__ = ["attitude_failure_event", "attitude_failure_failsafe_action", "BatteryLevel", "BatteryMonitor",
           "COM_LOW_BAT_ACT_VALUES", "FailsafeAction", "FailsafeConfig",
           "FailsafeHost", "FailsafeManager", "GF_ACTION_ACTIONS", "GeofenceMonitor", "NAV_DLL_ACT_ACTIONS",
           "SensorWatchdog", "battery_level", "clamp_to_geofence", "geofence_violation", "low_battery_action",
           "mission_geofence_rejection"]
