"""Identify the position MPC's first-order attitude model (tau, K) on the real closed loop.

Runs the closed-loop attitude MPC on the nonlinear plant (hovering, motors and mixer in the
loop, no noise), applies roll and pitch steps as the position MPC would (a new reference every
0.1 s, held in between), records the response and fits d(angle)/dt = (K·cmd − angle)/tau with
:func:`firmware_model.control.attitude_identification.fit_first_order_step` — per formation, then
averaged. With ``--write`` the result goes into ``configs/tuning/position_mpc.yaml``.

    .venv/bin/python tools/identify_attitude.py [--step-deg 5] [--write]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import sys

import numpy as np

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.messages import ActuatorCommand
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from firmware_model.control.attitude_identification import fit_first_order_step
from firmware_model.control.attitude_mpc import AttitudeMpc
from firmware_model.control.flight_controller import TUNING_FILE_POSITION, ControllerTuning, euler_rates


def step_response(formation: str, axis: int, step_rad: float, duration_s: float = 1.5):
    """Record (t, command, response) of one attitude step on the plant."""
    af = load_airframe()
    tun = ControllerTuning.load()
    sim = Simulator(af, SimulatorConfig(initial_position_ned_m=(0.0, 0.0, -50.0)),
                    np.random.default_rng(0), formation)
    mpc = AttitudeMpc(dataclasses.replace(tun.attitude, initial_formation=formation),
                      {f.name: f.inertia_table_kgm2 for f in af.formations})
    th = formation_angles(af, formation)
    n = int(round(duration_s * 100))
    t, cmd, resp = np.empty(n), np.empty(n), np.empty(n)
    ref = np.zeros(3)
    for k in range(n):
        tk = k * 0.01
        if k % 10 == 0:            # the position MPC's 10 Hz hold
            ref = np.zeros(3)
            if tk >= 0.2:
                ref[axis] = step_rad
        s = sim.truth()
        eul = quaternion_to_euler(*s.quaternion_wxyz)
        out = mpc.step(np.array(eul), euler_rates(eul, s.angular_velocity_frd_rad_s), ref)
        sim.apply(ActuatorCommand(0, out.torque_nm, af.hover_thrust_n, th, True))
        t[k], cmd[k], resp[k] = tk, ref[axis], eul[axis]
        sim.advance(10)
    return t, cmd, resp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step-deg", type=float, default=5.0)
    ap.add_argument("--write", action="store_true", help="write tau and K into the position-MPC tuning")
    ap.add_argument("--delay", action="store_true", help="also fit a dead time (the MPC model has none)")
    args = ap.parse_args(argv)
    if not (0.1 <= args.step_deg <= 12.0):
        print(f"--step-deg must be in [0.1, 12] (got {args.step_deg})", file=sys.stderr)
        return 2
    af = load_airframe()
    fits = {"roll": [], "pitch": []}
    print(f"{'formation':>9} {'axis':>5} {'tau_s':>7} {'K':>6} {'delay_s':>8} {'R2':>7}")
    for name in af.formation_names:
        for axis, label in ((0, "roll"), (1, "pitch")):
            t, c, y = step_response(name, axis, math.radians(args.step_deg))
            f = fit_first_order_step(t, c, y, estimate_delay=args.delay)
            fits[label].append(f)
            print(f"{name:>9} {label:>5} {f.time_constant_s:7.4f} {f.gain:6.3f} {f.delay_s:8.4f} {f.r_squared:7.4f}")
    result = {label: (float(np.mean([f.time_constant_s for f in v])), float(np.mean([f.gain for f in v])))
              for label, v in fits.items()}
    for label, (tau, k) in result.items():
        print(f"{label}: tau = {tau:.4f} s, K = {k:.4f} (mean over formations)")
    if args.write:
        text = TUNING_FILE_POSITION.read_text()
        for label, (tau, k) in result.items():
            text = re.sub(rf"^(  {label}_time_constant_s:) .*$", rf"\g<1> {tau:.4f}", text, flags=re.M)
            text = re.sub(rf"^(  {label}_gain:) .*$", rf"\g<1> {k:.4f}", text, flags=re.M)
        TUNING_FILE_POSITION.write_text(text)
        print(f"wrote {TUNING_FILE_POSITION}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
