"""Fly a mission file: upload it, arm, start AUTO.MISSION and follow it to the landing.

A ground-station script on the ``foldquad.gcs`` client API — copy it and edit it. It
prints each vehicle answer, each item reached and where the flight ended.

    .venv/bin/python tools/fly_mission.py configs/missions/hover_formations.plan
    .venv/bin/python tools/fly_mission.py --url udpin:127.0.0.1:14540 configs/missions/square_4m.txt

Missions are QGroundControl ``.plan`` or QGC WPL 110 (``.txt``/``.waypoints``) files.

Exit codes: 0 every item reached and the vehicle landed (or holds, for a mission that
does not land); 1 the vehicle refused the upload, the arming or the start, or the mission
ended before its last item; 2 bad command line or mission file; 3 no heartbeat or no
answer; 4 the connection could not be opened; 130 interrupted.
"""

from __future__ import annotations

import sys

from foldquad import gcs
from foldquad.gcs.mission_files import read_mission_file


def fly(args) -> int:
    items = read_mission_file(args.file).items            # ConfigError (exit 2) names the line
    if not items:
        raise gcs.GcsError(f"{args.file}: the mission is empty", gcs.EXIT_USAGE)
    with gcs.connect(args.url, timeout_s=args.heartbeat_timeout) as link:
        flight = gcs.fly_mission(link, items, timeout_s=args.timeout, force_arm=args.force, log=print)
    done = flight.last_item_reached and (flight.landed or flight.holding)
    return gcs.EXIT_OK if done else gcs.EXIT_REJECTED


def main(argv=None) -> int:
    p = gcs.script_parser("fly_mission", "Upload a mission file, arm, start it and follow it to the landing.")
    p.add_argument("file", help="mission file (.plan, or WPL 110 .txt/.waypoints)")
    p.add_argument("--timeout", type=gcs.positive_float, default=600.0, metavar="S",
                   help="give up following the mission after this long, s of wall time (default 600)")
    p.add_argument("--force", action="store_true", help="force arming (skip the pre-arm checks)")
    args = p.parse_args(argv)
    return gcs.run_script("fly_mission", lambda: fly(args))


if __name__ == "__main__":
    sys.exit(main())
