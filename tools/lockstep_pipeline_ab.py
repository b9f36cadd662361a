"""Plain against pipelined lockstep, and the same flight in process, alternated in one invocation.

    PYTHONPATH=. .venv/bin/python tools/lockstep_pipeline_ab.py [--estimator ekf] [--duration-s 30]
        [--rounds 3] [--json]

Flies the hover with ``foldquad bench tick``'s configuration (``default`` controller, 10 ms
actuator bus) through both processes with ``sitl.lockstep_pipeline`` false (a copy of
configs/sitl.yaml) and true, then in process, ``--rounds`` times in turn, and prints each round's
real-time factors, their medians and the ratios pipelined / plain and lockstep / in process
(docs/mavlink.md, "Pipelined lockstep"; docs/benchmarks.md). One 30 s flight scatters by ±20 % on
a shared machine: take the figures with nothing else running and compare within an invocation.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

import yaml

from foldquad.bench.tick import TickConfig, inprocess_rtf
from foldquad.run.orchestrator import run_mavlink
from foldquad_core.hil.link_config import SITL_CONFIG_FILE

MODES = ("plain", "pipelined", "in_process")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", choices=("ekf", "truth"), default="ekf")
    ap.add_argument("--duration-s", type=float, default=30.0, help="flight length, s (default 30)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of the three flights (default 3)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not args.duration_s > 0.0:
        ap.error(f"--duration-s must be > 0, got {args.duration_s}")
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")
    cfg = TickConfig(estimator=args.estimator)
    rtf: dict[str, list[float]] = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory(prefix="foldquad-pipeline-ab-") as tmp:
        plain_yaml = Path(tmp) / "sitl.yaml"
        root = yaml.safe_load(Path(SITL_CONFIG_FILE).read_text())
        root["sitl"]["lockstep_pipeline"] = False
        plain_yaml.write_text(yaml.safe_dump(root))
        for k in range(args.rounds):
            for mode in MODES:
                if mode == "in_process":
                    rtf[mode].append(round(inprocess_rtf(args.duration_s, cfg), 2))
                    continue
                kw = {"config": plain_yaml} if mode == "plain" else {}
                r = run_mavlink("hover", Path(tmp) / f"{mode}-{k}", duration_s=args.duration_s, speed="max",
                                controller=cfg.controller, estimator=cfg.estimator, aiding=cfg.aiding,
                                latency_ms=cfg.bus_latency_ms, signing=False, **kw)
                if not r.ok:
                    print(f"lockstep_pipeline_ab: the {mode} flight failed: {r.message}", file=sys.stderr)
                    return 1
                if bool(r.summary["link"]["lockstep_pipelined"]) != (mode == "pipelined"):
                    print(f"lockstep_pipeline_ab: the {mode} flight was "
                          f"{'not ' if mode == 'pipelined' else ''}pipelined", file=sys.stderr)
                    return 1
                rtf[mode].append(r.summary["real_time_factor"])
            if not args.json:
                print(f"round {k + 1}: " + ", ".join(f"{m} x{rtf[m][-1]}" for m in MODES)
                      + f" (load {os.getloadavg()[0]:.2f})", flush=True)
    med = {m: statistics.median(v) for m, v in rtf.items()}
    out = {"configuration": cfg.label(), "duration_s": args.duration_s, "rtf": rtf, "median_rtf": med,
           "pipelined_over_plain": round(med["pipelined"] / med["plain"], 3),
           "plain_over_in_process": round(med["plain"] / med["in_process"], 3),
           "pipelined_over_in_process": round(med["pipelined"] / med["in_process"], 3)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{cfg.label()}, {args.duration_s:g} s hover, medians of {args.rounds}: plain x{med['plain']}, "
              f"pipelined x{med['pipelined']}, in process x{med['in_process']}; pipelined / plain "
              f"{out['pipelined_over_plain']}, lockstep / in process plain {out['plain_over_in_process']}, "
              f"pipelined {out['pipelined_over_in_process']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
