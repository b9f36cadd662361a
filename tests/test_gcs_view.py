"""``foldquad-gcs view``: the replay's picture live from telemetry (foldquad/gcs/view.py)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from foldquad.gcs import main as gcs_main
from foldquad.gcs.telemetry import Telemetry
from foldquad.gcs.view import LiveView, display_problem
from foldquad.replay.scene import follow_limits, top
from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.geometry import motor_positions_gc_m
from foldquad_core.mavlink2 import mavlink2 as m2

AF = load_airframe()
ROOT = Path(__file__).resolve().parents[1]
MAV = m2.MAVLink(None, srcSystem=1, srcComponent=1)


def test_without_a_display_it_says_so_in_one_line_and_exits_2_before_connecting(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    t0 = time.monotonic()
    # a URL nothing sends to and a 5 s heartbeat wait: the answer must come before either matters
    assert gcs_main(["--url", "udpin:127.0.0.1:9", "--heartbeat-timeout", "5", "view"]) == 2
    assert time.monotonic() - t0 < 3.0
    err = capsys.readouterr().err.strip()
    assert err == ("foldquad-gcs: view: no display (neither DISPLAY nor WAYLAND_DISPLAY is set): the live view "
                   "needs a window; draw a flight's folder with foldquad replay DIR instead")


@pytest.mark.parametrize("backend", [None, "TkAgg"])
def test_a_display_that_cannot_be_reached_exits_2_in_one_line(backend):
    # DISPLAY names an X server that does not exist: matplotlib sees no usable display and
    # falls back to a file backend, its automatic choice as a forced TkAgg (in a child:
    # pyplot's backend is process-wide); the tool says so before connecting
    env = dict(os.environ, DISPLAY=":987", PYTHONPATH=str(ROOT))
    env.pop("WAYLAND_DISPLAY", None)
    env.pop("MPLBACKEND", None)
    if backend:
        env["MPLBACKEND"] = backend
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "foldquad.gcs", "--url", "udpin:127.0.0.1:9", "--heartbeat-timeout",
                        "30", "view"], env=env, capture_output=True, text=True, timeout=60)
    err = r.stderr.strip()
    assert r.returncode == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("foldquad-gcs: view: cannot open a window on DISPLAY :987"), err
    assert time.monotonic() - t0 < 25.0            # no 30 s wait for a heartbeat first


def test_display_problem_by_platform():
    assert display_problem({}, "linux") != "" and display_problem({"DISPLAY": ":0"}, "linux") == ""
    assert display_problem({"WAYLAND_DISPLAY": "wayland-0"}, "linux") == ""
    assert display_problem({}, "darwin") == "" and display_problem({}, "win32") == ""     # their own window systems


def _telemetry(position, yaw_rad, arms_rad, thrusts, t_s) -> Telemetry:
    """A Telemetry fed the messages the vehicle sends (HEARTBEAT armed in AUTO.LOITER,
    ATTITUDE, LOCAL_POSITION_NED, ACTUATOR_OUTPUT_STATUS: thrusts then arm angles)."""
    tel = Telemetry()
    feed(tel, position, yaw_rad, arms_rad, thrusts, t_s)
    return tel


def feed(tel, position, yaw_rad, arms_rad, thrusts, t_s) -> None:
    ms = int(t_s * 1000)
    loiter = (4 << 16) | (3 << 24)
    for msg in (m2.MAVLink_heartbeat_message(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4,
                                             m2.MAV_MODE_FLAG_SAFETY_ARMED | m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             loiter, m2.MAV_STATE_ACTIVE, 3),
                m2.MAVLink_attitude_message(ms, 0.0, 0.0, yaw_rad, 0.0, 0.0, 0.0),
                m2.MAVLink_local_position_ned_message(ms, *position, 0.0, 0.0, 0.0),
                m2.MAVLink_actuator_output_status_message(ms * 1000, 8, [*thrusts, *arms_rad] + [0.0] * 24)):
        # round trip through the wire format, as the client receives them
        tel.observe(MAV.decode(bytearray(msg.pack(MAV))))


def test_the_live_picture_follows_the_telemetry_arms_and_position():
    h = formation_angles(AF, "H")
    view = LiveView(AF, 0.0635, "test", span_m=2.0, trail_s=5.0)
    assert view.refresh(Telemetry()) is False                  # nothing yet: nothing drawn
    tel = _telemetry((0.2, -0.1, -2.0), 0.0, h, (2.45, 2.45, 2.45, 2.45), 10.0)
    assert view.refresh(tel) is True
    fig = view.figure
    # the top view's arms end at the motor positions of the MEASURED arm angles (float32 on the wire)
    proj, trail, ref_dot, body, nose, arms, rims, labels, cog = fig.artists["top view"]
    motors = motor_positions_gc_m(np.asarray(h, dtype=np.float32).astype(float), AF) + np.array([0.2, -0.1, -2.0])
    for i in range(4):
        x, y = arms[i].get_data()
        assert np.allclose([x[1], y[1]], top(motors[i]), atol=1e-6)
    text = fig.text.get_text()
    assert "formation H" in text and "AUTO.LOITER" in text and "disarmed" not in text
    assert "NED (+0.20, -0.10, -2.00) m" in text and "t =  10.00 s" in text
    # the rotors carry the colour of 2.45 N
    assert np.allclose(rims[0].get_facecolor()[:3], fig.cmap(fig.norm(2.45))[:3], atol=1e-6)
    frame = fig.frame_rgb()
    assert frame.shape == (440, 800, 3) and (frame != 255).any()
    # WHEN it flies 3 m north over 10 s: the views re-centre, the trail keeps the last 5 s
    limits0 = view.limits
    for k in range(1, 11):
        feed(tel, (0.2 + 0.3 * k, -0.1, -2.0), math.radians(90.0), h, (2.45,) * 4, 10.0 + k)
        view.refresh(tel)
    assert view.limits != limits0
    (x0, x1), (y0, y1) = view.limits[0]
    assert y0 < 3.2 < y1 and x1 - x0 == pytest.approx(2.0)     # north is up in the top view
    assert len(view.trail) == 6 and view.trail[0][0] == pytest.approx(15.0)
    # yaw 90°: the nose points east
    n = nose.get_data()
    assert n[0][1] > n[0][0] and n[1][1] == pytest.approx(n[1][0], abs=1e-6)


def test_follow_limits_keep_still_inside_and_recentre_near_an_edge():
    lim = ((-1.0, 1.0), (-1.0, 1.0))
    assert follow_limits(lim, np.array([0.5, -0.5]), 2.0) is lim                 # 0.5 m from the edges
    (x0, x1), (y0, y1) = follow_limits(lim, np.array([0.7, 0.0]), 2.0)            # within 0.4 m: centred on it
    assert (x0, x1, y0, y1) == pytest.approx((-0.3, 1.7, -1.0, 1.0))
    assert follow_limits(lim, np.array([0.0, 0.0]), 4.0) == ((-2.0, 2.0), (-2.0, 2.0))   # another span
