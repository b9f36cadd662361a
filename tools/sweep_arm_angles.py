"""Sweep the arm angles in hover and record the motor thrusts to a CSV file.

A ground-station script on the ``foldquad.gcs`` client API — copy it and edit it. It arms,
takes off, and for each angle of ``--angles`` sets the arms of ``--arms`` to it
(MAV_CMD_DO_SET_ACTUATOR; the other arms stay), lets the vehicle settle for ``--settle`` s
of vehicle time, then averages ACTUATOR_OUTPUT_STATUS (motor thrusts, measured arm angles)
over ``--window`` s of vehicle time into one CSV row. Then it puts the arms back where
they were, lands, and restores the stream rate it raised.

    .venv/bin/python tools/sweep_arm_angles.py --csv rear_arms.csv      # arms 2, 3: 45 60 75 90 deg
    .venv/bin/python tools/sweep_arm_angles.py --arms 1 2 3 4 --angles 45 30 15 0 --csv x_to_h.csv

Arbitrary arm angles need the vehicle's LPV attitude model: start the controller with
``foldquad-fc --mode lpv`` (there is no parameter for it; in switching mode the vehicle
answers DO_SET_ACTUATOR with DENIED). The script checks this on the ground before arming,
by commanding the angles the arms already have.

CSV columns: ``point``, ``vehicle_time_s`` (start of the window), ``arm1_cmd_deg`` …
``arm4_cmd_deg`` (commanded), ``arm1_deg`` … ``arm4_deg`` and ``thrust1_n`` …
``thrust4_n`` (means over the window), ``thrust_total_n``, ``samples``.

Exit codes: 0 every point recorded and landed; 1 the vehicle refused (e.g. DENIED: not
in LPV mode) or a change failed, no actuator samples came, or the landing was not seen;
2 bad command line; 3 no heartbeat or no answer; 4 the connection could not be opened;
130 interrupted.
"""

from __future__ import annotations

import contextlib
import csv
import math
import sys

from foldquad import gcs
from foldquad_core.mavlink2 import mavlink2

COLUMNS = (["point", "vehicle_time_s"] + [f"arm{i}_cmd_deg" for i in range(1, 5)]
           + [f"arm{i}_deg" for i in range(1, 5)] + [f"thrust{i}_n" for i in range(1, 5)]
           + ["thrust_total_n", "samples"])


def mean(values) -> float:
    return sum(values) / len(values)


def sweep(args) -> int:
    for a in args.angles:                               # check before flying
        if not (math.isfinite(a) and 0.0 <= a <= gcs.ARM_ANGLE_MAX_DEG):
            raise gcs.GcsError(f"arm angle {a!r} deg is outside 0 .. {gcs.ARM_ANGLE_MAX_DEG:g} deg", gcs.EXIT_USAGE)
    try:
        out = open(args.csv, "w", newline="") if args.csv != "-" else contextlib.nullcontext(sys.stdout)
    except OSError as exc:
        raise gcs.GcsError(f"--csv {args.csv}: {exc.strerror}", gcs.EXIT_USAGE) from None
    with out as out, gcs.connect(args.url, timeout_s=args.heartbeat_timeout) as link:
        rows = csv.writer(out)
        rows.writerow(COLUMNS)
        start = link.record_actuators(0.0, timeout_s=args.timeout)
        if not start:
            raise gcs.GcsError("no ACTUATOR_OUTPUT_STATUS from the vehicle", gcs.EXIT_NO_ANSWER)
        # where the arms are, to 0.1 deg (inside the servo range: float32 telemetry)
        start_deg = [round(min(max(math.degrees(a), 0.0), 90.0), 1) for a in start[-1].arm_angles_rad]
        # LPV check on the ground: the angles the arms already have (nothing moves)
        link.require(link.set_arm_angles(start_deg), "arm angles (LPV check)")
        link.require(link.set_message_interval(mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, args.rate),
                     "ACTUATOR_OUTPUT_STATUS rate")
        link.require(link.arm(force=args.force), "arm")
        link.require(link.takeoff(args.alt), f"takeoff to {args.alt:g} m")
        try:
            if not link.wait_position(0.0, 0.0, -args.alt, radius_m=0.15, timeout_s=args.timeout):
                raise gcs.GcsError(f"take-off: not holding at {args.alt:g} m", gcs.EXIT_REJECTED)
            for k, angle in enumerate(args.angles):
                cmd = [angle if i + 1 in args.arms else start_deg[i] for i in range(4)]
                link.require(link.set_arm_angles(cmd), f"point {k}: arms {cmd} deg")
                if not link.wait_vehicle_time(args.settle, timeout_s=args.timeout):
                    raise gcs.GcsError(f"point {k}: the vehicle's clock stopped", gcs.EXIT_NO_ANSWER)
                s = link.record_actuators(args.window, timeout_s=args.timeout)
                if not s:
                    raise gcs.GcsError(f"point {k}: no actuator samples", gcs.EXIT_REJECTED)
                arms = [mean([math.degrees(x.arm_angles_rad[i]) for x in s]) for i in range(4)]
                thrusts = [mean([x.motor_thrusts_n[i] for x in s]) for i in range(4)]
                rows.writerow([k, f"{s[0].vehicle_time_s:.3f}", *(f"{a:g}" for a in cmd),
                               *(f"{a:.3f}" for a in arms), *(f"{t:.4f}" for t in thrusts),
                               f"{sum(thrusts):.4f}", len(s)])
                out.flush()
                print(f"point {k}: arms {'/'.join(f'{a:.1f}' for a in arms)} deg, thrusts "
                      f"{'/'.join(f'{t:.3f}' for t in thrusts)} N ({len(s)} samples)", file=sys.stderr)
            link.require(link.set_arm_angles(start_deg), "arms back")
        except BaseException:
            with contextlib.suppress(gcs.GcsError):     # whatever went wrong: come down
                link.land()
            raise
        finally:
            with contextlib.suppress(gcs.GcsError):     # interval 0 = the vehicle's default rate
                link.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                             [mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 0.0])
        link.require(link.land(), "land")
        if not link.wait_landed(args.timeout):
            raise gcs.GcsError("landing not seen", gcs.EXIT_REJECTED)
        print("landed", file=sys.stderr)
    return gcs.EXIT_OK


def main(argv=None) -> int:
    p = gcs.script_parser("sweep_arm_angles",
                          "Sweep arm angles in hover (DO_SET_ACTUATOR, LPV mode) and record the motor "
                          "thrusts to CSV.")
    p.add_argument("--angles", nargs="+", type=float, default=[45.0, 60.0, 75.0, 90.0], metavar="DEG",
                   help="arm angles to visit, deg, 0 sideways .. 90 along the body (default 45 60 75 90)")
    p.add_argument("--arms", nargs="+", type=int, choices=(1, 2, 3, 4), default=[2, 3], metavar="N",
                   help="which arms (1..4) sweep; the others keep their angle (default 2 3: the rear arms)")
    p.add_argument("--csv", default="-", metavar="FILE", help="CSV output (default - = stdout)")
    p.add_argument("--alt", type=gcs.positive_float, default=1.5, metavar="M", help="hover altitude above home, m (default 1.5)")
    p.add_argument("--settle", type=gcs.non_negative_float, default=1.0, metavar="S",
                   help="vehicle time to wait after each change, s (default 1)")
    p.add_argument("--window", type=gcs.positive_float, default=2.0, metavar="S",
                   help="vehicle time to average the thrusts over, s (default 2)")
    p.add_argument("--rate", type=gcs.positive_float, default=50.0, metavar="HZ",
                   help="ACTUATOR_OUTPUT_STATUS rate during the sweep, Hz of wall time (default 50)")
    p.add_argument("--timeout", type=gcs.positive_float, default=60.0, metavar="S",
                   help="wall-clock limit of each step, s (default 60)")
    p.add_argument("--force", action="store_true", help="force arming (skip the pre-arm checks)")
    args = p.parse_args(argv)
    return gcs.run_script("sweep_arm_angles", lambda: sweep(args))


if __name__ == "__main__":
    sys.exit(main())
