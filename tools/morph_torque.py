"""What a fast formation change asks of the torque, and what the morphing preview does with it.

1. The table: per change of the hover and the square (X -> H, H -> Y, Y -> T, T -> X) and ramp,
   the peak pitch torque that the motors' 25 ms lag leaves out of the hover-thrust
   redistribution (``v = tau_m [dM/dt M^-1 (m g, 0, 0, 0)]``, the servos' rate limit and lag
   included: :class:`firmware_model.control.morph_preview.MorphPreview`), its impulse
   ``J = int v dt`` (independent of the ramp), and how long the torque bounds need to deliver it
   (``J / 0.1 N m``, ``J / 0.02 N m``): a ramp shorter than that cannot be flown inside the
   bound with the attitude held, whatever the controller.
2. The figure (``--figure``, default docs/figures/morph_preview.png): the hover's Y -> T change
   at 0.25 s ramps (t = 45 s, seed of the scenario), paper, default without the preview, with it
   and the servos at once (MPC_MORPH_DLY 0), and the preset (the servos 100 ms after the
   command): the lag torque, the commanded pitch torque, the pitch and the x error.

    PYTHONPATH=$PWD python tools/morph_torque.py [--figure FILE] [--no-figure]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.scenario import load_scenario
from foldquad.sim.closed_loop import run_closed_loop
from firmware_model.control.control_law import ArmTrajectory
from firmware_model.control.flight_controller import ControllerTuning
from firmware_model.control.morph_preview import MorphPreview

FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "morph_preview.png"
CHANGES = (("X", "H"), ("H", "Y"), ("Y", "T"), ("T", "X"))
RAMPS_S = (0.25, 0.5, 1.0, 3.0)
RATE_HZ = 100


def lag_torque(start: str, end: str, ramp_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, v (N, 3)) of a change at hover thrust, from its command to the arms' rest."""
    af = load_airframe()
    traj = ArmTrajectory(formation_angles(af, start), formation_angles(af, end), 0.0, ramp_s, "smoothstep")
    n = int(round((ramp_s + 0.3) * RATE_HZ))
    prev = MorphPreview(af, RATE_HZ, n)
    k = prev.update(0.0, traj, formation_angles(af, start), traj.at(0.0))
    v = prev.offsets(k, af.hover_thrust_n, np.zeros(3))
    return np.arange(n) / RATE_HZ, v


def table() -> list[str]:
    lines = ["| change | ramp (s) | peak lag torque x / y (N m) | impulse J_y (N m s) | J / 0.1 N m (s) | J / 0.02 N m (s) |",
             "|---|---|---|---|---|---|"]
    for a, b in CHANGES:
        for r in RAMPS_S:
            _, v = lag_torque(a, b, r)
            j = float(v[:, 1].sum()) / RATE_HZ
            lines.append(f"| {a} → {b} | {r:g} | {np.abs(v[:, 0]).max():.3f} / {np.abs(v[:, 1]).max():.3f} | "
                         f"{j:+.4f} | {abs(j) / 0.1:.2f} | {abs(j) / 0.02:.2f} |")
    return lines


def figure(path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=48.0)
    runs = {}
    for label, ctrl, parts in (("paper", "paper", None), ("default, no preview", "default", {"morph_preview": 0}),
                               ("default + preview, servos at once", "default", {"morph_servo_delay_ms": 0.0}),
                               ("default + preview, servos +100 ms (preset)", "default", {})):
        t = ControllerTuning.load(controller=ctrl)
        t = dataclasses.replace(t, formation=dataclasses.replace(t.formation, transition_time_s=0.25))
        if parts is not None:
            t = dataclasses.replace(t, controller=dataclasses.replace(
                t.controller, parts=dataclasses.replace(t.controller.parts, **parts)))
        runs[label] = run_closed_loop(sc, af, t)
    tv, v = lag_torque("Y", "T", 0.25)
    fig, ax = plt.subplots(4, 1, figsize=(7.5, 8.5), sharex=True)
    ax[0].plot(45.0 + tv, v[:, 1], "k", label="lag torque v_y, servos at once")
    ax[0].plot(45.1 + tv, v[:, 1], "k--", label="servos +100 ms")
    ax[0].axhline(0.1, color="r", lw=0.8, ls="--", label="torque limit 0.1 N m")
    ax[0].axhline(-0.1, color="r", lw=0.8, ls="--")
    for label, log in runs.items():
        t = log.column("t_s")
        ax[1].plot(t, log.column("torque_cmd_y_nm"), label=label)
        ax[2].plot(t, np.degrees(log.column("pitch_rad")), label=label)
        ax[3].plot(t, 1e3 * (log.column("x_m") - log.column("ref_x_m")), label=label)
    ax[1].axhline(0.1, color="r", lw=0.8, ls="--")
    ax[1].axhline(-0.1, color="r", lw=0.8, ls="--")
    ax[3].axhline(40, color="r", lw=0.8, ls="--", label="paper's bound 40 mm")
    ax[3].axhline(-40, color="r", lw=0.8, ls="--")
    ax[0].set_ylabel("N m")
    ax[1].set_ylabel("τy command (N m)")
    ax[2].set_ylabel("pitch (deg)")
    ax[3].set_ylabel("x error (mm)")
    ax[3].set_ylim(-150, 150)
    ax[3].set_xlabel("t (s): Y → T commanded at 45 s, ramp 0.25 s")
    ax[3].set_xlim(44.8, 47.5)
    for a in ax:
        a.legend(fontsize=7, loc="upper right")
        a.grid(alpha=0.3)
    fig.suptitle("hover, Y → T at 0.25 s: the motor lag's torque and the morphing preview")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--figure", type=Path, default=FIGURE)
    ap.add_argument("--no-figure", action="store_true")
    args = ap.parse_args()
    print("\n".join(table()))
    if not args.no_figure:
        figure(args.figure)
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
