"""``foldquad bench estimator``: the EKF's cost per controller tick, p50 / p99 / max and its share
of the 10 ms tick, with motion capture and with GPS aiding (barometer and magnetometer with both).

One tick = the aiding samples that arrived, then the IMU prediction (with the delayed-horizon
fusion and the output predictor) and the estimate the controller reads — what the controller
process calls per tick. The flight is synthetic (:mod:`firmware_model.estimation.synthetic`: a
60 s wander, 6000 ticks), so the figure is the filter's alone. Timings on a shared machine are
noise: a reference operation (one 15x15 matrix product, the size of the covariance prediction)
is timed in the same invocation, in short windows before each replay, and each figure is also
given in units of its least time (one 16 ms measurement of it swung 0.76-2.0 µs within a minute
at load 5-9: it was preempted; ``reference_spread`` is the largest of the 7 measurements over the
least).

The percentiles are those of one replay, as a flight would see them: on a loaded machine its p99
holds the scheduler's preemptions (ms), not the filter. The flight is replayed
:data:`REPEATS` times (same samples, same work per tick) and, per tick, the least of those
times kept: ``p99_min_us`` is the p99 of that, what the code itself costs on its most expensive
ticks (those that fuse motion capture or GPS with the barometer and magnetometer).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

#: The controller tick, µs (100 Hz).
TICK_US = 10_000.0
#: Replays of the flight per aiding (the per-tick minimum over them: ``p99_min_us``).
REPEATS = 3


def _reference_op_us(n: int = 200, windows: int = 10) -> float:
    """One 15x15 product's time, µs: the least mean over ``windows`` short windows of ``n`` products
    (a window of 0.2 ms is seldom preempted; one of 20 000 products, 16 ms, was at load 5)."""
    a = np.random.default_rng(0).random((15, 15))
    b, out = np.eye(15), np.empty((15, 15))
    best = math.inf
    for _ in range(windows):
        t0 = time.perf_counter()
        for _ in range(n):
            np.dot(a, b, out=out)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def measure(duration_s: float = 60.0, seed: int = 1) -> dict:
    """Per aiding: the per-tick cost percentiles (µs) and the tick share, on a synthetic flight."""
    from foldquad_core.airframe import load_airframe
    from firmware_model.estimation.ekf import ErrorStateEkf
    from firmware_model.estimation.params import load_ekf_params
    from firmware_model.estimation.synthetic import fly, replay

    af = load_airframe()
    params = load_ekf_params()
    flight = fly(duration_s, np.random.default_rng(seed))
    refs = [_reference_op_us()]
    results = {}
    for name, aiding in (("mocap", ("mocap", "baro", "mag")), ("gps", ("gps", "baro", "mag"))):
        runs = []
        for _ in range(REPEATS):
            refs.append(_reference_op_us())
            ekf = ErrorStateEkf(params, af, aiding=aiding, initial_position_ned_m=tuple(flight.position_ned_m[0]))
            runs.append(replay(ekf, flight, aiding=aiding, timed=True).update_us[10:])   # the first ticks warm caches
        results[name] = (runs, ekf.stats["fusions"])
    ref = min(refs)
    out = {"ticks": int(flight.time_us.size), "reference_matmul_15x15_us": round(ref, 3),
           "reference_spread": round(max(refs) / ref, 2), "aiding": {}}
    for name, (runs, fusions) in results.items():
        us = runs[0]
        p50, p99, mx = (float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(us.max()))
        p99_min = float(np.percentile(np.min(runs, axis=0), 99))
        out["aiding"][name] = {"p50_us": round(p50, 1), "p99_us": round(p99, 1), "max_us": round(mx, 1),
                               "p50_tick_share": round(p50 / TICK_US, 4), "p99_tick_share": round(p99 / TICK_US, 4),
                               "p50_in_reference_ops": round(p50 / ref, 1), "p99_in_reference_ops": round(p99 / ref, 1),
                               "p99_min_us": round(p99_min, 1), "p99_min_in_reference_ops": round(p99_min / ref, 1),
                               "fusions": fusions}
    return out


def run_bench(json_output: bool = False) -> dict:
    """Print the figures (a table, or JSON)."""
    import os
    r = measure()
    r["load_average_1min"] = round(os.getloadavg()[0], 2)
    if json_output:
        print(json.dumps(r, indent=2))
        return r
    print(f"EKF cost per tick ({r['ticks']} ticks of a synthetic 60 s flight; load {r['load_average_1min']}; "
          f"reference 15x15 matmul {r['reference_matmul_15x15_us']} us, least of {1 + 2 * REPEATS} x 10 windows; "
          f"largest / least {r['reference_spread']})")
    print(f"{'aiding':8} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'p50 %tick':>10} {'p99 %tick':>10} "
          f"{'p50 ref':>8} {'p99 ref':>8} {'p99 min':>8} {'min ref':>8}")
    for name, a in r["aiding"].items():
        print(f"{name:8} {a['p50_us']:8.1f} {a['p99_us']:8.1f} {a['max_us']:9.1f} {100 * a['p50_tick_share']:9.2f}% "
              f"{100 * a['p99_tick_share']:9.2f}% {a['p50_in_reference_ops']:8.1f} {a['p99_in_reference_ops']:8.1f} "
              f"{a['p99_min_us']:8.1f} {a['p99_min_in_reference_ops']:8.1f}")
    print(f"target: p99 <= 100 us (1 % of the 10 ms tick); p99 min: per tick the least of {REPEATS} replays "
          f"(the code's cost without the machine's preemptions)")
    return r


__all__ = ["measure", "run_bench"]
