"""``foldquad-gcs view``: the replay's picture, live, from the telemetry of a running vehicle.

The same two views as ``foldquad replay`` (:class:`foldquad.replay.render.VehicleFigure`):
the body at LOCAL_POSITION_NED and ATTITUDE, the four arms at the angles the vehicle
measures and sends in ACTUATOR_OUTPUT_STATUS (``actuator[4..7]``, rad), the rotors shaded
by its measured thrusts (``actuator[0..3]``, N), the CoG, the trail of the last
``--trail`` seconds, and the time (the vehicle's), formation, flight mode and position as
text. No reference: the vehicle does not send its setpoint. Each view keeps its limits
while the vehicle is well inside them and re-centres on it when it nears an edge.

It needs a window: without a display (no ``DISPLAY`` / ``WAYLAND_DISPLAY``) or without an
interactive matplotlib backend it says so in one line and exits 2, before connecting.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections import deque
from collections.abc import Mapping
from typing import TextIO

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad.gcs.telemetry import Telemetry
from foldquad.replay.render import VehicleFigure
from foldquad.replay.scene import follow_limits, formation_text, side, status_text, top

#: Width of each view, m (about six arm spans: the vehicle and a few metres of its trail).
DEFAULT_SPAN_M = 2.0
#: Seconds of trail shown by default.
DEFAULT_TRAIL_S = 30.0
#: Redraws per second of wall time (a full matplotlib draw costs tens of ms).
REDRAW_HZ = 10.0
#: matplotlib backends that draw into files, not windows.
_FILE_BACKENDS = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


def display_problem(env: Mapping[str, str] | None = None, platform: str | None = None) -> str:
    """Why no window can be opened here ("" when one may be): on Linux and the BSDs a window
    needs an X11 ``DISPLAY`` or a ``WAYLAND_DISPLAY``."""
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if platform.startswith(("linux", "freebsd", "openbsd", "netbsd")) \
            and not env.get("DISPLAY") and not env.get("WAYLAND_DISPLAY"):
        return ("no display (neither DISPLAY nor WAYLAND_DISPLAY is set): the live view needs a window; "
                "draw a flight's folder with foldquad replay DIR instead")
    return ""


def rotor_radius_from_config() -> float:
    """The propeller radius of ``configs/sitl.yaml`` (``sitl.battery.rotor_radius_m``), m."""
    from foldquad_core.config import load_yaml
    from foldquad_core.hil.link_config import SITL_CONFIG_FILE
    battery = load_yaml(SITL_CONFIG_FILE).section("sitl").section("battery", {})
    return battery.float("rotor_radius_m", 0.0635, min=0.001, max=2.0)


class LiveView:
    """What the window shows, from a :class:`~foldquad.gcs.telemetry.Telemetry`: call
    :meth:`refresh` after receiving; it returns False until position, attitude and actuator
    telemetry have all arrived."""

    def __init__(self, airframe: Airframe, rotor_radius_m: float, title: str, *, fig=None,
                 span_m: float = DEFAULT_SPAN_M, trail_s: float = DEFAULT_TRAIL_S) -> None:
        self.airframe, self.span_m, self.trail_s = airframe, span_m, trail_s
        h = 0.5 * span_m
        self.limits = (((-h, h), (-h, h)), ((-h, h), (-h, h)))
        self.figure = VehicleFigure(airframe, rotor_radius_m, title, self.limits, None, fig=fig)
        self.trail: deque[tuple[float, np.ndarray]] = deque()
        self._last_position: tuple | None = None

    def refresh(self, tel: Telemetry) -> bool:
        """Move the picture to the newest telemetry (does not draw); False while incomplete."""
        if tel.position_ned_m is None or tel.attitude_rad is None or tel.arm_angles_rad is None \
                or tel.motor_thrusts_n is None:
            return False
        p = np.asarray(tel.position_ned_m, dtype=float)
        t = tel.vehicle_time_s if tel.vehicle_time_s is not None else time.monotonic()
        if tel.position_ned_m != self._last_position:
            self.trail.append((t, p))
            self._last_position = tel.position_ned_m
        while self.trail and self.trail[0][0] < t - self.trail_s:
            self.trail.popleft()
        limits = (follow_limits(self.limits[0], top(p), self.span_m),
                  follow_limits(self.limits[1], side(p), self.span_m))
        if limits != self.limits:
            self.limits = limits
            self.figure.set_limits(*limits)
        trail = np.array([q for _, q in self.trail]) if self.trail else p.reshape(1, 3)
        arms = np.asarray(tel.arm_angles_rad, dtype=float)
        n, e, d = p
        text = status_text(t, formation_text(arms, "-", "-", self.airframe), tel.mode, 1.0 if tel.armed else 0.0,
                           arms, math.nan, tail=f"NED ({n:+.2f}, {e:+.2f}, {d:+.2f}) m")
        self.figure.update(p, tel.attitude_rad, arms, tel.motor_thrusts_n, trail, np.full(3, np.nan), text)
        return True


def open_window():
    """A pyplot figure in a window of the replay's size; raises GcsError (exit 2) when
    matplotlib cannot open one (no interactive backend, an unreachable display)."""
    from foldquad.gcs.protocol import EXIT_USAGE, GcsError
    from foldquad.replay.render import DPI, HEIGHT_PX, WIDTH_PX
    import matplotlib.pyplot as plt

    backend = str(plt.get_backend()).lower()
    where = f" on DISPLAY {os.environ['DISPLAY']}" if os.environ.get("DISPLAY") else ""
    if backend in _FILE_BACKENDS or backend.endswith("inline"):
        raise GcsError(f"view: cannot open a window{where}: matplotlib found no interactive backend that works "
                       f"here (it fell back to {backend})", EXIT_USAGE)
    try:
        return plt.figure(figsize=(WIDTH_PX / DPI, HEIGHT_PX / DPI), dpi=DPI)
    except Exception as exc:      # the backend's toolkit could not open its window
        raise GcsError(f"view: cannot open a window{where} ({' '.join(str(exc).split())})", EXIT_USAGE) from None


def run_view(link, fig, airframe: Airframe, *, span_m: float, trail_s: float, duration_s: float | None,
             out: TextIO) -> int:
    """Draw into ``fig`` (:func:`open_window`) from ``link`` (a connected
    :class:`~foldquad.gcs.client.VehicleLink`) until the window is closed, ``duration_s``
    has passed or Ctrl-C; returns the exit code."""
    from foldquad.gcs.protocol import EXIT_OK
    import matplotlib.pyplot as plt

    view = LiveView(airframe, rotor_radius_from_config(), f"foldquad-gcs view of {link.url}", fig=fig,
                    span_m=span_m, trail_s=trail_s)
    plt.show(block=False)
    end = None if duration_s is None else time.monotonic() + duration_s
    next_draw = time.monotonic()
    print("foldquad-gcs view: drawing (close the window or Ctrl-C to stop)", file=out, flush=True)
    try:
        while plt.fignum_exists(fig.number) and (end is None or time.monotonic() < end):
            link.recv(max(0.0, next_draw - time.monotonic()))
            if time.monotonic() >= next_draw:
                next_draw += 1.0 / REDRAW_HZ
                if view.refresh(link.telemetry):
                    fig.canvas.draw_idle()
                plt.pause(0.001)
    except KeyboardInterrupt:
        pass
    plt.close(fig)
    return EXIT_OK


__all__ = ["DEFAULT_SPAN_M", "DEFAULT_TRAIL_S", "LiveView", "REDRAW_HZ", "display_problem", "open_window",
           "rotor_radius_from_config", "run_view"]
