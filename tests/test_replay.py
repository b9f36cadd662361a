"""``foldquad replay``: a run folder drawn as an animation (foldquad/replay/)."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image, ImageSequence

from foldquad.cli import main
from foldquad.replay.gif_stream import GifStream
from foldquad.replay.scene import (formation_text, frame_times_s, previous_labels, side, top, vehicle_outline,
                                   view_limits)
from foldquad.replay.track import load_track
from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.flight_log import FlightLogWriter, read_flight_log
from foldquad_core.geometry import cog_offset_m, motor_positions_gc_m

AF = load_airframe()
ROOT = Path(__file__).resolve().parents[1]


def _short_scenario(tmp: Path) -> Path:
    """The hover, 6 s long, with X → H commanded at 1.5 s (the 3 s ramp ends at 4.5 s)."""
    sc = yaml.safe_load((ROOT / "configs" / "scenarios" / "hover.yaml").read_text())
    sc.update(name="replay_short", duration_s=6.0, settle_time_s=1.0,
              formation_schedule=[{"time_s": 1.5, "formation": "H"}])
    sc["waypoints"][0]["hold_time_s"] = 5.0
    path = tmp / "replay_short.yaml"
    path.write_text(yaml.safe_dump(sc))
    return path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A short ``foldquad run`` (both processes, lockstep): its folder has the streamed logs."""
    tmp = tmp_path_factory.mktemp("replay")
    out = tmp / "run"
    # exit 1 is fine: a 6 s hover is not judged by the 65 s hover's acceptance; the folder is what counts
    assert main(["run", "--scenario", str(_short_scenario(tmp)), "--out", str(out), "--no-plot", "-q"]) in (0, 1)
    assert (out / "sitl_log.arrows").is_file() and (out / "fc_log.arrows").is_file()
    return out


def _gif_frames(path: Path) -> list[Image.Image]:
    with Image.open(path) as im:
        return [f.convert("RGB") for f in ImageSequence.Iterator(im)]


@pytest.mark.mavlink
def test_a_short_run_renders_duration_times_fps_frames_within_a_size_bound(run_dir, tmp_path, capsys):
    out = tmp_path / "r.gif"
    assert main(["replay", str(run_dir), "--out", str(out), "--fps", "5", "--from", "1", "--to", "5"]) == 0
    printed = capsys.readouterr()
    frames = _gif_frames(out)
    # 4 s of flight at 5 fps, real-time speed: 20 frames (the issue allows ±1)
    assert abs(len(frames) - 20) <= 1
    with Image.open(out) as im:
        assert im.info["duration"] == 200 and im.size == (800, 440)       # 1/5 s per frame
    # measured 5 KB a frame (only what moved is stored); 40 KB a frame is far beyond that
    assert out.stat().st_size < 20 * 40_000
    assert "20 frames" in printed.out and "replay: [" in printed.err     # the progress bar
    # the vehicle is drawn: each rotor disc carries the colour of its measured thrust at
    # that tick (plasma over 0..6 N, drawn at alpha 0.9 on white; ±0.1 N and ±12 per channel
    # for the quantisation) over most of its ~750 px (r = 63.5 mm at ~250 px/m in the top
    # view), and the frames differ as the arms move from X to H
    import matplotlib
    tr = load_track(run_dir)
    thrust = tr.motor_thrust_n[tr.sample_at(1.0)]
    a, b = np.asarray(frames[0]).astype(int), np.asarray(frames[-1]).astype(int)
    for f_n in thrust:
        near = np.zeros(a.shape[:2], dtype=bool)
        for f in np.linspace(f_n - 0.1, f_n + 0.1, 5) / AF.motor_thrust_max_n:
            c = 255 * (0.9 * np.array(matplotlib.colormaps["plasma"](f)[:3]) + 0.1)
            near |= np.all(np.abs(a - c) <= 12, axis=2)
        assert near.sum() > 400, (f_n, near.sum())
    assert (a != b).any(axis=2).sum() > 500
    # --speed 2 halves the frames
    assert main(["replay", str(run_dir), "--out", str(out), "--fps", "5", "--from", "1", "--to", "5",
                 "--speed", "2"]) == 0
    assert abs(len(_gif_frames(out)) - 10) <= 1


@pytest.mark.mavlink
def test_the_logs_give_measured_arms_the_commanded_formation_and_the_flight_mode(run_dir):
    tr = load_track(run_dir)
    assert tr.source == "sitl_log.arrows + fc_log.arrows" and tr.notes == ()
    assert tr.t_s[0] == 0.0 and tr.t_s[-1] == pytest.approx(5.99, abs=0.011)
    prev = previous_labels(tr.model)
    text = {t: formation_text(tr.arm_angle_rad[k], tr.model[k], prev[k], AF)
            for t in (0.5, 3.0, 5.5) for k in [tr.sample_at(t)]}
    # X until the command, on the way at 3 s (the measured arms are between), H after the ramp
    assert text == {0.5: "X", 3.0: "X → H", 5.5: "H"}
    k = tr.sample_at(3.0)
    assert 0.05 < tr.arm_angle_rad[k][0] < math.radians(44.0)
    assert set(tr.flight_mode) == {"scenario"}                 # driven by its scenario file
    # the two logs are joined by tick as foldquad run's own merge does: the reference and
    # the arms equal timeseries.csv's (written with 7 significant digits) at every tick
    import csv
    with (run_dir / "timeseries.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == tr.t_s.size
    ref = np.array([[float(r[c]) for c in ("ref_x_m", "ref_y_m", "ref_z_m")] for r in rows])
    arms = np.array([[float(r[f"arm_{i}_rad"]) for i in range(1, 5)] for r in rows])
    assert np.allclose(tr.reference_ned_m, ref, rtol=1e-6, atol=1e-9, equal_nan=True)
    assert np.allclose(tr.arm_angle_rad, arms, rtol=1e-6, atol=1e-9)
    assert -2.0 < tr.reference_ned_m[-1][2] < -1.0               # climbing to 2 m


@pytest.mark.mavlink
def _rewrite_in_batches(src: Path, dst: Path, rows_per_batch: int) -> None:
    """``src``'s rows, schema and metadata written again to ``dst``, ``rows_per_batch`` to a batch."""
    log = read_flight_log(src)
    labels = [c for c, v in log.columns.items() if v.dtype == object]
    w = FlightLogWriter(dst, list(log.columns), label_columns=labels, metadata=log.metadata,
                        chunk_rows=rows_per_batch)
    for i in range(log.rows):
        row = w.begin_row()
        for c, values in log.columns.items():
            row[w.index[c]] = w.label(c, values[i]) if c in labels else values[i]
        w.commit()
    w.close()
    assert read_flight_log(dst).rows == log.rows and log.rows > 3 * rows_per_batch


def test_a_partial_log_replays_what_was_flown(run_dir, tmp_path, capsys):
    # GIVEN the folder of a run killed mid-flight: the SITL log cut inside a batch, no controller log.
    # The run's own batches follow the wall clock (one per second, or per 4096 rows): a 6 s lockstep
    # flight on a fast machine is one batch, and a cut inside it leaves no row. The same rows are
    # rewritten 100 to a batch (a SITL flushing every second of a real-time flight), so the cut at
    # 60 % of the file ends inside a batch with complete ones before it on any machine.
    d = tmp_path / "killed"
    d.mkdir()
    _rewrite_in_batches(run_dir / "sitl_log.arrows", tmp_path / "batched.arrows", rows_per_batch=100)
    data = (tmp_path / "batched.arrows").read_bytes()
    (d / "sitl_log.arrows").write_bytes(data[: int(len(data) * 0.6)])
    tr = load_track(d)
    assert tr.notes and 0.0 < tr.t_s[-1] < 5.9
    assert np.isnan(tr.reference_ned_m).all() and set(tr.flight_mode) == {"-"}
    out = tmp_path / "p.gif"
    assert main(["replay", str(d), "--out", str(out), "--fps", "4"]) == 0
    err = capsys.readouterr().err
    assert "partial log: sitl_log.arrows: stopped at an incomplete batch" in err
    assert "fc_log.arrows: missing" in err
    assert abs(len(_gif_frames(out)) - tr.duration_s * 4) <= 1


def test_a_sim_folder_replays_from_its_timeseries(tmp_path, capsys):
    d = tmp_path / "sim"
    assert main(["sim", "--scenario", str(_short_scenario(tmp_path)), "--out", str(d), "--no-plot", "-q"]) in (0, 1)
    tr = load_track(d)
    assert tr.source == "timeseries.csv" and set(tr.flight_mode) == {"scenario"}
    out = tmp_path / "s.gif"
    assert main(["replay", str(d), "--out", str(out), "--fps", "2", "--to", "3"]) == 0
    assert abs(len(_gif_frames(out)) - 6) <= 1
    # a damaged line: one line naming the file and the line, exit 2
    csv = d / "timeseries.csv"
    lines = csv.read_text().splitlines()
    lines[5] = lines[5].replace(",", ",x", 1)
    csv.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert main(["replay", str(d), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"foldquad replay: {csv}: line 6: a field that is not a number"


@pytest.mark.parametrize("args, message", [
    (["/nonexistent/run"], "/nonexistent/run: no such folder"),
    (["{empty}"], "no flight log in it (neither sitl_log.arrows nor timeseries.csv)"),
    (["{garbage}"], "sitl_log.arrows: no readable schema"),
    (["{empty}", "--out", "x.avi"], "the name must end in .gif or .mp4"),
    (["{empty}", "--out", "/nonexistent/dir/x.gif"], "no such folder /nonexistent/dir"),
    (["{empty}", "--fps", "0"], "argument --fps: '0'"),
    (["{empty}", "--fps", "100"], "argument --fps: '100'"),
    (["{empty}", "--speed", "-1"], "argument --speed: '-1'"),
    (["{empty}", "--from", "abc"], "argument --from: 'abc': expected a number"),
])
def test_bad_arguments_and_folders_end_in_one_line_and_exit_2(tmp_path, capsys, args, message):
    (tmp_path / "empty").mkdir()
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "sitl_log.arrows").write_bytes(b"not an arrow stream at all" * 10)
    argv = ["replay", *(a.format(empty=tmp_path / "empty", garbage=tmp_path / "garbage") for a in args)]
    try:
        code = main(argv)
    except SystemExit as exc:            # argparse's own errors (OneLineParser: one line, exit 2)
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err


@pytest.mark.mavlink
def test_times_outside_the_log_and_mp4_without_an_encoder_exit_2(run_dir, tmp_path, capsys, monkeypatch):
    for argv, message in ((["--from", "7"], "--from 7: outside the log, which covers 0 … 5.99 s"),
                          (["--to", "99"], "--to 99: outside the log"),
                          (["--from", "3", "--to", "2"], "--to 2 must be after --from 3")):
        assert main(["replay", str(run_dir), "--out", str(tmp_path / "a.gif"), *argv]) == 2
        assert message in capsys.readouterr().err
    import foldquad.replay.render as render
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    assert main(["replay", str(run_dir), "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("foldquad replay: --out") and "no MP4 encoder installed" in err and "\n" not in err
    assert not (tmp_path / "a.mp4").exists()


# -- the pure parts ------------------------------------------------------------------------
def test_vehicle_outline_is_the_geometry_moved_and_turned():
    arms = formation_angles(AF, "T")
    p = np.array([1.0, -2.0, -3.0])
    o = vehicle_outline(p, np.zeros(3), arms, AF, 0.0635)
    assert np.allclose(o.motors, motor_positions_gc_m(arms, AF) + p, atol=1e-12)
    assert np.allclose(o.cog, cog_offset_m(arms, AF) + p, atol=1e-12)
    # yaw 90°: the nose points east; motor 1 (front-right) is then east and south of the GC
    o = vehicle_outline(np.zeros(3), np.array([0.0, 0.0, math.pi / 2]), arms, AF, 0.0635)
    m1 = motor_positions_gc_m(arms, AF)[0]
    assert np.allclose(o.motors[0], [-m1[1], m1[0], m1[2]], atol=1e-12)
    assert top(o.motors[0])[0] > 0 and top(o.motors[0])[1] < 0        # east > 0, north < 0
    # roll 90° (right side down): body y points down, so motor 1 is below the GC
    o = vehicle_outline(np.zeros(3), np.array([math.pi / 2, 0.0, 0.0]), arms, AF, 0.0635)
    assert side(o.motors[0])[1] == pytest.approx(-m1[1], abs=1e-12)
    # every rim point is a rotor radius from its motor
    assert np.allclose(np.linalg.norm(o.rims - o.motors[:, None, :], axis=2), 0.0635)


def test_formation_text_frame_times_and_view_limits():
    x, h = formation_angles(AF, "X"), formation_angles(AF, "H")
    assert formation_text(x + math.radians(1.5), "X", "-", AF) == "X"            # within 2°
    assert formation_text(0.5 * (x + h), "H", "X", AF) == "X → H"
    # no formation model (LPV) and the arms at none: the two nearest (Y 15°, H 30° away)
    assert formation_text(np.radians([30.0, 0.0, 0.0, 30.0]), "lpv", "-", AF) == "between Y and H"
    assert list(previous_labels(np.array(["X", "X", "H", "H", "Y"], dtype=object))) == ["-", "-", "X", "X", "H"]
    t = frame_times_s(1.0, 5.0, 5.0, 1.0)
    assert len(t) == 20 and t[0] == 1.0 and t[1] - t[0] == pytest.approx(0.2)
    assert len(frame_times_s(0.0, 65.0, 10.0, 1.0)) == 650 and len(frame_times_s(0.0, 0.01, 10.0, 1.0)) == 1
    (x0, x1), (y0, y1) = view_limits(np.array([[0.0, 0.0], [4.0, 1.0], [np.nan, 9.0]]), 0.5, 1.2)
    assert (x1 - x0) == pytest.approx(5.0) and (y1 - y0) == pytest.approx(5.0) and x0 == pytest.approx(-0.5)


def test_gif_stream_decodes_to_the_frames_it_was_given(tmp_path):
    # frames with moving blocks, and one repeated: each decodes to exactly what went in
    rng = np.random.default_rng(4)
    frames = []
    for k in range(6):
        f = np.full((50, 70, 3), 255, np.uint8)
        f[5 + 4 * k:15 + 4 * k, 10:25] = (200, 30, 30)
        f[30:40, 40:60] = rng.integers(0, 255, 3)
        frames.append(f)
    frames.append(frames[-1].copy())
    with GifStream(tmp_path / "t.gif", 70, 50, 66.7) as g:
        for f in frames:
            g.add(f)
    got = _gif_frames(tmp_path / "t.gif")
    assert len(got) == 7
    assert all(np.array_equal(np.asarray(a), b) for a, b in zip(got, frames))
    with Image.open(tmp_path / "t.gif") as im:
        assert im.info["duration"] == 70 and im.info["loop"] == 0       # 66.7 ms rounds to GIF's 10 ms
    with GifStream(tmp_path / "u.gif", 70, 50, 100) as g, pytest.raises(ValueError, match="expected"):
        g.add(np.zeros((10, 10, 3), np.uint8))


def test_the_scenario_mode_is_the_scenario_drivers():
    from firmware_model.mission.scenario_driver import SCENARIO_FLIGHT_MODE
    from foldquad.replay.track import SCENARIO_MODE
    assert SCENARIO_MODE == SCENARIO_FLIGHT_MODE



@pytest.mark.mavlink
def test_mp4_goes_through_ffmpeg_when_it_is_installed(run_dir, tmp_path, monkeypatch):
    # no ffmpeg on this machine: a stand-in on the PATH that takes what matplotlib's writer
    # pipes to it (raw RGBA frames on stdin, the output file last) and writes a report, so
    # the wiring is checked: one 800 x 440 RGBA frame per animation frame, at the asked rate
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "ffmpeg"
    fake.write_text(f"#!{sys.executable}\n"
                    "import json, sys\n"
                    "n = len(sys.stdin.buffer.read())\n"
                    "a = sys.argv[1:]\n"
                    "open(a[-1], 'w').write(json.dumps({'bytes': n, 'args': a}))\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    out = tmp_path / "r.mp4"
    assert main(["replay", str(run_dir), "--out", str(out), "--fps", "4", "--from", "1", "--to", "3"]) == 0
    report = json.loads(out.read_text())
    args = report["args"]
    assert args[args.index("-s") + 1] == "800x440" and args[args.index("-pix_fmt") + 1] == "rgba"
    assert float(args[args.index("-framerate") + 1]) == 4.0
    assert report["bytes"] == 8 * 800 * 440 * 4            # 2 s at 4 fps, RGBA


@pytest.mark.slow
def test_the_65_s_hover_replays_in_650_frames_under_15_mb(tmp_path):
    # the bound: a GIF of the whole X -> H -> Y -> T hover (foldquad sim, default
    # seed) at the default 10 fps stays under 15 MB (measured: 2.2 MB)
    d = tmp_path / "sim"
    assert main(["sim", "--scenario", "hover", "--out", str(d), "--no-plot", "-q"]) == 0
    out = tmp_path / "hover.gif"
    assert main(["replay", str(d), "--out", str(out)]) == 0
    with Image.open(out) as im:
        assert abs(im.n_frames - 650) <= 1
    assert out.stat().st_size < 15e6


def test_a_frame_whose_text_kept_all_but_its_time_is_the_whole_lines_pixels():
    # GIVEN a replay figure that drew a frame, WHEN only the time of its text changes THEN the next
    # frame (the rest of the line kept as pixels, the time drawn alone) is pixel for pixel the one
    # a fresh figure draws with the whole line; a changed rest is drawn whole again
    from foldquad.replay.render import VehicleFigure
    from foldquad.replay.scene import status_text

    limits = (((-1.0, 1.0), (-1.0, 1.0)), ((-1.0, 1.0), (-0.5, 2.5)))
    arms = np.asarray(formation_angles(AF, "X"), dtype=float)
    pose = (np.array([0.1, -0.2, -2.0]), np.array([0.02, -0.01, 0.3]), arms, np.full(4, 2.45),
            np.array([[0.0, 0.0, -1.0], [0.1, -0.2, -2.0]]), np.array([0.0, 0.0, -2.0]))

    def frame(fig, t_s: float, error_m: float) -> np.ndarray:
        fig.update(*pose, status_text(t_s, "X", "AUTO.LOITER", 1.0, arms, error_m))
        return fig.frame_rgb()

    kept = VehicleFigure(AF, 0.0635, "test", limits)
    restores = []     # the canvas's restore_region calls: the background each frame, the kept rest
    restore = kept.canvas.restore_region
    kept.canvas.restore_region = lambda region, *a: (restores.append(region), restore(region, *a))
    frame(kept, 9.9, 0.002)
    for t_s, error_m, rest_kept in ((10.0, 0.002, True), (10.1, 0.004, False), (10.2, 0.004, True),
                                    (123.4, 0.004, True), (1000.0, 0.004, False)):
        n = len(restores)
        got = frame(kept, t_s, error_m)
        assert np.array_equal(got, frame(VehicleFigure(AF, 0.0635, "test", limits), t_s, error_m)), (t_s, error_m)
        # kept while the rest is that of the frame before; drawn whole for another distance and
        # when the time gets a character longer (1000.00: the rest moves right)
        assert len(restores) - n == (2 if rest_kept else 1), t_s
