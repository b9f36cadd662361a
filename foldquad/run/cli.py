"""``foldquad run``: its command-line options and the command (run, check acceptance, print)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


from foldquad_core.hil.exit_codes import EXIT_USAGE
from foldquad.run.orchestrator import run_mavlink
from foldquad_core.cli_options import DURATION_S, estimator_options, shared_options, timing_from_args, timing_options, usage_error
from foldquad_core.targets import TARGETS_FILE


def run_command(args: argparse.Namespace) -> int:
    """``foldquad run``: returns the exit code (1 = a process failed or acceptance failed)."""
    from foldquad.sim.closed_loop import check_acceptance
    from foldquad_core.scenario import load_scenario
    from foldquad_core.airframe import load_airframe

    try:
        timing = timing_from_args(args)
    except ValueError as exc:   # ConfigError included: one line naming the file/key or the option
        return usage_error("foldquad run", exc)
    if args.gcs_impairment is not None:
        from firmware_model.mavlink.impairment import parse_impairment_spec
        try:
            parse_impairment_spec(args.gcs_impairment)
        except ValueError as exc:
            return usage_error("foldquad run", exc)
    if args.realtime and timing.active:
        print("foldquad run: --target/--slowdown/--latency-ms/--sensor-latency-ms apply to lockstep only",
              file=sys.stderr)
        return EXIT_USAGE
    res = run_mavlink(args.scenario, args.out, seed=args.seed, realtime=args.realtime, timing=timing,
                      targets_file=args.targets_file, duration_s=args.duration_s, speed=args.speed,
                      model_mode=args.mode, controller=args.controller, gcs_impairment=args.gcs_impairment,
                      signing=not args.no_signing, estimator=args.estimator, aiding=args.aiding)
    if not res.ok:
        print(f"foldquad run: FAILED: {res.message}", file=sys.stderr)
        if res.details:
            print(res.details, file=sys.stderr)
        s = res.summary
        if s is not None and (s.get("end") or {}).get("cut_short_by_cap"):
            print(f"foldquad run: {s['end']['message']}", file=sys.stderr)
        if s is not None and not s.get("complete", True):
            # no figures here: a failed run must end within 2 s; `foldquad plot` draws them
            print(f"foldquad run: partial result: summary.json (complete: false, {s.get('sim_time_s', 0.0):.2f} s "
                  f"of simulation flown), timeseries.csv; figures: foldquad plot {res.out_dir}", file=sys.stderr)
        print(f"foldquad run: logs in {res.out_dir}/ (sitl.log, fc.log"
              + (", gcs.log)" if res.ground_station is not None else ")"), file=sys.stderr)
        return 1
    s = res.summary
    figures = _plot(res.out_dir, args.no_plot)
    if not args.quiet:
        _print_run(s, res, figures)
    airframe = load_airframe()
    scenario = load_scenario(args.scenario, airframe.formation_names)
    fails = check_acceptance(s, scenario)
    if fails:
        print("acceptance FAILED: " + "; ".join(fails), file=sys.stderr)
        return 1
    print("acceptance: PASS")
    return 0


def _print_run(s: dict, res, figures: str) -> None:
    """The run's summary lines (left out with ``--quiet``)."""
    from foldquad.sim.cli import print_summary

    print_summary(s, None)
    if res.ground_station is not None:
        g = res.ground_station
        print(f"  ground station: {g.message} ({g.mission_file}); statistics from t = "
              f"{s['settled_after_s']} s to {s.get('evaluated_until_s') or 'the end'} (simulation time)")
    end = s.get("end") or {}
    if end.get("duration_cap_s") is not None or end.get("cut_short_by_cap"):
        print(f"  run ended: {end['message']}")
    t = s["timing"]
    print(f"  timing ({s['mode']}): controller compute p50 {t['compute_p50_us']} p99 {t['compute_p99_us']} "
          f"max {t['compute_max_us']} us, deadline misses {t['deadline_misses']}, tick jitter p99 "
          f"{t['tick_jitter_p99_us']} us, late/missing actuator messages {t['late_actuator_msgs']}")
    print(f"results in {res.out_dir}/ (summary.json, timeseries.csv, sitl.log, fc.log{figures})")


def run_option_parents(quiet_help: str) -> list[argparse.ArgumentParser]:
    """The shared option groups of ``foldquad run`` (``parents=`` of its parser)."""
    return [shared_options(seed=True, out=(None, "output folder (default runs/run-<scenario>)"), quiet=quiet_help),
            timing_options(str(TARGETS_FILE), "flight-computer target profile (configs/targets.yaml), passed to "
                                              "both processes (lockstep)"),
            estimator_options()]


def _plot(out_dir: Path, skip: bool) -> str:
    """Draw the run's figures; ", figures" or "" (the reason printed)."""
    if skip:
        return ""
    from foldquad.plots import plot_run
    try:
        plot_run(Path(out_dir))
    except ValueError as exc:   # the flight's results are written; say why there are no figures
        print(f"foldquad run: no figures: {exc}", file=sys.stderr)
        return ""
    return ", figures"


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The other options of ``foldquad run`` (registered by foldquad/cli.py, after :func:`run_option_parents`)."""
    from firmware_model.control.attitude_mpc import AttitudeMpcTuning
    from firmware_model.control.controllers import CONTROLLER_NAMES
    from foldquad_core.tunables import arg_choices

    p.add_argument("--scenario", default="hover_mission", help="scenario name in configs/scenarios or a YAML path")
    p.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument("--gcs-impairment", metavar="SPEC",
                   help="emulated radio on the vehicle's ground-station links (passed to foldquad-fc), e.g. "
                        "loss=0.1,latency_ms=50,jitter_ms=20,dup=0.01,baud=57600; seeded with --seed")
    p.add_argument("--speed", default="max", help="lockstep speed factor: 1, N or max (default max)")
    p.add_argument("--duration-s", type=DURATION_S, help="override the scenario duration")
    p.add_argument("--mode", choices=arg_choices(AttitudeMpcTuning, "model_mode"),
                   help="attitude-MPC model mode (default: tuning)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES,
                   help="the controller that flies (default: configs/tuning/controller.yaml)")
    p.add_argument("--no-plot", action="store_true", help="skip the figures (foldquad plot DIR draws them later)")
    p.add_argument("--no-signing", action="store_true",
                   help="do not sign the ground-station links (default: a fresh random key per run, "
                        "in <out>/signing.passphrase)")
