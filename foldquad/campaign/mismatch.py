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

* ``cog_error_m`` (e_x, e_y, e_z): the body's own CoG is moved so that the *vehicle's* CoG
  is e farther (FRD, m) than the nominal one at every formation (the body carries
  m_body / m of the mass, so its CoG moves by e · m / m_body). The inertia stays the CAD
  table at each formation (the plant blends the table's residuals), so the error acts on
  the moment arms of the motors: the hover thrust split and the torques.

All are pure functions of the nominal airframe; nothing is read from disk.
"""

from __future__ import annotations

import dataclasses
import math

from foldquad_core.airframe import Airframe, Formation

#: Allowed ranges (fractions of the nominal value); the campaign file is validated against them.
MASS_ERROR_RANGE = (-0.5, 0.5)
INERTIA_ERROR_RANGE = (-0.5, 1.0)
#: Largest CoG error per axis, m (the body's own CoG must stay inside its ±0.1 m config range).
COG_ERROR_MAX_M = 0.03


def true_airframe(nominal: Airframe, mass_error: float = 0.0, inertia_error: float = 0.0,
                  cog_error_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Airframe:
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
    cog_error = tuple(float(v) for v in cog_error_m)
    if len(cog_error) != 3 or not all(math.isfinite(v) and abs(v) <= COG_ERROR_MAX_M for v in cog_error):
        raise ValueError(f"cog_error_m must be 3 values within +-{COG_ERROR_MAX_M} m, got {cog_error_m!r}")
    if mass_error == 0.0 and inertia_error == 0.0 and cog_error == (0.0, 0.0, 0.0):
        return nominal
    scale = 1.0 + inertia_error
    body_mass = nominal.mass_body_kg + mass_error * nominal.mass_kg
    out = dataclasses.replace(
        nominal,
        file=f"{nominal.file} (mass {mass_error:+.1%}, inertia {inertia_error:+.1%}, "
             f"CoG {'/'.join(f'{v * 1000:+.1f}' for v in cog_error)} mm)",
        mass_body_kg=body_mass,
        body_inertia_kgm2=tuple(scale * v for v in nominal.body_inertia_kgm2),  # type: ignore[arg-type]
        formations=tuple(Formation(f.name, f.arm_angles_rad,
                                   tuple(scale * v for v in f.inertia_table_kgm2))  # type: ignore[arg-type]
                         for f in nominal.formations),
    )
    if cog_error != (0.0, 0.0, 0.0):
        # the vehicle's CoG moves by m_body · Δb / m: Δb = e · m / m_body on the body's own CoG
        k = out.mass_kg / out.mass_body_kg
        out = dataclasses.replace(out, body_cog_offset_m=tuple(  # type: ignore[arg-type]
            b + k * e for b, e in zip(out.body_cog_offset_m, cog_error)))
    if out.max_total_thrust_n <= out.hover_thrust_n:
        raise ValueError(f"mass_error {mass_error:+.3f}: the motors cannot lift {out.mass_kg:.3f} kg")
    return out


__all__ = ["true_airframe", "MASS_ERROR_RANGE", "INERTIA_ERROR_RANGE", "COG_ERROR_MAX_M"]
