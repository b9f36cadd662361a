"""GcsLink over real loopback UDP, driven by a pymavlink client (the ground station side).

The vehicle side runs in this process: Simulator + FlightController + Commander, with
the link polled after every controller tick, exactly as foldquad-fc does. The client
listens on an ephemeral port that the link's config names as its default remote.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import signal
import subprocess
import sys
import time
from pathlib import Path


import numpy as np
import pytest
from foldquad_core.mavlink2 import mavutil

from foldquad_core.airframe import load_airframe
from firmware_model.mission.settings import load_mission_settings
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from firmware_model.mission.commander import Commander
from firmware_model.mission.commander_settings import load_commander_config
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.mavlink.gcs_link import (CAPABILITIES, GcsLink, UdpLinkConfig, load_gcs_link_config,
                                             statustext_chunks)
from firmware_model.parameters import build_registry

mav = mavutil.mavlink


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Harness:
    """Vehicle in process + a pymavlink client on the GCS link."""

    def __init__(self, mode: str = "switching", clock=time.monotonic, signing=None, **config_changes) -> None:
        af = load_airframe()
        tuning = ControllerTuning.load(model_mode=mode)
        self.sim = Simulator(af, SimulatorConfig(), np.random.default_rng(3), "X")
        self.ctrl = FlightController(af, tuning, 100, "X")
        settings = load_mission_settings()
        self.com = Commander(self.ctrl, settings.home, load_commander_config(), af.formation_names)
        #: the BATTERY_STATUS the vehicle's inputs carry (None: no measurement yet), as from the SITL
        self.battery = None
        base = load_gcs_link_config()
        # a port found free can be taken by another process before it is bound here: try
        # fresh ones (3 times) on "Address already in use"
        for attempt in range(3):
            gcs_port, api_port = _free_udp_port(), _free_udp_port()
            try:
                self.client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255,
                                                         source_component=190)
            except OSError:
                if attempt == 2:
                    raise
                continue
            self.api_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self.api_sock.bind(("127.0.0.1", api_port))
            except OSError:
                self.client.close()
                self.api_sock.close()
                if attempt == 2:
                    raise
                continue
            break
        cfg = dataclasses.replace(base, links=(
            UdpLinkConfig("gcs", 0, "127.0.0.1", gcs_port, False),
            UdpLinkConfig("api", 0, "127.0.0.1", api_port, False)), **config_changes)
        self.link = GcsLink(self.com, None, cfg, limits=settings.limits, protocol_config=settings.protocol,
                            clock=clock, signing=signing)
        self.link.registry = build_registry(self.ctrl, self.com, self.link)
        self.received: list = []

    def close(self) -> None:
        self.link.close()
        self.client.close()
        self.api_sock.close()

    def tick(self) -> None:
        sim, com, ctrl = self.sim, self.com, self.ctrl
        t = sim.time_s
        est, act = sim.estimate(), sim.actuator_status()
        com.observe(est, act, self.battery)
        com.before_tick(t)
        sim.apply(ctrl.step(est, act))
        com.after_tick(t)
        sim.advance(sim.config.steps_per_tick)
        self.link.poll()
        self._drain()

    def _drain(self) -> None:
        while True:
            m = self.client.recv_match(blocking=False)
            if m is None:
                return
            self.received.append((time.monotonic(), m))

    def run_until(self, pred, timeout_s: float = 5.0, realtime: bool = False):
        """Tick until pred(msg) is true for a received message; return it (or None)."""
        start = len(self.received)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            t0 = time.monotonic()
            self.tick()
            for _, m in self.received[start:]:
                if pred(m):
                    return m
            start = len(self.received)
            if realtime:
                time.sleep(max(0.0, 0.01 - (time.monotonic() - t0)))
        return None

    def seen_or_wait(self, pred, timeout_s: float = 2.0):
        """A message already received that matches, else run_until."""
        for _, m in self.received:
            if pred(m):
                return m
        return self.run_until(pred, timeout_s)

    def send(self, msg) -> None:
        self.client.mav.send(msg)

    def command(self, cmd: int, *p: float, confirmation: int = 0):
        params = list(p) + [0.0] * (7 - len(p))
        self.client.mav.command_long_send(1, 1, cmd, confirmation, *params)
        return self.run_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, 3.0)

    def statustexts(self) -> list[str]:
        return [m.text for _, m in self.received if m.get_type() == "STATUSTEXT"]


@pytest.fixture
def h():
    hh = Harness()
    # mavutil's udpin answers the address it last heard from: wait for the first heartbeat
    assert hh.run_until(lambda m: m.get_type() == "HEARTBEAT", 2.0) is not None
    hh.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    yield hh
    hh.close()


def _is_v2(m) -> bool:
    return m.get_msgbuf()[0] == 0xFD


def test_heartbeat_content_rate_and_both_links(h):
    # GIVEN a vehicle on the ground, disarmed, in AUTO.LOITER; WHEN 3.2 s of real time pass
    h.run_until(lambda m: False, timeout_s=3.2, realtime=True)
    hbs = [(t, m) for t, m in h.received if m.get_type() == "HEARTBEAT"]
    # THEN heartbeats at 1 Hz, PX4 quadrotor identity, custom mode AUTO.LOITER, not armed, STANDBY
    assert len(hbs) >= 3
    m = hbs[-1][1]
    assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
    assert _is_v2(m)
    assert m.type == mav.MAV_TYPE_QUADROTOR and m.autopilot == mav.MAV_AUTOPILOT_PX4
    assert m.custom_mode == (4 << 16) | (3 << 24)
    assert m.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert m.system_status == mav.MAV_STATE_STANDBY
    gaps = np.diff([t for t, _ in hbs])
    assert np.all(np.abs(gaps - 1.0) < 0.15), gaps   # 0.15 s: wall-clock scheduling on a shared 2-core VM
    # the API link (14540 role) gets the same stream
    h.api_sock.setblocking(False)
    data = h.api_sock.recv(65535)
    assert data[0] == 0xFD


def test_autopilot_version_sys_status_home(h):
    ack = h.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    av = h.seen_or_wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")
    for bit in (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert av.capabilities & bit
    assert av.capabilities == CAPABILITIES
    # on the ground, arms at X: the pre-arm check is healthy once the land detector agreed (1 s)
    h.run_until(lambda m: False, timeout_s=0.0)
    for _ in range(150):
        h.tick()
    ss = h.run_until(lambda m: m.get_type() == "SYS_STATUS", 2.5, realtime=True)
    assert ss.onboard_control_sensors_present & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert ss.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    # what MAVSDK's health flags read (docs/ground-station.md, "MAVSDK health"): gyro,
    # accel, magnetometer and GPS present and healthy; every present sensor enabled and
    # healthy (the magnetometer is the one MAVSDK's health_all_ok() waited for in vain
    # before the SITL simulated one)
    present, health = ss.onboard_control_sensors_present, ss.onboard_control_sensors_health
    for bit in (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO, mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                mav.MAV_SYS_STATUS_SENSOR_3D_MAG, mav.MAV_SYS_STATUS_SENSOR_GPS):
        assert present & bit and health & bit, bit
    assert ss.onboard_control_sensors_enabled == present and health == present
    ack = h.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    hp = h.seen_or_wait(lambda m: m.get_type() == "HOME_POSITION")
    assert hp.latitude == round(h.com.home.latitude_deg * 1e7)
    assert hp.altitude == round(h.com.home.altitude_amsl_m * 1000)


def test_command_acks_rejections_and_resend_dedupe(h):
    for _ in range(150):     # land detector settles (1 s of sim time)
        h.tick()
    # unknown command -> UNSUPPORTED
    assert h.command(12345).result == mav.MAV_RESULT_UNSUPPORTED
    # wrong state: no mission -> DENIED with a STATUSTEXT saying why
    assert h.command(mav.MAV_CMD_MISSION_START).result == mav.MAV_RESULT_DENIED
    h.run_until(lambda m: m.get_type() == "STATUSTEXT" and "no mission" in m.text, 1.0)
    assert any("no mission" in t for t in h.statustexts())
    # NaN / out of range -> DENIED
    assert h.command(31010, math.nan).result == mav.MAV_RESULT_DENIED
    assert h.command(31010, 7).result == mav.MAV_RESULT_DENIED
    assert h.command(31010, 1, -3.0).result == mav.MAV_RESULT_DENIED
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.5).result == mav.MAV_RESULT_DENIED
    # arm: accepted; a resend (confirmation 1) is answered again without executing twice
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    accepted = h.com.counters["commands_accepted"]
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1).result == mav.MAV_RESULT_ACCEPTED
    assert h.com.counters["commands_accepted"] == accepted
    assert h.link.counters["commands_deduplicated"] == 1
    # take off (NaN altitude = MIS_TAKEOFF_ALT 2 m), then the vehicle is flying
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)).result == mav.MAV_RESULT_ACCEPTED
    h.run_until(lambda m: m.get_type() == "STATUSTEXT" and "take-off complete" in m.text, 10.0)
    assert h.sim.truth().position_ned_m[2] == pytest.approx(-2.0, abs=0.1)   # 0.1 m: acceptance radius
    # arm in flight -> DENIED; disarm in flight -> DENIED
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_DENIED
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_DENIED
    # formation change: IN_PROGRESS, a second one meanwhile TEMPORARILY_REJECTED, then ACCEPTED
    assert h.command(31010, 1, 1.0).result == mav.MAV_RESULT_IN_PROGRESS
    assert h.command(31010, 2).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    final = h.run_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 31010
                        and m.result != mav.MAV_RESULT_IN_PROGRESS, 5.0, realtime=True)
    assert final.result == mav.MAV_RESULT_ACCEPTED and final.progress == 100
    progress = [m.progress for _, m in h.received if m.get_type() == "COMMAND_ACK" and m.command == 31010
                and m.result == mav.MAV_RESULT_IN_PROGRESS]
    # progress acks are paced on wall time (0.25 s): a 1 s transition flown in real time gives >= 3
    assert len(progress) >= 3 and progress == sorted(progress) and progress[-1] > 0, progress
    assert h.ctrl.attitude_mpc.formation == "H"
    # DO_SET_ACTUATOR needs the LPV model: DENIED in switching mode, with the reason
    assert h.command(mav.MAV_CMD_DO_SET_ACTUATOR, 0.0).result == mav.MAV_RESULT_DENIED
    # land: descends, detects the landing, disarms
    assert h.command(mav.MAV_CMD_NAV_LAND).result == mav.MAV_RESULT_ACCEPTED
    h.run_until(lambda m: m.get_type() == "STATUSTEXT" and "landed" in m.text, 15.0)
    assert not h.com.armed
    ess = h.run_until(lambda m: m.get_type() == "EXTENDED_SYS_STATE", 2.0, realtime=True)
    assert ess.landed_state == mav.MAV_LANDED_STATE_ON_GROUND


def test_message_interval_change_is_measured(h):
    ack = h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 50_000)  # 20 Hz
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    h.received.clear()
    h.run_until(lambda m: False, timeout_s=1.0, realtime=True)
    n20 = sum(1 for _, m in h.received if m.get_type() == "ATTITUDE")
    ack = h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 250_000)  # 4 Hz
    h.received.clear()
    h.run_until(lambda m: False, timeout_s=1.0, realtime=True)
    n4 = sum(1 for _, m in h.received if m.get_type() == "ATTITUDE")
    h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1)   # off
    h.received.clear()
    h.run_until(lambda m: False, timeout_s=0.5, realtime=True)
    n0 = sum(1 for _, m in h.received if m.get_type() == "ATTITUDE")
    # +-3 messages: a 1 s wall window on a loaded machine (tick pacing + scheduling jitter)
    assert abs(n20 - 20) <= 3 and abs(n4 - 4) <= 1 and n0 == 0, (n20, n4, n0)
    # above the cap (50 Hz): clamped, never a flood
    h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 100)   # asks 10 kHz
    h.received.clear()
    h.run_until(lambda m: False, timeout_s=0.5, realtime=False)
    n_cap = sum(1 for _, m in h.received if m.get_type() == "ATTITUDE")
    assert n_cap <= 0.5 * 50 + 2
    # a message that is no stream -> DENIED
    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == mav.MAV_RESULT_DENIED


def test_param_round_trip_and_rejection_echoes_old_value(h):
    h.client.mav.param_request_list_send(1, 1)
    h.run_until(lambda m: False, timeout_s=0.3)
    values = {m.param_id: m for _, m in h.received if m.get_type() == "PARAM_VALUE"}
    assert len(values) == len(h.link.registry)
    assert values["MPC_ATT_R_ROLL"].param_value == pytest.approx(80.0)
    h.client.mav.param_set_send(1, 1, b"MPC_ATT_R_ROLL", 100.0, mav.MAV_PARAM_TYPE_REAL32)
    echo = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_ATT_R_ROLL", 1.0)
    assert echo.param_value == pytest.approx(100.0)
    assert h.ctrl.tuning.attitude.input_weights[0] == 100.0
    h.client.mav.param_set_send(1, 1, b"MPC_ATT_R_ROLL", -5.0, mav.MAV_PARAM_TYPE_REAL32)
    echo = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_ATT_R_ROLL", 1.0)
    assert echo.param_value == pytest.approx(100.0)    # rejected: old value echoed
    h.client.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    rd = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T", 1.0)
    assert rd.param_value == pytest.approx(1.0)


def test_mission_upload_start_and_progress_over_the_link(h):
    for _ in range(150):
        h.tick()
    home = h.com.home
    items = [  # take off to 1 m, waypoint 1 m north, land
        (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0),
        (mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, math.nan, 10000, 0, -1.0),
        (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0.0),
    ]
    h.client.mav.mission_count_send(1, 1, len(items), 0)
    for _ in range(len(items)):
        req = h.run_until(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 2.0)
        assert req.get_type() == "MISSION_REQUEST_INT"
        f, c, p1, p2, p3, p4, x, y, z = items[req.seq]
        if c == mav.MAV_CMD_NAV_TAKEOFF:      # (the land item keeps lat/lon 0 = "land here")
            x, y = int(home.latitude_deg * 1e7), int(home.longitude_deg * 1e7)
        h.client.mav.mission_item_int_send(1, 1, req.seq, f, c, 0, 1, p1, p2, p3, p4, x, y, z, 0)
    ack = h.run_until(lambda m: m.get_type() == "MISSION_ACK", 2.0)
    assert ack.type == mav.MAV_MISSION_ACCEPTED
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    assert h.command(mav.MAV_CMD_MISSION_START).result == mav.MAV_RESULT_ACCEPTED
    h.run_until(lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 2, 20.0)
    reached = [m.seq for _, m in h.received if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2]
    assert not h.com.armed
    p = h.sim.truth().position_ned_m
    assert p[0] == pytest.approx(1.0, abs=0.1) and abs(p[2]) < 0.05   # landed at the waypoint


def test_statustext_chunks():
    assert statustext_chunks("short") == [b"short"]
    c = statustext_chunks("x" * 120)
    assert [len(x) for x in c] == [50, 50, 20]
    assert [len(x) for x in statustext_chunks("y" * 100)] == [50, 50, 0]


@pytest.mark.mavlink
@pytest.mark.slow
def test_foldquad_fc_without_scenario_flies_a_mission_from_pymavlink(tmp_path):
    """foldquad-sitl + foldquad-fc (no --scenario) as processes; a pymavlink script on the API port."""
    from foldquad.run.supervisor import find_free_instance
    instance = find_free_instance()               # leased: parallel tests (xdist workers) never share one
    bindir = Path(sys.executable).parent
    # 120 s of simulation at --speed 4 is a bound, not the flight: the SITL is stopped (SIGTERM) once
    # the checks are done. With 40 s, a loaded machine's slow start, upload and arming (wall time, while
    # the simulation ran at 4x) left too little for the ~25 s mission: only item 0 was reached
    # (2026-12-25 05:38, host steal ~30 % of a CPU)
    sitl = subprocess.Popen([str(bindir / "foldquad-sitl"), "--instance", str(instance), "--scenario", "hover",
                             "--speed", "4", "--duration-s", "120", "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    fc = subprocess.Popen([str(bindir / "foldquad-fc"), "--instance", str(instance), "--out", str(tmp_path)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}", source_system=245)
    try:
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None and hb.autopilot == mav.MAV_AUTOPILOT_PX4
        c.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        lat, lon = 473977420, 85455940          # home, configs/missions/settings.yaml
        items = [(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 22, 0, 0, lat, lon, 2.0),
                 (mav.MAV_FRAME_MISSION, 31010, 3, 0, 0, 0, 0.0),
                 (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 1, 0, lat + 90, lon, 2.0),   # ~1 m north
                 (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 21, 0, 0, 0, 0, 0.0)]
        c.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            m = c.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=5)
            assert m is not None
            if m.get_type() == "MISSION_ACK":
                assert m.type == mav.MAV_MISSION_ACCEPTED
                break
            f, cmd, p1, p2, x, y, z = items[m.seq]
            c.mav.mission_item_int_send(1, 1, m.seq, f, cmd, 0, 1, p1, p2, 0, math.nan, x, y, z, 0)
        for _ in range(20):                     # the land detector needs 1 s of sim time after start
            c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            a = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
            if a is not None and a.result == mav.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.3)
        assert a.result == mav.MAV_RESULT_ACCEPTED
        c.mav.command_long_send(1, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)
        reached, t_end = [], time.monotonic() + 30
        while time.monotonic() < t_end and reached[-1:] != [3]:
            m = c.recv_match(type="MISSION_ITEM_REACHED", blocking=True, timeout=5)
            if m is not None:
                reached.append(m.seq)
        assert reached == [0, 1, 2, 3]
        lp = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        assert lp.x == pytest.approx(1.0, abs=0.15) and abs(lp.z) < 0.05   # landed 1 m north of home
        act = c.recv_match(type="ACTUATOR_OUTPUT_STATUS", blocking=True, timeout=5)
        assert act.actuator[4:8] == pytest.approx([0, math.pi / 2, math.pi / 2, 0], abs=0.02)   # arms in T
    finally:
        c.close()
        if sitl.poll() is None:
            sitl.send_signal(signal.SIGTERM)   # its goodbye ends the controller too (exit 0)
        for p in (fc, sitl):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert fc.returncode == 0, fc.stderr.read().decode()[-2000:]
