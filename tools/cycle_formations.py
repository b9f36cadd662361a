"""Fly to a list of waypoints and change formation at each one (MAV_CMD_USER_1, 31010).

A ground-station script on the ``foldquad.gcs`` client API — copy it and edit it. It arms,
takes off, and for each waypoint flies there (DO_REPOSITION), waits until the vehicle
holds within ``--radius``, then commands the next formation of ``--formations`` and
reports the change's progress and the arm angles it ended with; at the end it lands.

    .venv/bin/python tools/cycle_formations.py                       # 1 m square, H Y T X
    .venv/bin/python tools/cycle_formations.py --alt 2 --waypoints 2,0 2,2 --formations T X

Waypoints are ``NORTH,EAST`` in metres from home, flown at ``--alt`` m above home; the
formations are cycled (waypoint i gets formation i mod their number). If a waypoint is
not reached or a formation change is refused or fails, the vehicle is told to land.

Exit codes: 0 every waypoint reached, every formation change accepted, landed; 1 the
vehicle refused a command, a waypoint was not reached in time, a formation change failed
or the landing was not seen; 2 bad command line (unknown formation, bad waypoint);
3 no heartbeat or no answer; 4 the connection could not be opened; 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys

from foldquad import gcs


def north_east(text: str) -> tuple[float, float]:
    """``"N,E"`` → (north, east), m."""
    try:
        n, e = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"waypoint {text!r} is not NORTH,EAST in metres") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise argparse.ArgumentTypeError(f"waypoint {text!r} is not finite")
    return n, e


def deg(angles_rad) -> str:
    return "/".join(f"{math.degrees(a):.1f}" for a in angles_rad) + " deg"


def fly(args) -> int:
    formations = gcs.airframe_formations()
    for name in args.formations:                        # check them all before flying
        try:
            gcs.formation_index(name, tuple(formations))
        except ValueError as exc:
            raise gcs.GcsError(str(exc), gcs.EXIT_USAGE) from None
    with gcs.connect(args.url, timeout_s=args.heartbeat_timeout) as link:
        link.require(link.arm(force=args.force), "arm")
        print("armed")
        link.require(link.takeoff(args.alt), f"takeoff to {args.alt:g} m")
        try:
            if not link.wait_position(0.0, 0.0, -args.alt, radius_m=args.radius, timeout_s=args.timeout):
                raise gcs.GcsError(f"take-off: not holding at {args.alt:g} m after {args.timeout:g} s",
                                   gcs.EXIT_REJECTED)
            print(f"holding at {args.alt:g} m")
            for i, (n, e) in enumerate(args.waypoints):
                link.require(link.goto(n, e, args.alt), f"waypoint {i}")
                if not link.wait_position(n, e, -args.alt, radius_m=args.radius, timeout_s=args.timeout):
                    raise gcs.GcsError(f"waypoint {i} ({n:+.2f}, {e:+.2f}) m not reached after "
                                       f"{args.timeout:g} s", gcs.EXIT_REJECTED)
                p = link.telemetry.position_ned_m
                print(f"waypoint {i} reached at NED ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m")
                name = args.formations[i % len(args.formations)].upper()
                res = link.set_formation(name, time_limit_s=args.time_limit,
                                         on_progress=lambda pct, name=name: print(f"  formation {name}: {pct} %"))
                link.require(res, f"formation {name}")
                arms = link.record_actuators(0.0, timeout_s=args.timeout)      # the next actuator report
                print(f"  formation {name}: {res.result_name}, arms {deg(arms[-1].arm_angles_rad) if arms else '?'}")
        except BaseException:
            with contextlib.suppress(gcs.GcsError):     # whatever went wrong: come down
                link.land()
            raise
        link.require(link.land(), "land")
        if not link.wait_landed(args.timeout):
            raise gcs.GcsError(f"landing not seen after {args.timeout:g} s", gcs.EXIT_REJECTED)
        p = link.telemetry.position_ned_m
        print(f"landed at NED ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m")
    return gcs.EXIT_OK


def main(argv=None) -> int:
    p = gcs.script_parser("cycle_formations",
                          "Fly to waypoints and change formation at each one (MAV_CMD_USER_1 31010).")
    p.add_argument("--waypoints", nargs="+", type=north_east, metavar="N,E",
                   default=[(1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)],
                   help="waypoints, m north,east of home (default: a 1 m square back to home)")
    p.add_argument("--formations", nargs="+", default=["H", "Y", "T", "X"], metavar="NAME",
                   help="formations to cycle through, one per waypoint (default H Y T X)")
    p.add_argument("--alt", type=gcs.positive_float, default=1.5, metavar="M", help="altitude above home, m (default 1.5)")
    p.add_argument("--radius", type=gcs.positive_float, default=0.15, metavar="M",
                   help="a waypoint is reached within this distance, m, moving < 0.1 m/s (default 0.15)")
    p.add_argument("--time-limit", type=gcs.non_negative_float, default=0.0, metavar="S",
                   help="formation transition time limit, s (0 = the vehicle's FRM_TRANS_T)")
    p.add_argument("--timeout", type=gcs.positive_float, default=60.0, metavar="S",
                   help="wall-clock limit of each step (take-off, leg, landing), s (default 60)")
    p.add_argument("--force", action="store_true", help="force arming (skip the pre-arm checks)")
    args = p.parse_args(argv)
    return gcs.run_script("cycle_formations", lambda: fly(args))


if __name__ == "__main__":
    sys.exit(main())
