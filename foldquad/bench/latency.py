"""``foldquad bench latency``: the hover and the square as the HIL-link latency grows.

Each point is one lockstep ``foldquad run`` (two processes) of the ``hover`` and ``square``
scenarios with a fixed latency on one bus — sensor → controller (the estimate and actuator
feedback are that old) or controller → actuators (each command takes effect that late) —
and no jitter unless ``--jitter-fraction`` is given. Latencies are drawn from seeded
streams and counted in simulated time, so every point repeats exactly. Printed per point:
the largest position error after settling (x / y / z), the largest commanded torque
(x / y), waypoints reached and whether the scenario's acceptance (the paper's bounds:
hover 0.04 / 0.04 / 0.02 m; square |τx|, |τy| < 0.02 N·m, all waypoints) holds, then, per
scenario and bus, the smallest latency of the sweep at which it stops holding.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

#: Default sweep, ms (one-way, on one bus).
DEFAULT_LATENCIES_MS = (0.0, 5.0, 10.0, 20.0, 30.0, 50.0)
BUSES = ("sensor", "actuator")
SCENARIOS = ("hover", "square")


def run_point(scenario: str, bus: str, latency_ms: float, jitter_fraction: float, out_dir: Path,
              seed: int | None = None, controller: str | None = None) -> dict:
    """One lockstep run; returns the row of the table."""
    from foldquad.run.orchestrator import run_mavlink
    from foldquad.sim.closed_loop import check_acceptance
    from foldquad_core.airframe import load_airframe
    from foldquad_core.scenario import load_scenario
    from foldquad_core.targets import resolve_hil_timing

    jitter = latency_ms * jitter_fraction
    kw = ({"sensor_latency_ms": latency_ms, "sensor_jitter_ms": jitter} if bus == "sensor"
          else {"actuator_latency_ms": latency_ms, "actuator_jitter_ms": jitter})
    timing = resolve_hil_timing(**kw) if latency_ms > 0 else resolve_hil_timing()
    res = run_mavlink(scenario, out_dir, seed=seed, timing=timing, speed="max", controller=controller)
    retried = None
    if not res.ok:
        # a run that did not finish (an instance taken by another user between the free-port
        # check and the bind, a shutdown slower than the supervisor's linger on a loaded
        # machine) says nothing about the flight: fly it once more, and say so
        retried = res.message
        res = run_mavlink(scenario, out_dir, seed=seed, timing=timing, speed="max", controller=controller)
    row = {"controller": controller, "scenario": scenario, "bus": bus, "latency_ms": latency_ms, "jitter_ms": jitter, "ok": res.ok,
           "retried_after": retried}
    if not res.ok or res.summary is None:
        row.update(message=res.message, accepted=None)
        return row
    s = res.summary
    row["controller"] = s.get("controller", controller)
    sc = load_scenario(scenario, load_airframe().formation_names)
    fails = check_acceptance(s, sc)
    row.update(position_error_max_m=s["position_error_max_m"], torque_cmd_max_abs_nm=s["torque_cmd_max_abs_nm"],
               items_reached=s["mission"]["items_reached"], items_total=s["mission"]["items_total"],
               constraint_violations=s["constraint_violations"], accepted=not fails, failures=fails,
               wall_time_s=s["wall_time_s"])
    return row


def bench_latency(latencies_ms=DEFAULT_LATENCIES_MS, buses=BUSES, scenarios=SCENARIOS,
                  jitter_fraction: float = 0.0, seed: int | None = None, progress=None,
                  controllers: tuple[str | None, ...] = (None,)) -> dict:
    """The whole sweep; returns {"rows": [...], "limits": {key: {bus: first failing latency or None}}}.

    ``key`` is the scenario, or ``"<controller> <scenario>"`` when ``controllers`` names them
    (None: the tuning's controller).
    """
    rows = []
    with tempfile.TemporaryDirectory(prefix="foldquad-bench-latency-") as tmp:
        for ctrl in controllers:
            for scenario in scenarios:
                for bus in buses:
                    for lat in latencies_ms:
                        if lat == 0 and bus != buses[0]:
                            # the zero-latency point is the same run whatever the bus
                            base = next(r for r in rows if r["scenario"] == scenario and r["latency_ms"] == 0
                                        and r["asked_controller"] == ctrl)
                            rows.append(dict(base, bus=bus))
                            continue
                        t0 = time.perf_counter()
                        row = run_point(scenario, bus, float(lat), jitter_fraction,
                                        Path(tmp) / f"{ctrl}-{scenario}-{bus}-{lat}", seed, ctrl)
                        row["asked_controller"] = ctrl
                        row["bench_wall_s"] = round(time.perf_counter() - t0, 2)
                        rows.append(row)
                        if progress is not None:
                            progress(format_row(row))
    limits: dict = {}
    for ctrl in controllers:
        for scenario in scenarios:
            key = scenario if ctrl is None else f"{ctrl} {scenario}"
            limits[key] = {}
            for bus in buses:
                mine = [r for r in rows if r["scenario"] == scenario and r["bus"] == bus
                        and r["asked_controller"] == ctrl]
                # runs that did not finish (accepted None) count neither way
                bad = [r["latency_ms"] for r in mine if r["accepted"] is False]
                good = [r["latency_ms"] for r in mine if r["accepted"] and (not bad or r["latency_ms"] < min(bad))]
                limits[key][bus] = {"holds_up_to_ms": max(good) if good else None,
                                    "fails_from_ms": min(bad) if bad else None}
    return {"rows": rows, "limits": limits, "jitter_fraction": jitter_fraction}


def format_row(r: dict) -> str:
    head = f"| {r.get('controller') or '':7s} | {r['scenario']:6s} | {r['bus']:8s} | {r['latency_ms']:5.1f} |"
    if "position_error_max_m" not in r:
        return head + f" run failed: {r.get('message', '')} |"
    e, t = r["position_error_max_m"], r["torque_cmd_max_abs_nm"]
    return (head + f" {e['x']:.3f} / {e['y']:.3f} / {e['z']:.3f} | {t[0]:.3f} / {t[1]:.3f} |"
            f" {r['items_reached']}/{r['items_total']} | {'yes' if r['accepted'] else 'NO'} |")


HEADER = ("| controller | scenario | bus | latency (ms) | max \\|error\\| x / y / z (m) | max \\|τ\\| x / y (N·m) "
          "| waypoints | paper's bounds hold |\n|---|---|---|---|---|---|---|---|")


def run_bench(json_output: bool = False, latencies_ms=DEFAULT_LATENCIES_MS, buses=BUSES, scenarios=SCENARIOS,
              jitter_fraction: float = 0.0, controllers: tuple[str | None, ...] = (None,)) -> dict:
    """Run and print the sweep (a Markdown table, then the limits), or one JSON object."""
    if not json_output:
        print(f"foldquad bench latency: lockstep runs, latency on one bus, jitter = {jitter_fraction:g} x latency")
        print(HEADER, flush=True)
    res = bench_latency(latencies_ms, buses, scenarios, jitter_fraction,
                        progress=None if json_output else (lambda line: print(line, flush=True)),
                        controllers=controllers)
    if json_output:
        print(json.dumps(res, indent=2))
        return res
    for scenario, per_bus in res["limits"].items():
        for bus, lim in per_bus.items():
            fails = lim["fails_from_ms"]
            print(f"{scenario}, {bus} latency: bounds hold up to {lim['holds_up_to_ms']} ms"
                  + (f", fail from {fails} ms" if fails is not None else ", hold over the whole sweep"))
    return res


__all__ = ["BUSES", "DEFAULT_LATENCIES_MS", "SCENARIOS", "bench_latency", "run_bench", "run_point"]
