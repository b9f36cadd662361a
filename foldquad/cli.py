"""The ``foldquad`` console command.

Subcommands: ``airframe`` (geometry report, ``airframe fit``), ``sim`` (in-process
closed loop), ``run`` (two processes over MAVLink), ``campaign`` (many runs on Dask),
``plot`` (figures of a run), ``replay`` (a run as a GIF or MP4), ``bench`` (plant, mpc, run, campaign, lifetime, …), ``endurance`` (hover
time per formation on the SITL's battery). Every config or
input error ends in one line on stderr naming the file, key and value, and exit
code 2 — never a traceback.
"""

from __future__ import annotations

import foldquad_core.one_blas_thread  # noqa: F401  (first, before numpy loads: it starts one BLAS thread)

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from foldquad_core.airframe import UnknownFormationError
from foldquad_core.cli_options import OneLineParser, estimator_options, shared_options, usage_error
from foldquad_core.config import CONFIGS_DIR, ConfigError
from foldquad_core.hil.exit_codes import EXIT_USAGE

EXIT_OK = 0
EXIT_FAILED = 1


def _airframe_report(args: argparse.Namespace) -> int:
    from foldquad_core.airframe import load_airframe
    from foldquad_core.geometry import (allocation_matrix, cog_offset_m, hover_thrusts_n,
                                   inertia_geometry_kgm2, motor_positions_m)

    af = load_airframe(args.config)
    names = af.formation_names
    if args.formation is not None:
        if args.formation not in names:
            print(f"foldquad: {af.file}: formations: unknown formation {args.formation!r} "
                  f"(known: {', '.join(names)})", file=sys.stderr)
            return EXIT_USAGE
        names = (args.formation,)
    report = {}
    for name in names:
        f = af.formation(name)
        th = np.asarray(f.arm_angles_rad)
        report[name] = {
            "arm_angles_deg": [math.degrees(a) for a in f.arm_angles_rad],
            "cog_m": cog_offset_m(th, af).tolist(),
            "inertia_geometry_kgm2": np.diag(inertia_geometry_kgm2(th, af)).tolist(),
            "inertia_table_kgm2": list(f.inertia_table_kgm2),
            "motor_positions_m": motor_positions_m(th, af).tolist(),
            "allocation_matrix": allocation_matrix(th, af).tolist(),
            "hover_thrust_n": hover_thrusts_n(th, af).tolist(),
        }
    if args.json:
        print(json.dumps({"formations": report}, indent=2))
        return EXIT_OK
    print(f"airframe {af.file}: mass {af.mass_kg:.4f} kg, arm length {af.arm_length_m} m, "
          f"hover thrust {af.hover_thrust_n:.3f} N")
    for name, r in report.items():
        print(f"\n== formation {name} ==")
        print("  arm angles (deg)     " + "  ".join(f"{a:7.2f}" for a in r["arm_angles_deg"]))
        print("  CoG offset (m)       " + "  ".join(f"{v:+.5f}" for v in r["cog_m"]))
        geo, tab = r["inertia_geometry_kgm2"], r["inertia_table_kgm2"]
        print("  inertia geom (kg m2) " + "  ".join(f"{v:.6f}" for v in geo))
        print("  inertia table        " + "  ".join(f"{v:.6f}" for v in tab)
              + "   (geom-table: " + " ".join(f"{100 * (g - t) / t:+.2f}%" for g, t in zip(geo, tab)) + ")")
        print("  motor positions about the CoG (m, FRD):")
        for i, p in enumerate(r["motor_positions_m"], start=1):
            print(f"    motor {i}: x {p[0]:+.4f}  y {p[1]:+.4f}  z {p[2]:+.4f}")
        print("  allocation matrix [T, tx, ty, tz] = M f:")
        for row in r["allocation_matrix"]:
            print("    " + "  ".join(f"{v:+.5f}" for v in row))
        print("  hover thrusts (N)    " + "  ".join(f"{v:.3f}" for v in r["hover_thrust_n"]))
    return EXIT_OK


def _airframe_fit(args: argparse.Namespace) -> int:
    import yaml

    from foldquad_core.airframe import airframe_from_section
    from foldquad.airframe_fit import (FIT_PARAMETERS, airframe_to_yaml, fit_airframe,
                                       read_inertia_table, table_formations)
    from foldquad_core.config import load_yaml, resolve_config

    base_path = resolve_config(args.config, "airframes")
    sec = load_yaml(base_path)
    base = airframe_from_section(sec)
    if args.table:
        base = table_formations(read_inertia_table(args.table), base)
    fixed = {}
    for item in args.fix or []:
        key, _, val = item.partition("=")
        if key not in FIT_PARAMETERS:
            print(f"foldquad: --fix {item}: unknown parameter {key!r} "
                  f"(one of {', '.join(FIT_PARAMETERS)})", file=sys.stderr)
            return EXIT_USAGE
        try:
            fixed[key] = float(val)
        except ValueError:
            print(f"foldquad: --fix {item}: value {val!r} is not a number", file=sys.stderr)
            return EXIT_USAGE
    result = fit_airframe(base, fixed)
    for name, errs in result.relative_errors.items():
        print(f"  {name}: " + "  ".join(f"{100 * e:+.2f}%" for e in errs))
    print(f"max |error| {100 * result.max_abs_relative_error:.2f}% of the table")
    text = airframe_to_yaml(result.airframe, yaml.safe_load(Path(base_path).read_text()))
    if args.out:
        Path(args.out).write_text("# Fitted by `foldquad airframe fit`\n" + text)
        print(f"wrote {args.out}")
    else:
        print(text)
    return EXIT_OK


def _bench(args: argparse.Namespace) -> int:
    if args.what == "plant":
        from foldquad.bench.plant import run_bench
    elif args.what == "mpc":
        from foldquad.bench.mpc import run_bench
    elif args.what == "lifetime":
        from foldquad.bench.lifetime import run_bench as run_lifetime
        if not (math.isfinite(args.sim_hours) and args.sim_hours > 0):
            print(f"foldquad bench lifetime: --sim-hours must be > 0, got {args.sim_hours}", file=sys.stderr)
            return EXIT_USAGE
        run_lifetime(json_output=args.json, sim_hours=args.sim_hours)
        return EXIT_OK
    elif args.what == "hotpaths":
        from foldquad.bench.hotpaths import run_bench
        # a guard: exit 1 when a hand-written path is no longer cheaper than its library version
        return EXIT_OK if run_bench(json_output=args.json)["all_faster"] else 1
    elif args.what == "tick":
        from foldquad.bench.tick import run_bench as run_tick_bench
        # exit 1 when a part of the tick or their sum is over its budget (foldquad/bench/tick_parts.py)
        return run_tick_bench(json_output=args.json, short=args.short, controller=args.controller,
                              estimator=args.estimator)
    elif args.what == "gcs-link":
        from foldquad.bench.gcs_link import run_bench as run_gcs_link
        run_gcs_link(json_output=args.json)
        return EXIT_OK
    elif args.what == "latency":
        from foldquad.bench.latency import run_bench as run_latency
        try:
            lat = tuple(float(x) for x in args.latencies_ms.split(","))
        except ValueError:
            print(f"foldquad bench latency: --latencies-ms {args.latencies_ms!r}: expected numbers separated by "
                  f"commas", file=sys.stderr)
            return EXIT_USAGE
        if not all(0.0 <= x <= 1000.0 for x in lat) or not 0.0 <= args.jitter_fraction <= 1.0:
            print("foldquad bench latency: latencies must be in [0, 1000] ms and --jitter-fraction in [0, 1]",
                  file=sys.stderr)
            return EXIT_USAGE
        from firmware_model.control.controllers import CONTROLLER_NAMES
        ctrls = tuple(args.controllers.split(",")) if args.controllers else (None,)
        unknown = [c for c in ctrls if c is not None and c not in CONTROLLER_NAMES]
        if unknown:
            print(f"foldquad bench latency: --controllers {args.controllers!r}: unknown {', '.join(unknown)} "
                  f"(choices: {', '.join(CONTROLLER_NAMES)})", file=sys.stderr)
            return EXIT_USAGE
        run_latency(json_output=args.json, latencies_ms=lat, buses=tuple(args.buses.split(",")),
                    scenarios=tuple(args.scenarios.split(",")), jitter_fraction=args.jitter_fraction,
                    controllers=ctrls)
        return EXIT_OK
    elif args.what == "stall":
        from foldquad.bench.stall import run_bench as run_stall_bench
        try:
            stalls = tuple(float(x) for x in args.stalls_ms.split(","))
        except ValueError:
            print(f"foldquad bench stall: --stalls-ms {args.stalls_ms!r}: expected numbers separated by commas",
                  file=sys.stderr)
            return EXIT_USAGE
        if not all(0.0 < x <= 5000.0 for x in stalls) or not 1 <= args.stall_repeat <= 10:
            print("foldquad bench stall: stalls must be in (0, 5000] ms and --stall-repeat in [1, 10]",
                  file=sys.stderr)
            return EXIT_USAGE
        rows = run_stall_bench(stalls, json_output=args.json, repeat=args.stall_repeat)
        return EXIT_OK if all(r["sitl_exit"] == 0 and r["fc_exit"] == 0 for r in rows) else 1
    elif args.what == "campaign":
        from foldquad.bench.campaign import run_bench as run_campaign_bench
        run_campaign_bench(json_output=args.json)
        return EXIT_OK
    elif args.what == "soak":
        from foldquad.bench.soak import format_report, run_soak, soak_verdict
        if not (args.soak_minutes > 0 and args.soak_rate > 0):
            print("foldquad bench soak: --soak-minutes and --soak-rate must be > 0", file=sys.stderr)
            return EXIT_USAGE
        r = run_soak(Path(args.soak_out), flood_s=60.0 * args.soak_minutes, rate_hz=args.soak_rate,
                     gcs_impairment=None if args.soak_impairment == "none" else args.soak_impairment)
        print(json.dumps(r, indent=2) if args.json else format_report(r))
        # exit 1 when a process failed or any of the targets was missed (the report names it)
        return EXIT_OK if r.get("processes_ok") and all(soak_verdict(r).values()) else 1
    elif args.what == "controllers":
        from foldquad.bench.controllers import run_bench as run_controllers_bench
        run_controllers_bench(json_output=args.json, duration_s=5.0 if args.short else 20.0)
        return EXIT_OK
    elif args.what == "estimator":
        from foldquad.bench.estimator import run_bench as run_estimator_bench
        run_estimator_bench(json_output=args.json)
        return EXIT_OK
    elif args.what == "rebuild":
        from foldquad.bench.rebuild import run_bench as run_rebuild_bench
        run_rebuild_bench(json_output=args.json)
        return EXIT_OK
    elif args.what == "startup":
        from foldquad.bench.startup import run_bench as run_startup_bench
        if not 1 <= args.runs <= 100:
            print(f"foldquad bench startup: --runs must be in [1, 100], got {args.runs}", file=sys.stderr)
            return EXIT_USAGE
        # exit 1 when the median start is over the target (foldquad/bench/startup.py)
        return EXIT_OK if run_startup_bench(json_output=args.json, runs=args.runs)["met"] else 1
    elif args.what == "stalls":
        from foldquad.bench.machine_stalls import format_summary, run_stall_probe
        if not 0.0 < args.probe_seconds <= 86_400.0:
            print(f"foldquad bench stalls: --probe-seconds must be in (0, 86400], got {args.probe_seconds}",
                  file=sys.stderr)
            return EXIT_USAGE
        r = run_stall_probe(args.probe_seconds, Path(args.probe_out))
        print(json.dumps(r, indent=2) if args.json else format_summary(r["summary"]))
        return EXIT_OK
    else:
        from foldquad.bench.run import run_bench
        if not 1 <= args.pairs <= 20:
            print(f"foldquad bench run: --pairs must be in [1, 20], got {args.pairs}", file=sys.stderr)
            return EXIT_USAGE
        run_bench(json_output=args.json, pairs=args.pairs)
        return EXIT_OK


def _sim(args: argparse.Namespace) -> int:
    from foldquad.sim.cli import run_sim_command
    return run_sim_command(args)


def _run(args: argparse.Namespace) -> int:
    from foldquad.run.cli import run_command
    return run_command(args)


def _campaign(args: argparse.Namespace) -> int:
    from foldquad.campaign.cli import campaign_command
    return campaign_command(args)


def _plot(args: argparse.Namespace) -> int:
    from foldquad.plots import plot_run
    written = plot_run(Path(args.dir))
    for p in written:
        print(p)
    return EXIT_OK


def _replay(args: argparse.Namespace) -> int:
    from foldquad.replay.cli import replay_command
    return replay_command(args)


def _endurance(args: argparse.Namespace) -> int:
    from foldquad_core.airframe import load_airframe
    from foldquad_core.hil.link_config import load_link_config
    from foldquad_sitl.sitl_process import load_sitl_config
    from foldquad.endurance import formation_endurance, report

    link, root = load_link_config(args.config)
    battery = load_sitl_config(root, link).battery
    if not 0.0 <= args.threshold < battery.initial_charge:
        print(f"foldquad: --threshold {args.threshold} must be in [0, initial_charge "
              f"{battery.initial_charge})", file=sys.stderr)
        return EXIT_USAGE
    rows = formation_endurance(load_airframe(args.airframe), battery, threshold=args.threshold)
    if args.json:
        print(json.dumps({"formations": [r.__dict__ for r in rows]}, indent=2))
    else:
        print(report(rows, battery, args.threshold))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    from firmware_model.control.attitude_mpc import AttitudeMpcTuning
    from foldquad_core.tunables import arg_choices
    from firmware_model.control.controllers import CONTROLLER_NAMES
    from foldquad.run.cli import add_run_arguments, run_option_parents

    parser = OneLineParser(prog="foldquad", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    quiet = "print only the acceptance line (and errors)"

    p = sub.add_parser("airframe", help="geometry, inertia, allocation and hover thrusts per formation",
                       parents=[shared_options(config=("foldquad", "airframe name in configs/airframes or a "
                                                                   "YAML path"))])
    p.add_argument("--formation", help="only this formation")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_airframe_report)
    asub = p.add_subparsers(dest="airframe_command")
    pf = asub.add_parser("fit", help="fit masses/dimensions to a table of formation inertias",
                         parents=[shared_options(config=("foldquad", "base airframe (its formations are the table)"),
                                                 out=(None, "write the fitted YAML here (default: print it)"))])
    pf.add_argument("--table", help="CSV: name,theta1_deg..theta4_deg,ixx_kgm2,iyy_kgm2,izz_kgm2")
    pf.add_argument("--fix", action="append", metavar="PARAM=VALUE", help="hold a parameter fixed")
    pf.set_defaults(func=_airframe_fit)

    p = sub.add_parser("sim", help="in-process closed loop of a scenario (no MAVLink)",
                       parents=[shared_options(seed=True, out=(None, "output folder (default runs/sim-<scenario>)"),
                                               quiet=quiet), estimator_options()])
    p.add_argument("--scenario", default="hover", help="scenario name in configs/scenarios or a YAML path")
    p.add_argument("--mode", choices=arg_choices(AttitudeMpcTuning, "model_mode"),
                   help="attitude-MPC model mode (default: tuning)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES,
                   help="the controller that flies (default: configs/tuning/controller.yaml)")
    p.add_argument("--compare-modes", action="store_true",
                   help="run switching and LPV on the same seed and print their switch transients")
    p.add_argument("--no-plot", action="store_true", help="skip the figures")
    p.set_defaults(func=_sim)

    p = sub.add_parser("run", help="fly a scenario through foldquad-sitl + foldquad-fc over MAVLink (the main job)",
                       parents=run_option_parents(quiet))
    add_run_arguments(p)
    p.set_defaults(func=_run)

    p = sub.add_parser("campaign", help="a Monte Carlo / grid campaign of runs on Dask, with results and a report")
    from foldquad.campaign.cli import add_campaign_arguments
    add_campaign_arguments(p)
    p.set_defaults(func=_campaign)

    p = sub.add_parser("plot", help="draw the figures of a run folder")
    p.add_argument("dir")
    p.set_defaults(func=_plot)

    p = sub.add_parser("replay", help="animate a run folder (top and side view, arms, rotors, trail) as GIF or MP4")
    from foldquad.replay.cli import add_replay_arguments
    add_replay_arguments(p)
    p.set_defaults(func=_replay)

    p = sub.add_parser("endurance", help="hover endurance per formation on the SITL's battery (configs/sitl.yaml)")
    p.add_argument("--config", default=str(CONFIGS_DIR / "sitl.yaml"), help="SITL config with the battery section")
    p.add_argument("--airframe", default="foldquad", help="airframe name in configs/airframes or a YAML path")
    p.add_argument("--threshold", type=float, default=0.07,
                   help="also report the time to this remaining charge (default 0.07 = BAT_CRIT_THR)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_endurance)

    p = sub.add_parser("bench", help="benchmarks that print figures")
    p.add_argument("what", choices=("plant", "mpc", "run", "latency", "gcs-link", "campaign", "hotpaths", "lifetime",
                                    "soak", "stall", "stalls", "rebuild", "tick", "controllers",
                                    "estimator", "startup"))
    p.add_argument("--json", action="store_true")
    p.add_argument("--short", action="store_true",
                   help="tick, controllers: a few seconds of each flight, to show the bench runs (figures not "
                        "representative)")
    p.add_argument("--controller", default="default", choices=("default", "paper"),
                   help="tick: the controller all its flights fly (default: default, the fullest: its disturbance "
                        "observers and delay compensation have parts)")
    p.add_argument("--estimator", default="ekf", choices=("ekf", "truth"),
                   help="tick: what the controller flies on (default: ekf, the onboard EKF has a part)")
    p.add_argument("--latencies-ms", default="0,5,10,20,30,50", help="latency: the sweep, ms")
    p.add_argument("--buses", default="sensor,actuator", choices=("sensor,actuator", "sensor", "actuator",
                                                                   "actuator,sensor"), help="latency: which buses")
    p.add_argument("--scenarios", default="hover,square", help="latency: scenarios (comma-separated)")
    p.add_argument("--controllers", default=None, help="latency: controllers to sweep (comma-separated, e.g. "
                                                        "paper,default; default: the tuning's)")
    p.add_argument("--jitter-fraction", type=float, default=0.0, help="latency: jitter = this x latency")
    p.add_argument("--soak-minutes", type=float, default=10.0, help="soak: flood duration, min (default 10)")
    p.add_argument("--soak-rate", type=float, default=1000.0, help="soak: flood rate, msg/s (default 1000)")
    p.add_argument("--soak-impairment", default="loss=0.1,latency_ms=50",
                   help="soak: foldquad-fc --gcs-impairment spec ('none' = perfect links)")
    p.add_argument("--soak-out", default="runs/bench-soak", help="soak: run folder")
    p.add_argument("--probe-seconds", type=float, default=600.0,
                   help="stalls: how long to probe every CPU for machine stalls, s (default 600)")
    p.add_argument("--probe-out", default="runs/bench-stalls", help="stalls: folder of the probes' records")
    p.add_argument("--stalls-ms", default="150,300,500", help="stall: controller stalls (SIGSTOP), ms of wall time")
    p.add_argument("--stall-repeat", type=int, default=1,
                   help="stall: stalls per run, the controller continued for 5 ms between two (default 1)")
    p.add_argument("--runs", type=int, default=5,
                   help="startup: starts of foldquad-fc, one after the other (default 5)")
    p.add_argument("--pairs", type=int, default=3,
                   help="run: lockstep + in-process pairs flown one after the other, the median ratio's "
                        "reported (default 3)")
    p.add_argument("--sim-hours", type=float, default=1.0,
                   help="lifetime: simulated hours of the soak (default 1; at --speed max ~2-3 min per hour)")
    p.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, UnknownFormationError) as exc:     # a ValueError elsewhere is a bug: traceback
        return usage_error("foldquad", exc)
    except BrokenPipeError:
        return EXIT_OK
    except KeyboardInterrupt:
        print("foldquad: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
