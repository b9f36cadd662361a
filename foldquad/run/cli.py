"""``foldquad run``: its command-line options and the command (run, check acceptance, print)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


from foldquad_core.hil.exit_codes import EXIT_USAGE
from foldquad.run.orchestrator import run_mavlink
from foldquad_core.targets import TARGETS_FILE, HilTiming, resolve_hil_timing


def timing_from_args(args: argparse.Namespace) -> HilTiming:
    """The run's timing emulation from its options (ValueError / ConfigError naming the option or key)."""
    import math

    for name in ("slowdown", "latency_ms", "compute_jitter_ms", "actuator_jitter_ms", "sensor_latency_ms",
                 "sensor_jitter_ms"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {v}")
    return resolve_hil_timing(args.target, args.targets_file, slowdown=args.slowdown,
                              compute_jitter_ms=args.compute_jitter_ms, sensor_latency_ms=args.sensor_latency_ms,
                              sensor_jitter_ms=args.sensor_jitter_ms, actuator_latency_ms=args.latency_ms,
                              actuator_jitter_ms=args.actuator_jitter_ms)


def run_command(args: argparse.Namespace) -> int:
    """``foldquad run``: returns the exit code (1 = a process failed or acceptance failed)."""
    from foldquad.sim.closed_loop import check_acceptance
    from foldquad_core.scenario import load_scenario
    from foldquad_core.airframe import load_airframe
    from foldquad.sim.cli import print_summary

    try:
        timing = timing_from_args(args)
    except ValueError as exc:   # ConfigError included: one line naming the file/key or the option
        print(f"foldquad run: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.gcs_impairment is not None:
        from firmware_model.mavlink.impairment import parse_impairment_spec
        try:
            parse_impairment_spec(args.gcs_impairment)
        except ValueError as exc:
            print(f"foldquad run: {exc}", file=sys.stderr)
            return EXIT_USAGE
    if args.realtime and timing.active:
        print("foldquad run: --target/--slowdown/--latency-ms/--sensor-latency-ms apply to lockstep only",
              file=sys.stderr)
        return EXIT_USAGE
    res = run_mavlink(args.scenario, args.out, seed=args.seed, realtime=args.realtime, timing=timing,
                      targets_file=args.targets_file, duration_s=args.duration_s, speed=args.speed,
                      model_mode=args.mode, gcs_impairment=args.gcs_impairment,
                      signing=not args.no_signing)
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
    p.add_argument("--target", help="flight-computer target profile (configs/targets.yaml), passed to both "
                                    "processes (lockstep)")
    p.add_argument("--targets-file", default=str(TARGETS_FILE), help="target profiles YAML")
    p.add_argument("--slowdown", type=float, help="actuator delay += controller compute time x F (lockstep)")
    p.add_argument("--compute-jitter-ms", type=float, help="with a compute-time scale: + U(0, this) ms per command")
    p.add_argument("--latency-ms", type=float, help="controller-to-actuator latency, mean, ms (lockstep)")
    p.add_argument("--actuator-jitter-ms", type=float, help="± uniform spread of --latency-ms, ms")
    p.add_argument("--sensor-latency-ms", type=float, help="sensor-to-controller latency, mean, ms (lockstep)")
    p.add_argument("--sensor-jitter-ms", type=float, help="± uniform spread of --sensor-latency-ms, ms")
    p.add_argument("--gcs-impairment", metavar="SPEC",
                   help="emulated radio on the vehicle's ground-station links (passed to foldquad-fc), e.g. "
                        "loss=0.1,latency_ms=50,jitter_ms=20,dup=0.01,baud=57600; seeded with --seed")
    p.add_argument("--speed", default="max", help="lockstep speed factor: 1, N or max (default max)")
    p.add_argument("--duration-s", type=float, help="override the scenario duration")
    p.add_argument("--mode", choices=("switching", "lpv"), help="attitude-MPC model mode (default: tuning)")
    p.add_argument("--no-plot", action="store_true", help="skip the figures (foldquad plot DIR draws them later)")
    p.add_argument("--no-signing", action="store_true",
                   help="do not sign the ground-station links (default: a fresh random key per run, "
                        "in <out>/signing.passphrase)")
