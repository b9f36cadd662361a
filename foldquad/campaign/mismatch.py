"""Model mismatch: the true airframe a run's plant flies, derived from the controller's nominal one.

The controller always keeps the nominal airframe (the scenario's file); the plant and the
mixer get :func:`true_airframe`:

* ``mass_error`` e_m: the body mass (at the geometric centre) grows by e_m × the nominal
  *total* mass, so the vehicle weighs (1 + e_m) × nominal. The arm and motor masses are
  unchanged, so the CoG of each formation moves slightly towards the GC (the arms' share
  of the mass is smaller).
* ``inertia_error`` e_I: the CAD inertia table of every formation and the body's own
  inertia are scaled by (1 + e_I) on all three axes. The plant's inertia is the table at
  each formation (and the blend of the scaled residuals between), so at every formation it
  is exactly (1 + e_I) × nominal, independent of the mass error.

Both are pure functions of the nominal airframe; nothing is read from disk.
"""

from __future__ import annotations

import dataclasses
import math

from foldquad_core.airframe import Airframe, Formation

#: Allowed ranges (fractions of the nominal value); the campaign file is validated against them.
MASS_ERROR_RANGE = (-0.5, 0.5)
INERTIA_ERROR_RANGE = (-0.5, 1.0)


def true_airframe(nominal: Airframe, mass_error: float = 0.0, inertia_error: float = 0.0) -> Airframe:
    """The plant's airframe for a mass error and an inertia error (fractions, see the module doc).

    Raises
    ------
    ValueError
        An error outside its range (or not finite); a heavier vehicle that the motors
        cannot lift.
    """
    for name, v, (lo, hi) in (("mass_error", mass_error, MASS_ERROR_RANGE),
                              ("inertia_error", inertia_error, INERTIA_ERROR_RANGE)):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}")
    if mass_error == 0.0 and inertia_error == 0.0:
        return nominal
    scale = 1.0 + inertia_error
    body_mass = nominal.mass_body_kg + mass_error * nominal.mass_kg
    out = dataclasses.replace(
        nominal,
        file=f"{nominal.file} (mass {mass_error:+.1%}, inertia {inertia_error:+.1%})",
        mass_body_kg=body_mass,
        body_inertia_kgm2=tuple(scale * v for v in nominal.body_inertia_kgm2),  # type: ignore[arg-type]
        formations=tuple(Formation(f.name, f.arm_angles_rad,
                                   tuple(scale * v for v in f.inertia_table_kgm2))  # type: ignore[arg-type]
                         for f in nominal.formations),
    )
    if out.max_total_thrust_n <= out.hover_thrust_n:
        raise ValueError(f"mass_error {mass_error:+.3f}: the motors cannot lift {out.mass_kg:.3f} kg")
    return out


__all__ = ["true_airframe", "MASS_ERROR_RANGE", "INERTIA_ERROR_RANGE"]
