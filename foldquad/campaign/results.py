"""Rows of ``results.parquet``: the run's parameters, its summary metrics, its timing.

One row per run. Column groups:

* identity: ``run_index`` (place in the campaign), ``run_id`` (hash of runner + parameters),
  ``runner``, ``status`` (``ok`` = the flight ran to the end, whatever its acceptance;
  ``error`` = it could not be flown: an exception, a crash, a time-out) and ``error``;
* parameters: every factor of :data:`foldquad.campaign.spec.FACTORS` with its effective value
  (the scenario's where the campaign does not set it);
* metrics (from ``summary.json`` of the run, :func:`foldquad.sim.closed_loop.summarize`):
  position error max / RMS per axis after settling, roll/pitch tracking RMS, torque and
  torque-rate peaks per axis, constraint violations, solver failures, waypoints, acceptance
  (``accepted``, ``acceptance_failures``), ``bound_ratio`` (largest measured / bound over
  the scenario's position and torque bounds: < 1 keeps them all) and per formation
  segment ``seg{i}_*`` (formation, start, max error per axis, mean motor thrusts);
* timing (``timing_*``): wall time, real-time factor, solve times, worker. These depend on
  the machine and its load; every other column depends only on the run's parameters and
  seed (:func:`identity_columns`), so the same campaign gives the same table on one
  worker, on many, and on a cluster.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from foldquad_core.scenario import Scenario
from foldquad.campaign.spec import FACTORS

RESULTS_FILE = "results.parquet"
TIMING_PREFIX = "timing_"
HEAD_COLUMNS = ("run_index", "run_id", "runner", "status", "error")
AXES = "xyz"


def metrics_from_summary(summary: dict, scenario: Scenario, acceptance_failures: list[str]) -> dict[str, Any]:
    """Flatten a run's summary into the metric (and timing) columns."""
    row: dict[str, Any] = {"sim_time_s": summary["sim_time_s"]}
    for a in AXES:
        row[f"pos_err_max_{a}_m"] = summary["position_error_max_m"][a]
    for a in AXES:
        row[f"pos_err_rms_{a}_m"] = summary["position_error_rms_m"][a]
    att = summary.get("attitude_tracking_rms_deg", {})
    row["att_rms_roll_deg"] = att.get("roll")
    row["att_rms_pitch_deg"] = att.get("pitch")
    for i, a in enumerate(AXES):
        row[f"torque_max_{a}_nm"] = summary["torque_cmd_max_abs_nm"][i]
    for i, a in enumerate(AXES):
        row[f"torque_rate_max_{a}_nm"] = summary["torque_cmd_rate_max_abs_nm"][i]
    row["constraint_violations"] = int(summary["constraint_violations"])
    row["attitude_solver_failures"] = int(summary["solver"]["attitude"]["failures"])
    row["position_solver_failures"] = int(summary["solver"]["position"]["failures"])
    row["waypoints_reached"] = int(summary["mission"]["items_reached"])
    row["waypoints_total"] = int(summary["mission"]["items_total"])
    row["run_errors"] = len(summary.get("errors", []))
    est = summary.get("estimator") or {}
    for i, a in enumerate(AXES):
        row[f"est_err_rms_{a}_m"] = (est.get("position_error_rms_m") or [None] * 3)[i]
    for a in ("roll", "pitch", "yaw"):
        row[f"est_att_rms_{a}_deg"] = (est.get("attitude_error_rms_deg") or {}).get(a)
    row["est_rejections"] = sum((est.get("innovation_rejections") or {}).values())
    row["accepted"] = not acceptance_failures
    row["acceptance_failures"] = "; ".join(acceptance_failures)
    row["bound_ratio"] = bound_ratio(summary, scenario)
    for i, seg in enumerate(summary["formations"]):
        row[f"seg{i}_formation"] = seg["name"]
        row[f"seg{i}_t_start_s"] = seg["t_start_s"]
        for a in AXES:
            row[f"seg{i}_err_max_{a}_m"] = seg["position_error_max_m"][a]
        thrusts = seg["motor_thrust_mean_n"] or [None] * 4
        for j, v in enumerate(thrusts, start=1):
            row[f"seg{i}_motor_{j}_n"] = v
    row["timing_wall_s"] = summary.get("wall_time_s")
    row["timing_real_time_factor"] = summary.get("real_time_factor")
    att_s = summary["solver"]["attitude"]
    row["timing_att_solve_p50_us"] = att_s.get("p50_us")
    row["timing_att_solve_p99_us"] = att_s.get("p99_us")
    # the EKF's cost per tick: a timing (machine-dependent), not a result
    row["timing_est_update_p99_us"] = est.get("update_p99_us")
    return row


def bound_ratio(summary: dict, scenario: Scenario) -> float | None:
    """Largest measured / bound over the scenario's position-error and torque bounds (None: none)."""
    acc = scenario.acceptance
    ratios = []
    if acc.position_error_max_m:
        for a, b in acc.position_error_max_m.items():
            v = summary["position_error_max_m"][a]
            ratios.append(float("inf") if v is None else v / b)
    if acc.torque_max_abs_nm:
        for i, b in enumerate(acc.torque_max_abs_nm):
            if b > 0:
                ratios.append(summary["torque_cmd_max_abs_nm"][i] / b)
    return round(max(ratios), 6) if ratios else None


def identity_columns(columns: list[str]) -> list[str]:
    """The columns that depend only on the runs' parameters and seeds (everything but timing)."""
    return [c for c in columns if not c.startswith(TIMING_PREFIX)]


def column_order(rows: list[dict]) -> list[str]:
    """Head, parameters, then metric columns in first-seen order, timing last."""
    seen: dict[str, None] = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    head = [c for c in HEAD_COLUMNS if c in seen]
    params = [c for c in FACTORS if c in seen]
    rest = [c for c in seen if c not in head and c not in params]
    segs = sorted((c for c in rest if c.startswith("seg") and not c.startswith(TIMING_PREFIX)),
                  key=lambda c: (int(c[3:c.index("_")]), rest.index(c)))
    metrics = [c for c in rest if not c.startswith(TIMING_PREFIX) and c not in segs]
    timing = [c for c in rest if c.startswith(TIMING_PREFIX)]
    return head + params + metrics + segs + timing


def to_table(rows: list[dict]) -> pa.Table:
    """Rows (sorted by run_index) as a pyarrow table; missing cells are nulls."""
    rows = sorted(rows, key=lambda r: r["run_index"])
    cols = column_order(rows)
    return pa.table({c: pa.array([r.get(c) for r in rows]) for c in cols}) if rows else pa.table({})


def write_results(out_dir: Path, rows: list[dict], metadata: dict[str, str] | None = None) -> Path:
    """Write ``out_dir/results.parquet`` atomically (a reader never sees half a file)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table = to_table(rows)
    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                               **{k.encode(): v.encode() for k, v in metadata.items()}})
    path = out_dir / RESULTS_FILE
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def read_rows(path: Path) -> list[dict]:
    """The rows of a results file (nulls as None)."""
    return pq.read_table(path).to_pylist()


__all__ = ["metrics_from_summary", "bound_ratio", "identity_columns", "to_table", "write_results",
           "read_rows", "RESULTS_FILE", "TIMING_PREFIX"]
