"""foldquad-gcs against a fake PX4-style vehicle on real UDP sockets.

The fake vehicle (:class:`FakeVehicle`, a pymavlink responder in a thread) runs the
vehicle's own mission protocol (:class:`~firmware_model.mavlink.mission_protocol.MissionProtocol`)
and a small command/parameter handler that behaves as the MAVLink services say (ACK
names, IN_PROGRESS progress, PARAM_VALUE echoes, a mission "flight" that jumps from
item to item). The tool is driven through ``foldquad.gcs.main`` in-process, so the
tests check the printed words, the exit codes, and what arrived at the vehicle.
"""

from __future__ import annotations

import math
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from foldquad_core.mavlink2 import mavutil
from foldquad_core.mavlink2 import mavlink2 as m2

from foldquad import gcs  # noqa: E402
from foldquad.gcs.mission_files import MISSIONS_DIR, read_mission_file  # noqa: E402
from firmware_model.mission.settings import load_mission_settings  # noqa: E402
from foldquad_core.geo import global_to_ne  # noqa: E402
from firmware_model.mavlink.mission_protocol import MissionProtocol  # noqa: E402
from firmware_model.mission.items import MavCmd  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SETTINGS = load_mission_settings()
HOME = SETTINGS.home
FORMATION_ANGLES_DEG = {0: (45, 45, 45, 45), 1: (0, 0, 0, 0), 2: (45, 0, 0, 45), 3: (0, 90, 90, 0)}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class FakeParams:
    values: dict[str, tuple[float, int]] = field(default_factory=lambda: {
        "MPC_XY_P": (1.5, m2.MAV_PARAM_TYPE_REAL32),
        "FQ_FORM_DEF_T": (0.5, m2.MAV_PARAM_TYPE_REAL32),
        "COM_DL_LOSS_T": (10, m2.MAV_PARAM_TYPE_INT32),
    })


class FakeVehicle:
    """A PX4-like vehicle on ``udpout:127.0.0.1:port`` (system 1, component 1).

    Options: ``drop_commands`` (ignore the first N COMMAND_LONGs, to exercise resends),
    ``silent_commands`` (never ACK), ``formation_fails`` (answer FAILED after progress),
    ``prearm_ok`` (arming without force allowed), ``prearm_after_s`` (pre-arm checks pass only this
    long, wall clock, after the start, as SYS_STATUS's PREARM_CHECK then says), ``silent_after_count`` (stop the
    mission protocol after MISSION_COUNT), ``ack_before_count`` (answer MISSION_REQUEST_LIST
    with this MISSION_ACK type first; only ACCEPTED is followed by the COUNT).
    """

    def __init__(self, port: int, **options) -> None:
        self.port = port
        self.opt = {"drop_commands": 0, "silent_commands": False, "formation_fails": False,
                    "prearm_ok": True, "prearm_after_s": None, "silent_after_count": False, "ack_before_count": None, "step_s": 0.05,
                    **options}
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                               dialect="common")
        self.mav = self.conn.mav
        self.proto = MissionProtocol(self.mav, home=HOME, limits=SETTINGS.limits, config=SETTINGS.protocol,
                                     on_mission_accepted=self._accepted)
        self.commands: list[tuple[int, int, list[float]]] = []  # (command, confirmation, params)
        self.params = FakeParams()
        self.armed = False
        self.custom_mode = gcs.px4_custom_mode(*gcs.PX4_MODE_AUTO_LOITER)
        self.arm_deg = list(FORMATION_ANGLES_DEG[0])
        self.position = [0.0, 0.0, 0.0]
        self.landed = True
        self.flight_seq: int | None = None
        self.mission_state = 1
        self.reached: list[int] = []
        self.mission_versions = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._t_start = time.monotonic()

    # -- lifecycle
    def __enter__(self) -> "FakeVehicle":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.conn.close()

    def _accepted(self, mission) -> None:
        self.mission_versions += 1
        self.mission_state = 2 if mission.count else 1

    # -- sending
    def send(self, msg) -> None:
        try:
            self.mav.send(msg)
        except OSError:
            pass  # the ground station's port is not bound yet (or already closed)

    def statustext(self, text: str, severity: int = m2.MAV_SEVERITY_INFO) -> None:
        self.send(self.mav.statustext_encode(severity, text.encode()))

    def ack(self, msg, result: int, progress: int = 0) -> None:
        self.send(self.mav.command_ack_encode(msg.command, result, progress, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent()))

    def telemetry(self) -> None:
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.send(self.mav.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, base, self.custom_mode,
                                            m2.MAV_STATE_ACTIVE if self.armed else m2.MAV_STATE_STANDBY))
        self.send(self.mav.local_position_ned_encode(0, *self.position, 0.0, 0.0, 0.0))
        thrust = 2.45 if self.armed else 0.0
        self.send(self.mav.actuator_output_status_encode(
            0, 0xFF, [thrust] * 4 + [math.radians(a) for a in self.arm_deg] + [0.0] * 24))
        self.send(self.proto.mission_current_message(self.mission_state))
        self.send(self.mav.extended_sys_state_encode(0, 1 if self.landed else 2))
        if self.opt["prearm_after_s"] is not None:
            bit = m2.MAV_SYS_STATUS_PREARM_CHECK
            self.send(self.mav.sys_status_encode(bit, bit, bit if self._armable() else 0, 0, 0, -1, -1,
                                                 0, 0, 0, 0, 0, 0))

    def _armable(self) -> bool:
        after = self.opt["prearm_after_s"]
        return self.opt["prearm_ok"] and (after is None or time.monotonic() - self._t_start >= after)

    # -- main loop
    def _run(self) -> None:
        next_tel = 0.0
        next_step = 0.0
        pending: list[tuple[float, object]] = []  # (time, callable) for delayed answers
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_tel:
                self.telemetry()
                next_tel = now + 0.1
            if now >= next_step:
                self._fly_step()
                next_step = now + self.opt["step_s"]
            for due in [p for p in pending if p[0] <= now]:
                pending.remove(due)
                due[1]()
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            if msg is None or msg.get_type() == "BAD_DATA":
                for out in self.proto.poll(time.monotonic()):
                    self.send(out)
                continue
            t = msg.get_type()
            if t.startswith("MISSION"):
                if self.opt["silent_after_count"] and t == "MISSION_COUNT":
                    continue
                if t == "MISSION_REQUEST_LIST" and self.opt["ack_before_count"] is not None:
                    # an ACK ahead of the COUNT: ACCEPTED is an upload's ACK repeated late, an
                    # error one refuses the download
                    self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          self.opt["ack_before_count"], 0))
                    if self.opt["ack_before_count"] != m2.MAV_MISSION_ACCEPTED:
                        continue
                for out in self.proto.handle_message(msg, time.monotonic()):
                    self.send(out)
            elif t == "COMMAND_LONG":
                self._command(msg, pending)
            elif t.startswith("PARAM_"):
                self._param(msg)
            for out in self.proto.poll(time.monotonic()):
                self.send(out)

    def _fly_step(self) -> None:
        """Jump to the next item while armed in AUTO.MISSION (a stand-in for real flight)."""
        if not (self.armed and self.custom_mode == gcs.px4_custom_mode(*gcs.PX4_MODE_AUTO_MISSION)):
            return
        items = self.proto.mission.raw_items
        if not items:
            return
        seq = 0 if self.flight_seq is None else self.flight_seq + 1
        if seq >= len(items):
            return
        self.flight_seq = seq
        self.proto.set_current(seq, notify=False)
        it = items[seq]
        self.mission_state = 3
        self.landed = False
        if it.frame in (0, 3, 5, 6) and it.command in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME):
            n, e = global_to_ne(it.x, it.y, HOME)
            self.position = [n, e, -it.z]
        elif it.command == MavCmd.NAV_TAKEOFF:
            self.position = [self.position[0], self.position[1], -it.z]
        elif it.command == MavCmd.USER_1:
            self.arm_deg = list(FORMATION_ANGLES_DEG[int(it.param1)])
        self.reached.append(seq)
        self.send(self.proto.mission_item_reached_message(seq))
        if seq == len(items) - 1:
            self.mission_state = 5
            if it.command == MavCmd.NAV_LAND:
                self.position[2] = 0.0
                self.landed = True
                self.armed = False
            else:
                self.custom_mode = gcs.px4_custom_mode(*gcs.PX4_MODE_AUTO_LOITER)
        self.send(self.proto.mission_current_message(self.mission_state))

    def _command(self, msg, pending) -> None:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self.commands.append((int(msg.command), int(msg.confirmation), params))
        if self.opt["silent_commands"]:
            return
        if self.opt["drop_commands"] > 0:
            self.opt["drop_commands"] -= 1
            return
        c = int(msg.command)
        if c == m2.MAV_CMD_COMPONENT_ARM_DISARM:
            if params[0] == 1.0:
                if not self._armable() and params[1] != 21196.0:
                    self.statustext("Arming denied: pre-arm check failed (estimate not valid)",
                                    m2.MAV_SEVERITY_CRITICAL)
                    return self.ack(msg, m2.MAV_RESULT_DENIED)
                self.armed = True
            else:
                self.armed = False
            return self.ack(msg, m2.MAV_RESULT_ACCEPTED)
        if c == m2.MAV_CMD_DO_SET_MODE:
            mode = gcs.px4_custom_mode(int(params[1]), int(params[2]))
            if mode == gcs.px4_custom_mode(*gcs.PX4_MODE_AUTO_MISSION) and self.proto.mission.count == 0:
                self.statustext("Mission start denied: no mission", m2.MAV_SEVERITY_WARNING)
                return self.ack(msg, m2.MAV_RESULT_DENIED)
            self.custom_mode = mode
            return self.ack(msg, m2.MAV_RESULT_ACCEPTED)
        if c == gcs.MAV_CMD_FORMATION:
            idx = params[0]
            if not (idx == math.floor(idx) and 0 <= idx < 4):
                self.statustext(f"Formation change denied: no formation {idx:g}")
                return self.ack(msg, m2.MAV_RESULT_DENIED)
            self.ack(msg, m2.MAV_RESULT_IN_PROGRESS, 0)
            now = time.monotonic()
            pending.append((now + 0.1, lambda: self.ack(msg, m2.MAV_RESULT_IN_PROGRESS, 50)))
            if self.opt["formation_fails"]:
                pending.append((now + 0.2, lambda: self.ack(msg, m2.MAV_RESULT_FAILED)))
            else:
                def done():
                    self.arm_deg = list(FORMATION_ANGLES_DEG[int(idx)])
                    self.ack(msg, m2.MAV_RESULT_ACCEPTED, 100)
                pending.append((now + 0.2, done))
            return
        if c == m2.MAV_CMD_DO_SET_ACTUATOR:
            if any(not (-1.0 <= v <= 1.0) for v in params[:4]):
                return self.ack(msg, m2.MAV_RESULT_DENIED)
            self.arm_deg = [(v + 1.0) * 45.0 for v in params[:4]]
            return self.ack(msg, m2.MAV_RESULT_ACCEPTED)
        if c == m2.MAV_CMD_REQUEST_MESSAGE:
            mid = int(params[0])
            if mid == 242:
                self.ack(msg, m2.MAV_RESULT_ACCEPTED)
                return self.send(self.mav.home_position_encode(
                    int(HOME.latitude_deg * 1e7), int(HOME.longitude_deg * 1e7), int(HOME.altitude_amsl_m * 1000),
                    0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
            if mid == 148:
                self.ack(msg, m2.MAV_RESULT_ACCEPTED)
                caps = (m2.MAV_PROTOCOL_CAPABILITY_MISSION_INT | m2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | m2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | m2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
                return self.send(self.mav.autopilot_version_encode(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                                   0, 0, 0))
            return self.ack(msg, m2.MAV_RESULT_UNSUPPORTED)
        if c in (m2.MAV_CMD_NAV_TAKEOFF, m2.MAV_CMD_NAV_LAND, m2.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            return self.ack(msg, m2.MAV_RESULT_ACCEPTED)
        self.ack(msg, m2.MAV_RESULT_UNSUPPORTED)

    def _param_msg(self, name: str):
        names = sorted(self.params.values)
        value, ptype = self.params.values[name]
        if ptype == m2.MAV_PARAM_TYPE_INT32:  # bytewise, as PX4
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return self.mav.param_value_encode(name.encode(), value, ptype, len(names), names.index(name))

    def _param(self, msg) -> None:
        t = msg.get_type()
        names = sorted(self.params.values)
        if t == "PARAM_REQUEST_LIST":
            for n in names:
                self.send(self._param_msg(n))
        elif t == "PARAM_REQUEST_READ":
            name = str(msg.param_id) if msg.param_index < 0 else (
                names[msg.param_index] if msg.param_index < len(names) else None)
            if name in self.params.values:
                self.send(self._param_msg(name))
        elif t == "PARAM_SET":
            name = str(msg.param_id)
            if name not in self.params.values:
                return
            old, ptype = self.params.values[name]
            v = msg.param_value
            if ptype == m2.MAV_PARAM_TYPE_INT32:
                v = struct.unpack("<i", struct.pack("<f", v))[0]
            if v >= 0:  # the fake's rule: negative values are invalid (echo the old one)
                self.params.values[name] = (v, ptype)
            else:
                self.statustext(f"{name}: {v:g} rejected, must be >= 0", m2.MAV_SEVERITY_WARNING)
            self.send(self._param_msg(name))


@pytest.fixture
def port() -> int:
    return free_udp_port()


def run_gcs(port: int, *argv: str, timeout: float = 3.0) -> int:
    return gcs.main(["--url", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", str(timeout), *argv])


def items_key(items):
    # float32/degE7 round trip: compare what the wire carries (NaN compared as a token)
    def k(v):
        return "nan" if math.isnan(v) else round(v, 6)
    return [(i.seq, i.frame, i.command, i.autocontinue, k(i.param1), k(i.param2), k(i.param3), k(i.param4),
             k(i.x), k(i.y), k(i.z)) for i in items]


# ======================================================================================
# Pure helpers
# ======================================================================================
def test_px4_modes_match_px4_numbers():
    # GIVEN PX4's custom_mode words (px4_custom_mode.h: main << 16 | sub << 24)
    assert gcs.px4_custom_mode(4, 4) == 0x04040000
    assert gcs.px4_custom_mode(3) == 0x00030000
    assert gcs.px4_mode_name(0x04040000) == "AUTO.MISSION"
    assert gcs.px4_mode_name(0x03040000) == "AUTO.LOITER"
    assert gcs.px4_mode_name(0x00060000) == "OFFBOARD"
    assert gcs.px4_mode_name(0x00630000).startswith("MODE 0x")


def test_result_names():
    assert gcs.mav_result_name(5) == "MAV_RESULT_IN_PROGRESS"
    assert gcs.mav_result_name(2) == "MAV_RESULT_DENIED"
    assert gcs.mission_result_name(6) == "MAV_MISSION_INVALID_PARAM1"
    assert gcs.mission_result_name(13) == "MAV_MISSION_INVALID_SEQUENCE"
    assert gcs.mission_result_name(99) == "MAV_MISSION_RESULT_99"


@pytest.mark.parametrize("deg,norm", [(0.0, -1.0), (45.0, 0.0), (90.0, 1.0), (22.5, -0.5)])
def test_arm_angle_mapping(deg, norm):
    assert gcs.arm_angle_to_normalised(deg) == pytest.approx(norm, abs=1e-15)  # exact arithmetic
    assert gcs.normalised_to_arm_angle(norm) == pytest.approx(deg, abs=1e-12)


@pytest.mark.parametrize("bad", [-0.1, 90.5, math.nan, math.inf])
def test_arm_angle_out_of_range_rejected(bad):
    with pytest.raises(ValueError, match="outside 0 .. 90"):
        gcs.arm_angle_to_normalised(bad)


def test_formation_index_and_detection():
    names = ("X", "H", "Y", "T")
    assert [gcs.formation_index(n, names) for n in ("X", "h", "Y", "T", "2")] == [0, 1, 2, 3, 2]
    with pytest.raises(ValueError, match="unknown formation 'Q'"):
        gcs.formation_index("Q", names)
    with pytest.raises(ValueError):
        gcs.formation_index("4", names)
    forms = {n: tuple(math.radians(a) for a in FORMATION_ANGLES_DEG[i]) for i, n in enumerate(names)}
    # 1 deg off on every arm is still T (tolerance 2 deg); 10 deg off is "between formations"
    assert gcs.formation_from_angles([math.radians(a) for a in (1, 89, 89, 1)], forms) == "T"
    assert gcs.formation_from_angles([math.radians(a) for a in (10, 80, 80, 10)], forms) is None


def test_param_encoding_bytewise_and_cast():
    # bytewise: the int32's bytes reinterpreted as float32 (PX4); C-cast: the value itself
    raw = gcs.encode_param_value(10, m2.MAV_PARAM_TYPE_INT32, bytewise=True)
    assert struct.pack("<f", raw) == struct.pack("<i", 10)
    assert gcs.decode_param_value(raw, m2.MAV_PARAM_TYPE_INT32, bytewise=True) == 10
    assert gcs.encode_param_value(10, m2.MAV_PARAM_TYPE_INT32, bytewise=False) == 10.0
    assert gcs.decode_param_value(10.0, m2.MAV_PARAM_TYPE_INT32, bytewise=False) == 10
    assert gcs.decode_param_value(0.25, m2.MAV_PARAM_TYPE_REAL32, bytewise=True) == 0.25


# ======================================================================================
# Missions
# ======================================================================================
@pytest.mark.parametrize("name", ["square_4m.txt", "square_4m.plan", "hover_formations.plan"])
def test_upload_then_download_round_trip(port, tmp_path, capsys, name):
    src = MISSIONS_DIR / name
    expected = read_mission_file(src).items
    with FakeVehicle(port) as v:
        assert run_gcs(port, "upload", str(src)) == gcs.EXIT_OK
        out = capsys.readouterr().out
        assert f"{len(expected)} items: MAV_MISSION_ACCEPTED" in out
        # THEN the vehicle's mission protocol stored exactly the file's items
        assert items_key(v.proto.mission.raw_items) == items_key(expected)
        for suffix in (".plan", ".txt"):
            dst = tmp_path / f"down{suffix}"
            assert run_gcs(port, "download", str(dst)) == gcs.EXIT_OK
            assert items_key(read_mission_file(dst).items) == items_key(expected)
        plan = read_mission_file(tmp_path / "down.plan")
        # the planned home comes from the vehicle's HOME_POSITION (mm / degE7 resolution)
        assert plan.planned_home.altitude_amsl_m == pytest.approx(HOME.altitude_amsl_m, abs=1e-3)
        assert plan.planned_home.latitude_deg == pytest.approx(HOME.latitude_deg, abs=1e-7)


def test_rejected_upload_names_the_result_and_keeps_the_old_mission(port, tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    good = read_mission_file(MISSIONS_DIR / "square_4m.txt").items
    text = (MISSIONS_DIR / "square_4m.txt").read_text().splitlines()
    # item 2 is the formation change to X: make its formation index 9 (no such formation)
    fields = text[3].split("\t")
    assert fields[3] == "31010"
    fields[4] = "9"
    text[3] = "\t".join(fields)
    bad.write_text("\n".join(text) + "\n")
    with FakeVehicle(port) as v:
        assert run_gcs(port, "upload", str(MISSIONS_DIR / "square_4m.txt")) == gcs.EXIT_OK
        capsys.readouterr()
        assert run_gcs(port, "upload", str(bad)) == gcs.EXIT_REJECTED
        assert "MAV_MISSION_INVALID_PARAM1" in capsys.readouterr().out
        assert items_key(v.proto.mission.raw_items) == items_key(good)


def test_clear(port, capsys):
    with FakeVehicle(port) as v:
        assert run_gcs(port, "upload", str(MISSIONS_DIR / "hover_formations.txt")) == gcs.EXIT_OK
        assert v.proto.mission.count == 11
        assert run_gcs(port, "clear") == gcs.EXIT_OK
        assert "clear: MAV_MISSION_ACCEPTED" in capsys.readouterr().out
        assert v.proto.mission.count == 0


def test_bad_mission_file_is_a_usage_error(port, tmp_path, capsys):
    f = tmp_path / "broken.txt"
    f.write_text("QGC WPL 110\n0\t1\t3\n")
    with FakeVehicle(port):
        assert run_gcs(port, "upload", str(f)) == gcs.EXIT_USAGE
    err = capsys.readouterr().err
    assert "broken.txt" in err and "line 2" in err


def test_download_is_not_ended_by_a_late_upload_ack(port):
    # GIVEN a vehicle that repeats its upload's MISSION_ACK ACCEPTED just before the COUNT (it
    # does when the last item was repeated) THEN the download still gets every item; an error
    # ACK to the REQUEST_LIST refuses it (EXIT_REJECTED, with the result's name)
    items = read_mission_file(MISSIONS_DIR / "square_4m.txt").items
    with FakeVehicle(port, ack_before_count=m2.MAV_MISSION_ACCEPTED) as v, \
            gcs.VehicleLink(f"udpin:127.0.0.1:{port}", log=lambda s: None) as link:
        link.wait_heartbeat(3.0)
        assert link.upload_mission(items) == m2.MAV_MISSION_ACCEPTED
        assert items_key(link.download_mission()) == items_key(items)
        v.opt["ack_before_count"] = m2.MAV_MISSION_ERROR
        with pytest.raises(gcs.GcsError, match="MAV_MISSION_ERROR") as exc:
            link.download_mission()
        assert exc.value.exit_code == gcs.EXIT_REJECTED


def test_upload_to_a_silent_vehicle_gives_up_and_cancels(port):
    # GIVEN a vehicle that ignores MISSION_COUNT; short timings so the test is fast
    timing = gcs.LinkTiming(mission_timeout_s=0.1, mission_retries=2)
    items = read_mission_file(MISSIONS_DIR / "square_4m.txt").items
    with FakeVehicle(port, silent_after_count=True) as v, \
            gcs.VehicleLink(f"udpin:127.0.0.1:{port}", timing=timing, log=lambda s: None) as link:
        link.wait_heartbeat(3.0)
        t0 = time.monotonic()
        with pytest.raises(gcs.GcsError) as exc:
            link.upload_mission(items)
        elapsed = time.monotonic() - t0
        assert exc.value.exit_code == gcs.EXIT_NO_ANSWER
        # 3 waits of 0.1 s (first + 2 retries); upper bound generous for a loaded 2-core machine
        assert 0.3 <= elapsed < 1.5
        assert v.proto.mission.count == 0


def test_fly_mission_to_the_end(port, capsys):
    # GIVEN the square mission; WHEN flown through `fly`; THEN every item is reached in order
    # and the tool ends when the vehicle has landed
    src = MISSIONS_DIR / "square_4m.txt"
    n = len(read_mission_file(src).items)
    with FakeVehicle(port) as v:
        assert run_gcs(port, "fly", str(src), "--timeout", "20") == gcs.EXIT_OK
        out = capsys.readouterr().out
        assert v.reached == list(range(n))
        assert f"mission complete: {n} items reached, landed" in out
        assert "arm: MAV_RESULT_ACCEPTED" in out and "mode AUTO.MISSION: MAV_RESULT_ACCEPTED" in out
        assert not v.armed


def test_fly_waits_for_the_pre_arm_checks_then_arms(port, capsys):
    # GIVEN a vehicle whose pre-arm checks pass 1.5 s after it starts (as a GPS-aided EKF sets its origin);
    # WHEN flown through `fly` at once; THEN the tool waits for SYS_STATUS's PREARM_CHECK before it
    # asks (well within ARMABLE_TIMEOUT_S = 10 s), its one arm is accepted, and the mission is flown
    src = MISSIONS_DIR / "square_4m.txt"
    n = len(read_mission_file(src).items)
    with FakeVehicle(port, prearm_after_s=1.5) as v:
        t0 = time.monotonic()
        assert run_gcs(port, "fly", str(src), "--timeout", "20") == gcs.EXIT_OK
        out = capsys.readouterr().out
        assert "arm: the pre-arm checks passed after" in out and "DENIED" not in out
        assert "arm: MAV_RESULT_ACCEPTED" in out and v.reached == list(range(n))
        arms = [c for c in v.commands if c[0] == m2.MAV_CMD_COMPONENT_ARM_DISARM and c[2][0] == 1.0]
        assert len(arms) == 1 and time.monotonic() - t0 >= 1.5


def test_fly_stopped_while_waiting_for_the_pre_arm_checks_ends_at_once_without_arming(port):
    # GIVEN a vehicle whose pre-arm checks never pass; WHEN `fly_mission`'s stop turns true while
    # it waits for them (foldquad run: a process died) THEN it ends within half a second of the stop
    # (the wait polls every 0.05 s), says why, and sends no ARM_DISARM (which would wait seconds
    # for the ACK of a vehicle that is gone: `foldquad run` then took 4.2 s to exit, not < 2 s)
    items = read_mission_file(MISSIONS_DIR / "square_4m.txt").items
    stop_at = [math.inf]
    with FakeVehicle(port, prearm_after_s=1000.0) as v, \
            gcs.VehicleLink(f"udpin:127.0.0.1:{port}", log=lambda s: None) as link:
        link.wait_heartbeat(3.0)
        stop_at[0] = time.monotonic() + 0.5
        with pytest.raises(gcs.GcsError, match="stopped before arming") as exc:
            gcs.fly_mission(link, items, timeout_s=20.0, log=lambda s: None,
                            stop=lambda: time.monotonic() >= stop_at[0])
        assert time.monotonic() - stop_at[0] < 0.5
        assert exc.value.exit_code == gcs.EXIT_NO_ANSWER
        assert not [c for c in v.commands if c[0] == m2.MAV_CMD_COMPONENT_ARM_DISARM]


def test_start_without_mission_is_denied_with_the_reason(port, capsys):
    with FakeVehicle(port):
        assert run_gcs(port, "start") == gcs.EXIT_REJECTED
    out = capsys.readouterr().out
    assert "start mission (AUTO.MISSION): MAV_RESULT_DENIED" in out
    assert "no mission" in out  # the vehicle's STATUSTEXT is shown


# ======================================================================================
# Commands
# ======================================================================================
def test_formation_follows_progress_to_accepted(port, capsys):
    with FakeVehicle(port) as v:
        assert run_gcs(port, "formation", "T", "--time-limit", "2") == gcs.EXIT_OK
        out = capsys.readouterr().out.splitlines()
        assert out == ["formation T: MAV_RESULT_IN_PROGRESS 0 %", "formation T: MAV_RESULT_IN_PROGRESS 50 %",
                       "formation T: MAV_RESULT_ACCEPTED"]
        cmd = [c for c in v.commands if c[0] == 31010]
        assert len(cmd) == 1 and cmd[0][2][:2] == [3.0, 2.0]  # param1 index of T, param2 time limit


def test_formation_failure_is_reported(port, capsys):
    with FakeVehicle(port, formation_fails=True):
        assert run_gcs(port, "formation", "H") == gcs.EXIT_REJECTED
    assert capsys.readouterr().out.splitlines()[-1] == "formation H: MAV_RESULT_FAILED"


def test_unknown_formation_is_a_usage_error(port, capsys):
    with FakeVehicle(port) as v:
        assert run_gcs(port, "formation", "Q") == gcs.EXIT_USAGE
        assert not v.commands
    assert "unknown formation 'Q'" in capsys.readouterr().err


def test_arms_sends_normalised_angles(port, capsys):
    with FakeVehicle(port) as v:
        assert run_gcs(port, "arms", "0", "90", "90", "0") == gcs.EXIT_OK
        (cmd, _, p), = [c for c in v.commands if c[0] == 187]
        assert p[:4] == [-1.0, 1.0, 1.0, -1.0]
        assert math.isnan(p[4]) and math.isnan(p[5]) and p[6] == 0.0
        assert "arms 0/90/90/0 deg: MAV_RESULT_ACCEPTED" in capsys.readouterr().out
        assert run_gcs(port, "arms", "0", "90", "91", "0") == gcs.EXIT_USAGE


def test_arm_denied_then_forced(port, capsys):
    with FakeVehicle(port, prearm_ok=False) as v:
        assert run_gcs(port, "arm") == gcs.EXIT_REJECTED
        out = capsys.readouterr().out
        assert "arm: MAV_RESULT_DENIED" in out and "pre-arm check failed" in out
        assert run_gcs(port, "arm", "--force") == gcs.EXIT_OK
        assert "arm (forced): MAV_RESULT_ACCEPTED" in capsys.readouterr().out
        assert v.armed and v.commands[-1][2][1] == 21196.0
        assert run_gcs(port, "disarm") == gcs.EXIT_OK
        assert not v.armed


def test_lost_command_is_resent_with_higher_confirmation(port, capsys):
    with FakeVehicle(port, drop_commands=1) as v:
        assert run_gcs(port, "rtl") == gcs.EXIT_OK
        assert "return to launch: MAV_RESULT_ACCEPTED after 2 attempts" in capsys.readouterr().out
        assert [(c, conf) for c, conf, _ in v.commands] == [(20, 0), (20, 1)]


def test_unanswered_command_times_out(port):
    timing = gcs.LinkTiming(command_timeout_s=0.1, command_retries=2)
    with FakeVehicle(port, silent_commands=True) as v, \
            gcs.VehicleLink(f"udpin:127.0.0.1:{port}", timing=timing, log=lambda s: None) as link:
        link.wait_heartbeat(3.0)
        with pytest.raises(gcs.GcsError, match="no COMMAND_ACK after 3 attempts") as exc:
            link.command(m2.MAV_CMD_NAV_LAND)
        assert exc.value.exit_code == gcs.EXIT_NO_ANSWER
        assert [conf for _, conf, _ in v.commands] == [0, 1, 2]


def test_takeoff_sends_amsl_altitude_from_home(port, capsys):
    with FakeVehicle(port) as v:
        assert run_gcs(port, "takeoff", "--alt", "3") == gcs.EXIT_OK
        (p,) = [c[2] for c in v.commands if c[0] == m2.MAV_CMD_NAV_TAKEOFF]
        # param7 AMSL = home altitude (HOME_POSITION, mm) + 3 m; lat/lon NaN = here
        assert p[6] == pytest.approx(HOME.altitude_amsl_m + 3.0, abs=1e-3)
        assert math.isnan(p[4]) and math.isnan(p[5])
    assert "MAV_RESULT_ACCEPTED" in capsys.readouterr().out


def test_hold_and_land(port, capsys):
    with FakeVehicle(port) as v:
        v.custom_mode = gcs.px4_custom_mode(*gcs.PX4_MODE_POSCTL)
        assert run_gcs(port, "hold") == gcs.EXIT_OK
        out = capsys.readouterr().out
        assert "hold (AUTO.LOITER): MAV_RESULT_ACCEPTED" in out and "mode now AUTO.LOITER" in out
        assert run_gcs(port, "land") == gcs.EXIT_OK
        assert v.commands[-1][0] == m2.MAV_CMD_NAV_LAND


# ======================================================================================
# Parameters, monitor, link errors
# ======================================================================================
def test_param_get_set_list(port, capsys):
    with FakeVehicle(port) as v:
        assert run_gcs(port, "param", "get", "MPC_XY_P") == gcs.EXIT_OK
        assert capsys.readouterr().out.strip() == "MPC_XY_P = 1.5 (REAL32)"
        assert run_gcs(port, "param", "set", "COM_DL_LOSS_T", "7") == gcs.EXIT_OK
        assert capsys.readouterr().out.strip() == "COM_DL_LOSS_T = 7 (INT32) (was 10)"
        assert v.params.values["COM_DL_LOSS_T"][0] == 7  # bytewise int32 decoded by the vehicle
        assert run_gcs(port, "param", "set", "MPC_XY_P", "-1") == gcs.EXIT_REJECTED
        assert "refused -1.0 and kept 1.5" in capsys.readouterr().err
        assert v.params.values["MPC_XY_P"][0] == 1.5
        assert run_gcs(port, "param", "set", "COM_DL_LOSS_T", "2.5") == gcs.EXIT_USAGE
        capsys.readouterr()
        assert run_gcs(port, "param", "list") == gcs.EXIT_OK
        lines = capsys.readouterr().out.splitlines()
        assert lines == ["COM_DL_LOSS_T = 7 (INT32)", "FQ_FORM_DEF_T = 0.5 (REAL32)", "MPC_XY_P = 1.5 (REAL32)"]


def test_param_get_unknown(port, capsys):
    with FakeVehicle(port):
        t0 = time.monotonic()
        assert run_gcs(port, "param", "get", "NO_SUCH") == gcs.EXIT_REJECTED
        assert time.monotonic() - t0 < 8.0  # 4 requests x 1 s, plus margin for a loaded machine
    assert "NO_SUCH: no PARAM_VALUE" in capsys.readouterr().err


def test_monitor_once(port, capsys):
    with FakeVehicle(port) as v:
        v.arm_deg = [0, 90, 90, 0]
        v.position = [1.0, -2.0, -2.0]
        assert run_gcs(port, "monitor", "--once") == gcs.EXIT_OK
    line = capsys.readouterr().out.strip()
    assert line.startswith("mode AUTO.LOITER, disarmed, on ground, NED (+1.00, -2.00, -2.00) m (alt 2.00 m)")
    assert "formation T, arms 0/90/90/0 deg, motors 0.00/0.00/0.00/0.00 N" in line
    assert "mission item 0/- (no mission)" in line


def test_no_vehicle_and_busy_port(port, capsys):
    t0 = time.monotonic()
    assert run_gcs(port, "monitor", "--once", timeout=0.5) == gcs.EXIT_NO_ANSWER
    assert time.monotonic() - t0 < 3.0  # 0.5 s heartbeat wait + start-up
    assert "no heartbeat from system 1 component 1" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        assert run_gcs(port, "monitor", "--once", timeout=0.5) == gcs.EXIT_LINK
    assert "cannot open udpin:127.0.0.1" in capsys.readouterr().err


def test_console_script_exit_code(port):
    # the module runs as a program (what the foldquad-gcs script calls) and exits with the code
    r = subprocess.run([sys.executable, "-m", "foldquad.gcs", "--url", f"udpin:127.0.0.1:{port}",
                        "--heartbeat-timeout", "0.3", "clear"], capture_output=True, text=True, timeout=60)
    assert r.returncode == gcs.EXIT_NO_ANSWER, r.stderr
    assert "foldquad-gcs: no heartbeat" in r.stderr


# ======================================================================================
# The real vehicle (foldquad-sitl + foldquad-fc without a scenario)
# ======================================================================================
@pytest.mark.mavlink
@pytest.mark.xdist_group("shared_vehicle")
def test_tool_commands_on_the_real_vehicle(shared_vehicle, capsys):
    # GIVEN the running vehicle (shared: tests/conftest.py); the tool talks on its API port (what
    # the vehicle sends to)
    url = f"udpin:127.0.0.1:{shared_vehicle.api_remote_port}"

    def tool(*argv: str) -> tuple[int, str, str]:
        code = gcs.main(["--url", url, "--heartbeat-timeout", "30", *argv])
        c = capsys.readouterr()
        return code, c.out, c.err

    code, out, _ = tool("formation", "T", "--time-limit", "1")
    assert code == gcs.EXIT_OK, out
    lines = out.strip().splitlines()
    assert lines[-1] == "formation T: MAV_RESULT_ACCEPTED" and "MAV_RESULT_IN_PROGRESS" in out
    code, out, _ = tool("monitor", "--once")
    assert code == gcs.EXIT_OK and "formation T, arms 0/90/90/0 deg" in out and "disarmed" in out, out
    code, out, _ = tool("formation", "9")
    assert code == gcs.EXIT_USAGE                     # not a formation index of this airframe
    # arbitrary arm angles need the LPV model; this vehicle runs the switching MPC, so the
    # command is denied and the vehicle's reason is shown
    code, out, _ = tool("arms", "30", "60", "60", "30")
    assert code == gcs.EXIT_REJECTED and "MAV_RESULT_DENIED" in out and "LPV" in out, out
    code, out, _ = tool("param", "get", "MPC_ATT_TAU_MAX")
    assert code == gcs.EXIT_OK and out.startswith("MPC_ATT_TAU_MAX = 0.1 (REAL32)"), out
    code, _, err = tool("param", "set", "MPC_ATT_TAU_MAX", "5")
    assert code == gcs.EXIT_REJECTED and "kept 0.1" in err   # above its maximum (1.0): old value echoed
    code, out, _ = tool("start")
    assert code == gcs.EXIT_REJECTED and "MAV_RESULT_DENIED" in out   # no mission uploaded
    # the vehicle as found (the shared vehicle's check after the test): back in X
    code, out, _ = tool("formation", "X", "--time-limit", "1")
    assert code == gcs.EXIT_OK and out.strip().splitlines()[-1] == "formation X: MAV_RESULT_ACCEPTED", out


@pytest.mark.mavlink
def test_foldquad_run_flies_the_square_mission_through_the_ground_station(tmp_path):
    # WHEN the main job runs a mission scenario; THEN the mission went over MAVLink (gcs.log,
    # summary.ground_station) and the paper's square acceptance holds
    from foldquad.sim.closed_loop import check_acceptance
    from foldquad_core.airframe import load_airframe
    from foldquad.run.orchestrator import run_mavlink
    from foldquad_core.scenario import load_scenario

    res = run_mavlink("square_mission", tmp_path / "run")
    assert res.ok, (res.message, res.details)
    s = res.summary
    g = s["ground_station"]
    assert g["ok"] and g["landed"] and g["items_reached"] == list(range(14)), g
    assert s["mission"] == {"items_total": 14, "items_reached": 14}
    log = (tmp_path / "run" / "gcs.log").read_text()
    assert "upload: 14 items: MAV_MISSION_ACCEPTED" in log and "mode AUTO.MISSION: MAV_RESULT_ACCEPTED" in log
    # the statistics window: settling after the mission start, up to the final landing
    assert s["settled_after_s"] == pytest.approx(g["mission_start_vehicle_time_s"] + 8.0, abs=1e-9)
    assert s["evaluated_until_s"] == pytest.approx(g["landing_start_vehicle_time_s"], abs=1e-3)
    # the run ends once the mission is complete and the vehicle disarmed, not at the 140 s cap
    assert s["complete"] and s["end"]["reason"] == "mission_complete" and not s["end"]["cut_short_by_cap"]
    assert g["disarmed"] and s["sim_time_s"] < 140.0
    # ... within 3 s of simulation after the disarm (heartbeats at 50 Hz wall at <= x30 = 0.6 s;
    # the rest is margin for a loaded machine): no time idle on the ground
    assert 0.0 <= s["sim_time_s"] - g["disarmed_vehicle_time_s"] < 3.0, (s["sim_time_s"], g)
    assert [f["name"] for f in s["formations"]] == ["X", "H", "Y", "T", "X"]
    # the formation segments end with the statistics (the landing), not at the run's end
    assert s["formations"][-1]["t_end_s"] == pytest.approx(s["evaluated_until_s"], abs=1e-3)
    assert all(f["t_end_s"] <= s["evaluated_until_s"] + 1e-3 for f in s["formations"])
    scenario = load_scenario("square_mission", load_airframe().formation_names)
    assert check_acceptance(s, scenario) == []
    # AND the run left the telemetry log of the ground-station links (MAVProxy .tlog)
    from test_tlog import check_mission_tlog
    check_mission_tlog(tmp_path / "run" / "gcs.tlog", 14)
    # AND the controller's log has the flight mode and the armed state of every tick
    # (foldquad replay shows them): disarmed on the ground, the mission flown armed, disarmed
    # after the landing
    from foldquad_core.flight_log import read_flight_log
    fc = read_flight_log(tmp_path / "run" / "fc_log.arrows").columns
    armed, modes = fc["armed"], fc["flight_mode"]
    assert armed[0] == 0.0 and armed[-1] == 0.0 and set(np.unique(armed)) == {0.0, 1.0}
    assert set(modes[armed == 1.0]) >= {"AUTO.MISSION"} and set(modes) <= {"AUTO.LOITER", "AUTO.TAKEOFF",
                                                                           "AUTO.MISSION", "AUTO.LAND"}


def test_formation_segments_are_cut_at_the_evaluation_window():
    from foldquad.run.ground_station import clip_formation_segments
    segs = [{"name": "X", "t_start_s": 0.0, "t_end_s": 20.0}, {"name": "T", "t_start_s": 20.0, "t_end_s": 150.0},
            {"name": "X", "t_start_s": 140.0, "t_end_s": 150.0}]
    # GIVEN statistics that stop at the landing (70.5 s): T ends there, the later X is dropped
    assert clip_formation_segments(segs, 70.5) == [{"name": "X", "t_start_s": 0.0, "t_end_s": 20.0},
                                                   {"name": "T", "t_start_s": 20.0, "t_end_s": 70.5}]
    # no window end: unchanged (as new dicts: the controller's list is not modified)
    out = clip_formation_segments(segs, None)
    assert out == segs and out[0] is not segs[0]
    assert segs[1]["t_end_s"] == 150.0


def test_long_statustext_chunks_are_joined():
    # GIVEN the vehicle's chunking of a 120-character text (id 7, chunks of 50)
    from firmware_model.mavlink.gcs_link import statustext_chunks
    text = "formation change to T failed: arms did not arrive within 3.0 s + 1.0 s margin; holding"
    text = (text + " " + "x" * 120)[:120]
    tel = gcs.Telemetry()
    out = []
    for i, chunk in enumerate(statustext_chunks(text)):
        msg = m2.MAVLink_statustext_message(4, chunk, 7, i)
        out.append(tel.observe(msg))
    # THEN only the last chunk completes it, with the whole text; a one-part text (id 0) at once
    assert out[:-1] == [None] * (len(out) - 1)
    assert out[-1] == (4, text)
    assert tel.observe(m2.MAVLink_statustext_message(6, b"short", 0, 0)) == (6, "short")
    assert tel.statustexts == [(4, text), (6, "short")]


def test_a_ground_station_that_stops_reading_for_seconds_loses_nothing_that_fits_its_buffer():
    # 3 000 STATUSTEXTs (~70 B of payload each: ~3 MB of kernel buffer with the per-datagram
    # overhead) sent while the ground station does not read, e.g. a script busy between two
    # waits: Linux's default 212 992-byte receive buffer keeps ~200 of them (the rest, a
    # COMMAND_ACK or STATUSTEXT among them, were lost before); the 4 MiB asked for keeps all
    from foldquad.gcs.transport import UDP_RECEIVE_BUFFER_BYTES, Transport

    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
    if rmem_max < UDP_RECEIVE_BUFFER_BYTES:
        pytest.fail(f"net.core.rmem_max {rmem_max} < {UDP_RECEIVE_BUFFER_BYTES}: the test needs the wider buffer")
    t = Transport("udpin:127.0.0.1:0", log=lambda s: None)
    try:
        sock = t.conn.port
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= UDP_RECEIVE_BUFFER_BYTES  # Linux doubles it
        port = sock.getsockname()[1]
        mav = m2.MAVLink(None, 1, 1)
        n = 3000
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for k in range(n):
                tx.sendto(mav.statustext_encode(6, f"text {k:05d}".encode()).pack(mav), ("127.0.0.1", port))
        got = []
        while (m := t.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)) is not None:
            got.append(m.text)
        assert got == [f"text {k:05d}" for k in range(n)], (len(got), got[:3], got[-3:])
    finally:
        t.conn.close()
