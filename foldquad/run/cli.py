"""``foldquad run``: its command-line options and the command (run, check acceptance, print)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


from foldquad_core.hil.exit_codes import EXIT_USAGE
from foldquad.run.orchestrator import run_mavlink


def run_command(args: argparse.Namespace) -> int:
    """``foldquad run``: returns the exit code (1 = a process failed or acceptance failed)."""
    from foldquad.sim.closed_loop import check_acceptance
    from foldquad_core.scenario import load_scenario
    from foldquad_core.airframe import load_airframe
    from foldquad.sim.cli import print_summary

    if args.slowdown is not None and args.latency_ms is not None:
        print("foldquad run: --slowdown and --latency-ms are exclusive", file=sys.stderr)
        return EXIT_USAGE
    if args.realtime and (args.slowdown is not None or args.latency_ms is not None):
        print("foldquad run: --slowdown/--latency-ms apply to lockstep only", file=sys.stderr)
        return EXIT_USAGE
    res = run_mavlink(args.scenario, args.out, seed=args.seed, realtime=args.realtime, slowdown=args.slowdown,
                      latency_ms=args.latency_ms, duration_s=args.duration_s, speed=args.speed,
                      model_mode=args.mode, signing=not args.no_signing)
    if not res.ok:
        print(f"foldquad run: FAILED: {res.message}", file=sys.stderr)
        if res.details:
            print(res.details, file=sys.stderr)
        print(f"foldquad run: logs in {res.out_dir}/ (sitl.log, fc.log"
              + (", gcs.log)" if res.ground_station is not None else ")"), file=sys.stderr)
        return 1
    s = res.summary
    print_summary(s, None)
    if res.ground_station is not None:
        g = res.ground_station
        print(f"  ground station: {g.message} ({g.mission_file}); statistics from t = "
              f"{s['settled_after_s']} s to {s.get('evaluated_until_s') or 'the end'} (simulation time)")
    t = s["timing"]
    print(f"  timing ({s['mode']}): controller compute p50 {t['compute_p50_us']} p99 {t['compute_p99_us']} "
          f"max {t['compute_max_us']} us, deadline misses {t['deadline_misses']}, tick jitter p99 "
          f"{t['tick_jitter_p99_us']} us, late/missing actuator messages {t['late_actuator_msgs']}")
    figures = ""
    if not args.no_plot:
        from foldquad.plots import plot_run
        try:
            plot_run(Path(res.out_dir))
            figures = ", figures"
        except ValueError as exc:   # the flight's results are written; say why there are no figures
            print(f"foldquad run: no figures: {exc}", file=sys.stderr)
    print(f"results in {res.out_dir}/ (summary.json, timeseries.csv, sitl.log, fc.log{figures})")
    airframe = load_airframe()
    scenario = load_scenario(args.scenario, airframe.formation_names)
    fails = check_acceptance(s, scenario)
    if fails:
        print("acceptance FAILED: " + "; ".join(fails), file=sys.stderr)
        return 1
    print("acceptance: PASS")
    return 0


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``foldquad run`` (registered by foldquad/cli.py)."""
    p.add_argument("--scenario", default="hover_mission", help="scenario name in configs/scenarios or a YAML path")
    p.add_argument("--out", help="output folder (default runs/run-<scenario>)")
    p.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument("--slowdown", type=float, help="actuator delay = controller compute time x F (lockstep)")
    p.add_argument("--latency-ms", type=float, help="fixed actuator delay, ms (lockstep)")
    p.add_argument("--speed", default="max", help="lockstep speed factor: 1, N or max (default max)")
    p.add_argument("--duration-s", type=float, help="override the scenario duration")
    p.add_argument("--mode", choices=("switching", "lpv"), help="attitude-MPC model mode (default: tuning)")
    p.add_argument("--no-plot", action="store_true", help="skip the figures (foldquad plot DIR draws them later)")
    p.add_argument("--no-signing", action="store_true",
                   help="do not sign the ground-station links (default: a fresh random key per run, "
                        "in <out>/signing.passphrase)")
