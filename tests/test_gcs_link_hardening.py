"""The ground-station link under bad and hostile input: catch-all, per-sender parsers, peer
choice, bounded tables, rate-limited rebuilds, range checks, MAVLink 2 signing.

Each test drives a real :class:`~firmware_model.mavlink.gcs_link.GcsLink` (in-process
vehicle, loopback UDP) from raw sockets, so the bytes on the wire are exactly the ones
written here.
"""

from __future__ import annotations

import hashlib
import math
import socket
import struct
import time

import pytest

from foldquad_core.mavlink2 import mavlink2 as m2
from foldquad_core.signing import (ALLOWED_UNSIGNED, SigningError, SigningState, key_from_passphrase,
                                   read_passphrase_file, state_path_for)
from test_gcs_link import Harness

KEY_PHRASE = "correct-horse-battery-staple"


class RawPeer:
    """A UDP socket of its own + a pymavlink encoder/parser (optionally signed)."""

    def __init__(self, dest: tuple[str, int], *, sysid: int = 255, compid: int = 190,
                 signing: SigningState | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = dest
        self.mav = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing is not None:
            signing.attach(self.mav)
        self.inbox: list = []

    @property
    def addr(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def packet(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def send(self, msg) -> bytes:
        buf = self.packet(msg)
        self.sock.sendto(buf, self.dest)
        return buf

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def drain(self) -> list:
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return self.inbox
            self.inbox.extend(m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self.sock.close()


def command_long(mav, cmd: int, *p: float, target: int = 1, confirmation: int = 0):
    params = list(p) + [0.0] * (7 - len(p))
    return mav.command_long_encode(target, 1, cmd, confirmation, *params)


def pump(h: Harness, peers, seconds: float = 0.3, until=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        h.tick()
        for p in peers:
            p.drain()
        if until is not None and until():
            return
        time.sleep(0.002)


def acks(peer: RawPeer, cmd: int) -> list:
    return [m for m in peer.inbox if m.get_type() == "COMMAND_ACK" and m.command == cmd]


@pytest.fixture
def h():
    hh = Harness()
    yield hh
    hh.close()


@pytest.fixture
def api(h):
    peers = []

    def make(**kw) -> RawPeer:
        p = RawPeer(("127.0.0.1", h.link.local_ports["api"]), **kw)
        peers.append(p)
        return p
    yield make
    for p in peers:
        p.close()


# --------------------------------------------------------------------------------------
# catch-all
# --------------------------------------------------------------------------------------
def test_handler_exception_is_counted_once_reported_and_the_link_goes_on(h, api):
    a = api()

    def boom(*_args):
        raise RuntimeError("injected")
    h.link.commands.on_command = boom
    for _ in range(3):
        a.send(command_long(a.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
    pump(h, [a], 0.3)
    assert h.link.handler_errors == {"COMMAND_LONG": 3}
    # one debug STATUSTEXT per message type (broadcast: the api peer gets one copy), not one per error
    texts = [m.text for m in a.inbox if m.get_type() == "STATUSTEXT"]
    assert sum("handler error in COMMAND_LONG" in t for t in texts) == 1, texts
    # the link still answers other messages
    a.send(a.mav.param_request_read_encode(1, 1, b"", 0))
    pump(h, [a], 0.5, until=lambda: any(m.get_type() == "PARAM_VALUE" for m in a.inbox))
    assert any(m.get_type() == "PARAM_VALUE" for m in a.inbox)


def test_a_failing_poll_step_is_counted_not_raised(h):
    def broken(_now):
        raise ValueError("step broke")
    h.link._poll_streams = broken
    for _ in range(5):
        h.link.poll()       # must not raise
    assert h.link.handler_errors == {"poll:streams": 5}


# --------------------------------------------------------------------------------------
# one parser per sender, counters per sender, peer choice
# --------------------------------------------------------------------------------------
def test_one_senders_broken_frame_does_not_swallow_anothers(h, api):
    a, b = api(sysid=200), api(sysid=201)
    frame = a.packet(command_long(a.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
    a.send_raw(frame[:9])       # a truncated frame: a shared parser would wait for 9 + n more bytes
    b.send(command_long(b.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
    pump(h, [a, b], 1.0, until=lambda: acks(b, m2.MAV_CMD_REQUEST_MESSAGE))
    assert [m.result for m in acks(b, m2.MAV_CMD_REQUEST_MESSAGE)] == [m2.MAV_RESULT_ACCEPTED]


def test_garbage_is_counted_per_sender_and_never_moves_the_telemetry(h, api):
    good, bad = api(), api()
    good.send(good.mav.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    pump(h, [good], 0.2)
    api_ep = next(ep for ep in h.link.endpoints if ep.name == "api")
    assert api_ep.peer == good.addr
    pkt = bytearray(bad.packet(command_long(bad.mav, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)))
    pkt[-1] ^= 0xFF                                        # bad CRC
    bad.send_raw(bytes(pkt))
    bad.send_raw(b"\x00\x01garbage" * 20)                  # no frame at all
    v1 = m2.MAVLink(None, srcSystem=250, srcComponent=1)
    bad.send_raw(bytes(v1.heartbeat_encode(6, 8, 0, 0, 0).pack(v1, force_mavlink1=True)))   # MAVLink 1
    unknown = bytearray(b"\xfd\x01\x00\x00\x00\xfa\x01\xef\xcd\xab\x00\x00\x00")        # msg id 0xABCDEF
    bad.send_raw(bytes(unknown))
    bad.send(command_long(bad.mav, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=42))     # another system
    pump(h, [good, bad], 0.5)
    st = h.link.senders[f"api {bad.addr[0]}:{bad.addr[1]}"]
    assert st["bad_crc"] == 1 and st["bad_data"] >= 1 and st["mavlink1"] == 1 and st["unknown_id"] == 1
    assert st["not_for_us"] == 1
    # the CRC-valid MAVLink 1 heartbeat is a valid packet on an unsigned link (MAVProxy's first ones are
    # MAVLink 1) and moves the peer; everything else did not: check with a fresh good packet
    good.send(good.mav.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    pump(h, [good], 0.2)
    pkt = bytearray(bad.packet(command_long(bad.mav, 512, 148)))
    pkt[-2] ^= 0x55
    bad.send_raw(bytes(pkt))
    bad.send_raw(bytes(range(256)))
    pump(h, [good, bad], 0.2)
    assert api_ep.peer == good.addr
    assert not h.com.armed
    n_before = len(good.inbox)
    pump(h, [good, bad], 0.5)
    assert len(good.inbox) > n_before            # the telemetry still flows to the good sender


def test_replies_go_to_whoever_asked(h, api):
    a, b = api(sysid=210), api(sysid=211)
    a.send(a.mav.param_request_read_encode(1, 1, b"", 0))
    b.send(b.mav.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0))   # b is now the peer
    pump(h, [a, b], 0.5, until=lambda: any(m.get_type() == "PARAM_VALUE" for m in a.inbox))
    assert any(m.get_type() == "PARAM_VALUE" for m in a.inbox)
    assert not any(m.get_type() == "PARAM_VALUE" for m in b.inbox)


def test_senders_beyond_the_peer_limit_are_forgotten_oldest_first(api):
    hh = Harness(max_peers_per_link=4)
    try:
        peers = [RawPeer(("127.0.0.1", hh.link.local_ports["api"]), sysid=100 + i) for i in range(10)]
        for p in peers:
            p.send(p.mav.heartbeat_encode(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            hh.link.poll()
        ep = next(e for e in hh.link.endpoints if e.name == "api")
        assert list(ep.peers) == [p.addr for p in peers[-4:]]
        assert hh.link.counters["peers_evicted"] == 6
        for p in peers:
            p.close()
    finally:
        hh.close()


# --------------------------------------------------------------------------------------
# bounded tables, rate-limited rebuilds
# --------------------------------------------------------------------------------------
def test_request_floods_use_bounded_memory(h, api):
    a = api()
    n_params = len(h.link.registry)
    for i in range(2000):
        a.send(a.mav.param_request_list_encode(1, 1))
        # random commands from 2000 different (system, command) pairs: the dedupe table is bounded
        a.mav.srcSystem = 2 + i % 250
        a.send(command_long(a.mav, 40000 + i, 1, confirmation=0))
        if i % 50 == 0:
            h.link.poll()
    pump(h, [a], 1.0)
    assert h.link.counters["queue_peak"] <= h.link.config.max_queue + 2 * 16   # + one poll's streams
    assert h.link.commands.dedupe_entries <= h.link.config.max_dedupe_entries
    assert len(h.link._param_lists) <= 8
    # the list transfer still completes: the last request restarts it and it runs to the end
    pump(h, [a], 2.0)
    idx = {m.param_index for m in a.inbox if m.get_type() == "PARAM_VALUE"}
    assert idx == set(range(n_params))


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_solver_rebuilding_param_sets_are_deferred_and_rate_limited(api):
    clock = FakeClock()
    hh = Harness(clock=clock)
    try:
        a = RawPeer(("127.0.0.1", hh.link.local_ports["api"]))
        att0 = hh.ctrl.attitude_mpc
        for v in (10.0, 20.0, 30.0):
            a.send(a.mav.param_set_encode(1, 1, b"MPC_ATT_Q_ROLL", v, m2.MAV_PARAM_TYPE_REAL32))
        a.send(a.mav.param_set_encode(1, 1, b"MPC_POS_Q_X", 5.0, m2.MAV_PARAM_TYPE_REAL32))
        time.sleep(0.05)
        hh.link.poll(deferred_work=False)             # received, validated, nothing rebuilt
        assert hh.ctrl.attitude_mpc is att0 and len(hh.link._pending_sets) == 2
        assert not hh.link.rebuild_running
        hh.link.poll()                                # one rebuild starts: the latest value of the first one
        assert hh.ctrl.attitude_mpc is att0 and hh.link.rebuild_running
        # then one piece per poll with deferred work: one condensed QP per formation, then the
        # solver set-up; a poll without deferred work builds nothing
        n_formations = len(hh.ctrl.airframe.formations)
        pieces = []
        for _ in range(n_formations + 1):
            hh.link.poll(deferred_work=False)
            pieces.append(hh.link._rebuild.prepared.pieces)
            hh.link.poll()
            assert hh.ctrl.attitude_mpc is att0
        assert pieces == list(range(n_formations + 1))
        assert hh.link._rebuild.prepared.built and hh.link.rebuild_running   # built, swap pending
        hh.link.poll(deferred_work=False)
        assert hh.ctrl.attitude_mpc is att0           # swapped only where deferred work is allowed
        hh.link.poll()
        assert not hh.link.rebuild_running
        assert hh.ctrl.attitude_mpc is not att0 and hh.ctrl.tuning.attitude.state_weights[0] == 30.0
        pos0 = hh.ctrl.position_mpc
        interval = hh.link.config.rebuild_min_interval_s
        clock.t += 0.5 * interval
        hh.link.poll()                                # within rebuild_min_interval_s of the last one: nothing
        assert hh.link._rebuild is None and hh.ctrl.position_mpc is pos0
        clock.t += 0.6 * interval
        hh.link.poll()
        assert hh.link.wait_deferred_work()
        hh.link.poll()
        assert hh.ctrl.position_mpc is not pos0 and hh.ctrl.tuning.position.state_weights[0] == 5.0
        assert hh.link.counters["deferred_param_sets"] == 2
        # out of range: rejected at once, never queued
        a.send(a.mav.param_set_encode(1, 1, b"MPC_ATT_Q_ROLL", math.inf, m2.MAV_PARAM_TYPE_REAL32))
        time.sleep(0.05)
        hh.link.poll(deferred_work=False)
        assert not hh.link._pending_sets
        clock.t += 1.0
        for _ in range(5):
            hh.link.poll()
            time.sleep(0.01)
        echoes = [m for m in a.drain() if m.get_type() == "PARAM_VALUE"]
        vals = [(m.param_id, round(m.param_value, 3)) for m in echoes]
        assert ("MPC_ATT_Q_ROLL", 30.0) in vals and ("MPC_POS_Q_X", 5.0) in vals
        a.close()
    finally:
        hh.close()


# --------------------------------------------------------------------------------------
# range checks
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("cmd,params", [
    (m2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, math.nan, math.nan, math.inf)),
    (m2.MAV_CMD_DO_CHANGE_SPEED, (1, -math.inf)),
    (m2.MAV_CMD_DO_REPOSITION, (math.inf, 0, 0, 0, math.nan, math.nan, math.nan)),
    (m2.MAV_CMD_COMPONENT_ARM_DISARM, (1, math.inf)),
    (31010, (1, math.inf)),
])
def test_infinite_command_parameters_are_denied(h, api, cmd, params):
    a = api()
    a.send(command_long(a.mav, cmd, *params))
    pump(h, [a], 1.0, until=lambda: acks(a, cmd))
    assert [m.result for m in acks(a, cmd)] == [m2.MAV_RESULT_DENIED]
    assert not h.com.armed


def test_reposition_beyond_the_distance_limit_is_denied(h, api):
    a = api()
    # 0.01 deg of latitude is ~1.1 km > max_distance_from_home_m (500 m)
    lat = int((h.com.home.latitude_deg + 0.01) * 1e7)
    lon = int(h.com.home.longitude_deg * 1e7)
    a.send(a.mav.command_int_encode(1, 1, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m2.MAV_CMD_DO_REPOSITION, 0, 0,
                                    -1, 0, 0, math.nan, lat, lon, 2.0))
    pump(h, [a], 1.0, until=lambda: acks(a, m2.MAV_CMD_DO_REPOSITION))
    ack = acks(a, m2.MAV_CMD_DO_REPOSITION)
    assert [m.result for m in ack] == [m2.MAV_RESULT_DENIED]


@pytest.mark.parametrize("pos,vel,why", [
    ((math.nan, 0.0, -2.0), None, "not finite"),
    ((math.inf, 0.0, -2.0), None, "not finite"),
    ((600.0, 0.0, -2.0), None, "farther"),
    ((0.0, 0.0, -80.0), None, "higher"),
    (None, (9.0, 0.0, 0.0), "speed"),
    (None, (0.0, -math.inf, 0.0), "not finite"),
])
def test_offboard_setpoints_outside_the_limits_are_refused(h, api, pos, vel, why):
    a = api()
    mask = (0 if pos is not None else 0b111) | (0 if vel is not None else 0b111000) | 0b111111000000
    p = pos or (0.0, 0.0, 0.0)
    v = vel or (0.0, 0.0, 0.0)
    a.send(a.mav.set_position_target_local_ned_encode(0, 1, 1, m2.MAV_FRAME_LOCAL_NED, mask, *p, *v,
                                                      0, 0, 0, 0, 0))
    before = h.com.counters["offboard_setpoints"]
    pump(h, [a], 0.3)
    assert h.link.counters["setpoints_rejected"] == 1
    assert h.com.counters["offboard_setpoints"] == before
    texts = [m.text for m in a.inbox if m.get_type() == "STATUSTEXT"]
    assert any(why in t for t in texts), texts


# --------------------------------------------------------------------------------------
# signing
# --------------------------------------------------------------------------------------
def test_key_is_sha256_of_the_passphrase_as_mavproxy(tmp_path):
    f = tmp_path / "key"
    f.write_text(KEY_PHRASE + "\n")
    assert key_from_passphrase(read_passphrase_file(f)) == hashlib.sha256(KEY_PHRASE.encode("ascii")).digest()
    for bad in ("", "two words", "caf\u00e9"):
        f.write_text(bad + "\n")
        with pytest.raises(SigningError, match="passphrase"):
            read_passphrase_file(f)
    with pytest.raises(SigningError, match="cannot read"):
        read_passphrase_file(tmp_path / "missing")


@pytest.fixture
def keyfile(tmp_path):
    f = tmp_path / "vehicle.passphrase"
    f.write_text(KEY_PHRASE + "\n")
    return f


def test_signed_vehicle_drops_unsigned_wrong_and_replayed_packets(keyfile):
    vehicle_signing = SigningState.from_passphrase_file(keyfile)
    hh = Harness(signing=vehicle_signing)
    dest = ("127.0.0.1", hh.link.local_ports["api"])
    good = RawPeer(dest, sysid=240, signing=SigningState.from_key(key_from_passphrase(KEY_PHRASE)))
    plain = RawPeer(dest, sysid=241)
    wrong = RawPeer(dest, sysid=242, signing=SigningState.from_key(key_from_passphrase("not-the-key")))
    try:
        arm = m2.MAV_CMD_COMPONENT_ARM_DISARM
        plain.send(command_long(plain.mav, arm, 1, 21196))
        wrong.send(command_long(wrong.mav, arm, 1, 21196))
        pump(hh, [plain, wrong], 0.3)
        assert not hh.com.armed and not acks(plain, arm) and not acks(wrong, arm)
        c = vehicle_signing.counters
        assert c.unsigned == 1 and c.bad_signature == 1
        # a radio's RADIO_STATUS may come unsigned (the spec)
        plain.send(plain.mav.radio_status_encode(200, 180, 90, 10, 10, 0, 0))
        pump(hh, [plain], 0.2)
        assert m2.MAVLINK_MSG_ID_RADIO_STATUS in ALLOWED_UNSIGNED and c.accepted_unsigned_allowed == 1
        # a correctly signed request is answered, and the answer is signed
        pkt = good.send(command_long(good.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
        pump(hh, [good], 1.0, until=lambda: acks(good, m2.MAV_CMD_REQUEST_MESSAGE))
        ack = acks(good, m2.MAV_CMD_REQUEST_MESSAGE)
        assert [m.result for m in ack] == [m2.MAV_RESULT_ACCEPTED] and ack[0]._signed
        assert all(m._signed for m in good.inbox)     # everything the vehicle sent was signed
        # the same bytes again (a replay): dropped
        n = len(acks(good, m2.MAV_CMD_REQUEST_MESSAGE))
        good.send_raw(pkt)
        pump(hh, [good], 0.3)
        assert c.replay == 1 and len(acks(good, m2.MAV_CMD_REQUEST_MESSAGE)) == n
        # a forged packet in the good sender's name (its system/component/link id) with a far-future
        # timestamp does not lock it out (pymavlink's own check records the timestamp before the signature)
        forger = m2.MAVLink(None, srcSystem=240, srcComponent=190)
        SigningState.from_key(key_from_passphrase("not-the-key")).attach(forger)
        forged = bytearray(forger.command_long_encode(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0).pack(forger))
        forged[-12:-6] = struct.pack("<IH", 0xFFFFFFFF, 0xFFFF)
        wrong.send_raw(bytes(forged))
        good.send(command_long(good.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
        pump(hh, [good], 1.0, until=lambda: len(acks(good, m2.MAV_CMD_REQUEST_MESSAGE)) > n)
        assert len(acks(good, m2.MAV_CMD_REQUEST_MESSAGE)) == n + 1
        assert hh.link.senders[f"api {plain.addr[0]}:{plain.addr[1]}"]["signature_rejected"] >= 1
    finally:
        for p in (good, plain, wrong):
            p.close()
        hh.close()


def test_replay_across_a_restart_fails(keyfile):
    hh = Harness(signing=SigningState.from_passphrase_file(keyfile))
    good = RawPeer(("127.0.0.1", hh.link.local_ports["api"]),
                   signing=SigningState.from_key(key_from_passphrase(KEY_PHRASE)))
    pkt = good.send(command_long(good.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
    pump(hh, [good], 1.0, until=lambda: acks(good, m2.MAV_CMD_REQUEST_MESSAGE))
    assert len(acks(good, m2.MAV_CMD_REQUEST_MESSAGE)) == 1
    hh.close()                                   # the vehicle stops: the state file is written
    assert state_path_for(keyfile).exists()
    restarted = SigningState.from_passphrase_file(keyfile)
    hh2 = Harness(signing=restarted)
    try:
        good.dest = ("127.0.0.1", hh2.link.local_ports["api"])
        good.send_raw(pkt)
        pump(hh2, [good], 0.3)
        assert restarted.counters.replay == 1
        assert len(acks(good, m2.MAV_CMD_REQUEST_MESSAGE)) == 1
        # the vehicle's own clock went on from the persisted one
        assert restarted.timestamp > 0
    finally:
        good.close()
        hh2.close()


def test_setup_signing_needs_the_current_key(keyfile):
    st = SigningState.from_passphrase_file(keyfile)
    hh = Harness(signing=st)
    dest = ("127.0.0.1", hh.link.local_ports["api"])
    plain = RawPeer(dest)
    good = RawPeer(dest, signing=SigningState.from_key(key_from_passphrase(KEY_PHRASE)))
    try:
        new_key = key_from_passphrase("the-next-key")
        plain.send(plain.mav.setup_signing_encode(1, 1, list(new_key), 0))
        pump(hh, [plain], 0.2)
        assert st.key == key_from_passphrase(KEY_PHRASE) and st.counters.unsigned == 1
        good.send(good.mav.setup_signing_encode(1, 1, list(bytes(32)), 0))        # switch off: refused
        pump(hh, [good], 0.2)
        assert st.key == key_from_passphrase(KEY_PHRASE) and hh.link.counters["setup_signing_refused"] == 1
        good.send(good.mav.setup_signing_encode(1, 1, list(new_key), 0))
        pump(hh, [good], 0.2)
        assert st.key == new_key and hh.link.counters["setup_signing_accepted"] == 1
        # the old key no longer works, the new one does
        good.send(command_long(good.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
        pump(hh, [good], 0.3)
        assert not acks(good, m2.MAV_CMD_REQUEST_MESSAGE)
        nxt = RawPeer(dest, sysid=77, signing=SigningState.from_key(new_key))
        nxt.send(command_long(nxt.mav, m2.MAV_CMD_REQUEST_MESSAGE, 148))
        pump(hh, [nxt], 1.0, until=lambda: acks(nxt, m2.MAV_CMD_REQUEST_MESSAGE))
        assert [m.result for m in acks(nxt, m2.MAV_CMD_REQUEST_MESSAGE)] == [m2.MAV_RESULT_ACCEPTED]
        nxt.close()
    finally:
        plain.close()
        good.close()
        hh.close()


def test_unsigned_vehicle_refuses_setup_signing(h, api):
    a = api()
    a.send(a.mav.setup_signing_encode(1, 1, list(key_from_passphrase("x")), 0))
    pump(h, [a], 0.2)
    assert h.link.signing is None and h.link.counters["setup_signing_refused"] == 1


# --------------------------------------------------------------------------------------
# non-loopback binds
# --------------------------------------------------------------------------------------
def test_fc_refuses_a_public_bind_without_a_key(tmp_path, capsys):
    import yaml
    from firmware_model import fc_process
    from pathlib import Path
    cfg = yaml.safe_load((Path(__file__).resolve().parent.parent / "configs" / "gcs.yaml").read_text())
    cfg["links"]["bind_host"] = "0.0.0.0"
    p = tmp_path / "gcs.yaml"
    p.write_text(yaml.safe_dump(cfg))
    assert fc_process.main(["--gcs-config", str(p), "--instance", "90"]) == 2
    err = capsys.readouterr().err
    assert "--signing-passphrase-file" in err and "0.0.0.0" in err


def test_gcs_tool_refuses_a_public_bind_without_a_key(capsys):
    from foldquad import gcs
    assert gcs.main(["--url", "udpin:0.0.0.0:0", "monitor", "--once"]) == 2
    assert "--signing-passphrase-file" in capsys.readouterr().err


def test_signing_timestamps_follow_the_clock_so_a_late_ground_station_is_not_refused():
    # pymavlink adds only 1 (10 us) per signed packet: alone, the vehicle's timestamp fell
    # 179.5 s behind the clock in a 3-minute flight, and a ground station joining then (its own
    # timestamp = now) dropped every packet as a replay (new stream > 1 min behind, the spec's
    # rule, in pymavlink as used by MAVProxy). advance_clock keeps it on the clock.
    from foldquad_core.signing import signing_timestamp_now
    t0 = 1_800_000_000.0
    key = key_from_passphrase(KEY_PHRASE)
    vehicle = SigningState.from_key(key, now_unix_s=t0)
    tx = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    vehicle.attach(tx)

    def late_station_accepts(packet: bytes) -> bool:
        rx = m2.MAVLink(None)
        rx.signing.secret_key = key                     # pymavlink's own checks (MAVProxy's)
        rx.signing.timestamp = signing_timestamp_now(t0 + 120.0)
        rx.signing.allow_unsigned_callback = lambda *_: False
        try:
            return any(m.get_type() == "HEARTBEAT" for m in (rx.parse_buffer(packet) or []))
        except m2.MAVError:   # pymavlink raises "Invalid signature" for a refused packet
            return False

    hb = lambda: tx.heartbeat_encode(2, 12, 0, 0, 3).pack(tx)   # noqa: E731
    for _ in range(100):
        hb()
    assert not late_station_accepts(hb())              # the old behaviour: refused as a replay
    assert vehicle.advance_clock(t0 + 120.0) >= signing_timestamp_now(t0 + 120.0)
    assert late_station_accepts(hb())
    before = vehicle.current_timestamp()
    assert vehicle.advance_clock(t0) == before          # never goes back
