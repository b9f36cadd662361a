"""Fit the component mass/geometry model to a table of formation inertias.

The paper's inertias come from CAD; the geometric model (:mod:`foldquad_core.geometry`)
needs component masses, body dimensions and the body's own inertia. This module
finds the set that reproduces the table (relative least squares on every diagonal
entry, ``scipy.optimize.least_squares`` — MINPACK's Levenberg–Marquardt with a
finite-difference Jacobian — from several starts) with the total mass and arm length
held fixed. Masses and inertias are kept positive
by fitting their logarithms. Used by ``foldquad airframe fit``.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import least_squares

from foldquad_core.airframe import Airframe, Formation
from foldquad_core.config import ConfigError, check_float
from foldquad_core.geometry import inertia_geometry_kgm2

#: Parameters the fit may move, in the order of the parameter vector.
FIT_PARAMETERS = (
    "body_half_length_m", "body_half_width_m", "mass_arm_kg", "mass_motor_kg",
    "body_inertia_xx_kgm2", "body_inertia_yy_kgm2", "body_inertia_zz_kgm2",
)
_LOG_PARAMS = frozenset(FIT_PARAMETERS[2:])


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit_airframe`.

    Attributes
    ----------
    airframe : Airframe
        The base airframe with fitted values (total mass kept).
    relative_errors : dict
        Formation name → (ex, ey, ez), (geometry − table) / table.
    max_abs_relative_error : float
        Largest |relative error| over all entries.
    """

    airframe: Airframe
    relative_errors: dict[str, tuple[float, float, float]]
    max_abs_relative_error: float


def _with_params(base: Airframe, values: Mapping[str, float]) -> Airframe:
    total = base.mass_kg
    ma, mc = values["mass_arm_kg"], values["mass_motor_kg"]
    return dataclasses.replace(
        base,
        body_half_length_m=values["body_half_length_m"],
        body_half_width_m=values["body_half_width_m"],
        mass_arm_kg=ma,
        mass_motor_kg=mc,
        mass_body_kg=total - 4.0 * (ma + mc),
        body_inertia_kgm2=(values["body_inertia_xx_kgm2"], values["body_inertia_yy_kgm2"],
                           values["body_inertia_zz_kgm2"]),
    )


def _current(base: Airframe) -> dict[str, float]:
    return {
        "body_half_length_m": base.body_half_length_m,
        "body_half_width_m": base.body_half_width_m,
        "mass_arm_kg": base.mass_arm_kg,
        "mass_motor_kg": base.mass_motor_kg,
        "body_inertia_xx_kgm2": base.body_inertia_kgm2[0],
        "body_inertia_yy_kgm2": base.body_inertia_kgm2[1],
        "body_inertia_zz_kgm2": base.body_inertia_kgm2[2],
    }


def relative_errors(airframe: Airframe) -> dict[str, tuple[float, float, float]]:
    """Per formation, (diag I_geom − I_table) / I_table."""
    out = {}
    for f in airframe.formations:
        geom = np.diag(inertia_geometry_kgm2(np.asarray(f.arm_angles_rad), airframe))
        table = np.asarray(f.inertia_table_kgm2)
        out[f.name] = tuple(float(e) for e in (geom - table) / table)
    return out  # type: ignore[return-value]


def fit_airframe(base: Airframe, fixed: Mapping[str, float] | None = None,
                 iterations: int = 150) -> FitResult:
    """Fit the free parameters of ``base`` so its geometry reproduces its formation table.

    Parameters
    ----------
    base : Airframe
        Airframe whose ``formations`` hold the target table; its total mass and arm
        length are kept.
    fixed : mapping, optional
        Parameter name (one of :data:`FIT_PARAMETERS`) → value to hold fixed.
    iterations : int
        Levenberg–Marquardt iterations per start (each costs one Jacobian, i.e. one
        residual per free parameter, plus the trial point).
    """
    fixed = dict(fixed or {})
    for k in fixed:
        if k not in FIT_PARAMETERS:
            raise ValueError(f"cannot fix {k!r}: not a fit parameter ({', '.join(FIT_PARAMETERS)})")
    free = [p for p in FIT_PARAMETERS if p not in fixed]

    def unpack(z: np.ndarray) -> dict[str, float]:
        vals = dict(fixed)
        for name, v in zip(free, z):
            vals[name] = float(math.exp(v)) if name in _LOG_PARAMS else float(v)
        return vals

    n_res = 3 * len(base.formations)

    def residual(z: np.ndarray) -> np.ndarray:
        # a trial step far out in log space (exp overflows) or a body mass <= 0 lands on a
        # flat, large residual: the solver rejects that step and shortens the next one
        if not np.all(np.isfinite(z)) or any(v > 50.0 for name, v in zip(free, z) if name in _LOG_PARAMS):
            return np.full(n_res, 1e3)
        vals = unpack(z)
        if base.mass_kg - 4.0 * (vals["mass_arm_kg"] + vals["mass_motor_kg"]) <= 0.0:
            return np.full(n_res, 1e3)
        af = _with_params(base, vals)
        return np.concatenate([np.asarray(e) for e in relative_errors(af).values()])

    def start(vals: Mapping[str, float]) -> np.ndarray:
        return np.array([math.log(max(vals[p], 1e-6)) if p in _LOG_PARAMS else vals[p] for p in free])

    # Multi-start over body dimensions and arm mass: the problem has shallow local minima.
    size = base.arm_length_m
    starts = []
    for l0 in (0.4 * size, 0.6 * size, 0.8 * size):
        for w0 in (0.4 * size, 0.6 * size, 0.8 * size):
            for ma0 in (0.002, 0.02):
                s = _current(base) | {"body_half_length_m": l0, "body_half_width_m": w0,
                                      "mass_arm_kg": ma0, "mass_motor_kg": 0.02,
                                      "body_inertia_xx_kgm2": 1e-3, "body_inertia_yy_kgm2": 1e-3,
                                      "body_inertia_zz_kgm2": 1e-3}
                starts.append(start(s | fixed))
    best_z, best_cost = None, math.inf
    for z0 in starts:
        # tolerances at 1e-15: a model-generated table is matched to rounding (the
        # tests hold the fit to 1e-9 there); 'lm' counts the Jacobian's evaluations too
        sol = least_squares(residual, z0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                            max_nfev=max(1, iterations) * (z0.size + 1))
        cost = float(sol.fun @ sol.fun)
        if cost < best_cost:
            best_z, best_cost = sol.x, cost
    if best_z is None:
        raise ValueError("the airframe fit found no finite solution from any start")
    af = _with_params(base, unpack(best_z))
    errs = relative_errors(af)
    return FitResult(af, errs, max(abs(e) for v in errs.values() for e in v))


def read_inertia_table(path: str | Path) -> tuple[Formation, ...]:
    """Read a CSV table ``name,theta1_deg,theta2_deg,theta3_deg,theta4_deg,ixx_kgm2,iyy_kgm2,izz_kgm2``."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "<file>", str(p), "file not found")
    cols = ("name", "theta1_deg", "theta2_deg", "theta3_deg", "theta4_deg",
            "ixx_kgm2", "iyy_kgm2", "izz_kgm2")
    out = []
    with p.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or [c.strip() for c in reader.fieldnames] != list(cols):
            raise ConfigError(str(p), "<header>", reader.fieldnames, f"expected columns {','.join(cols)}")
        for row in reader:
            # reader.line_num is the file line of this record (blank lines are skipped by
            # DictReader, so counting records would name the wrong line).
            line = reader.line_num
            if None in row:
                # DictReader files surplus fields under the key None (a list of strings).
                raise ConfigError(str(p), f"line {line}", ",".join(row[None]),
                                  f"too many fields (expected {len(cols)})")
            row = {k.strip(): (v or "").strip() for k, v in row.items()}
            vals = []
            for c in cols[1:]:
                try:
                    v = float(row[c])
                except ValueError:
                    raise ConfigError(str(p), f"line {line}.{c}", row[c], "expected a number") from None
                is_angle = c.endswith("deg")
                # Inertias must be > 0: the fit divides by them (relative errors).
                vals.append(check_float(v, str(p), f"line {line}.{c}", min=0.0,
                                        max=90.0 if is_angle else None,
                                        min_exclusive=not is_angle))
            out.append(Formation(row["name"], tuple(math.radians(v) for v in vals[:4]),  # type: ignore[arg-type]
                                 tuple(vals[4:])))  # type: ignore[arg-type]
    if not out:
        raise ConfigError(str(p), "<rows>", None, "no formations in the table")
    return tuple(out)


def airframe_to_yaml(airframe: Airframe, base_yaml: Mapping | None = None) -> str:
    """Serialise an airframe to the YAML format of ``configs/airframes``, keeping other keys of ``base_yaml``."""
    data = dict(base_yaml or {})
    data.update({
        "mass_body_kg": round(airframe.mass_body_kg, 6),
        "mass_arm_kg": round(airframe.mass_arm_kg, 6),
        "mass_motor_kg": round(airframe.mass_motor_kg, 6),
        "body_half_length_m": round(airframe.body_half_length_m, 6),
        "body_half_width_m": round(airframe.body_half_width_m, 6),
        "body_inertia_kgm2": [round(v, 8) for v in airframe.body_inertia_kgm2],
        "formations": {
            f.name: {"arm_angles_deg": [round(math.degrees(a), 6) for a in f.arm_angles_rad],
                     "inertia_table_kgm2": list(f.inertia_table_kgm2)}
            for f in airframe.formations
        },
    })
    return yaml.safe_dump(data, sort_keys=False)


def table_formations(formations: Sequence[Formation], base: Airframe) -> Airframe:
    """``base`` with its formation table replaced."""
    return dataclasses.replace(base, formations=tuple(formations))
