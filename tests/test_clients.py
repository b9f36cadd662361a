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

Through an emulated radio (``loss=0.1,latency_ms=50`` both ways on the client's link): a
20-item mission uploaded, downloaded with the same client and compared item by item, then
flown, with MAVProxy (``wp load`` / ``wp list``; its lost one-shot requests repeated as a user
would) and MAVSDK (``mission_raw``); figures in docs/reliability.md. And MAVProxy against a
signed vehicle (``signing key PASSPHRASE``; no key / a wrong one refused and counted).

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
import re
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
from foldquad_core.mavlink2 import mavlink2, mavutil
from foldquad.gcs.mission_files import MISSIONS_DIR, format_wpl, load_mission_home, read_mission_file
from foldquad.bench.soak import lockstep_speed_from_now
from foldquad.run.supervisor import Supervisor, find_free_instance
from foldquad.run.orchestrator import child_argv
from foldquad_core.geo import global_to_ne, ned_to_global
from foldquad_core.signing import SigningState
from firmware_model.mission.items import GLOBAL_COORDINATE_FRAMES, MavCmd, MavFrame, RawMissionItem

pytestmark = [pytest.mark.clients, pytest.mark.mavlink]

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
MAVPROXY = BIN / "mavproxy.py"
HOME = load_mission_home()
T_DEG = (0.0, 90.0, 90.0, 0.0)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Vehicle:
    """Handles of a running vehicle: instance, observer link, run folder."""

    def __init__(self, instance: int, observer: gcs.VehicleLink, run_dir: Path, sitl_pid: int) -> None:
        self.instance = instance
        self.observer = observer
        self.run_dir = run_dir
        self.sitl_pid = sitl_pid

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

    def lockstep_speed_from_now(self, speed: str, timeout_s: float = 10.0) -> None:
        """Pace the lockstep SITL at real time (``"1"``) or as fast as it goes (``"max"``) from its
        next tick (:func:`foldquad.bench.soak.lockstep_speed_from_now`)."""
        lockstep_speed_from_now(self.sitl_pid, self.run_dir / "sitl.log", speed, self.pump, timeout_s)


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
def running_vehicle(tmp_path: Path, fc_args: Sequence[str] = (), *, api_impairment: dict | None = None,
                    observer_signing: SigningState | None = None, speed: str = "max",
                    duration_s: float = 600.0) -> Iterator[Vehicle]:
    """foldquad-sitl (hover scenario: on the ground at home) + foldquad-fc (no scenario: flown
    from a ground station, extra options ``fc_args``) lockstep at ``--speed max`` on a free
    instance (``speed``: the SITL's ``--speed``), the ground-station link moved to a free port
    where the observer listens.

    ``duration_s``: the SITL's run length in simulation time (a cap: the test stops it).
    ``api_impairment``: an emulated radio on the API link only (the ``impairment.api`` entry of
    the temporary gcs.yaml, e.g. ``{"loss": 0.1, "latency_ms": 50}`` on both directions), the
    link the tested client uses; the observer's link stays perfect, so that what it reports
    about the flight is not itself thinned by the loss. ``observer_signing``: the observer
    signs with this key (a signed vehicle ignores an unsigned observer's requests).
    On exit the processes are stopped (SIGTERM) and ``run/fc_summary.json`` is written.

    Other runs on this machine may take the chosen instance's ports between the check and
    the bind ("Address already in use"): then the next free instance is tried, 3 times.
    """
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    gcs_port = free_udp_port()
    cfg = yaml.safe_load((REPO / "configs" / "gcs.yaml").read_text())
    cfg["links"]["gcs"]["remote_port_base"] = gcs_port  # the observer's port, not 14550
    if api_impairment is not None:
        cfg["impairment"]["api"] = dict(api_impairment)
    gcs_yaml = tmp_path / "gcs.yaml"
    gcs_yaml.write_text(yaml.safe_dump(cfg))
    first = 0
    for attempt in range(3):
        instance = find_free_instance("127.0.0.1", first=first)
        # 600 s of simulation by default: ~30 s of wall time at --speed max, more than most tests need
        common = ["--instance", str(instance), "--duration-s", f"{duration_s:g}", "--out", str(run_dir)]
        with Supervisor(run_dir, log_tail_lines=20) as sup:
            sup.start("sitl", child_argv("sitl", [*common, "--scenario", "hover", "--speed", speed]))
            sup.start("fc", child_argv("fc", [*common, "--gcs-config", str(gcs_yaml), *fc_args]))
            with gcs.VehicleLink(f"udpin:127.0.0.1:{gcs_port}", log=lambda s: None, signing=observer_signing) as obs:
                if _came_up(obs, sup, 60.0):
                    yield Vehicle(instance, obs, run_dir, sup.pid("sitl"))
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


#: The shared vehicle's SITL run length in simulation time: a cap (it is stopped once its last
#: test is done). 15 min of wall time at its speed, more than its checks together need.
SHARED_DURATION_S = 3600.0
#: The shared vehicle's lockstep speed. Its checks wait on the wall clock (a tool's connection
#: waits for the 1 Hz heartbeat, the test_tool_commands_on_the_real_vehicle's eight take ~10 s),
#: and at --speed max the two processes burn ~1.6 CPUs all the while, taken from the other test
#: worker. At 4x its 1 s formation changes take 0.25 s: the three tests took 17.2 s of wall time,
#: as at max (17.8), and 22.5 s of CPU instead of 31 (issue 19).
SHARED_SPEED = "4"
#: X's arm angles, rad (the shared vehicle is found, and must be left, in X).
X_ARMS_RAD = tuple(math.radians(a) for a in (45.0, 45.0, 45.0, 45.0))


class SharedVehicle:
    """One running vehicle (as :func:`vehicle`: on the ground at home, disarmed, formation X, no
    mission) for checks that leave it as they found it, across modules (issue 19: each read-only
    check used to start its own SITL + controller pair).

    The ``shared_vehicle`` fixture (tests/conftest.py) starts it on the first test that asks, gives
    each test the observer's STATUSTEXT list empty (no earlier test's text can satisfy a wait), and
    after each test checks that it was left as found — disarmed, arms in X, no mission, every
    parameter at its value of the vehicle's start; a test that left it changed fails there and the
    vehicle is replaced. It is stopped after the last test that uses it (tests/conftest.py,
    ``pytest_runtest_teardown``): those tests share ``xdist_group("shared_vehicle")`` so that they
    run one after the other on one worker. A test that changes the vehicle restores it itself.
    """

    def __init__(self, root: Path) -> None:
        self._root = root
        self._stack: contextlib.ExitStack | None = None
        self._starts = 0
        self.vehicle: Vehicle | None = None
        self._params: dict[str, float] = {}

    def get(self) -> Vehicle:
        """The running vehicle (started now if none is running), its STATUSTEXT list emptied."""
        if self.vehicle is None:
            self._starts += 1
            run = self._root / f"vehicle{self._starts}"
            run.mkdir()
            stack = contextlib.ExitStack()
            try:
                self.vehicle = stack.enter_context(running_vehicle(run, duration_s=SHARED_DURATION_S, speed=SHARED_SPEED))
            except BaseException:
                stack.close()
                raise
            self._stack = stack
            self._params = self._param_values()
        self.vehicle.observer.telemetry.statustexts.clear()
        return self.vehicle

    def _param_values(self) -> dict[str, float]:
        return {p.name: p.value for p in self.vehicle.observer.param_list()}

    def check_as_found(self) -> None:
        """Raise AssertionError (and stop the vehicle) unless it is as :meth:`get` found it."""
        v = self.vehicle
        try:
            v.pump(0.3)    # the newest telemetry (1 Hz heartbeats: the arming state is in them)
            obs = v.observer
            tel = obs.telemetry
            assert tel.armed is False, "the shared vehicle was left armed"
            assert tel.arm_angles_rad is not None and all(
                abs(a - x) <= math.radians(1.0) for a, x in zip(tel.arm_angles_rad, X_ARMS_RAD)), \
                f"the shared vehicle was left with arms at {tel.arm_angles_rad} rad, not X"
            assert obs.download_mission() == [], "the shared vehicle was left with a mission"
            now = self._param_values()
            changed = {k: (self._params.get(k), now.get(k)) for k in set(self._params) | set(now)
                       if self._params.get(k) != now.get(k)}
            assert not changed, f"the shared vehicle was left with parameters changed (was, now): {changed}"
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        """Stop the vehicle (SIGTERM to both processes); the next :meth:`get` starts a new one."""
        stack, self._stack, self.vehicle = self._stack, None, None
        if stack is not None:
            stack.close()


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


def run_mavproxy(v: Vehicle, cwd: Path, cmds: str, until, timeout_s: float, name: str, *,
                 must: bool = True, stalled=None) -> str:
    """One non-interactive MAVProxy invocation; stopped once ``until()`` holds (or on timeout).

    Returns its output. ``until`` is polled while the observer keeps receiving. With
    ``must=False`` a timeout is not a failure (the output ends with ``TIMEOUT``).
    ``stalled(elapsed_s, output)``: True ends the attempt early as a timeout.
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
                if stalled is not None and stalled(time.monotonic() - t0, log.read_text()):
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
    assert ok or not must, f"MAVProxy step {name!r} did not take effect within {timeout_s} s:\n{out[-3000:]}"
    return out if ok else out + "\nTIMEOUT"


def run_mavproxy_repeating(v: Vehicle, cwd: Path, cmds: str, until, timeout_s: float, name: str,
                           attempts: int, stalled=None) -> tuple[int, str]:
    """``cmds`` in a fresh MAVProxy until ``until()`` holds, at most ``attempts`` times: what a user
    does when MAVProxy 1.8.75 sends a one-shot request that the radio lost (it sends
    MISSION_COUNT, MISSION_REQUEST_LIST and COMMAND_LONG once and never again; docs/reliability.md,
    "Third-party clients through the radio"). Returns (attempts used, output of the last one)."""
    for k in range(1, attempts + 1):
        out = run_mavproxy(v, cwd, cmds, until, timeout_s, f"{name}{k}", must=k == attempts, stalled=stalled)
        if not out.endswith("\nTIMEOUT"):
            return k, out
    raise AssertionError("unreachable")  # the last attempt asserts


# ---- the 20-item mission of the lossy-radio tests -----------------------------------
#: The issue's radio, on both directions of the client's link (foldquad-fc --gcs-impairment
#: loss=0.1,latency_ms=50 sets the same on every link; here only on the API link, see running_vehicle).
LOSSY = {"loss": 0.1, "latency_ms": 50.0}
#: degE7: MISSION_ITEM_INT carries latitude/longitude as int32 x 1e7 and MAVProxy truncates
#: (int(x * 1e7), so 47.3977420 can become 473977419): one unit, 1e-7 deg (1.1 cm), plus float rounding.
DEG_E7_TOL = 1.5e-7


def twenty_item_mission() -> list[RawMissionItem]:
    """20 items, GLOBAL_RELATIVE_ALT about home: take-off to 2 m, 1.5 m/s, then 8 waypoints on a
    1.2 m circle each followed by a formation change (H, Y, T, X, twice), back home, land.
    ~100 s of simulation (a waypoint and its formation change ~10.4 s: the reference stops on every
    point, each formation change ~3 s), 6-15 s of wall time at --speed max. Coordinates on the degE7 grid (what
    MISSION_ITEM_INT carries); waypoint yaw NaN (keep the heading)."""
    items: list[RawMissionItem] = []

    def add(command: int, frame: int = MavFrame.GLOBAL_RELATIVE_ALT, n: float | None = None,
            e: float | None = None, **params: float) -> None:
        x = y = z = 0.0
        if n is not None:
            lat, lon, _ = ned_to_global(n, e, 0.0, HOME)
            x, y, z = round(lat, 7), round(lon, 7), 2.0
        items.append(RawMissionItem(seq=len(items), frame=frame, command=command, current=int(not items),
                                    x=x, y=y, z=z, **params))

    add(MavCmd.NAV_TAKEOFF, n=0.0, e=0.0)
    add(MavCmd.DO_CHANGE_SPEED, MavFrame.MISSION, param1=1.0, param2=1.5, param3=-1.0)
    for k, formation in enumerate((1, 2, 3, 0, 1, 2, 3, 0)):     # H Y T X H Y T X
        a = 2.0 * math.pi * k / 8.0
        add(MavCmd.NAV_WAYPOINT, n=round(1.2 * math.cos(a), 2), e=round(1.2 * math.sin(a), 2), param4=math.nan)
        add(MavCmd.USER_1, MavFrame.MISSION, param1=float(formation))
    add(MavCmd.NAV_WAYPOINT, n=0.0, e=0.0, param4=math.nan)
    add(MavCmd.NAV_LAND, n=0.0, e=0.0)
    assert len(items) == 20
    return items


def mission_differences(got: Sequence[RawMissionItem], sent: Sequence[RawMissionItem], *,
                        xy_deg_tol: float = DEG_E7_TOL, value_tol: float = 0.0) -> list[str]:
    """Item-by-item comparison; [] = intact. seq, command, frame, autocontinue exact; params and z
    are float32 on the wire (1e-6 relative, NaN = NaN) or within ``value_tol`` (a text format's
    rounding); x/y of global frames within ``xy_deg_tol``, of other frames within 1e-6."""
    def same(a: float, b: float) -> bool:
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-6, abs_tol=max(1e-6, value_tol))

    out = [] if len(got) == len(sent) else [f"{len(got)} items, sent {len(sent)}"]
    for g, w in zip(got, sent):
        if (g.seq, g.command, g.frame, g.autocontinue) != (w.seq, w.command, w.frame, w.autocontinue):
            out.append(f"item {w.seq}: (seq, command, frame, autocontinue) {(g.seq, g.command, g.frame, g.autocontinue)}"
                       f" != {(w.seq, w.command, w.frame, w.autocontinue)}")
        for name in ("param1", "param2", "param3", "param4", "z"):
            if not same(getattr(g, name), getattr(w, name)):
                out.append(f"item {w.seq}: {name} {getattr(g, name)} != {getattr(w, name)}")
        tol = xy_deg_tol if w.frame in GLOBAL_COORDINATE_FRAMES else 1e-6
        for name in ("x", "y"):
            if not abs(getattr(g, name) - getattr(w, name)) <= tol:
                out.append(f"item {w.seq}: {name} {getattr(g, name)!r} != {getattr(w, name)!r} (tolerance {tol})")
    return out


#: A line of MAVProxy's `wp list` (show_and_save: "%u %u %.10f %.10f %f p1=%.1f ... cur=%u auto=%u").
WP_LIST_LINE = re.compile(r"(\d+) (\d+) (\S+) (\S+) (\S+) p1=(\S+) p2=(\S+) p3=(\S+) p4=(\S+) cur=(\d+) auto=(\d+)$")


def parse_wp_list(output: str) -> list[RawMissionItem]:
    """The items MAVProxy printed for `wp list`, in order (its lines carry no index)."""
    items = []
    for line in output.splitlines():
        m = WP_LIST_LINE.search(line)
        if m:
            cmd, frame, x, y, z, p1, p2, p3, p4, cur, auto = m.groups()
            items.append(RawMissionItem(seq=len(items), frame=int(frame), command=int(cmd), current=int(cur),
                                        autocontinue=int(auto), param1=float(p1), param2=float(p2),
                                        param3=float(p3), param4=float(p4), x=float(x), y=float(y), z=float(z)))
    return items


#: The mission protocol's packets, as mission_traffic counts them.
MISSION_PACKETS = ("MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ITEM_INT", "MISSION_ACK",
                   "MISSION_REQUEST_LIST")


def tlog_packets(v: Vehicle, types: Sequence[str]) -> Iterator[tuple[str, str]]:
    """(sender "vehicle" | "client", message type) of each packet of ``types`` in the vehicle's gcs.tlog
    so far (every packet in and out of its links, "in" after the radio's loss; flushed at least once
    per wall second)."""
    log = mavutil.mavlink_connection(str(v.run_dir / "gcs.tlog"))
    try:
        while (m := log.recv_match(type=list(types))) is not None:
            yield ("vehicle" if m.get_srcSystem() == 1 else "client"), m.get_type()
    finally:
        log.close()


def mission_traffic(v: Vehicle) -> str:
    """Mission-protocol packets in the vehicle's gcs.tlog, by sender: the retries of both sides."""
    from collections import Counter
    c = Counter(f"{sender} {t}" for sender, t in tlog_packets(v, MISSION_PACKETS))
    return ", ".join(f"{k} {n}" for k, n in sorted(c.items()))


def vehicle_sent(v: Vehicle, msg_type: str) -> int:
    """Packets of ``msg_type`` the vehicle has sent on its ground-station links so far."""
    return sum(sender == "vehicle" for sender, _ in tlog_packets(v, (msg_type,)))


def fc_summary(v: Vehicle) -> dict:
    """The controller's summary.json (written when running_vehicle stopped it)."""
    return json.loads((v.run_dir / "fc_summary.json").read_text())


def assert_lossy_link_counted(summary: dict) -> dict:
    """The API link's radio really lost ~10 % each way (binomial, 4 sigma) and delayed every
    delivered datagram; the observer's link was perfect. Returns the API link's counters."""
    imp = summary["gcs_impairment"]
    assert "gcs" not in imp, imp.keys()
    api = imp["api"]
    # to the client: telemetry, many hundreds of datagrams, so some are surely lost (0.9^500 ~ 1e-23);
    # from it: heartbeats and requests, some tens (0 lost of 60 happens 0.2 % of the time: only the rate is checked)
    assert api["to_gcs"]["offered"] > 500 and api["to_gcs"]["dropped_loss"] > 0, api
    for d in ("to_gcs", "from_gcs"):
        c = api[d]
        assert c["offered"] > 30 and c["delayed"] == c["delivered"], (d, c)
        assert abs(c["dropped_loss"] / c["offered"] - 0.1) < 4 * math.sqrt(0.09 / c["offered"]), (d, c)
    return api


def note_reached(v: Vehicle, positions: dict) -> None:
    """Position (LOCAL_POSITION_NED, the newest seen) at each MISSION_ITEM_REACHED received so far;
    called after every message the observer receives, so it is the position when the event came."""
    for s_ in v.observer.telemetry.reached:
        positions.setdefault(s_, v.observer.telemetry.position_ned_m)


def follow_mission(v: Vehicle, items: Sequence[RawMissionItem], positions: dict, timeout_s: float) -> None:
    """After the start: MISSION_ITEM_REACHED to the last item on the (perfect) observer link, then
    the landing and the disarm; asserts the flight. ``positions``: those noted so far (note_reached)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s and len(items) - 1 not in v.observer.telemetry.reached:
        v.observer.recv(0.5)
        note_reached(v, positions)
    assert v.observer.telemetry.reached == list(range(len(items))), v.observer.telemetry.reached  # in order, once
    # every waypoint at its position (0.3 m: acceptance radius 0.1 m plus the age of the
    # wall-clock-paced position stream at ~20x real time; the vehicle stops at each waypoint)
    for seq, (n, e, d) in item_positions_ne(items).items():
        p = positions.get(seq)
        assert p is not None and math.dist(p, (n, e, d)) < 0.3, (seq, p, (n, e, d))
    assert wait_landed(v.observer, 30.0)
    t0 = time.monotonic()
    while v.observer.telemetry.armed and time.monotonic() - t0 < 20.0:   # COM_DISARM_LAND 2 s of simulation
        v.observer.recv(0.2)
    assert not v.observer.telemetry.armed
    n, e, d = v.observer.telemetry.position_ned_m
    assert math.hypot(n, e) < 0.3 and abs(d) < 0.15  # landed back at home
    t = v.observer.telemetry.reached_vehicle_time_s
    print(f"\nitems 0..{len(items) - 1} reached over {t[len(items) - 1] - t[0]:.1f} s of simulation")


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
    t = v.observer.telemetry.reached_vehicle_time_s
    print(f"\nitems 0..{len(items) - 1} reached over {t[len(items) - 1] - t[0]:.1f} s of simulation")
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
    out["landed_s"] = round(time.monotonic() - t0, 2)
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
    # the client's output goes to a file, not a pipe: nothing reads a pipe before the client exits, and
    # its RESULT line (a position sample every 20 ms) outgrew the 64 KiB pipe buffer when the flight
    # took longer in wall time (a loaded machine), so the client blocked on print until it was killed
    out_file = tmp_path / "mavsdk_client.out"
    with out_file.open("w") as out:
        p = subprocess.Popen([sys.executable, str(script), f"udpin://127.0.0.1:{v.api_remote_port}", str(plan)],
                             stdout=out, stderr=subprocess.STDOUT, text=True, env=env)
        # the observer watches the same flight on the ground-station link meanwhile
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < 200:
            v.observer.recv(0.2)
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)
    text = out_file.read_text()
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


# ======================================================================================
# The radio (loss=0.1,latency_ms=50 both ways) on the client's link: a 20-item mission
# up, down with the same client, compared item by item, then flown. The radios count
# simulation time in lockstep (configs/gcs.yaml, impairment), so at --speed max (~20x) the
# 50 ms is ~2.5 ms of the client's wall clock (the loss is 10 % whatever the speed). MAVSDK's
# "--speed 1" case runs the vehicle in real time, so that its 0.5 s transfer timers see the
# 50 ms too, and stops after the transfer (the flight would take ~100 s of wall time). MAVProxy's
# transfers run in real time too (the vehicle's 0.25 s re-requests and the radio's 50 ms are then
# MAVProxy's, and the vehicle idles at the wall clock's pace instead of burning two CPUs through
# the ~25 s that MAVProxy's wall-time timers take: issue 19), then the flight at --speed max.
#: Simulation-time cap of these runs: MAVSDK's transfers at --speed max can take 100-300 s of
#: simulation, a repeated one more; MAVProxy's at --speed 1 their ~30 s of wall time; the flight ~100 s.
LOSSY_DURATION_S = 1800.0
MAVSDK_LOSSY_CASES = [pytest.param("max", True, id="speed_max-flown"), pytest.param("1", False, id="speed_1-transfer")]


def test_mavproxy_twenty_items_through_a_lossy_radio_up_down_and_flown(tmp_path):
    items = twenty_item_mission()
    (tmp_path / "m.txt").write_text(format_wpl(items))
    t_start = time.monotonic()
    # --seed 44: the radio draws its fate per datagram in order (default_rng([seed, link 1 = api,
    # direction 1 = from the client])), and with 44 the first datagram from the client is lost: it is
    # MAVProxy's MISSION_COUNT (`--cmd` runs before its first heartbeat), so every run meets the
    # lost one-shot request (the next loss from the client is its 34th datagram)
    # the transfers in real time (--speed 1), the flight at --speed max (SIGUSR2 before the arming)
    with running_vehicle(tmp_path, ["--seed", "44"], api_impairment=LOSSY, speed="1",
                         duration_s=LOSSY_DURATION_S) as v:
        # 1. `wp load`: done when the vehicle reports the new mission's size (MISSION_CURRENT.total,
        # seen on the perfect observer link). MAVProxy sends MISSION_COUNT once: lost (10 %), the
        # vehicle never hears of the upload, so the user repeats `wp load` (at most 4 times here:
        # P(4 lost counts) = 1e-4); the items themselves are re-requested by the vehicle (0.25 s x 5).
        # 14 s an attempt: a heard upload took 5.2 s in real time, alone (MAVProxy's start, 20 round
        # trips of 100 ms, ~4 lost ones at 0.25 s each). A lost one is given up after 6 s when the
        # vehicle has sent no MISSION_REQUEST_INT (its gcs.tlog, flushed every wall second): MAVProxy
        # sends the COUNT as it starts (~1.5 s) and a vehicle that heard it asks for item 0 at once,
        # so 6 s leaves ~3 s for a slow start (the whole 14 s were waited before: issue 19)
        t0 = time.monotonic()
        up_tries, out = run_mavproxy_repeating(v, tmp_path, "wp load m.txt", name="upload", timeout_s=14.0, attempts=4,
                                               until=lambda: v.observer.telemetry.mission_total == len(items),
                                               stalled=lambda t, log: t > 6.0 and vehicle_sent(v, "MISSION_REQUEST_INT") == 0)
        up_s = time.monotonic() - t0
        assert f"Loaded {len(items)} waypoints in" in out and f"Sent all {len(items)} waypoints" in out
        # the first `wp load` was lost (seed 44): MAVProxy printed its "Loaded 20 waypoints from m.txt"
        # and then nothing, no error; the vehicle never saw that MISSION_COUNT (checked in the tlog below)
        assert up_tries >= 2
        first = (tmp_path / "mavproxy_upload1.log").read_text()
        assert f"Loaded {len(items)} waypoints from m.txt" in first and "Sent all" not in first, first[-2000:]
        # 2. `wp list` with the same client: MISSION_REQUEST_LIST, then MAVProxy requests 5 items at a
        # time and re-requests one not answered in 2 s. REQUEST_LIST and the COUNT answer are sent once
        # each: either lost (19 %), nothing happens and the user repeats (P(4 in a row) = 1.3e-3;
        # an attempt killed while items were still coming counts the same).
        # `wp list` prints every item (lat/lon to 1e-10 deg, params to 0.1) and saves it as WPL
        # (mavproxy_state/way.txt, pymavlink's "%f": lat/lon to 1e-6 deg = 11 cm, params to 1e-6),
        # both are compared
        way = tmp_path / "mavproxy_state" / "way.txt"
        way.unlink(missing_ok=True)
        t0 = time.monotonic()
        # an attempt whose request or count was lost shows no "Requesting 20 waypoints" (printed on the
        # vehicle's MISSION_COUNT): given up after 4 s; a started one gets 40 s (each lost item costs
        # MAVProxy's 2 s re-request timer)
        down_tries, out = run_mavproxy_repeating(
            v, tmp_path, "wp list", name="download", timeout_s=40.0, attempts=4, until=lambda: way.exists(),
            stalled=lambda t, log: t > 4.0 and f"Requesting {len(items)} waypoints" not in log)
        down_s = time.monotonic() - t0
        time.sleep(0.2)   # until() fires when the file appears; its write and the printout are done by then
        printed = parse_wp_list(out)
        # printed: degE7 truncation; params printed "%.1f" (these are multiples of 0.5), z "%f"
        assert mission_differences(printed, items, value_tol=0.05) == []
        # file: "%f" rounds lat/lon to 1e-6 deg (5e-7) on top of the degE7 truncation
        assert mission_differences(read_mission_file(way).items, items, xy_deg_tol=5e-7 + DEG_E7_TOL) == []
        # 3. arm and start (COMMAND_LONGs sent once each: repeated while item 0 is not reached), then
        # the whole mission is flown, in order, to the landing and the disarm
        positions: dict = {}

        def started() -> bool:
            note_reached(v, positions)
            return 0 in v.observer.telemetry.reached

        v.lockstep_speed_from_now("max")
        t0 = time.monotonic()
        start_tries, _ = run_mavproxy_repeating(v, tmp_path, "arm throttle; long MISSION_START", name="start",
                                                timeout_s=6.0, attempts=4, until=started)
        follow_mission(v, items, positions, timeout_s=120.0)
        fly_s = time.monotonic() - t0
    summary = fc_summary(v)
    api = assert_lossy_link_counted(summary)
    assert summary["waypoints_reached"] == summary["waypoints_total"] == len(items)
    traffic = mission_traffic(v)
    assert "client MISSION_COUNT 1," in traffic, traffic   # one COUNT of the up_tries reached the vehicle
    print(f"\nMAVProxy through loss=0.1,latency_ms=50, transfers at --speed 1, flight at max: upload {up_s:.1f} s ({up_tries} x wp load), download "
          f"{down_s:.1f} s ({down_tries} x wp list), start+flight {fly_s:.1f} s ({start_tries} x arm+start), "
          f"test {time.monotonic() - t_start:.1f} s; to client {api['to_gcs']['dropped_loss']}/"
          f"{api['to_gcs']['offered']} lost, from client {api['from_gcs']['dropped_loss']}/"
          f"{api['from_gcs']['offered']} lost; waypoints reached {summary['waypoints_reached']}/"
          f"{summary['waypoints_total']}; tlog: {traffic}")


MAVSDK_LOSSY_CLIENT = textwrap.dedent('''
    # MAVSDK-Python 4.1.0 (mission_raw): upload, download with the same client, arm, start, follow.
    # Every call that fails is repeated (at most 3 times) and counted: what a script would do.
    import json, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.mission_raw import MissionRaw, MissionItem
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    url, items_json, what = sys.argv[1], sys.argv[2], sys.argv[3]   # what: "fly" or "transfer" (stop after it)
    sent = json.loads(open(items_json).read())
    out = {"tries": {}, "errors": []}
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(url)
    t0 = time.monotonic()
    system = m.first_autopilot(30.0)
    assert system is not None, "no autopilot"
    tel, action, mission = Telemetry(system), Action(system), MissionRaw(system)
    out["connect_s"] = round(time.monotonic() - t0, 2)
    t0 = time.monotonic()
    while not tel.health_all_ok():
        assert time.monotonic() - t0 < 30, "health never ok"
        time.sleep(0.05)
    out["health_s"] = round(time.monotonic() - t0, 2)

    def tried(name, call):
        for k in range(1, 4):
            t = time.monotonic()
            try:
                r = call()
                out["tries"][name] = k
                out[name + "_s"] = round(time.monotonic() - t, 2)
                return r
            except Exception as exc:   # MissionRawError / ActionError: the result code is in str()
                out["errors"].append(f"{name} try {k}: {exc}"[:200])
        raise SystemExit("RESULT " + json.dumps(out))

    items = [MissionItem(**it) for it in sent]
    tried("upload", lambda: mission.upload_mission(items))
    got = tried("download", mission.download_mission)
    out["downloaded"] = [{k: getattr(g, k) for k in sent[0]} for g in got]
    if what == "transfer":
        print("RESULT " + json.dumps(out))
        sys.exit(0)
    tried("arm", action.arm)
    tried("start", mission.start_mission)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and not mission.is_mission_finished():
        time.sleep(0.05)
    out["finished"] = bool(mission.is_mission_finished())
    out["flight_s"] = round(time.monotonic() - t0, 2)
    out["progress"] = [mission.mission_progress().current, mission.mission_progress().total] \\
        if hasattr(mission, "mission_progress") else None
    t0 = time.monotonic()
    while (int(tel.landed_state()) != 1 or tel.armed()) and time.monotonic() - t0 < 30:   # 1 = ON_GROUND
        time.sleep(0.05)
    out["landed_s"] = round(time.monotonic() - t0, 2)
    out["landed_state"] = int(tel.landed_state())
    out["armed_at_end"] = bool(tel.armed())
    print("RESULT " + json.dumps(out))
''')


def mavsdk_item(it: RawMissionItem) -> dict:
    """MAVSDK's MissionItem fields (MISSION_ITEM_INT: x/y int32, degE7 in global frames)."""
    scale = 1e7 if it.frame in GLOBAL_COORDINATE_FRAMES else 1.0
    return {"seq": it.seq, "frame": it.frame, "command": it.command, "current": it.current,
            "autocontinue": it.autocontinue, "param1": it.param1, "param2": it.param2, "param3": it.param3,
            "param4": it.param4, "x": int(round(it.x * scale)), "y": int(round(it.y * scale)), "z": it.z,
            "mission_type": 0}


@pytest.mark.parametrize("speed, fly", MAVSDK_LOSSY_CASES)
def test_mavsdk_twenty_items_through_a_lossy_radio_up_down_and_flown(tmp_path, speed, fly):
    items = twenty_item_mission()
    sent = [mavsdk_item(it) for it in items]
    (tmp_path / "items.json").write_text(json.dumps(sent))
    script = tmp_path / "mavsdk_lossy.py"
    script.write_text(MAVSDK_LOSSY_CLIENT)
    t_start = time.monotonic()
    with running_vehicle(tmp_path, ["--seed", "4"], api_impairment=LOSSY, speed=speed,
                         duration_s=LOSSY_DURATION_S) as v:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        out_file = tmp_path / "mavsdk_lossy.out"     # a file, not a pipe that nobody reads until the end
        with out_file.open("w") as out:
            p = subprocess.Popen([sys.executable, str(script), f"udpin://127.0.0.1:{v.api_remote_port}",
                                  str(tmp_path / "items.json"), "fly" if fly else "transfer"],
                                 stdout=out, stderr=subprocess.STDOUT, text=True, env=env)
            t0 = time.monotonic()
            positions: dict = {}
            while p.poll() is None and time.monotonic() - t0 < 200:   # the observer follows the flight meanwhile
                v.observer.recv(0.2)
                note_reached(v, positions)
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
        text = out_file.read_text()
        client_s = time.monotonic() - t0
        lines = [ln for ln in text.splitlines() if ln.startswith("RESULT ")]
        assert lines, text[-4000:]
        res = json.loads(lines[-1][len("RESULT "):])
        assert p.returncode == 0, (res, text[-3000:])
        # a repeated call is only ever a TIMEOUT: MAVSDK's upload never resends its last item, so when
        # the radio loses the vehicle's one MISSION_ACK it gives up after 5 x 0.5 s although the vehicle
        # holds the mission (docs/reliability.md, "Third-party clients through the radio"); the call
        # again then succeeds
        assert all(": TIMEOUT;" in e for e in res["errors"]), res["errors"]
        # downloaded with the same client: identical to what it sent (MISSION_ITEM_INT end to end, so
        # x/y are the same integers) and to the mission (degE7 rounding of the planned coordinates)
        got = res["downloaded"]
        assert [{k: g[k] for k in ("seq", "frame", "command", "autocontinue", "x", "y")} for g in got] == \
               [{k: s_[k] for k in ("seq", "frame", "command", "autocontinue", "x", "y")} for s_ in sent]
        back = [RawMissionItem(seq=g["seq"], frame=g["frame"], command=g["command"], current=g["current"],
                               autocontinue=g["autocontinue"], param1=g["param1"], param2=g["param2"],
                               param3=g["param3"], param4=g["param4"],
                               x=g["x"] / 1e7 if g["frame"] in GLOBAL_COORDINATE_FRAMES else g["x"],
                               y=g["y"] / 1e7 if g["frame"] in GLOBAL_COORDINATE_FRAMES else g["y"], z=g["z"])
                for g in got]
        assert mission_differences(back, items) == []
        if fly:
            assert res["finished"], res
            # the flight, seen on the perfect observer link: every item reached in order, landed, disarmed
            follow_mission(v, items, positions, timeout_s=30.0)
            assert res["landed_state"] == 1 and res["armed_at_end"] is False, res   # MAVSDK's own view
    summary = fc_summary(v)
    api = assert_lossy_link_counted(summary)
    assert summary["waypoints_reached"] == (summary["waypoints_total"] if fly else 0) and summary["waypoints_total"] == len(items)
    print(f"\nMAVSDK through loss=0.1,latency_ms=50 at --speed {speed}: connect {res['connect_s']} s, health {res['health_s']} s, "
          f"upload {res['upload_s']} s, download {res['download_s']} s, flight {res.get('flight_s')} s, "
          f"landed+disarmed {res.get('landed_s')} s, tries {res['tries']}, errors {res['errors']}; client {client_s:.1f} s, test "
          f"{time.monotonic() - t_start:.1f} s; to client {api['to_gcs']['dropped_loss']}/{api['to_gcs']['offered']} "
          f"lost, from client {api['from_gcs']['dropped_loss']}/{api['from_gcs']['offered']} lost; waypoints reached "
          f"{summary['waypoints_reached']}/{summary['waypoints_total']}; tlog: {mission_traffic(v)}")


# ======================================================================================
def test_mavproxy_with_the_passphrase_commands_a_signed_vehicle_and_without_it_is_refused(tmp_path):
    # GIVEN a vehicle signed with key = SHA-256(passphrase) (foldquad-fc --signing-passphrase-file) and
    # the observer signing with the same key (a signed vehicle ignores an unsigned observer)
    phrase = "fold-quad_Sign1ng"
    pf = tmp_path / "signing.passphrase"
    pf.write_text(phrase + "\n")
    observer_key = SigningState.from_passphrase_file(pf, persist=False)
    arm_ack = "Got COMMAND_ACK: COMPONENT_ARM_DISARM"
    with running_vehicle(tmp_path, ["--signing-passphrase-file", str(pf)], observer_signing=observer_key) as v:
        armed = lambda: v.observer.telemetry.armed  # noqa: E731 - heartbeats on the observer's link
        # WHEN MAVProxy without a key, then with a wrong passphrase, sends `arm throttle` THEN nothing
        # happens: its packets are dropped (4 s: the arm's answer comes within ~0.1 s when accepted,
        # and MAVProxy's heartbeats, 1 Hz, are counted as rejected), it gets no COMMAND_ACK
        for name, cmds in (("nokey", "arm throttle"), ("wrongkey", "signing key not-the-passphrase; arm throttle")):
            out = run_mavproxy(v, tmp_path, cmds, until=armed, timeout_s=4.0, name=name, must=False)
            assert out.endswith("\nTIMEOUT") and not armed(), out[-2000:]
            assert arm_ack not in out, out[-2000:]
            # nor does it hear the vehicle: the API socket's telemetry peer moves only on an accepted
            # packet, so the vehicle keeps sending to its default remote (14540 + N), not to this
            # MAVProxy's udpout port (a `udpin:` MAVProxy on 14540 + N sees the telemetry, signed
            # packets parse without a key, and its commands are dropped the same way)
            assert "Detected vehicle" not in out, out[-2000:]
        # WHEN MAVProxy gives `signing key PASSPHRASE` (no `signing setup`: that would send SETUP_SIGNING)
        # THEN its arm is accepted and a second one's disarm too
        out = run_mavproxy(v, tmp_path, f"signing key {phrase}; arm throttle", until=armed, timeout_s=20.0, name="key")
        assert "Setup signing key" in out
        run_mavproxy(v, tmp_path, f"signing key {phrase}; disarm", until=lambda: not armed(), timeout_s=20.0,
                     name="key_disarm")
    # AND the vehicle's counters say so: per sender on the API link, in the order they first spoke
    g = fc_summary(v)["gcs_link"]
    api = [c for k, c in g["senders"].items() if k.startswith("api ")]
    assert len(api) == 4, g["senders"]
    nokey, wrongkey, key, key2 = api
    for c in (nokey, wrongkey):
        assert c["accepted"] == 0 and c["signature_rejected"] == c["datagrams"] >= 3, g["senders"]  # >= 3 heartbeats in 4 s
    for c in (key, key2):
        # every packet signed, the first ones included: --cmd (`signing key` first) runs before
        # MAVProxy's first heartbeat
        assert c["accepted"] == c["datagrams"] > 0 and c["signature_rejected"] == 0, g["senders"]
    sig = g["signing"]
    # by reason: the keyless MAVProxy's packets are the only unsigned ones, the wrong passphrase's
    # the only bad signatures (the observer signs with the key: all accepted); nothing replayed
    assert sig["unsigned"] == nokey["signature_rejected"] and sig["bad_signature"] == wrongkey["signature_rejected"], sig
    assert sig["replay"] == 0 and sig["accepted_signed"] == sum(c["accepted"] for c in g["senders"].values()), sig
    print(f"\nsigned vehicle: senders {json.dumps(g['senders'])}; signing {sig}")
