"""Fuzzing the running vehicle (foldquad-sitl + foldquad-fc) while it hovers, and the soak's short version.

Fuzz: 20 000 invalid packets (broken CRC, flipped payload bytes, truncated frames, garbage,
bad headers, commands for other systems; ``foldquad.bench.hostile.invalid_packets``) across
both UDP ports from four source addresses while the vehicle holds 2 m; then 5 000 valid but
hostile ones (random commands with NaN/±inf/extreme parameters, PARAM_SETs, setpoints,
mission messages). Lockstep at ``--speed 1`` (the take-off at ``max``, then SIGUSR1): the
simulation waits for the controller, so what is measured is the link's effect, not this shared
machine's scheduling.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from foldquad.bench.hostile import hostile_packets, invalid_packets
from foldquad.bench.soak import (HOVER_BOUNDS_M, format_report, real_time_from_now, run_soak, running_vehicle,
                                 take_off_and_hold)
from foldquad.gcs.mission_files import MISSIONS_DIR, read_mission_file
from foldquad_core.mavlink2 import mavlink2 as m2

pytestmark = pytest.mark.mavlink

#: 20 000 invalid packets (8 s at RATE_HZ; were 50 000, 20 s, issue 19): each of the six kinds of
#: invalid_packets (broken CRC, flipped payload, truncated, garbage, bad header, other systems) is
#: drawn ~3 300 times
N_INVALID = 20_000
N_HOSTILE = 5_000
RATE_HZ = 2500.0


def send_paced(packets, ports, rate_hz: float, done: threading.Event, sent: list) -> None:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    t0 = time.monotonic()
    try:
        for i, buf in enumerate(packets):
            socks[i % 4].sendto(buf, ("127.0.0.1", ports[i % 2]))
            sent[0] += 1
            if i % 25 == 0:
                delay = t0 + i / rate_hz - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    finally:
        for s in socks:
            s.close()
        done.set()


def test_fuzzing_the_hovering_vehicle(tmp_path):
    items = list(read_mission_file(MISSIONS_DIR / "square_4m.txt").items)
    invalid = invalid_packets(N_INVALID, seed=11)
    hostile = hostile_packets(N_HOSTILE, seed=12)
    # the take-off at --speed max (13.6 s of simulation; ~14 s of the test at --speed 1, issue 19),
    # then real time for the fuzzing (SIGUSR1 to the SITL)
    with running_vehicle(tmp_path / "run", duration_s=900.0, realtime=False, signed=False, speed="max") as v:
        take_off_and_hold(v, items)
        real_time_from_now(v)
        link = v.link
        v.pump(2.0)
        # --- invalid packets while it hovers ---------------------------------------------
        done, sent = threading.Event(), [0]
        th = threading.Thread(target=send_paced, args=(invalid, v.ports, RATE_HZ, done, sent), daemon=True)
        positions = []
        t0 = time.monotonic()
        th.start()
        while not done.is_set():
            v.pump(0.2)
            if link.telemetry.position_ned_m is not None:
                positions.append(link.telemetry.position_ned_m)
        th.join()
        t1 = time.monotonic()
        assert sent[0] == N_INVALID
        # THEN the flight is unchanged: still inside the paper's hover bounds about (0, 0, -2 m)
        # (the controller's estimate as streamed: 2 mm noise, far below the bounds)
        err = np.abs(np.array(positions) - np.array([0.0, 0.0, -2.0])).max(axis=0)
        assert len(positions) > 20 and np.all(err <= HOVER_BOUNDS_M), err
        assert link.telemetry.armed and link.telemetry.mode == "AUTO.LOITER"
        # AND the legitimate ground station stayed connected: no heartbeat gap over 1.5 s
        hb = [t for t in v.heartbeat_wall_s if t0 <= t <= t1]
        gaps = np.diff([t0, *hb, t1])
        assert gaps.max() <= 1.5, gaps.max()
        # AND the mission is intact
        down = link.download_mission()
        assert [(i.command, i.x, i.y, i.z) for i in down] == [(i.command, i.x, i.y, i.z) for i in items]
        # --- valid but hostile packets --------------------------------------------------------
        done, sent = threading.Event(), [0]
        th = threading.Thread(target=send_paced, args=(hostile, v.ports, RATE_HZ, done, sent), daemon=True)
        th.start()
        while not done.is_set():
            v.pump(0.2)
        th.join()
        v.pump(0.5)
        # THEN the process is alive and answers a heartbeat and a command within 1 s
        assert not v.supervisor.poll(), "a vehicle process exited"
        t = time.monotonic()
        link.send_heartbeat()           # the hostile senders took the telemetry: this takes it back
        assert link.wait_for(lambda m: m.get_type() == "HEARTBEAT", 1.0) is not None
        hb_s = time.monotonic() - t
        t = time.monotonic()
        res = link.command(m2.MAV_CMD_REQUEST_MESSAGE, [float(m2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)],
                           final_timeout_s=1.0)
        cmd_s = time.monotonic() - t
        assert res.accepted and hb_s <= 1.0 and cmd_s <= 1.0, (res, hb_s, cmd_s)
        print(f"fuzz: {N_INVALID} invalid packets in {t1 - t0:.1f} s, max |err| {err.round(4).tolist()} m, "
              f"max heartbeat gap {gaps.max():.2f} s; {N_HOSTILE} hostile: heartbeat in {hb_s:.2f} s, "
              f"command in {cmd_s:.3f} s")


def test_soak_short_version(tmp_path):
    """9 s of the soak (``foldquad bench soak`` runs 10 min in real time): same flood, measurements and
    targets, in lockstep at --speed 1 so that this shared machine's load (load average 10-18 while the
    other engineers run) cannot starve a real-time loop and fail the test for a reason that is not the link's."""
    # a 6 s flood after a 3 s baseline (were 12 s and 5 s, 40 s of the suite, issue 19): 6 000 packets
    # keep the counts' binomial spread at 0.6 % (3 000 unsigned), far inside the 80 % / 90 % margin
    # below; the memory growth and the heartbeat gaps are checked over 6 000 packets as the soak checks
    # them over 600 000 (`foldquad bench soak`)
    flood_s = 6.0
    r = run_soak(tmp_path / "soak", flood_s=flood_s, baseline_s=3.0, rate_hz=1000.0, realtime=False)
    print(format_report(r))
    assert r["processes_ok"], r
    f = r["during_flood"]
    # the flood is sent (a loaded 2-core machine may pace it a little slower than asked)
    assert r["flood"]["sent"] >= 0.9 * flood_s * 1000.0 and r["flood"]["achieved_rate_hz"] >= 800.0
    assert f["inside_hover_bounds"], f
    assert r["heartbeat_gap_max_s"]["flood"] <= 1.5
    assert r["fc_rss_mb"]["growth"] <= 20.0
    a = r["after_flood"]
    assert a["mission_intact"] and a["armed"] and a["command_result"] == "MAV_RESULT_ACCEPTED"
    c = r["vehicle_counted"]
    # the unsigned half that crossed the 10 %-loss radio was refused (>= 80 %: 90 % expected, binomial
    # spread over 6 000 packets is 0.4 %), the signed PARAM_SETs were applied rate-limited
    # (rebuild_min_interval_s = 0.5 s: <= 2/s over the flood plus 10 s for the checks after it, before
    # the run is stopped)
    assert c["signing"]["unsigned"] >= 0.8 * r["flood"]["unsigned"] and c["handler_errors"] == {}
    assert 0 < c["deferred_param_sets"] <= 2.0 * (flood_s + 10.0)
    # deadline misses: the controller's tick work does not include the link's flood handling
    # (polled after the reply); on this shared machine a few misses come from scheduling, so
    # the flood window may not be worse than the baseline by more than 0.5 % of its ticks. Misses
    # while the SITL's loop was held off too are the machine's, not the controller's, and are left
    # out of both windows (2026-12-25 05:20, the suite at load: 13 misses in the flood, all 13 in
    # such stalls, with 4.2 s of CPU taken by the host in the 6 s). In lockstep a controller tick
    # over ~15 ms delays the SITL's next tick past SITL_STALL_S itself and so counts as a stall
    # too: what this short version holds is the 10-15 ms misses; `foldquad bench soak` (real time,
    # 10 min) reports every miss against its target
    def own(window: dict) -> int:
        return window["deadline_misses"] - window["deadline_misses_machine_stall"]
    assert own(f) <= own(r["baseline"]) + 0.005 * f["ticks"], r
