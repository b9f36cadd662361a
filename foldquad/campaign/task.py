"""One campaign run as a Dask task: fly it, return its results row; never raise.

:func:`run_task` is what the workers execute (they import it from the installed project).
Whatever goes wrong in a run — an exception in the controller, a run over its wall-time
limit, a process of the mavlink runner that dies — becomes a row with ``status = "error"``
and the reason in ``error``; the campaign goes on. (A worker that dies outright, e.g. a
segfault, is turned into an error row by the executor.)
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

#: Longest error text kept in a row (the first line of a traceback is what matters).
ERROR_CHARS = 500


def _param_columns(params: dict) -> dict[str, Any]:
    from foldquad.campaign.spec import faults_text
    return {k: faults_text(v) if k == "faults" else
            (",".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) if isinstance(v, (tuple, list)) else v)
            for k, v in params.items()}


def run_task(task: dict, runner: str, timeout_s: float, keep_dir: str | None = None) -> dict:
    """Fly one run (see :meth:`foldquad.campaign.spec.RunSpec.as_task`) and return its row.

    Parameters
    ----------
    runner : str
        ``sim`` (in process) or ``mavlink`` (foldquad-sitl + foldquad-fc on a free instance).
    timeout_s : float
        Wall-time limit of the run; past it the run is an error row ("timed out").
    keep_dir : str, optional
        Folder of this run's files (summary.json, timeseries.csv; the mavlink runner's logs).
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    row: dict[str, Any] = {"run_index": task["index"], "run_id": task["run_id"], "runner": runner,
                           "status": "error", "error": None}
    row.update(_param_columns(task["params"]))
    try:
        from foldquad.campaign.build import build_run
        built = build_run(task, runner)
        row.update(built.effective)
        if runner == "sim":
            metrics = _fly_sim(built, timeout_s, keep_dir)
        else:
            metrics = _fly_mavlink(built, timeout_s, keep_dir)
        row.update(metrics)
        row["status"] = "ok"
    except Exception as exc:   # a failed run is a row, never the end of the campaign
        from foldquad.sim.closed_loop import RunTimeout
        if isinstance(exc, RunTimeout):
            row["error"] = f"timed out: {exc}"
        else:
            tb = traceback.extract_tb(exc.__traceback__)
            where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
            row["error"] = f"{type(exc).__name__}: {exc}{where}"[:ERROR_CHARS]
    row["timing_task_s"] = round(time.perf_counter() - t0, 4)
    row["timing_task_cpu_s"] = round(time.process_time() - c0, 4)   # this process's CPU (not the mavlink children)
    row["timing_worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def _weight_ratio(built) -> float:
    """The flown airframe's mass over the nominal one's (1 + the run's mass_error)."""
    return built.true_airframe.mass_kg / built.nominal_airframe.mass_kg


def _fly_sim(built, timeout_s: float, keep_dir: str | None) -> dict:
    from foldquad.campaign.results import metrics_from_summary
    from foldquad.sim.closed_loop import check_acceptance, run_closed_loop, summarize, write_run

    from firmware_model.control.flight_controller import with_bus_delay

    # the controller is told the emulated latency, as foldquad run tells foldquad-fc
    # (--bus-latency-ms; MPC_DELAY_MS): the two runners fly the same controller
    tuning = with_bus_delay(built.tuning, built.controller_latency_ms)
    t0 = time.perf_counter()
    log = run_closed_loop(built.scenario, built.true_airframe, tuning, seed=built.seed,
                          nominal_airframe=built.nominal_airframe,
                          controller_latency_ms=built.controller_latency_ms or None,
                          wall_timeout_s=timeout_s, apply_faults=True)
    wall = time.perf_counter() - t0
    att = built.tuning.attitude
    summary = summarize(log, built.scenario, mode="in-process", model_mode=att.model_mode, wall_time_s=wall,
                        seed=built.seed, torque_limit_nm=float(max(att.torque_limit_nm)),
                        torque_rate_limit_nm=float(max(att.torque_rate_limit_nm)),
                        controller=built.tuning.controller.name)
    summary["campaign_parameters"] = built.effective
    if keep_dir is not None:
        write_run(Path(keep_dir), log, summary)
    return metrics_from_summary(summary, built.scenario, check_acceptance(summary, built.scenario, _weight_ratio(built)))


def _fly_mavlink(built, timeout_s: float, keep_dir: str | None) -> dict:
    import yaml

    from foldquad.campaign.results import metrics_from_summary
    from foldquad.run.orchestrator import run_mavlink
    from foldquad.sim.closed_loop import check_acceptance

    tmp = None
    if keep_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="foldquad-campaign-")
        keep_dir = tmp.name
    try:
        out = Path(keep_dir)
        out.mkdir(parents=True, exist_ok=True)
        scen_file = out / "scenario.yaml"
        scen_file.write_text(yaml.safe_dump(built.scenario_data, sort_keys=False))
        res = run_mavlink(scen_file, out, seed=built.seed, slowdown=built.controller_slowdown,
                          latency_ms=built.controller_latency_ms or None, model_mode=built.tuning.attitude.model_mode,
                          controller=built.tuning.controller.name, timeout_s=timeout_s)
        if not res.ok or res.summary is None:
            raise RuntimeError(f"mavlink run failed: {res.message}")
        summary = res.summary
        summary["campaign_parameters"] = built.effective
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        row = metrics_from_summary(summary, built.scenario, check_acceptance(summary, built.scenario, _weight_ratio(built)))
        timing = summary.get("timing", {})
        row["timing_compute_p99_us"] = timing.get("compute_p99_us")
        row["timing_deadline_misses"] = timing.get("deadline_misses")
        return row
    finally:
        if tmp is not None:
            tmp.cleanup()


__all__ = ["run_task"]
