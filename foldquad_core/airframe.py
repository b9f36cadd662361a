"""Airframe parameters: frozen dataclasses loaded once from YAML and validated.

The same file format serves the SITL (the "true" airframe) and the controller
(a nominal airframe), so model mismatch is a config change, not a code change.
Motor numbering is the paper's: 1 front-right, 2 rear-right, 3 rear-left, 4 front-left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foldquad_core.config import ConfigError, Section, load_yaml, resolve_config
from foldquad_core.constants import GRAVITY_M_S2


class UnknownFormationError(KeyError):
    """A formation name that the airframe config does not define."""


@dataclass(frozen=True)
class Formation:
    """A named arm-angle set and the CAD inertia of the paper's table.

    Attributes
    ----------
    name : str
        Formation name (X, H, Y, T, …).
    arm_angles_rad : tuple of 4 float
        Servo angles of arms 1..4, rad (0 = arm sideways, π/2 = along the body axis).
    inertia_table_kgm2 : tuple of 3 float
        Diagonal inertia (Ixx, Iyy, Izz) about the CoG from CAD, kg·m².
    """

    name: str
    arm_angles_rad: tuple[float, float, float, float]
    inertia_table_kgm2: tuple[float, float, float]


@dataclass(frozen=True)
class Airframe:
    """Mass, geometry, propulsion and servo parameters of the foldable quadrotor.

    Lengths in m, masses in kg, inertia in kg·m², thrust in N, times in s.
    ``body_cog_offset_m`` is the body's own CoG relative to the geometric centre (FRD).
    """

    file: str
    mass_body_kg: float
    mass_arm_kg: float
    mass_motor_kg: float
    body_half_length_m: float
    body_half_width_m: float
    arm_length_m: float
    motor_height_m: float
    body_inertia_kgm2: tuple[float, float, float]
    rotor_thrust_coefficient_n_s2_rad2: float
    yaw_moment_coefficient_m: float
    motor_thrust_min_n: float
    motor_thrust_max_n: float
    motor_time_constant_s: float
    servo_min_rad: float
    servo_max_rad: float
    servo_rate_limit_rad_s: float
    servo_time_constant_s: float
    drag_coefficient_n_s_m: float
    formations: tuple[Formation, ...]
    #: The body's own CoG relative to the GC, FRD, m (its mass sits there; 0 = at the GC).
    body_cog_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def mass_kg(self) -> float:
        """Total mass, kg (paper eq. 2: constant across formations)."""
        return self.mass_body_kg + 4.0 * (self.mass_arm_kg + self.mass_motor_kg)

    @property
    def hover_thrust_n(self) -> float:
        """Collective thrust that balances gravity, N."""
        return self.mass_kg * GRAVITY_M_S2

    @property
    def max_total_thrust_n(self) -> float:
        return 4.0 * self.motor_thrust_max_n

    @property
    def formation_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.formations)

    def formation(self, name: str) -> Formation:
        """The formation called ``name``; ``KeyError`` naming the known ones otherwise."""
        for f in self.formations:
            if f.name == name:
                return f
        raise UnknownFormationError(
            f"{self.file}: formations: unknown formation {name!r} (known: {', '.join(self.formation_names)})")


AIRFRAME_KEYS = (
    "mass_body_kg", "mass_arm_kg", "mass_motor_kg", "body_half_length_m", "body_half_width_m",
    "arm_length_m", "motor_height_m", "body_inertia_kgm2", "rotor_thrust_coefficient_n_s2_rad2",
    "yaw_moment_coefficient_m", "motor_thrust_min_n", "motor_thrust_max_n",
    "motor_time_constant_s", "servo_min_deg", "servo_max_deg", "servo_rate_limit_deg_s",
    "servo_time_constant_s", "drag_coefficient_n_s_m", "formations", "body_cog_offset_m",
)


def airframe_from_section(root: Section) -> Airframe:
    """Build and validate an :class:`Airframe` from a parsed YAML section."""
    root.check_known(AIRFRAME_KEYS)
    pos = dict(min=0.0, min_exclusive=True)
    servo_min = root.float("servo_min_deg", min=0.0, max=90.0)
    servo_max = root.float("servo_max_deg", min=0.0, max=90.0)
    if servo_max <= servo_min:
        raise root.error("servo_max_deg", servo_max, f"must be > servo_min_deg ({servo_min})")
    f_min = root.float("motor_thrust_min_n", min=0.0)
    f_max = root.float("motor_thrust_max_n", **pos)
    if f_max <= f_min:
        raise root.error("motor_thrust_max_n", f_max, f"must be > motor_thrust_min_n ({f_min})")

    fsec = root.section("formations")
    if len(fsec.data) == 0:
        raise root.error("formations", fsec.data, "at least one formation is required")
    formations = []
    for name in fsec.data:
        if not isinstance(name, str) or not name:
            raise fsec.error(str(name), name, "formation names must be non-empty strings")
        f = fsec.section(name)
        f.check_known(("arm_angles_deg", "inertia_table_kgm2"))
        angles = f.floats("arm_angles_deg", 4)
        for i, a in enumerate(angles):
            if not servo_min <= a <= servo_max:
                raise ConfigError(f.file, f"{f.key('arm_angles_deg')}[{i}]", a,
                                  f"outside the servo range [{servo_min}, {servo_max}] deg")
        inertia = f.floats("inertia_table_kgm2", 3, **pos)
        formations.append(Formation(name, tuple(math.radians(a) for a in angles), inertia))  # type: ignore[arg-type]

    af = Airframe(
        file=root.file,
        mass_body_kg=root.float("mass_body_kg", **pos),
        mass_arm_kg=root.float("mass_arm_kg", min=0.0),
        mass_motor_kg=root.float("mass_motor_kg", **pos),
        body_half_length_m=root.float("body_half_length_m", min=0.0, max=1.0),
        body_half_width_m=root.float("body_half_width_m", min=0.0, max=1.0),
        arm_length_m=root.float("arm_length_m", min=0.0, max=1.0, min_exclusive=True),
        motor_height_m=root.float("motor_height_m", 0.0, min=-0.5, max=0.5),
        body_inertia_kgm2=root.floats("body_inertia_kgm2", 3, min=0.0),  # type: ignore[arg-type]
        rotor_thrust_coefficient_n_s2_rad2=root.float("rotor_thrust_coefficient_n_s2_rad2", **pos),
        yaw_moment_coefficient_m=root.float("yaw_moment_coefficient_m", min=0.0, max=1.0, min_exclusive=True),
        motor_thrust_min_n=f_min,
        motor_thrust_max_n=f_max,
        motor_time_constant_s=root.float("motor_time_constant_s", min=0.0, max=1.0, min_exclusive=True),
        servo_min_rad=math.radians(servo_min),
        servo_max_rad=math.radians(servo_max),
        servo_rate_limit_rad_s=math.radians(root.float("servo_rate_limit_deg_s", **pos)),
        servo_time_constant_s=root.float("servo_time_constant_s", min=0.0, max=1.0),
        drag_coefficient_n_s_m=root.float("drag_coefficient_n_s_m", 0.0, min=0.0),
        formations=tuple(formations),
        body_cog_offset_m=root.floats("body_cog_offset_m", 3, [0.0, 0.0, 0.0],  # type: ignore[arg-type]
                                      min=-0.1, max=0.1),
    )
    if af.max_total_thrust_n <= af.hover_thrust_n:
        raise root.error("motor_thrust_max_n", f_max,
                         f"4 motors cannot lift the total mass {af.mass_kg:.3f} kg")
    return af


def load_airframe(name_or_path: str | Path = "foldquad") -> Airframe:
    """Load ``configs/airframes/<name>.yaml`` (or a path) into a validated :class:`Airframe`."""
    return airframe_from_section(load_yaml(resolve_config(name_or_path, "airframes")))


def formation_angles(airframe: Airframe, name: str) -> np.ndarray:
    """Arm angles of formation ``name`` as an array, rad, shape (4,)."""
    return np.asarray(airframe.formation(name).arm_angles_rad, dtype=float)
