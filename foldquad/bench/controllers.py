"""``foldquad bench controllers``: the compute cost per control tick of every registered controller.

Every controller of :data:`~firmware_model.control.controllers.CONTROLLERS` flies its own copy
of the same short hover (the hover scenario cut to ``duration_s``, X → H at 10 s, its noise and
seed) in process, **interleaved tick by tick**: tick k of every vehicle runs before tick k + 1 of
any, in an order rotated each tick, so every controller sees the same machine load (a shared
machine's load drifts by several × over a minute: flown one after the other, two identical
controllers differed 3×). The control law's ``step`` (everything the law computes on a tick: the
MPCs' solves or the PID loops; the formation manager, reference generator and failure detectors
are common to all and left out) is timed with ``time.perf_counter`` around each call. Prints p50 /
p99 / mean per tick and each controller's ratio to ``paper``'s, with the load beside them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

BENCH_DURATION_S = 20.0


def run_interleaved(names, duration_s: float = BENCH_DURATION_S) -> list[dict]:
    """Fly one vehicle per controller name, interleaved tick by tick; per-tick law times and z error."""
    from foldquad_core.airframe import load_airframe
    from foldquad_core.scenario import FormationChange, load_scenario
    from foldquad_sitl.simulator import Simulator, SimulatorConfig
    from firmware_model.control.flight_controller import ControllerTuning, FlightController
    from firmware_model.mission.scenario_driver import ScenarioDriver

    af = load_airframe()
    scen = load_scenario("hover", af.formation_names)
    scen = dataclasses.replace(scen, duration_s=duration_s, formation_schedule=[FormationChange(10.0, "H")])
    vehicles = []
    for name in names:
        sim = Simulator(af, SimulatorConfig(wind_ned_m_s=scen.wind_ned_m_s, estimate_noise=scen.estimate_noise,
                                            initial_position_ned_m=scen.start_position_ned_m),
                        np.random.default_rng(scen.seed), scen.initial_formation)
        ctrl = FlightController(af, ControllerTuning.load(controller=name), 100, scen.initial_formation)
        times: list[float] = []
        law_step = ctrl.law.step

        def timed(inp, law_step=law_step, times=times):
            t0 = time.perf_counter()
            out = law_step(inp)
            times.append(time.perf_counter() - t0)
            return out
        ctrl.law.step = timed                 # type: ignore[method-assign]
        logic = ScenarioDriver(scen, ctrl, log=lambda text: None)
        vehicles.append({"name": name, "sim": sim, "ctrl": ctrl, "logic": logic, "times": times, "z_err": []})
    n_ticks = int(round(duration_s * 100))
    for k in range(n_ticks):
        for j in range(len(vehicles)):
            v = vehicles[(j + k) % len(vehicles)]
            sim, ctrl, logic = v["sim"], v["ctrl"], v["logic"]
            t_s = sim.time_s
            est, act = sim.estimate(), sim.actuator_status()
            logic.observe(est, act, None)
            logic.before_tick(t_s)
            sim.apply(ctrl.step(est, act))
            logic.after_tick(t_s)
            if t_s >= scen.settle_time_s:
                v["z_err"].append(abs(float(sim.truth().position_ned_m[2]) - float(ctrl.last.reference_position_ned_m[2])))
            sim.advance(sim.config.steps_per_tick)
    rows = []
    for v in vehicles:
        us = np.asarray(v["times"]) * 1e6
        rows.append({"controller": v["name"], "ticks": int(us.size), "p50_us": float(np.percentile(us, 50)),
                     "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()),
                     # None when the flight ends before the scenario's settle time (a --short run)
                     "max_abs_z_error_m": max(v["z_err"]) if v["z_err"] else None})
    return rows


def run_bench(json_output: bool = False, duration_s: float = BENCH_DURATION_S) -> list[dict]:
    from firmware_model.control.controllers import CONTROLLER_NAMES

    load = os.getloadavg()
    rows = run_interleaved(CONTROLLER_NAMES, duration_s)
    ref = next((r for r in rows if r["controller"] == "paper"), rows[0])
    for r in rows:
        r["p50_ratio_to_paper"] = r["p50_us"] / ref["p50_us"]
        r["mean_ratio_to_paper"] = r["mean_us"] / ref["mean_us"]
    if json_output:
        print(json.dumps({"load_average": load, "rows": rows}, indent=2))
        return rows
    print(f"controller cost per tick, {duration_s:g} s hover (X -> H at 10 s) in process, the controllers "
          f"interleaved tick by tick; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    print(f"{'controller':<10} {'ticks':>6} {'p50 us':>9} {'p99 us':>9} {'mean us':>9} "
          f"{'p50/paper':>10} {'mean/paper':>11}")
    for r in rows:
        print(f"{r['controller']:<10} {r['ticks']:>6} {r['p50_us']:>9.1f} {r['p99_us']:>9.1f} {r['mean_us']:>9.1f} "
              f"{r['p50_ratio_to_paper']:>10.2f} {r['mean_ratio_to_paper']:>11.2f}")
    return rows


if __name__ == "__main__":
    run_bench()
