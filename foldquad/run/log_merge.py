"""Merge the two processes' per-tick logs by tick into ``timeseries.csv`` and build ``summary.json``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from foldquad_core.hil.link_config import LinkConfig
from foldquad.run.ground_station import clip_formation_segments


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
        "hil_latency": sitl_sum.get("hil_latency"),
    }
    summary["gcs_impairment"] = fc_sum.get("gcs_impairment")
    summary["link"] = {"sitl_counters": c, "sitl_stream": sitl_sum["link"], "fc_counters": fc_sum["counters"],
                       "lockstep_start_tick": sitl_sum["lockstep_start_tick"]}
    # the ground-station link (runs without --scenario): per-sender counts, signing rejections,
    # and the exceptions its catch-all counted per message type (0 in a clean run)
    gcs_link = fc_sum.get("gcs_link")
    if gcs_link is not None:
        summary["gcs_link"] = gcs_link
    summary["handler_errors"] = dict(fc_sum.get("handler_errors", {}))
    summary["processes"] = {"sitl": {"peak_rss_mb": sitl_sum.get("peak_rss_mb"),
                                     "profile_s": sitl_sum["profile_s"]},
                            "fc": {"peak_rss_mb": fc_sum.get("peak_rss_mb"), "profile_s": fc_sum["profile_s"]}}
    return summary
