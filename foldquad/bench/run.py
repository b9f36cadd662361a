"""``foldquad bench run``: the 60 s hover in lockstep over loopback, two processes.

Prints the real-time factor (issue 19 aims at ×50 on a quiet machine; an aim, reported, not
judged), the lockstep / in-process ratio of the same invocation (target ≥ 0.7), the peak RSS of
each process (VmHWM from /proc, reported by each process itself at exit; target ≤ 60 MB) and
where the wall time went, from the counters both processes keep while they run:

* physics — the SITL's RK4/mixer/servo steps;
* sensors + encode — building the tick's payloads (estimate, IMU, truth) and encoding them;
* MAVLink — framing/sending (SITL), decoding replies (SITL), decoding inputs and encoding/
  sending the reply (controller);
* estimator — the controller's onboard EKF on each sensor frame (until 2026-12-25 counted in
  the controller's MAVLink figure, with the work after the reply);
* MPCs — attitude and position solves (the controllers' own solve timers);
* controller other — the rest of the controller tick (scenario driver, references, Euler);
* controller after the reply — sensor checks, the tick's bookkeeping and log row, the next
  tick's preparation: it runs while the SITL steps (not in the SITL's wait);
* waiting — the SITL waiting for replies (= controller work + link latency; the SITL's
  reply decoding also runs inside this window).

The in-process ``foldquad sim`` of the same flight is timed too, as the reference, right after
each lockstep flight; ``--pairs N`` (default 3) flies N such pairs one after the other and reports
the pair of the median ratio (this machine's speed moves between two invocations minutes apart).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from pathlib import Path

#: Flight length of the benchmark, s (the hover scenario, cut to the issue's 60 s).
BENCH_DURATION_S = 60.0
#: The lockstep real-time factor issue 19 aims at on a quiet machine (the first controller's
#: target was 25; the EKF, the disturbance observers and the delay prediction came since).
RTF_AIM = 50.0
#: Lockstep real-time factor over the in-process one of the same invocation (issue 19).
LOCKSTEP_RATIO_TARGET = 0.7
#: Peak RSS per vehicle process, MB (issue 19).
RSS_TARGET_MB = 60.0


def bench_run(duration_s: float = BENCH_DURATION_S, out_dir: str | Path | None = None,
              in_process: bool = True) -> dict:
    """Run the benchmark; return its figures (see the module docstring)."""
    from foldquad.run.orchestrator import run_mavlink

    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="foldquad-bench-")
        out_dir = tmp.name
    try:
        res = run_mavlink("hover", out_dir, duration_s=duration_s, speed="max")
        if not res.ok:
            raise RuntimeError(f"benchmark run failed: {res.message}\n{res.details}")
        s = res.summary
    finally:
        if tmp is not None:
            tmp.cleanup()
    sp = s["processes"]["sitl"]["profile_s"]
    fp = s["processes"]["fc"]["profile_s"]
    wall = s["wall_time_s"]
    mpc = fp["attitude_mpc"] + fp["position_mpc"]
    breakdown = {
        "physics_s": sp["physics"],
        "sensors_and_encode_s": sp["sensors_encode"],
        "mavlink_sitl_send_decode_s": round(sp["send"] + sp["decode"], 4),
        "mavlink_fc_decode_encode_send_s": round(fp["decode"] + fp["encode_send"], 4),
        "estimator_s": fp["estimator"],
        "mpcs_s": round(mpc, 4),
        "controller_other_s": round(fp["control"] - mpc, 4),
        "fc_after_reply_s": fp["after_reply"],
        "sitl_waiting_s": sp["wait_and_receive"],
        "fc_waiting_s": fp["wait_and_receive"],
        "sitl_logging_pacing_s": round(sp["logging"] + sp["pacing"], 4),
    }
    ticks = s["link"]["sitl_counters"]["replies"]
    # What the round trip costs beyond the controller's own work: the link latency. The
    # SITL's reply decoding (sp["decode"]) runs inside its wait window, so it is taken out
    # here; both ends' framer parsing (~20 us/tick at the controller, ~4 at the SITL) runs
    # inside recv and stays in this figure. The controller's work after its reply
    # (fc_after_reply_s) runs while the SITL steps, outside that window.
    latency = sp["wait_and_receive"] - sp["decode"] - (fp["control"] + fp["decode"] + fp["estimator"]
                                                       + fp["encode_send"])
    out = {
        "duration_s": duration_s,
        "wall_time_s": wall,
        "total_wall_time_s": s["total_wall_time_s"],
        "real_time_factor": s["real_time_factor"],
        "real_time_factor_aim": RTF_AIM,
        "us_per_tick": round(wall / max(1, ticks) * 1e6, 1),
        "peak_rss_mb": {"sitl": s["processes"]["sitl"]["peak_rss_mb"], "fc": s["processes"]["fc"]["peak_rss_mb"]},
        "peak_rss_target_mb": RSS_TARGET_MB,
        "breakdown_s": breakdown,
        "link_latency_s": round(latency, 4),
        "timing": s["timing"],
        "position_error_max_m": s["position_error_max_m"],
    }
    if in_process:
        from foldquad_core.airframe import load_airframe
        from foldquad.sim.closed_loop import run_closed_loop
        from foldquad_core.scenario import load_scenario
        from firmware_model.control.flight_controller import ControllerTuning

        af = load_airframe()
        sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=duration_s)
        tuning = ControllerTuning.load()
        t0 = time.perf_counter()
        run_closed_loop(sc, af, tuning, log=lambda text: None)   # its event lines are not the bench's
        w = time.perf_counter() - t0
        out["in_process_wall_time_s"] = round(w, 3)
        out["in_process_real_time_factor"] = round(duration_s / w, 2)
        if out["real_time_factor"]:
            # issue 19's target: the two-process loop at >= 0.7 of the in-process one (a ratio
            # measured in one invocation: this machine's speed drifts +-50 % from day to day)
            out["lockstep_over_in_process"] = round(out["real_time_factor"] / out["in_process_real_time_factor"], 3)
    return out


#: Lockstep / in-process pairs flown by default, one after the other (issue 19: one pair's ratio
#: ranged 0.57-0.76 in five invocations within 15 minutes on this 2-core machine).
DEFAULT_PAIRS = 3


def bench_pairs(pairs: int = DEFAULT_PAIRS, duration_s: float = BENCH_DURATION_S) -> dict:
    """``pairs`` runs of :func:`bench_run` (each the lockstep flight, then the in-process one), one
    after the other; returns the figures of the run whose lockstep / in-process ratio is the
    median (for an even count the lower middle one), with every run's ratio in
    ``lockstep_over_in_process_pairs`` (in flight order).

    Raises
    ------
    ValueError
        ``pairs`` outside [1, 20].
    """
    if not 1 <= pairs <= 20:
        raise ValueError(f"pairs must be in [1, 20], got {pairs!r}")
    runs = [bench_run(duration_s) for _ in range(pairs)]
    ratios = [r.get("lockstep_over_in_process") for r in runs]
    if any(x is None for x in ratios):
        raise RuntimeError(f"a pair has no lockstep / in-process ratio: {ratios}")
    order = sorted(range(pairs), key=lambda i: ratios[i])
    median = runs[order[(pairs - 1) // 2]]
    return median | {"pairs": pairs, "lockstep_over_in_process_pairs": ratios}


def run_bench(json_output: bool = False, pairs: int = DEFAULT_PAIRS) -> dict:
    """Entry point of ``foldquad bench run``: print the figures (text or one JSON object)."""
    r = bench_pairs(pairs)
    if json_output:
        print(json.dumps(r, indent=2))
        return r
    ok_rtf = r["real_time_factor"] is not None and r["real_time_factor"] >= RTF_AIM
    rss = r["peak_rss_mb"]
    ok_rss = all(v is not None and v <= RSS_TARGET_MB for v in rss.values())
    print(f"foldquad bench run: {r['duration_s']:.0f} s hover, lockstep, two processes over loopback TCP")
    print(f"  wall {r['wall_time_s']:.2f} s (+ start-up: {r['total_wall_time_s']:.2f} s in all), "
          f"{r['us_per_tick']:.0f} us/tick, real-time factor x{r['real_time_factor']} "
          f"(aim x{RTF_AIM:.0f} on a quiet machine: {'reached' if ok_rtf else 'not reached'})")
    if "in_process_real_time_factor" in r:
        print(f"  in-process foldquad sim of the same flight: {r['in_process_wall_time_s']:.2f} s, "
              f"x{r['in_process_real_time_factor']}")
    if "lockstep_over_in_process" in r:
        ratio = r["lockstep_over_in_process"]
        every = ", ".join(f"{x:.3f}" for x in r["lockstep_over_in_process_pairs"])
        print(f"  lockstep / in process: {ratio:.3f}, the median of {r['pairs']} pair(s) flown one after "
              f"the other ({every}; the figures above and below are that pair's) "
              f"(target >= {LOCKSTEP_RATIO_TARGET}: {'met' if ratio >= LOCKSTEP_RATIO_TARGET else 'NOT met'})")
    print(f"  peak RSS: sitl {rss['sitl']} MB, fc {rss['fc']} MB (target <= {RSS_TARGET_MB:.0f} MB: "
          f"{'met' if ok_rss else 'NOT met'})")
    print("  breakdown (s of wall time; the two processes alternate in lockstep):")
    for k, v in r["breakdown_s"].items():
        print(f"    {k:34s} {v:8.3f}")
    print(f"    {'link latency (sitl wait - fc work)':34s} {r['link_latency_s']:8.3f}")
    t = r["timing"]
    print(f"  controller compute per tick p50 {t['compute_p50_us']} p99 {t['compute_p99_us']} "
          f"max {t['compute_max_us']} us, deadline misses {t['deadline_misses']}")
    return r


if __name__ == "__main__":
    run_bench()
