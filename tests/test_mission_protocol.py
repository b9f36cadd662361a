"""Vehicle-side mission protocol: full sequences against the state machine with a fake clock.

Every message crosses a real MAVLink 2 encode/decode (GCS MAVLink instance → bytes →
vehicle parser, and back), so the tests also prove the messages are well formed and
carry the right source/target ids.
"""

from __future__ import annotations

import math

import pytest

from foldquad_core.mavlink2 import mavlink2

from foldquad_core.geo import HomePosition, ned_to_global  # noqa: E402
from firmware_model.mavlink.mission_protocol import (  # noqa: E402
    TOTAL_NO_MISSION,
    MissionProtocol,
    MissionProtocolConfig,
    build_mission_item_reached,
    item_int_message,
    raw_item_from_message,
)
from firmware_model.mission.items import (  # noqa: E402
    ChangeFormation,
    Mission,
    MissionLimits,
    MissionResult,
    MissionState,
    RawMissionItem,
    Takeoff,
    Waypoint,
)

HOME = HomePosition(47.397742, 8.545594, 488.0)
LIMITS = MissionLimits(max_items=12, max_altitude_m=30.0, max_distance_from_home_m=100.0)
CONFIG = MissionProtocolConfig(item_timeout_s=0.25, max_retries=5, download_timeout_s=3.0,
                               ack_repeat_window_s=3.0)
GCS_SYS, GCS_COMP = 255, 190
R = MissionResult


def latlon(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon, _ = ned_to_global(north_m, east_m, 0.0, HOME)
    return lat, lon


def square_mission() -> list[RawMissionItem]:
    """Take-off, four corners of a 4 m square at 2 m with formation changes, land."""
    items = [RawMissionItem(0, 3, 22, current=1, x=float("nan"), y=float("nan"), z=2.0)]
    for k, (n, e) in enumerate([(0, 0), (4, 0), (4, 4), (0, 4)]):
        lat, lon = latlon(n, e)
        items.append(RawMissionItem(len(items), 3, 16, param4=float("nan"), x=lat, y=lon, z=2.0))
        items.append(RawMissionItem(len(items), 2, 31010, param1=float((k + 1) % 4)))
    items.append(RawMissionItem(len(items), 3, 21))
    return items


class Gcs:
    """A ground station talking to one MissionProtocol through MAVLink bytes."""

    def __init__(self, proto: MissionProtocol, vehicle_mav: mavlink2.MAVLink, sysid: int = GCS_SYS,
                 compid: int = GCS_COMP) -> None:
        self.proto = proto
        self.vehicle_mav = vehicle_mav
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.vehicle_parser = mavlink2.MAVLink(None)
        self.gcs_parser = mavlink2.MAVLink(None)
        self.now_s = 100.0
        self.sysid, self.compid = sysid, compid

    # -- transport ------------------------------------------------------------------
    def _to_vehicle(self, msg) -> object:
        decoded = self.vehicle_parser.parse_buffer(bytearray(msg.pack(self.mav)))
        assert decoded is not None and len(decoded) == 1
        return decoded[0]

    def _to_gcs(self, replies: list) -> list:
        out = []
        for r in replies:
            decoded = self.gcs_parser.parse_buffer(bytearray(r.pack(self.vehicle_mav)))
            assert decoded is not None and len(decoded) == 1
            m = decoded[0]
            assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
            out.append(m)
        return out

    def send(self, msg) -> list:
        return self._to_gcs(self.proto.handle_message(self._to_vehicle(msg), self.now_s))

    def poll(self, dt_s: float = 0.0) -> list:
        self.now_s += dt_s
        return self._to_gcs(self.proto.poll(self.now_s))

    # -- messages -------------------------------------------------------------------
    def count(self, n: int, mission_type: int = 0, target=(1, 1)):
        return self.send(self.mav.mission_count_encode(*target, n, mission_type))

    def item(self, raw: RawMissionItem, legacy: bool = False):
        if legacy:
            return self.send(self.mav.mission_item_encode(
                1, 1, raw.seq, raw.frame, raw.command, raw.current, raw.autocontinue, raw.param1,
                raw.param2, raw.param3, raw.param4, raw.x, raw.y, raw.z, raw.mission_type))
        return self.send(item_int_message(self.mav, raw, 1, 1))

    def request_list(self, mission_type: int = 0):
        return self.send(self.mav.mission_request_list_encode(1, 1, mission_type))

    def request(self, seq: int, legacy: bool = False, mission_type: int = 0):
        enc = self.mav.mission_request_encode if legacy else self.mav.mission_request_int_encode
        return self.send(enc(1, 1, seq, mission_type))

    def ack(self, result: int = 0, mission_type: int = 0):
        return self.send(self.mav.mission_ack_encode(1, 1, result, mission_type))

    def clear_all(self, mission_type: int = 0):
        return self.send(self.mav.mission_clear_all_encode(1, 1, mission_type))

    def set_current(self, seq: int):
        return self.send(self.mav.mission_set_current_encode(1, 1, seq))

    # -- a well-behaved client ------------------------------------------------------
    def upload(self, items: list[RawMissionItem], legacy: bool = False) -> list:
        """Full upload answering each request; returns the final replies."""
        replies = self.count(len(items))
        while replies and replies[0].get_type() == "MISSION_REQUEST_INT":
            replies = self.item(items[replies[0].seq], legacy=legacy)
        return replies

    def download(self) -> list:
        (count,) = self.request_list()
        assert count.get_type() == "MISSION_COUNT"
        got = []
        for seq in range(count.count):
            (item,) = self.request(seq)
            assert item.get_type() == "MISSION_ITEM_INT" and item.seq == seq
            got.append(item)
        if count.count:
            assert self.ack() == []
        return got


@pytest.fixture()
def vehicle():
    accepted: list[Mission] = []
    current: list[int] = []
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    proto = MissionProtocol(mav, home=HOME, limits=LIMITS, config=CONFIG,
                            on_mission_accepted=accepted.append, on_current_changed=current.append)
    return proto, Gcs(proto, mav), accepted, current


def assert_ack(replies: list, result: MissionResult, mission_type: int = 0) -> None:
    assert len(replies) == 1 and replies[0].get_type() == "MISSION_ACK", replies
    assert (replies[0].type, replies[0].mission_type) == (result, mission_type)
    assert (replies[0].target_system, replies[0].target_component) == (GCS_SYS, GCS_COMP)


def assert_request(replies: list, seq: int) -> None:
    assert len(replies) == 1 and replies[0].get_type() == "MISSION_REQUEST_INT", replies
    assert replies[0].seq == seq
    assert (replies[0].target_system, replies[0].target_component) == (GCS_SYS, GCS_COMP)


# --------------------------------------------------------------------------------------
# upload
# --------------------------------------------------------------------------------------
def test_full_upload_sequence(vehicle) -> None:
    proto, gcs, accepted, _ = vehicle
    items = square_mission()
    assert_request(gcs.count(len(items)), 0)
    for seq in range(len(items) - 1):
        assert_request(gcs.item(items[seq]), seq + 1)
        assert proto.mission.count == 0  # nothing replaced before the upload completes
        assert proto.upload_in_progress
    assert_ack(gcs.item(items[-1]), R.ACCEPTED)
    assert not proto.upload_in_progress
    assert len(accepted) == 1 and accepted[0] is proto.mission
    m = proto.mission
    assert m.count == len(items)
    assert isinstance(m.items[0], Takeoff) and m.items[0].down_m == -2.0
    corners = [it.position_ned_m for it in m.items if isinstance(it, Waypoint)]
    # degE7 quantisation: ±0.5e-7 deg ≈ ±5.6 mm
    for got, want in zip(corners, [(0, 0, -2), (4, 0, -2), (4, 4, -2), (0, 4, -2)], strict=True):
        assert got == pytest.approx(want, abs=0.006)
    assert [it.formation_name for it in m.items if isinstance(it, ChangeFormation)] == ["H", "Y", "T", "X"]
    assert proto.stats.uploads_accepted == 1


def test_legacy_mission_item_upload(vehicle) -> None:
    # MISSION_ITEM carries float32 degrees: half an ulp at 47.4° is 1.9e-6 deg = 0.21 m
    # north, at 8.5° it is 4.8e-7 deg = 0.036 m east (why MISSION_ITEM_INT exists).
    proto, gcs, _, _ = vehicle
    assert_ack(gcs.upload(square_mission(), legacy=True), R.ACCEPTED)
    corners = [it.position_ned_m for it in proto.mission.items if isinstance(it, Waypoint)]
    assert corners[2][0] == pytest.approx(4.0, abs=0.22)
    assert corners[2][1] == pytest.approx(4.0, abs=0.04)
    assert corners[2][2] == -2.0  # 2.0 is exact in float32


def test_int_item_scaling_local_and_global() -> None:
    # MISSION_ITEM_INT: degE7 for global frames, m·1e4 for LOCAL_NED (MAVLink spec), the
    # plain value for MAV_FRAME_MISSION; decoding divides back (within one quantum).
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink2.MAVLink(None)
    lat, lon = latlon(4.0, -4.0)
    for raw, xy_int, quantum in [
        (RawMissionItem(0, 3, 16, x=lat, y=lon, z=2.0), (round(lat * 1e7), round(lon * 1e7)), 1e-7),
        (RawMissionItem(0, 1, 16, x=4.0, y=-4.0, z=-2.0), (40000, -40000), 1e-4),
        (RawMissionItem(0, 2, 31010, param1=2.0), (0, 0), 1.0),
    ]:
        msg = parser.parse_buffer(bytearray(item_int_message(mav, raw, 255, 190).pack(mav)))[0]
        assert (msg.x, msg.y) == xy_int
        back = raw_item_from_message(msg)
        assert back.x == pytest.approx(raw.x, abs=quantum / 2)
        assert back.y == pytest.approx(raw.y, abs=quantum / 2)
        # and the integer survives decode → encode exactly (downloads return what was sent)
        again = parser.parse_buffer(bytearray(item_int_message(mav, back, 255, 190).pack(mav)))[0]
        assert (again.x, again.y) == xy_int


def test_count_zero_clears(vehicle) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    assert_ack(gcs.count(0), R.ACCEPTED)
    assert proto.mission.count == 0 and accepted[-1].count == 0 and len(accepted) == 2


def test_no_space_keeps_old_mission(vehicle) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    old = proto.mission
    assert_ack(gcs.count(LIMITS.max_items + 1), R.NO_SPACE)
    assert proto.mission is old and len(accepted) == 1 and not proto.upload_in_progress


_LAT, _LON = latlon(2.0, 2.0)
REJECTED_ITEMS = [
    (RawMissionItem(1, 11, 16, x=_LAT, y=_LON, z=2), R.UNSUPPORTED_FRAME),
    (RawMissionItem(1, 3, 200, x=_LAT, y=_LON, z=2), R.UNSUPPORTED),
    (RawMissionItem(1, 3, 16, param1=-2, x=_LAT, y=_LON, z=2), R.INVALID_PARAM1),
    (RawMissionItem(1, 2, 31010, param1=0, param2=-0.5), R.INVALID_PARAM2),
    (RawMissionItem(1, 2, 187, param3=1.2), R.INVALID_PARAM3),
    (RawMissionItem(1, 2, 187, param4=-3.0), R.INVALID_PARAM4),
    (RawMissionItem(1, 3, 16, x=91.0, y=_LON, z=2), R.INVALID_PARAM5_X),
    (RawMissionItem(1, 3, 16, x=_LAT, y=-181.0, z=2), R.INVALID_PARAM6_Y),
    (RawMissionItem(1, 3, 16, x=_LAT, y=_LON, z=45.0), R.INVALID_PARAM7),
    (RawMissionItem(1, 2, 177, param1=7, param2=1), R.INVALID_PARAM1),  # jump beyond count 3
]


@pytest.mark.parametrize("bad, expected", REJECTED_ITEMS, ids=[r[1].name for r in REJECTED_ITEMS])
@pytest.mark.parametrize("legacy", [False, True], ids=["ITEM_INT", "ITEM"])
def test_rejected_item_ends_upload_and_keeps_old_mission(vehicle, bad, expected, legacy) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    old = proto.mission
    items = [RawMissionItem(0, 3, 22, z=2.0), bad, RawMissionItem(2, 2, 20)]
    assert_request(gcs.count(3), 0)
    assert_request(gcs.item(items[0], legacy=legacy), 1)
    assert_ack(gcs.item(items[1], legacy=legacy), expected)
    assert proto.mission is old and len(accepted) == 1
    assert proto.last_rejection.result == expected and proto.last_rejection.seq == 1
    assert gcs.item(items[2], legacy=legacy) == []  # transfer is over: later items are ignored
    assert proto.stats.uploads_rejected == 1


def test_out_of_order_items_rerequest_then_invalid_sequence(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    items = square_mission()
    assert_request(gcs.count(len(items)), 0)
    assert_request(gcs.item(items[0]), 1)
    # a skipped item: the expected seq is re-requested each time, max_retries times
    for _ in range(CONFIG.max_retries):
        assert_request(gcs.item(items[3]), 1)
    assert_ack(gcs.item(items[3]), R.INVALID_SEQUENCE)
    assert proto.mission.count == 0 and not proto.upload_in_progress
    assert proto.stats.sequence_errors == CONFIG.max_retries + 1


def test_out_of_order_then_recovery(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    items = square_mission()
    gcs.count(len(items))
    gcs.item(items[0])
    assert_request(gcs.item(items[2]), 1)
    assert_request(gcs.item(items[1]), 2)  # the right item after a wrong one: progress resumes
    for seq in range(2, len(items) - 1):
        assert_request(gcs.item(items[seq]), seq + 1)
    assert_ack(gcs.item(items[-1]), R.ACCEPTED)


def test_duplicate_item_is_ignored(vehicle) -> None:
    # A repeated request crosses the answer: the GCS sends item 0 twice. The duplicate
    # gets no reply (answering it would keep a second request in flight for ever).
    proto, gcs, _, _ = vehicle
    items = square_mission()
    gcs.count(len(items))
    assert_request(gcs.item(items[0]), 1)
    assert gcs.item(items[0]) == []
    assert proto.stats.duplicate_items == 1
    assert_request(gcs.item(items[1]), 2)


def test_item_timeouts_rerequest_then_cancel(vehicle) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    old = proto.mission
    t0 = gcs.now_s
    assert_request(gcs.count(3), 0)
    assert gcs.poll(0.2) == []  # before the 0.25 s item timeout: nothing
    for k in range(1, CONFIG.max_retries + 1):
        gcs.now_s = t0 + k * CONFIG.item_timeout_s
        assert_request(gcs.poll(), 0)
    gcs.now_s = t0 + (CONFIG.max_retries + 1) * CONFIG.item_timeout_s - 1e-3
    assert gcs.poll() == []
    gcs.now_s = t0 + (CONFIG.max_retries + 1) * CONFIG.item_timeout_s  # 1.5 s of silence
    assert_ack(gcs.poll(), R.OPERATION_CANCELLED)
    assert proto.mission is old and len(accepted) == 1 and not proto.upload_in_progress
    assert proto.stats.item_timeouts == CONFIG.max_retries and proto.stats.uploads_abandoned == 1
    assert proto.last_rejection.result == R.OPERATION_CANCELLED
    assert gcs.poll(10.0) == []  # nothing more once abandoned


def test_lost_item_recovered_by_timeout(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    items = square_mission()
    gcs.count(len(items))
    gcs.item(items[0])  # → request 1, whose answer is "lost"
    assert_request(gcs.poll(0.3), 1)
    for seq in range(1, len(items) - 1):
        assert_request(gcs.item(items[seq]), seq + 1)
        gcs.now_s += 0.2  # slow link, but each item comes before the timeout
        assert gcs.poll() == []
    assert_ack(gcs.item(items[-1]), R.ACCEPTED)
    assert proto.stats.item_timeouts == 1


def test_timeout_budget_is_per_item(vehicle) -> None:
    # 4 timeouts on item 0, then 4 on item 1: never 5 in a row, so the upload survives.
    proto, gcs, _, _ = vehicle
    items = [RawMissionItem(0, 3, 22, z=2.0), RawMissionItem(1, 2, 20)]
    gcs.count(2)
    for _ in range(4):
        assert_request(gcs.poll(0.25), 0)
    gcs.item(items[0])
    for _ in range(4):
        assert_request(gcs.poll(0.25), 1)
    assert_ack(gcs.item(items[1]), R.ACCEPTED)


def test_repeated_count_resends_first_request(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    items = square_mission()
    assert_request(gcs.count(len(items)), 0)
    assert_request(gcs.count(len(items)), 0)  # our request was lost; GCS repeats COUNT
    assert proto.stats.uploads_restarted == 0
    gcs.item(items[0])
    assert_request(gcs.count(2), 0)  # a new COUNT after progress restarts the upload
    assert proto.stats.uploads_restarted == 1
    gcs.item(RawMissionItem(0, 3, 22, z=2.0))
    assert_ack(gcs.item(RawMissionItem(1, 2, 20)), R.ACCEPTED)
    assert proto.mission.count == 2


def test_second_gcs_is_denied_while_busy(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    other = Gcs(proto, gcs.vehicle_mav, sysid=254, compid=190)
    other.now_s = gcs.now_s
    items = square_mission()
    gcs.count(len(items))
    replies = other.count(2)
    assert len(replies) == 1 and replies[0].type == R.DENIED and replies[0].target_system == 254
    assert other.item(RawMissionItem(0, 2, 20)) == []  # the other GCS's items are ignored
    assert proto.stats.uploads_denied_busy == 1
    # the first GCS carries on (its repeated COUNT just re-sends request 0)
    assert_ack(gcs.upload(items), R.ACCEPTED)


def test_gcs_cancel_keeps_old_mission(vehicle) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    old = proto.mission
    gcs.count(3)
    gcs.item(RawMissionItem(0, 3, 22, z=2.0))
    assert gcs.ack(R.OPERATION_CANCELLED) == []
    assert proto.mission is old and not proto.upload_in_progress and len(accepted) == 1
    assert proto.stats.uploads_cancelled_by_gcs == 1
    assert gcs.poll(5.0) == []  # no timers left running


def test_lost_final_ack_is_repeated(vehicle) -> None:
    proto, gcs, accepted, _ = vehicle
    items = square_mission()
    assert_ack(gcs.upload(items), R.ACCEPTED)
    gcs.now_s += 1.0
    assert_ack(gcs.item(items[-1]), R.ACCEPTED)  # GCS missed the ACK and repeats the last item
    assert len(accepted) == 1 and proto.stats.acks_repeated == 1
    gcs.now_s += CONFIG.ack_repeat_window_s
    assert gcs.item(items[-1]) == []  # too late: ignored


# --------------------------------------------------------------------------------------
# download
# --------------------------------------------------------------------------------------
def test_download_round_trip(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    items = square_mission()
    gcs.upload(items)
    assert proto.set_current(3)
    got = gcs.download()
    assert len(got) == len(items)
    for msg, raw, stored in zip(got, items, proto.mission.raw_items, strict=True):
        assert (msg.target_system, msg.target_component) == (GCS_SYS, GCS_COMP)
        # what was uploaded as ITEM_INT comes back bit-for-bit (same_as: NaN == NaN) ...
        back = raw_item_from_message(msg)
        assert back.same_as(RawMissionItem(**{**stored.__dict__, "current": int(raw.seq == 3)}))
        if raw.frame == 3 and math.isfinite(raw.x):
            assert (msg.x, msg.y) == (round(raw.x * 1e7), round(raw.y * 1e7))  # degE7
    # ... except NaN x/y, which have no int32 form: the GCS already sent 0 for them
    assert (proto.mission.raw_items[0].x, proto.mission.raw_items[0].y) == (0.0, 0.0)
    assert [m.current for m in got] == [int(i == 3) for i in range(len(items))]
    assert proto.stats.downloads_completed == 1 and not proto.download_in_progress


def test_legacy_request_answered_with_item_int(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    gcs.upload(square_mission())
    gcs.request_list()
    (msg,) = gcs.request(1, legacy=True)
    assert msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 1


def test_download_of_empty_mission_and_bad_seq(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    (count,) = gcs.request_list()
    assert count.count == 0 and not proto.download_in_progress
    assert_ack(gcs.request(0), R.INVALID_SEQUENCE)
    gcs.upload(square_mission())
    gcs.request_list()
    assert_ack(gcs.request(99), R.INVALID_SEQUENCE)
    assert proto.stats.bad_requests == 2


def test_download_times_out_quietly_and_still_serves(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    gcs.upload(square_mission())
    gcs.request_list()
    assert proto.download_in_progress
    assert gcs.poll(CONFIG.download_timeout_s) == []
    assert not proto.download_in_progress and proto.stats.downloads_timed_out == 1
    (msg,) = gcs.request(2)  # a slow client is still served
    assert msg.seq == 2


def test_download_during_upload_by_other_gcs_reads_old_mission(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    gcs.upload(square_mission())
    other = Gcs(proto, gcs.vehicle_mav, sysid=254, compid=190)
    gcs.count(2)
    gcs.item(RawMissionItem(0, 2, 20))
    (count,) = other.request_list()
    assert count.count == len(square_mission()) and count.target_system == 254
    assert proto.upload_in_progress  # the first GCS's upload is not disturbed


# --------------------------------------------------------------------------------------
# fence / rally, clear, set current
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("mission_type", [1, 2])
def test_fence_and_rally_are_answered_cleanly(vehicle, mission_type: int) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    (count,) = gcs.request_list(mission_type)
    assert (count.get_type(), count.count, count.mission_type) == ("MISSION_COUNT", 0, mission_type)
    assert_ack(gcs.count(0, mission_type), R.ACCEPTED, mission_type)
    assert_ack(gcs.count(3, mission_type), R.UNSUPPORTED, mission_type)
    assert_ack(gcs.clear_all(mission_type), R.ACCEPTED, mission_type)
    assert_ack(gcs.request(0, mission_type=mission_type), R.INVALID_SEQUENCE, mission_type)
    assert proto.mission.count == len(square_mission()) and len(accepted) == 1  # mission untouched


@pytest.mark.parametrize("mission_type", [0, 255])
def test_clear_all(vehicle, mission_type: int) -> None:
    proto, gcs, accepted, _ = vehicle
    gcs.upload(square_mission())
    assert_ack(gcs.clear_all(mission_type), R.ACCEPTED, mission_type)
    assert proto.mission.count == 0 and accepted[-1].count == 0
    assert proto.stats.clears == 1


def test_set_current(vehicle) -> None:
    proto, gcs, _, current = vehicle
    gcs.upload(square_mission())
    (mc,) = gcs.set_current(4)
    assert mc.get_type() == "MISSION_CURRENT" and (mc.seq, mc.total) == (4, len(square_mission()))
    assert proto.current_seq == 4 and current == [4]
    (mc,) = gcs.set_current(99)  # invalid: answered with the unchanged current item
    assert mc.seq == 4 and proto.stats.set_current_rejected == 1 and current == [4]
    assert proto.set_current(2) and proto.current_seq == 2
    assert not proto.set_current(-1) and not proto.set_current(len(square_mission()))
    assert proto.set_current(5, notify=False) and current == [4, 2]
    gcs.upload(square_mission())
    assert proto.current_seq == 0  # a new mission starts at its first item


def test_mission_current_and_item_reached_builders(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    (empty,) = gcs._to_gcs([proto.mission_current_message()])
    assert (empty.seq, empty.total, empty.mission_state) == (0, TOTAL_NO_MISSION, MissionState.NO_MISSION)
    gcs.upload(square_mission())
    proto.set_current(3)
    (mc,) = gcs._to_gcs([proto.mission_current_message(MissionState.ACTIVE, 1)])
    assert (mc.seq, mc.total, mc.mission_state, mc.mission_mode) == (3, 10, MissionState.ACTIVE, 1)
    (reached,) = gcs._to_gcs([proto.mission_item_reached_message(3)])
    assert reached.get_type() == "MISSION_ITEM_REACHED" and reached.seq == 3
    assert build_mission_item_reached(gcs.vehicle_mav, 7).seq == 7


# --------------------------------------------------------------------------------------
# addressing
# --------------------------------------------------------------------------------------
def test_messages_for_other_vehicles_are_ignored(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    assert gcs.count(2, target=(2, 1)) == []   # another system
    assert gcs.count(2, target=(1, 5)) == []   # another component of ours
    assert proto.stats.ignored_messages == 2 and not proto.upload_in_progress
    assert_request(gcs.count(2, target=(0, 0)), 0)   # broadcast
    assert_request(gcs.count(2, target=(1, 190)), 0)  # MAV_COMP_ID_MISSIONPLANNER, as PX4


def test_unrelated_messages_are_ignored(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    assert gcs.send(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0)) == []
    assert proto.stats.ignored_messages == 0


def test_nan_params_survive_upload_and_download(vehicle) -> None:
    proto, gcs, _, _ = vehicle
    items = [RawMissionItem(0, 2, 187, param1=0.5, param2=float("nan"), param3=float("nan"), param4=-0.5)]
    assert_ack(gcs.upload(items), R.ACCEPTED)
    (msg,) = gcs.download()
    assert msg.param1 == 0.5 and math.isnan(msg.param2) and math.isnan(msg.param3)


def test_shipped_ack_repeat_window_outlasts_the_ground_stations_retries() -> None:
    # a lost final ACK: foldquad-gcs repeats its last item every mission_timeout_s, up to
    # mission_retries times; the vehicle must still re-ACK the last of those repeats
    from firmware_model.mission.settings import load_mission_settings
    from foldquad.gcs.client import LinkTiming
    window = load_mission_settings().protocol.ack_repeat_window_s
    t = LinkTiming()
    assert window > t.mission_timeout_s * (t.mission_retries + 1)
