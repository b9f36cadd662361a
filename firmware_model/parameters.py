"""Parameter registry of the controller process (the MAVLink PARAM protocol's back end).

Each parameter is declared once, PX4 style: a name of at most 16 characters, a type
(REAL32 or INT32), its default (the value the configuration files gave at start-up),
min, max, unit and a one-line description, plus a getter that reads the live value
and an ``apply`` that changes it. :meth:`ParameterRegistry.set` validates (finite,
integer for INT32, inside [min, max]) and only then applies; a rejected value leaves
the old one in place and the caller echoes the old value (PARAM_VALUE), as PX4 does.

Setting an MPC weight or limit rebuilds the affected QPs: a new
:class:`~firmware_model.control.attitude_mpc.AttitudeMpc` / :class:`~firmware_model.control.position_mpc.PositionMpc`
is built from ``dataclasses.replace`` of the tuning (the tuning dataclasses re-validate
themselves), and the loop state that makes the next tick continuous — torque estimate,
last applied input, plan, active formation model, counters — is carried over, so the
commanded torque does not jump and the rate limit holds across the rebuild. The link
calls ``set`` between two controller ticks (same thread), which is the only moment it
is safe to swap a solver; it validates with :meth:`ParameterRegistry.check` at once and
applies solver-rebuilding sets right after a tick, rate-limited (``rebuild_min_interval_s``). Rebuild cost is measured by ``tests/test_parameters.py``.

No pymavlink here: the link encodes PARAM_VALUE.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from foldquad_core.geometry import inertia_blended_kgm2
from firmware_model.control.attitude_mpc import AttitudeMpc, AttitudeMpcTuning
from firmware_model.mission.commander import Commander
from firmware_model.control.flight_controller import FlightController
from firmware_model.control.position_mpc import PositionMpc, PositionMpcTuning

MAX_NAME_LENGTH = 16


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter.

    Attributes
    ----------
    name : str
        ≤ 16 characters, upper case (PX4 style).
    type : str
        ``"REAL32"`` or ``"INT32"``.
    default : float
        Value at start-up (from the configuration files).
    min, max : float
        Accepted range (inclusive).
    unit : str
        Unit of the value ("" if none).
    description : str
        One line.
    group : str
        What a change rebuilds (``attitude_mpc``, ``position_mpc``, ``reference``,
        ``formation``, ``commander``, ``link``).
    get : callable
        Reads the live value.
    apply : callable
        Sets the value (may raise ValueError: the change is then rejected).
    prepare : callable or None
        For a change that rebuilds a solver: ``prepare(value)`` does the expensive part
        (builds the new MPC; may run on a worker thread, touches no live state) and returns
        ``commit()``, which swaps it in (cheap; call it between two ticks). None: ``apply``.
    """

    name: str
    type: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    group: str
    get: Callable[[], float]
    apply: Callable[[float], None]
    prepare: Callable[[float], Callable[[], None]] | None = None

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= MAX_NAME_LENGTH) or self.name != self.name.upper():
            raise ValueError(f"parameter name {self.name!r} must be 1..16 upper-case characters")
        if self.type not in ("REAL32", "INT32"):
            raise ValueError(f"parameter {self.name}: type must be REAL32 or INT32")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"parameter {self.name}: default {self.default} outside [{self.min}, {self.max}]")


@dataclass(frozen=True)
class ParamSetResult:
    """Outcome of :meth:`ParameterRegistry.set`.

    Attributes
    ----------
    accepted : bool
    value : float
        The value now in force (the new one, or the old one if rejected).
    reason : str
        Why it was rejected ("" if accepted).
    """

    accepted: bool
    value: float
    reason: str = ""


class ParameterRegistry:
    """Ordered, typed parameters with validated set.

    Parameters
    ----------
    specs : sequence of ParamSpec
        Unique names; the order is the PARAM protocol's index order.
    on_change : callable, optional
        Called with (name, new value) after a successful set.
    """

    def __init__(self, specs: Sequence[ParamSpec],
                 on_change: Callable[[str, float], None] | None = None) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate parameter names: {dup}")
        self._specs = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._on_change = on_change
        self.sets_accepted = 0
        self.sets_rejected = 0

    def __len__(self) -> int:
        return len(self._specs)

    @property
    def specs(self) -> tuple[ParamSpec, ...]:
        return self._specs

    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self._specs)

    def index(self, name: str) -> int | None:
        return self._index.get(name)

    def spec(self, name_or_index: str | int) -> ParamSpec | None:
        if isinstance(name_or_index, int):
            return self._specs[name_or_index] if 0 <= name_or_index < len(self._specs) else None
        i = self._index.get(name_or_index)
        return None if i is None else self._specs[i]

    def get(self, name: str) -> float:
        s = self.spec(name)
        if s is None:
            raise KeyError(name)
        return float(s.get())

    def check(self, name: str, value: float) -> str:
        """Why ``value`` would be rejected for ``name`` without applying it ("" = in range).

        An applier may still refuse a value that passes (the tuning re-validates itself).
        """
        s = self.spec(name)
        if s is None:
            raise KeyError(name)
        v = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
        if not math.isfinite(v):
            return f"{name}: {value!r} is not a finite number"
        if s.type == "INT32" and v != math.floor(v):
            return f"{name}: {value!r} is not an integer"
        if not (s.min <= v <= s.max):
            return f"{name}: {value!r} outside [{s.min:g}, {s.max:g}] {s.unit}".rstrip()
        return ""

    def set(self, name: str, value: float) -> ParamSetResult:
        """Validate and apply; on rejection nothing changes.

        Raises
        ------
        KeyError
            For an unknown name (the link answers nothing, as PX4 does).
        """
        s = self.spec(name)
        if s is None:
            raise KeyError(name)
        old = float(s.get())
        reason = self.check(name, value)
        v = float(value) if not reason else math.nan
        if not reason:
            try:
                s.apply(v)
            except ValueError as exc:
                reason = f"{name}: {exc}"
        if reason:
            self.sets_rejected += 1
            return ParamSetResult(False, float(s.get()) if math.isfinite(s.get()) else old, reason)
        self.sets_accepted += 1
        if self._on_change is not None:
            self._on_change(name, v)
        return ParamSetResult(True, float(s.get()))

    def prepare_set(self, name: str, value: float) -> "PreparedSet":
        """Validate and build a solver-rebuilding change without applying it (see ``ParamSpec.prepare``).

        Safe to call on a worker thread. The returned :class:`PreparedSet`'s ``commit()``
        (on the control thread, between ticks) applies it and returns the
        :class:`ParamSetResult`; a rejection (range, or the new tuning failed to build) is
        returned by ``commit()`` too, with nothing changed.
        """
        s = self.spec(name)
        if s is None:
            raise KeyError(name)
        reason = self.check(name, value)
        swap = None
        if not reason:
            try:
                swap = s.prepare(float(value)) if s.prepare is not None else (lambda: s.apply(float(value)))
            except ValueError as exc:
                reason = f"{name}: {exc}"
        return PreparedSet(self, s, float(value), reason, swap)

    def _finish(self, s: ParamSpec, value: float, reason: str) -> ParamSetResult:
        if reason:
            self.sets_rejected += 1
            return ParamSetResult(False, float(s.get()), reason)
        self.sets_accepted += 1
        if self._on_change is not None:
            self._on_change(s.name, value)
        return ParamSetResult(True, float(s.get()))

    def markdown_table(self) -> str:
        """The parameter table for docs/ground-station.md."""
        rows = ["| name | type | default | min | max | unit | description |",
                "|---|---|---|---|---|---|---|"]
        for s in self._specs:
            rows.append(f"| `{s.name}` | {s.type} | {s.default:g} | {s.min:g} | {s.max:g} | {s.unit} | "
                        f"{s.description} |")
        return "\n".join(rows)


@dataclass
class PreparedSet:
    """A validated, pre-built parameter change (:meth:`ParameterRegistry.prepare_set`)."""

    registry: ParameterRegistry
    spec: ParamSpec
    value: float
    reason: str
    swap: Callable[[], None] | None

    def commit(self) -> ParamSetResult:
        """Apply (cheap: swaps a solver built beforehand); on the control thread, between ticks."""
        reason = self.reason
        if not reason and self.swap is not None:
            try:
                self.swap()
            except ValueError as exc:
                reason = f"{self.spec.name}: {exc}"
        return self.registry._finish(self.spec, self.value, reason)


# --------------------------------------------------------------------------------------
# QP rebuilds
# --------------------------------------------------------------------------------------
def prepare_attitude_mpc(ctrl: FlightController, tuning: AttitudeMpcTuning) -> Callable[[], None]:
    """Build an attitude MPC on ``tuning`` (the expensive part, no live state changed); return
    the swap that puts it in place keeping the loop state (call it between ticks).

    Raises
    ------
    ValueError, ConfigError
        If the tuning cannot be built (nothing changes).
    """
    inertias = {f.name: f.inertia_table_kgm2 for f in ctrl.airframe.formations}
    start = ctrl.formation if ctrl.formation in inertias else ctrl.attitude_mpc.tuning.initial_formation
    new_tuning = dataclasses.replace(tuning, initial_formation=start)
    airframe = ctrl.airframe
    new = AttitudeMpc(new_tuning, inertias, inertia_fn=lambda th: np.diag(inertia_blended_kgm2(th, airframe)))

    def swap() -> None:
        # Carry the loop state over (torque estimate, last input, plan, active model, counters)
        # from the MPC in place *now*: without it the first move after the rebuild would be
        # measured against zero and the torque could step by the rate limit.
        new.carry_state_from(ctrl.attitude_mpc)
        ctrl.attitude_mpc = new
        ctrl.tuning = dataclasses.replace(ctrl.tuning, attitude=tuning)
    return swap


def prepare_position_mpc(ctrl: FlightController, tuning: PositionMpcTuning) -> Callable[[], None]:
    """As :func:`prepare_attitude_mpc`, for the position MPC."""
    old = ctrl.position_mpc
    new = PositionMpc(tuning, old.mass_kg, old.max_thrust_n, old.gravity_m_s2)

    def swap() -> None:
        # Same hand-over: previous input (rate penalty), plan (fallback), last state.
        new.carry_state_from(ctrl.position_mpc)
        ctrl.position_mpc = new
        ctrl.tuning = dataclasses.replace(ctrl.tuning, position=tuning)
    return swap


def rebuild_attitude_mpc(ctrl: FlightController, tuning: AttitudeMpcTuning) -> None:
    """Replace the controller's attitude MPC by one built on ``tuning``, keeping its loop state.

    Raises
    ------
    ValueError, ConfigError
        If the tuning cannot be built (the old MPC then stays in place).
    """
    prepare_attitude_mpc(ctrl, tuning)()


def rebuild_position_mpc(ctrl: FlightController, tuning: PositionMpcTuning) -> None:
    """Replace the controller's position MPC by one built on ``tuning``, keeping its loop state."""
    prepare_position_mpc(ctrl, tuning)()


# --------------------------------------------------------------------------------------
# The registry of the controller process
# --------------------------------------------------------------------------------------
class LinkParameters(Protocol):
    """What the ground-station link exposes to the registry."""

    datalink_loss_timeout_s: float

    def stream_names(self) -> tuple[str, ...]: ...

    def get_stream_rate_hz(self, name: str) -> float: ...

    def set_stream_rate_hz(self, name: str, rate_hz: float) -> None: ...


#: Stream key (gcs.yaml ``streams``) → parameter name.
STREAM_PARAM_NAMES = {
    "sys_status": "MAV_SR_SYS_STAT", "extended_sys_state": "MAV_SR_EXT_STAT", "attitude": "MAV_SR_ATT",
    "attitude_quaternion": "MAV_SR_ATT_Q", "local_position_ned": "MAV_SR_LPOS",
    "global_position_int": "MAV_SR_GPOS", "vfr_hud": "MAV_SR_VFR_HUD", "actuator_output_status": "MAV_SR_ACT_OUT",
    "mission_current": "MAV_SR_MIS_CUR", "home_position": "MAV_SR_HOME",
}


def _vector_param(get_tuple: Callable[[], tuple], indices: Sequence[int],
                  replace_with: Callable[[tuple], object]) -> tuple[Callable[[], float], Callable[[float], object]]:
    """Getter/applier for one value written to ``indices`` of a tuning tuple (the applier returns
    what ``replace_with`` returns: a swap when it prepares)."""
    def get() -> float:
        return float(get_tuple()[indices[0]])

    def apply(v: float) -> object:
        t = list(get_tuple())
        for i in indices:
            t[i] = v
        return replace_with(tuple(t))
    return get, apply


def build_registry(ctrl: FlightController, commander: Commander | None = None,
                   link: LinkParameters | None = None) -> ParameterRegistry:
    """All parameters of the controller process, with their live getters and appliers.

    Parameters
    ----------
    ctrl : FlightController
    commander : Commander, optional
        Adds the take-off/landing/failsafe parameters.
    link : LinkParameters, optional
        Adds the stream rates and the data-link loss timeout.
    """
    specs: list[ParamSpec] = []

    def add(name: str, unit: str, lo: float, hi: float, desc: str, group: str,
            get: Callable[[], float], apply: Callable[[float], None], type_: str = "REAL32",
            prepare: Callable[[float], Callable[[], None]] | None = None) -> None:
        specs.append(ParamSpec(name, type_, float(get()), lo, hi, unit, desc, group, get, apply, prepare))

    def add_mpc(name: str, unit: str, lo: float, hi: float, desc: str, group: str, get: Callable[[], float],
                prepare: Callable[[float], Callable[[], None]]) -> None:
        """A parameter whose change rebuilds an MPC: ``prepare`` builds, its result swaps."""
        add(name, unit, lo, hi, desc, group, get, lambda v: prepare(v)(), prepare=prepare)

    # attitude MPC ----------------------------------------------------------------
    def att_replace(**kw) -> Callable[[], None]:
        return prepare_attitude_mpc(ctrl, dataclasses.replace(ctrl.tuning.attitude, **kw))

    for name, idx, unit, desc in (
            ("MPC_ATT_Q_ROLL", (0,), "1/rad^2", "attitude MPC weight Q on roll"),
            ("MPC_ATT_Q_PITCH", (1,), "1/rad^2", "attitude MPC weight Q on pitch"),
            ("MPC_ATT_Q_YAW", (2,), "1/rad^2", "attitude MPC weight Q on yaw"),
            ("MPC_ATT_Q_ROLLR", (3,), "s^2/rad^2", "attitude MPC weight Q on the roll rate"),
            ("MPC_ATT_Q_PITCHR", (4,), "s^2/rad^2", "attitude MPC weight Q on the pitch rate"),
            ("MPC_ATT_Q_YAWR", (5,), "s^2/rad^2", "attitude MPC weight Q on the yaw rate"),
            ("MPC_ATT_Q_TAU", (6, 7, 8), "1/(N m)^2", "attitude MPC weight Q on the torque states (3 axes)")):
        g, a = _vector_param(lambda: ctrl.tuning.attitude.state_weights, idx,
                             lambda t: att_replace(state_weights=t))
        add_mpc(name, unit, 0.0, 1e5, desc, "attitude_mpc", g, a)
    for name, idx, desc in (("MPC_ATT_R_ROLL", (0,), "attitude MPC weight R on the roll torque"),
                            ("MPC_ATT_R_PITCH", (1,), "attitude MPC weight R on the pitch torque"),
                            ("MPC_ATT_R_YAW", (2,), "attitude MPC weight R on the yaw torque")):
        g, a = _vector_param(lambda: ctrl.tuning.attitude.input_weights, idx,
                             lambda t: att_replace(input_weights=t))
        add_mpc(name, "1/(N m)^2", 1e-3, 1e5, desc, "attitude_mpc", g, a)
    g, a = _vector_param(lambda: ctrl.tuning.attitude.torque_limit_nm, (0, 1, 2),
                         lambda t: att_replace(torque_limit_nm=t))
    add_mpc("MPC_ATT_TAU_MAX", "N m", 0.005, 1.0, "attitude MPC torque limit |u| (3 axes)", "attitude_mpc", g, a)
    g, a = _vector_param(lambda: ctrl.tuning.attitude.torque_rate_limit_nm, (0, 1, 2),
                         lambda t: att_replace(torque_rate_limit_nm=t))
    add_mpc("MPC_ATT_DTAU_MAX", "N m", 0.001, 1.0, "attitude MPC torque change limit per 0.01 s step (3 axes)",
        "attitude_mpc", g, a)
    add_mpc("MPC_ATT_TAU_T", "s", 0.005, 0.5, "attitude MPC torque lag time constant tau_alpha", "attitude_mpc",
        lambda: ctrl.tuning.attitude.torque_time_constant_s, lambda v: att_replace(torque_time_constant_s=v))
    add_mpc("MPC_ATT_REF_T", "s", 0.0, 2.0, "attitude MPC reference path time constant (0 = step)",
        "attitude_mpc", lambda: ctrl.tuning.attitude.reference_time_constant_s,
        lambda v: att_replace(reference_time_constant_s=v))

    # position MPC ----------------------------------------------------------------
    def pos_replace(**kw) -> Callable[[], None]:
        return prepare_position_mpc(ctrl, dataclasses.replace(ctrl.tuning.position, **kw))

    for name, idx, unit, desc in (
            ("MPC_POS_Q_X", (0,), "1/m^2", "position MPC weight Q on north position"),
            ("MPC_POS_Q_Y", (1,), "1/m^2", "position MPC weight Q on east position"),
            ("MPC_POS_Q_Z", (2,), "1/m^2", "position MPC weight Q on down position"),
            ("MPC_POS_Q_VX", (3,), "s^2/m^2", "position MPC weight Q on north velocity"),
            ("MPC_POS_Q_VY", (4,), "s^2/m^2", "position MPC weight Q on east velocity"),
            ("MPC_POS_Q_VZ", (5,), "s^2/m^2", "position MPC weight Q on down velocity"),
            ("MPC_POS_Q_ATT", (6, 7), "1/rad^2", "position MPC weight Q on roll and pitch")):
        g, a = _vector_param(lambda: ctrl.tuning.position.state_weights, idx,
                             lambda t: pos_replace(state_weights=t))
        add_mpc(name, unit, 0.0, 1e5, desc, "position_mpc", g, a)
    for name, idx, unit, desc in (
            ("MPC_POS_R_ROLL", (0,), "1/rad^2", "position MPC weight R on the roll command"),
            ("MPC_POS_R_PITCH", (1,), "1/rad^2", "position MPC weight R on the pitch command"),
            ("MPC_POS_R_THR", (2,), "s^4/m^2", "position MPC weight R on thrust per mass")):
        g, a = _vector_param(lambda: ctrl.tuning.position.input_weights, idx,
                             lambda t: pos_replace(input_weights=t))
        add_mpc(name, unit, 1e-3, 1e5, desc, "position_mpc", g, a)
    for name, idx, unit, desc in (
            ("MPC_POS_DR_RP", (0, 1), "1/rad^2", "position MPC roll/pitch command change weight (or limit)"),
            ("MPC_POS_DR_THR", (2,), "s^4/m^2", "position MPC thrust change weight (or limit)")):
        g, a = _vector_param(lambda: ctrl.tuning.position.input_rate_values, idx,
                             lambda t: pos_replace(input_rate_values=t))
        add_mpc(name, unit, 0.0, 1e5, desc, "position_mpc", g, a)
    add_mpc("MPC_POS_TILT", "deg", 1.0, 45.0, "position MPC roll/pitch command limit", "position_mpc",
        lambda: math.degrees(ctrl.tuning.position.roll_pitch_command_limit_rad),
        lambda v: pos_replace(roll_pitch_command_limit_rad=math.radians(v)))

    # reference generator -----------------------------------------------------------
    def set_cruise(v: float) -> None:
        ctrl.reference.set_cruise_speed(v)
        ctrl.tuning = dataclasses.replace(ctrl.tuning, reference=dataclasses.replace(
            ctrl.tuning.reference, cruise_speed_m_s=v))
        if commander is not None:
            commander.executor.default_cruise_speed_m_s = v

    def set_acc(v: float) -> None:
        ctrl.reference.max_acceleration_m_s2 = v
        ctrl.tuning = dataclasses.replace(ctrl.tuning, reference=dataclasses.replace(
            ctrl.tuning.reference, max_acceleration_m_s2=v))

    add("MPC_XY_CRUISE", "m/s", 0.05, 5.0, "cruise speed of the reference (missions, DO_CHANGE_SPEED -1)",
        "reference", lambda: ctrl.tuning.reference.cruise_speed_m_s, set_cruise)
    add("MPC_ACC_MAX", "m/s^2", 0.05, 5.0, "reference acceleration bound along the path", "reference",
        lambda: ctrl.reference.max_acceleration_m_s2, set_acc)

    # formation manager ------------------------------------------------------------------
    def frm_replace(**kw) -> None:
        ctrl.tuning = dataclasses.replace(ctrl.tuning, formation=dataclasses.replace(ctrl.tuning.formation, **kw))

    add("FRM_TRANS_T", "s", 0.05, 60.0, "default formation transition time (31010 param2 = 0)", "formation",
        lambda: ctrl.tuning.formation.transition_time_s, lambda v: frm_replace(transition_time_s=v))
    add("FRM_TOL", "deg", 0.01, 10.0, "formation reached when every arm is within this", "formation",
        lambda: math.degrees(ctrl.tuning.formation.arrival_tolerance_rad),
        lambda v: frm_replace(arrival_tolerance_rad=math.radians(v)))

    # commander ----------------------------------------------------------------------
    if commander is not None:
        def com_replace(**kw) -> None:
            commander.update_config(dataclasses.replace(commander.config, **kw))

        def task_replace(**kw) -> None:
            commander.update_config(dataclasses.replace(
                commander.config, tasks=dataclasses.replace(commander.config.tasks, **kw)))

        cfg = lambda: commander.config  # noqa: E731 - read live, the config is replaced on set
        add("MIS_TAKEOFF_ALT", "m", 0.2, 50.0, "take-off altitude when NAV_TAKEOFF gives none", "commander",
            lambda: cfg().takeoff_altitude_m, lambda v: com_replace(takeoff_altitude_m=v))
        add("MPC_TKO_SPEED", "m/s", 0.1, 3.0, "take-off climb speed", "commander",
            lambda: cfg().tasks.takeoff_speed_m_s, lambda v: task_replace(takeoff_speed_m_s=v))
        add("MPC_LAND_SPEED", "m/s", 0.1, 2.0, "landing descent speed", "commander",
            lambda: cfg().tasks.land_speed_m_s, lambda v: task_replace(land_speed_m_s=v))
        add("RTL_RETURN_ALT", "m", 0.5, 50.0, "lowest altitude of the RTL return leg", "commander",
            lambda: cfg().tasks.rtl_altitude_m, lambda v: task_replace(rtl_altitude_m=v))
        add("NAV_ACC_RAD", "m", 0.02, 10.0, "default waypoint acceptance radius", "commander",
            lambda: cfg().tasks.default_acceptance_radius_m,
            lambda v: task_replace(default_acceptance_radius_m=v))
        add("FRM_MARGIN_T", "s", 0.0, 60.0, "a formation change fails this long after its time limit",
            "commander", lambda: cfg().tasks.formation_margin_s, lambda v: task_replace(formation_margin_s=v))
        add("COM_OF_LOSS_T", "s", 0.1, 60.0, "OFFBOARD setpoint loss timeout (wall time), then hold",
            "commander", lambda: cfg().offboard_loss_timeout_s, lambda v: com_replace(offboard_loss_timeout_s=v))

    # link ------------------------------------------------------------------------------
    if link is not None:
        def set_dl(v: float) -> None:
            link.datalink_loss_timeout_s = v

        add("COM_DL_LOSS_T", "s", 1.0, 600.0, "data link loss: no ground-station heartbeat for this long "
            "(wall time)", "link", lambda: link.datalink_loss_timeout_s, set_dl)
        for key in link.stream_names():
            pname = STREAM_PARAM_NAMES.get(key)
            if pname is None:
                continue
            add(pname, "Hz", 0.0, 50.0, f"default rate of the {key.upper()} stream (0 = off)", "link",
                lambda k=key: link.get_stream_rate_hz(k), lambda v, k=key: link.set_stream_rate_hz(k, v))
    return ParameterRegistry(specs)


__all__ = ["MAX_NAME_LENGTH", "ParamSetResult", "ParamSpec", "ParameterRegistry", "PreparedSet", "STREAM_PARAM_NAMES",
           "build_registry", "prepare_attitude_mpc", "prepare_position_mpc", "rebuild_attitude_mpc",
           "rebuild_position_mpc"]
