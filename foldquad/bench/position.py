"""Benchmark of the position MPC over a realistic closed-loop sequence.

The loop flies the paper's kind of mission (take-off point, then a 4 m square at 2 m
altitude) with :class:`~firmware_model.control.reference_generator.ReferenceGenerator` feeding
:class:`~firmware_model.control.position_mpc.PositionMpc`, on a nonlinear point mass whose
roll and pitch follow the commands with a first-order lag (full rotation of the thrust
vector, linear drag), with seeded noise on the fed-back state. Only ``PositionMpc.step``
is timed (gradient build + bounds update + DAQP solve + output conversion).

Run ``python -m foldquad.bench.position [n_ticks]`` for a readable summary; another
command (``foldquad bench mpc``) calls :func:`bench_position_mpc`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from foldquad_core.constants import GRAVITY_M_S2
from firmware_model.control.position_mpc import PositionMpc, PositionMpcTuning, load_position_mpc_tuning
from firmware_model.control.reference_generator import ReferenceGenerator, Waypoint


@dataclass(frozen=True)
class PointMassParams:
    """Check plant for the position loop (not the SITL plant).

    Attributes
    ----------
    mass_kg : float
    gravity_m_s2 : float
    roll_time_constant_s, pitch_time_constant_s : float
        First-order attitude response, s.
    roll_gain, pitch_gain : float
    drag_coefficient_1_s : float
        Linear drag on all three velocity axes, 1/s.
    max_thrust_n : float
    """

    mass_kg: float = 1.0
    gravity_m_s2: float = GRAVITY_M_S2
    roll_time_constant_s: float = 0.2
    pitch_time_constant_s: float = 0.2
    roll_gain: float = 1.0
    pitch_gain: float = 1.0
    drag_coefficient_1_s: float = 0.01
    max_thrust_n: float = 24.0


def point_mass_derivative(state: np.ndarray, roll_cmd_rad: float, pitch_cmd_rad: float,
                          thrust_n: float, yaw_rad: float, params: PointMassParams
                          ) -> np.ndarray:
    """Nonlinear translational dynamics with first-order roll/pitch (NED/FRD, ZYX Euler).

    Parameters
    ----------
    state : ndarray, shape (8,)
        ``[p_NED (m), v_NED (m/s), roll (rad), pitch (rad)]``.
    roll_cmd_rad, pitch_cmd_rad, thrust_n : float
        Commands (thrust along body -z, clipped to [0, max_thrust_n]).
    yaw_rad : float
        Yaw held constant.

    Returns
    -------
    ndarray, shape (8,)
        Time derivative.
    """
    phi, theta = state[6], state[7]
    t = min(max(thrust_n, 0.0), params.max_thrust_n)
    cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    cps, sps = math.cos(yaw_rad), math.sin(yaw_rad)
    # Third column of R = Rz(psi) Ry(theta) Rx(phi); thrust acts along -body z.
    r3 = np.array([cps * sth * cph + sps * sph, sps * sth * cph - cps * sph, cth * cph])
    acc = -t / params.mass_kg * r3 - params.drag_coefficient_1_s * state[3:6]
    acc[2] += params.gravity_m_s2
    out = np.empty(8)
    out[0:3] = state[3:6]
    out[3:6] = acc
    out[6] = (params.roll_gain * roll_cmd_rad - phi) / params.roll_time_constant_s
    out[7] = (params.pitch_gain * pitch_cmd_rad - theta) / params.pitch_time_constant_s
    return out


def simulate_point_mass(state: np.ndarray, roll_cmd_rad: float, pitch_cmd_rad: float,
                        thrust_n: float, yaw_rad: float, params: PointMassParams,
                        duration_s: float, n_substeps: int = 10) -> np.ndarray:
    """Integrate :func:`point_mass_derivative` with RK4 over ``duration_s`` (commands held).

    Returns
    -------
    ndarray, shape (8,)
    """
    x = np.asarray(state, dtype=float).copy()
    h = duration_s / n_substeps
    args = (roll_cmd_rad, pitch_cmd_rad, thrust_n, yaw_rad, params)
    for _ in range(n_substeps):
        k1 = point_mass_derivative(x, *args)
        k2 = point_mass_derivative(x + 0.5 * h * k1, *args)
        k3 = point_mass_derivative(x + 0.5 * h * k2, *args)
        k4 = point_mass_derivative(x + h * k3, *args)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def square_mission(side_m: float = 4.0, altitude_m: float = 2.0,
                   hold_time_s: float = 1.0) -> list[Waypoint]:
    """Climb to ``altitude_m`` above the origin, then a square of ``side_m`` (NED)."""
    z = -altitude_m
    corners = [(0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
    return [Waypoint((x, y, z), hold_time_s=hold_time_s, acceptance_radius_m=0.1)
            for x, y in corners]


def run_closed_loop(n_ticks: int, tuning: PositionMpcTuning | None = None,
                    seed: int = 0, noise_scale: float = 1.0) -> dict:
    """Fly the square mission for ``n_ticks`` MPC ticks; time each ``PositionMpc.step``.

    Parameters
    ----------
    n_ticks : int
        Number of position-MPC ticks (at the tuning's sample time).
    tuning : PositionMpcTuning, optional
        Default: ``configs/tuning/position_mpc.yaml``.
    seed : int
        Seed of the state-noise generator.
    noise_scale : float
        Multiplies the noise sigmas (0.01 m, 0.02 m/s, 0.005 rad).

    Returns
    -------
    dict
        ``step_times_s`` (ndarray, n_ticks), ``positions_m`` (n_ticks, 3),
        ``references_m`` (n_ticks, 3), ``reached`` (list of waypoint indices),
        ``stats`` (the MPC counters).
    """
    tuning = tuning if tuning is not None else load_position_mpc_tuning()
    params = PointMassParams()
    mpc = PositionMpc(tuning, params.mass_kg, params.max_thrust_n, params.gravity_m_s2)
    gen = ReferenceGenerator(1.0, tuning.horizon_steps, tuning.sample_time_s, 1.0)
    gen.set_waypoints(square_mission())
    rng = np.random.default_rng(seed)
    sigma = noise_scale * np.array([0.01] * 3 + [0.02] * 3 + [0.005] * 2)
    x = np.zeros(8)
    times = np.empty(n_ticks)
    positions = np.empty((n_ticks, 3))
    refs = np.empty((n_ticks, 3))
    reached: list[int] = []
    clock = time.perf_counter
    for k in range(n_ticks):
        t = k * tuning.sample_time_s
        meas = x + sigma * rng.standard_normal(8)
        win = gen.update(t, meas[0:3])
        reached.extend(win.newly_reached)
        t0 = clock()
        out = mpc.step(meas, win.positions_ned_m, win.velocities_ned_m_s, 0.0)
        times[k] = clock() - t0
        positions[k] = x[0:3]
        refs[k] = win.positions_ned_m[0]
        x = simulate_point_mass(x, out.roll_rad, out.pitch_rad, out.thrust_n, 0.0, params,
                                tuning.sample_time_s, 10)
    return {"step_times_s": times, "positions_m": positions, "references_m": refs,
            "reached": reached, "stats": mpc.stats}


def bench_position_mpc(n_ticks: int = 1000) -> dict[str, float]:
    """Time per ``PositionMpc.step`` over a closed-loop square mission.

    Parameters
    ----------
    n_ticks : int
        Position-MPC ticks (0.1 s each; 1000 ticks = 100 s of flight, the whole square and
        a hold at its end).

    Returns
    -------
    dict
        ``{"p50_us": float, "p99_us": float}`` over all ticks.
    """
    res = run_closed_loop(n_ticks)
    us = res["step_times_s"] * 1e6
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}


def main(argv: list[str] | None = None) -> int:
    """Print a readable summary: timing, counters and tracking error."""
    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[0]) if argv else 1000
    res = run_closed_loop(n)
    us = res["step_times_s"] * 1e6
    err = np.linalg.norm(res["positions_m"] - res["references_m"], axis=1)
    print(f"position MPC, {n} closed-loop ticks (square mission, noisy state):")
    print(f"  step time  p50 {np.percentile(us, 50):7.1f} us   p99 {np.percentile(us, 99):7.1f}"
          f" us   max {us.max():7.1f} us   (target p99 <= 1000 us)")
    st = res["stats"]
    print(f"  solves {st['solves']}  failures {st['failures']}  fallbacks {st['fallbacks']}")
    print(f"  waypoints reached {res['reached']}")
    print(f"  |p - p_ref| median {np.median(err):.3f} m   max {err.max():.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
