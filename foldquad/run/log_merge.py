"""Merge the two processes' per-tick logs by tick into ``timeseries.csv`` and build ``summary.json``.

Works on whatever the run folder holds, so a run whose process died still gets its
result: the logs are streamed while the processes fly (``sitl_log.arrows``,
``fc_log.arrows``: every complete batch is read, :mod:`foldquad_core.flight_log`), the
process summaries are checkpoints rewritten every 5 s of wall time (``"final": false``) or
the final ones; a missing piece is named in ``summary["merge_notes"]`` and the statistics
are those of what was flown.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from foldquad_core.flight_log import FlightLog, FlightLogError, read_flight_log
from foldquad_core.hil.link_config import LinkConfig
from foldquad.run.ground_station import clip_formation_segments

#: Files of the two processes in a run folder (their writers: foldquad_sitl/sitl_process.py,
#: firmware_model/fc_process.py; names repeated here because foldquad.run imports neither).
SITL_LOG_FILE = "sitl_log.arrows"
FC_LOG_FILE = "fc_log.arrows"
SITL_SUMMARY_FILE = "sitl_summary.json"
FC_SUMMARY_FILE = "fc_summary.json"

_SITL_COUNTERS = ("replies", "stale_replies", "future_replies", "clamped_channels", "rejected_channels",
                  "clamped_messages", "rejected_messages", "compute_reports", "missing_compute_reports",
                  "silence_warnings", "freewheel_ticks", "deadline_misses", "late_replies", "missing_replies",
                  "not_lockstep_flagged")


def _read_log(path: Path, notes: list[str]) -> FlightLog | None:
    try:
        log = read_flight_log(path)
    except FlightLogError as exc:
        notes.append(str(exc))
        return None
    if log.truncated:
        notes.append(f"{path.name}: {log.problem}")
    return log


def _read_summary(path: Path, notes: list[str]) -> dict:
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        notes.append(f"{path.name}: missing")
        return {}
    except (OSError, ValueError) as exc:
        notes.append(f"{path.name}: unreadable ({exc})")
        return {}
    if not d.get("final", True):
        notes.append(f"{path.name}: the last checkpoint (the process did not finish)")
    return d


def segments_from_labels(t_s: np.ndarray, labels: list[str], t_end_s: float) -> list[dict]:
    """Formation segments from a per-tick model column (when the controller's summary is missing)."""
    out: list[dict] = []
    for t, name in zip(t_s, labels):
        if not out or out[-1]["name"] != name:
            if out:
                out[-1]["t_end_s"] = float(t)
            out.append({"name": name, "t_start_s": float(t), "t_end_s": t_end_s})
    return out


def merge_run(out: Path, scenario, seed: int, link: LinkConfig, *, realtime: bool,
              slowdown: float | None, model_mode: str | None,
              evaluation_window_s: tuple[float, float | None] | None = None,
              controller: str | None = None) -> dict:
    """Merge ``sitl_log.arrows`` and ``fc_log.arrows`` by tick; write timeseries.csv; return the summary.

    ``evaluation_window_s`` = (start, end or None), simulation s: the statistics use the
    samples from ``start`` (instead of the scenario's ``settle_time_s``) up to ``end``
    (ground-station runs: from settling after the mission start until the final landing);
    timeseries.csv keeps every sample. Missing or partial inputs are listed in
    ``summary["merge_notes"]``.
    """
    from foldquad.sim.closed_loop import _NUMERIC, RunLog, summarize, write_run
    from firmware_model.control.flight_controller import ControllerTuning

    notes: list[str] = []
    sitl = _read_log(out / SITL_LOG_FILE, notes)
    fc = _read_log(out / FC_LOG_FILE, notes)
    sitl_sum = _read_summary(out / SITL_SUMMARY_FILE, notes)
    fc_sum = _read_summary(out / FC_SUMMARY_FILE, notes)
    sc = sitl.columns if sitl is not None else {}
    n = sitl.rows if sitl is not None else 0
    physics_rate_hz = int((sitl.metadata if sitl is not None else {}).get(
        "physics_rate_hz", sitl_sum.get("physics_rate_hz", 1000)))
    fc_n = fc.rows if fc is not None else 0
    # map every controller row to its tick (realtime: some ticks have none)
    fc_row = np.full(n, -1, dtype=np.int64)
    if fc_n:
        k = (fc.columns["t_us"].astype(np.int64) // link.tick_us)
        good = (k >= 0) & (k < n)
        fc_row[k[good]] = np.nonzero(good)[0]
    have = fc_row >= 0

    def fc_col(name: str) -> np.ndarray:
        v = np.full(n, np.nan)
        v[have] = fc.columns[name][fc_row[have]]
        return v

    steps = physics_rate_hz // link.hil_rate_hz
    # the same float expression as Simulator.time_s, so time masks match `foldquad sim`
    cols = {"t_s": (np.arange(n) * steps) * (1.0 / physics_rate_hz)}
    for c in ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
              "p_rad_s", "q_rad_s", "r_rad_s", "est_x_m", "est_y_m", "est_z_m", "est_roll_rad",
              "est_pitch_rad", "est_yaw_rad", "motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n",
              "arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad"):
        cols[c] = sc[c].copy() if n else np.zeros(0)
    if (fc_sum.get("estimator") or {}).get("kind") == "ekf" and fc_n and "est_x_m" in fc.columns:
        # the controller flew on its own EKF: its estimate, not the SITL's ODOMETRY, is the estimate
        for c in ("est_x_m", "est_y_m", "est_z_m", "est_roll_rad", "est_pitch_rad", "est_yaw_rad"):
            cols[c] = fc_col(c)
    for c in ("ref_x_m", "ref_y_m", "ref_z_m", "ref_vx_m_s", "ref_vy_m_s", "ref_vz_m_s", "ref_roll_rad",
              "ref_pitch_rad", "ref_yaw_rad", "att_solve_us", "pos_solve_us"):
        cols[c] = fc_col(c)
    # commands: the controller's output where it answered that tick, else what the SITL applied
    for c, s in (("thrust_cmd_n", "applied_thrust_n"), ("torque_cmd_x_nm", "applied_torque_x_nm"),
                 ("torque_cmd_y_nm", "applied_torque_y_nm"), ("torque_cmd_z_nm", "applied_torque_z_nm")):
        v = fc_col(c)
        v[~have] = sc[s][~have] if n else v[~have]
        cols[c] = v
    assert set(cols) == set(_NUMERIC)
    fc_models = fc.columns["model"] if fc_n else np.zeros(0, dtype=object)
    formation, last = [], (str(fc_models[0]) if fc_n and fc_models[0] else "-")
    for k in range(n):
        if have[k]:
            last = str(fc_models[fc_row[k]])
        formation.append(last)
    c = {name: 0 for name in _SITL_COUNTERS} | sitl_sum.get("counters", {})
    errors = list(fc_sum.get("errors", []))
    if c["rejected_channels"]:
        errors.append(f"the SITL rejected {c['rejected_channels']} non-finite actuator channels")
    t = cols["t_s"]
    # the same expression as summarize()'s sim_time_s
    t_end = float(t[-1] + (t[1] - t[0])) if n > 1 else float(n * steps / physics_rate_hz)
    segments = fc_sum.get("formation_segments")
    if segments is None:
        segments = segments_from_labels(cols["t_s"][have], [formation[k] for k in np.flatnonzero(have)], t_end)
    waypoints_total = fc_sum.get("waypoints_total", 0 if scenario.mission is not None else len(scenario.waypoints))
    log = RunLog(cols, formation, segments, waypoints_total, fc_sum.get("waypoints_reached", 0),
                 fc_sum.get("attitude_failures", 0), fc_sum.get("position_failures", 0), errors,
                 estimator=fc_sum.get("estimator"), armed_at_s=float(fc_sum.get("armed_at_s", 0.0)))
    tuning = ControllerTuning.load(model_mode=model_mode, controller=controller)
    stats_log, stats_scenario = log, scenario
    if evaluation_window_s is not None:
        from dataclasses import replace
        start_s, end_s = evaluation_window_s
        k_end = n if end_s is None else int(np.searchsorted(cols["t_s"], end_s, side="left"))
        stats_log = RunLog({c: v[:k_end] for c, v in cols.items()}, formation[:k_end],
                           clip_formation_segments(segments, end_s), log.waypoints_total, log.waypoints_reached,
                           log.attitude_failures, log.position_failures, errors, estimator=log.estimator,
                           armed_at_s=0.0)   # the window's start is absolute simulation time
        stats_scenario = replace(scenario, settle_time_s=float(start_s))
    wall = float(sitl_sum.get("wall_time_s", 0.0))
    summary = summarize(stats_log, stats_scenario, mode="realtime" if realtime else "lockstep",
                        model_mode=fc_sum.get("model_mode", model_mode or tuning.attitude.model_mode),
                        wall_time_s=wall, seed=seed,
                        torque_limit_nm=float(max(tuning.attitude.torque_limit_nm)),
                        torque_rate_limit_nm=float(max(tuning.attitude.torque_rate_limit_nm)),
                        controller=fc_sum.get("controller", tuning.controller.name))
    if evaluation_window_s is not None:
        summary["evaluated_until_s"] = None if evaluation_window_s[1] is None else round(evaluation_window_s[1], 3)
    # the run's length is the whole log's, not the evaluated part's
    summary["sim_time_s"] = round(t_end, 6)
    summary["real_time_factor"] = round(t_end / wall, 2) if wall > 0 else None
    write_run(out, log, summary)
    cu = fc.columns["compute_us"] if fc_n else np.zeros(0)
    factor = 1.0 if slowdown is None else float(slowdown)
    late = (c["late_replies"] + c["missing_replies"]) if realtime else c["stale_replies"]
    summary["timing"] = {
        "compute_p50_us": fc_sum.get("compute_p50_us"), "compute_p99_us": fc_sum.get("compute_p99_us"),
        "compute_max_us": fc_sum.get("compute_max_us"),
        "deadline_misses": int(np.sum(cu * factor > link.tick_us)),
        "tick_jitter_p50_us": sitl_sum.get("tick_jitter_p50_us"),
        "tick_jitter_p99_us": sitl_sum.get("tick_jitter_p99_us"),
        "late_actuator_msgs": int(late),
        "slowdown": slowdown,
        "hil_latency": sitl_sum.get("hil_latency"),
    }
    summary["gcs_impairment"] = fc_sum.get("gcs_impairment")
    summary["link"] = {"sitl_counters": c, "sitl_stream": sitl_sum.get("link"),
                       "fc_counters": fc_sum.get("counters"),
                       "lockstep_start_tick": sitl_sum.get("lockstep_start_tick"),
                       "lockstep_pipelined": sitl_sum.get("lockstep_pipelined")}
    # the ground-station link (runs without --scenario): per-sender counts, signing rejections,
    # and the exceptions its catch-all counted per message type (0 in a clean run)
    gcs_link = fc_sum.get("gcs_link")
    if gcs_link is not None:
        summary["gcs_link"] = gcs_link
    summary["handler_errors"] = dict(fc_sum.get("handler_errors", {}))
    summary["processes"] = {"sitl": {"peak_rss_mb": sitl_sum.get("peak_rss_mb"),
                                     "profile_s": sitl_sum.get("profile_s"), "gc": sitl_sum.get("gc"),
                                     "end": sitl_sum.get("end")},
                            "fc": {"peak_rss_mb": fc_sum.get("peak_rss_mb"), "profile_s": fc_sum.get("profile_s"),
                                   "gc": fc_sum.get("gc"), "end": fc_sum.get("end")}}
    summary["merge_notes"] = notes
    return summary
