"""The commander's command handlers: the entry points the ground-station link calls for a
COMMAND_LONG / COMMAND_INT, and what they answer (:class:`CommandResult`).

:class:`CommanderCommands` is the part of the :class:`~firmware_model.mission.commander.Commander`
that checks and carries out a command that is not arming or a plain mode switch: the mode
commands with parameters (DO_SET_MODE's PX4 encoding, NAV_TAKEOFF's altitude, NAV_LAND,
NAV_RETURN_TO_LAUNCH), the mission (MISSION_START, DO_SET_MISSION_CURRENT, a newly accepted
mission), navigation (DO_REPOSITION, DO_CHANGE_SPEED) and the arms (the formation change
31010 and DO_SET_ACTUATOR, long commands whose progress and end are queued as events). The
commander inherits them, so ``commander.takeoff(...)`` and the rest are called as before;
the state machine they end in (``set_mode``, ``arm``, the tasks) stays in ``commander.py``.

A handler validates its parameters first and answers a specific :class:`CommandResult`
(DENIED naming the parameter and value, TEMPORARILY_REJECTED while the arms are busy), and
acts only through the commander's modes, tasks and controller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foldquad_core.constants import MAV_CMD_FORMATION
from foldquad_core.messages import ActuatorStatus, StateEstimate
from foldquad_core.mission_wire import MavCmd
from foldquad_core.px4_vocabulary import MavResult, Mode, mode_from_px4
from firmware_model.mission.executor import (Event, EventKind, FormationTask, Severity, TaskStatus,
                                             arm_targets_from_normalised, statustext)
from firmware_model.mission.items import Mission, MissionState

#: MAV_CMD value of DO_SET_ACTUATOR, a long-running command the commander reports on (the
#: other is the formation change, foldquad_core.constants.MAV_CMD_FORMATION); declared once,
#: in the mission wire vocabulary.
CMD_DO_SET_ACTUATOR = int(MavCmd.DO_SET_ACTUATOR)


@dataclass(frozen=True)
class CommandResult:
    """Answer of a command entry point.

    Attributes
    ----------
    result : MavResult
    reason : str
        Why (for DENIED, TEMPORARILY_REJECTED, FAILED, UNSUPPORTED); "" otherwise.
    """

    result: MavResult
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result in (MavResult.ACCEPTED, MavResult.IN_PROGRESS)


ACCEPTED = CommandResult(MavResult.ACCEPTED)


def _denied(reason: str) -> CommandResult:
    return CommandResult(MavResult.DENIED, reason)


def _busy(reason: str) -> CommandResult:
    return CommandResult(MavResult.TEMPORARILY_REJECTED, reason)


def _finite(v: float | None) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


# --------------------------------------------------------------------------------------
# The command handlers (inherited by the Commander)
# --------------------------------------------------------------------------------------
class CommanderCommands:
    """The Commander's command entry points (see the module docstring).

    Not used on its own: it works on the commander's state (``mode``, ``ctrl``, ``config``,
    ``executor``, ``detector``, ``estimate``, ``actuators``, ``t_s``, ``formation_names``,
    ``counters``, ``_task``, ``_formation``, ``_formation_command``, ``_formation_progress``,
    ``_takeoff_down_m``) and its state machine (``set_mode``, ``_enter_hold``,
    ``_estimate_or_home``, ``geofence_reason``, ``_emit``, ``_ok``, ``_reject``).
    """

    # -- mode commands with parameters ----------------------------------------------------
    def set_px4_mode(self, base_mode: float, main_mode: float, sub_mode: float) -> CommandResult:
        """MAV_CMD_DO_SET_MODE: param1 base mode (custom bit 1 required), param2 main, param3 sub."""
        if not all(_finite(v) for v in (base_mode, main_mode)):
            return self._reject(_denied("DO_SET_MODE: base and main mode must be finite"))
        sub = 0.0 if not _finite(sub_mode) else sub_mode
        if not int(base_mode) & 1:
            return self._reject(_denied("DO_SET_MODE: only PX4 custom modes are supported "
                                        "(base_mode bit MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)"))
        mode = mode_from_px4(int(main_mode), int(sub))
        if mode is None:
            return self._reject(_denied(f"mode main {int(main_mode)} sub {int(sub)} is not supported "
                                        "(POSCTL, AUTO.LOITER/TAKEOFF/MISSION/RTL/LAND, OFFBOARD)"))
        return self.set_mode(mode)

    def hold(self) -> CommandResult:
        return self.set_mode(Mode.LOITER)

    def takeoff(self, altitude_above_home_m: float | None = None) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: climb to ``altitude_above_home_m`` (None: the configured one)."""
        alt = self.config.takeoff_altitude_m if altitude_above_home_m is None else altitude_above_home_m
        if not _finite(alt) or not 0.0 < alt <= self.config.max_altitude_m:
            return self._reject(_denied(f"take-off altitude {alt!r} m must be in (0, "
                                        f"{self.config.max_altitude_m}] m above home"))
        fence = self.geofence_reason((0.0, 0.0, -float(alt)))
        if fence:
            return self._reject(_denied(f"take-off refused, outside the geofence: {fence}"))
        self._takeoff_down_m = -float(alt)
        return self.set_mode(Mode.TAKEOFF)

    def land(self) -> CommandResult:
        return self.set_mode(Mode.LAND)

    def return_to_launch(self) -> CommandResult:
        return self.set_mode(Mode.RTL)

    # -- missions ------------------------------------------------------------------------
    def set_mission(self, mission: Mission) -> None:
        """A new mission was accepted (MissionProtocol ``on_mission_accepted``)."""
        running = self.mode is Mode.MISSION and self.executor.active
        self.executor.load(mission)
        if running:
            self._emit(statustext("mission replaced while flying it: holding", Severity.WARNING))
            self._enter_hold()

    def set_mission_current(self, seq: int) -> CommandResult:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT (MissionProtocol ``on_current_changed``)."""
        try:
            self.executor.set_current(int(seq))
        except ValueError as exc:
            return self._reject(_denied(str(exc)))
        return self._ok()

    def start_mission(self, first_seq: float | None = None) -> CommandResult:
        """MAV_CMD_MISSION_START (param1 first item; 0/NaN = the current item)."""
        m = self.executor.mission
        if m is None or m.count == 0:
            return self._reject(_denied("no mission uploaded"))
        if _finite(first_seq) and first_seq != 0:
            if first_seq != int(first_seq) or not 0 <= first_seq < m.count:
                return self._reject(_denied(f"first item {first_seq!r} is not in the mission (0..{m.count - 1})"))
            self.executor.set_current(int(first_seq))
        elif _finite(first_seq) and first_seq == 0 and self.executor.state is not MissionState.PAUSED:
            self.executor.set_current(0)
        if self.mode is Mode.MISSION and self.armed:
            self.executor.start(None)
            self._emit(statustext(f"mission started at item {self.executor.current_seq}"))
            return self._ok()
        return self.set_mode(Mode.MISSION)

    # -- navigation ----------------------------------------------------------------------
    def reposition(self, north_m: float, east_m: float, down_m: float,
                   speed_m_s: float | None = None) -> CommandResult:
        """MAV_CMD_DO_REPOSITION: fly to a point and hold there (NaN coordinate = keep)."""
        if not self.armed or self.detector.landed:
            return self._reject(_denied("reposition: the vehicle is not flying"))
        p = self._estimate_or_home().position_ned_m
        target = np.array([v if _finite(v) else float(p[i]) for i, v in enumerate((north_m, east_m, down_m))])
        if -target[2] > self.config.max_altitude_m or -target[2] <= 0.0:
            return self._reject(_denied(f"reposition altitude {-target[2]:.2f} m must be in (0, "
                                        f"{self.config.max_altitude_m}] m above home"))
        fence = self.geofence_reason(target)
        if fence:
            return self._reject(_denied(f"reposition refused, outside the geofence: {fence}"))
        if _finite(speed_m_s) and speed_m_s > 0:
            if speed_m_s > self.config.max_speed_m_s:
                return self._reject(_denied(f"speed {speed_m_s} m/s exceeds {self.config.max_speed_m_s} m/s"))
            self.ctrl.reference.set_cruise_speed(float(speed_m_s))
        if self.mode is Mode.MISSION:
            self.executor.pause()
        self._task = None
        if self.mode is not Mode.LOITER:
            self.mode = Mode.LOITER
            self._emit(statustext("mode AUTO.LOITER"))
        self.ctrl.hold_at(target)
        return self._ok()

    def change_speed(self, speed_m_s: float) -> CommandResult:
        """MAV_CMD_DO_CHANGE_SPEED param2: m/s; -1 or -2 = back to the default."""
        if not _finite(speed_m_s):
            return self._reject(_denied("speed must be finite (-1/-2 = default)"))
        if speed_m_s in (-1.0, -2.0):
            self.ctrl.reference.set_cruise_speed(self.ctrl.tuning.reference.cruise_speed_m_s)
            return self._ok()
        if not 0.0 < speed_m_s <= self.config.max_speed_m_s:
            return self._reject(_denied(f"speed {speed_m_s} m/s must be in (0, {self.config.max_speed_m_s}] m/s"))
        self.ctrl.reference.set_cruise_speed(float(speed_m_s))
        return self._ok()

    # -- formations ----------------------------------------------------------------------
    def change_formation(self, index: float, time_limit_s: float | None = None) -> CommandResult:
        """MAV_CMD_USER_1 (31010): param1 formation index, param2 time limit (0/NaN = default).

        Returns IN_PROGRESS and reports progress / completion as events, or ACCEPTED at once
        when the arms already are in that formation.
        """
        if not _finite(index) or index != int(index) or not 0 <= index < len(self.formation_names):
            return self._reject(_denied(f"formation index {index!r} must be 0..{len(self.formation_names) - 1} "
                                        f"({', '.join(self.formation_names)})"))
        limit = None if time_limit_s is None or math.isnan(time_limit_s) or time_limit_s == 0 else time_limit_s
        if limit is not None and (not math.isfinite(limit) or not 0 < limit <= self.config.max_transition_time_s):
            return self._reject(_denied(f"transition time limit {time_limit_s!r} s must be in (0, "
                                        f"{self.config.max_transition_time_s}] s (0 = servo default)"))
        refusal = self._arms_refusal()
        if refusal is not None:
            return refusal
        name = self.formation_names[int(index)]
        if (name == self.ctrl.formation and self.actuators is not None
                and self.ctrl.formation_reached(self.actuators.arm_angles_rad)):
            return self._ok()
        try:
            self._formation = FormationTask(self.ctrl, self.t_s, self.config.tasks.formation_margin_s,
                                            name=name, transition_time_s=limit)
        except (KeyError, ValueError) as exc:
            return self._reject(_denied(f"formation {name}: {exc}"))
        self._formation_command = MAV_CMD_FORMATION
        self._formation_progress = -1
        self._emit(statustext(f"formation change to {name} ({self._formation.duration_s:.1f} s)"))
        self.counters["commands_accepted"] += 1
        return CommandResult(MavResult.IN_PROGRESS)

    def set_actuators(self, normalised: Sequence[float]) -> CommandResult:
        """MAV_CMD_DO_SET_ACTUATOR: param1..4 arm angles in [-1, 1] (NaN = leave), param5..6
        unused (NaN/0), param7 index 0."""
        vals = list(normalised) + [math.nan] * (7 - len(normalised))
        arms: list[float | None] = []
        for i, v in enumerate(vals[:4]):
            if v is None or (isinstance(v, float) and math.isnan(v)):
                arms.append(None)
            elif _finite(v) and -1.0 <= v <= 1.0:
                arms.append(float(v))
            else:
                return self._reject(_denied(f"param{i + 1} = {v!r}: normalised arm angle must be in [-1, 1] "
                                            "(NaN = leave)"))
        for i in (4, 5):
            if _finite(vals[i]) and vals[i] != 0.0 or (vals[i] is not None and math.isinf(vals[i])):
                return self._reject(_denied(f"param{i + 1}: this vehicle has only four arm servos"))
        if _finite(vals[6]) and vals[6] != 0.0:
            return self._reject(_denied("param7: actuator set index must be 0"))
        if all(a is None for a in arms):
            return self._ok()
        if self.ctrl.model_mode == "switching":
            return self._reject(_denied("arbitrary arm angles need the LPV attitude model "
                                        "(start foldquad-fc with --mode lpv)"))
        refusal = self._arms_refusal()
        if refusal is not None:
            return refusal
        targets = arm_targets_from_normalised(self.ctrl.final_servo_targets_rad, tuple(arms))
        try:
            self._formation = FormationTask(self.ctrl, self.t_s, self.config.tasks.formation_margin_s,
                                            angles_rad=targets)
        except ValueError as exc:
            return self._reject(_denied(str(exc)))
        self._formation_command = CMD_DO_SET_ACTUATOR
        self._formation_progress = -1
        self._emit(statustext(f"set actuators: {self._formation.label} deg"))
        self.counters["commands_accepted"] += 1
        return CommandResult(MavResult.IN_PROGRESS)

    def _arms_refusal(self) -> CommandResult | None:
        """Why the arms cannot take a new command now (a failed servo: DENIED; a change still
        running: TEMPORARILY_REJECTED), answered and counted; None when they can."""
        failed = self._arms_failed_reason()
        if failed:
            return self._reject(_denied(failed))
        busy = self._formation_busy_reason()
        if busy:
            return self._reject(_busy(busy))
        return None

    def _arms_failed_reason(self) -> str:
        if not self.ctrl.failed_arms:
            return ""
        arms = ", ".join(str(i) for i in self.ctrl.failed_arms)
        return f"arm {arms} failed (servo not following): formation changes are refused"

    def _formation_busy_reason(self) -> str:
        if self._formation is not None:
            return f"a formation change ({self._formation.label}) is in progress"
        if self.executor.formation_busy:
            return "the mission is changing formation"
        return ""

    def _update_formation(self, t_s: float, est: StateEstimate, act: ActuatorStatus) -> None:
        task = self._formation
        st = task.update(t_s, est, act)
        cmd = self._formation_command
        if st is TaskStatus.RUNNING:
            if task.progress != self._formation_progress:
                self._formation_progress = task.progress
                self._emit(Event(EventKind.COMMAND_PROGRESS, command=cmd, progress=task.progress))
            return
        self._formation = None
        if st is TaskStatus.DONE:
            self._emit(Event(EventKind.COMMAND_DONE, command=cmd, result=int(MavResult.ACCEPTED),
                             text=f"formation {task.label} reached"))
            self._emit(statustext(f"formation {task.label} reached, model {self.ctrl.model}"))
        else:
            self.counters["failsafes"] += 1
            self._emit(Event(EventKind.COMMAND_DONE, command=cmd, result=int(MavResult.FAILED), text=task.reason))
            self._emit(statustext(task.reason, Severity.ERROR))


__all__ = ["ACCEPTED", "CMD_DO_SET_ACTUATOR", "CommandResult", "CommanderCommands"]
