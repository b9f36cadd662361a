"""Scenario files (``configs/scenarios/*.yaml``): what to fly, with which noise, and what must hold.

A scenario lists waypoints (world NED, the reference generator flies them in order),
formation changes (at a time, or on reaching a waypoint), the additive noise on the
state estimate fed back to the controller, and the acceptance bounds that
``foldquad sim`` reports and the tests assert.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from foldquad_core.config import ConfigError, Section, load_yaml, resolve_config
from foldquad_core.faults import Fault, FailureUnit, FaultRefused, fault_from_names

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class EstimateNoise:
    """Standard deviations of the additive noise on the published state estimate.

    Attributes
    ----------
    position_m, velocity_m_s, attitude_rad, rate_rad_s : float
        σ per axis (attitude noise is a small rotation about each body axis).
    """

    position_m: float = 0.0
    velocity_m_s: float = 0.0
    attitude_rad: float = 0.0
    rate_rad_s: float = 0.0


@dataclass(frozen=True)
class ScenarioWaypoint:
    position_ned_m: tuple[float, float, float]
    hold_time_s: float = 0.0
    acceptance_radius_m: float = 0.1
    speed_m_s: float | None = None
    formation: str | None = None   # commanded when this waypoint is reached


@dataclass(frozen=True)
class FormationChange:
    time_s: float
    formation: str


@dataclass(frozen=True)
class ScheduledFault:
    """A ``faults:`` entry: inject ``fault`` at simulation time ``time_s`` (applied by the SITL)."""

    time_s: float
    fault: Fault


@dataclass(frozen=True)
class Acceptance:
    """Bounds checked after ``settle_time_s`` (None = not checked)."""

    position_error_max_m: dict[str, float] | None = None
    torque_max_abs_nm: tuple[float, float, float] | None = None
    motor_thrust_mean_n: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    motor_thrust_tolerance_n: float = 0.2
    all_waypoints_reached: bool = False
    max_constraint_violations: int = 0


@dataclass(frozen=True)
class Scenario:
    name: str
    file: str
    description: str
    duration_s: float
    seed: int
    airframe: str
    initial_formation: str
    start_position_ned_m: tuple[float, float, float]
    wind_ned_m_s: tuple[float, float, float]
    estimate_noise: EstimateNoise
    settle_time_s: float
    cruise_speed_m_s: float | None
    waypoints: tuple[ScenarioWaypoint, ...]
    formation_schedule: tuple[FormationChange, ...]
    acceptance: Acceptance
    mission: str | None = None   # mission file for the MAVLink ground-station step
    faults: tuple[ScheduledFault, ...] = ()   # failure injections by time (the SITL applies them)
    estimator: str = "ekf"       # what the controller flies on: the onboard EKF, or the SITL's noisy truth
    aiding: str = "mocap"        # the EKF's position source: motion capture or GPS (with baro and mag)


SCENARIO_KEYS = ("name", "description", "duration_s", "seed", "airframe", "initial_formation",
                 "start_position_ned_m", "wind_ned_m_s", "estimate_noise", "settle_time_s",
                 "cruise_speed_m_s", "waypoints", "formation_schedule", "acceptance", "mission", "faults",
                 "estimator", "aiding")
#: ``estimator:`` values (docs/estimation.md) and ``aiding:`` values.
ESTIMATORS = ("truth", "ekf")
AIDINGS = ("mocap", "gps")


def _axes(sec: Section, name: str) -> dict[str, float] | None:
    if not sec.has(name):
        return None
    s = sec.section(name)
    s.check_known(AXES)
    return {a: s.float(a, min=0.0, min_exclusive=True) for a in AXES}


def _start_position(root: Section) -> tuple[float, float, float]:
    pos = root.floats("start_position_ned_m", 3, (0.0, 0.0, 0.0), min=-1000.0, max=1000.0)
    if pos[2] > 0.0:
        raise root.error("start_position_ned_m", list(pos), "z (down) must be <= 0: the ground is at z = 0")
    return pos  # type: ignore[return-value]


def scenario_from_section(root: Section, formation_names: tuple[str, ...]) -> Scenario:
    """Validate a scenario mapping; formation names are checked against the airframe's."""
    root.check_known(SCENARIO_KEYS)

    def formation(sec: Section, key: str) -> str:
        name = sec.str(key)
        if name not in formation_names:
            raise sec.error(key, name, f"unknown formation (known: {', '.join(formation_names)})")
        return name

    n = root.section("estimate_noise", {})
    n.check_known(("position_m", "velocity_m_s", "attitude_rad", "rate_rad_s"))
    noise = EstimateNoise(
        position_m=n.float("position_m", 0.0, min=0.0, max=1.0),
        velocity_m_s=n.float("velocity_m_s", 0.0, min=0.0, max=1.0),
        attitude_rad=n.float("attitude_rad", 0.0, min=0.0, max=0.2),
        rate_rad_s=n.float("rate_rad_s", 0.0, min=0.0, max=1.0),
    )
    raw_wps = root.raw("waypoints")
    if not isinstance(raw_wps, list) or not raw_wps:
        raise root.error("waypoints", raw_wps, "expected a non-empty list of waypoints")
    wps = []
    for i, raw in enumerate(raw_wps):
        w = Section(raw, root.file, f"waypoints[{i}]")
        w.check_known(("position_ned_m", "hold_time_s", "acceptance_radius_m", "speed_m_s", "formation"))
        pos = w.floats("position_ned_m", 3, min=-1000.0, max=1000.0)
        if pos[2] > 0.0:
            raise Section(raw, root.file, f"waypoints[{i}]").error(
                "position_ned_m", list(pos), "z (down) must be <= 0: the ground is at z = 0")
        wps.append(ScenarioWaypoint(
            position_ned_m=pos,  # type: ignore[arg-type]
            hold_time_s=w.float("hold_time_s", 0.0, min=0.0),
            acceptance_radius_m=w.float("acceptance_radius_m", 0.1, min=0.0, min_exclusive=True),
            speed_m_s=w.float("speed_m_s", min=0.0, max=20.0, min_exclusive=True) if w.has("speed_m_s") else None,
            formation=formation(w, "formation") if w.has("formation") else None,
        ))
    sched = []
    raw_s = root.raw("formation_schedule", [])
    if not isinstance(raw_s, list):
        raise root.error("formation_schedule", raw_s, "expected a list of {time_s, formation}")
    duration = root.float("duration_s", min=0.0, max=36000.0, min_exclusive=True)
    for i, raw in enumerate(raw_s):
        s = Section(raw, root.file, f"formation_schedule[{i}]")
        s.check_known(("time_s", "formation"))
        sched.append(FormationChange(s.float("time_s", min=0.0, max=duration), formation(s, "formation")))
    faults = _faults(root, duration)
    a = root.section("acceptance", {})
    a.check_known(("position_error_max_m", "torque_max_abs_nm", "motor_thrust_mean_n",
                   "motor_thrust_tolerance_n", "all_waypoints_reached", "max_constraint_violations"))
    means = {}
    if a.has("motor_thrust_mean_n"):
        m = a.section("motor_thrust_mean_n")
        for name in m.data:
            if name not in formation_names:
                raise m.error(str(name), name, f"unknown formation (known: {', '.join(formation_names)})")
            means[name] = m.floats(name, 4, min=0.0)
    acceptance = Acceptance(
        position_error_max_m=_axes(a, "position_error_max_m"),
        torque_max_abs_nm=a.floats("torque_max_abs_nm", 3, min=0.0) if a.has("torque_max_abs_nm") else None,  # type: ignore[arg-type]
        motor_thrust_mean_n=means,  # type: ignore[arg-type]
        motor_thrust_tolerance_n=a.float("motor_thrust_tolerance_n", 0.2, min=0.0),
        all_waypoints_reached=a.bool("all_waypoints_reached", False),
        max_constraint_violations=a.int("max_constraint_violations", 0, min=0),
    )
    return Scenario(
        name=root.str("name"),
        file=root.file,
        description=root.str("description", ""),
        duration_s=duration,
        seed=root.int("seed", 0, min=0),
        airframe=root.str("airframe", "foldquad"),
        initial_formation=formation(root, "initial_formation") if root.has("initial_formation") else formation_names[0],
        start_position_ned_m=_start_position(root),
        wind_ned_m_s=root.floats("wind_ned_m_s", 3, (0.0, 0.0, 0.0), min=-30.0, max=30.0),  # type: ignore[arg-type]
        estimate_noise=noise,
        settle_time_s=root.float("settle_time_s", 0.0, min=0.0, max=duration),
        cruise_speed_m_s=root.float("cruise_speed_m_s", min=0.0, max=20.0, min_exclusive=True)
        if root.has("cruise_speed_m_s") else None,
        waypoints=tuple(wps),
        formation_schedule=tuple(sorted(sched, key=lambda c: c.time_s)),
        acceptance=acceptance,
        mission=root.str("mission") if root.has("mission") else None,
        faults=faults,
        estimator=root.str("estimator", "ekf", choices=ESTIMATORS),
        aiding=root.str("aiding", "mocap", choices=AIDINGS),
    )


def _faults(root: Section, duration_s: float) -> tuple[ScheduledFault, ...]:
    """``faults: [{time_s, unit, type, instance}]`` (unit/type names of foldquad_core.faults)."""
    raw = root.raw("faults", [])
    if not isinstance(raw, list):
        raise root.error("faults", raw, "expected a list of {time_s, unit, type, instance}")
    out = []
    for i, item in enumerate(raw):
        f = Section(item, root.file, f"faults[{i}]")
        f.check_known(("time_s", "unit", "type", "instance"))
        t = f.float("time_s", min=0.0, max=duration_s)
        unit = f.str("unit")
        ftype = f.str("type")
        instance = f.int("instance", 0, min=0, max=16)
        try:
            fault = fault_from_names(unit, ftype, instance)
        except FaultRefused as exc:
            raise f.error(exc.field, {"unit": unit, "type": ftype, "instance": instance}[exc.field],
                          str(exc)) from None
        if fault.unit is FailureUnit.SYSTEM_MAVLINK_SIGNAL:
            raise f.error("unit", unit, "the ground-station link is the controller's: inject it with "
                                        "MAV_CMD_INJECT_FAILURE (the SITL applies plant and sensor faults)")
        out.append(ScheduledFault(t, fault))
    return tuple(sorted(out, key=lambda s: s.time_s))


def load_scenario(name_or_path: str | Path, formation_names: tuple[str, ...]) -> Scenario:
    """Load ``configs/scenarios/<name>.yaml`` or a path; raises :class:`ConfigError`."""
    return scenario_from_section(load_yaml(resolve_config(name_or_path, "scenarios")), formation_names)


__all__ = ["AIDINGS", "ESTIMATORS", "Scenario", "ScenarioWaypoint", "FormationChange", "Acceptance", "ScheduledFault", "load_scenario",
           "scenario_from_section", "ConfigError"]
