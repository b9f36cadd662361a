"""Telemetry logs (.tlog, MAVProxy's format) of the ground-station links: the writer, the
GcsLink hook (every packet in and out), read back with pymavlink as MAVExplorer would."""

from __future__ import annotations

import struct

import pytest
from foldquad_core.mavlink2 import mavutil

from firmware_model.mavlink.tlog import TlogWriter
from test_gcs_link import Harness

mav = mavutil.mavlink


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _read_tlog(path) -> list:
    """Every message of a .tlog with its time stamp, as pymavlink's reader sees them."""
    c = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = c.recv_match()
        if m is None:
            return out
        if m.get_type() != "BAD_DATA":
            out.append(m)


def test_writer_format_is_big_endian_microseconds_then_the_packet(tmp_path):
    clock, wall = FakeClock(), FakeClock()
    wall.t = 1797263400.25
    w = TlogWriter(tmp_path / "a.tlog", clock=clock, wall_clock=wall)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(m)
    w.write(hb)
    wall.t += 0.5
    w.write(hb)
    # nothing reaches the file before the flush interval (1 s) ...
    assert (tmp_path / "a.tlog").stat().st_size == 0
    clock.t = 1.0
    w.flush_if_due()
    # ... then: 8-byte big-endian µs since the epoch, then the raw packet, per packet
    data = (tmp_path / "a.tlog").read_bytes()
    assert len(data) == 2 * (8 + len(hb))
    assert struct.unpack(">Q", data[:8])[0] == 1797263400250000
    assert data[8:8 + len(hb)] == hb
    assert struct.unpack(">Q", data[8 + len(hb):16 + len(hb)])[0] == 1797263400750000
    w.close()
    msgs = _read_tlog(tmp_path / "a.tlog")
    assert [x.get_type() for x in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert msgs[0]._timestamp == pytest.approx(1797263400.25, abs=1e-6)
    with pytest.raises(ValueError):
        TlogWriter(tmp_path / "b.tlog", flush_interval_s=0.0)


def test_gcs_link_logs_every_packet_in_and_out_in_time_order(tmp_path):
    # GIVEN the vehicle in process with its telemetry log open and a ground station talking to it
    h = Harness()
    try:
        h.link.open_tlog(tmp_path / "gcs.tlog")
        assert h.run_until(lambda m: m.get_type() == "HEARTBEAT", 2.0) is not None
        h.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        ack = h.command(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        sent, received = h.link.counters["sent"], h.link.counters["received"]
    finally:
        h.close()   # closes the tlog (flushed)
    msgs = _read_tlog(tmp_path / "gcs.tlog")
    # THEN it holds every packet sent (each link's copy) and every packet received
    assert len(msgs) == sent + received
    assert [m.get_type() for m in msgs if m.get_srcSystem() == 255] == ["HEARTBEAT", "COMMAND_LONG"]
    types = [m.get_type() for m in msgs]
    assert "COMMAND_ACK" in types and "AUTOPILOT_VERSION" in types and types.count("HEARTBEAT") >= 2
    # AND the command comes before its answer, time stamps never go back
    assert types.index("COMMAND_LONG") < types.index("COMMAND_ACK")
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps)


def check_mission_tlog(path, n_items: int) -> None:
    """The .tlog of a mission flown by `foldquad run`: heartbeats both ways, the mission
    transfer, every MISSION_ITEM_REACHED and the COMMAND_ACKs of the run, in time order."""
    msgs = _read_tlog(path)
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps), "time stamps go back"
    types = [m.get_type() for m in msgs]
    vehicle = [m for m in msgs if m.get_srcSystem() == 1]
    station = [m for m in msgs if m.get_srcSystem() != 1]
    # heartbeats: the vehicle's (PX4 autopilot) and the ground station's (GCS)
    assert any(m.get_type() == "HEARTBEAT" and m.autopilot == mav.MAV_AUTOPILOT_PX4 for m in vehicle)
    assert any(m.get_type() == "HEARTBEAT" and m.type == mav.MAV_TYPE_GCS for m in station)
    # the mission transfer: COUNT in, a request and an item per item, the ACK out, in that order
    i_count = types.index("MISSION_COUNT")
    requests = [m.seq for m in msgs if m.get_type() == "MISSION_REQUEST_INT"]
    items = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_INT"]
    assert sorted(set(requests)) == list(range(n_items)) and sorted(set(items)) == list(range(n_items))
    i_ack = next(i for i, m in enumerate(msgs) if m.get_type() == "MISSION_ACK" and i > i_count)
    assert msgs[i_ack].type == mav.MAV_MISSION_ACCEPTED
    assert i_count < types.index("MISSION_REQUEST_INT") < types.index("MISSION_ITEM_INT") < i_ack
    # every MISSION_ITEM_REACHED (each link carries a copy), first reached in item order, after the upload
    reached = [(i, m.seq) for i, m in enumerate(msgs) if m.get_type() == "MISSION_ITEM_REACHED"]
    first: dict[int, int] = {}
    for i, seq in reached:
        first.setdefault(seq, i)
    assert sorted(first) == list(range(n_items)), sorted(first)
    assert [first[s] for s in range(n_items)] == sorted(first.values())
    assert first[0] > i_ack
    # the COMMAND_ACKs of the run: arming, the mode change, the stream rates — each after its command
    longs = {m.command: i for i, m in reversed(list(enumerate(msgs))) if m.get_type() == "COMMAND_LONG"}
    acks = {}
    for i, m in enumerate(msgs):
        if m.get_type() == "COMMAND_ACK":
            acks.setdefault(m.command, (i, m.result))
    for cmd in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_SET_MESSAGE_INTERVAL):
        assert cmd in acks and acks[cmd][1] == mav.MAV_RESULT_ACCEPTED, (cmd, acks.get(cmd))
        assert longs[cmd] < acks[cmd][0]
    # arming before the mission start before the first item reached
    assert acks[mav.MAV_CMD_COMPONENT_ARM_DISARM][0] < acks[mav.MAV_CMD_DO_SET_MODE][0] < first[0]
