"""Parameter registry of the controller process (the MAVLink PARAM protocol's back end).

Every parameter is declared once, on the field of the settings dataclass it sets
(:func:`foldquad_core.tunables.tunable` with ``param=``: name of at most 16 characters,
bounds, unit, one-line description); :func:`build_registry` turns each declaration into
a :class:`ParamSpec` (type REAL32 or INT32, default = the value the configuration files
gave at start-up, a getter that reads the live value and an ``apply`` that changes it).
:meth:`ParameterRegistry.set` validates with :func:`foldquad_core.config.check_number`
— the validator the config files use — and only then applies; a rejected value leaves
the old one in place and the caller echoes the old value (PARAM_VALUE), as PX4 does.
The parameter table of ``docs/ground-station.md`` is printed by ``python -m
firmware_model.parameters`` (:func:`default_parameter_table`; a test compares them).

Setting an MPC weight or limit rebuilds the affected QPs: a new
:class:`~firmware_model.control.attitude_mpc.AttitudeMpc` / :class:`~firmware_model.control.position_mpc.PositionMpc`
is built from ``dataclasses.replace`` of the tuning (the tuning dataclasses re-validate
themselves), and the loop state that makes the next tick continuous — torque estimate,
last applied input, plan, active formation model, counters — is carried over, so the
commanded torque does not jump and the rate limit holds across the rebuild. The link
calls ``set`` between two controller ticks (same thread), which is the only moment it
is safe to swap a solver. A whole rebuild takes a few milliseconds
(``tests/test_parameters.py`` prints it), too much for one gap between 10 ms ticks under
load, so the ground-station link validates a PARAM_SET at once
(:meth:`ParameterRegistry.check`) and builds the new solver in pieces on the control
thread itself — one formation's condensed QP, or the position QP, per gap between two
ticks (:meth:`ParameterRegistry.prepare_set`, :meth:`PreparedSet.build_step`,
``ParamSpec.prepare``) — then swaps it in (:meth:`PreparedSet.commit`), at most once per
``rebuild_min_interval_s``. No other thread shares the controller's interpreter (GIL) or
its CPU with the tick: a build on a worker thread did, and made ticks late in the soak.

No pymavlink here: the link encodes PARAM_VALUE.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from foldquad_core.config import check_number
from foldquad_core.geometry import inertia_blended_kgm2
from foldquad_core.tunables import Tunable, param_bindings
from firmware_model.mavlink.gcs_link_config import GcsLinkConfig
from firmware_model.control.attitude_mpc import AttitudeMpc, AttitudeMpcTuning, build_condensed_attitude_qp
from firmware_model.control.controllers import CONTROLLER_NAMES, controller_index
from firmware_model.control.mpc_cascade import CascadeParts
from firmware_model.control.failure_detector import FailureDetectorConfig
from firmware_model.control.flight_controller import FlightController, FormationManagerTuning
from firmware_model.control.pid.tuning import AttitudePTuning, PositionPidTuning, RatePidTuning
from firmware_model.failure_injection import FailureInjectionConfig, FailureInjector
from firmware_model.control.position_mpc import PositionMpc, PositionMpcTuning, build_condensed_qp
from firmware_model.control.reference_generator import ReferenceGeneratorTuning
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import CommanderConfig
from firmware_model.mission.executor import FlightTaskConfig
from firmware_model.mission.failsafe import FailsafeConfig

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
    min_exclusive : bool
        The value must be strictly above ``min``.
    prepare : callable or None
        For a change that rebuilds a solver: ``prepare(value)`` returns a :data:`SolverBuild`,
        a generator that does the expensive part in pieces (each ``next`` one piece of at most
        a few milliseconds; it changes no live state) and returns the swap that puts the new
        solver in place (cheap; call it between two ticks). None: ``apply``.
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
    min_exclusive: bool = False
    prepare: Callable[[float], "SolverBuild"] | None = None

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= MAX_NAME_LENGTH) or self.name != self.name.upper():
            raise ValueError(f"parameter name {self.name!r} must be 1..16 upper-case characters")
        if self.type not in ("REAL32", "INT32"):
            raise ValueError(f"parameter {self.name}: type must be REAL32 or INT32")
        why = self.check(self.default)
        if why:
            raise ValueError(f"parameter {self.name}: default {self.default}: {why}")

    def check(self, value: object) -> str:
        """Why ``value`` may not be set, or ``""`` (:func:`~foldquad_core.config.check_number`)."""
        return check_number(value, min=self.min, max=self.max, min_exclusive=self.min_exclusive,
                            integer=self.type == "INT32")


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
        """Why ``value`` would be rejected for ``name``, without applying it ("" = it may be set;
        the applier may still refuse it when the tuning re-validates itself)."""
        s = self.spec(name)
        if s is None:
            raise KeyError(name)
        why = s.check(value)
        return f"{name}: {value!r} {why} {s.unit}".rstrip() if why else ""

    def prepare_set(self, name: str, value: float) -> "PreparedSet":
        """Validate a solver-rebuilding change and start building it, without applying it.

        The build itself runs in pieces: :meth:`PreparedSet.build_step` does one (call it
        between ticks, on the control thread) and :meth:`PreparedSet.commit` finishes what is
        left, then swaps the new solver in. A rejection (range, or a tuning that fails to
        build) comes back from ``commit()``, with nothing changed.
        """
        s = self.spec(name)
        if s is None:
            raise KeyError(name)
        reason = self.check(name, value)
        build = None
        if not reason:
            v = float(value)
            try:
                build = s.prepare(v) if s.prepare is not None else _apply_build(s, v)
            except ValueError as exc:
                reason = f"{name}: {exc}"
        return PreparedSet(self, s, float(value) if not reason else math.nan, reason, build)

    def _finish(self, s: ParamSpec, value: float, reason: str) -> ParamSetResult:
        if reason:
            self.sets_rejected += 1
            return ParamSetResult(False, float(s.get()), reason)
        self.sets_accepted += 1
        if self._on_change is not None:
            self._on_change(s.name, value)
        return ParamSetResult(True, float(s.get()))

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
        why = s.check(value)
        reason = f"{name}: {value!r} {why} {s.unit}".rstrip() if why else ""
        v = float(value) if not why else math.nan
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

    def markdown_table(self) -> str:
        """The parameter table for docs/ground-station.md."""
        rows = ["| name | type | default | min | max | unit | description |",
                "|---|---|---|---|---|---|---|"]
        for s in self._specs:
            lo = f"> {s.min:g}" if s.min_exclusive else f"{s.min:g}"
            rows.append(f"| `{s.name}` | {s.type} | {s.default:g} | {lo} | {s.max:g} | {s.unit} | "
                        f"{s.description} |")
        return "\n".join(rows)


# --------------------------------------------------------------------------------------
# QP rebuilds
# --------------------------------------------------------------------------------------
#: A solver build in pieces: each ``next()`` does one piece (at most a few milliseconds: one
#: formation's condensed QP, the position QP, the solver set-up); the generator's return
#: value is the swap that puts the new solver in place between two ticks.
SolverBuild = Generator[None, None, Callable[[], None]]


def _apply_build(spec: ParamSpec, value: float) -> SolverBuild:
    """The build of a parameter with no solver to rebuild: nothing to do but apply."""
    return lambda: spec.apply(value)
    yield  # never reached: only makes this function a generator


def _store_tuning(ctrl: FlightController, **changes) -> SolverBuild:
    """The build of an MPC setting while a law without that MPC flies (``pid``): nothing to
    build; the swap keeps the setting in the tuning, which an MPC law selected later is built on."""
    def swap() -> None:
        ctrl.tuning = dataclasses.replace(ctrl.tuning, **changes)
    return swap
    yield  # never reached: only makes this function a generator


def prepare_attitude_mpc(ctrl: FlightController, tuning: AttitudeMpcTuning) -> SolverBuild:
    """Build an attitude MPC on ``tuning`` in pieces (one formation's condensed QP per
    ``next``, then the solver set-up; no live state changes) and return the swap that puts it
    in place keeping the loop state (call it between two ticks).

    Raises
    ------
    ValueError, ConfigError
        From a ``next`` (or at once, for a tuning that does not validate) if the tuning
        cannot be built; nothing changes.
    """
    if not hasattr(ctrl.law, "attitude_mpc"):
        return _store_tuning(ctrl, attitude=tuning)
    inertias = {f.name: f.inertia_table_kgm2 for f in ctrl.airframe.formations}
    start = ctrl.formation if ctrl.formation in inertias else ctrl.attitude_mpc.tuning.initial_formation
    new_tuning = dataclasses.replace(tuning, initial_formation=start)
    airframe = ctrl.airframe
    condensed = {}
    for name, inertia in inertias.items():
        condensed[name] = build_condensed_attitude_qp(new_tuning, inertia)
        yield
    new = AttitudeMpc(new_tuning, inertias, inertia_fn=lambda th: np.diag(inertia_blended_kgm2(th, airframe)),
                      condensed_qps=condensed)

    def swap() -> None:
        # Carry the loop state over (torque estimate, last input, plan, active model, counters)
        # from the MPC in place at the swap: without it the first move after the rebuild would
        # be measured against zero and the torque could step by the rate limit.
        new.carry_state_from(ctrl.attitude_mpc)
        ctrl.attitude_mpc = new
        ctrl.tuning = dataclasses.replace(ctrl.tuning, attitude=tuning)
    return swap


def prepare_position_mpc(ctrl: FlightController, tuning: PositionMpcTuning) -> SolverBuild:
    """As :func:`prepare_attitude_mpc`, for the position MPC (the condensed QP, then the set-up)."""
    if not hasattr(ctrl.law, "position_mpc"):
        return _store_tuning(ctrl, position=tuning)
    old = ctrl.position_mpc
    qp = build_condensed_qp(tuning, old.gravity_m_s2)
    yield
    new = PositionMpc(tuning, old.mass_kg, old.max_thrust_n, old.gravity_m_s2, condensed_qp=qp)

    def swap() -> None:
        # Same hand-over: previous input (rate penalty), plan (fallback), last state.
        new.carry_state_from(ctrl.position_mpc)
        ctrl.position_mpc = new
        ctrl.tuning = dataclasses.replace(ctrl.tuning, position=tuning)
    return swap


def run_build(build: SolverBuild) -> Callable[[], None]:
    """Every piece of ``build`` at once; returns its swap (start-up, tests, a direct ``set``)."""
    while True:
        try:
            next(build)
        except StopIteration as done:
            return done.value


def rebuild_attitude_mpc(ctrl: FlightController, tuning: AttitudeMpcTuning) -> None:
    """Replace the controller's attitude MPC by one built on ``tuning``, keeping its loop state.

    Raises
    ------
    ValueError, ConfigError
        If the tuning cannot be built (the old MPC then stays in place).
    """
    run_build(prepare_attitude_mpc(ctrl, tuning))()


def rebuild_position_mpc(ctrl: FlightController, tuning: PositionMpcTuning) -> None:
    """Replace the controller's position MPC by one built on ``tuning``, keeping its loop state."""
    run_build(prepare_position_mpc(ctrl, tuning))()


@dataclass
class PreparedSet:
    """A validated parameter change whose solver is built in pieces (:meth:`ParameterRegistry.prepare_set`)."""

    registry: ParameterRegistry
    spec: ParamSpec
    value: float
    reason: str
    build: SolverBuild | None
    swap: Callable[[], None] | None = None
    pieces: int = 0

    @property
    def built(self) -> bool:
        """True when nothing is left to build (or it was rejected): :meth:`commit` is cheap."""
        return self.build is None

    def build_step(self) -> bool:
        """Build one piece (on the control thread, between ticks); True once all are built.

        A tuning that fails to build (ValueError) ends the build: :meth:`commit` then rejects
        the change. Other exceptions propagate (the caller counts them) and end it too.
        """
        if self.build is None:
            return True
        try:
            next(self.build)
            self.pieces += 1
            return False
        except StopIteration as done:
            self.swap = done.value
        except ValueError as exc:
            self.reason = f"{self.spec.name}: {exc}"
            self.value = math.nan
        except BaseException:
            self.build = None
            raise
        self.build = None
        return True

    def commit(self) -> ParamSetResult:
        """Finish the build if pieces are left, then apply it (swap the new solver in): on the
        control thread, between ticks."""
        while not self.build_step():
            pass
        reason = self.reason
        if not reason and self.swap is not None:
            try:
                self.swap()
            except ValueError as exc:
                reason = f"{self.spec.name}: {exc}"
        return self.registry._finish(self.spec, self.value, reason)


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
    "battery_status": "MAV_SR_BATTERY",
}


#: The default rate of a telemetry stream (the link's ``stream_rates_hz`` dict, so not a
#: dataclass field); the link itself also refuses more than its ``max_stream_rate_hz``.
STREAM_RATE = Tunable(unit="Hz", description="default rate of the {stream} stream (0 = off)", min=0.0, max=50.0)


def _specs_of(settings_cls: type, group: str, get: Callable[[], object],
              replace_with: Callable[[object], None],
              prepare_with: Callable[[object], SolverBuild] | None = None) -> list[ParamSpec]:
    """The :class:`ParamSpec` of every parameter declared on ``settings_cls``'s fields.

    ``get`` returns the live settings instance, ``replace_with`` installs a changed copy
    (``dataclasses.replace``, which re-validates the whole instance); ``prepare_with``, for a
    solver rebuild, returns the build in pieces for a changed copy (``ParamSpec.prepare``).
    """
    out = []
    for b in param_bindings(settings_cls):
        prepare = None if prepare_with is None else (lambda v, b=b: prepare_with(b.write(get(), v)))
        out.append(ParamSpec(b.name, b.type, b.read(get()), b.min, b.max, b.unit, b.description, group,
                             lambda b=b: b.read(get()), lambda v, b=b: replace_with(b.write(get(), v)),
                             b.min_exclusive, prepare))
    return out


#: The MAVLink parameter that names the controller (its index in the registry).
CONTROLLER_PARAM = "FQ_CTRL"


def controller_param(ctrl: FlightController) -> ParamSpec:
    """``FQ_CTRL``: the controller that flies, as its index in
    :data:`~firmware_model.control.controllers.CONTROLLERS` (0 paper, 1 default, ...).

    A set while armed is refused (``DENIED``: the link echoes the value in force and sends
    the reason as a STATUSTEXT); a set while disarmed builds the new controller at once.
    """
    names = CONTROLLER_NAMES
    choices = ", ".join(f"{i} {n}" for i, n in enumerate(names))

    def apply(v: float) -> None:
        ctrl.select_controller(names[int(v)])

    return ParamSpec(CONTROLLER_PARAM, "INT32", float(controller_index(ctrl.controller)), 0.0,
                     float(len(names) - 1), "", f"controller that flies: {choices} (only while disarmed)",
                     "controller", lambda: float(controller_index(ctrl.controller)), apply)


def build_registry(ctrl: FlightController, commander: Commander | None = None,
                   link: LinkParameters | None = None,
                   failure_injector: FailureInjector | None = None,
                   estimator=None) -> ParameterRegistry:
    """All parameters of the controller process, with their live getters and appliers.

    The parameters are those declared on the fields of the settings dataclasses below
    (:mod:`foldquad_core.tunables`), in this order.

    Parameters
    ----------
    ctrl : FlightController
    commander : Commander, optional
        Adds the take-off/landing/failsafe parameters.
    link : LinkParameters, optional
        Adds the stream rates and the data-link loss timeout.
    failure_injector : FailureInjector, optional
        Adds SYS_FAILURE_EN (the failure detector's FD_* parameters come with the commander).
    estimator : firmware_model.estimation.onboard.OnboardEstimator, optional
        Adds the EKF's EKF2_* / FQ_* parameters (``--estimator ekf`` only). A set takes effect
        at the next use of the value (noises, gates, checks); the delays, fusion rates, initial
        uncertainties and the IMU position are read when the EKF is built (EKF2 marks them
        ``reboot_required``): a set stores them for the next flight's start-up only.
    """
    specs: list[ParamSpec] = []
    specs += _specs_of(AttitudeMpcTuning, "attitude_mpc", lambda: ctrl.tuning.attitude,
                       lambda t: rebuild_attitude_mpc(ctrl, t), lambda t: prepare_attitude_mpc(ctrl, t))
    specs += _specs_of(PositionMpcTuning, "position_mpc", lambda: ctrl.tuning.position,
                       lambda t: rebuild_position_mpc(ctrl, t), lambda t: prepare_position_mpc(ctrl, t))

    def set_reference(t: ReferenceGeneratorTuning) -> None:
        old = ctrl.tuning.reference
        if t.cruise_speed_m_s != old.cruise_speed_m_s:
            ctrl.reference.set_cruise_speed(t.cruise_speed_m_s)
            if commander is not None:
                commander.executor.default_cruise_speed_m_s = t.cruise_speed_m_s
        ctrl.reference.max_acceleration_m_s2 = t.max_acceleration_m_s2
        ctrl.tuning = dataclasses.replace(ctrl.tuning, reference=t)

    specs += _specs_of(ReferenceGeneratorTuning, "reference", lambda: ctrl.tuning.reference, set_reference)

    def set_formation(t: FormationManagerTuning) -> None:
        ctrl.tuning = dataclasses.replace(ctrl.tuning, formation=t)

    specs += _specs_of(FormationManagerTuning, "formation", lambda: ctrl.tuning.formation, set_formation)
    specs.append(controller_param(ctrl))

    def pid_setter(part: str) -> Callable[[object], None]:
        # the gains live in the tuning (a law selected later is built on it) and, while the
        # PID flies, go into its loops at once with their state kept (no output step)
        def apply(t: object) -> None:
            ctrl.tuning = dataclasses.replace(ctrl.tuning, pid=dataclasses.replace(ctrl.tuning.pid, **{part: t}))
            retune = getattr(ctrl.law, "retune", None)
            if retune is not None:
                retune(ctrl.tuning.pid)
        return apply

    specs += _specs_of(PositionPidTuning, "pid", lambda: ctrl.tuning.pid.position, pid_setter("position"))
    specs += _specs_of(AttitudePTuning, "pid", lambda: ctrl.tuning.pid.attitude, pid_setter("attitude"))
    specs += _specs_of(RatePidTuning, "pid", lambda: ctrl.tuning.pid.rate, pid_setter("rate"))

    def set_parts(parts: CascadeParts) -> None:
        # the parts of the `default` preset; they act at once while `default` flies
        ctrl.tuning = dataclasses.replace(ctrl.tuning, controller=dataclasses.replace(ctrl.tuning.controller,
                                                                                      parts=parts))
        if ctrl.controller == "default" and hasattr(ctrl.law, "set_parts"):
            ctrl.law.set_parts(parts)

    specs += _specs_of(CascadeParts, "controller", lambda: ctrl.tuning.controller.parts, set_parts)

    if commander is not None:
        specs += _specs_of(CommanderConfig, "commander", lambda: commander.config, commander.update_config)

        def set_detector(t: FailureDetectorConfig) -> None:
            ctrl.failure_config = t
            ctrl.motor_detector.config = t
            ctrl.attitude_detector.config = t

        specs += _specs_of(FailureDetectorConfig, "commander", lambda: ctrl.failure_config, set_detector)
        specs += _specs_of(FlightTaskConfig, "commander", lambda: commander.config.tasks,
                           lambda t: commander.update_config(dataclasses.replace(commander.config, tasks=t)))
        specs += _specs_of(FailsafeConfig, "failsafe", lambda: commander.config.failsafe,
                           lambda f: commander.update_config(dataclasses.replace(commander.config, failsafe=f)))

    if link is not None:
        b = next(b for b in param_bindings(GcsLinkConfig) if b.field == "datalink_loss_timeout_s")

        def set_dl(v: float) -> None:
            link.datalink_loss_timeout_s = v

        specs.append(ParamSpec(b.name, b.type, float(link.datalink_loss_timeout_s), b.min, b.max, b.unit,
                               b.description, "link", lambda: float(link.datalink_loss_timeout_s), set_dl,
                               b.min_exclusive))
        for key in link.stream_names():
            pname = STREAM_PARAM_NAMES.get(key)
            if pname is None:
                continue
            specs.append(ParamSpec(
                pname, "REAL32", float(link.get_stream_rate_hz(key)), float(STREAM_RATE.min),
                float(STREAM_RATE.max), STREAM_RATE.unit, STREAM_RATE.description.format(stream=key.upper()),
                "link", lambda k=key: link.get_stream_rate_hz(k), lambda v, k=key: link.set_stream_rate_hz(k, v)))
    if failure_injector is not None:
        def set_injection(t: FailureInjectionConfig) -> None:
            failure_injector.config = t

        specs += _specs_of(FailureInjectionConfig, "commander", lambda: failure_injector.config, set_injection)
    if estimator is not None:
        from firmware_model.estimation.params import EkfParams

        def set_ekf(t: object) -> None:
            estimator.ekf.params = t

        specs += _specs_of(EkfParams, "estimator", lambda: estimator.ekf.params, set_ekf)
    return ParameterRegistry(specs)


class _ConfigLink:
    """The link's parameters as configured (for the docs table, without sockets)."""

    def __init__(self, config: GcsLinkConfig) -> None:
        self.datalink_loss_timeout_s = config.datalink_loss_timeout_s
        self._rates = {k: v for k, v in config.stream_rates_hz.items() if k != "heartbeat"}

    def stream_names(self) -> tuple[str, ...]:
        return tuple(self._rates)

    def get_stream_rate_hz(self, name: str) -> float:
        return self._rates[name]

    def set_stream_rate_hz(self, name: str, rate_hz: float) -> None:
        self._rates[name] = rate_hz


def default_parameter_table() -> str:
    """The Markdown parameter table of the controller as the default configuration files build it."""
    from foldquad_core.airframe import load_airframe
    from foldquad_core.geo import HomePosition
    from firmware_model.control.flight_controller import ControllerTuning
    from firmware_model.mavlink.gcs_link_config import load_gcs_link_config
    from firmware_model.mission.commander_settings import load_commander_config

    from firmware_model.control.failure_detector import load_failure_detector_config

    ctrl = FlightController(load_airframe(), ControllerTuning.load(), failure_config=load_failure_detector_config())
    commander = Commander(ctrl, HomePosition(0.0, 0.0, 0.0), config=load_commander_config())
    injector = FailureInjector(FailureInjectionConfig(), lambda text: None, lambda: 0.0)
    return build_registry(ctrl, commander, _ConfigLink(load_gcs_link_config()), injector).markdown_table()


if __name__ == "__main__":
    print(default_parameter_table())


__all__ = ["MAX_NAME_LENGTH", "ParamSetResult", "ParamSpec", "ParameterRegistry", "STREAM_PARAM_NAMES", "STREAM_RATE",
           "CONTROLLER_PARAM", "build_registry", "controller_param", "default_parameter_table", "prepare_attitude_mpc", "prepare_position_mpc",
           "PreparedSet", "SolverBuild", "rebuild_attitude_mpc", "rebuild_position_mpc", "run_build"]
