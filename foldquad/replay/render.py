"""Drawing a :class:`~foldquad.replay.track.Track` frame by frame, into a GIF or an MP4.

One matplotlib figure (Agg, no display needed) with a top and a side view: the body, the
four arms at their measured angles, the rotor discs shaded by their measured thrust (0 …
the airframe's maximum), the CoG (×), the trail flown so far against the reference
(dashed), and the frame's text (time, formation, flight mode, arm angles, distance from
the reference). The artists are made once and updated per frame. Both views keep fixed,
equal-scale limits that hold the whole replayed stretch, so consecutive frames differ only
where the vehicle and the text moved (which keeps a GIF small).

GIF: :class:`~foldquad.replay.gif_stream.GifStream` (Pillow, streamed). MP4: matplotlib's
``FFMpegWriter`` when an ``ffmpeg`` executable is on the PATH; :func:`mp4_encoder_problem`
says why not otherwise.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad.replay.gif_stream import GifStream
from foldquad.replay.scene import (formation_text, frame_times_s, previous_labels, side, status_text, top,
                                   vehicle_outline, view_limits)
from foldquad.replay.track import Track

#: Figure size, px (at DPI): two square views side by side, a text line above.
WIDTH_PX, HEIGHT_PX, DPI = 800, 440, 80
#: Margin around the flown stretch in each view, m (an arm's span), and the smallest view, m.
VIEW_PAD_M, VIEW_MIN_SPAN_M = 0.35, 1.2
#: Trail points drawn at most (the trail is decimated evenly beyond this).
TRAIL_POINTS = 2000
#: What separates the text line's time from the rest of it, and how the time ends
#: (foldquad.replay.scene.status_text: "t = {t:6.2f} s   formation ...").
_TEXT_PARTS_SEP = "   "
_TIME_END = " s" + _TEXT_PARTS_SEP


@dataclass(frozen=True)
class ReplayOptions:
    """What to render: flight times ``t_from_s`` … ``t_to_s``, ``fps`` frames per second of
    the output, ``speed`` s of flight per s of output."""

    t_from_s: float
    t_to_s: float
    fps: float
    speed: float


def mp4_encoder_problem() -> str:
    """Why an MP4 cannot be written here ("" when it can)."""
    if shutil.which("ffmpeg") is None:
        return "no MP4 encoder installed (matplotlib writes MP4 through ffmpeg, which is not on the PATH)"
    return ""


class ProgressBar:
    """``replay: [#####-----] 120/650 frames, 12 s elapsed, 40 s left`` on a stream: redrawn
    in place on a terminal, one line every ``interval_s`` (and at the end) otherwise."""

    def __init__(self, total: int, stream: TextIO | None = None, interval_s: float = 10.0) -> None:
        self.total, self.stream, self.interval_s = total, stream if stream is not None else sys.stderr, interval_s
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = self._last = time.perf_counter()
        self.done = 0

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(round(24 * frac))
        elapsed = time.perf_counter() - self.t0
        left = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        left_s = f"{left:.0f} s left" if math.isfinite(left) else "? left"
        return f"replay: [{bar:<24}] {self.done}/{self.total} frames, {elapsed:.0f} s elapsed, {left_s}"

    def update(self, done: int) -> None:
        self.done = done
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self.line())
            self.stream.flush()
        elif now - self._last >= self.interval_s or done == self.total:
            print(self.line(), file=self.stream, flush=True)
            self._last = now

    def finish(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


class VehicleFigure:
    """The two views and their artists on a matplotlib ``Figure`` (made here on an Agg canvas,
    or handed in: a pyplot window for the live view).

    :meth:`update` moves the vehicle, the trail and the text; :meth:`frame_rgb` renders
    (blitting: the still part is drawn once) and returns an (h, w, 3) uint8 array;
    :meth:`set_limits` changes the views' limits (the live view follows the vehicle).
    """

    def __init__(self, airframe: Airframe, rotor_radius_m: float, title: str,
                 limits: tuple[tuple, tuple], reference_ned_m: np.ndarray | None = None, fig=None) -> None:
        import matplotlib
        from matplotlib import cm, colors

        self.airframe, self.rotor_radius_m = airframe, rotor_radius_m
        if fig is None:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure
            fig = Figure(figsize=(WIDTH_PX / DPI, HEIGHT_PX / DPI), dpi=DPI)
            FigureCanvasAgg(fig)
        self.fig, self.canvas = fig, fig.canvas
        self.norm = colors.Normalize(0.0, airframe.motor_thrust_max_n)
        self.cmap = matplotlib.colormaps["plasma"]
        fig.subplots_adjust(left=0.07, right=0.9, bottom=0.1, top=0.84, wspace=0.25)
        self.ax_top = fig.add_subplot(1, 2, 1)
        self.ax_side = fig.add_subplot(1, 2, 2)
        cax = fig.add_axes((0.915, 0.1, 0.015, 0.74))
        fig.colorbar(cm.ScalarMappable(norm=self.norm, cmap=self.cmap), cax=cax, label="rotor thrust (N)")
        fig.text(0.01, 0.965, title, fontsize=9, va="top", color="0.35")
        self.text = fig.text(0.01, 0.915, "", fontsize=10, va="top", family="monospace")
        # the line's time alone, drawn where the whole line puts it (see _draw_text); empty
        # but while it is drawn, so that a full draw of the figure (the live view) never shows it
        self._time_text = fig.text(0.01, 0.915, "", fontsize=10, va="baseline", family="monospace")
        self._line_rest: tuple | None = None    # (time's length, rest of the line, its pixels, baseline y)
        self._char_px: float | None = None
        self.artists = {}
        for ax, proj, name, xl, yl in ((self.ax_top, top, "top view", "east (m)", "north (m)"),
                                       (self.ax_side, side, "side view, from the east", "north (m)",
                                        "altitude (m)")):
            ax.set_aspect("equal", adjustable="box")
            ax.set_title(name, fontsize=10)
            ax.set_xlabel(xl, fontsize=9)
            ax.set_ylabel(yl, fontsize=9)
            ax.tick_params(labelsize=8)
            ax.grid(True, color="0.9", linewidth=0.6)
            if reference_ned_m is not None:
                r2 = proj(reference_ned_m)
                ax.plot(r2[:, 0], r2[:, 1], "--", color="0.55", linewidth=1.0, label="reference")
            if proj is side:
                self.ground = ax.axhspan(-1e4, 0.0, color="0.92", zorder=0)     # the ground
            trail, = ax.plot([], [], "-", color="tab:blue", linewidth=1.2, label="flown")
            ref_dot, = ax.plot([], [], "o", color="0.45", markersize=3)
            body, = ax.plot([], [], "-", color="0.15", linewidth=2.0, solid_joinstyle="round")
            nose, = ax.plot([], [], "-", color="tab:green", linewidth=2.5, label="front")
            arms = [ax.plot([], [], "-", color="0.3", linewidth=2.0)[0] for _ in range(4)]
            # seen from the side a disc is edge-on: its rim carries the thrust colour there
            rims = [ax.fill([0.0], [0.0], facecolor="w", edgecolor="0.2", linewidth=0.8 if proj is top else 3.0,
                            alpha=0.9)[0] for _ in range(4)]
            labels = [ax.text(0.0, 0.0, str(i + 1), fontsize=7, ha="center", va="center", color="w")
                      for i in range(4)] if proj is top else []
            cog, = ax.plot([], [], "x", color="tab:red", markersize=7, markeredgewidth=2.0, label="CoG")
            self.artists[name] = (proj, trail, ref_dot, body, nose, arms, rims, labels, cog)
        self.ax_top.legend(loc="lower left", fontsize=7, framealpha=0.8)
        self.moving = [self.text]
        for proj, trail, ref_dot, body, nose, arms, rims, labels, cog in self.artists.values():
            self.moving += [trail, ref_dot, body, nose, *arms, *rims, *labels, cog]
        self.background = None
        self.set_limits(*limits)

    def set_limits(self, top_limits: tuple, side_limits: tuple) -> None:
        """((x0, x1), (y0, y1)) of the top and of the side view, m."""
        for ax, (xlim, ylim) in ((self.ax_top, top_limits), (self.ax_side, side_limits)):
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylim)
        self.background = None       # the still part is drawn again on the next frame
        self._line_rest = None

    def update(self, position_ned_m, euler_rad, arm_angles_rad, motor_thrust_n, trail_ned_m: np.ndarray,
               reference_point_ned_m, text: str) -> None:
        """Move the vehicle (GC position, attitude, measured arms and thrusts), the trail flown
        so far (M, 3) and the reference point (NaN: none), and set the text line."""
        o = vehicle_outline(np.asarray(position_ned_m, dtype=float), np.asarray(euler_rad, dtype=float),
                            np.asarray(arm_angles_rad, dtype=float), self.airframe, self.rotor_radius_m)
        thrust = np.clip(np.asarray(motor_thrust_n, dtype=float), 0.0, self.airframe.motor_thrust_max_n)
        shade = self.cmap(self.norm(thrust))
        ref_point = np.asarray(reference_point_ned_m, dtype=float)
        for proj, trail, ref_dot, body, nose, arms, rims, labels, cog in self.artists.values():
            t2 = proj(np.asarray(trail_ned_m, dtype=float).reshape(-1, 3))
            trail.set_data(t2[:, 0], t2[:, 1])
            r = proj(ref_point)
            ref_dot.set_data([r[0]], [r[1]])
            b = proj(o.body)
            body.set_data(b[:, 0], b[:, 1])
            n = proj(o.nose)
            nose.set_data(n[:, 0], n[:, 1])
            piv, mot = proj(o.pivots), proj(o.motors)
            for i in range(4):
                arms[i].set_data([piv[i, 0], mot[i, 0]], [piv[i, 1], mot[i, 1]])
                rims[i].set_xy(proj(o.rims[i]))
                rims[i].set_facecolor(shade[i])
                if proj is side:
                    rims[i].set_edgecolor(shade[i])
            for i, lab in enumerate(labels):
                lab.set_position((mot[i, 0], mot[i, 1]))
            c = proj(o.cog)
            cog.set_data([c[0]], [c[1]])
        self.text.set_text(text)

    def frame_rgb(self) -> np.ndarray:
        """Render (the still part from its saved copy, then every moving artist) and return the
        canvas as an (h, w, 3) uint8 array."""
        if self.background is None:
            for a in self.moving:
                a.set_visible(False)
            self.canvas.draw()
            self.background = self.canvas.copy_from_bbox(self.fig.bbox)
            for a in self.moving:
                a.set_visible(True)
        self.canvas.restore_region(self.background)
        self._draw_text()
        for a in self.moving[1:]:     # [0] is the text
            a.axes.draw_artist(a) if a.axes is not None else self.fig.draw_artist(a)
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def _draw_text(self) -> None:
        """Draw the text line. Its time changes every frame, the rest of it (formation, mode,
        arms, distance) far less often (158 times in the hover's 650 frames), and matplotlib
        draws text glyph by glyph (~9 ms a line here, half of a frame's drawing). So the rest
        is kept as the pixels it was last drawn as, and when it has not changed only the time
        is drawn, with the line's font on the line's baseline: its glyphs land where the whole
        line puts them, the frame is the same pixels (tests/test_replay.py)."""
        line = self.text.get_text()
        cut = line.find(_TIME_END)
        head, rest = (line[:cut + len(_TIME_END) - len(_TEXT_PARTS_SEP)], line[cut + len(_TIME_END):]) \
            if cut >= 0 else (line, None)
        cached = self._line_rest
        if rest is not None and self.text.get_visible() and cached is not None and cached[:2] == (len(head), rest):
            self.canvas.restore_region(cached[2])
            self._time_text.set_text(head)
            self._time_text.set_y(cached[3])
            self.fig.draw_artist(self._time_text)
            self._time_text.set_text("")
            return
        self.fig.draw_artist(self.text)
        self._line_rest = None
        if rest is not None and self.text.get_visible():
            try:
                self._line_rest = (len(head), rest, *self._rest_pixels(len(head)))
            except (AttributeError, TypeError, ValueError):   # another matplotlib's private layout:
                self._line_rest = None                         # the whole line every frame

    def _rest_pixels(self, head_chars: int):
        """(the pixels of the line right of its first ``head_chars`` characters, from the middle
        of the separator's spaces — monospace: each character one advance — to the right edge;
        the figure y of the line's baseline). matplotlib puts the baseline the line's ascent
        below the top, and the ascent is the tallest glyph's ("formation"'s f: 9 px, the time's
        digits alone: 8.4), hence the time alone is drawn on the baseline, not from the top."""
        from matplotlib.transforms import Bbox

        renderer = self.canvas.get_renderer()
        if self._char_px is None:
            w, _, _ = renderer.get_text_width_height_descent("0" * 40, self.text.get_fontproperties(), ismath=False)
            self._char_px = w / 40.0
        box = self.text.get_window_extent(renderer)
        _, info, _ = self.text._get_layout(renderer)     # [(line, (width, ascent, descent), (x, y))]
        (_, (_, ascent, _), _), = info
        baseline_px = self.text.get_transform().transform(self.text.get_position())[1] - ascent
        x = box.x0 + self._char_px * (head_chars + 0.5 * len(_TEXT_PARTS_SEP))
        pixels = self.canvas.copy_from_bbox(Bbox.from_extents(x, box.y0 - 1.0, self.fig.bbox.x1, box.y1 + 1.0))
        return pixels, self.fig.transFigure.inverted().transform((0.0, baseline_px))[1]


class ReplayFigure:
    """A :class:`VehicleFigure` over a whole :class:`~foldquad.replay.track.Track`: fixed
    limits holding the replayed stretch, the reference drawn once; :meth:`draw` shows
    sample ``k`` and returns the frame."""

    def __init__(self, track: Track, airframe: Airframe, rotor_radius_m: float, title: str) -> None:
        self.track, self.airframe = track, airframe
        self.previous_model = previous_labels(track.model)
        limits = tuple(view_limits(np.concatenate([proj(track.position_ned_m), proj(track.reference_ned_m)]),
                                   VIEW_PAD_M, VIEW_MIN_SPAN_M) for proj in (top, side))
        self.view = VehicleFigure(airframe, rotor_radius_m, title, limits, track.reference_ned_m)
        self.canvas = self.view.canvas

    def draw(self, k: int, text: str) -> np.ndarray:
        tr = self.track
        step = max(1, (k + 1) // TRAIL_POINTS)
        trail = np.concatenate([tr.position_ned_m[:k + 1:step], tr.position_ned_m[k:k + 1]])
        self.view.update(tr.position_ned_m[k], tr.euler_rad[k], tr.arm_angle_rad[k], tr.motor_thrust_n[k], trail,
                         tr.reference_ned_m[k], text)
        return self.view.frame_rgb()

    def frame_text(self, k: int) -> str:
        tr = self.track
        err = float(np.linalg.norm(tr.position_ned_m[k] - tr.reference_ned_m[k]))
        form = formation_text(tr.arm_angle_rad[k], str(tr.model[k]), str(self.previous_model[k]), self.airframe)
        return status_text(float(tr.t_s[k]), form, str(tr.flight_mode[k]), float(tr.armed[k]),
                           tr.arm_angle_rad[k], err)


def render(track: Track, options: ReplayOptions, out: Path, airframe: Airframe, rotor_radius_m: float,
           progress: ProgressBar | None = None, title: str = "") -> int:
    """Write the replay of ``track`` between ``options.t_from_s`` and ``options.t_to_s`` to
    ``out`` (``.gif`` or ``.mp4``); returns the number of frames written."""
    times = frame_times_s(options.t_from_s, options.t_to_s, options.fps, options.speed)
    window = track.window(options.t_from_s, options.t_to_s)
    fig = ReplayFigure(window, airframe, rotor_radius_m, title)
    samples = [window.sample_at(t) for t in times]
    if progress is not None:
        progress.total = len(samples)
    emit: Callable[[np.ndarray], None]
    if out.suffix.lower() == ".gif":
        h, w = fig.canvas.get_width_height()[::-1]
        with GifStream(out, w, h, 1000.0 / options.fps) as gif:
            _frames(fig, samples, gif.add, progress)
    else:
        from matplotlib.animation import FFMpegWriter
        writer = FFMpegWriter(fps=options.fps, codec="h264", extra_args=["-pix_fmt", "yuv420p"])
        with writer.saving(fig.view.fig, str(out), DPI):
            def emit(_frame: np.ndarray) -> None:
                writer.grab_frame()
            _frames(fig, samples, emit, progress)
    if progress is not None:
        progress.finish()
    return len(samples)


def _frames(fig: ReplayFigure, samples: list[int], emit: Callable[[np.ndarray], None],
            progress: ProgressBar | None) -> None:
    for i, k in enumerate(samples):
        emit(fig.draw(k, fig.frame_text(k)))
        if progress is not None:
            progress.update(i + 1)


__all__ = ["DPI", "HEIGHT_PX", "ProgressBar", "ReplayFigure", "ReplayOptions", "VehicleFigure", "WIDTH_PX",
           "mp4_encoder_problem", "render"]
