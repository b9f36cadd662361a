"""Tune the PID baseline's rate loop for this airframe, starting from PX4's defaults (shown, not guessed).

Flies the hover with the four formations packed into 28 s (X, then H at 10 s, Y at 16 s, T at
22 s; the scenario's noise, seed 1, the 3 s formation ramps) in process with ``controller: pid``,
on a grid of the rate-loop gain ``MC_ROLLRATE_K = MC_PITCHRATE_K`` (PX4's 1.0 down) and the
rate I ``MC_ROLLRATE_I = MC_PITCHRATE_I`` (PX4's 0.2 up): every pair, as a one-at-a-time sweep
stops at the K that PX4's small I needs. Every other gain stays PX4's. Each run is scored by its worst ratio measured / bound over the hover's acceptance: max
|position error| per axis against 0.04 / 0.04 / 0.02 m, max |torque| against 0.1 N·m and max
|torque change per tick| against 0.03 N·m (the attitude MPC's own limits); below 1 keeps them
all. The pair with the smallest worst ratio is chosen. Prints the table and draws
``--figure`` (default docs/figures/pid_tuning.png).

    PYTHONPATH=$PWD python tools/tune_pid.py [--figure FILE] [--quick]

``--quick`` flies 2 x 2 pairs (a smoke check; the committed figure is the full grid, 20 runs, ~20 min at load 14).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from foldquad_core.airframe import load_airframe
from foldquad_core.scenario import FormationChange, load_scenario
from foldquad.sim.closed_loop import run_closed_loop, summarize
from firmware_model.control.flight_controller import ControllerTuning
from firmware_model.control.pid.tuning import PidTuning, RatePidTuning

K_LEVELS = (1.0, 0.7, 0.5, 0.35, 0.25)
I_LEVELS = (0.2, 0.6, 1.2, 2.0)
BOUNDS = {"x": 0.04, "y": 0.04, "z": 0.02}
TORQUE_BOUND_NM = 0.1
TORQUE_RATE_BOUND_NM = 0.03
FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "pid_tuning.png"


def tuning_scenario():
    af = load_airframe()
    s = load_scenario("hover", af.formation_names)
    return af, dataclasses.replace(s, duration_s=28.0, formation_schedule=[
        FormationChange(10.0, "H"), FormationChange(16.0, "Y"), FormationChange(22.0, "T")])


def fly(rate: RatePidTuning) -> dict:
    """One run with PX4's position and attitude gains and ``rate``; its scores."""
    af, scen = tuning_scenario()
    stock = PidTuning()
    tuning = dataclasses.replace(ControllerTuning.load(controller="pid"),
                                 pid=PidTuning(stock.position, stock.attitude, rate))
    t0 = time.perf_counter()
    log = run_closed_loop(scen, af, tuning, seed=scen.seed)
    s = summarize(log, scen, mode="in-process", model_mode="pid", wall_time_s=time.perf_counter() - t0,
                  seed=scen.seed)
    err = s["position_error_max_m"]
    tq = max(s["torque_cmd_max_abs_nm"])
    dtq = max(s["torque_cmd_rate_max_abs_nm"])
    ratios = {f"error {a}": err[a] / BOUNDS[a] for a in "xyz"}
    ratios["|torque|"] = tq / TORQUE_BOUND_NM
    ratios["|torque change|"] = dtq / TORQUE_RATE_BOUND_NM
    worst_formation = max(s["formations"], key=lambda f: max(f["position_error_max_m"][a] / BOUNDS[a] for a in "xyz"))
    return {"error": err, "torque": tq, "torque_rate": dtq, "ratios": ratios, "worst": max(ratios.values()),
            "worst_formation": worst_formation["name"]}


def grid(ks, iis) -> list[dict]:
    """Every (K, I) pair flown, with its scores."""
    stock = PidTuning().rate
    rows = []
    for k in ks:
        for i in iis:
            r = fly(dataclasses.replace(stock, roll_rate_k=k, pitch_rate_k=k, roll_rate_i=i, pitch_rate_i=i))
            r |= {"k": k, "i": i}
            rows.append(r)
            e = r["error"]
            print(f"K {k:<5g} I {i:<5g} max|error| x/y/z {1e3 * e['x']:7.1f} {1e3 * e['y']:6.1f} {1e3 * e['z']:6.1f} mm  "
                  f"max|tau| {1e3 * r['torque']:7.1f} mN·m  max|dtau| {1e3 * r['torque_rate']:7.1f} mN·m/tick  "
                  f"worst ratio {r['worst']:7.2f} (position error largest in {r['worst_formation']})", flush=True)
    return rows


def figure(path: Path, rows: list[dict], ks, iis, best: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    ax = axes[0]
    worst = np.array([[next(r["worst"] for r in rows if r["k"] == k and r["i"] == i) for i in iis] for k in ks])
    im = ax.imshow(np.log10(worst), cmap="RdYlGn_r", vmin=-1, vmax=1, aspect="auto")
    for a in range(len(ks)):
        for b in range(len(iis)):
            ax.text(b, a, f"{worst[a, b]:.2f}", ha="center", va="center", fontsize=8,
                    fontweight="bold" if (ks[a], iis[b]) == (best["k"], best["i"]) else "normal")
    ax.set_xticks(range(len(iis)), [f"{i:g}" for i in iis])
    ax.set_yticks(range(len(ks)), [f"{k:g}" for k in ks])
    ax.set_xlabel("MC_ROLLRATE_I = MC_PITCHRATE_I (PX4: 0.2)")
    ax.set_ylabel("MC_ROLLRATE_K = MC_PITCHRATE_K (PX4: 1)")
    ax.set_title("worst measured / bound (< 1 keeps every bound)", fontsize=10)
    fig.colorbar(im, ax=ax, label="log10 ratio")
    ax = axes[1]
    sel = [r for r in rows if r["i"] == best["i"]]
    x = [r["k"] for r in sel]
    for key, style in (("error x", "o-"), ("error z", "s-"), ("|torque|", "^--"), ("|torque change|", "v--")):
        ax.plot(x, [r["ratios"][key] for r in sel], style, label=key)
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.invert_xaxis()
    ax.set_xlabel(f"MC_ROLLRATE_K = MC_PITCHRATE_K (rate I = {best['i']:g})")
    ax.set_ylabel("measured / bound")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.suptitle("PID baseline on the foldable airframe, from PX4's gains: hover X → H → Y → T (28 s, 3 s ramps)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--figure", type=Path, default=FIGURE)
    ap.add_argument("--quick", action="store_true", help="2 x 2 levels (a smoke check, not the committed figure)")
    args = ap.parse_args(argv)
    if args.figure.suffix.lower() not in (".png", ".svg", ".pdf"):
        ap.error(f"--figure {args.figure}: expected a .png, .svg or .pdf file")
    ks = (K_LEVELS[0], K_LEVELS[4]) if args.quick else K_LEVELS
    iis = (I_LEVELS[0], I_LEVELS[2]) if args.quick else I_LEVELS
    rows = grid(ks, iis)
    best = min(rows, key=lambda r: r["worst"])
    figure(args.figure, rows, ks, iis, best)
    print(f"chosen: MC_ROLLRATE_K = MC_PITCHRATE_K = {best['k']:g}, MC_ROLLRATE_I = MC_PITCHRATE_I = {best['i']:g} "
          f"(worst ratio {best['worst']:.2f}: {', '.join(f'{k} {v:.2f}' for k, v in best['ratios'].items())}); "
          f"figure {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
