"""``foldquad-gcs``: the command line on top of :mod:`foldquad.gcs.client` (see that module for
the subcommands, exit codes and timing).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from foldquad_core.mission_wire import DEFAULT_FORMATION_NAMES, MissionResult, RawMissionItem
from foldquad.gcs.script import run_script
from foldquad.gcs.client import CommandAck, LinkTiming, VehicleLink, airframe_formations, fly_mission
from foldquad.gcs.protocol import (
    DEFAULT_URL,
    EXIT_OK,
    EXIT_REJECTED,
    EXIT_USAGE,
    FORCE_ARM_MAGIC,
    PX4_MODE_AUTO_LOITER,
    PX4_MODE_AUTO_MISSION,
    GcsError,
    formation_index,
    mission_result_name,
    px4_custom_mode,
    px4_mode_name,
)
from foldquad_core.cli_options import NON_NEGATIVE, OneLineParser, bounded  # noqa: E402
from foldquad_core.config import ConfigError  # noqa: E402
from foldquad_core.signing import SigningError, SigningState, is_loopback_host


# ======================================================================================
# Command-line tool
# ======================================================================================
def _formations_rad() -> tuple[tuple[str, ...], dict[str, tuple[float, ...]]]:
    """Formation names (index order of the formation command) and arm angles from the airframe."""
    try:
        forms = airframe_formations()
    except ConfigError:
        return DEFAULT_FORMATION_NAMES, {}
    return tuple(forms), dict(forms)


def _print_command(label: str, res: CommandAck, out: TextIO) -> int:
    extra = f" after {res.attempts} attempts" if res.attempts > 1 else ""
    print(f"{label}: {res.result_name}{extra}", file=out)
    return EXIT_OK if res.accepted else EXIT_REJECTED


def _mode_command(link: VehicleLink, label: str, mode: tuple[int, int], out: TextIO) -> int:
    res = link.set_mode(*mode)
    code = _print_command(label, res, out)
    if res.accepted:
        name = px4_mode_name(px4_custom_mode(*mode))
        if link.wait_mode(*mode):
            print(f"  mode now {name}", file=out)
        else:
            print(f"  warning: accepted, but the heartbeat still says {link.telemetry.mode}", file=out)
    return code


def _read_mission(path: str) -> list[RawMissionItem]:
    from foldquad.gcs.mission_files import read_mission_file
    return list(read_mission_file(path).items)


def _do_upload(link: VehicleLink, path: str, out: TextIO) -> int:
    items = _read_mission(path)
    res = link.upload_mission(items)
    print(f"upload {path}: {len(items)} items: {mission_result_name(res)}", file=out)
    return EXIT_OK if res == MissionResult.ACCEPTED else EXIT_REJECTED


def _do_download(link: VehicleLink, path: str, out: TextIO) -> int:
    from foldquad.gcs.mission_files import load_mission_home, write_mission_file
    from foldquad_core.geo import HomePosition
    items = link.download_mission()
    home = None
    if Path(path).suffix == ".plan":
        link.home_amsl_m()
        tel = link.telemetry
        if tel.home_lat_lon_deg is not None and tel.home_amsl_m is not None:
            home = HomePosition(tel.home_lat_lon_deg[0], tel.home_lat_lon_deg[1], tel.home_amsl_m)
        else:
            home = load_mission_home()
            print("  note: no HOME_POSITION from the vehicle; plannedHomePosition taken from "
                  "configs/missions/settings.yaml", file=out)
    write_mission_file(path, items, home)
    print(f"download: {len(items)} items written to {path}", file=out)
    return EXIT_OK


def _do_formation(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    names, _ = _formations_rad()
    try:
        idx = formation_index(args.name, names)
    except ValueError as exc:
        raise GcsError(str(exc), EXIT_USAGE) from None
    label = f"formation {names[idx]}"
    limit = float(args.time_limit)
    shown: list[int] = []

    def progress(p: int) -> None:
        shown.append(p)
        print(f"{label}: MAV_RESULT_IN_PROGRESS " + ("(progress unknown)" if p == 255 else f"{p} %"),
              file=out, flush=True)

    res = link.set_formation(idx, time_limit_s=limit, formation_names=names, on_progress=progress)
    return _print_command(label, res, out)


def _do_fly(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    items = _read_mission(args.file)
    if not items:
        raise GcsError(f"{args.file}: the mission is empty", EXIT_USAGE)
    flight = fly_mission(link, items, timeout_s=args.timeout, force_arm=args.force,
                         log=lambda s: print(s, file=out, flush=True))
    return EXIT_OK if flight.last_item_reached and (flight.landed or flight.holding) else EXIT_REJECTED


def _do_monitor(link: VehicleLink, args: argparse.Namespace, out: TextIO) -> int:
    _, formations = _formations_rad()
    tel = link.telemetry
    if args.once:
        # one complete picture: wait (bounded) for position and actuator status after the heartbeat
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline and (tel.position_ned_m is None or tel.arm_angles_rad is None
                                               or tel.mission_seq is None or tel.landed_state is None):
            link.recv(deadline - time.monotonic())
        print(tel.describe(formations), file=out, flush=True)
        return EXIT_OK
    end = None if args.duration is None else time.monotonic() + args.duration
    next_line = time.monotonic()
    try:
        while end is None or time.monotonic() < end:
            link.recv(0.1)
            if time.monotonic() >= next_line:
                print(tel.describe(formations), file=out, flush=True)
                next_line += args.period
    except KeyboardInterrupt:
        pass
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    byte = bounded(int, min=0, max=255)
    positive_s = bounded(float, min=0.0, min_exclusive=True)
    p = OneLineParser(
        prog="foldquad-gcs",
        description="Ground-station commands for the foldquad vehicle (any PX4-style MAVLink vehicle).",
        epilog="exit codes: 0 ok, 1 the vehicle refused or failed, 2 usage or file error, "
               "3 no answer (heartbeat/ACK timeout after retries), 4 connection could not be opened")
    p.add_argument("--url", default=DEFAULT_URL,
                   help=f"pymavlink connection URL (default {DEFAULT_URL}: where the vehicle sends "
                        f"ground-station traffic; udpin:127.0.0.1:14540 is the API port)")
    p.add_argument("--target-system", type=byte, default=1)
    p.add_argument("--target-component", type=byte, default=1)
    p.add_argument("--source-system", type=bounded(int, min=1, max=255), default=255)
    p.add_argument("--heartbeat-timeout", type=positive_s, default=10.0, metavar="S",
                   help="wait this long for the vehicle's heartbeat, s (default 10)")
    p.add_argument("--signing-passphrase-file", metavar="FILE",
                   help="MAVLink 2 signing: key = SHA-256 of the file's first line (as MAVProxy's 'signing key "
                        "PASSPHRASE'); timestamps persist in FILE.signing-state.json")
    p.add_argument("--insecure", action="store_true",
                   help="allow binding a non-loopback address (udpin:0.0.0.0:...) without a signing key")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    s = sub.add_parser("upload", help="upload a mission file (.txt/.waypoints WPL 110 or .plan)")
    s.add_argument("file")
    s = sub.add_parser("download", help="download the mission into a file (.plan or WPL)")
    s.add_argument("file")
    sub.add_parser("clear", help="clear the vehicle's mission")
    s = sub.add_parser("fly", help="upload, arm, start and follow a mission to the end")
    s.add_argument("file")
    s.add_argument("--timeout", type=positive_s, default=600.0, metavar="S", help="wall-clock limit, s")
    s.add_argument("--force", action="store_true", help="force arming (skip pre-arm checks)")
    s = sub.add_parser("formation", help="change formation (MAV_CMD_USER_1)")
    s.add_argument("name", help="X, H, Y, T (the airframe's formation names) or an index")
    s.add_argument("--time-limit", type=NON_NEGATIVE, default=0.0, metavar="S",
                   help="transition time limit, s (0 = servo default)")
    s = sub.add_parser("arms", help="set the four arm angles, deg (MAV_CMD_DO_SET_ACTUATOR)")
    s.add_argument("angles", nargs=4, type=float, metavar="A", help="arm 1..4 angle, 0 (sideways) .. 90 deg")
    s = sub.add_parser("arm", help="arm the motors")
    s.add_argument("--force", action="store_true", help=f"skip the pre-arm checks (param2 {FORCE_ARM_MAGIC:g})")
    sub.add_parser("disarm", help="disarm the motors")
    s = sub.add_parser("takeoff", help="take off (MAV_CMD_NAV_TAKEOFF)")
    s.add_argument("--alt", type=float, default=2.0, metavar="M", help="altitude above home, m (default 2)")
    sub.add_parser("start", help="start the mission (mode AUTO.MISSION)")
    sub.add_parser("hold", help="hold position (mode AUTO.LOITER)")
    sub.add_parser("land", help="land here (MAV_CMD_NAV_LAND)")
    sub.add_parser("rtl", help="return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH)")
    s = sub.add_parser("param", help="parameters: get NAME, set NAME VALUE, list")
    ps = s.add_subparsers(dest="param_cmd", required=True, metavar="ACTION")
    g = ps.add_parser("get")
    g.add_argument("name")
    g = ps.add_parser("set")
    g.add_argument("name")
    g.add_argument("value", type=float)
    ps.add_parser("list")
    s = sub.add_parser("monitor", help="live vehicle state (Ctrl-C to stop)")
    s.add_argument("--once", action="store_true", help="print one complete line and exit")
    s.add_argument("--wait", type=NON_NEGATIVE, default=3.0, metavar="S",
                   help="with --once: wait at most this long for position/actuator/mission telemetry")
    s.add_argument("--period", type=positive_s, default=1.0, metavar="S", help="seconds between lines")
    s.add_argument("--duration", type=positive_s, metavar="S", help="stop after this long")
    s = sub.add_parser("view", help="live picture of the vehicle: arms, rotors, trail (needs a display)")
    s.add_argument("--span", type=bounded(float, min=0.5, max=1000.0), default=2.0, metavar="M",
                   help="width of each view, m (default 2; the views re-centre as the vehicle moves)")
    s.add_argument("--trail", type=NON_NEGATIVE, default=30.0, metavar="S", help="seconds of trail (default 30)")
    s.add_argument("--duration", type=positive_s, metavar="S", help="close after this long (default: when closed)")
    return p


def bind_host_of_url(url: str) -> str | None:
    """The local address a pymavlink URL binds (``udpin:``/``udp:``/``tcpin:`` HOST:PORT), else None."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in ("udpin", "udp", "tcpin"):
        return None
    host = rest.rpartition(":")[0]
    return host or "0.0.0.0"


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Execute one parsed command; returns the exit code (raises :class:`GcsError`).

    ``out`` defaults to the current ``sys.stdout`` (looked up at call time).
    """
    out = sys.stdout if out is None else out
    window = None
    if args.cmd == "view":           # the window before the link: no wait for a heartbeat to learn it fails
        from foldquad.gcs.view import display_problem, open_window
        why = display_problem()
        if why:
            raise GcsError(f"view: {why}", EXIT_USAGE)
        window = open_window()
    timing = LinkTiming(heartbeat_timeout_s=args.heartbeat_timeout)
    signing = None
    if args.signing_passphrase_file is not None:
        try:
            signing = SigningState.from_passphrase_file(args.signing_passphrase_file)
        except SigningError as exc:
            raise GcsError(str(exc), EXIT_USAGE) from None
    else:
        host = bind_host_of_url(args.url)
        if host is not None and not is_loopback_host(host) and not args.insecure:
            raise GcsError(f"--url {args.url} binds {host}, not a loopback address: anyone on the network could "
                           "talk to this ground station; give --signing-passphrase-file FILE (or --insecure)",
                           EXIT_USAGE)
    with VehicleLink(args.url, target_system=args.target_system, target_component=args.target_component,
                     source_system=args.source_system, timing=timing,
                     log=lambda line: print(line, file=out, flush=True), signing=signing) as link:
        link.wait_heartbeat()
        code = _dispatch(link, args, out, window)
        if code == EXIT_REJECTED:
            # the vehicle says why in a STATUSTEXT that may follow the ACK: show it
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                link.recv(end - time.monotonic())
        return code


def _dispatch(link: VehicleLink, args: argparse.Namespace, out: TextIO, window=None) -> int:
    """Run the subcommand ``args.cmd`` on a connected link (``window``: the view's figure);
    returns the exit code."""
    c = args.cmd
    if c == "upload":
        return _do_upload(link, args.file, out)
    if c == "download":
        return _do_download(link, args.file, out)
    if c == "clear":
        res = link.clear_mission()
        print(f"clear: {mission_result_name(res)}", file=out)
        return EXIT_OK if res == MissionResult.ACCEPTED else EXIT_REJECTED
    if c == "fly":
        return _do_fly(link, args, out)
    if c == "formation":
        return _do_formation(link, args, out)
    if c == "arms":
        res = link.set_arm_angles(args.angles)
        label = "arms " + "/".join(f"{a:g}" for a in args.angles) + " deg"
        return _print_command(label, res, out)
    if c == "arm":
        res = link.arm(force=args.force)
        code = _print_command("arm" + (" (forced)" if args.force else ""), res, out)
        if res.accepted and not link.telemetry.armed:
            print("  warning: accepted, but the heartbeat does not show the vehicle armed", file=out)
        return code
    if c == "disarm":
        return _print_command("disarm", link.disarm(), out)
    if c == "takeoff":
        res = link.takeoff(args.alt)
        home = link.telemetry.home_amsl_m
        return _print_command(f"takeoff to {args.alt:g} m above home ({home + args.alt:.2f} m AMSL)", res, out)
    if c == "start":
        return _mode_command(link, "start mission (AUTO.MISSION)", PX4_MODE_AUTO_MISSION, out)
    if c == "hold":
        return _mode_command(link, "hold (AUTO.LOITER)", PX4_MODE_AUTO_LOITER, out)
    if c == "land":
        return _print_command("land", link.land(), out)
    if c == "rtl":
        return _print_command("return to launch", link.return_to_launch(), out)
    if c == "param":
        if args.param_cmd == "get":
            print(link.param_get(args.name), file=out)
            return EXIT_OK
        if args.param_cmd == "set":
            before, after = link.param_set(args.name, args.value)
            print(f"{after} (was {before.value!r})", file=out)
            return EXIT_OK
        for pv in link.param_list():
            print(pv, file=out)
        return EXIT_OK
    if c == "monitor":
        return _do_monitor(link, args, out)
    if c == "view":
        from foldquad.gcs.view import run_view
        from foldquad_core.airframe import load_airframe
        return run_view(link, window, load_airframe(), span_m=args.span, trail_s=args.trail, duration_s=args.duration,
                        out=out)
    raise AssertionError(f"unhandled command {c!r}")  # argparse restricts the choices


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``foldquad-gcs``; returns the exit code (see the module docstring)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_script("foldquad-gcs", lambda: run(args))

if __name__ == "__main__":
    sys.exit(main())
