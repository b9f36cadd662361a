"""The controller's tick parts as CPU time of this thread, in one in-process flight.

    PYTHONPATH=. .venv/bin/python tools/controller_parts_cpu.py [--scenario square] [--estimator truth]
        [--controller default] [--duration-s S] [--json]

Wraps every target of the controller's parts (:data:`foldquad.bench.tick_parts.PARTS` of ``fc``),
as ``foldquad bench tick``'s probe does, but timed with ``time.thread_time_ns`` (the machine's other
processes do not count) and *exclusive* of the other wrapped targets they call, then flies the
scenario with :func:`foldquad.sim.closed_loop.run_closed_loop` (10 ms actuator-bus latency, the
bench's). Prints, per part called, µs per tick: the mean (total / ticks) and the bench's figure
(median of one call × calls / ticks: the 10 Hz work of the position ticks hardly shows in it).
The parts of the controller process alone (decode, commander, log, the process's own tick) are
not in this loop. Each wrapped call costs ~1 µs of ``thread_time_ns`` (a system call), charged
to its caller: compare trees (``PYTHONPATH=<tree>``, alternated), not absolute figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from foldquad.bench.tick_parts import parts_of
from foldquad.bench.tick_probe import PartTimer, TargetNotFound, resolve


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="square")
    ap.add_argument("--estimator", choices=("truth", "ekf"), default="truth")
    ap.add_argument("--controller", choices=("default", "paper"), default="default")
    ap.add_argument("--duration-s", type=float, default=None, help="cut the scenario to this long (s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.duration_s is not None and not args.duration_s > 0.0:
        ap.error(f"--duration-s must be > 0, got {args.duration_s}")

    timer = PartTimer(clock=time.thread_time_ns)
    samples = timer.samples
    for target in [t for p in parts_of("fc") for t in p.targets]:
        try:
            _, _, stored = resolve(target)
        except TargetNotFound:
            continue                      # a target of the controller process only
        if callable(stored) and not isinstance(stored, (staticmethod, classmethod)):
            timer.install(target)

    from foldquad.bench.tick import TickConfig
    from foldquad_core.airframe import load_airframe
    from foldquad_core.scenario import load_scenario
    from foldquad.sim.closed_loop import run_closed_loop
    cfg = TickConfig(estimator=args.estimator, controller=args.controller)
    af = load_airframe()
    scenario = load_scenario(args.scenario, af.formation_names)
    if args.duration_s is not None:
        import dataclasses
        scenario = dataclasses.replace(scenario, duration_s=args.duration_s)
    run_closed_loop(scenario, af, cfg.tuning(), controller_latency_ms=cfg.bus_latency_ms,
                    estimator=args.estimator, log=lambda _line: None)
    ticks = len(samples["firmware_model.control.flight_controller:FlightController.step"])
    out = {}
    for part in parts_of("fc"):
        total = bench = 0.0
        for target in part.targets:
            v = sorted(samples.get(target, ()))
            if v:
                total += sum(v)
                bench += v[len(v) // 2] * len(v)
        if total:
            out[part.name] = {"mean_us": total / ticks * 1e-3, "bench_us": bench / ticks * 1e-3}
    if args.json:
        print(json.dumps({"ticks": ticks, "parts": out}))
    else:
        print(f"{args.scenario}, --controller {args.controller} --estimator {args.estimator}: {ticks} ticks; "
              f"µs of thread CPU per tick, exclusive")
        for name, v in out.items():
            print(f"  {name:28s} mean {v['mean_us']:7.1f}   median x calls {v['bench_us']:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
