"""Real third-party ground stations fly the real vehicle (foldquad-sitl + foldquad-fc).

* MAVProxy 1.8.75, non-interactive (``--daemon --non-interactive --cmd ...``): ``wp load``
  of a QGC WPL 110 file, a numeric ``long 31010 3`` formation change, ``arm throttle`` and
  ``long MISSION_START``.
* MAVSDK-Python 4.1.0 (its native mavsdk_server ships in the wheel; works offline):
  connect, wait for ``health_all_ok()`` (every flag, home position and magnetometer
  included: docs/ground-station.md, "MAVSDK health"), import a QGroundControl ``.plan``, upload, arm, start, follow the mission progress to the end.

Each test asserts the flight: items reached in order, positions from telemetry at the
waypoints, the arm angles of the commanded formation, the landing. The vehicle runs
lockstep at ``--speed max`` (~20x real time here), so a mission of ~90 s of simulation
takes a few seconds of wall time. An observer (:class:`foldquad.gcs.VehicleLink`) listens
on the vehicle's ground-station link, moved to a free port by a temporary gcs.yaml so that
tests never collide with a QGroundControl or another run on 14550.

MAVProxy detail (checked on 1.8.75): ``--cmd`` runs before any packet has arrived, so
with ``--master=udpin:`` its first commands are sent nowhere. The tests therefore give it
``--master=udpout:`` to the vehicle's API socket (local port 14580 + instance), which the
vehicle answers, and run one short MAVProxy invocation per step.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
import yaml

from foldquad import gcs
from foldquad_core.mavlink2 import mavlink2
from foldquad.gcs.mission_files import MISSIONS_DIR, load_mission_settings, read_mission_file
from foldquad.run.supervisor import Supervisor, find_free_instance
from foldquad.run.orchestrator import child_argv
from foldquad_core.geo import global_to_ne

pytestmark = [pytest.mark.clients, pytest.mark.mavlink]

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
MAVPROXY = BIN / "mavproxy.py"
HOME = load_mission_settings().home
T_DEG = (0.0, 90.0, 90.0, 0.0)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Vehicle:
    """Handles of a running vehicle: instance, observer link, run folder."""

    def __init__(self, instance: int, observer: gcs.VehicleLink, run_dir: Path) -> None:
        self.instance = instance
        self.observer = observer
        self.run_dir = run_dir

    @property
    def api_local_port(self) -> int:
        return 14580 + self.instance

    @property
    def api_remote_port(self) -> int:
        return 14540 + self.instance

    def pump(self, seconds: float) -> None:
        """Keep the observer's telemetry picture fresh for ``seconds`` (wall)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.observer.recv(end - time.monotonic())


def _came_up(obs: gcs.VehicleLink, sup: Supervisor, timeout_s: float) -> bool:
    """The vehicle's heartbeat within ``timeout_s`` (False at once if a process ended)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            obs.wait_heartbeat(1.0)
            return True
        except gcs.GcsError:
            if sup.poll():
                return False
    return False


@contextlib.contextmanager
def running_vehicle(tmp_path: Path, fc_args: Sequence[str] = ()) -> Iterator[Vehicle]:
    """foldquad-sitl (hover scenario: on the ground at home) + foldquad-fc (no scenario: flown
    from a ground station, extra options ``fc_args``) lockstep at ``--speed max`` on a free
    instance, the ground-station link moved to a free port where the observer listens.

    Other runs on this machine may take the chosen instance's ports between the check and
    the bind ("Address already in use"): then the next free instance is tried, 3 times.
    """
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    gcs_port = free_udp_port()
    cfg = yaml.safe_load((REPO / "configs" / "gcs.yaml").read_text())
    cfg["links"]["gcs"]["remote_port_base"] = gcs_port  # the observer's port, not 14550
    gcs_yaml = tmp_path / "gcs.yaml"
    gcs_yaml.write_text(yaml.safe_dump(cfg))
    first = 0
    for attempt in range(3):
        instance = find_free_instance("127.0.0.1", first=first)
        # 600 s of simulation: ~30 s of wall time at --speed max, more than any test needs
        common = ["--instance", str(instance), "--duration-s", "600", "--out", str(run_dir)]
        with Supervisor(run_dir, log_tail_lines=20) as sup:
            sup.start("sitl", child_argv("sitl", [*common, "--scenario", "hover", "--speed", "max"]))
            sup.start("fc", child_argv("fc", [*common, "--gcs-config", str(gcs_yaml), *fc_args]))
            with gcs.VehicleLink(f"udpin:127.0.0.1:{gcs_port}", log=lambda s: None) as obs:
                if _came_up(obs, sup, 60.0):
                    yield Vehicle(instance, obs, run_dir)
                    return
                exits = sup.exits
                if attempt < 2 and any("Address already in use" in e.log_tail for e in exits):
                    first = instance + 1
                    continue
                pytest.fail("vehicle did not come up:\n" + "\n".join(e.describe() for e in exits)
                            + (run_dir / "fc.log").read_text()[-2000:])


@pytest.fixture
def vehicle(tmp_path):
    with running_vehicle(tmp_path) as v:
        yield v


def item_positions_ne(items) -> dict[int, tuple[float, float, float]]:
    """Expected (north, east, down) of the waypoint / loiter items, m."""
    out = {}
    for it in items:
        if it.command in (16, 19):
            n, e = global_to_ne(it.x, it.y, HOME)
            out[it.seq] = (n, e, -it.z)
    return out


def record_positions(obs: gcs.VehicleLink, last_seq: int, timeout_s: float) -> tuple[dict, dict]:
    """Follow MISSION_ITEM_REACHED until ``last_seq``; position (LOCAL_POSITION_NED) at each.

    The position is the newest one seen when the event arrives (streams are on wall time,
    so at 20x real time it can be a few tenths of a second of simulation old).
    """
    reached, positions = {}, {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s and last_seq not in reached:
        m = obs.recv(0.5)
        if m is not None and m.get_type() == "MISSION_ITEM_REACHED":
            reached[int(m.seq)] = time.monotonic() - t0
            positions[int(m.seq)] = obs.telemetry.position_ned_m
    return reached, positions


def wait_landed(obs: gcs.VehicleLink, timeout_s: float) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        obs.request_message_nowait(245)  # EXTENDED_SYS_STATE
        obs.request_message_nowait(32)   # LOCAL_POSITION_NED
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            obs.recv(0.1)
        if obs.telemetry.landed_state == gcs.MAV_LANDED_STATE_ON_GROUND:
            return True
    return False


def run_mavproxy(v: Vehicle, cwd: Path, cmds: str, until, timeout_s: float, name: str) -> str:
    """One non-interactive MAVProxy invocation; stopped once ``until()`` holds (or on timeout).

    Returns its output. ``until`` is polled while the observer keeps receiving.
    """
    log = cwd / f"mavproxy_{name}.log"
    argv = [sys.executable, str(MAVPROXY), f"--master=udpout:127.0.0.1:{v.api_local_port}",
            "--target-system=1", "--target-component=1", "--source-system=254", "--mav20",
            "--daemon", "--non-interactive", f"--state-basedir={cwd / 'mavproxy_state'}", f"--cmd={cmds}"]
    with open(log, "w") as fh:
        p = subprocess.Popen(argv, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            t0 = time.monotonic()
            ok = False
            while time.monotonic() - t0 < timeout_s:
                v.observer.recv(0.2)
                if until():
                    ok = True
                    break
                assert p.poll() is None, f"MAVProxy exited with {p.returncode}:\n{log.read_text()[-3000:]}"
        finally:
            p.terminate()
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5.0)
    out = log.read_text()
    assert ok, f"MAVProxy step {name!r} did not take effect within {timeout_s} s:\n{out[-3000:]}"
    return out


def arms_deg(obs: gcs.VehicleLink):
    a = obs.telemetry.arm_angles_rad
    return None if a is None else [math.degrees(x) for x in a]


# ======================================================================================
def test_mavproxy_flies_a_wpl_mission_with_a_formation_change(vehicle, tmp_path):
    v = vehicle
    src = MISSIONS_DIR / "square_4m.txt"
    items = read_mission_file(src).items
    (tmp_path / "m.txt").write_text(src.read_text())

    # 1. `wp load`: done when the vehicle reports the new mission's size
    out = run_mavproxy(v, tmp_path, "wp load m.txt", name="upload", timeout_s=30.0,
                       until=lambda: v.observer.telemetry.mission_total == len(items))
    assert f"Loaded {len(items)} waypoints" in out
    # the vehicle holds the file's items (downloaded by the observer). MAVProxy truncates
    # lat/lon to degE7 integers (47.3977465 -> 473977464), so positions agree to 1e-7 deg
    # (1 cm), plus float rounding
    down = v.observer.download_mission()
    assert [(i.command, i.frame, i.z) for i in down] == [(i.command, i.frame, i.z) for i in items]
    for a, b in zip(down, items):
        assert abs(a.x - b.x) <= 1.5e-7 and abs(a.y - b.y) <= 1.5e-7, (a, b)

    # 2. numeric formation change `long 31010 3` (T) on the ground: the arms move to T
    run_mavproxy(v, tmp_path, "long 31010 3", name="formation", timeout_s=30.0,
                 until=lambda: arms_deg(v.observer) is not None
                 and max(abs(a - b) for a, b in zip(arms_deg(v.observer), T_DEG)) < 1.0)

    # 3. arm and start; the mission (which begins with formation X) is flown to the landing
    last = len(items) - 1
    reached: dict = {}
    positions: dict = {}

    def progress() -> bool:
        m_seq = v.observer.telemetry.reached
        for s in m_seq:
            if s not in positions:
                positions[s] = v.observer.telemetry.position_ned_m
                reached[s] = True
        return 0 in reached  # started: MAVProxy's job is done

    run_mavproxy(v, tmp_path, "arm throttle; long MISSION_START", name="start", timeout_s=60.0, until=progress)
    more_reached, more_pos = record_positions(v.observer, last, timeout_s=90.0)
    positions.update(more_pos)
    reached.update(more_reached)
    assert sorted(reached) == list(range(len(items))), f"items reached {sorted(reached)}"
    assert v.observer.telemetry.reached == list(range(len(items)))  # in order, each once
    # every waypoint was reached at its position (0.3 m: acceptance radius 0.1 m plus the
    # age of the wall-clock-paced position stream at ~20x real time)
    for seq, (n, e, d) in item_positions_ne(items).items():
        p = positions[seq]
        assert p is not None and math.dist(p, (n, e, d)) < 0.3, (seq, p, (n, e, d))
    assert wait_landed(v.observer, 20.0)
    n, e, d = v.observer.telemetry.position_ned_m
    assert math.hypot(n, e) < 0.3 and abs(d) < 0.15  # landed back at home
    # the mission's last formation item is X
    assert max(abs(a - 45.0) for a in arms_deg(v.observer)) < 1.0


MAVSDK_CLIENT = textwrap.dedent('''
    import json, math, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    url, plan = sys.argv[1], sys.argv[2]
    out = {"events": []}
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    out["connection"] = str(m.add_any_connection(url))
    system = m.first_autopilot(30.0)
    assert system is not None, "no autopilot"
    tel, action, mission = Telemetry(system), Action(system), MissionRaw(system)
    t0 = time.monotonic()
    def healthy():
        h = tel.health()
        return {k: bool(getattr(h, k)) for k in dir(h) if k.startswith("is_")}
    # the first check most MAVSDK scripts make: every flag, the magnetometer's included
    # (the SITL simulates one and SYS_STATUS claims it; docs/ground-station.md, "MAVSDK health")
    while not tel.health_all_ok():
        assert time.monotonic() - t0 < 30, f"health never ok: {healthy()}"
        time.sleep(0.05)
    out["health_s"] = round(time.monotonic() - t0, 2)
    out["health"] = healthy()
    out["health_all_ok"] = bool(tel.health_all_ok())
    items = mission.import_qgroundcontrol_mission(plan).mission_items
    out["items"] = len(items)
    mission.upload_mission(items)
    out["downloaded"] = len(mission.download_mission())
    action.arm()
    mission.start_mission()
    progress, samples = [], []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        p = mission.mission_progress() if hasattr(mission, "mission_progress") else None
        pv = tel.position_velocity_ned()
        samples.append([pv.position.north_m, pv.position.east_m, pv.position.down_m])
        if mission.is_mission_finished():
            break
        time.sleep(0.02)
    out["finished"] = bool(mission.is_mission_finished())
    t0 = time.monotonic()
    ON_GROUND = 1  # Telemetry.LandedState
    while int(tel.landed_state()) != ON_GROUND and time.monotonic() - t0 < 30:
        time.sleep(0.05)
    out["landed_state"] = int(tel.landed_state())
    out["armed_at_end"] = bool(tel.armed())
    out["samples"] = samples
    pv = tel.position_velocity_ned()
    out["final"] = [pv.position.north_m, pv.position.east_m, pv.position.down_m]
    print("RESULT " + json.dumps(out))
''')


def test_mavsdk_flies_a_qgc_plan_mission(vehicle, tmp_path):
    v = vehicle
    script = tmp_path / "mavsdk_client.py"
    script.write_text(MAVSDK_CLIENT)
    plan = MISSIONS_DIR / "hover_formations.plan"
    items = read_mission_file(plan).items
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, str(script), f"udpin://127.0.0.1:{v.api_remote_port}", str(plan)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    # the observer watches the same flight on the ground-station link meanwhile
    t0 = time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 200:
        v.observer.recv(0.2)
    if p.poll() is None:
        p.kill()
    text = p.communicate(timeout=10)[0]
    lines = [ln for ln in text.splitlines() if ln.startswith("RESULT ")]
    assert p.returncode == 0 and lines, text[-4000:]
    res = json.loads(lines[-1][len("RESULT "):])
    # MAVSDK's health: every flag true, home and magnetometer included, so health_all_ok()
    h = res["health"]
    assert set(h) == {"is_gyrometer_calibration_ok", "is_accelerometer_calibration_ok",
                      "is_magnetometer_calibration_ok", "is_local_position_ok", "is_global_position_ok",
                      "is_home_position_ok", "is_armable"}, h   # a new MAVSDK flag must be looked at
    assert all(h.values()), h
    assert res["health_all_ok"] is True
    ss = v.observer.request_message(1, "SYS_STATUS", timeout_s=3.0)
    mag = mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    assert ss is not None and ss.onboard_control_sensors_present & mag and ss.onboard_control_sensors_health & mag
    assert res["items"] == len(items) and res["downloaded"] == len(items)
    assert res["finished"], res
    # the observer saw every item reached, in order
    assert v.observer.telemetry.reached == list(range(len(items)))
    # MAVSDK's own telemetry: it hovered at 2 m above home (5 cm: noise-free position
    # stream of a hover held to a few mm) and ended landed near home
    alts = [-s[2] for s in res["samples"]]
    assert max(alts) == pytest.approx(2.0, abs=0.05)
    hovering = [s for s in res["samples"] if -s[2] > 1.9]
    assert hovering and max(math.hypot(s[0], s[1]) for s in hovering) < 0.1
    assert res["landed_state"] == 1, res["landed_state"]  # MAVSDK LandedState.ON_GROUND
    n, e, d = res["final"]
    assert math.hypot(n, e) < 0.3 and abs(d) < 0.15
