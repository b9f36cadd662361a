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
item is reached and the vehicle has landed or holds. Once the mission is complete and
the vehicle has landed and disarmed, the run ends (the SITL is sent SIGTERM, ends its
tick, flushes its log and says goodbye to the controller), so no simulated time is spent
idle on the ground; the scenario's ``duration_s`` is only a cap, reported in
``summary["end"]`` when it cut the run short (it must leave room for the ground station's
own latency: at ``--speed max`` a wall-clock second is ~25 s of simulation). The statistics of ``summary.json`` are taken from ``settle_time_s`` after
the mission start (AUTO.MISSION accepted) until the final landing begins (the item before
a closing NAV_LAND / RTL is reached), both as vehicle (= simulation) times seen in the
telemetry; the formation segments (``summary["formations"]``, also printed) end there
too (:func:`clip_formation_segments`); ``summary["ground_station"]`` records the flight as
the ground station saw it.

A run always leaves a result: when a process dies (or ``foldquad run`` is interrupted),
what both processes streamed to disk is still merged into ``timeseries.csv`` and
``summary.json`` gets ``"complete": false``, the ``reason`` and the statistics of what was
flown (``sim_time_s`` up to the crash, less at most one wall second of unflushed log).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from foldquad_core.atomic_file import write_json_atomic

from foldquad_core.config import ConfigError
from foldquad_core.hil.exit_codes import EXIT_PEER_LOST
from foldquad_core.hil.link_config import SITL_CONFIG_FILE, load_link_config
from foldquad_core.targets import TARGETS_FILE, HilTiming, resolve_hil_timing
from foldquad.run.ground_station import GroundStationOutcome, api_url, ground_station_step, resolve_mission_file
from foldquad.run.log_merge import merge_run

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
        The ``summary.json`` contents (``"complete": false`` when a process failed; None
        only if even the partial merge failed).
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


def write_run_passphrase(out: Path) -> Path:
    """A fresh random passphrase (256 bits, URL-safe text) in ``out/signing.passphrase`` (mode 0600)."""
    import os
    import secrets
    path = out / "signing.passphrase"
    for stale in (path, path.with_name(path.name + ".signing-state.json")):
        stale.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_urlsafe(32) + "\n")
    return path


def timing_arguments(timing: HilTiming, targets_file: str | Path = TARGETS_FILE) -> list[str]:
    """``foldquad-sitl`` options that reproduce ``timing`` exactly (the target plus every resolved value)."""
    out: list[str] = []
    if timing.target is not None:
        out += ["--target", timing.target, "--targets-file", str(targets_file)]
    if timing.slowdown is not None:
        out += ["--slowdown", repr(float(timing.slowdown)), "--compute-jitter-ms", repr(timing.compute_jitter_ms)]
    a, s = timing.actuator_latency, timing.sensor_latency
    if a.active:
        out += ["--latency-ms", repr(a.mean_ms), "--actuator-jitter-ms", repr(a.jitter_ms)]
    if s.active:
        out += ["--sensor-latency-ms", repr(s.mean_ms), "--sensor-jitter-ms", repr(s.jitter_ms)]
    return out


def run_mavlink(scenario_name: str | Path = "hover", out_dir: str | Path | None = None, *,
                seed: int | None = None, realtime: bool = False, slowdown: float | None = None,
                latency_ms: float | None = None, timing: HilTiming | None = None,
                targets_file: str | Path = TARGETS_FILE, duration_s: float | None = None, speed: str = "max",
                config: str | Path = SITL_CONFIG_FILE, model_mode: str | None = None,
                controller: str | None = None, gcs_impairment: str | None = None,
                timeout_s: float | None = None, on_started=None, signing: bool = True,
                child_command=None, estimator: str | None = None, aiding: str | None = None) -> MavlinkRunResult:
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
        Hardware-like actuator delay in lockstep (compute time × slowdown + latency).
    timing : HilTiming, optional
        The whole timing emulation (target, latencies, jitters); its slowdown and actuator
        latency replace ``slowdown`` / ``latency_ms``.
    targets_file : path
        Where ``timing.target`` is defined (passed to both processes).
    duration_s : float, optional
        Override the scenario duration (tests).
    speed : str
        Lockstep speed factor (``max`` for batch runs).
    gcs_impairment : str, optional
        ``--gcs-impairment`` spec for the controller's ground-station links (mission
        scenarios only), seeded with the run's seed; its counters land in
        ``summary["gcs_impairment"]``.
    timeout_s : float, optional
        Wall-time limit for the whole run (default: generous, from the duration).
    on_started : callable, optional
        Called with ``{name: pid}`` once both are running (tests use it to kill one).
    signing : bool
        With a mission: sign the ground-station links with a fresh random key (written to
        ``signing.passphrase`` in the run folder, mode 0600, so MAVProxy can join the run with
        ``signing key <that line>``). False: unsigned, as before.
    child_command : callable, optional
        ``(name, args) -> argv`` of each child instead of :func:`child_argv` (``foldquad bench
        tick`` starts both under its probe).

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
    for stale in RUN_FILES:
        (out / stale).unlink(missing_ok=True)
    instance = find_free_instance(link.bind_address)
    common = ["--config", str(config), "--instance", str(instance),
              "--log-dir", str(out), "--duration-s", repr(scenario.duration_s)]
    sitl_args = [*common, "--scenario", str(scenario.file), "--seed", str(seed)]
    # with a mission the controller runs without --scenario: it is flown from the ground station
    fc_args = list(common) if mission_path is not None else [*common, "--scenario", str(scenario.file)]
    passphrase_file = None
    if mission_path is not None and signing:
        passphrase_file = write_run_passphrase(out)
        fc_args += ["--signing-passphrase-file", str(passphrase_file)]
    if realtime:
        sitl_args.append("--realtime")
        fc_args.append("--realtime")
    else:
        sitl_args += ["--speed", str(speed)]
    if timing is None:
        timing = resolve_hil_timing(slowdown=slowdown, actuator_latency_ms=latency_ms)
    slowdown = timing.slowdown
    sitl_args += timing_arguments(timing, targets_file)
    if timing.target is not None:
        fc_args += ["--target", timing.target, "--targets-file", str(targets_file)]
    # the bus latencies the SITL will apply are known to the board (its delay compensation)
    fc_args += ["--bus-latency-ms", repr(timing.sensor_latency.mean_ms + timing.actuator_latency.mean_ms)]
    if slowdown is not None:
        fc_args.append("--report-compute")
    if model_mode is not None:
        fc_args += ["--mode", model_mode]
    if controller is not None:
        fc_args += ["--controller", controller]
    # the estimator the controller flies on (a mission run's controller never reads the scenario file)
    fc_args += ["--estimator", estimator or scenario.estimator, "--aiding", aiding or scenario.aiding]
    if gcs_impairment is not None:
        if mission_path is None:
            raise ConfigError(str(scenario.file), "mission", None,
                              "--gcs-impairment needs a scenario flown through the ground station "
                              "(hover_mission, square_mission): this one has no mission, so no link to impair")
        fc_args += ["--gcs-impairment", gcs_impairment, "--seed", str(seed)]
    if timeout_s is None:
        timeout_s = 120.0 + (2.0 if realtime else 10.0) * scenario.duration_s
    t0 = time.perf_counter()
    gcs_outcome: GroundStationOutcome | None = None
    gcs_thread: threading.Thread | None = None
    gcs_stop = threading.Event()
    mission_done = threading.Event()
    ended_by_mission = False
    outcome = None
    try:
        with Supervisor(out, log_tail_lines=8) as sup:
            command = child_command or child_argv
            pids = {"sitl": sup.start("sitl", command("sitl", sitl_args)),
                    "fc": sup.start("fc", command("fc", fc_args))}
            write_json_atomic(out / "processes.json", {"instance": instance, "pids": pids})
            if mission_path is not None:
                gcs_outcome = GroundStationOutcome()
                gcs_thread = threading.Thread(
                    target=ground_station_step, name="ground-station", daemon=True,
                    args=(api_url(instance), mission_path, gcs_outcome),
                    kwargs={"timeout_s": timeout_s, "log_path": out / "gcs.log", "stop": gcs_stop,
                            "signing_passphrase_file": passphrase_file,
                            "mission_done": mission_done})
                gcs_thread.start()
            if on_started is not None:
                on_started(pids)

            def end_when_mission_done() -> None:
                # the mission is over and the vehicle disarmed: end the simulation (the SITL
                # ends its tick, flushes and says goodbye; the controller follows)
                nonlocal ended_by_mission
                if mission_done.is_set() and not ended_by_mission:
                    ended_by_mission = sup.signal("sitl", signal.SIGTERM)

            outcome = sup.run(timeout_s=timeout_s, linger_s=5.0, grace_s=1.0,
                              poll=end_when_mission_done if mission_path is not None else None)
    except BaseException as exc:
        # Ctrl-C / SIGTERM: both processes are already stopped by the supervisor (they
        # flushed their logs); the ground-station thread (a daemon) gets a short grace,
        # not its full wait; the partial result is written, then the interruption goes on.
        gcs_stop.set()
        if gcs_thread is not None:
            gcs_thread.join(0.5)
        _write_partial(out, scenario, seed, link, realtime, slowdown, model_mode, gcs_outcome,
                       f"interrupted ({exc or type(exc).__name__})", time.perf_counter() - t0, controller)
        raise
    gcs_stop.set()
    if gcs_thread is not None:
        # a failed run ends within 2 s (a process died: the ground station may be inside a
        # command's retries, 4 x 1 s, that do not look at the stop): the daemon thread gets the
        # same short grace as on Ctrl-C; a finished run waits for it to write its outcome
        gcs_thread.join(10.0 if outcome.ok else 0.5)
    total_wall = time.perf_counter() - t0
    if not outcome.ok:
        # The process that died first is the culprit; its peer then exits with
        # EXIT_PEER_LOST (link closed) and may be reaped first, so skip those.
        bad = [e for e in outcome.exits if not e.ok and not e.stopped_by_supervisor]
        primary = [e for e in bad if e.returncode != EXIT_PEER_LOST] or bad
        culprit = primary[0] if primary else outcome.failed
        msg = outcome.message if culprit is None else f"{ROLE.get(culprit.name, culprit.name)}: {culprit.reason}"
        summary = _write_partial(out, scenario, seed, link, realtime, slowdown, model_mode, gcs_outcome, msg,
                                 total_wall, controller)
        if culprit is None:
            return MavlinkRunResult(False, msg, out, summary, ground_station=gcs_outcome)
        return MavlinkRunResult(False, msg, out, summary, failed=culprit.name, details=culprit.describe(),
                                ground_station=gcs_outcome)
    summary = _merge(out, scenario, seed, link, realtime, slowdown, model_mode, gcs_outcome, controller)
    summary["total_wall_time_s"] = round(total_wall, 3)
    summary["complete"] = True
    summary["end"] = _end_info(scenario, summary, gcs_outcome, ended_by_mission)
    if gcs_outcome is not None and not gcs_outcome.ok:
        summary["errors"].append(gcs_outcome.message)
    write_json_atomic(out / "summary.json", summary)
    if gcs_outcome is not None and not gcs_outcome.ok:
        return MavlinkRunResult(False, gcs_outcome.message, out, summary, failed="gcs",
                                details=f"see {out / 'gcs.log'}", ground_station=gcs_outcome)
    return MavlinkRunResult(True, "both processes finished normally", out, summary,
                            ground_station=gcs_outcome)


#: Files a run writes into its folder (removed before a new run into the same folder).
RUN_FILES = ("summary.json", "timeseries.csv", "sitl_log.arrows", "fc_log.arrows", "sitl_summary.json",
             "fc_summary.json", "gcs.log", "gcs.tlog", "processes.json",
             "sitl_log.npz", "fc_log.npz")   # the last two: written by versions before streamed logs


def _merge(out: Path, scenario, seed, link, realtime, slowdown, model_mode,
           gcs_outcome: GroundStationOutcome | None, controller: str | None = None) -> dict:
    window = None
    if gcs_outcome is not None and gcs_outcome.mission_start_vehicle_time_s is not None:
        window = (gcs_outcome.mission_start_vehicle_time_s + scenario.settle_time_s,
                  gcs_outcome.landing_start_vehicle_time_s)
    summary = merge_run(out, scenario, seed, link, realtime=realtime, slowdown=slowdown,
                        model_mode=model_mode, evaluation_window_s=window, controller=controller)
    if gcs_outcome is not None:
        summary["ground_station"] = gcs_outcome.as_dict()
    return summary


def _write_partial(out: Path, scenario, seed, link, realtime, slowdown, model_mode,
                   gcs_outcome: GroundStationOutcome | None, reason: str, wall_s: float,
                   controller: str | None = None) -> dict | None:
    """Merge what is on disk after a failure; write ``summary.json`` with ``complete: false``."""
    try:
        summary = _merge(out, scenario, seed, link, realtime, slowdown, model_mode, gcs_outcome, controller)
    except Exception as exc:  # noqa: BLE001 - the failure report must not be lost to a merge error
        summary = {"scenario": scenario.name, "controller": controller, "seed": seed, "mode": "realtime" if realtime else "lockstep",
                   "sim_time_s": 0.0, "errors": [f"merge failed: {type(exc).__name__}: {exc}"]}
    summary["complete"] = False
    summary["reason"] = reason
    summary["total_wall_time_s"] = round(wall_s, 3)
    summary["end"] = {"reason": "failure", "message": reason, "duration_cap_s": scenario.duration_s,
                      "cut_short_by_cap": False}
    summary.setdefault("errors", []).append(reason)
    try:
        write_json_atomic(out / "summary.json", summary)
    except OSError:
        return summary
    return summary


def _end_info(scenario, summary: dict, gcs_outcome: GroundStationOutcome | None, ended_by_mission: bool) -> dict:
    """How a finished run ended (``summary["end"]``).

    Without a mission the scenario's duration *is* the run; with one the duration is a cap
    and ``cut_short_by_cap`` says it ended the flight before the mission was over (and the
    vehicle landed and disarmed).
    """
    cap = float(scenario.duration_s)
    if gcs_outcome is None:
        return {"reason": "duration", "message": f"the scenario's duration ({cap:g} s) flown",
                "duration_cap_s": None, "cut_short_by_cap": False}
    if ended_by_mission:
        return {"reason": "mission_complete",
                "message": f"mission complete, landed and disarmed at t = {summary['sim_time_s']:.2f} s "
                           f"(duration cap {cap:g} s)", "duration_cap_s": cap, "cut_short_by_cap": False}
    if gcs_outcome.ok and gcs_outcome.holding:
        return {"reason": "duration_cap",
                "message": f"the vehicle holds after the mission; the duration cap ({cap:g} s) ended the run",
                "duration_cap_s": cap, "cut_short_by_cap": False}
    return {"reason": "duration_cap",
            "message": f"the scenario's duration cap ({cap:g} s of simulation) ended the run before the "
                       f"mission was complete, landed and disarmed", "duration_cap_s": cap,
            "cut_short_by_cap": True}
