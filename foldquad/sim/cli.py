"""``foldquad sim``: fly a scenario in process, write the run folder, print a summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from foldquad_core.airframe import load_airframe
from foldquad.sim.closed_loop import RunLog, check_acceptance, timed_run, write_run
from foldquad_core.scenario import Scenario, load_scenario
from firmware_model.control.flight_controller import ControllerTuning

#: Window after a formation change in which the transient error is measured, s.
TRANSIENT_WINDOW_S = 5.0


def print_summary(summary: dict, out_dir: Path | None = None) -> None:
    e, r = summary["position_error_max_m"], summary["position_error_rms_m"]
    print(f"scenario {summary['scenario']} ({summary['mode']}, controller {summary.get('controller')}, "
          f"model {summary.get('model_mode')}), "
          f"seed {summary['seed']}: {summary['sim_time_s']:.1f} s simulated in "
          f"{summary['wall_time_s']:.1f} s (x{summary['real_time_factor']} real time)")
    print(f"  after {summary['settled_after_s']} s: max |error| x {e['x']:.4f}  y {e['y']:.4f}  z {e['z']:.4f} m;"
          f"  rms x {r['x']:.4f}  y {r['y']:.4f}  z {r['z']:.4f} m")
    att = summary.get("attitude_tracking_rms_deg", {})
    if att.get("roll") is not None:
        print(f"  roll/pitch reference tracking rms {att['roll']:.3f} / {att['pitch']:.3f} deg")
    for f in summary["formations"]:
        m = f["motor_thrust_mean_n"]
        me = f["position_error_max_m"]
        ms = " ".join(f"{v:.2f}" for v in m) if m else "-"
        es = " ".join(f"{me[a]:.4f}" if me[a] is not None else "-" for a in "xyz")
        print(f"  {f['name']:>6} {f['t_start_s']:6.1f}-{f['t_end_s']:6.1f} s  motors {ms} N  max |err| {es} m")
    tq, tr = summary["torque_cmd_max_abs_nm"], summary["torque_cmd_rate_max_abs_nm"]
    print(f"  torque max |tau| {tq[0]:.4f} {tq[1]:.4f} {tq[2]:.4f} N m, max |dtau| {tr[0]:.4f} {tr[1]:.4f} "
          f"{tr[2]:.4f} N m/step, violations {summary['constraint_violations']}")
    sa, sp = summary["solver"]["attitude"], summary["solver"]["position"]
    print(f"  solve attitude p50 {sa['p50_us']} p99 {sa['p99_us']} max {sa['max_us']} us ({sa['failures']} failures); "
          f"position p50 {sp['p50_us']} p99 {sp['p99_us']} us ({sp['failures']} failures)")
    print(f"  waypoints reached {summary['mission']['items_reached']}/{summary['mission']['items_total']}")
    es = summary.get("estimator")
    if es and es.get("position_error_rms_m", [None])[0] is not None:
        pr, ar = es["position_error_rms_m"], es["attitude_error_rms_deg"]
        line = (f"  estimator {es['kind']}" + (f" ({es['aiding']})" if es.get("aiding") else "")
                + f": estimate - truth rms x {pr[0]:.4f} y {pr[1]:.4f} z {pr[2]:.4f} m, "
                f"roll/pitch/yaw {ar['roll']:.3f}/{ar['pitch']:.3f}/{ar['yaw']:.3f} deg")
        if es.get("update_p99_us") is not None:
            rej = ", ".join(f"{k} {v}" for k, v in es["innovation_rejections"].items() if v) or "none"
            line += f"; update p50 {es['update_p50_us']} p99 {es['update_p99_us']} us; rejections: {rej}"
        print(line)
    if out_dir is not None:
        print(f"  results in {out_dir}/ (summary.json, timeseries.csv, figures)")


def switch_transients(log: RunLog, window_s: float = TRANSIENT_WINDOW_S) -> list[dict]:
    """Max |position error| per axis in the window after each formation change."""
    d = log.data
    t = d["t_s"]
    err = np.stack([d["x_m"] - d["ref_x_m"], d["y_m"] - d["ref_y_m"], d["z_m"] - d["ref_z_m"]], axis=1)
    out = []
    for seg in log.formation_segments[1:]:
        m = (t >= seg["t_start_s"]) & (t < seg["t_start_s"] + window_s) & np.all(np.isfinite(err), axis=1)
        out.append({"to": seg["name"], "t_s": seg["t_start_s"],
                    "max_abs_error_m": np.max(np.abs(err[m]), axis=0).tolist() if np.any(m) else [np.nan] * 3})
    return out


def compare_modes(scenario: Scenario, seed: int, out_root: Path | None, controller: str | None = None) -> int:
    airframe = load_airframe(scenario.airframe)
    results = {}
    for mode in ("switching", "lpv"):
        log, summary = timed_run(scenario, airframe, ControllerTuning.load(model_mode=mode, controller=controller),
                                 seed=seed)
        results[mode] = (log, summary)
        if out_root is not None:
            write_run(out_root / mode, log, summary)
    print(f"formation-switch transients, scenario {scenario.name}, seed {seed}: max |error| in the "
          f"{TRANSIENT_WINDOW_S:.0f} s after each change (mm)")
    print(f"  {'change':>12} | {'switching x/y/z':>24} | {'LPV x/y/z':>24} | LPV - switching (sum)")
    tot = {"switching": 0.0, "lpv": 0.0}
    ts_s = switch_transients(results["switching"][0])
    ts_l = switch_transients(results["lpv"][0])
    for a, b in zip(ts_s, ts_l):
        ea, eb = np.array(a["max_abs_error_m"]) * 1e3, np.array(b["max_abs_error_m"]) * 1e3
        tot["switching"] += float(ea.sum())
        tot["lpv"] += float(eb.sum())
        label = "-> {} @{:.1f}s".format(a["to"], a["t_s"])
        print(f"  {label:>12} | {ea[0]:7.2f} {ea[1]:7.2f} {ea[2]:7.2f}  | "
              f"{eb[0]:7.2f} {eb[1]:7.2f} {eb[2]:7.2f}  | {eb.sum() - ea.sum():+.2f}")
    for mode in ("switching", "lpv"):
        s = results[mode][1]
        e = s["position_error_max_m"]
        fails = check_acceptance(s, scenario)
        print(f"  {mode:>9}: overall max |error| x {e['x']:.4f} y {e['y']:.4f} z {e['z']:.4f} m, "
              f"acceptance {'PASS' if not fails else 'FAIL: ' + '; '.join(fails)}")
    if tot["switching"] > 0:
        print(f"  sum of transient maxima: switching {tot['switching']:.2f} mm, LPV {tot['lpv']:.2f} mm "
              f"({100 * (tot['lpv'] - tot['switching']) / tot['switching']:+.1f} %)")
    ok = all(not check_acceptance(results[m][1], scenario) for m in results)
    return 0 if ok else 1


def run_sim_command(args: argparse.Namespace) -> int:
    airframe = load_airframe()
    scenario = load_scenario(args.scenario, airframe.formation_names)
    if scenario.airframe != "foldquad":
        airframe = load_airframe(scenario.airframe)
    seed = scenario.seed if args.seed is None else args.seed
    out = Path(args.out) if args.out else Path("runs") / f"sim-{scenario.name}"
    if args.compare_modes:
        return compare_modes(scenario, seed, out, args.controller)
    tuning = ControllerTuning.load(model_mode=args.mode, controller=args.controller)
    log, summary = timed_run(scenario, airframe, tuning, seed=seed, estimator=args.estimator, aiding=args.aiding,
                             log=(lambda text: None) if args.quiet else None)
    write_run(out, log, summary)
    if not args.no_plot:
        from foldquad.plots import plot_run
        plot_run(out)
    if not args.quiet:
        print_summary(summary, out)
    fails = check_acceptance(summary, scenario)
    if fails:
        print("acceptance FAILED: " + "; ".join(fails), file=sys.stderr)
        return 1
    print("acceptance: PASS")
    return 0
