"""What one replay frame shows, as pure functions: the vehicle's outline in the world
(body, arms at their measured angles, rotor discs, CoG), projected into the top and the
side view, and the frame's text.

World frame NED, body FRD with its origin at the geometric centre (GC), as every log of
the project; the motor positions for the arm angles come from
:mod:`foldquad_core.geometry`. Top view: east to the right, north up. Side view, seen from
the east: north to the right, altitude (−down) up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import arm_pivots_m, cog_offset_m, motor_positions_gc_m

#: Points on a rotor disc's rim (a polygon that reads as a circle at replay sizes).
RIM_POINTS = 20
#: Length of the line that marks the body's front, m.
NOSE_LENGTH_M = 0.06
#: Largest difference of every arm from a formation's angle for the vehicle to be "in" it, rad.
FORMATION_TOLERANCE_RAD = math.radians(2.0)


@dataclass(frozen=True)
class VehicleOutline:
    """The vehicle in the world, NED, m: ``body`` (5, 3) closed rectangle, ``nose`` (2, 3) a
    short line ahead of the body's front edge, ``pivots`` and ``motors`` (4, 3), ``rims``
    (4, RIM_POINTS, 3) rotor discs, ``cog`` (3,), ``gc`` (3,)."""

    body: np.ndarray
    nose: np.ndarray
    pivots: np.ndarray
    motors: np.ndarray
    rims: np.ndarray
    cog: np.ndarray
    gc: np.ndarray


def rotation_ned_from_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R (3, 3) with v_NED = R · v_FRD, for Z-Y-X Euler angles (yaw, pitch, roll), rad."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def vehicle_outline(position_ned_m: np.ndarray, euler_rad: np.ndarray, arm_angles_rad: np.ndarray,
                    airframe: Airframe, rotor_radius_m: float) -> VehicleOutline:
    """The outline of the vehicle whose GC is at ``position_ned_m`` with attitude
    ``euler_rad`` (roll, pitch, yaw) and arms at ``arm_angles_rad``."""
    r = rotation_ned_from_frd(*(float(a) for a in euler_rad))
    p = np.asarray(position_ned_m, dtype=float)
    arms = np.asarray(arm_angles_rad, dtype=float)
    l, w = airframe.body_half_length_m, airframe.body_half_width_m
    body_b = np.array([[l, w, 0.0], [-l, w, 0.0], [-l, -w, 0.0], [l, -w, 0.0], [l, w, 0.0]])
    pivots_b = arm_pivots_m(airframe)
    motors_b = motor_positions_gc_m(arms, airframe)
    a = np.linspace(0.0, 2.0 * math.pi, RIM_POINTS)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1) * rotor_radius_m
    rims_b = motors_b[:, None, :] + ring[None, :, :]

    def world(v: np.ndarray) -> np.ndarray:
        return v @ r.T + p
    nose_b = np.array([[l, 0.0, 0.0], [l + NOSE_LENGTH_M, 0.0, 0.0]])
    return VehicleOutline(world(body_b), world(nose_b), world(pivots_b), world(motors_b), world(rims_b),
                          world(cog_offset_m(arms, airframe)), p.copy())


def top(v: np.ndarray) -> np.ndarray:
    """NED points (..., 3) → top-view (east, north) (..., 2)."""
    v = np.asarray(v)
    return np.stack([v[..., 1], v[..., 0]], axis=-1)


def side(v: np.ndarray) -> np.ndarray:
    """NED points (..., 3) → side-view (north, altitude) (..., 2), seen from the east."""
    v = np.asarray(v)
    return np.stack([v[..., 0], -v[..., 2]], axis=-1)


def formation_text(arm_angles_rad: np.ndarray, model: str, previous_model: str, airframe: Airframe) -> str:
    """``"H"`` when every arm is within FORMATION_TOLERANCE_RAD of H; on the way between two,
    ``"Y → T"`` from the controller's previous model to its current one (the commanded
    formation: in switching mode the model is swapped at the command), when both name
    formations; else ``"between X and H"``, the two nearest."""
    arms = np.asarray(arm_angles_rad, dtype=float)
    dist = {f.name: float(np.max(np.abs(arms - np.asarray(f.arm_angles_rad)))) for f in airframe.formations}
    order = sorted(dist, key=dist.get)
    if dist[order[0]] <= FORMATION_TOLERANCE_RAD:
        return order[0]
    if model in dist and previous_model in dist and previous_model != model:
        return f"{previous_model} → {model}"
    return f"between {order[0]} and {order[1]}"


def previous_labels(labels: np.ndarray) -> np.ndarray:
    """For each sample, the last label before the current run of equal labels began
    (``"-"`` before the first change)."""
    out = np.empty(len(labels), dtype=object)
    prev, cur = "-", None
    for i, v in enumerate(labels):
        if cur is not None and v != cur:
            prev = cur
        cur = v
        out[i] = prev
    return out


def status_text(t_s: float, formation: str, flight_mode: str, armed: float, arm_angles_rad: np.ndarray,
                error_m: float, tail: str | None = None) -> str:
    """The frame's text line: time, formation, flight mode (and disarmed), arm angles in
    degrees, and the distance from the reference (or ``tail`` instead)."""
    mode = flight_mode if flight_mode not in ("", "-") else "mode unknown"
    if armed == 0.0:
        mode += ", disarmed"
    deg = " / ".join(f"{math.degrees(a):.0f}" for a in arm_angles_rad)
    if tail is None:
        tail = f"{100.0 * error_m:.1f} cm from the reference" if math.isfinite(error_m) else "no reference"
    return f"t = {t_s:6.2f} s   formation {formation}   {mode}   arms {deg}°   {tail}"


def follow_limits(limits: tuple[tuple[float, float], tuple[float, float]], point: np.ndarray,
                  span_m: float, margin: float = 0.2) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square limits ``span_m`` across for a view that follows a moving ``point`` (2,): the
    same limits while the point stays more than ``margin`` × span from every edge, else
    limits centred on it (a still picture between jumps, as the replay's)."""
    (x0, x1), (y0, y1) = limits
    x, y = float(point[0]), float(point[1])
    m = margin * span_m
    if math.isclose(x1 - x0, span_m) and x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m:
        return limits
    h = 0.5 * span_m
    return (x - h, x + h), (y - h, y + h)


def frame_times_s(t_from_s: float, t_to_s: float, fps: float, speed: float) -> np.ndarray:
    """Flight times of the frames: one every ``speed / fps`` s of flight from ``t_from_s``,
    ``round((t_to_s − t_from_s) · fps / speed)`` of them (at least one)."""
    n = max(1, int(round((t_to_s - t_from_s) * fps / speed)))
    return t_from_s + np.arange(n) * (speed / fps)


def view_limits(points_2d: np.ndarray, pad_m: float, min_span_m: float) -> tuple[tuple[float, float],
                                                                              tuple[float, float]]:
    """Square axis limits ((x0, x1), (y0, y1)) holding every finite point plus ``pad_m``,
    at least ``min_span_m`` across (equal scale on both axes)."""
    p = np.asarray(points_2d, dtype=float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    lo, hi = (p.min(axis=0), p.max(axis=0)) if p.size else (np.zeros(2), np.zeros(2))
    centre = 0.5 * (lo + hi)
    span = max(float(np.max(hi - lo)) + 2.0 * pad_m, min_span_m)
    h = 0.5 * span
    return (centre[0] - h, centre[0] + h), (centre[1] - h, centre[1] + h)


__all__ = ["FORMATION_TOLERANCE_RAD", "NOSE_LENGTH_M", "RIM_POINTS", "VehicleOutline", "follow_limits", "formation_text", "frame_times_s", "previous_labels",
           "rotation_ned_from_frd", "side", "status_text", "top", "vehicle_outline", "view_limits"]
