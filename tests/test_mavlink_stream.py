"""MAVLink 2 framing and TCP transport: equivalence with pymavlink, resync, counters.

The framer's own behaviour (what a plain pymavlink parser would not pass: counted and
classified garbage, resync inside a corrupt frame's claimed span, partial frames at any
split point, CRC_EXTRA checked per message) is tested below; its speed against
pymavlink's pack/parse is a benchmark (``foldquad bench hotpaths``), not a timed test.
"""

from __future__ import annotations

import os
import socket
import threading
import time

import numpy as np
import pytest

from foldquad_core.hil import codec as hc
from foldquad_core.hil.stream import (LinkClosedError, MavlinkFramer, MavlinkStream, WireRecord, accept,
                                     connect_with_retry, hil_port, listen)
from foldquad_core.geo import HomePosition
from foldquad_core.messages import ActuatorCommand, ImuSample, StateEstimate
from foldquad_core.mavlink2 import mavlink2

SCALING = hc.HilLinkScaling((0.5, 0.5, 0.25), 24.0)
HOME = HomePosition(47.397742, 8.545594, 488.0)


def sample_messages(time_us: int = 1_000_000) -> list:
    """One SITL tick's worth of messages plus a reply and a string-bearing message."""
    imu = ImuSample(time_us, np.array([0.1, 0.2, -9.8]), np.array([0.01, 0.02, 0.03]), 1013.2, 2.0)
    est = StateEstimate(time_us, np.array([0.1, 0.2, -2.0]), np.array([0.3, 0.0, -0.1]),
                        np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]))
    gt = hc.GroundTruth(time_us, est.position_ned_m, est.velocity_ned_m_s, est.quaternion_wxyz,
                        est.angular_velocity_frd_rad_s, np.array([0.0, 0.0, -9.8]))
    status = hc.ActuatorStatus(time_us, np.full(4, 2.45), np.full(4, 0.785))
    cmd = ActuatorCommand(time_us, np.array([0.01, -0.02, 0.0]), 9.8, np.full(4, 0.785))
    return [hc.encode_heartbeat(), hc.encode_odometry(est), hc.encode_actuator_status(status),
            hc.encode_ground_truth(gt, HOME), hc.encode_hil_sensor(imu),
            hc.encode_actuator_controls(cmd, SCALING),
            mavlink2.MAVLink_statustext_message(mavlink2.MAV_SEVERITY_INFO, b"formation T", 0, 0)]


@pytest.fixture
def tcp_pair():
    """A real loopback TCP connection: (server-side socket, client-side socket)."""
    server = listen("127.0.0.1", 0)
    port = server.getsockname()[1]
    client = connect_with_retry("127.0.0.1", port, timeout_s=2.0)
    conn = accept(server, timeout_s=2.0)
    server.close()
    yield conn, client
    conn.close()
    client.close()


# ======================================================================================
# Framer ≡ pymavlink
# ======================================================================================
def test_encode_is_byte_identical_to_pymavlink():
    framer = MavlinkFramer(src_system=1, src_component=25)
    mav = mavlink2.MAVLink(None, 1, 25)
    for msg in sample_messages() * 40:  # > 256 frames: sequence numbers wrap the same way
        assert framer.encode(msg) == msg.pack(mav), msg.get_type()
        mav.seq = (mav.seq + 1) % 256


def test_decode_matches_pymavlink_parser_field_for_field():
    mav = mavlink2.MAVLink(None, 7, 42)
    stream = b"".join(m.pack(mav) for m in sample_messages())
    ours = MavlinkFramer().feed(stream)
    ref = mavlink2.MAVLink(None).parse_buffer(stream)
    assert [m.get_type() for m in ours] == [m.get_type() for m in ref]
    for a, b in zip(ours, ref):
        assert a.to_dict() == b.to_dict() or a.get_type() == "ODOMETRY"  # NaN != NaN, below
        assert (a.get_seq(), a.get_srcSystem(), a.get_srcComponent(), a.get_msgId(), a.get_crc()) == \
               (b.get_seq(), b.get_srcSystem(), b.get_srcComponent(), b.get_msgId(), b.get_crc())
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    odo = next(m for m in ours if m.get_type() == "ODOMETRY")
    assert np.isnan(odo.pose_covariance[0]) and odo.x == pytest.approx(0.1)
    assert next(m for m in ours if m.get_type() == "STATUSTEXT").text == "formation T"


def test_pymavlink_parses_what_the_framer_encodes():
    framer = MavlinkFramer(1, 1)
    stream = framer.encode_many(sample_messages())
    ref = mavlink2.MAVLink(None).parse_buffer(stream)
    assert [m.get_type() for m in ref] == [m.get_type() for m in sample_messages()]


def test_signed_frames_are_accepted_with_signature_skipped():
    mav = mavlink2.MAVLink(None, 1, 1)
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    frame = hc.encode_heartbeat().pack(mav)
    framer = MavlinkFramer()
    out = framer.feed(frame + frame)
    assert len(out) == 2 and framer.stats().bytes_skipped == 0


# ======================================================================================
# Garbage, corruption, truncation
# ======================================================================================
def frames(n: int = 6) -> list[bytes]:
    framer = MavlinkFramer()
    msgs = sample_messages()
    return [framer.encode(msgs[k % 5]) for k in range(n)]


def test_random_garbage_is_skipped_and_counted():
    rng = np.random.default_rng(12345)
    garbage = bytearray(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    garbage[::37] = b"\xfd" * len(garbage[::37])  # plenty of false start markers
    f = frames(4)
    stream = f[0] + bytes(garbage[:1500]) + f[1] + f[2] + bytes(garbage[1500:]) + f[3]
    framer = MavlinkFramer()
    out = framer.feed(stream)
    assert [m.get_type() for m in out] == [m.get_type() for m in MavlinkFramer().feed(b"".join(f))]
    assert framer.stats().bytes_skipped == len(garbage)
    assert framer.stats().messages_received == 4


def test_bad_crc_frame_is_counted_and_stream_carries_on():
    f = frames(3)
    bad = bytearray(f[1])
    bad[15] ^= 0x55
    framer = MavlinkFramer()
    out = framer.feed(f[0] + bytes(bad) + f[2])
    s = framer.stats()
    assert len(out) == 2
    assert (s.crc_errors, s.truncated, s.bytes_skipped) == (1, 0, len(bad))


def test_corrupt_length_byte_does_not_swallow_following_frames():
    # pymavlink trusts the length byte and eats the next frames; the framer resyncs
    f = frames(4)
    bad = bytearray(f[1])
    bad[1] = min(bad[1] + 40, 255)  # claims a longer payload than was sent
    stream = f[0] + bytes(bad) + f[2] + f[3]
    out = MavlinkFramer().feed(stream)
    assert len(out) == 3
    ref = mavlink2.MAVLink(None)
    ref.robust_parsing = True
    assert sum(m.get_type() != "BAD_DATA" for m in ref.parse_buffer(stream)) < 3


def test_truncated_frame_followed_by_good_frame_is_counted_as_truncated(tcp_pair):
    a, b = tcp_pair
    f = frames(3)
    rx = MavlinkStream(b)
    a.sendall(f[0] + f[1][:20] + f[2])
    got = collect(rx, 2)
    s = rx.stats()
    assert len(got) == 2
    assert (s.truncated, s.crc_errors, s.bytes_skipped) == (1, 0, 20)


def test_incomplete_bad_frame_does_not_hang_lockstep(tcp_pair):
    # GIVEN a corrupt header claiming more bytes than will ever come, then a complete good
    # HIL_SENSOR, then silence (the sender waits for the reply, as in lockstep)
    a, b = tcp_pair
    framer = MavlinkFramer()
    odo = bytearray(framer.encode(sample_messages()[1]))
    sensor = framer.encode(sample_messages()[4])
    odo[1] = 230  # ODOMETRY's full payload is 233 bytes, so the header looks plausible
    a.sendall(bytes(odo[:60]) + sensor)
    rx = MavlinkStream(b)
    # THEN the HIL_SENSOR is delivered without waiting for more bytes
    got = rx.recv_messages(1.0)
    assert [m.get_type() for m in got] == ["HIL_SENSOR"]
    assert rx.stats().truncated == 1


def test_stream_cut_mid_frame_counts_truncated_then_reports_closed(tcp_pair):
    a, b = tcp_pair
    f = frames(2)
    a.sendall(f[0] + f[1][:25])
    a.close()
    rx = MavlinkStream(b)
    got = collect(rx, 1)
    assert len(got) == 1
    with pytest.raises(LinkClosedError):
        rx.recv_messages(1.0)
    assert rx.stats().truncated == 1 and rx.stats().bytes_skipped == 25


def test_byte_by_byte_delivery_decodes_everything(tcp_pair):
    a, b = tcp_pair
    stream = b"".join(frames(5))
    rx = MavlinkStream(b)
    received = []
    for k in range(len(stream)):
        a.send(stream[k:k + 1])
        received += rx.recv_messages(0.0)
    received += collect(rx, 5 - len(received))
    assert len(received) == 5 and rx.stats().bytes_skipped == 0


def test_unexpected_types_are_counted_and_dropped(tcp_pair):
    a, b = tcp_pair
    tx = MavlinkStream(a)
    rx = MavlinkStream(b, expected_msg_ids={mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
    tx.send(*sample_messages())
    got = collect(rx, 1)
    time.sleep(0.05)
    got += rx.recv_messages(0.0)
    assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS"]
    assert rx.stats().unexpected_type == 6 and rx.stats().messages_received == 7


def collect(stream: MavlinkStream, n: int, timeout_s: float = 2.0) -> list:
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += stream.recv_messages(0.2)
    return out


# ======================================================================================
# Transport behaviour
# ======================================================================================
class CountingSocket:
    """Delegates to a real socket and counts ``send`` calls (system calls on the wire)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self.send_calls = 0

    def send(self, data) -> int:
        self.send_calls += 1
        return self._sock.send(data)

    def __getattr__(self, name):
        return getattr(self._sock, name)


def test_one_send_call_per_tick_and_nodelay(tcp_pair):
    a, b = tcp_pair
    counting = CountingSocket(a)
    tx = MavlinkStream(counting)
    assert a.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
    msgs = sample_messages()[:5]
    n_bytes = tx.send(*msgs)
    assert counting.send_calls == 1
    assert n_bytes == len(MavlinkFramer().encode_many(msgs))
    got = collect(MavlinkStream(b), 5)
    assert [m.get_type() for m in got] == [m.get_type() for m in msgs]
    assert tx.stats().messages_sent == 5 and tx.stats().bytes_sent == n_bytes


def test_prepared_frames_go_out_as_a_send_would_and_a_discard_gives_their_numbers_back(tcp_pair):
    # GIVEN a stream that sends one batch, prepares the next (the SITL frames tick k+1 while the
    # controller computes), sends it, then prepares one more that is never sent
    a, b = tcp_pair
    counting = CountingSocket(a)
    tx = MavlinkStream(counting)
    msgs = sample_messages()[:5]
    tx.send(*msgs)
    prepared = tx.prepare(*msgs)
    assert counting.send_calls == 1                      # framing writes nothing
    n = tx.send_prepared(prepared)
    assert counting.send_calls == 2 and n == len(prepared.data)
    dropped = tx.prepare(*msgs[:3])
    tx.discard_prepared(dropped)
    tx.send(msgs[0])
    # THEN the wire carries 11 frames numbered 0..10: the prepared batch in its place, and the
    # frame after the discarded batch numbered as if it had never been made
    got = collect(MavlinkStream(b), 11)
    assert [m.get_seq() for m in got] == list(range(11))
    assert [m.get_type() for m in got] == [m.get_type() for m in msgs + msgs + msgs[:1]]
    # the prepared batch is byte for byte what a plain send of it would have been (sequence numbers
    # 5..9), and the counters hold what went out, not the discarded frames
    ref = MavlinkFramer()
    ref.encode_many(msgs)
    assert prepared.data == ref.encode_many(msgs)
    st = tx.stats()
    assert (st.messages_sent, st.bytes_sent) == (11, 2 * len(prepared.data) + len(ref.encode(msgs[0])))


def test_prepared_frames_refuse_to_go_out_after_something_else_was_framed(tcp_pair):
    # their sequence numbers would no longer follow on: an error, not a silent out-of-order stream
    tx = MavlinkStream(tcp_pair[0], name="sitl")
    prepared = tx.prepare(*sample_messages()[:2])
    tx.send(hc.encode_heartbeat())
    with pytest.raises(RuntimeError, match=r"sitl: cannot send prepared frames: 1 message\(s\) were framed after them"):
        tx.send_prepared(prepared)
    with pytest.raises(RuntimeError, match="cannot discard prepared frames"):
        tx.discard_prepared(prepared)


@pytest.mark.parametrize("drain_s, goodbye_arrives", [(1.0, True), (0.0, False)])
def test_a_goodbye_survives_a_close_with_unread_data_only_when_the_close_drains(tcp_pair, drain_s, goodbye_arrives):
    # GIVEN real time: the controller's replies sit unread at the SITL, and the controller is 200 kB
    # (a few hundred ticks) behind reading the SITL's batches when the SITL says goodbye and closes
    sitl_sock, fc_sock = tcp_pair
    fc_sock.sendall(b"\x00" * 1000)
    sitl = MavlinkStream(sitl_sock, name="sitl")
    backlog = b"\x00" * 200_000    # not frames: the framer skips them (counted), the goodbye follows

    def say_goodbye():
        sitl._write(backlog)
        sitl.send(hc.encode_heartbeat(system_status=mavlink2.MAV_STATE_POWEROFF))
        sitl.close(drain_s)
    t = threading.Thread(target=say_goodbye)
    t.start()
    time.sleep(0.2)                 # the controller is late: the SITL has closed (or is draining)
    # WHEN the controller reads everything it is sent
    fc = MavlinkStream(fc_sock, name="fc")
    got, closed_by = [], None
    try:
        while True:
            got += fc.recv_messages(2.0)
    except LinkClosedError as exc:
        closed_by = str(exc)
    fc.close()
    t.join(5.0)
    goodbyes = [m for m in got if m.get_type() == "HEARTBEAT" and m.system_status == mavlink2.MAV_STATE_POWEROFF]
    # THEN a draining close lets the goodbye arrive, then EOF; a plain close answers the unread
    # replies with a reset (Linux), which drops the part of the backlog still in flight and the
    # goodbye behind it: what made a controller behind in real time exit 4
    assert (len(goodbyes) == 1) is goodbye_arrives, (len(got), fc.stats().bytes_skipped, closed_by)
    assert closed_by is not None and "closed by peer" in closed_by
    if goodbye_arrives:
        assert fc.stats().bytes_skipped == len(backlog)   # every byte arrived
        assert not t.is_alive()                           # the drain ended at the controller's EOF


def test_recv_timeout_returns_empty_list_after_timeout(tcp_pair):
    _, b = tcp_pair
    rx = MavlinkStream(b)
    t0 = time.monotonic()
    assert rx.recv_messages(0.15) == []
    # select() may wake a little early or late on a loaded machine
    assert 0.1 <= time.monotonic() - t0 < 1.0


def test_spinning_receive_gets_data_sent_during_the_spin(tcp_pair):
    a, b = tcp_pair
    rx = MavlinkStream(b, spin_s=0.5)
    timer = threading.Timer(0.05, lambda: a.sendall(frames(1)[0]))
    timer.start()
    t0 = time.monotonic()
    got = rx.recv_messages(2.0)
    timer.join()
    assert len(got) == 1 and time.monotonic() - t0 < 0.5  # returned on arrival, not at spin end
    assert rx.recv_messages(0.05) == []  # a spin shorter than the timeout then sleeps
    with socket.socket() as unused, pytest.raises(ValueError, match="spin_s"):
        MavlinkStream(unused, spin_s=-1.0)


def test_a_spin_that_loses_the_cpu_sleeps_in_select_for_the_rest_of_the_wait(tcp_pair, monkeypatch):
    # GIVEN a machine where every yield of the receive spin hands the CPU to another process for
    # 2 ms (a time slice's worth; an uncontended turn takes ~2.5 us, the limit is 100 us)
    import foldquad_core.hil.stream as stream_module
    yields = []
    monkeypatch.setattr(stream_module.os, "sched_yield", lambda: yields.append(1) or time.sleep(0.002))
    a, b = tcp_pair
    rx = MavlinkStream(b, spin_s=1.0)
    timer = threading.Timer(0.2, lambda: a.sendall(frames(1)[0]))
    timer.start()
    t0 = time.monotonic()
    # WHEN it waits for a frame that comes 0.2 s later
    got = rx.recv_messages(2.0)
    timer.join()
    # THEN the first lost turn ends the spin (one yield, not the ~90 of 2 ms each that fit in the
    # 0.2 s), the wait sleeps in select, the frame still returns on arrival, and it is counted
    assert len(got) == 1 and time.monotonic() - t0 < 1.0
    assert len(yields) == 1
    assert rx.spin_yields_lost == 1


def test_a_turn_of_a_vm_hiccup_keeps_the_spin(tcp_pair, monkeypatch):
    # GIVEN a clock on which every turn of the receive spin takes 50 us: longer than an uncontended
    # turn (~2.5 us), far shorter than a time slice lost to another process (ms), what this VM's own
    # hiccups cost (10-20 % of a quiet flight's waits had such a turn)
    import types

    import foldquad_core.hil.stream as stream_module
    fake = {"t": 1000.0}

    def monotonic() -> float:
        fake["t"] += 50e-6          # one reading a turn (and one before the spin)
        return fake["t"]
    monkeypatch.setattr(stream_module, "time", types.SimpleNamespace(monotonic=monotonic,
                                                                     perf_counter=time.perf_counter))
    yields = []
    real_yield = os.sched_yield
    monkeypatch.setattr(stream_module.os, "sched_yield", lambda: yields.append(1) or real_yield())
    a, b = tcp_pair
    rx = MavlinkStream(b, spin_s=1.0)
    timer = threading.Timer(0.05, lambda: a.sendall(frames(1)[0]))
    timer.start()
    # WHEN it waits for a frame that comes 50 ms later (real time)
    got = rx.recv_messages(30.0)
    timer.join()
    # THEN it kept spinning through those turns (with the 30 us limit of before the first one
    # ended the spin: one yield) and nothing was counted as lost
    assert len(got) == 1 and len(yields) > 10 and rx.spin_yields_lost == 0


def test_a_burst_larger_than_one_receive_buffer_arrives_whole(tcp_pair):
    # GIVEN 3000 frames sent at once (~150 kB: more than the stream's 64 KiB receive buffer,
    # which each read reuses)
    a, b = tcp_pair
    sent = frames(3000)
    rx = MavlinkStream(b)
    sender = threading.Thread(target=a.sendall, args=(b"".join(sent),))
    sender.start()
    # WHEN they are received
    got = []
    while len(got) < len(sent):
        more = rx.recv_messages(2.0)
        assert more, f"stalled after {len(got)} messages"
        got.extend(more)
    sender.join()
    # THEN every frame came through intact and in order (none torn at a buffer boundary)
    assert len(got) == 3000 and rx.stats().bytes_skipped == 0 and rx.stats().crc_errors == 0
    assert [bytes(m.get_msgbuf()) for m in got] == sent


def test_send_to_closed_peer_raises_link_closed(tcp_pair):
    a, b = tcp_pair
    tx = MavlinkStream(a, send_timeout_s=1.0)
    b.close()
    with pytest.raises(LinkClosedError):
        for _ in range(200):  # the first sends may still land in the kernel buffer
            tx.send(hc.encode_heartbeat())
            time.sleep(0.005)


def test_connect_with_retry_waits_for_a_late_server():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    holder: dict = {}

    def late_server() -> None:
        time.sleep(0.3)
        srv = listen("127.0.0.1", port)
        holder["conn"] = accept(srv, 3.0)
        srv.close()

    t = threading.Thread(target=late_server)
    t.start()
    sock = connect_with_retry("127.0.0.1", port, timeout_s=3.0, retry_interval_s=0.02)
    t.join()
    assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
    sock.close()
    holder["conn"].close()


def test_connect_and_accept_timeouts_name_the_address():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with pytest.raises(TimeoutError, match=f"127.0.0.1:{port}"):
        connect_with_retry("127.0.0.1", port, timeout_s=0.2)
    srv = listen("127.0.0.1", 0)
    with pytest.raises(TimeoutError, match="127.0.0.1:"):
        accept(srv, 0.05)
    with pytest.raises(OSError, match="cannot listen on 127.0.0.1"):
        listen("127.0.0.1", srv.getsockname()[1])
    srv.close()


def test_hil_port_per_instance():
    assert (hil_port(0), hil_port(3)) == (4560, 4563)
    with pytest.raises(ValueError):
        hil_port(-1)


# ======================================================================================
# The framer's own behaviour
# ======================================================================================
def test_partial_frames_at_every_split_point_decode_once_and_in_order():
    # GIVEN two frames, WHEN the stream is cut at every byte offset into two feeds,
    # THEN nothing is returned before a frame is complete, each frame exactly once,
    # and no byte is counted as skipped
    f = frames(2)
    stream = f[0] + f[1]
    for cut in range(1, len(stream)):
        framer = MavlinkFramer()
        first = framer.feed(stream[:cut])
        assert len(first) == (1 if cut >= len(f[0]) else 0) + (1 if cut == len(stream) else 0), cut
        second = framer.feed(stream[cut:])
        assert [m.get_msgbuf() for m in first + second] == [bytes(x) for x in f], cut
        s = framer.stats()
        assert (s.messages_received, s.bytes_skipped, s.crc_errors, s.truncated) == (2, 0, 0, 0), cut


def test_crc_extra_is_checked_per_message():
    # GIVEN a frame whose X.25 CRC is right over header + payload but computed without the
    # message's CRC_EXTRA byte (a peer with another dialect definition)
    from foldquad_core.hil.stream import _CRC_INIT, _crc16
    good = bytearray(frames(1)[0])
    plen = good[1]
    crc = _crc16(bytes(good[1:10 + plen]), _CRC_INIT)
    bad = bytes(good[:10 + plen]) + bytes((crc & 0xFF, crc >> 8))
    framer = MavlinkFramer()
    # THEN it is rejected and counted as a CRC error, and the good copy after it passes
    out = framer.feed(bad + bytes(good))
    s = framer.stats()
    assert [m.get_msgbuf() for m in out] == [bytes(good)]
    assert (s.crc_errors, s.truncated, s.bytes_skipped) == (1, 0, len(bad))


def test_false_start_marker_right_before_a_frame_resyncs_without_losing_it():
    # GIVEN a stray 0xFD whose "header" would swallow the next real frame (plausible
    # length byte and id: a HIL_SENSOR header with a payload length of 40)
    f = frames(5)
    sensor = MavlinkFramer().encode(sample_messages()[4])
    stray = sensor[:10]                         # a header, and no payload
    stream = f[0] + stray + f[1] + f[2]
    framer = MavlinkFramer()
    out = framer.feed(stream)
    # THEN the frames after it are all delivered; the 10 stray bytes are skipped and counted
    # as one truncated frame (a good frame starts inside its claimed length)
    assert [m.get_msgbuf() for m in out] == [bytes(x) for x in (f[0], f[1], f[2])]
    s = framer.stats()
    assert (s.bytes_skipped, s.truncated, s.crc_errors) == (10, 1, 0)


def test_finish_counts_an_incomplete_frame_at_the_end():
    f = frames(2)
    framer = MavlinkFramer()
    assert len(framer.feed(f[0] + f[1][:15])) == 1
    framer.finish()
    s = framer.stats()
    assert (s.truncated, s.bytes_skipped, s.messages_received) == (1, 15, 1)


def test_sequence_numbers_and_ids_are_the_framers_own():
    # the framer numbers its frames itself (0..255, wrapping) with its own system/component
    framer = MavlinkFramer(src_system=42, src_component=7)
    msgs = sample_messages()[:6]
    decoded = MavlinkFramer().feed(b"".join(framer.encode(msgs[k % 6]) for k in range(300)))
    assert [m.get_seq() for m in decoded] == [k % 256 for k in range(300)]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in decoded} == {(42, 7)}
    with pytest.raises(TypeError, match="not a message of the common dialect"):
        framer.encode(object())


# ======================================================================================
# Transport speed (a TCP_NODELAY regression is a 280x slowdown, not a benchmark figure)
# ======================================================================================
def test_lockstep_round_trips_over_loopback_are_fast(tcp_pair):
    # A tick = 4 SITL messages in one send, one HIL_ACTUATOR_CONTROLS back. Measured
    # ≈ 7000 ticks/s for the link alone (two processes); one process playing both ends
    # here. Nagle/delayed-ACK (no TCP_NODELAY) would give ~25 ticks/s; the 1000 ticks/s
    # floor (10× real time at 100 Hz) catches that without being flaky under load.
    a, b = tcp_pair
    sitl = MavlinkStream(a, src_component=25, expected_msg_ids={93})
    fc = MavlinkStream(b, expected_msg_ids={107, 331, 375, 115})
    msgs = sample_messages()[1:5]
    reply = sample_messages()[5]
    ticks = 300
    t0 = time.perf_counter()
    for _ in range(ticks):
        sitl.send(*msgs)
        got = 0
        while got < 4:
            got += len(fc.recv_messages(1.0))
        fc.send(reply)
        assert len(sitl.recv_messages(1.0)) == 1
    rate = ticks / (time.perf_counter() - t0)
    assert rate > 1000, rate


def test_a_message_not_expected_is_counted_but_never_decoded(monkeypatch):
    # GIVEN a framer that expects only HIL_ACTUATOR_CONTROLS and counts its decodes
    framer = MavlinkFramer(expected_msg_ids={mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
    decoded: list[int] = []
    real = MavlinkFramer._decode

    def counting(buf, i, plen, flen, spec, msg_id):
        decoded.append(msg_id)
        return real(buf, i, plen, flen, spec, msg_id)

    monkeypatch.setattr(MavlinkFramer, "_decode", staticmethod(counting))
    # WHEN the 7 sample messages arrive (one of them expected)
    out = framer.feed(MavlinkFramer().encode_many(sample_messages()))
    # THEN only the expected one was decoded; all 7 were received, 6 counted unexpected
    assert decoded == [mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS]
    assert [m.get_type() for m in out] == ["HIL_ACTUATOR_CONTROLS"]
    s = framer.stats()
    assert (s.messages_received, s.unexpected_type, s.bytes_skipped) == (7, 6, 0)


def test_encode_args_frames_every_dialect_message_as_its_object():
    # GIVEN the constructor arguments of every message of the dialect, from a random payload
    # (its last quarter zero in every other one: the frame strips trailing zeros either way)
    from foldquad_core.hil.stream import _SPECS
    rng = np.random.default_rng(23)
    tx_obj, tx_args = MavlinkFramer(src_system=3, src_component=9), MavlinkFramer(src_system=3, src_component=9)
    n = 0
    for k, (msg_id, spec) in enumerate(_SPECS.complete().items()):
        payload = bytearray(rng.integers(0, 256, spec.size, dtype=np.uint8).tobytes())
        if k % 2:
            payload[spec.size - max(1, spec.size // 4):] = bytes(max(1, spec.size // 4))
        args = spec.to_args(spec.unpacker.unpack(bytes(payload)))
        # WHEN it is framed from the arguments and from the message built of them
        # THEN the same bytes (char[] messages go through the message: the same path both ways)
        assert tx_args.encode_args(msg_id, args) == tx_obj.encode(spec.cls(*args)), spec.cls.msgname
        n += spec.args_to_wire is not None
    assert n > 150
    # AND a wrong id is refused by name
    with pytest.raises(TypeError, match="not a message id"):
        tx_args.encode_args(999_999, ())


def _attributes(msg) -> list:
    """A decoded message's attributes in their order, comparable with NaN inside (repr)."""
    return [(k, vars(v) if isinstance(v, mavlink2.MAVLink_header) else repr(v)) for k, v in vars(msg).items()]


@pytest.mark.parametrize("truncated", [False, True])
def test_decode_builds_every_dialect_message_as_its_init_does(truncated):
    # (messages with char[] fields are built by their own __init__, which also decodes the text:
    # test_decode_matches_pymavlink_parser_field_for_field has one, STATUSTEXT)
    # GIVEN one frame of every message of the common dialect with a random payload, full length
    # or with its last quarter zero (MAVLink 2 strips trailing zeros: the framer pads them back)
    from foldquad_core.hil.stream import _SPECS
    specs = _SPECS.complete()   # every message of the dialect (the table is filled on first use)
    rng = np.random.default_rng(19)
    tx = MavlinkFramer(src_system=3, src_component=9)
    stream, ids = b"", []
    for msg_id, spec in specs.items():
        payload = bytearray(rng.integers(0, 256, spec.size, dtype=np.uint8).tobytes())
        if truncated:
            payload[spec.size - max(1, spec.size // 4):] = bytes(max(1, spec.size // 4))
        if spec.to_wire is None:
            continue   # char[] messages: pymavlink packs those (their strings are not round trips of random bytes)
        stream += tx.encode(spec.cls(*spec.to_args(spec.unpacker.unpack(bytes(payload)))))
        ids.append(msg_id)
    # WHEN the stream is decoded by the framer and by the reference path (the class's own __init__)
    fast = MavlinkFramer().feed(stream)
    ref_framer = MavlinkFramer()
    ref_framer._decode = MavlinkFramer._decode_reference
    ref = ref_framer.feed(stream)
    # THEN the same messages, attribute for attribute and in the same order (pymavlink's own)
    assert [type(m).id for m in fast] == ids == [type(m).id for m in ref]
    assert len(ids) == sum(sp.make is not None for sp in specs.values()) > 150
    for a, b in zip(fast, ref):
        assert type(a) is type(b) and _attributes(a) == _attributes(b), a.get_type()
    # and as pymavlink's own parser decodes them
    theirs = mavlink2.MAVLink(None).parse_buffer(stream)
    assert [bytes(m.get_msgbuf()) for m in fast] == [bytes(m.get_msgbuf()) for m in theirs]


def _decoded_same(a, b) -> bool:
    """Two decoder results (typed payloads with numpy arrays, or errors) equal to the bit."""
    if isinstance(a, Exception) or isinstance(b, Exception):
        return type(a) is type(b) and str(a) == str(b)
    if type(a) is not type(b):
        return False
    for field in a.__dataclass_fields__:
        x, y = getattr(a, field), getattr(b, field)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                    and x.shape == y.shape and x.tobytes() == y.tobytes()):
                return False
        elif hasattr(x, "__dataclass_fields__"):
            if not _decoded_same(x, y):
                return False
        elif not (x == y or (x != x and y != y)):   # NaN equals NaN here
            return False
    return True


def _record_cases() -> list:
    """(message, decoder) pairs for the record ids: valid ones, ones each check refuses, and
    payloads whose trailing zeros MAVLink 2 strips (so the framer pads them back)."""
    nan = float("nan")
    cov = [0.0] * 21
    sensor = mavlink2.MAVLink_hil_sensor_message
    odo = mavlink2.MAVLink_odometry_message
    status = mavlink2.MAVLink_actuator_output_status_message
    ctl = mavlink2.MAVLink_hil_actuator_controls_message
    full, no_mag = 0x1FFF, hc.FIELDS_ACCEL | hc.FIELDS_GYRO | hc.FIELDS_BARO
    prev = hc.initial_command([0.3, 0.4, 0.5, 0.6], 0)

    def controls(time_us, values, mode=mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, flags=1):
        return ctl(time_us, list(values) + [0.0] * (16 - len(values)), mode, flags)

    return [
        (sensor(10_000, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.0, 0.4, 1013.2, 0.0, 2.5, 21.0, full, 0),
         hc.decode_hil_sensor),
        (sensor(20_000, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, nan, nan, nan, 1013.2, 0.0, 2.5, 21.0, no_mag, 0),
         hc.decode_hil_sensor),
        (sensor(30_000, nan, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.0, 0.4, 1013.2, 0.0, 2.5, 21.0, full, 0),
         hc.decode_hil_sensor),
        (sensor(40_000, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.0, 0.4, 1013.2, 0.0, 2.5, 21.0, full, 1),
         hc.decode_hil_sensor),
        (sensor(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0), hc.decode_hil_sensor),
        (odo(50_000, 1, 12, 0.1, 0.2, -2.0, [0.99, 0.01, -0.02, 0.1], 0.3, 0.0, -0.1, 0.0, 0.1, 0.0, cov, cov, 0, 0,
             0), hc.decode_odometry),
        (odo(60_000, 1, 1, 0.1, 0.2, -2.0, [1.0, 0.0, 0.0, 0.0], 0.3, 0.0, -0.1, 0.0, 0.1, 0.0, cov, cov, 3, 1, 90),
         hc.decode_odometry),
        (odo(70_000, 8, 12, 0.1, 0.2, -2.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov, 0, 0, 0),
         hc.decode_odometry),
        (odo(70_000, 1, 8, 0.1, 0.2, -2.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov, 0, 0, 0),
         hc.decode_odometry),
        (odo(80_000, 1, 12, nan, 0.2, -2.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov, 0, 0, 0),
         hc.decode_odometry),
        (odo(90_000, 1, 12, 0.1, 0.2, -2.0, [0.1, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov, 0, 0, 0),
         hc.decode_odometry),
        (status(100_000, 0xFF, [2.4, 2.5, 2.6, 2.3, 0.78, 0.79, 0.8, 0.77] + [0.0] * 24), hc.decode_actuator_status),
        (status(110_000, 0x0F, [2.4, 2.5, 2.6, 2.3, 0.78, 0.79, 0.8, 0.77] + [0.0] * 24), hc.decode_actuator_status),
        (status(120_000, 0xFF, [2.4, 2.5, 2.6, nan, 0.78, 0.79, 0.8, 0.77] + [0.0] * 24), hc.decode_actuator_status),
        (controls(130_000, [0.1, -0.2, 0.05, 0.4, 0.1, 0.2, -0.3, 0.0]),
         lambda m: hc.decode_actuator_controls(m, SCALING, prev)),
        (controls(140_000, [2.0, nan, -0.1, 1.5, nan, -3.0, 0.0, 0.5], mode=0, flags=0),
         lambda m: hc.decode_actuator_controls(m, SCALING, prev)),
    ]


def test_wire_records_decode_to_the_same_values_and_errors_as_pymavlinks_messages():
    # GIVEN frames of the per-tick HIL messages: valid, refused by each check, and with payloads
    # MAVLink 2 truncates (trailing zeros stripped)
    cases = _record_cases()
    tx = MavlinkFramer(1, 25)
    frames = [tx.encode(m) for m, _ in cases]
    assert any(f[1] < mavlink2.mavlink_map[type(m).id].unpacker.size for f, (m, _) in zip(frames, cases))
    # WHEN pymavlink's own parser (the reference) and a framer that returns records read them
    ref = mavlink2.MAVLink(None).parse_buffer(b"".join(frames))
    records = MavlinkFramer(records=hc.RECORD_IDS).feed(b"".join(frames))
    assert len(ref) == len(records) == len(cases)
    n_errors = 0
    for (msg, decode), r, rec in zip(cases, ref, records):
        # THEN each record is its message's payload, dispatched by the same type(m).id ...
        assert isinstance(rec, WireRecord) and type(rec).id == type(msg).id == type(r).id
        results = []
        for m in (r, rec):
            try:
                results.append(decode(m))
            except hc.HilDecodeError as exc:
                results.append(exc)
        # ... and decodes to the same typed payload, or is refused with the same message
        assert _decoded_same(*results), (type(msg).__name__, results)
        n_errors += isinstance(results[0], Exception)
    assert n_errors == 8   # every refusal above was exercised, through both paths


def test_a_record_id_with_string_fields_or_outside_the_dialect_is_refused():
    with pytest.raises(ValueError, match="char"):
        MavlinkFramer(records={mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT})
    with pytest.raises(KeyError):
        MavlinkFramer(records={999_999})
    # and the ids not given still decode to pymavlink's message objects
    framer = MavlinkFramer(records={mavlink2.MAVLINK_MSG_ID_HIL_SENSOR})
    out = framer.feed(MavlinkFramer().encode_many(sample_messages()))
    assert [type(m).id for m in out] == [type(m).id for m in sample_messages()]
    assert [isinstance(m, WireRecord) for m in out] == [type(m).id == mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
                                                        for m in sample_messages()]
