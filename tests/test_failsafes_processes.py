"""Failsafes between the two processes: a controller stopped with SIGSTOP.

* real time (``--realtime``): the SITL's ESCs stop the motors ``esc_timeout_ms`` after the
  last actuator message, in flight;
* lockstep: the SITL gives up after ``lockstep_timeout_s`` with exit code 5
  (:data:`~foldquad_core.hil.exit_codes.EXIT_LOCKSTEP_TIMEOUT`) and one line saying why; the
  controller, continued, finds the link closed and exits 4.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time

import numpy as np
import pytest
import yaml

from foldquad_core.config import CONFIGS_DIR
from foldquad_core.hil.exit_codes import EXIT_LOCKSTEP_TIMEOUT, EXIT_PEER_LOST
from foldquad.run.supervisor import find_free_instance
from foldquad_core.flight_log import read_flight_log
from foldquad_sitl.sitl_process import SITL_COLUMNS
# the benchmark's process helpers (foldquad bench stall runs the same vehicle)
from foldquad.bench.stall import (realtime_hover, start_module as _start, stop_process as _stop,
                                  wait_for_line as _wait_line)

pytestmark = pytest.mark.mavlink


def test_realtime_esc_timeout_stops_the_motors_of_a_stopped_controller(tmp_path):
    sitl_log = tmp_path / "sitl.log"
    with realtime_hover(find_free_instance(first=37), tmp_path, 7.0) as (sitl, fc, t_conn):
        # the hover scenario arms at 0.65 s (the EKF has converged) and climbs to 2 m; stop the
        # controller 3 s into the climb. Counted from the arming the controller reports, not from
        # its connection: on a loaded machine its first ticks came late and the vehicle had
        # climbed only 0.2 m 3.65 s after it connected (the suite at 04:58 on 2026-12-25)
        t_armed = _wait_line(tmp_path / "fc.log", "armed at t=", 30.0)
        time.sleep(max(0.0, t_armed + 3.0 - time.monotonic()))
        os.kill(fc.pid, signal.SIGSTOP)
        time.sleep(1.0)
        os.kill(fc.pid, signal.SIGCONT)   # the controller answers again: the ESCs follow again
        assert sitl.wait(30) == 0      # the SITL flies on to its 7 s
    summary = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
    evs = summary["failsafe_events"]
    names = [e["event"] for e in evs]
    assert names[0::2] == ["esc_signal_lost"] * len(names[0::2]), names        # lost and regained alternate
    assert names[1::2] == ["esc_signal_regained"] * len(names[1::2]), names
    # the SIGSTOP is the longest loss (on a loaded machine a controller starved of CPU for
    # more than 100 ms can lose the signal briefly too: real ESCs would cut then as well)
    ev, back = max(zip(evs[0::2], evs[1::2]), key=lambda p: p[1]["t_s"] - p[0]["t_s"])
    assert 0.8 <= back["t_s"] - ev["t_s"] <= 1.6      # SIGSTOP for 1.0 s of wall time ~ 1 s of real-time simulation
    assert "failsafe: esc_signal_lost at t=" in sitl_log.read_text()
    log = read_flight_log(tmp_path / "sitl" / "sitl_log.arrows")
    col = {c: i for i, c in enumerate(SITL_COLUMNS)}
    d = np.column_stack([log.columns[c] for c in SITL_COLUMNS])
    t = d[:, col["t_us"]] * 1e-6
    got = d[:, col["reply_received"]] == 1.0
    k_cut = int(np.argmax(t >= ev["t_s"] - 1e-9))
    t_last_reply = float(t[:k_cut][got[:k_cut]][-1])
    # no actuator message for esc_timeout_ms = 100 ms of wall time, checked at each 10 ms tick;
    # the reply to tick k arrives during tick k (its label is t_k), so in tick labels the cut
    # comes 0.09..0.11 s after the last reply; 0.2 s allows for the load of a shared machine
    assert 0.085 <= t[k_cut] - t_last_reply <= 0.2, (t_last_reply, t[k_cut])
    assert d[k_cut, col["motors_cut"]] == 1.0 and d[k_cut - 1, col["motors_cut"]] == 0.0
    # it happened in flight, and the motors spun down through their 25 ms lag: < 1 % of hover thrust
    # 0.15 s later (6 time constants: e^-6 = 0.25 %)
    assert d[k_cut, col["z_m"]] < -0.3
    k_after = k_cut + 15
    assert np.max(d[k_after, col["motor_1_n"]:col["motor_4_n"] + 1]) < 0.0245
    # ... and the vehicle fell to the ground while the signal was lost
    k_back = int(np.argmax(t >= back["t_s"] - 1e-9))
    assert np.all(d[k_after:k_back, col["motors_cut"]] == 1.0)
    assert d[k_back - 1, col["z_m"]] > -0.01
    # with the signal back the motors follow the commands again (the hover scenario climbs again)
    assert d[k_back, col["motors_cut"]] == 0.0 and np.all(d[k_back:, col["motors_cut"]] == 0.0)
    assert np.max(d[k_back + 20:, col["motor_1_n"]]) > 1.0
    print(f"esc timeout: {len(evs) // 2} loss(es); SIGSTOP loss {back['t_s'] - ev['t_s']:.2f} s; "
          f"cut {t[k_cut] - t_last_reply:.3f} s after the last reply at z = {d[k_cut, col['z_m']]:.2f} m, "
          f"max motor {np.max(d[k_after, col['motor_1_n']:col['motor_4_n'] + 1]):.2e} N 0.15 s later")


def test_a_held_off_realtime_sitl_pauses_the_world_instead_of_cutting_the_motors(tmp_path):
    # GIVEN a real-time hover whose SITL itself is stopped for 300 ms (SIGSTOP: as when the
    # virtual machine freezes both processes, measured up to ~100 ms on this one, or the
    # SITL's host is overloaded). Before, it then caught up in a burst of ticks the controller
    # could not answer: no actuator message for > esc_timeout_ms of wall time, motors cut,
    # 31 cm lost in the 10-minute soak
    sitl_log = tmp_path / "sitl.log"
    with realtime_hover(find_free_instance(first=41), tmp_path, 9.0) as (sitl, fc, t_conn):
        # in the climb to 2 m by then: 4.35 s after the arming the controller reports (0.65 s
        # after it connects on a quiet machine, later on a loaded one)
        t_armed = _wait_line(tmp_path / "fc.log", "armed at t=", 30.0)
        time.sleep(max(0.0, t_armed + 4.35 - time.monotonic()))
        os.kill(sitl.pid, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(sitl.pid, signal.SIGCONT)
        assert sitl.wait(30) == 0
    summary = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
    # THEN the SITL saw it was held off and paused the world for it: one pause of about the
    # stop (0.3 s; up to 0.2 s more for process scheduling on a loaded machine), said once
    assert summary["counters"]["clock_pauses"] >= 1
    assert 0.25 <= summary["max_pause_s"] <= 0.5, summary["max_pause_s"]
    assert "the simulated world paused for it" in sitl_log.read_text()
    # ... with the ESC timer paused too: no signal loss, the motors never cut
    assert summary["counters"]["esc_signal_losses"] == 0, summary["failsafe_events"]
    log = read_flight_log(tmp_path / "sitl" / "sitl_log.arrows")
    t = np.asarray(log.columns["t_us"], dtype=float) * 1e-6
    z = np.asarray(log.columns["z_m"], dtype=float)
    assert np.all(np.asarray(log.columns["motors_cut"], dtype=float) == 0.0)
    # ... so the climb to 2 m goes on: the wall time logged per tick shows the pause where it
    # happened, and from there the vehicle never sinks by more than 1 cm below where it was
    # (with the motors cut it fell 31 cm in 0.1 s), and it ends within the paper's 2 cm of 2 m
    # (simulation time: 9 s of it, the 0.3 s pause not counted)
    wall = np.asarray(log.columns["tick_wall_s"], dtype=float)
    k_pause = int(np.argmax(np.diff(wall) - np.diff(t))) + 1
    assert wall[k_pause] - wall[k_pause - 1] - (t[k_pause] - t[k_pause - 1]) >= 0.25
    assert z[k_pause] < -0.5                                   # in flight when it was stopped
    assert np.max(z[k_pause:]) - z[k_pause] < 0.01             # NED: z up = sinking
    assert t[-1] == pytest.approx(8.99, abs=0.011)
    assert abs(z[-1] + 2.0) < 0.02


def test_realtime_controller_stalls_that_trip_the_esc_timeout_are_no_motor_failure(tmp_path):
    from foldquad.bench.stall import run_stall
    # GIVEN a real-time hover at 2 m whose controller is stopped twice for 150 ms, continued for
    # 5 ms in between (a controller starved of CPU in bursts, as in the 10-minute soak: the ESCs
    # cut, the motors fall to ~14-20 % of hover thrust; when the controller answered exactly one
    # tick between the stalls, the old detector's persistence timer ran across the second stall
    # and it terminated — once in the two runs of this pattern on the old code; the exact
    # sequence is tests/test_failure_detector.py::test_a_controller_stall_that_trips_...)
    # stalled at 8.5 s (the climb to 2 m is within 1 cm by 8 s: foldquad sim --scenario hover), the
    # run ended 5.5 s later (back within 5 cm 3.0-3.8 s after such a stall, docs/failsafes.md): the
    # bench's 11 s and 18 s leave more margin to a slower machine, the test 4.5 s less real time
    r = run_stall(150.0, tmp_path, repeat=2, between_ms=5.0, first_instance=45, stall_at_s=8.5, duration_s=14.0)
    print(f"stall 2 x 150 ms: reply gap {r['reply_gap_ms']} ms, {r['esc_signal_losses']} ESC signal loss(es), "
          f"motors cut {r['motors_cut_ms']} ms, altitude dip {r['altitude_dip_m']:.3f} m, "
          f"back within 5 cm after {r['recovered_after_s']} s, detector {r['motor_detector']}")
    assert r["sitl_exit"] == 0 and r["fc_exit"] == 0
    assert r["altitude_at_stall_m"] == pytest.approx(2.0, abs=0.05)    # it was hovering
    # THEN the SITL counted the ESC signal loss(es) and cut the motors (>= 80 ms: each stall
    # outlasts the 100 ms timeout by ~50 ms; when the controller was not scheduled in the 5 ms
    # the two make one loss of ~200 ms; a loaded machine may add losses of its own)
    assert r["esc_signal_losses"] >= 1 and r["motors_cut_ms"] >= 80.0
    assert any(e["event"] == "esc_signal_lost" for e in r["failsafe_events"])
    # ... the controller saw its command stream interrupted and judged no motor during the spin-up
    assert r["motor_detector"]["stream_gaps"] >= 1 and r["motor_detector"]["samples_held"] >= 10
    # ... no motor failure, so no termination: still armed and flying at the end (all motors
    # near hover thrust, 2.45 N in X; 1 N = clearly spinning) and back near 2 m
    assert r["failures_detected"] == []
    assert min(r["motor_thrust_end_n"]) > 1.0 and r["altitude_end_m"] > 1.8
    # ... and the altitude loss is bounded: measured 0.33-0.39 m for 2 x ~50 ms of cut motors,
    # 0.60 m when the two stalls merged into one 310 ms gap (the controller not scheduled in
    # the 5 ms between: 210 ms cut, as one 300 ms stall, 0.58-0.70 m; docs/failsafes.md).
    # The dip grows ~ with the square of the cut time (free fall, then the stop), so 1.2 m
    # leaves a loaded machine ~60 ms more of cut; the vehicle must not reach the ground (2 m)
    assert 0.05 <= r["altitude_dip_m"] <= 1.2


def test_lockstep_timeout_ends_the_sitl_with_its_own_exit_code(tmp_path):
    cfg = yaml.safe_load((CONFIGS_DIR / "sitl.yaml").read_text())
    cfg["sitl"].update(lockstep_timeout_s=1.5, silence_warning_s=0.5, speed_factor=1)
    cfg_path = tmp_path / "sitl.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    inst = find_free_instance(first=41)
    sitl_log, fc_log = tmp_path / "sitl.log", tmp_path / "fc.log"
    sitl = _start("foldquad_sitl.sitl_process", ["--config", str(cfg_path), "--instance", str(inst), "--scenario",
                                                 "hover", "--duration-s", "60", "--out", str(tmp_path / "sitl")],
                  sitl_log)
    fc = None
    try:
        _wait_line(sitl_log, "waiting for the controller", 20.0)
        fc = _start("firmware_model.fc_process", ["--config", str(cfg_path), "--instance", str(inst), "--scenario",
                                                  "hover", "--out", str(tmp_path / "fc")], fc_log)
        t_lock = _wait_line(sitl_log, "lockstep from tick", 30.0)
        time.sleep(max(0.0, t_lock + 1.0 - time.monotonic()))
        os.kill(fc.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        code = sitl.wait(15)
        waited = time.monotonic() - t_stop
        assert code == EXIT_LOCKSTEP_TIMEOUT
        # 1.5 s of silence, plus the tick in flight and process exit (writing the log): < 1.5 + 2 s
        assert 1.4 <= waited <= 3.5, waited
        print(f"lockstep timeout: exit {code} {waited:.2f} s after SIGSTOP (lockstep_timeout_s 1.5)")
        text = sitl_log.read_text()
        assert "failsafe: lockstep_timeout at t=" in text
        assert "lockstep_timeout_s): giving up; exit 5" in text
        assert "still waiting (lockstep, giving up after lockstep_timeout_s = 1.5 s)" in text
        summary = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
        assert [e["event"] for e in summary["failsafe_events"]] == ["lockstep_timeout"]
        # the controller, continued, finds the link closed without the end-of-run marker
        os.kill(fc.pid, signal.SIGCONT)
        assert fc.wait(10) == EXIT_PEER_LOST
    finally:
        _stop(sitl)
        if fc is not None:
            _stop(fc)


# ======================================================================================
# On the running vehicle (foldquad-sitl + foldquad-fc) through its ground-station link
# ======================================================================================
from test_clients import vehicle  # noqa: E402,F401  (fixture: real vehicle + observer on a free port)

from foldquad.gcs import client as gcs_client  # noqa: E402
from foldquad_core.mavlink2 import mavlink2 as m2  # noqa: E402
from firmware_model.mission.items import RawMissionItem  # noqa: E402


def _texts(obs) -> list[str]:
    return [t for _, t in obs.telemetry.statustexts]


def _wait(vehicle, cond, timeout_s: float) -> float | None:
    """Pump the observer until ``cond()``; the wall time it took, or None."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        vehicle.observer.recv(0.1)
        if cond():
            return time.monotonic() - t0
    return None


def _take_off(vehicle, altitude_m: float = 2.0) -> None:
    obs = vehicle.observer
    home = obs.home_amsl_m()
    assert home is not None
    r = obs.command(m2.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, home + altitude_m])
    assert r.accepted, r
    assert obs.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, [1]).accepted
    assert _wait(vehicle, lambda: any("take-off complete" in t for t in _texts(obs)), 30.0) is not None


@pytest.mark.mavlink
def test_datalink_loss_returns_and_lands_then_the_regained_link_is_reported(vehicle):
    obs = vehicle.observer
    # GIVEN COM_DL_LOSS_T = 2 s (the observer is the ground station whose heartbeats count)
    old, new = obs.param_set("COM_DL_LOSS_T", 2.0)
    assert new.value == pytest.approx(2.0)
    assert obs.param_get("NAV_DLL_ACT").value == 2          # the default: return
    _take_off(vehicle)
    # armed is read from HEARTBEAT (1 Hz of wall time): the take-off can complete in less simulated
    # time than one heartbeat takes at --speed max, so wait up to 3 heartbeats for it
    assert _wait(vehicle, lambda: obs.telemetry.armed, 3.0) is not None
    # WHEN the ground station stops sending its heartbeat (it keeps listening)
    beat = obs.send_heartbeat
    obs.send_heartbeat = lambda: None
    t_silent = time.monotonic()
    t_last_beat = obs._next_heartbeat_s - 1.0     # send_heartbeat schedules the next one 1 s on
    try:
        took = _wait(vehicle, lambda: any("failsafe: datalink lost" in t for t in _texts(obs)), 10.0)
        # THEN COM_DL_LOSS_T (2 s of wall time) after the last heartbeat; + 1 s for the vehicle's poll,
        # the STATUSTEXT's trip and this pump
        assert took is not None
        since_beat = t_silent + took - t_last_beat
        assert 1.95 <= since_beat <= 3.0, since_beat
        print(f"datalink loss: failsafe STATUSTEXT {since_beat:.2f} s after the last heartbeat (COM_DL_LOSS_T 2 s)")
        text = next(t for t in _texts(obs) if "failsafe: datalink lost" in t)
        assert text.endswith("-> rtl")
        # mode and system status are read from HEARTBEATs (1 Hz of wall time); at --speed max the whole
        # return can fit between two of them, so either the RTL is seen or it has already landed
        assert _wait(vehicle, lambda: obs.telemetry.mode == "AUTO.RTL" or not obs.telemetry.armed, 5.0) is not None
        assert _wait(vehicle, lambda: obs.telemetry.system_status == m2.MAV_STATE_CRITICAL
                     or not obs.telemetry.armed, 5.0) is not None
        # ... and the return ends on the ground, disarmed
        assert _wait(vehicle, lambda: not obs.telemetry.armed, 60.0) is not None
        assert any("landed, disarmed" in t for t in _texts(obs))
        # on the ground at home: position telemetry is streamed in wall time, so at --speed max the sample
        # before the disarm can be a metre up the descent; wait (3 s) for one taken on the ground
        def on_ground_at_home() -> bool:
            p = obs.telemetry.position_ned_m
            return p is not None and math.hypot(p[0], p[1]) < 0.3 and p[2] > -0.2
        assert _wait(vehicle, on_ground_at_home, 3.0) is not None, obs.telemetry.position_ned_m
    finally:
        obs.send_heartbeat = beat
    # the heartbeat back: "regained" is reported
    assert _wait(vehicle, lambda: any("datalink regained" in t for t in _texts(obs)), 5.0) is not None
    assert time.monotonic() - t_silent < 90.0
    fc_log = (vehicle.run_dir / "fc.log").read_text()
    assert "failsafe: datalink_lost at t=" in fc_log and "failsafe: datalink_regained at t=" in fc_log


@pytest.mark.mavlink
def test_geofence_refuses_a_reposition_and_a_mission_outside(vehicle):
    obs = vehicle.observer
    _, new = obs.param_set("GF_MAX_HOR_DIST", 5.0)
    assert new.value == pytest.approx(5.0)
    with pytest.raises(gcs_client.GcsError, match="kept 2"):   # 4 is not a PX4 value: refused, old one echoed
        obs.param_set("NAV_DLL_ACT", 4.0)
    assert any("NAV_DLL_ACT must be one of [0, 1, 2, 3, 5, 6]" in t for t in _texts(obs))
    _take_off(vehicle)
    home = obs.home_amsl_m()
    lat, lon = obs.telemetry.home_lat_lon_deg
    # 10 m north (1e-5 deg of latitude is ~1.11 m): outside the 5 m fence
    r = obs.command(m2.MAV_CMD_DO_REPOSITION, [-1, 1, 0, math.nan, lat + 9e-5, lon, home + 2.0])
    assert r.result == m2.MAV_RESULT_DENIED, r
    assert _wait(vehicle, lambda: any("outside the geofence" in t for t in _texts(obs)), 5.0) is not None
    items = [RawMissionItem(0, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_CMD_NAV_TAKEOFF, 1, 1, 0, 0, 0, math.nan,
                            lat, lon, 2.0),
             RawMissionItem(1, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0.1, 0,
                            math.nan, lat + 9e-5, lon, 2.0)]
    assert obs.upload_mission(items) == m2.MAV_MISSION_INVALID_PARAM5_X
    inside = [items[0], RawMissionItem(1, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT, m2.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0.1,
                                       0, math.nan, lat + 3e-5, lon, 2.0)]
    assert obs.upload_mission(inside) == m2.MAV_MISSION_ACCEPTED
    # the vehicle is still holding where it was: nothing outside was flown
    p = obs.telemetry.position_ned_m
    assert p is not None and math.hypot(p[0], p[1]) < 0.2
