"""``foldquad run``: the SITL and the controller as two OS processes over the HIL link.

Flow of a run: find a free instance, start ``foldquad-sitl`` and ``foldquad-fc`` under a
:class:`~foldquad.run.supervisor.Supervisor`, wait for both to finish, then merge the
SITL's per-tick log (truth, estimate, actuators) with the controller's (references,
commands, solve and compute times) by tick into ``timeseries.csv`` and build
``summary.json`` with :func:`foldquad.sim.closed_loop.summarize` plus ``mode`` and ``timing``.

Ground-station step. A scenario with a ``mission:`` file (e.g. ``configs/scenarios/
hover_mission.yaml``) is flown *through the ground-station interface*: the controller is
started without ``--scenario`` (so it serves MAVLink on PX4's UDP ports), and while both
processes run, :func:`ground_station_step` (a thread of this process, on
:mod:`foldquad.gcs`) connects to the vehicle's API port (14540 + instance), uploads the
mission, arms, switches to AUTO.MISSION and follows MISSION_ITEM_REACHED until the last
item is reached and the vehicle has landed or holds. The SITL still runs the scenario's
``duration_s`` (plant, noise, start position), so the duration must leave room for the
ground station's own latency (at ``--speed max`` a wall-clock second is ~25 s of
simulation). The statistics of ``summary.json`` are taken from ``settle_time_s`` after
the mission start (AUTO.MISSION accepted) until the final landing begins (the item before
a closing NAV_LAND / RTL is reached), both as vehicle (= simulation) times seen in the
telemetry; the formation segments (``summary["formations"]``, also printed) end there
too (:func:`clip_formation_segments`); ``summary["ground_station"]`` records the flight as
the ground station saw it.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from foldquad_core.config import CONFIGS_DIR, ConfigError
from foldquad_core.hil.exit_codes import EXIT_PEER_LOST, EXIT_USAGE
from foldquad_core.hil.link_config import SITL_CONFIG_FILE, LinkConfig, load_link_config

# ======================================================================================
# The ground-station step
# ======================================================================================
#: MAV_CMD values that close a mission with a descent (its statistics end where they begin).
_LANDING_COMMANDS = (20, 21)  # NAV_RETURN_TO_LAUNCH, NAV_LAND
#: Wall-clock wait for the controller's first heartbeat (it builds its QPs first), s.
GCS_HEARTBEAT_TIMEOUT_S = 60.0


def resolve_mission_file(scenario) -> Path:
    """The scenario's ``mission:`` path: absolute, else under ``configs/``, else beside the scenario.

    Raises
    ------
    ConfigError
        Naming the scenario file and ``mission`` when no such file exists.
    """
    p = Path(scenario.mission)
    candidates = [p] if p.is_absolute() else [CONFIGS_DIR / p, Path(scenario.file).parent / p]
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(scenario.file, "mission", scenario.mission,
                      "mission file not found (looked in " + ", ".join(str(c) for c in candidates) + ")")


@dataclass
class GroundStationOutcome:
    """What :func:`ground_station_step` did and saw (``summary["ground_station"]``).

    Vehicle times are simulation times (the vehicle stamps its telemetry with them); each
    is the newest stamp seen *before* the event's message arrived, so a lower bound.
    """

    ok: bool = False
    message: str = "not started"
    mission_file: str = ""
    items_total: int = 0
    items_reached: list[int] = field(default_factory=list)
    landed: bool = False
    holding: bool = False
    mission_start_vehicle_time_s: float | None = None
    landing_start_vehicle_time_s: float | None = None
    reached_vehicle_time_s: dict[int, float] = field(default_factory=dict)
    final_position_ned_m: list[float] | None = None
    wall_time_s: float = 0.0

    def as_dict(self) -> dict:
        return {"ok": self.ok, "message": self.message, "mission_file": self.mission_file,
                "items_total": self.items_total, "items_reached": self.items_reached,
                "landed": self.landed, "holding": self.holding,
                "mission_start_vehicle_time_s": self.mission_start_vehicle_time_s,
                "landing_start_vehicle_time_s": self.landing_start_vehicle_time_s,
                "reached_vehicle_time_s": {str(k): round(v, 3) for k, v in self.reached_vehicle_time_s.items()},
                "final_position_ned_m": self.final_position_ned_m, "wall_time_s": round(self.wall_time_s, 3)}


def ground_station_step(url: str, mission_path: Path, outcome: GroundStationOutcome, *, timeout_s: float,
                        log_path: Path, stop: threading.Event) -> None:
    """Fly ``mission_path`` through the vehicle's ground-station link; fills ``outcome``.

    Runs in a thread of ``foldquad run`` (it starts no process). Its lines go to
    ``log_path`` (``gcs.log`` in the run folder). ``stop`` ends the wait early (the
    processes have finished).
    """
    from foldquad.gcs import GcsError, VehicleLink, fly_mission
    from foldquad.gcs.mission_files import read_mission_file

    t0 = time.monotonic()
    with open(log_path, "w", encoding="utf-8") as logf:
        def log(line: str) -> None:
            logf.write(f"{time.monotonic() - t0:8.3f} {line}\n")
            logf.flush()

        outcome.mission_file = str(mission_path)
        try:
            items = list(read_mission_file(mission_path).items)
            outcome.items_total = len(items)
            with VehicleLink(url, log=log) as link:
                log(f"waiting for the vehicle on {url}")
                link.wait_heartbeat(GCS_HEARTBEAT_TIMEOUT_S)
                # finer vehicle-time stamps of events: ATTITUDE carries time_boot_ms
                link.set_message_interval(30, 50.0)  # ATTITUDE
                flight = fly_mission(link, items, timeout_s=timeout_s, log=log, stop=stop.is_set)
                tel = link.telemetry
                outcome.items_reached = list(flight.reached)
                outcome.landed, outcome.holding = flight.landed, flight.holding
                outcome.mission_start_vehicle_time_s = link.mission_start_vehicle_time_s
                outcome.reached_vehicle_time_s = dict(tel.reached_vehicle_time_s)
                if len(items) >= 2 and items[-1].command in _LANDING_COMMANDS:
                    outcome.landing_start_vehicle_time_s = tel.reached_vehicle_time_s.get(len(items) - 2)
                if flight.final_position_ned_m is not None:
                    outcome.final_position_ned_m = [round(v, 4) for v in flight.final_position_ned_m]
                outcome.ok = flight.last_item_reached and (flight.landed or flight.holding)
                if outcome.ok:
                    outcome.message = (f"mission complete: {len(flight.reached)}/{len(items)} items reached, "
                                       f"{'landed' if flight.landed else 'holding'}")
                else:
                    outcome.message = (f"mission not complete: items reached {list(flight.reached)} of "
                                       f"0..{len(items) - 1}" + (", link lost (the simulation ended? raise "
                                                                   "duration_s)" if flight.link_lost else ""))
        except (GcsError, ConfigError) as exc:
            outcome.message = f"ground station: {exc}"
            log(outcome.message)
        except Exception as exc:  # the thread must always report, never die silently
            outcome.message = f"ground station: unexpected {type(exc).__name__}: {exc}"
            log(outcome.message)
        outcome.wall_time_s = time.monotonic() - t0
        log(outcome.message)


def clip_formation_segments(segments: list[dict], end_s: float | None) -> list[dict]:
    """The formation segments of a run cut at the end of its evaluation window.

    A ground-station run's statistics stop where the final landing begins, but the
    controller records its segments to the end of the simulation; ``summary.json`` and the
    printout must show the segments of the window the numbers come from.

    Parameters
    ----------
    segments : list of dict
        ``{"name", "t_start_s", "t_end_s"}``, simulation s, in time order.
    end_s : float or None
        End of the window, simulation s (None: the run's end, segments unchanged).

    Returns
    -------
    list of dict
        New dicts: segments that start before ``end_s``, each ending at
        ``min(t_end_s, end_s)``.
    """
    if end_s is None:
        return [dict(seg) for seg in segments]
    return [dict(seg, t_end_s=min(float(seg["t_end_s"]), float(end_s)))
            for seg in segments if float(seg["t_start_s"]) < end_s]


def _api_url(instance: int) -> str:
    """``udpin:`` URL of the port the vehicle sends API traffic to (configs/gcs.yaml ``links.api``)."""
    from firmware_model.mavlink.gcs_link import load_gcs_link_config
    cfg = load_gcs_link_config()
    api = next((lk for lk in cfg.links if lk.name == "api"), cfg.links[-1])
    host, port = api.remote(instance)
    return f"udpin:{host}:{port}"


# ======================================================================================
# Running both processes
# ======================================================================================
@dataclass
class MavlinkRunResult:
    """Outcome of :func:`run_mavlink`.

    Attributes
    ----------
    ok : bool
        Both processes finished normally and the logs were merged.
    message : str
        One line: what happened (names the failing process and why).
    out_dir : Path
    summary : dict or None
        The ``summary.json`` contents (None when the run failed).
    failed : str or None
        ``"fc"`` or ``"sitl"`` when one of them failed.
    details : str
        The failing child's report with the tail of its log.
    """

    ok: bool
    message: str
    out_dir: Path
    summary: dict | None = None
    failed: str | None = None
    details: str = ""
    ground_station: GroundStationOutcome | None = None


ROLE = {"sitl": "the simulator (foldquad-sitl)", "fc": "the controller (foldquad-fc)"}


def child_argv(name: str, args: list[str]) -> list[str]:
    """Command line of a child: the module with this interpreter (works without the scripts)."""
    module = "foldquad_sitl.sitl_process" if name == "sitl" else "firmware_model.fc_process"
    return [sys.executable, "-m", module, *args]


def run_mavlink(scenario_name: str | Path = "hover", out_dir: str | Path | None = None, *,
                seed: int | None = None, realtime: bool = False, slowdown: float | None = None,
                latency_ms: float | None = None, duration_s: float | None = None, speed: str = "max",
                config: str | Path = SITL_CONFIG_FILE, model_mode: str | None = None,
                timeout_s: float | None = None, on_started=None) -> MavlinkRunResult:
    """Fly a scenario through two processes over the HIL link and write the run folder.

    Parameters
    ----------
    scenario_name : str or path
    out_dir : path, optional
        Default ``runs/run-<scenario>``.
    seed : int, optional
        Default: the scenario's.
    realtime : bool
        Real-time mode instead of lockstep.
    slowdown, latency_ms : float, optional
        Hardware-like actuator delay in lockstep (exclusive).
    duration_s : float, optional
        Override the scenario duration (tests).
    speed : str
        Lockstep speed factor (``max`` for batch runs).
    timeout_s : float, optional
        Wall-time limit for the whole run (default: generous, from the duration).
    on_started : callable, optional
        Called with ``{name: pid}`` once both are running (tests use it to kill one).

    Raises
    ------
    ConfigError
        Bad scenario or config (before anything is started).
    """
    from foldquad_core.airframe import load_airframe
    from foldquad.run.supervisor import Supervisor, find_free_instance
    from foldquad_core.scenario import load_scenario

    link, _ = load_link_config(config)
    airframe = load_airframe()
    scenario = load_scenario(scenario_name, airframe.formation_names)
    if duration_s is not None:
        from dataclasses import replace
        scenario = replace(scenario, duration_s=float(duration_s))
    seed = scenario.seed if seed is None else int(seed)
    mission_path = None
    if scenario.mission is not None:
        from foldquad.gcs.mission_files import read_mission_file
        mission_path = resolve_mission_file(scenario)
        read_mission_file(mission_path)  # a bad file is a config error before anything starts
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"run-{scenario.name}"
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("summary.json", "timeseries.csv", "sitl_log.npz", "fc_log.npz", "sitl_summary.json",
                  "fc_summary.json", "gcs.log"):
        (out / stale).unlink(missing_ok=True)
    instance = find_free_instance(link.bind_address)
    common = ["--config", str(config), "--instance", str(instance),
              "--out", str(out), "--duration-s", repr(scenario.duration_s)]
    sitl_args = [*common, "--scenario", str(scenario.file), "--seed", str(seed)]
    # with a mission the controller runs without --scenario: it is flown from the ground station
    fc_args = list(common) if mission_path is not None else [*common, "--scenario", str(scenario.file)]
    if realtime:
        sitl_args.append("--realtime")
        fc_args.append("--realtime")
    else:
        sitl_args += ["--speed", str(speed)]
    if slowdown is not None:
        sitl_args += ["--slowdown", repr(float(slowdown))]
        fc_args.append("--report-compute")
    if latency_ms is not None:
        sitl_args += ["--latency-ms", repr(float(latency_ms))]
    if model_mode is not None:
        fc_args += ["--mode", model_mode]
    if timeout_s is None:
        timeout_s = 120.0 + (2.0 if realtime else 10.0) * scenario.duration_s
    t0 = time.perf_counter()
    gcs_outcome: GroundStationOutcome | None = None
    gcs_thread: threading.Thread | None = None
    gcs_stop = threading.Event()
    try:
        with Supervisor(out, log_tail_lines=8) as sup:
            pids = {"sitl": sup.start("sitl", child_argv("sitl", sitl_args)),
                    "fc": sup.start("fc", child_argv("fc", fc_args))}
            (out / "processes.json").write_text(json.dumps({"instance": instance, "pids": pids}) + "\n")
            if mission_path is not None:
                gcs_outcome = GroundStationOutcome()
                gcs_thread = threading.Thread(
                    target=ground_station_step, name="ground-station", daemon=True,
                    args=(_api_url(instance), mission_path, gcs_outcome),
                    kwargs={"timeout_s": timeout_s, "log_path": out / "gcs.log", "stop": gcs_stop})
                gcs_thread.start()
            if on_started is not None:
                on_started(pids)
            outcome = sup.run(timeout_s=timeout_s, linger_s=5.0, grace_s=1.0)
    except BaseException:
        # Ctrl-C / SIGTERM: both processes are already stopped by the supervisor; the
        # ground-station thread (a daemon) gets a short grace, not its full wait.
        gcs_stop.set()
        if gcs_thread is not None:
            gcs_thread.join(0.5)
        raise
    gcs_stop.set()
    if gcs_thread is not None:
        gcs_thread.join(10.0)
    total_wall = time.perf_counter() - t0
    if not outcome.ok:
        # The process that died first is the culprit; its peer then exits with
        # EXIT_PEER_LOST (link closed) and may be reaped first, so skip those.
        bad = [e for e in outcome.exits if not e.ok and not e.stopped_by_supervisor]
        primary = [e for e in bad if e.returncode != EXIT_PEER_LOST] or bad
        culprit = primary[0] if primary else outcome.failed
        if culprit is None:
            return MavlinkRunResult(False, outcome.message, out)
        msg = f"{ROLE.get(culprit.name, culprit.name)}: {culprit.reason}"
        return MavlinkRunResult(False, msg, out, failed=culprit.name, details=culprit.describe(),
                                ground_station=gcs_outcome)
    window = None
    if gcs_outcome is not None and gcs_outcome.mission_start_vehicle_time_s is not None:
        window = (gcs_outcome.mission_start_vehicle_time_s + scenario.settle_time_s,
                  gcs_outcome.landing_start_vehicle_time_s)
    summary = merge_run(out, scenario, seed, link, realtime=realtime, slowdown=slowdown,
                        model_mode=model_mode, evaluation_window_s=window)
    summary["total_wall_time_s"] = round(total_wall, 3)
    if gcs_outcome is not None:
        summary["ground_station"] = gcs_outcome.as_dict()
        if not gcs_outcome.ok:
            summary["errors"].append(gcs_outcome.message)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if gcs_outcome is not None and not gcs_outcome.ok:
        return MavlinkRunResult(False, gcs_outcome.message, out, summary, failed="gcs",
                                details=f"see {out / 'gcs.log'}", ground_station=gcs_outcome)
    return MavlinkRunResult(True, "both processes finished normally", out, summary,
                            ground_station=gcs_outcome)


def merge_run(out: Path, scenario, seed: int, link: LinkConfig, *, realtime: bool,
              slowdown: float | None, model_mode: str | None,
              evaluation_window_s: tuple[float, float | None] | None = None) -> dict:
    """Merge ``sitl_log.npz`` and ``fc_log.npz`` by tick; write timeseries.csv; return the summary.

    ``evaluation_window_s`` = (start, end or None), simulation s: the statistics use the
    samples from ``start`` (instead of the scenario's ``settle_time_s``) up to ``end``
    (ground-station runs: from settling after the mission start until the final landing);
    timeseries.csv keeps every sample.
    """
    from foldquad.sim.closed_loop import _NUMERIC, RunLog, summarize, write_run
    from firmware_model.control.flight_controller import ControllerTuning

    sitl_npz = np.load(out / "sitl_log.npz")
    fc_npz = np.load(out / "fc_log.npz")
    sitl_sum = json.loads((out / "sitl_summary.json").read_text())
    fc_sum = json.loads((out / "fc_summary.json").read_text())
    s_cols = {c: i for i, c in enumerate(sitl_npz["columns"].tolist())}
    f_cols = {c: i for i, c in enumerate(fc_npz["columns"].tolist())}
    sd, fd = sitl_npz["data"], fc_npz["data"]
    models = fc_npz["models"].tolist()
    n = sd.shape[0]
    t_us = sd[:, s_cols["t_us"]].astype(np.int64)
    # map every controller row to its tick (realtime: some ticks have none)
    fc_row = np.full(n, -1, dtype=np.int64)
    if fd.size:
        k = (fd[:, f_cols["t_us"]].astype(np.int64) // link.tick_us)
        good = (k >= 0) & (k < n)
        fc_row[k[good]] = np.nonzero(good)[0]
    have = fc_row >= 0

    def fc_col(name: str) -> np.ndarray:
        v = np.full(n, np.nan)
        v[have] = fd[fc_row[have], f_cols[name]]
        return v

    steps = sitl_sum["physics_rate_hz"] // link.hil_rate_hz
    # the same float expression as Simulator.time_s, so time masks match `foldquad sim`
    cols = {"t_s": (np.arange(n) * steps) * (1.0 / sitl_sum["physics_rate_hz"])}
    for c in ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
              "p_rad_s", "q_rad_s", "r_rad_s", "est_x_m", "est_y_m", "est_z_m", "est_roll_rad",
              "est_pitch_rad", "est_yaw_rad", "motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n",
              "arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad"):
        cols[c] = sd[:, s_cols[c]].copy()
    for c in ("ref_x_m", "ref_y_m", "ref_z_m", "ref_vx_m_s", "ref_vy_m_s", "ref_vz_m_s", "ref_roll_rad",
              "ref_pitch_rad", "ref_yaw_rad", "att_solve_us", "pos_solve_us"):
        cols[c] = fc_col(c)
    # commands: the controller's output where it answered that tick, else what the SITL applied
    for c, s in (("thrust_cmd_n", "applied_thrust_n"), ("torque_cmd_x_nm", "applied_torque_x_nm"),
                 ("torque_cmd_y_nm", "applied_torque_y_nm"), ("torque_cmd_z_nm", "applied_torque_z_nm")):
        v = fc_col(c)
        v[~have] = sd[~have, s_cols[s]]
        cols[c] = v
    assert set(cols) == set(_NUMERIC)
    formation, last = [], models[0] if models and models[0] else "-"
    mi = fc_col("model_index")
    for k in range(n):
        if have[k]:
            last = models[int(mi[k])]
        formation.append(last)
    c = sitl_sum["counters"]
    errors = list(fc_sum["errors"])
    if c["rejected_channels"]:
        errors.append(f"the SITL rejected {c['rejected_channels']} non-finite actuator channels")
    log = RunLog(cols, formation, fc_sum["formation_segments"], fc_sum["waypoints_total"],
                 fc_sum["waypoints_reached"], fc_sum["attitude_failures"], fc_sum["position_failures"],
                 errors)
    tuning = ControllerTuning.load(model_mode=model_mode)
    stats_log, stats_scenario = log, scenario
    if evaluation_window_s is not None:
        from dataclasses import replace
        start_s, end_s = evaluation_window_s
        k_end = n if end_s is None else int(np.searchsorted(cols["t_s"], end_s, side="left"))
        stats_log = RunLog({c: v[:k_end] for c, v in cols.items()}, formation[:k_end],
                           clip_formation_segments(fc_sum["formation_segments"], end_s),
                           fc_sum["waypoints_total"], fc_sum["waypoints_reached"],
                           fc_sum["attitude_failures"], fc_sum["position_failures"], errors)
        stats_scenario = replace(scenario, settle_time_s=float(start_s))
    summary = summarize(stats_log, stats_scenario, mode="realtime" if realtime else "lockstep",
                        model_mode=fc_sum["model_mode"], wall_time_s=sitl_sum["wall_time_s"], seed=seed,
                        torque_limit_nm=float(max(tuning.attitude.torque_limit_nm)),
                        torque_rate_limit_nm=float(max(tuning.attitude.torque_rate_limit_nm)))
    if evaluation_window_s is not None:
        summary["evaluated_until_s"] = None if evaluation_window_s[1] is None else round(evaluation_window_s[1], 3)
        # the run's length is the whole log's, not the evaluated part's
        t = cols["t_s"]
        sim_time = float(t[-1] + (t[1] - t[0])) if t.size > 1 else 0.0
        summary["sim_time_s"] = round(sim_time, 6)
        wall = sitl_sum["wall_time_s"]
        summary["real_time_factor"] = round(sim_time / wall, 2) if wall > 0 else None
    write_run(out, log, summary)
    cu = fd[:, f_cols["compute_us"]] if fd.size else np.zeros(0)
    factor = 1.0 if slowdown is None else float(slowdown)
    late = (c["late_replies"] + c["missing_replies"]) if realtime else c["stale_replies"]
    summary["timing"] = {
        "compute_p50_us": fc_sum["compute_p50_us"], "compute_p99_us": fc_sum["compute_p99_us"],
        "compute_max_us": fc_sum["compute_max_us"],
        "deadline_misses": int(np.sum(cu * factor > link.tick_us)),
        "tick_jitter_p50_us": sitl_sum["tick_jitter_p50_us"],
        "tick_jitter_p99_us": sitl_sum["tick_jitter_p99_us"],
        "late_actuator_msgs": int(late),
        "slowdown": slowdown,
    }
    summary["link"] = {"sitl_counters": c, "sitl_stream": sitl_sum["link"], "fc_counters": fc_sum["counters"],
                       "lockstep_start_tick": sitl_sum["lockstep_start_tick"]}
    summary["processes"] = {"sitl": {"peak_rss_mb": sitl_sum.get("peak_rss_mb"),
                                     "profile_s": sitl_sum["profile_s"]},
                            "fc": {"peak_rss_mb": fc_sum.get("peak_rss_mb"), "profile_s": fc_sum["profile_s"]}}
    return summary


def run_command(args: argparse.Namespace) -> int:
    """``foldquad run``: returns the exit code (1 = a process failed or acceptance failed)."""
    from foldquad.sim.closed_loop import check_acceptance
    from foldquad_core.scenario import load_scenario
    from foldquad_core.airframe import load_airframe
    from foldquad.sim.cli import print_summary

    if args.slowdown is not None and args.latency_ms is not None:
        print("foldquad run: --slowdown and --latency-ms are exclusive", file=sys.stderr)
        return EXIT_USAGE
    if args.realtime and (args.slowdown is not None or args.latency_ms is not None):
        print("foldquad run: --slowdown/--latency-ms apply to lockstep only", file=sys.stderr)
        return EXIT_USAGE
    res = run_mavlink(args.scenario, args.out, seed=args.seed, realtime=args.realtime, slowdown=args.slowdown,
                      latency_ms=args.latency_ms, duration_s=args.duration_s, speed=args.speed,
                      model_mode=args.mode)
    if not res.ok:
        print(f"foldquad run: FAILED: {res.message}", file=sys.stderr)
        if res.details:
            print(res.details, file=sys.stderr)
        print(f"foldquad run: logs in {res.out_dir}/ (sitl.log, fc.log"
              + (", gcs.log)" if res.ground_station is not None else ")"), file=sys.stderr)
        return 1
    s = res.summary
    print_summary(s, None)
    if res.ground_station is not None:
        g = res.ground_station
        print(f"  ground station: {g.message} ({g.mission_file}); statistics from t = "
              f"{s['settled_after_s']} s to {s.get('evaluated_until_s') or 'the end'} (simulation time)")
    t = s["timing"]
    print(f"  timing ({s['mode']}): controller compute p50 {t['compute_p50_us']} p99 {t['compute_p99_us']} "
          f"max {t['compute_max_us']} us, deadline misses {t['deadline_misses']}, tick jitter p99 "
          f"{t['tick_jitter_p99_us']} us, late/missing actuator messages {t['late_actuator_msgs']}")
    figures = ""
    if not args.no_plot:
        from foldquad.plots import plot_run
        try:
            plot_run(Path(res.out_dir))
            figures = ", figures"
        except ValueError as exc:   # the flight's results are written; say why there are no figures
            print(f"foldquad run: no figures: {exc}", file=sys.stderr)
    print(f"results in {res.out_dir}/ (summary.json, timeseries.csv, sitl.log, fc.log{figures})")
    airframe = load_airframe()
    scenario = load_scenario(args.scenario, airframe.formation_names)
    fails = check_acceptance(s, scenario)
    if fails:
        print("acceptance FAILED: " + "; ".join(fails), file=sys.stderr)
        return 1
    print("acceptance: PASS")
    return 0


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``foldquad run`` (registered by foldquad/cli.py)."""
    p.add_argument("--scenario", default="hover_mission", help="scenario name in configs/scenarios or a YAML path")
    p.add_argument("--out", help="output folder (default runs/run-<scenario>)")
    p.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument("--slowdown", type=float, help="actuator delay = controller compute time x F (lockstep)")
    p.add_argument("--latency-ms", type=float, help="fixed actuator delay, ms (lockstep)")
    p.add_argument("--speed", default="max", help="lockstep speed factor: 1, N or max (default max)")
    p.add_argument("--duration-s", type=float, help="override the scenario duration")
    p.add_argument("--mode", choices=("switching", "lpv"), help="attitude-MPC model mode (default: tuning)")
    p.add_argument("--no-plot", action="store_true", help="skip the figures (foldquad plot DIR draws them later)")
