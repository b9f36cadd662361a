"""``foldquad bench controllers``: the compute cost per control tick of every registered controller.

Flies the same short hover (the hover scenario cut to ``duration_s``, X → H at 10 s, its noise
and seed) in process once per controller of :data:`~firmware_model.control.controllers.CONTROLLERS`,
in this one invocation, and times the control law's ``step`` (everything the law computes on a
tick: the MPCs' solves or the PID loops; the formation manager, reference generator and failure
detectors are common to all and left out) with ``time.perf_counter`` around each call. Prints
p50 / p99 / mean per tick and each controller's ratio to ``paper``'s. Timings on a shared machine
are noise in absolute terms: compare the ratios, and read the load printed beside them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

BENCH_DURATION_S = 20.0


def time_controller(name: str, duration_s: float = BENCH_DURATION_S) -> dict:
    """Per-tick wall time of controller ``name``'s law over the short hover; its figures."""
    import foldquad.sim.closed_loop as closed_loop
    from foldquad_core.airframe import load_airframe
    from foldquad_core.scenario import FormationChange, load_scenario
    from firmware_model.control.flight_controller import ControllerTuning, FlightController

    af = load_airframe()
    scen = load_scenario("hover", af.formation_names)
    scen = dataclasses.replace(scen, duration_s=duration_s, formation_schedule=[FormationChange(10.0, "H")])
    times: list[float] = []

    class Timed(FlightController):
        """The flight controller with its law's step timed (nothing else changes)."""

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            law_step = self.law.step

            def step(inp):
                t0 = time.perf_counter()
                out = law_step(inp)
                times.append(time.perf_counter() - t0)
                return out
            self.law.step = step          # type: ignore[method-assign]

    original = closed_loop.FlightController
    closed_loop.FlightController = Timed
    try:
        log = closed_loop.run_closed_loop(scen, af, ControllerTuning.load(controller=name), seed=scen.seed)
    finally:
        closed_loop.FlightController = original
    us = np.asarray(times) * 1e6
    z = np.stack([log.data["z_m"], log.data["ref_z_m"]], axis=1)
    settled = log.data["t_s"] >= scen.settle_time_s
    return {"controller": name, "ticks": int(us.size), "p50_us": float(np.percentile(us, 50)),
            "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()),
            # None when the flight ends before the scenario's settle time (a --short run)
            "max_abs_z_error_m": float(np.nanmax(np.abs(z[settled, 0] - z[settled, 1]))) if settled.any() else None}


def run_bench(json_output: bool = False, duration_s: float = BENCH_DURATION_S) -> list[dict]:
    from firmware_model.control.controllers import CONTROLLER_NAMES

    load = os.getloadavg()
    rows = [time_controller(n, duration_s) for n in CONTROLLER_NAMES]
    ref = next((r for r in rows if r["controller"] == "paper"), rows[0])
    for r in rows:
        r["p50_ratio_to_paper"] = r["p50_us"] / ref["p50_us"]
        r["mean_ratio_to_paper"] = r["mean_us"] / ref["mean_us"]
    if json_output:
        print(json.dumps({"load_average": load, "rows": rows}, indent=2))
        return rows
    print(f"controller cost per tick, {duration_s:g} s hover (X -> H at 10 s) in process; "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    print(f"{'controller':<10} {'ticks':>6} {'p50 us':>9} {'p99 us':>9} {'mean us':>9} "
          f"{'p50/paper':>10} {'mean/paper':>11}")
    for r in rows:
        print(f"{r['controller']:<10} {r['ticks']:>6} {r['p50_us']:>9.1f} {r['p99_us']:>9.1f} {r['mean_us']:>9.1f} "
              f"{r['p50_ratio_to_paper']:>10.2f} {r['mean_ratio_to_paper']:>11.2f}")
    return rows


if __name__ == "__main__":
    run_bench()
