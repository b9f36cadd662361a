"""Lifetime of the two processes started by hand (no --scenario, no --duration-s): they run
until stopped, exit 0 within 2 s of SIGTERM/SIGINT with their logs flushed, the peer says in
one line that the other left; the flight record is kept in runs/vehicle-<UTC time>/. And
`foldquad run` leaves a partial result when a child is killed with SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from foldquad_core.flight_log import read_flight_log
from foldquad.run.supervisor import find_free_instance

pytestmark = pytest.mark.mavlink

#: The issue: each process exits within 2 s of SIGINT/SIGTERM, logs flushed.
STOP_EXIT_S = 2.0
#: The default scenario's duration: by hand the processes used to end there.
OLD_END_S = 65.0


def _start_by_hand(cwd: Path, instance: int, *extra_sitl: str) -> dict[str, subprocess.Popen]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sitl = subprocess.Popen([sys.executable, "-m", "foldquad_sitl.sitl_process", "--instance", str(instance),
                             "--speed", "max", *extra_sitl], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    fc = subprocess.Popen([sys.executable, "-m", "firmware_model.fc_process", "--instance", str(instance)],
                          cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return {"sitl": sitl, "fc": fc}


def _log_dir(cwd: Path) -> Path:
    dirs = sorted((cwd / "runs").glob("vehicle-*"))
    assert len(dirs) == 1, dirs    # ONE folder for the vehicle: both processes write into it
    return dirs[0]


def _wait_sim_time(cwd: Path, procs: dict, t_s: float, timeout_s: float) -> float:
    """Wait until the SITL's checkpoint summary shows ``t_s`` of simulation; return it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for name, p in procs.items():
            assert p.poll() is None, (name, p.communicate()[0])
        try:
            s = json.loads(next((cwd / "runs").glob("vehicle-*/sitl_summary.json")).read_text())
            if s["sim_time_s"] >= t_s:
                return s["sim_time_s"]
        except (StopIteration, OSError, ValueError, KeyError):
            pass
        time.sleep(0.1)
    raise AssertionError(f"the vehicle did not reach t = {t_s} s in {timeout_s} s")


def _stop(procs: dict, victim: str, signum: int) -> tuple[dict, dict, float]:
    t0 = time.monotonic()
    procs[victim].send_signal(signum)
    codes, outs = {}, {}
    for name in (victim, *[n for n in procs if n != victim]):
        try:
            outs[name] = procs[name].communicate(timeout=30)[0]
        finally:
            if procs[name].poll() is None:
                procs[name].kill()
                procs[name].wait()
        codes[name] = procs[name].returncode
    return codes, outs, time.monotonic() - t0


#: How long the by-hand vehicle flies before it is stopped, s of simulation: past the old end once
#: (the SITL, which used to end there, is the same process in both cases); the stop of the other
#: process needs no length (each second is ~0.1 s of wall time at --speed max for two processes)
BY_HAND_FLIGHT_S = {"sitl": OLD_END_S + 5.0, "fc": 5.0}


@pytest.mark.parametrize("victim, signum, peer_line", [
    ("sitl", signal.SIGTERM, "foldquad-fc: the SITL left the HIL link at t = "),
    ("fc", signal.SIGINT, "foldquad-sitl: the controller left the HIL link at t = "),
])
def test_by_hand_vehicle_runs_until_stopped_and_both_exit_cleanly(tmp_path, victim, signum, peer_line):
    # GIVEN both processes started by hand, no scenario, no duration (lockstep at --speed max)
    instance = find_free_instance()
    procs = _start_by_hand(tmp_path, instance)
    fly_s = BY_HAND_FLIGHT_S[victim]
    try:
        # WHEN the vehicle has flown fly_s (the SITL's checkpoint says so): for the SITL's stop past
        # the old 65 s end
        t_seen = _wait_sim_time(tmp_path, procs, fly_s, timeout_s=240.0)
        time.sleep(0.3)
        codes, outs, elapsed = _stop(procs, victim, signum)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    peer = "fc" if victim == "sitl" else "sitl"
    # THEN both exit 0, the stopped one and its peer within 2 s of the signal
    assert codes == {"sitl": 0, "fc": 0}, outs
    assert elapsed < STOP_EXIT_S, elapsed
    # AND the stopped one says why, the peer says in ONE line that the other left
    name = signal.Signals(signum).name
    assert f"stopped by {name} at t = " in outs[victim], outs[victim]
    assert sum(peer_line in line for line in outs[peer].splitlines()) == 1, outs[peer]
    assert "Traceback" not in outs["sitl"] + outs["fc"]
    # AND the flight record is in runs/vehicle-<UTC>-<instance>/, flushed to the last tick
    d = _log_dir(tmp_path)
    assert d.name.startswith("vehicle-20") and d.name.endswith(f"-{instance}" if instance else "Z")
    sitl_sum = json.loads((d / "sitl_summary.json").read_text())
    fc_sum = json.loads((d / "fc_summary.json").read_text())
    assert sitl_sum["final"] and fc_sum["final"]
    sitl_log, fc_log = read_flight_log(d / "sitl_log.arrows"), read_flight_log(d / "fc_log.arrows")
    assert not sitl_log.truncated and not fc_log.truncated
    assert sitl_log.rows == sitl_sum["ticks"] and sitl_log.rows * 0.01 >= t_seen >= fly_s
    if victim == "sitl":
        assert t_seen > OLD_END_S
    # every tick the SITL logged was answered by the controller and logged by it too
    # (the controller may have answered the one tick the SITL dropped when it stopped mid-tick)
    assert fc_log.rows - sitl_log.rows in (0, 1), (fc_log.rows, sitl_log.rows)
    assert sitl_sum["end"] == (f"stopped by {name}" if victim == "sitl" else "the controller left")
    # AND the telemetry log of the ground-station links is in the same folder (the vehicle's
    # 1 Hz wall-clock heartbeats at least: nobody else talked to it)
    from foldquad_core.mavlink2 import mavutil
    c = mavutil.mavlink_connection(str(d / "gcs.tlog"))
    heartbeats = 0
    while (m := c.recv_match(type="HEARTBEAT")) is not None:
        heartbeats += m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    assert heartbeats >= 2, heartbeats
    assert fc_sum["end"] == ("the SITL left" if victim == "sitl" else f"stopped by {name}")


def test_log_dir_option_and_stop_before_the_peer_connects(tmp_path):
    # GIVEN a SITL started by hand with --log-dir and no controller yet
    instance = find_free_instance()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sitl = subprocess.Popen([sys.executable, "-m", "foldquad_sitl.sitl_process", "--instance", str(instance),
                             "--log-dir", str(tmp_path / "mylogs")], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "waiting for the controller" not in (out := ""):
            line = sitl.stdout.readline()
            if "waiting for the controller" in line:
                break
        # WHEN it is stopped while waiting for the controller
        t0 = time.monotonic()
        sitl.send_signal(signal.SIGTERM)
        out = sitl.communicate(timeout=30)[0]
        elapsed = time.monotonic() - t0
    finally:
        if sitl.poll() is None:
            sitl.kill()
            sitl.wait()
    # THEN it exits 0 at once, says so, and wrote no flight record (nothing was flown)
    assert sitl.returncode == 0 and elapsed < STOP_EXIT_S, (sitl.returncode, elapsed, out)
    assert "stopped by SIGTERM before a controller connected" in out, out
    assert not (tmp_path / "runs").exists()


# -- foldquad run after a SIGKILL -------------------------------------------------------
#: Lockstep speed of the crash runs: the log loses at most one wall second = this many s of simulation.
CRASH_SPEED = 4.0


def _wait_for_lockstep(out: Path, run: subprocess.Popen, timeout_s: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert run.poll() is None, run.communicate()
        try:
            pids = json.loads((out / "processes.json").read_text())["pids"]
            if "lockstep from tick" in (out / "sitl.log").read_text():
                return pids
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError("the run did not reach lockstep")


def _wait_for_sim_time(out: Path, run: subprocess.Popen, sim_s: float, timeout_s: float = 90.0) -> float:
    """Wait until the SITL's summary checkpoint says at least ``sim_s`` of simulation ran; return it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert run.poll() is None, run.communicate()
        try:
            t = float(json.loads((out / "sitl_summary.json").read_text())["sim_time_s"])
            if t >= sim_s:
                return t
        except (OSError, ValueError, KeyError, TypeError):
            pass
        time.sleep(0.1)
    raise AssertionError(f"the run did not reach {sim_s} s of simulation")


@pytest.mark.parametrize("victim", ["sitl", "fc"])
def test_kill_9_leaves_a_partial_result_up_to_the_crash(tmp_path, victim):
    out = tmp_path / "run"
    run = subprocess.Popen([sys.executable, "-m", "foldquad.cli", "run", "--scenario", "hover", "--out", str(out),
                            "--duration-s", "120", "--speed", str(CRASH_SPEED)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pids = _wait_for_lockstep(out, run)
        # 16 s of simulation: even less the 4 s a crash may lose, past settle_time_s (8 s). Read from the
        # SITL's own checkpoint (sitl_summary.json, every 5 s of wall time), not slept: on a loaded machine
        # 4 s of wall time at --speed 4 were less than 8 s of simulation and left no statistics
        _wait_for_sim_time(out, run, 16.0)
        os.kill(pids[victim], signal.SIGKILL)
        _, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 1
    s = json.loads((out / "summary.json").read_text())
    # THEN summary.json says the run is incomplete, why, and has the statistics of what was flown
    assert s["complete"] is False
    role = "simulator (foldquad-sitl)" if victim == "sitl" else "controller (foldquad-fc)"
    assert role in s["reason"] and "SIGKILL" in s["reason"], s["reason"]
    assert s["position_error_max_m"]["z"] is not None and s["mission"]["items_total"] == 1
    # the crash time: the survivor's last tick (it flushed everything at its own exit)
    if victim == "sitl":
        t_crash = json.loads((out / "fc_summary.json").read_text())["last_tick_t_s"]
    else:
        t_crash = json.loads((out / "sitl_summary.json").read_text())["sim_time_s"]
    assert t_crash > 5.0
    # the killed process loses at most one wall second of log: CRASH_SPEED s of simulation
    # (+ 0.1 s: pacing and the tick in progress)
    killed_log = read_flight_log(out / f"{victim}_log.arrows")
    t_logged = (killed_log.rows if victim == "sitl" else killed_log.columns["t_us"][-1] * 1e-6 + 0.01)
    t_logged = t_logged * 0.01 if victim == "sitl" else t_logged
    assert t_crash - CRASH_SPEED - 0.1 <= t_logged <= t_crash + 0.01, (t_logged, t_crash)
    # sim_time_s is the SITL's logged time: close to the crash by the same bound
    assert t_crash - CRASH_SPEED - 0.1 <= s["sim_time_s"] <= t_crash + 0.01, (s["sim_time_s"], t_crash)
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) - 1 == round(s["sim_time_s"] * 100)
    assert "partial result" in err and "complete: false" in err, err
    # AND foldquad plot draws the partial run
    r = subprocess.run([sys.executable, "-m", "foldquad.cli", "plot", str(out)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert (out / "position.png").is_file() and (out / "torques.png").is_file()


def test_the_duration_cap_that_cuts_a_mission_short_is_reported(tmp_path):
    from foldquad.run.orchestrator import run_mavlink
    # GIVEN the square mission (~100 s to the disarm) capped at 30 s of simulation
    res = run_mavlink("square_mission", tmp_path / "run", duration_s=30.0)
    # THEN the run fails (the mission is not complete) and says the cap ended it
    assert not res.ok and res.failed == "gcs", res.message
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["end"]["reason"] == "duration_cap" and s["end"]["cut_short_by_cap"], s["end"]
    assert s["end"]["duration_cap_s"] == 30.0 and "30 s" in s["end"]["message"]
    assert s["sim_time_s"] == pytest.approx(30.0, abs=0.011)   # the cap, to one tick
    assert s["complete"]   # both processes ended normally: the data is whole


#: Short soak: simulated seconds after the warm-up over which RSS growth is measured.
SOAK_WINDOW_S = 120.0
#: Bound on the RSS growth in that window, MB. Keeping one controller row per tick (the old
#: in-memory logs, ~225 MB per simulated hour by `foldquad bench lifetime`'s baseline) would
#: grow 7.5 MB in 120 s; the allocator's arenas step by up to ~1 MB, hence 2 MB.
SOAK_GROWTH_BOUND_MB = 2.0


def test_short_soak_memory_stays_flat_and_sigterm_ends_both_within_2_s(tmp_path):
    from foldquad.bench.lifetime import bench_lifetime
    # GIVEN the by-hand vehicle hovering at --speed max for 30 s + 120 s of simulation
    r = bench_lifetime((30.0 + SOAK_WINDOW_S) / 3600.0, sample_period_s=0.5, log_dir=tmp_path, warmup_sim_s=30.0)
    # (150 s is well inside the battery's endurance: the vehicle hovers throughout)
    assert r["start_altitude_m"] > 1.5   # the soak starts once it climbed above 1.5 m
    assert r["final_altitude_m"] == pytest.approx(2.0, abs=0.1)
    # THEN neither process holds per-tick data in memory
    for name, v in r["rss_mb"].items():
        assert v["end"] - v["after_warmup"] < SOAK_GROWTH_BOUND_MB, (name, v)
    # AND the logs grew on disk instead (SITL 33 float64 columns x 100 Hz x 150 s > 3.9 MB)
    assert r["log_bytes"]["sitl_log.arrows"] > 33 * 8 * 100 * 150
    assert r["log_bytes"]["gcs.tlog"] > 0
    # AND SIGTERM ended both, exit 0, within 2 s
    ex = r["exit_after_sigterm"]
    assert {k: v["code"] for k, v in ex.items()} == {"sitl": 0, "fc": 0}, ex
    assert all(v["wall_s"] < STOP_EXIT_S for v in ex.values()), ex
