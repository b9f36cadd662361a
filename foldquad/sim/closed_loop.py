"""In-process closed loop: plant + mixer + both MPCs at their rates, no MAVLink.

This is the reference that the MAVLink loop must match, and the fast path for tests
and campaigns. The scenario driver is the same flight logic as in ``foldquad-fc --scenario``,
failsafes included (geofence, auto-disarm, the failure detector's motor action, with the
:class:`~firmware_model.mission.failsafe.FailsafeConfig` defaults, which are
``configs/gcs.yaml``'s as shipped; no battery model and no stale estimate here). Physics runs at the simulator's rate (1 kHz), the attitude MPC at the
control tick (100 Hz), the position MPC every 10th tick (10 Hz); the controller flies
on the noisy state estimate.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.atomic_file import atomic_open, write_json_atomic
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.scenario import Scenario
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from firmware_model.control.failure_detector import FailureDetectorConfig
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.mission.failsafe import FailsafeConfig
from firmware_model.mission.flight_logic import FlightLogic
from firmware_model.mission.scenario_driver import ScenarioDriver

COLUMNS = (
    "t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
    "p_rad_s", "q_rad_s", "r_rad_s",
    "est_x_m", "est_y_m", "est_z_m", "est_roll_rad", "est_pitch_rad", "est_yaw_rad",
    "ref_x_m", "ref_y_m", "ref_z_m", "ref_vx_m_s", "ref_vy_m_s", "ref_vz_m_s",
    "ref_roll_rad", "ref_pitch_rad", "ref_yaw_rad",
    "thrust_cmd_n", "torque_cmd_x_nm", "torque_cmd_y_nm", "torque_cmd_z_nm",
    "motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n",
    "arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad",
    "formation", "att_solve_us", "pos_solve_us",
)
_NUMERIC = COLUMNS[:40] + COLUMNS[41:]


class RunTimeout(RuntimeError):
    """A run took longer (wall clock) than its ``wall_timeout_s``."""


@dataclass
class RunLog:
    """Per-tick arrays of a run (numeric columns) plus the formation/model name column."""

    data: dict[str, np.ndarray]
    formation: list[str]
    formation_segments: list[dict]
    waypoints_total: int
    waypoints_reached: int
    attitude_failures: int
    position_failures: int
    errors: list[str]
    controller: str = "paper"
    #: The flight logic's failsafe events ({"event", "t_s", "action", "detail"}).
    failsafe_events: list[dict] = field(default_factory=list)
    #: with ``estimator="ekf"``: kind, aiding, per-tick EKF cost (µs), rejections, events
    estimator: dict | None = None
    #: Attitude failures (FD_FAIL_R / FD_FAIL_P) the controller's detector tripped.
    fd_attitude_trips: int = 0
    #: When the script armed, s: 0, or (onboard EKF) once the filter had converged or its origin
    #: was set. The error statistics start ``settle_time_s`` after it (the take-off starts there).
    armed_at_s: float = 0.0

    def column(self, name: str) -> np.ndarray:
        return self.data[name]


def run_closed_loop(scenario: Scenario, airframe: Airframe, tuning: ControllerTuning,
                    seed: int | None = None, control_rate_hz: int = 100,
                    physics_rate_hz: int = 1000,
                    nominal_airframe: Airframe | None = None,
                    controller_latency_ms: float | None = None,
                    wall_timeout_s: float | None = None,
                    apply_faults: bool = False,
                    failsafe: FailsafeConfig = FailsafeConfig(), estimator: str | None = None,
                    aiding: str | None = None,
                    failure_config: FailureDetectorConfig | None = None,
                    log: Callable[[str], None] | None = None) -> RunLog:
    """Fly ``scenario`` in process and return the per-tick log.

    Parameters
    ----------
    airframe : Airframe
        The true airframe (the plant).
    nominal_airframe : Airframe, optional
        What the controller believes and the board's mixer is configured with (default: the
        same file): the mixer allocates with its geometry while the plant flies ``airframe``.
    seed : int, optional
        Noise seed (default: the scenario's).
    controller_latency_ms : float, optional
        Fixed delay between the estimate a command was computed on and the moment the
        plant applies it (a flight computer that needs this long), simulation time, ms.
        As the SITL's ``--latency-ms``: the command takes effect at the first physics
        step at or after ``t + latency`` and the previous one holds until then. None or
        0: applied at once (the default loop, unchanged).
    apply_faults : bool
        Inject the scenario's ``faults:`` in the plant at their times, as the SITL does
        (:class:`foldquad_sitl.fault_injection.SitlFaults`: motor OFF, servo STUCK / SLOW).
        Sensor faults change only the SITL's HIL_SENSOR stream, which this loop does not
        have (the controller flies on the state estimate), so here they change nothing.
        Default False (library callers); ``foldquad sim`` and campaigns pass True (a
        scenario without ``faults:`` flies exactly as before either way).
    failsafe : FailsafeConfig
        The scenario driver's failsafe parameters (default: as ``configs/gcs.yaml`` ships them).
    estimator : {"truth", "ekf"}, optional
        What the controller flies on (default: the scenario's ``estimator``): ``truth`` the
        simulator's truth plus the scenario's ``estimate_noise`` (the paper's setup, today's
        figures), ``ekf`` the onboard EKF (:mod:`firmware_model.estimation`) fed by the SITL's
        sensor suite (IMU, baro, mag and the ``aiding`` source, with their latencies) — the
        same object the controller process wires.
    aiding : {"mocap", "gps"}, optional
        The EKF's position source (default: the scenario's ``aiding``); baro and mag always.
    failure_config : FailureDetectorConfig, optional
        The controller's failure detector (motor, servo, attitude; default: its shipped
        values, ``configs/tuning/failure_detector.yaml``'s).
    log : callable, optional
        Where the flight's event lines go (the scenario driver's arming and failsafe lines, the
        injected faults, the EKF's trust changes; summary.json keeps the events either way).
        Default: stderr, prefixed ``foldquad sim:``; ``foldquad sim --quiet`` passes one that drops them.
    wall_timeout_s : float, optional
        Stop with :class:`RunTimeout` once the run has taken this much wall time
        (campaigns; the check reads the wall clock every 100 ticks and never feeds
        back into the flight).

    Raises
    ------
    RunTimeout
        ``wall_timeout_s`` exceeded.
    """
    if controller_latency_ms is not None and not (math.isfinite(controller_latency_ms)
                                                  and controller_latency_ms >= 0.0):
        raise ValueError(f"controller_latency_ms must be finite and >= 0, got {controller_latency_ms!r}")
    say = log if log is not None else (lambda text: print(f"foldquad sim: {text}", file=sys.stderr, flush=True))
    latency_us = 0 if not controller_latency_ms else int(math.ceil(controller_latency_ms * 1000.0))
    pending: list[tuple[int, object]] = []
    wall_deadline = None if wall_timeout_s is None else time.perf_counter() + wall_timeout_s
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    sim = Simulator(airframe, SimulatorConfig(
        physics_rate_hz=physics_rate_hz, control_rate_hz=control_rate_hz,
        wind_ned_m_s=scenario.wind_ned_m_s, estimate_noise=scenario.estimate_noise,
        initial_position_ned_m=scenario.start_position_ned_m), rng, scenario.initial_formation,
        mixer_airframe=nominal_airframe)
    injector = None
    if apply_faults and scenario.faults:
        from foldquad_sitl.fault_injection import FaultConfig, SitlFaults
        run_seed = scenario.seed if seed is None else seed
        injector = SitlFaults(sim, FaultConfig(), scenario.faults, np.random.default_rng([run_seed, 3]),
                              log=say)
    ctrl = FlightController(nominal_airframe or airframe, tuning, control_rate_hz,
                            scenario.initial_formation, failure_config=failure_config)
    driver = ScenarioDriver(
        scenario, ctrl, failsafe, log=say)
    logic: FlightLogic = driver
    kind = scenario.estimator if estimator is None else estimator
    onboard = None
    if kind == "ekf":
        onboard = SimulatedSensorsEstimator(scenario, nominal_airframe or airframe, control_rate_hz,
                                            scenario.seed if seed is None else seed,
                                            scenario.aiding if aiding is None else aiding,
                                            None if injector is None else injector.sensors, report=say)
    elif kind != "truth":
        raise ValueError(f"estimator must be 'truth' or 'ekf', got {kind!r}")
    if onboard is not None:
        driver.attach_estimator(onboard.onboard)   # GPS-aided: arms once the EKF has its origin
    n_ticks = int(round(scenario.duration_s * control_rate_hz))
    steps = sim.config.steps_per_tick
    cols = {c: np.empty(n_ticks) for c in _NUMERIC}
    formation: list[str] = []
    errors: list[str] = []
    blind_reported = False
    for k in range(n_ticks):
        t_s = sim.time_s
        if injector is not None and injector.schedule:
            injector.due(t_s)
        act = sim.actuator_status()
        est = sim.estimate() if onboard is None else onboard.step(sim, k, act)
        degraded = None if onboard is None else onboard.onboard.take_degraded()
        if degraded is not None:
            logic.on_estimator_degraded(*degraded)
        # a new estimate object every tick (never stale, so never a blind descent: this loop has
        # no IMU stream to fly one on) and no battery model (the SITL's, foldquad_sitl/battery.py)
        logic.observe(est, act, None)
        logic.before_tick(t_s)
        cmd = ctrl.step(est, act)
        if not (np.all(np.isfinite(cmd.torque_nm)) and math.isfinite(cmd.thrust_n)):
            errors.append(f"t={t_s:.2f}s: non-finite command from the controller")
        if latency_us:
            at = est.time_us + latency_us
            pending.append((at, cmd))
        else:
            sim.apply(cmd)
        logic.after_tick(t_s)
        if logic.blind_descent and not blind_reported:
            # the estimate went non-finite (a new one comes every tick): the stale-sensor
            # failsafe wants the blind descent, which needs the IMU stream of a foldquad run
            errors.append(f"t={t_s:.2f}s: stale-sensor failsafe (non-finite estimate): no blind descent in process")
            blind_reported = True
        tel = ctrl.last
        tru = sim.truth()
        eul = quaternion_to_euler(*tru.quaternion_wxyz)
        eeul = quaternion_to_euler(*est.quaternion_wxyz)
        row = (t_s, *tru.position_ned_m, *tru.velocity_ned_m_s, *eul, *tru.angular_velocity_frd_rad_s,
               *est.position_ned_m, *eeul, *tel.reference_position_ned_m, *tel.reference_velocity_ned_m_s,
               *tel.reference_euler_rad, cmd.thrust_n, *cmd.torque_nm, *act.motor_thrust_n,
               *act.arm_angles_rad, tel.attitude_solve_us, tel.position_solve_us)
        for c, v in zip(_NUMERIC, row):
            cols[c][k] = v
        formation.append(tel.model)
        if not pending:
            sim.advance(steps)
        else:
            for _ in range(steps):
                while pending and pending[0][0] <= sim.time_us:
                    sim.apply(pending.pop(0)[1])
                sim.step()
        if wall_deadline is not None and k % 100 == 99 and time.perf_counter() > wall_deadline:
            raise RunTimeout(f"run stopped after {wall_timeout_s:g} s of wall time at t = {sim.time_s:.2f} s "
                             f"of {scenario.duration_s:g} s")
    segments = logic.finish(sim.time_s)
    return RunLog(cols, formation, segments, logic.waypoints_total, len(logic.reached),
                  *ctrl.law.solver_failures, errors, ctrl.controller, list(logic.failsafe_events),
                  estimator={"kind": "truth"} if onboard is None else onboard.report(),
                  fd_attitude_trips=ctrl.attitude_detector.trips, armed_at_s=driver.armed_at_s)


class SimulatedSensorsEstimator:
    """The SITL's sensor suite in process feeding the controller's :class:`OnboardEstimator`.

    Per tick: the suite's :class:`~foldquad_core.messages.SensorFrame` (IMU at the GC with the
    lever-arm terms, baro, mag, and the GPS fixes / motion-capture poses delivered this tick
    after their latencies), then the EKF with the measured motor thrusts — the same
    :class:`~firmware_model.estimation.onboard.OnboardEstimator` the controller process builds.
    """

    def __init__(self, scenario: Scenario, airframe: Airframe, control_rate_hz: int, seed: int, aiding: str,
                 sensor_faults=None, report: Callable[[str], None] | None = None) -> None:
        from foldquad_core.hil import codec as hc
        from foldquad_core.hil.link_config import load_link_config
        from foldquad_sitl.sensor_suite import SensorSuite, load_sensor_suite_config
        from firmware_model.estimation.onboard import OnboardEstimator

        _, root = load_link_config()                   # configs/sitl.yaml: the SITL's sensors and home
        sitl = root.section("sitl")
        self.onboard = OnboardEstimator.build(
            airframe, aiding, scenario.start_position_ned_m, 1.0 / control_rate_hz,
            report=report or (lambda text: print(f"foldquad sim: {text}", file=sys.stderr, flush=True)),
            home=hc.home_from_section(sitl.section("home")))
        self.suite = SensorSuite(load_sensor_suite_config(sitl, control_rate_hz),
                                 hc.home_from_section(sitl.section("home")), control_rate_hz, seed,
                                 faults=sensor_faults)

    def step(self, sim: Simulator, k: int, act):
        return self.onboard.step(self.suite.frame(sim, k), act.motor_thrust_n)

    def report(self) -> dict:
        return self.onboard.report()


# -- summary -------------------------------------------------------------------------
def _pcts(us: np.ndarray) -> dict:
    us = us[np.isfinite(us)]
    if us.size == 0:
        return {"p50_us": None, "p99_us": None, "max_us": None}
    return {"p50_us": round(float(np.percentile(us, 50)), 2), "p99_us": round(float(np.percentile(us, 99)), 2),
            "max_us": round(float(us.max()), 2)}


def _axes(e: np.ndarray, fn) -> dict:
    return {a: (round(float(fn(e[:, i])), 6) if e.shape[0] else None) for i, a in enumerate("xyz")}


def summarize(log: RunLog, scenario: Scenario, *, mode: str, model_mode: str, wall_time_s: float, seed: int,
              torque_limit_nm: float = 0.1, torque_rate_limit_nm: float = 0.03,
              controller: str | None = None) -> dict:
    """Build the ``summary.json`` contract (issue 3) from a run log."""
    d = log.data
    t = d["t_s"]
    sim_time = float(t[-1] + (t[1] - t[0])) if t.size > 1 else 0.0
    pos = np.stack([d["x_m"], d["y_m"], d["z_m"]], axis=1)
    ref = np.stack([d["ref_x_m"], d["ref_y_m"], d["ref_z_m"]], axis=1)
    err = pos - ref
    # statistics from settle_time_s after arming: a vehicle on the EKF arms once the filter has
    # converged (0.65 s on motion capture) and takes off only then
    settle_from_s = scenario.settle_time_s + log.armed_at_s
    settled = (t >= settle_from_s - 1e-9) & np.all(np.isfinite(err), axis=1)
    es = err[settled]
    torque = np.stack([d["torque_cmd_x_nm"], d["torque_cmd_y_nm"], d["torque_cmd_z_nm"]], axis=1)
    rate = np.diff(torque, axis=0) if torque.shape[0] > 1 else np.zeros((0, 3))
    viol = int(np.sum(np.any(np.abs(torque) > torque_limit_nm + 1e-9, axis=1))
               + np.sum(np.any(np.abs(rate) > torque_rate_limit_nm + 1e-9, axis=1)))
    motors = np.stack([d[f"motor_{i}_n"] for i in range(1, 5)], axis=1)
    formations = []
    for seg in log.formation_segments:
        # Mean thrust over the segment once the arms have settled (2 s after the change).
        t0, t1 = seg["t_start_s"], seg["t_end_s"]
        in_seg = (t >= t0) & (t < t1)
        steady = in_seg & (t >= t0 + 2.0)
        mask = steady if np.any(steady) else in_seg
        seg_err = err[in_seg & settled]
        formations.append({
            "name": seg["name"], "t_start_s": round(t0, 3), "t_end_s": round(t1, 3),
            "motor_thrust_mean_n": [round(float(v), 4) for v in motors[mask].mean(axis=0)] if np.any(mask) else None,
            "position_error_max_m": _axes(seg_err, lambda x: np.max(np.abs(x))),
        })
    rp_err = np.stack([d["roll_rad"] - d["ref_roll_rad"], d["pitch_rad"] - d["ref_pitch_rad"]], axis=1)[settled]
    return {
        "scenario": scenario.name,
        "controller": log.controller if controller is None else controller,
        "seed": seed,
        "mode": mode,
        "model_mode": model_mode,
        "sim_time_s": round(sim_time, 6),
        "wall_time_s": round(wall_time_s, 3),
        "real_time_factor": round(sim_time / wall_time_s, 2) if wall_time_s > 0 else None,
        "settled_after_s": round(settle_from_s, 6),
        "armed_at_s": round(log.armed_at_s, 6),
        "position_error_max_m": _axes(es, lambda x: np.max(np.abs(x))),
        "position_error_rms_m": _axes(es, lambda x: np.sqrt(np.mean(x * x))),
        "attitude_tracking_rms_deg": {"roll": round(float(np.degrees(np.sqrt(np.mean(rp_err[:, 0] ** 2)))), 4)
                                      if rp_err.size else None,
                                      "pitch": round(float(np.degrees(np.sqrt(np.mean(rp_err[:, 1] ** 2)))), 4)
                                      if rp_err.size else None},
        "formations": formations,
        # a run that died before its first tick has no torque figures (None, not NaN: valid JSON)
        "torque_cmd_max_abs_nm": ([round(float(v), 6) for v in np.max(np.abs(torque), axis=0)]
                                  if torque.shape[0] else [None, None, None]),
        "torque_cmd_rate_max_abs_nm": [round(float(v), 6) for v in
                                       (np.max(np.abs(rate), axis=0) if rate.size else np.zeros(3))],
        "constraint_violations": viol,
        "torque_limit_nm": torque_limit_nm,
        "solver": {
            "attitude": _pcts(d["att_solve_us"]) | {"failures": int(log.attitude_failures)},
            "position": _pcts(d["pos_solve_us"]) | {"failures": int(log.position_failures)},
        },
        "mission": {"items_total": log.waypoints_total, "items_reached": log.waypoints_reached},
        "fd_attitude_trips": int(log.fd_attitude_trips),
        "estimator": estimator_summary(d, settled, log.estimator),
        "errors": list(log.errors),
    }


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def estimator_summary(d: dict, settled: np.ndarray, est: dict | None) -> dict:
    """``summary.json``'s ``estimator`` section: what the controller flew on against the truth.

    Position errors per axis (estimate − truth of the GC) and the attitude error per Euler angle,
    after the settling time; for ``ekf`` also its sensors' rejections and its cost per tick.
    """
    est = est or {"kind": "truth"}
    pe = np.stack([d["est_x_m"] - d["x_m"], d["est_y_m"] - d["y_m"], d["est_z_m"] - d["z_m"]], axis=1)
    ae = np.degrees(_wrap(np.stack([d["est_roll_rad"] - d["roll_rad"], d["est_pitch_rad"] - d["pitch_rad"],
                                    d["est_yaw_rad"] - d["yaw_rad"]], axis=1)))
    ok = settled & np.all(np.isfinite(pe), axis=1) & np.all(np.isfinite(ae), axis=1)   # blind / unanswered ticks out
    pe, ae = pe[ok], ae[ok]
    out = {
        "kind": est["kind"],
        "aiding": est.get("aiding"),
        "position_error_rms_m": [round(float(np.sqrt(np.mean(pe[:, i] ** 2))), 6) if pe.size else None
                                 for i in range(3)],
        "position_error_max_m": [round(float(np.max(np.abs(pe[:, i]))), 6) if pe.size else None for i in range(3)],
        "attitude_error_rms_deg": {a: (round(float(np.sqrt(np.mean(ae[:, i] ** 2))), 4) if ae.size else None)
                                   for i, a in enumerate(("roll", "pitch", "yaw"))},
        "innovation_rejections": dict(est.get("innovation_rejections", {})),
        "update_p50_us": None,
        "update_p99_us": None,
    }
    if "update_p99_us" in est:                      # the EKF's (OnboardEstimator.report), in both loops
        out["update_p50_us"], out["update_p99_us"] = est.get("update_p50_us"), est["update_p99_us"]
    if est["kind"] == "ekf":
        out["trusted"] = dict(est.get("trusted", {}))
        out["events"] = list(est.get("events", []))
        for key in ("origin", "gps_checks"):       # GPS aiding: where and when the EKF set its origin
            if key in est:
                out[key] = est[key]
    return out


def check_acceptance(summary: dict, scenario: Scenario, weight_ratio: float = 1.0) -> list[str]:
    """The scenario's acceptance bounds that the run violates (empty = pass).

    ``weight_ratio`` is the flown (true) airframe's mass over the nominal one's (a campaign's
    ``mass_error``: 1 + e). The expected mean motor thrusts of ``motor_thrust_mean_n`` are the
    paper's figures for the nominal vehicle; the motors of a vehicle 10 % heavier must carry
    10 % more in every formation whatever flies it, so they scale with it (the tolerance does
    not). The position and torque bounds do not depend on it.
    """
    if not (math.isfinite(weight_ratio) and weight_ratio > 0.0):
        raise ValueError(f"weight_ratio must be a positive number, got {weight_ratio!r}")
    acc = scenario.acceptance
    out = []
    if acc.position_error_max_m:
        for a, bound in acc.position_error_max_m.items():
            v = summary["position_error_max_m"][a]
            if v is None or v >= bound:
                out.append(f"position error max {a} = {v} m (bound < {bound} m)")
    if acc.torque_max_abs_nm:
        for i, bound in enumerate(acc.torque_max_abs_nm):
            v = summary["torque_cmd_max_abs_nm"][i]
            if v > bound:
                out.append(f"|torque {'xyz'[i]}| max = {v} N·m (bound {bound} N·m)")
    for seg in summary["formations"]:
        want = acc.motor_thrust_mean_n.get(seg["name"])
        if want is not None and seg["motor_thrust_mean_n"] is not None:
            for i, (v, w) in enumerate(zip(seg["motor_thrust_mean_n"], want)):
                w = round(w * weight_ratio, 4)
                if abs(v - w) > acc.motor_thrust_tolerance_n:
                    out.append(f"formation {seg['name']} motor {i + 1} mean thrust {v} N "
                               f"(expected {w} ± {acc.motor_thrust_tolerance_n} N)")
    if acc.all_waypoints_reached and summary["mission"]["items_reached"] < summary["mission"]["items_total"]:
        out.append(f"waypoints reached {summary['mission']['items_reached']}/{summary['mission']['items_total']}")
    if summary["constraint_violations"] > acc.max_constraint_violations:
        out.append(f"constraint violations {summary['constraint_violations']}")
    if summary["errors"]:
        out.append(f"{len(summary['errors'])} run errors (first: {summary['errors'][0]})")
    return out


def write_run(out_dir: Path, log: RunLog, summary: dict) -> None:
    """Write ``summary.json`` and ``timeseries.csv`` into ``out_dir``, each atomically
    (a reader never sees half a file, even if this process is killed while writing)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "summary.json", summary)
    d = log.data
    with atomic_open(out_dir / "timeseries.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        n = d["t_s"].size
        num_before = [d[c] for c in COLUMNS[:40]]
        num_after = [d[c] for c in COLUMNS[41:]]
        for k in range(n):
            w.writerow([f"{a[k]:.7g}" for a in num_before] + [log.formation[k]]
                       + [f"{a[k]:.7g}" for a in num_after])


def timed_run(scenario: Scenario, airframe: Airframe, tuning: ControllerTuning, seed: int | None = None,
              estimator: str | None = None, aiding: str | None = None, log: Callable[[str], None] | None = None):
    """Run and summarise; returns (log, summary) (``log``: the event lines, as :func:`run_closed_loop`)."""
    s = scenario.seed if seed is None else seed
    t0 = time.perf_counter()
    run = run_closed_loop(scenario, airframe, tuning, seed=s, apply_faults=True, estimator=estimator, aiding=aiding,
                          log=log)
    wall = time.perf_counter() - t0
    summary = summarize(run, scenario, mode="in-process", model_mode=tuning.attitude.model_mode,
                        wall_time_s=wall, seed=s,
                        torque_limit_nm=float(max(tuning.attitude.torque_limit_nm)),
                        torque_rate_limit_nm=float(max(tuning.attitude.torque_rate_limit_nm)))
    return run, summary
