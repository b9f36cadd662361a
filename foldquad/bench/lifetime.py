"""``foldquad bench lifetime``: a soak of the by-hand vehicle; memory growth per simulated hour.

Starts ``foldquad-sitl`` and ``foldquad-fc`` as a user does by hand (no ``--scenario``, no
``--duration-s``: they run until stopped) on a free instance, with the SITL at ``--speed
max``, connects a ground station (the API link: heartbeats, the default telemetry streams,
so ``gcs.tlog`` grows too), takes off to 2 m and lets the vehicle fly for ``sim_hours`` of
simulated time (it hovers until the battery failsafe lands it, then idles on the ground: the
controller and the SITL run every tick either way). Every ``sample_period_s`` of wall time it reads each
process's resident set (VmRSS, /proc) and the SITL's simulated time (its checkpoint
summary, rewritten every wall second). Then it stops the SITL with SIGTERM and measures how
long both take to exit (the issue: within 2 s, exit 0).

Figures printed: RSS growth of each process per simulated hour (least-squares slope of RSS
over simulated time after a warm-up; the target is < 20 MB per hour at ×1, and a soak at
``--speed max`` covers the same ticks, so the same bound), the RSS at both ends, the log
sizes, and the exit times. The baseline, measured in the same run: what keeping one row per
tick in memory — as the processes did before the logs were streamed — would have grown
(bytes of a controller row tuple, measured with ``tracemalloc``, × ticks per hour).
"""

from __future__ import annotations

import json
import math
import signal
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

#: Target of the issue: RSS growth of a long session, MB per hour (of simulation at x1).
RSS_GROWTH_TARGET_MB_PER_H = 20.0
#: The first part of the soak is not fitted: imports, QP set-up, allocator warm-up, take-off, s of simulation.
WARMUP_SIM_S = 60.0
#: Wall-clock wait for the vehicle to arm and take off, s.
TAKEOFF_TIMEOUT_S = 60.0


def _rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _sim_time_s(log_dir: Path) -> float | None:
    try:
        return float(json.loads((log_dir / "sitl_summary.json").read_text())["sim_time_s"])
    except (OSError, ValueError, KeyError):
        return None


def slope_per_hour(t_s: list[float], mb: list[float]) -> float | None:
    """Least-squares slope of ``mb`` over ``t_s`` (s), in MB per hour (None with < 3 samples)."""
    if len(t_s) < 3 or max(t_s) - min(t_s) <= 0.0:
        return None
    import numpy as np
    a = np.polyfit(np.asarray(t_s, dtype=float), np.asarray(mb, dtype=float), 1)[0]
    return float(a * 3600.0)


def row_retention_baseline_mb_per_h(hil_rate_hz: int = 100) -> float:
    """MB per simulated hour that keeping the controller's per-tick row tuple in a list costs
    (the pre-streaming logs), measured with tracemalloc on 20 000 rows like fc_process's."""
    import numpy as np
    rng = np.random.default_rng(0)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    rows = [tuple(float(v) for v in rng.standard_normal(18)) for _ in range(20_000)]
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    per_row = (after - before) / len(rows)
    del rows
    return per_row * hil_rate_hz * 3600.0 / 1e6


def bench_lifetime(sim_hours: float = 1.0, *, sample_period_s: float = 2.0, log_dir: str | Path | None = None,
                   warmup_sim_s: float = WARMUP_SIM_S, wall_timeout_s: float | None = None) -> dict:
    """Run the soak; return its figures (see the module docstring).

    Raises
    ------
    RuntimeError
        A process died, the take-off failed, or the soak exceeded ``wall_timeout_s``.
    """
    from foldquad.gcs import VehicleLink
    from foldquad.run.ground_station import api_url
    from foldquad.run.orchestrator import child_argv
    from foldquad.run.supervisor import Supervisor, find_free_instance
    from foldquad_core.mavlink2 import mavlink2

    if not (math.isfinite(sim_hours) and sim_hours > 0):
        raise ValueError(f"sim_hours must be > 0, got {sim_hours!r}")
    target_s = sim_hours * 3600.0
    if wall_timeout_s is None:
        wall_timeout_s = 300.0 + target_s / 2.0      # even at x2 real time
    tmp = None
    if log_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="foldquad-soak-")
        log_dir = tmp.name
    log_dir = Path(log_dir)
    samples: list[tuple[float, float, float, float]] = []   # (wall, sim, rss sitl, rss fc)
    try:
        instance = find_free_instance()
        common = ["--instance", str(instance), "--log-dir", str(log_dir)]
        with Supervisor(log_dir, log_tail_lines=8) as sup:
            pids = {"sitl": sup.start("sitl", child_argv("sitl", [*common, "--speed", "max"])),
                    "fc": sup.start("fc", child_argv("fc", common))}
            link = VehicleLink(api_url(instance), log=lambda line: None)
            try:
                link.wait_heartbeat(TAKEOFF_TIMEOUT_S)
                # take-off first, then arm (as PX4: armed on the ground without a task, the
                # vehicle disarms itself after a while, which at --speed max is soon)
                if not link.command(mavlink2.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan,
                                                                  math.nan]).accepted:
                    raise RuntimeError("the vehicle refused the take-off")
                if not link.arm().accepted:      # once the pre-arm checks pass (the EKF converged)
                    raise RuntimeError("the vehicle refused to arm")
                deadline = time.monotonic() + TAKEOFF_TIMEOUT_S
                while not (link.telemetry.position_ned_m and link.telemetry.position_ned_m[2] < -1.5):
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"the vehicle did not climb above 1.5 m in {TAKEOFF_TIMEOUT_S:g} s "
                                           f"(mode {link.telemetry.mode}, armed {link.telemetry.armed}, "
                                           f"position {link.telemetry.position_ned_m})")
                    link.recv(0.05)
                start_altitude = -link.telemetry.position_ned_m[2]
                t0 = time.monotonic()
                next_sample = t0
                while True:
                    exits = sup.poll()
                    if exits:
                        raise RuntimeError("a process ended during the soak: "
                                           + "; ".join(e.describe() for e in exits))
                    now = time.monotonic()
                    if now - t0 > wall_timeout_s:
                        raise RuntimeError(f"soak not done after {wall_timeout_s:.0f} s of wall time")
                    if now >= next_sample:
                        sim = _sim_time_s(log_dir)
                        rs, rf = _rss_mb(pids["sitl"]), _rss_mb(pids["fc"])
                        if sim is not None and rs is not None and rf is not None:
                            samples.append((now - t0, sim, rs, rf))
                            if sim >= target_s:
                                break
                        next_sample = now + sample_period_s
                    link.recv(0.05)     # keeps the ground station's heartbeat going and drains telemetry
                altitude = -link.telemetry.position_ned_m[2] if link.telemetry.position_ned_m else None
            finally:
                link.close()
            t_stop = time.monotonic()
            sup.signal("sitl", signal.SIGTERM)
            exits = {}
            while len(exits) < 2 and time.monotonic() - t_stop < 10.0:
                e = sup.wait_any(10.0 - (time.monotonic() - t_stop))
                if e is None:
                    break
                exits[e.name] = (e.returncode, round(time.monotonic() - t_stop, 3))
        sizes = {p.name: p.stat().st_size for p in log_dir.iterdir()
                 if p.suffix in (".arrows", ".tlog")}
    finally:
        if tmp is not None:
            tmp.cleanup()
    fit = [s for s in samples if s[1] >= warmup_sim_s]
    t_fit = [s[1] for s in fit]
    out = {
        "sim_hours": sim_hours,
        "sim_time_s": samples[-1][1] if samples else 0.0,
        "wall_time_s": round(samples[-1][0], 1) if samples else 0.0,
        "real_time_factor": round(samples[-1][1] / samples[-1][0], 1) if samples and samples[-1][0] > 0 else None,
        "start_altitude_m": round(start_altitude, 3),
        "final_altitude_m": None if altitude is None else round(altitude, 3),
        "samples": len(samples),
        "rss_mb": {name: {"after_warmup": round(fit[0][2 + i], 1) if fit else None,
                          "end": round(samples[-1][2 + i], 1) if samples else None,
                          "growth_mb_per_sim_h": (None if (g := slope_per_hour(t_fit, [s[2 + i] for s in fit]))
                                                  is None else round(g, 2))}
                   for i, name in enumerate(("sitl", "fc"))},
        "target_mb_per_h": RSS_GROWTH_TARGET_MB_PER_H,
        "baseline_row_retention_mb_per_h": round(row_retention_baseline_mb_per_h(), 1),
        "log_bytes": sizes,
        "exit_after_sigterm": {k: {"code": v[0], "wall_s": v[1]} for k, v in exits.items()},
    }
    return out


def run_bench(json_output: bool = False, sim_hours: float = 1.0) -> dict:
    """Entry point of ``foldquad bench lifetime``: print the figures (text or one JSON object)."""
    r = bench_lifetime(sim_hours)
    if json_output:
        print(json.dumps(r, indent=2))
        return r
    print(f"foldquad bench lifetime: by-hand vehicle, --speed max, {r['sim_time_s'] / 3600.0:.2f} h simulated in "
          f"{r['wall_time_s']:.0f} s (x{r['real_time_factor']}); hovering at {r['start_altitude_m']} m when the soak "
          f"began, at {r['final_altitude_m']} m at its end (a battery failsafe lands it after its endurance)")
    base = r["baseline_row_retention_mb_per_h"]
    for name, v in r["rss_mb"].items():
        g = v["growth_mb_per_sim_h"]
        ok = g is not None and g < RSS_GROWTH_TARGET_MB_PER_H
        ratio = "" if g is None or base <= 0 else f"; {g / base:+.3f} x the per-tick-row baseline"
        print(f"  {name}: RSS {v['after_warmup']} MB after {WARMUP_SIM_S:.0f} s -> {v['end']} MB at the end, "
              f"growth {g} MB per simulated hour (target < {RSS_GROWTH_TARGET_MB_PER_H:.0f}: "
              f"{'met' if ok else 'NOT met'}{ratio})")
    print(f"  baseline (same run): one controller row kept per tick = {base} MB per hour")
    mb = {k: round(v / 1e6, 1) for k, v in r["log_bytes"].items()}
    print(f"  logs on disk (MB): {mb}")
    ex = r["exit_after_sigterm"]
    print("  SIGTERM to the SITL: " + ", ".join(f"{k} exit {v['code']} after {v['wall_s']} s" for k, v in ex.items()))
    return r


if __name__ == "__main__":
    run_bench(sim_hours=float(sys.argv[1]) if len(sys.argv) > 1 else 1.0)
