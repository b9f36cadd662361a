"""``foldquad replay DIR [--out FILE.gif|FILE.mp4] [--speed S] [--fps N] [--from T] [--to T]``.

Draws the run in ``DIR`` (a ``foldquad run``, ``foldquad sim`` or by-hand flight folder,
complete or cut short) as an animation: top and side view, the arms at their measured
angles, rotors shaded by thrust, the CoG, the trail against the reference, time /
formation / flight mode. Exit 0 written; 2 a bad option, a folder without a readable log,
or MP4 without an encoder — one line naming it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from foldquad_core.cli_options import bounded
from foldquad_core.hil.exit_codes import EXIT_USAGE

EXIT_OK = 0
#: Output formats by file suffix.
FORMATS = (".gif", ".mp4")
#: The output's file name in DIR when ``--out`` is not given.
DEFAULT_NAME = "replay.gif"


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="run folder (foldquad run / foldquad sim / runs/vehicle-<time>)")
    p.add_argument("--out", help=f"FILE.gif or FILE.mp4 (default DIR/{DEFAULT_NAME}); MP4 needs ffmpeg")
    p.add_argument("--speed", type=bounded(float, min=0.01, max=1000.0), default=1.0,
                   help="s of flight per s of animation (default 1 = real time)")
    p.add_argument("--fps", type=bounded(int, min=1, max=50), default=10,
                   help="frames per second of the animation, 1..50 (default 10; the log has 100 per s)")
    p.add_argument("--from", dest="t_from", type=bounded(float, min=0.0), metavar="T",
                   help="start at this flight time, s (default: the log's start)")
    p.add_argument("--to", dest="t_to", type=bounded(float, min=0.0), metavar="T",
                   help="end at this flight time, s (default: the log's end)")
    p.add_argument("--airframe", default="foldquad", help="airframe the run flew (configs/airframes name or YAML)")


def _fail(text: str) -> int:
    print(f"foldquad replay: {' '.join(text.split())}", file=sys.stderr)
    return EXIT_USAGE


def replay_command(args: argparse.Namespace) -> int:
    from foldquad_core.airframe import load_airframe
    from foldquad_core.hil.link_config import load_link_config
    from foldquad_sitl.sitl_process import load_sitl_config
    from foldquad.replay.render import ProgressBar, ReplayOptions, mp4_encoder_problem, render
    from foldquad.replay.track import ReplayError, load_track

    folder = Path(args.dir)
    if not folder.is_dir():
        return _fail(f"{folder}: no such folder")
    out = Path(args.out) if args.out else folder / DEFAULT_NAME
    if out.suffix.lower() not in FORMATS:
        return _fail(f"--out {out}: the name must end in .gif or .mp4")
    if out.suffix.lower() == ".mp4":
        why = mp4_encoder_problem()
        if why:
            return _fail(f"--out {out}: {why}; write a GIF instead (--out FILE.gif)")
    if not out.parent.is_dir():
        return _fail(f"--out {out}: no such folder {out.parent}")
    try:
        track = load_track(folder)
    except ReplayError as exc:
        return _fail(str(exc))
    t0, t1 = float(track.t_s[0]), float(track.t_s[-1])
    t_from = t0 if args.t_from is None else args.t_from
    t_to = t1 if args.t_to is None else args.t_to
    if not t0 <= t_from <= t1:
        return _fail(f"--from {t_from:g}: outside the log, which covers {t0:g} … {t1:g} s")
    if not t0 <= t_to <= t1 + 1e-9:
        return _fail(f"--to {t_to:g}: outside the log, which covers {t0:g} … {t1:g} s")
    if not t_to > t_from:
        return _fail(f"--to {t_to:g} must be after --from {t_from:g}")
    airframe = load_airframe(args.airframe)
    link, root = load_link_config()
    rotor_radius_m = load_sitl_config(root, link).battery.rotor_radius_m
    for note in track.notes:
        print(f"foldquad replay: partial log: {note}", file=sys.stderr)
    options = ReplayOptions(t_from, t_to, float(args.fps), float(args.speed))
    title = (f"foldquad replay of {folder.resolve().name} ({track.source}"
             + (", partial" if track.notes else "") + f"), ×{args.speed:g} speed")
    try:
        n = render(track, options, out, airframe, rotor_radius_m, ProgressBar(0), title)
    except OSError as exc:
        return _fail(f"--out {out}: cannot write ({exc.strerror or exc})")
    size_mb = out.stat().st_size / 1e6
    print(f"{out}: {n} frames, {t_from:g} … {t_to:g} s of flight at ×{args.speed:g}, {args.fps} fps, "
          f"{size_mb:.1f} MB")
    return EXIT_OK


__all__ = ["DEFAULT_NAME", "FORMATS", "add_replay_arguments", "replay_command"]
