"""``foldquad bench stall``: a real-time hover whose controller stalls (SIGSTOP) for a while.

Both processes run ``--realtime`` with the ``hover`` scenario (take-off to 2 m). Once the
vehicle hovers, the controller process is stopped with SIGSTOP for ``stall_ms`` of wall
time and continued with SIGCONT — what a controller starved of CPU, or paused by a
garbage collection or a slow disk, looks like to the SITL. A stall longer than the SITL's
``esc_timeout_ms`` (100 ms) trips the ESC signal-loss failsafe: the motors spin down
until the next actuator message. The figures per stall, from the SITL's log (ground truth)
and both summaries:

* the stall measured in simulation time (the longest gap between two actuator replies);
* the ESC signal losses the SITL counted and for how long the motors were cut;
* the altitude dip: the largest drop of the true altitude below its value at the stall
  start, to the end of the run, and how long until the vehicle is back within 5 cm;
* the largest horizontal distance from the hover point (0, 0) after the stall;
* whether the controller was still armed at the end (no flight termination) and the
  failures its detector reported.

Each point is one run (about 20 s of wall time); the figures vary a little between runs
(the wall-clock stall meets the 10 ms ticks at a different phase).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

#: Default stalls, ms of wall time.
DEFAULT_STALLS_MS = (150.0, 300.0, 500.0)
#: Wall time after the controller connected at which the stall starts, s (the hover
#: scenario's climb to 2 m has settled within 1 cm after ~10 s of real time).
STALL_AT_S = 11.0
#: Simulated duration of each run, s (the 7 s after the stall are evaluated: the climb back
#: from a deep dip takes several seconds).
RUN_DURATION_S = 18.0
#: "Back at the hover altitude": within this of the altitude at the stall's start, m.
RECOVERED_WITHIN_M = 0.05


def start_module(module: str, args: list[str], log: Path) -> subprocess.Popen:
    """``python -m module args``, stdout and stderr to ``log`` (the benchmark's and the tests' processes)."""
    return subprocess.Popen([sys.executable, "-m", module, *args], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)


def wait_for_line(path: Path, text: str, timeout_s: float) -> float:
    """Wall time (monotonic) when ``text`` appeared in the file; RuntimeError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return time.monotonic()
        time.sleep(0.02)
    raise RuntimeError(f"{text!r} not in {path.name} within {timeout_s} s:\n"
                       f"{path.read_text() if path.exists() else ''}")


def stop_process(p: subprocess.Popen) -> None:
    """Kill ``p`` if it still runs (continued first, in case it was SIGSTOPped) and reap it."""
    if p.poll() is None:
        os.kill(p.pid, signal.SIGCONT)
        p.kill()
    p.wait(5)


@contextlib.contextmanager
def realtime_hover(instance: int, out_dir: Path, duration_s: float
                   ) -> Iterator[tuple[subprocess.Popen, subprocess.Popen, float]]:
    """foldquad-sitl and foldquad-fc in real time on the ``hover`` scenario (take-off to 2 m),
    logs ``out_dir/sitl.log`` / ``fc.log``, records in ``out_dir/sitl`` / ``fc``.

    Yields (sitl, fc, the monotonic time the controller connected); both processes are
    stopped on exit if they still run.
    """
    sitl_log, fc_log = out_dir / "sitl.log", out_dir / "fc.log"
    sitl = start_module("foldquad_sitl.sitl_process", ["--instance", str(instance), "--realtime", "--scenario",
                                                       "hover", "--duration-s", f"{duration_s:g}",
                                                       "--out", str(out_dir / "sitl")], sitl_log)
    fc = None
    try:
        wait_for_line(sitl_log, "waiting for the controller", 30.0)
        fc = start_module("firmware_model.fc_process", ["--instance", str(instance), "--realtime", "--scenario",
                                                        "hover", "--out", str(out_dir / "fc")], fc_log)
        yield sitl, fc, wait_for_line(sitl_log, "controller connected", 30.0)
    finally:
        stop_process(sitl)
        if fc is not None:
            stop_process(fc)


def altitude_dip(t_s: np.ndarray, z_m: np.ndarray, t_stall_s: float, window_s: float = 3.0
                 ) -> tuple[float, float]:
    """(largest altitude drop below the stall start's altitude in ``window_s`` after it, m;
    time from the stall start until the altitude is back within :data:`RECOVERED_WITHIN_M`
    and stays there to the window's end, s (NaN: not back)) — pure, NED ``z_m`` (down).

    ``t_stall_s`` is the simulation time of the last reply before the stall.
    """
    k0 = int(np.searchsorted(t_s, t_stall_s))
    z0 = float(z_m[min(k0, len(z_m) - 1)])
    win = (t_s >= t_stall_s) & (t_s <= t_stall_s + window_s)
    zs, ts = z_m[win], t_s[win]
    if zs.size == 0:
        return float("nan"), float("nan")
    dip = float(np.max(zs) - z0)
    off = np.abs(zs - z0) > RECOVERED_WITHIN_M
    if not off.any():
        return dip, 0.0
    last_off = int(np.flatnonzero(off)[-1])
    if last_off == zs.size - 1:
        return dip, float("nan")
    return dip, float(ts[last_off + 1] - t_stall_s)


def run_stall(stall_ms: float, out_dir: Path, *, repeat: int = 1, between_ms: float = 5.0,
              stall_at_s: float = STALL_AT_S, duration_s: float = RUN_DURATION_S, first_instance: int = 43) -> dict:
    """One real-time hover with a ``stall_ms`` SIGSTOP of the controller; returns the figures.

    ``repeat`` > 1: that many stalls, the controller continued for ``between_ms`` of wall
    time between two — a controller starved of CPU in bursts, as in the 10-minute soak. In
    5 ms it answers the backlog's newest tick when it is scheduled at once and the next HIL
    tick has not come yet; otherwise the two stalls make one gap (``reply_gap_ms`` shows it).
    """
    from foldquad.run.supervisor import find_free_instance
    from foldquad_core.flight_log import read_flight_log
    from foldquad_sitl.sitl_process import SITL_COLUMNS

    out_dir.mkdir(parents=True, exist_ok=True)
    with realtime_hover(find_free_instance(first=first_instance), out_dir, duration_s) as (sitl, fc, t_conn):
        time.sleep(max(0.0, t_conn + stall_at_s - time.monotonic()))
        stalled_wall_s = 0.0
        for i in range(repeat):
            if i:
                time.sleep(between_ms * 1e-3)
            os.kill(fc.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            time.sleep(stall_ms * 1e-3)
            os.kill(fc.pid, signal.SIGCONT)
            stalled_wall_s = max(stalled_wall_s, time.monotonic() - t0)
        sitl_code = sitl.wait(duration_s + 30.0)
        fc_code = fc.wait(15.0)
    sitl_summary = json.loads((out_dir / "sitl" / "sitl_summary.json").read_text())
    fc_summary = json.loads((out_dir / "fc" / "fc_summary.json").read_text())
    log = read_flight_log(out_dir / "sitl" / "sitl_log.arrows")
    col = {c: i for i, c in enumerate(SITL_COLUMNS)}
    d = np.column_stack([log.columns[c] for c in SITL_COLUMNS])
    t = d[:, col["t_us"]] * 1e-6
    got = d[:, col["reply_received"]] == 1.0
    t_replies = t[got]
    gaps = np.diff(t_replies)
    k_gap = int(np.argmax(gaps))
    t_stall = float(t_replies[k_gap])
    dip, back_s = altitude_dip(t, d[:, col["z_m"]], t_stall, window_s=float(t[-1]) - t_stall)
    after = t >= t_stall
    horizontal = np.hypot(d[after, col["x_m"]], d[after, col["y_m"]])
    cut = d[:, col["motors_cut"]] == 1.0
    motors_end = d[-1, col["motor_1_n"]:col["motor_4_n"] + 1]
    return {
        "stall_ms": stall_ms,
        "repeat": repeat,
        "stalled_wall_ms": round(stalled_wall_s * 1e3, 1),
        "reply_gap_ms": round(float(gaps[k_gap]) * 1e3, 1),
        "stall_t_s": round(t_stall, 3),
        "altitude_at_stall_m": round(-float(d[int(np.searchsorted(t, t_stall)), col["z_m"]]), 4),
        "altitude_dip_m": round(dip, 4),
        "recovered_after_s": None if not np.isfinite(back_s) else round(back_s, 2),
        "horizontal_max_m": round(float(np.max(horizontal)), 3),
        "esc_signal_losses": int(sitl_summary["counters"]["esc_signal_losses"]),
        "motors_cut_ms": round(float(np.count_nonzero(cut)) * 10.0, 1),
        "failsafe_events": sitl_summary["failsafe_events"],
        "failures_detected": fc_summary["failures_detected"],
        "fc_counters": fc_summary["counters"],
        "motor_detector": fc_summary.get("motor_detector"),
        "motor_thrust_end_n": [round(float(x), 3) for x in motors_end],
        "altitude_end_m": round(-float(d[-1, col["z_m"]]), 4),
        "sitl_exit": sitl_code,
        "fc_exit": fc_code,
    }


def format_row(r: dict) -> str:
    back = "-" if r["recovered_after_s"] is None else f"{r['recovered_after_s']:.2f}"
    term = "terminated" if r["failures_detected"] else "armed"
    return (f"| {r['stall_ms']:5.0f} | {r['reply_gap_ms']:6.1f} | {r['esc_signal_losses']} | {r['motors_cut_ms']:5.0f} |"
            f" {r['altitude_dip_m'] * 100:6.1f} | {back} | {r['horizontal_max_m']:.2f} | {r['altitude_end_m']:.3f} |"
            f" {term} |")


HEADER = ("| stall (ms, wall) | reply gap (ms, sim) | ESC signal losses | motors cut (ms) | altitude dip (cm) "
          "| back within 5 cm after (s) | max horizontal distance after (m) | altitude at the end (m) | controller |\n"
          "|---|---|---|---|---|---|---|---|---|")


def run_bench(stalls_ms=DEFAULT_STALLS_MS, json_output: bool = False, repeat: int = 1) -> list[dict]:
    """Run and print one real-time hover per stall (a Markdown table, or JSON); ``repeat``
    stalls per run (:func:`run_stall`)."""
    rows = []
    if not json_output:
        print(f"foldquad bench stall: real-time hover, controller SIGSTOPped at 2 m ({repeat} x per run), per stall:")
        print(HEADER, flush=True)
    with tempfile.TemporaryDirectory(prefix="foldquad-bench-stall-") as tmp:
        for ms in stalls_ms:
            r = run_stall(float(ms), Path(tmp) / f"stall-{ms:g}", repeat=repeat)
            rows.append(r)
            if not json_output:
                print(format_row(r), flush=True)
                for f in r["failures_detected"]:
                    print(f"    controller: {f['text']} at t={f['t_s']:.2f} s", flush=True)
    if json_output:
        print(json.dumps(rows, indent=2))
    return rows


__all__ = ["DEFAULT_STALLS_MS", "altitude_dip", "run_bench", "run_stall"]
