"""Waypoint reference generator: position/velocity references over the MPC horizon.

The reference moves along straight segments, each from the point where the reference
was when the segment started to the active waypoint, with a trapezoidal along-path speed
profile: it accelerates at ``max_acceleration_m_s2`` up to the segment speed (the
waypoint's ``speed_m_s`` or the cruise speed), cruises, and brakes at the same
acceleration so that it arrives at the waypoint with zero speed and never passes it
(position and velocity are continuous, acceleration is bounded). The horizon preview
(N+1 samples at ``sample_time_s``) follows the same profile and stops at the waypoint,
because whether the vehicle will be inside the acceptance radius later is not known.

A waypoint is *reached* the first time the measured position is within its acceptance
radius; its hold time is counted from that instant (leaving the radius during the hold
does not restart it, as PX4 does), and when it has elapsed the next waypoint becomes
active. A new segment starts at the current reference point with the current reference
speed projected on the new direction (clipped at zero), so a new list, a hold or a
large acceptance radius never make the reference position jump. When the projected
speed is already above what the segment can brake from, the profile brakes harder than
``max_acceleration_m_s2`` (the only case where the bound is exceeded; it needs a new
target closer than v^2 / 2a ahead).

After the last waypoint the reference holds it (``finished``). Before any waypoint is
set, the generator holds the first measured position. ``hold_at`` replaces the list by a
single position hold. Time is the caller's (simulation) time; the generator never reads
a clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foldquad_core.config import CONFIGS_DIR, ConfigError, load_yaml
from foldquad_core.tunables import read_section, tunable, validate
from foldquad_core.finite import all_finite

#: Default tuning file (section ``reference_generator``).
DEFAULT_TUNING_PATH = CONFIGS_DIR / "tuning" / "position_mpc.yaml"

#: Distances and speeds below these are treated as zero (m, m/s): well below any
#: acceptance radius, and keeps the piecewise profile from looping on round-off.
_EPS_M = 1e-9
_EPS_M_S = 1e-9
#: Hold times are compared with this slack (s) so that 1.3 - 0.3 >= 1.0 holds despite
#: binary round-off of the caller's time stamps.
_EPS_TIME_S = 1e-9


@dataclass(frozen=True)
class Waypoint:
    """One waypoint.

    Attributes
    ----------
    position_ned_m : tuple of 3 float
        World NED position, m.
    hold_time_s : float
        Time to hold once within the acceptance radius, s (>= 0).
    acceptance_radius_m : float
        Reached when the vehicle is within this distance, m (> 0).
    speed_m_s : float or None
        Speed of the segment into this waypoint, m/s (> 0); None uses the cruise speed.
    """

    position_ned_m: tuple[float, float, float]
    hold_time_s: float = 0.0
    acceptance_radius_m: float = 0.1
    speed_m_s: float | None = None

    def __post_init__(self) -> None:
        p = tuple(float(x) for x in self.position_ned_m)
        if len(p) != 3 or not all(math.isfinite(x) for x in p):
            raise ValueError(f"Waypoint.position_ned_m must be 3 finite numbers, got "
                             f"{self.position_ned_m!r}")
        object.__setattr__(self, "position_ned_m", p)
        if not (math.isfinite(self.hold_time_s) and self.hold_time_s >= 0):
            raise ValueError(f"Waypoint.hold_time_s must be >= 0, got {self.hold_time_s!r}")
        if not (math.isfinite(self.acceptance_radius_m) and self.acceptance_radius_m > 0):
            raise ValueError("Waypoint.acceptance_radius_m must be > 0, got "
                             f"{self.acceptance_radius_m!r}")
        if self.speed_m_s is not None and not (math.isfinite(self.speed_m_s)
                                               and self.speed_m_s > 0):
            raise ValueError(f"Waypoint.speed_m_s must be > 0 or None, got {self.speed_m_s!r}")


@dataclass(frozen=True)
class ReferenceWindow:
    """References for one MPC solve and the waypoint events of this update.

    Attributes
    ----------
    positions_ned_m : ndarray, shape (N+1, 3)
        Reference positions at ``t + k Ts``, k = 0..N, world NED, m.
    velocities_ned_m_s : ndarray, shape (N+1, 3)
        Reference velocities at the same instants, m/s.
    active_index : int or None
        Index of the active waypoint; None when holding a position or finished.
    newly_reached : tuple of int
        Waypoints reached during this update (in order).
    finished : bool
        The last waypoint was reached and its hold time elapsed.
    holding : bool
        In a position hold (``hold_at`` or before any waypoint was set).
    hold_remaining_s : float
        Hold time left at the active waypoint once reached, s (0 otherwise).
    valid : bool
        False only before the first finite position was measured; the arrays are then NaN.
    """

    positions_ned_m: np.ndarray
    velocities_ned_m_s: np.ndarray
    active_index: int | None
    newly_reached: tuple[int, ...]
    finished: bool
    holding: bool
    hold_remaining_s: float = 0.0
    valid: bool = True


@dataclass(frozen=True)
class ReferenceGeneratorTuning:
    """Validated defaults of the generator (``reference_generator`` section).

    Attributes
    ----------
    cruise_speed_m_s : float
    max_acceleration_m_s2 : float
    default_acceptance_radius_m : float
    stop_at_waypoints : bool
        See :class:`ReferenceGenerator`.
    smoothing_time_constant_s : float
        Time constant of the second-order prefilter applied to the windows
        (:mod:`firmware_model.control.reference_smoother`); 0 = off.
    """

    cruise_speed_m_s: float = tunable(1.0, unit="m/s", min=0.05, max=5.0, param="MPC_XY_CRUISE",
                                      description="cruise speed of the reference (missions, "
                                                  "DO_CHANGE_SPEED -1)")
    max_acceleration_m_s2: float = tunable(1.0, unit="m/s^2", min=0.05, max=5.0, param="MPC_ACC_MAX",
                                           description="reference acceleration bound along the path")
    default_acceptance_radius_m: float = tunable(0.1, unit="m", min=0.02, max=10.0,
                                                 description="reference: waypoint acceptance radius "
                                                             "when a waypoint gives none")
    stop_at_waypoints: bool = tunable(True, unit="", description="reference stops at every waypoint")
    smoothing_time_constant_s: float = tunable(0.0, unit="s", min=0.0, max=10.0,
                                               description="reference prefilter time constant (0 = off)")

    def __post_init__(self) -> None:
        validate(self)


def load_reference_generator_tuning(path: str | Path = DEFAULT_TUNING_PATH
                                    ) -> ReferenceGeneratorTuning:
    """Load the ``reference_generator`` section of the position-MPC tuning file.

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    root = load_yaml(path)
    return ReferenceGeneratorTuning(**read_section(ReferenceGeneratorTuning, root.section("reference_generator")))


# ---------------------------------------------------------------------------------------
# Along-path profile (pure)
# ---------------------------------------------------------------------------------------
def advance_profile(distance_m: float, speed_m_s: float, length_m: float, max_speed_m_s: float,
                    max_acceleration_m_s2: float, dt_s: float) -> tuple[float, float]:
    """Advance the trapezoidal along-path profile exactly by ``dt_s``.

    Phases: accelerate at ``a`` towards ``max_speed``, cruise, brake at ``a`` on the curve
    ``v = sqrt(2 a (L - s))`` so that the end is reached at zero speed. Above
    ``max_speed`` (after a speed change) it decelerates at ``a``; above the braking curve
    (a new, close target) it brakes at the constant rate ``v^2 / (2 (L - s))`` that stops
    exactly at the end.

    Parameters
    ----------
    distance_m : float
        Distance travelled along the segment, m (0..L).
    speed_m_s : float
        Along-path speed, m/s (>= 0).
    length_m : float
        Segment length L, m.
    max_speed_m_s, max_acceleration_m_s2 : float
        Profile bounds (> 0).
    dt_s : float
        Time step, s (>= 0).

    Returns
    -------
    (distance_m, speed_m_s) : tuple of float
    """
    s, v, a, vmax = float(distance_m), max(float(speed_m_s), 0.0), max_acceleration_m_s2, \
        max_speed_m_s
    t = max(float(dt_s), 0.0)
    for _ in range(8):     # at most accelerate -> cruise -> brake -> stop; bound for safety
        rem = length_m - s
        if rem <= _EPS_M:
            return length_m, 0.0
        if t <= 0.0:
            return s, v
        v_brake = math.sqrt(2.0 * a * rem)
        if v >= v_brake - _EPS_M_S:
            # On (or above) the braking curve: constant deceleration that stops at L.
            dec = v * v / (2.0 * rem) if v > 0 else a
            t_stop = v / dec if v > 0 else 0.0
            if t >= t_stop:
                return length_m, 0.0
            return s + v * t - 0.5 * dec * t * t, v - dec * t
        if v > vmax + _EPS_M_S:
            t_phase = min(t, (v - vmax) / a)
            s, v, t = s + v * t_phase - 0.5 * a * t_phase ** 2, v - a * t_phase, t - t_phase
            if v < vmax:
                v = vmax
            continue
        if v < vmax - _EPS_M_S:
            # Accelerate until max speed or the braking curve, whichever comes first.
            t_vmax = (vmax - v) / a
            v_meet = math.sqrt((v * v + 2.0 * a * rem) / 2.0)
            t_meet = (v_meet - v) / a
            t_phase = min(t, t_vmax, t_meet)
            s, v, t = s + v * t_phase + 0.5 * a * t_phase ** 2, v + a * t_phase, t - t_phase
            continue
        # Cruise at max speed until the braking curve.
        v = vmax
        d_cruise = rem - v * v / (2.0 * a)
        if d_cruise <= 0.0:
            # Round-off put the cruise speed on the braking curve: brake from here.
            v = min(vmax, v_brake)
            continue
        t_phase = min(t, d_cruise / v)
        s, t = s + v * t_phase, t - t_phase
    return min(s, length_m), v


def profile_preview(distance_m: float, speed_m_s: float, length_m: float,
                    max_speed_m_s: float, max_acceleration_m_s2: float, sample_time_s: float,
                    n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample the profile at ``k * sample_time_s``, k = 0..n_samples-1.

    Returns
    -------
    distances_m, speeds_m_s : ndarray, shape (n_samples,)
    """
    ds = np.empty(n_samples)
    vs = np.empty(n_samples)
    s, v = float(distance_m), float(speed_m_s)
    for k in range(n_samples):
        ds[k], vs[k] = s, v
        if s >= length_m - _EPS_M:
            ds[k:], vs[k:] = length_m, 0.0
            break
        s, v = advance_profile(s, v, length_m, max_speed_m_s, max_acceleration_m_s2,
                               sample_time_s)
    return ds, vs


# ---------------------------------------------------------------------------------------
# Generator
# ---------------------------------------------------------------------------------------
class ReferenceGenerator:
    """Turns waypoints into horizon references (see the module docstring).

    Parameters
    ----------
    cruise_speed_m_s : float
        Default segment speed, m/s.
    horizon_steps : int
        MPC horizon N; windows have N+1 samples.
    sample_time_s : float
        MPC prediction step, s.
    max_acceleration_m_s2 : float
        Along-path acceleration bound, m/s^2.
    stop_at_waypoints : bool
        True (default): the next segment starts only once the reference has stopped at
        the waypoint (and the vehicle is within its acceptance radius and has held), so
        the reference velocity stays continuous through corners. False: advance as soon
        as the vehicle is within the acceptance radius (cuts corners with a large radius;
        the reference velocity then turns by the corner angle in one step).
    """

    def __init__(self, cruise_speed_m_s: float, horizon_steps: int, sample_time_s: float,
                 max_acceleration_m_s2: float = 1.0, stop_at_waypoints: bool = True) -> None:
        self.stop_at_waypoints = bool(stop_at_waypoints)
        for name, val in (("cruise_speed_m_s", cruise_speed_m_s),
                          ("sample_time_s", sample_time_s),
                          ("max_acceleration_m_s2", max_acceleration_m_s2)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ConfigError("<ReferenceGenerator>", name, val, "must be > 0")
        if not (isinstance(horizon_steps, int) and horizon_steps >= 1):
            raise ConfigError("<ReferenceGenerator>", "horizon_steps", horizon_steps,
                              "must be an integer >= 1")
        self.cruise_speed_m_s = float(cruise_speed_m_s)
        self.horizon_steps = horizon_steps
        self.sample_time_s = float(sample_time_s)
        self.max_acceleration_m_s2 = float(max_acceleration_m_s2)
        self._waypoints: tuple[Waypoint, ...] = ()
        self._active: int | None = None
        self._holding = True          # idle = hold the first measured position
        self._hold_target: np.ndarray | None = None
        self._finished = False
        self._reached_time: float | None = None
        self._last_time: float | None = None
        # Current segment: start point, unit direction, length; profile state (s, v).
        self._ref_pos: np.ndarray | None = None
        self._ref_vel = np.zeros(3)
        self._seg_start = np.zeros(3)
        self._seg_dir = np.zeros(3)
        self._seg_len = 0.0
        self._s = 0.0
        self._v = 0.0
        self._pending_segment = False
        self._seg_speed: float | None = None

    @classmethod
    def from_tuning(cls, tuning: ReferenceGeneratorTuning, horizon_steps: int,
                    sample_time_s: float) -> "ReferenceGenerator":
        """Build from a :class:`ReferenceGeneratorTuning`."""
        return cls(tuning.cruise_speed_m_s, horizon_steps, sample_time_s,
                   tuning.max_acceleration_m_s2, tuning.stop_at_waypoints)

    # -- commands --------------------------------------------------------------------
    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        """The current waypoint list."""
        return self._waypoints

    def set_waypoints(self, waypoints: Sequence[Waypoint], active_index: int = 0) -> None:
        """Replace the waypoint list and fly to ``waypoints[active_index]``.

        An empty list holds the current reference position.

        Raises
        ------
        ValueError
            For a non-Waypoint element or an out-of-range index.
        """
        wps = tuple(waypoints)
        for i, w in enumerate(wps):
            if not isinstance(w, Waypoint):
                raise ValueError(f"waypoints[{i}] is not a Waypoint: {w!r}")
        if not wps:
            self._waypoints = ()
            self.hold_at(None)
            return
        if not (0 <= active_index < len(wps)):
            raise ValueError(f"active_index {active_index} out of range for {len(wps)} waypoints")
        self._waypoints = wps
        self._holding = False
        self._hold_target = None
        self._finished = False
        self._activate(active_index)

    def hold_at(self, position_ned_m: np.ndarray | Sequence[float] | None) -> None:
        """Hold a position, or with None stop: hold where the reference can brake to.

        The reference moves to the position with the same bounded profile (its speed
        along the new direction is kept, then it brakes at ``max_acceleration_m_s2``).
        ``None`` holds the point ``v^2 / (2 a)`` ahead of the current reference along its
        motion, i.e. a smooth stop (a pause) without a velocity step.
        """
        self._holding = True
        self._active = None
        self._reached_time = None
        self._finished = False
        if position_ned_m is None:
            if self._ref_pos is None:
                self._hold_target = None
            else:
                v = float(np.linalg.norm(self._ref_vel))
                self._hold_target = self._ref_pos + self._ref_vel * (
                    0.5 * v / self.max_acceleration_m_s2)
        else:
            p = np.asarray(position_ned_m, dtype=float).reshape(3)
            if not all_finite(p):
                raise ValueError(f"hold position must be finite, got {p!r}")
            self._hold_target = p.copy()
        self._start_segment()

    def set_cruise_speed(self, speed_m_s: float) -> None:
        """Change the default segment speed (takes effect immediately, with braking at
        ``max_acceleration_m_s2`` if the reference is faster)."""
        if not (math.isfinite(speed_m_s) and speed_m_s > 0):
            raise ValueError(f"cruise speed must be > 0, got {speed_m_s!r}")
        self.cruise_speed_m_s = float(speed_m_s)

    # -- loop ------------------------------------------------------------------------
    def update(self, time_s: float, position_ned_m: np.ndarray) -> ReferenceWindow:
        """Advance to ``time_s`` with the measured position; return the horizon window.

        A non-finite position skips the acceptance check for this update; time going
        backwards is treated as no time passing. Never raises for bad numbers.

        Parameters
        ----------
        time_s : float
            Caller's time (simulation time), s.
        position_ned_m : ndarray, shape (3,)
            Measured position, world NED, m.
        """
        pos = np.asarray(position_ned_m, dtype=float).reshape(3)
        p0, p1, p2 = pos.tolist()
        pos_ok = math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)
        if self._last_time is None or not math.isfinite(time_s):
            dt = 0.0
        else:
            dt = max(0.0, time_s - self._last_time)
        if math.isfinite(time_s):
            self._last_time = float(time_s) if self._last_time is None else max(
                self._last_time, float(time_s))
        now = self._last_time if self._last_time is not None else 0.0
        if self._ref_pos is None:
            if not pos_ok:
                # Nothing to anchor a reference to: NaN windows flagged invalid (the
                # position MPC answers non-finite references with its hover fallback).
                nan = np.full((self.horizon_steps + 1, 3), np.nan)
                return ReferenceWindow(nan, nan.copy(), self._active, (), False,
                                       self._holding, 0.0, valid=False)
            # First measurement anchors the reference (idle hold or start of segment one).
            self._ref_pos = pos.copy()
            if self._holding and self._hold_target is None:
                self._hold_target = pos.copy()
            self._start_segment()
        else:
            self._s, self._v = advance_profile(self._s, self._v, self._seg_len,
                                               self._segment_speed(),
                                               self.max_acceleration_m_s2, dt)
            self._set_ref_from_profile()

        newly: list[int] = []
        for _ in range(len(self._waypoints) + 1):
            if self._holding or self._finished or self._active is None:
                break
            wp = self._waypoints[self._active]
            if self._reached_time is None:
                if pos_ok and np.linalg.norm(pos - np.asarray(wp.position_ned_m)) \
                        <= wp.acceptance_radius_m:
                    self._reached_time = now
                    newly.append(self._active)
                else:
                    break
            # Advance only once the reference itself has stopped at the waypoint: a new
            # segment starting while the reference still moves would turn its velocity
            # by the corner angle in one step (a 90 deg corner at 0.5 m/s asked the
            # position MPC for a 12 deg tilt step and saturated the attitude torques).
            if now - self._reached_time >= wp.hold_time_s - _EPS_TIME_S and (
                    not self.stop_at_waypoints or self._s >= self._seg_len - 1e-9):
                if self._active + 1 < len(self._waypoints):
                    self._activate(self._active + 1)
                    continue
                self._finished = True
            break
        return self._window(tuple(newly), now)

    # -- internals -------------------------------------------------------------------
    def _target(self) -> np.ndarray | None:
        if self._holding or self._active is None:
            return self._hold_target
        if self._finished:
            return np.asarray(self._waypoints[-1].position_ned_m)
        return np.asarray(self._waypoints[self._active].position_ned_m)

    def _segment_speed(self) -> float:
        # The waypoint's own speed if it has one, else the (changeable) cruise speed.
        return self._seg_speed if self._seg_speed is not None else self.cruise_speed_m_s

    def _activate(self, index: int) -> None:
        self._active = index
        self._reached_time = None
        self._start_segment()

    def _start_segment(self) -> None:
        """New straight segment from the current reference point to the target."""
        if self._ref_pos is None:
            self._pending_segment = True     # anchored at the first measurement
            return
        self._pending_segment = False
        self._seg_speed = None
        if not self._holding and self._active is not None:
            self._seg_speed = self._waypoints[self._active].speed_m_s
        target = self._target()
        if target is None:
            target = self._ref_pos.copy()
            self._hold_target = target
        delta = target - self._ref_pos
        length = float(np.linalg.norm(delta))
        self._seg_start = self._ref_pos.copy()
        self._seg_len = length
        if length > _EPS_M:
            self._seg_dir = delta / length
            self._v = max(0.0, float(self._ref_vel @ self._seg_dir))
        else:
            self._seg_dir = np.zeros(3)
            self._v = 0.0
        self._s = 0.0
        self._set_ref_from_profile()

    def _set_ref_from_profile(self) -> None:
        self._ref_pos = self._seg_start + self._seg_dir * self._s
        self._ref_vel = self._seg_dir * self._v

    def _window(self, newly: tuple[int, ...], now: float) -> ReferenceWindow:
        n = self.horizon_steps + 1
        ds, vs = profile_preview(self._s, self._v, self._seg_len, self._segment_speed(),
                                 self.max_acceleration_m_s2, self.sample_time_s, n)
        positions = self._seg_start[None, :] + ds[:, None] * self._seg_dir[None, :]
        velocities = vs[:, None] * self._seg_dir[None, :]
        remaining = 0.0
        if (self._active is not None and not self._holding and not self._finished
                and self._reached_time is not None):
            remaining = max(0.0, self._waypoints[self._active].hold_time_s
                            - (now - self._reached_time))
        active = None if (self._holding or self._finished) else self._active
        return ReferenceWindow(positions, velocities, active, newly, self._finished,
                               self._holding, remaining)
