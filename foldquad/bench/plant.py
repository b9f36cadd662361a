"""Benchmark of one SITL physics step (``Simulator.step``: servos, geometry, mixer, motors, RK4).

Two realistic cases on the shipped airframe, both at 1 kHz physics / 100 Hz control:

* **hover** — a small PD attitude/altitude loop at 100 Hz (outside the timed region) plus a
  seeded torque disturbance, so the wrench setpoint changes every 10 steps and the mixer
  really re-runs once per tick, as with the attitude MPC;
* **transition** — the same loop while the arm targets cycle X → H → Y → T every 0.4 s; only
  the steps in which the servos moved (so CoG, M(θ), M⁻¹ and the blended inertia were
  recomputed) are counted;
* two whole flights timed end to end: 60 s of hover in X, and the paper's hover with the
  formation changed X → H → Y → T at 15, 30 and 45 s ("60 s of flight costs X s of physics").

Baselines measured in the same run: the scalar ``rigid_body.rk4_step`` alone, and the same
RK4 step written with numpy arrays (:func:`numpy_rk4_step`, a straightforward vectorised
derivative), so their ratio is printed.

Per-step figures come from ``time.perf_counter_ns`` around single steps (the timer's own
cost is measured and reported); the mean comes from batches of one control tick (10 steps)
timed as a whole, which carry no per-step timer overhead. Run
``python -m foldquad.bench.plant [--json] [--profile]``; ``foldquad bench plant`` calls
:func:`run_bench`.
"""

from __future__ import annotations

import cProfile
import io
import json
import pstats
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from foldquad_core.airframe import Airframe, formation_angles, load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import hover_thrusts_n
from foldquad_core.messages import ActuatorCommand
from foldquad_sitl.rigid_body import RigidBodyParams, rk4_step
from foldquad_sitl.simulator import Simulator, SimulatorConfig

#: Target from the issue: median per 1 kHz physics step, µs.
TARGET_MEDIAN_US = 30.0
#: Formation cycle of the transition case and the time each target is held, s.
TRANSITION_CYCLE = ("X", "H", "Y", "T")
TRANSITION_HOLD_S = 0.4


# -- the numpy baseline ----------------------------------------------------------------------
@dataclass(frozen=True)
class NumpyBody:
    """:class:`~foldquad_sitl.rigid_body.RigidBodyParams` as arrays for the numpy baseline.

    Attributes
    ----------
    mass_kg : float
    inertia_kgm2, inertia_inv : ndarray, shape (3, 3)
        Inertia about the CoG (body FRD, kg·m²) and its inverse.
    drag_n_s_m : float
    wind_ned_m_s : ndarray, shape (3,)
    gravity_ned_m_s2 : ndarray, shape (3,)
        (0, 0, g).
    """

    mass_kg: float
    inertia_kgm2: np.ndarray
    inertia_inv: np.ndarray
    drag_n_s_m: float
    wind_ned_m_s: np.ndarray
    gravity_ned_m_s2: np.ndarray

    @classmethod
    def from_params(cls, p: RigidBodyParams) -> "NumpyBody":
        return cls(p.mass_kg, np.reshape(p.inertia_kgm2, (3, 3)), np.reshape(p.inertia_inv, (3, 3)),
                   p.drag_n_s_m, np.asarray(p.wind_ned_m_s, float), np.array([0.0, 0.0, p.gravity_m_s2]))


def numpy_derivative(s: np.ndarray, thrust_n: float, torque_nm: np.ndarray, body: NumpyBody) -> np.ndarray:
    """The rigid-body derivative of :func:`foldquad_sitl.rigid_body.derivative` with numpy arrays.

    Parameters
    ----------
    s : ndarray, shape (13,)
        [p_NED (m), v_NED (m/s), q body→world (w, x, y, z), ω_FRD (rad/s)].
    thrust_n : float
        Collective thrust along body −z, N.
    torque_nm : ndarray, shape (3,)
        Body torque about the CoG, FRD, N·m.

    Returns
    -------
    ndarray, shape (13,)
    """
    v, q, w = s[3:6], s[6:10], s[10:13]
    qw, qx, qy, qz = q
    rot = np.array([
        [1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)],
        [2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx)],
        [2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)],
    ])
    acc = (rot @ np.array([0.0, 0.0, -thrust_n]) - body.drag_n_s_m * (v - body.wind_ned_m_s)) / body.mass_kg
    acc = acc + body.gravity_ned_m_s2
    wx, wy, wz = w
    omega = np.array([[0.0, -wx, -wy, -wz], [wx, 0.0, wz, -wy], [wy, -wz, 0.0, wx], [wz, wy, -wx, 0.0]])
    qdot = 0.5 * omega @ q
    wdot = body.inertia_inv @ (torque_nm - np.cross(w, body.inertia_kgm2 @ w))
    return np.concatenate([v, acc, qdot, wdot])


def numpy_rk4_step(s: np.ndarray, dt_s: float, thrust_n: float, torque_nm: np.ndarray,
                   body: NumpyBody) -> np.ndarray:
    """Classical RK4 step of :func:`numpy_derivative`, quaternion renormalised (shape (13,))."""
    k1 = numpy_derivative(s, thrust_n, torque_nm, body)
    k2 = numpy_derivative(s + 0.5 * dt_s * k1, thrust_n, torque_nm, body)
    k3 = numpy_derivative(s + 0.5 * dt_s * k2, thrust_n, torque_nm, body)
    k4 = numpy_derivative(s + dt_s * k3, thrust_n, torque_nm, body)
    out = s + dt_s / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
    out[6:10] /= np.linalg.norm(out[6:10])
    return out


# -- the driving loop ------------------------------------------------------------------------
@dataclass(frozen=True)
class HoverLoopGains:
    """Small PD loop that keeps the open plant near hover (not the project's controller).

    Attributes
    ----------
    attitude_nm_rad, rate_nm_s_rad : float
        Torque per rad of attitude error and per rad/s of body rate (ωn ≈ 3 rad/s, ζ ≈ 0.7).
    altitude_1_s2, climb_1_s : float
        Vertical acceleration per m of altitude error and per m/s of vertical speed.
    disturbance_nm : float
        σ of the seeded torque disturbance added every tick (keeps every wrench new).
    """

    attitude_nm_rad: float = 0.04
    rate_nm_s_rad: float = 0.017
    altitude_1_s2: float = 4.0
    climb_1_s: float = 3.0
    disturbance_nm: float = 2e-3


def hover_command(sim: Simulator, targets_rad: np.ndarray, altitude_ned_m: float,
                  gains: HoverLoopGains, rng: np.random.Generator) -> ActuatorCommand:
    """One 100 Hz tick of the PD hover loop on the true state (small-angle attitude error)."""
    s = sim.state
    qw, qx, qy, qz = s[6:10]
    sign = 1.0 if qw >= 0.0 else -1.0
    # 2·q_vec is the rotation vector of a small rotation; its negative drives the attitude level.
    torque = (-gains.attitude_nm_rad * 2.0 * sign * np.array([qx, qy, qz])
              - gains.rate_nm_s_rad * np.asarray(s[10:13]) + gains.disturbance_nm * rng.standard_normal(3))
    af = sim.airframe
    acc = GRAVITY_M_S2 + gains.altitude_1_s2 * (s[2] - altitude_ned_m) + gains.climb_1_s * s[5]
    thrust = af.mass_kg * acc
    return ActuatorCommand(sim.time_us, torque, float(thrust), targets_rad, True)



def _hovering_sim(airframe: Airframe, formation: str) -> Simulator:
    sim = Simulator(airframe, SimulatorConfig(initial_position_ned_m=(0.0, 0.0, -2.0)),
                    np.random.default_rng(0), initial_formation=formation)
    sim.motor_thrust_n = [float(f) for f in hover_thrusts_n(formation_angles(airframe, formation), airframe)]
    return sim


def rk4_steps(airframe: Airframe) -> tuple[Callable[[], object], Callable[[], np.ndarray]]:
    """The plant's scalar RK4 step and its numpy-array baseline, each as a call with fixed
    inputs: a hover state of the T formation, hover thrust, a small torque."""
    sim = _hovering_sim(airframe, "T")
    sim.advance(10)
    p = sim.body_params
    s_tuple = tuple(float(v) for v in sim.state)
    s_arr = np.asarray(s_tuple)
    torque = np.array([1e-3, -2e-3, 5e-4])
    body = NumpyBody.from_params(p)
    dt, thrust = sim.dt_s, airframe.hover_thrust_n
    return (lambda: rk4_step(s_tuple, dt, thrust, 1e-3, -2e-3, 5e-4, p),
            lambda: numpy_rk4_step(s_arr, dt, thrust, torque, body))


def _percentiles(samples_ns: np.ndarray) -> dict[str, float]:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"n": int(us.size), "median_us": float(np.median(us)), "p90_us": float(np.percentile(us, 90)),
            "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean())}


def cycling_schedule(hold_s: float = TRANSITION_HOLD_S) -> Callable[[float], str]:
    """Formation target at time t: X, then H, Y, T, X, … every ``hold_s`` seconds."""
    def schedule(t_s: float) -> str:
        return TRANSITION_CYCLE[(int(t_s / hold_s) + 1) % len(TRANSITION_CYCLE)]
    return schedule


def paper_schedule(t_s: float) -> str:
    """The paper's hover experiment: X, then H, Y and T at 15, 30 and 45 s."""
    return ("X", "H", "Y", "T")[min(int(t_s / 15.0), 3)]


def _run_case(airframe: Airframe, n_steps: int, schedule: Callable[[float], str] | None, seed: int,
              per_step: bool) -> tuple[np.ndarray, np.ndarray, Simulator]:
    """Fly ``n_steps`` physics steps; return step (or tick) times in ns and a geometry mask.

    ``schedule`` maps the time (s) to the formation commanded (``None``: X throughout).
    With ``per_step`` each step is timed alone and the mask marks the steps in which the
    geometry was recomputed (the servo lag's last ~1e-8 rad still moves the arms, but below
    the simulator's 1e-9 rad refresh threshold: those cheap steps are not "arms moving").
    Otherwise each tick of 10 steps is timed as a batch and the mask is all False; the run is
    deterministic, so the per-step run's mask classifies the batch run's ticks too.
    """
    sim = _hovering_sim(airframe, "X")
    gains = HoverLoopGains()
    rng = np.random.default_rng(seed)
    spt = sim.config.steps_per_tick
    tick_s = 1.0 / sim.config.control_rate_hz
    n_ticks = n_steps // spt
    times = np.empty(n_ticks * spt if per_step else n_ticks, dtype=np.int64)
    moved = np.zeros(times.size, dtype=bool)
    clock = time.perf_counter_ns
    step = sim.step
    for tick in range(n_ticks):
        name = "X" if schedule is None else schedule(tick * tick_s)
        sim.apply(hover_command(sim, formation_angles(airframe, name), -2.0, gains, rng))
        if per_step:
            for j in range(spt):
                before = sim.allocation
                t0 = clock()
                step()
                times[tick * spt + j] = clock() - t0
                # a new allocation object means the geometry was recomputed in this step
                moved[tick * spt + j] = sim.allocation is not before
        else:
            t0 = clock()
            for _ in range(spt):
                step()
            times[tick] = clock() - t0
    return times, moved, sim


def _time_calls(fn: Callable[[], object], n: int) -> tuple[np.ndarray, float]:
    """Per-call samples (ns) and the mean from one batch of ``n`` calls (ns)."""
    clock = time.perf_counter_ns
    samples = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    t0 = clock()
    for _ in range(n):
        fn()
    return samples, (clock() - t0) / n


def _timer_overhead_ns(n: int = 20000) -> float:
    clock = time.perf_counter_ns
    samples = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = clock()
        samples[i] = clock() - t0
    return float(np.median(samples))


def profile_transition(airframe: Airframe | None = None, n_steps: int = 2000, top: int = 15) -> str:
    """cProfile of the transition case; returns the top functions by internal time as text."""
    airframe = airframe if airframe is not None else load_airframe()
    prof = cProfile.Profile()
    prof.enable()
    _run_case(airframe, n_steps, cycling_schedule(), seed=1, per_step=False)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


def run_bench(json_output: bool = False, *, hover_steps: int = 20000, transition_steps: int = 3000,
              baseline_calls: int = 5000, flight_s: float = 60.0, warmup_steps: int = 2000,
              seed: int = 0, airframe: Airframe | None = None, quiet: bool = False) -> dict:
    """Time the plant step in hover and during arm transitions, with the RK4 baselines.

    Parameters
    ----------
    json_output : bool
        Print the result as JSON instead of a readable table.
    hover_steps, transition_steps : int
        Physics steps per timing pass (two passes each: per-step samples, then tick batches).
    baseline_calls : int
        Calls of each RK4 baseline (twice: per-call samples, then one batch).
    flight_s : float
        Length of the two whole flights timed end to end (hover in X; the paper's X→H→Y→T
        hover with changes every 15 s, scaled to ``flight_s``).
    warmup_steps : int
        Untimed steps (with transitions) before the first measurement.
    seed : int
        Seed of the disturbance torques.
    airframe : Airframe, optional
        Default: the shipped ``configs/airframes/foldquad.yaml``.
    quiet : bool
        Print nothing (tests).

    Returns
    -------
    dict
        ``hover`` and ``transition``: per-step ``median_us``, ``p90_us``, ``p99_us``,
        ``mean_us``, ``n``, ``batch_mean_us`` (mean per step from tick batches) and
        ``moving_fraction``; ``rk4_scalar`` and ``rk4_numpy``: the same per call;
        ``numpy_over_scalar_rk4`` and ``numpy_rk4_over_full_step`` (ratios of medians),
        ``timer_overhead_us``; ``flight_hover`` and ``flight_paper``: ``flight_s``,
        ``physics_s`` (summed step time of the whole flight), ``geometry_refresh_steps``;
        ``target_median_us`` and ``meets_target``.
    """
    af = airframe if airframe is not None else load_airframe()
    # Warm-up: imports, caches, CPU frequency.
    _run_case(af, warmup_steps, cycling_schedule(), seed=seed + 99, per_step=False)

    result: dict = {"physics_rate_hz": 1000, "control_rate_hz": 100}
    for case, n, schedule in (("hover", hover_steps, None), ("transition", transition_steps, cycling_schedule())):
        per, moved, _ = _run_case(af, n, schedule, seed, per_step=True)
        batch, _, _ = _run_case(af, n, schedule, seed, per_step=False)
        if schedule is not None:
            # ticks whose ten steps all recomputed the geometry (same deterministic run)
            moved_ticks = moved.reshape(-1, 10).all(axis=1)
            per, batch = per[moved], batch[moved_ticks]
        stats = _percentiles(per)
        stats["batch_mean_us"] = float(batch.mean() / 1e3 / 10.0) if batch.size else float("nan")
        stats["moving_fraction"] = float(moved.mean())
        result[case] = stats
        if schedule is None:
            # the first step after each apply() re-runs the mixer; the other nine reuse it
            ticks = per.reshape(-1, 10)
            result["hover_mixer_step"] = _percentiles(ticks[:, 0])
            result["hover_cached_step"] = _percentiles(ticks[:, 1:].ravel())

    # Baselines on a representative hover state and the T-formation body.
    scalar_rk4, numpy_rk4 = rk4_steps(af)
    for key, fn in (("rk4_scalar", scalar_rk4), ("rk4_numpy", numpy_rk4)):
        fn()
        samples, mean_ns = _time_calls(fn, baseline_calls)
        stats = _percentiles(samples)
        stats["batch_mean_us"] = mean_ns / 1e3
        result[key] = stats
    result["numpy_over_scalar_rk4"] = result["rk4_numpy"]["median_us"] / result["rk4_scalar"]["median_us"]
    result["numpy_rk4_over_full_step"] = result["rk4_numpy"]["median_us"] / result["hover"]["median_us"]
    result["timer_overhead_us"] = _timer_overhead_ns() / 1e3

    # Whole flights timed end to end (tick batches; the hover loop between ticks is not timed).
    n_flight = int(round(flight_s * 1000))
    scale = flight_s / 60.0
    for key, schedule in (("flight_hover", None), ("flight_paper", lambda t: paper_schedule(t / scale))):
        per, moved, _ = _run_case(af, n_flight, schedule, seed, per_step=True)
        batch, _, _ = _run_case(af, n_flight, schedule, seed, per_step=False)
        result[key] = {"flight_s": flight_s, "physics_s": float(batch.sum()) * 1e-9,
                       "physics_s_per_step_timed": float(per.sum()) * 1e-9,
                       "geometry_refresh_steps": int(moved.sum())}
    result["target_median_us"] = TARGET_MEDIAN_US
    result["meets_target"] = bool(result["hover"]["median_us"] <= TARGET_MEDIAN_US)

    if not quiet:
        if json_output:
            print(json.dumps(result, indent=2))
        else:
            print(format_report(result))
    return result


def format_report(r: dict) -> str:
    """Readable table of a :func:`run_bench` result."""
    lines = ["plant step benchmark (1 kHz physics, 100 Hz wrench updates, shipped airframe)",
             f"  {'case':<38}{'median':>9}{'p90':>9}{'p99':>9}{'mean*':>9}   (us per step)"]
    labels = {"hover": "Simulator.step, hover", "hover_mixer_step": "  of which: step re-running the mixer",
              "hover_cached_step": "  of which: step with cached mix",
              "transition": "Simulator.step, arms moving",
              "rk4_scalar": "rk4_step alone (scalar tuples)", "rk4_numpy": "rk4 with numpy arrays"}
    for key, label in labels.items():
        s = r[key]
        mean = f"{s['batch_mean_us']:9.1f}" if "batch_mean_us" in s else f"{'-':>9}"
        lines.append(f"  {label:<38}{s['median_us']:9.1f}{s['p90_us']:9.1f}{s['p99_us']:9.1f}{mean}")
    lines += [
        "  * mean from untimed-inside batches of 10 steps (one control tick); per-step samples",
        f"    include the timer itself ({r['timer_overhead_us'] * 1e3:.0f} ns)",
        f"  transition: {100 * r['transition']['moving_fraction']:.0f} % of the steps had moving servos;"
        f" only those are counted ({r['transition']['n']} steps)",
        f"  numpy RK4 / scalar RK4 (medians): {r['numpy_over_scalar_rk4']:.1f}x;"
        f"  numpy RK4 / full scalar plant step: {r['numpy_rk4_over_full_step']:.1f}x",
        f"  target <= {r['target_median_us']:.0f} us median per step: "
        f"{'met' if r['meets_target'] else 'NOT met'} ({r['hover']['median_us']:.1f} us in hover)",
        f"  {r['flight_hover']['flight_s']:.0f} s of flight costs {r['flight_hover']['physics_s']:.2f} s of"
        f" physics in hover (X), {r['flight_paper']['physics_s']:.2f} s in the paper's X→H→Y→T hover"
        f" ({r['flight_paper']['geometry_refresh_steps']} steps with a geometry refresh)",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m foldquad.bench.plant [--json] [--profile]``."""
    argv = sys.argv[1:] if argv is None else argv
    run_bench(json_output="--json" in argv)
    if "--profile" in argv:
        print("\ncProfile of the transition case (2000 steps, sorted by internal time):")
        print(profile_transition())
    return 0


if __name__ == "__main__":
    sys.exit(main())
