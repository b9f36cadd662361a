"""The two-process HIL link: lockstep runs against `foldquad sim`, determinism, and a live SITL
fed with garbage, truncated packets and bad control values."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from foldquad_core.hil import codec as hc
from foldquad_core.airframe import load_airframe
from foldquad.sim.closed_loop import run_closed_loop
from foldquad_core.config import CONFIGS_DIR
from foldquad_core.flight_log import read_flight_log
from foldquad_core.hil.stream import MavlinkFramer, MavlinkStream, connect_with_retry, hil_port
from foldquad.run.supervisor import find_free_instance
from foldquad.run.orchestrator import run_mavlink
from foldquad_core.hil.link_config import load_link_config
from foldquad_core.scenario import load_scenario
from foldquad_sitl.baro_model import BaroConfig, BaroModel
from foldquad_sitl.imu_model import ImuConfig, ImuModel
from foldquad_core.messages import ActuatorCommand, ImuSample
from firmware_model.control.flight_controller import ControllerTuning

pytestmark = pytest.mark.mavlink
mav = hc.mavlink2

#: Fields measured on the wall clock: they differ between any two runs.
WALL_FIELDS = ("wall_time_s", "real_time_factor", "total_wall_time_s", "timing", "processes")


def short_scenario(tmp_path: Path, duration_s: float = 4.0, settle_s: float = 2.0,
                   estimator: str | None = None) -> Path:
    """The hover scenario, shortened, with error statistics from ``settle_s`` on (and the
    ``estimator`` given, else the scenario's default)."""
    d = yaml.safe_load((CONFIGS_DIR / "scenarios" / "hover.yaml").read_text())
    d.update(duration_s=duration_s, settle_time_s=settle_s, formation_schedule=[{"time_s": 2.0, "formation": "H"}])
    if estimator is not None:
        d["estimator"] = estimator
    d["name"] = "hover_short"
    p = tmp_path / "hover_short.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def strip_wall(summary: dict) -> dict:
    s = {k: v for k, v in summary.items() if k not in WALL_FIELDS}
    # solve times are wall-clock measurements too; failure counts are not
    s["solver"] = {k: {"failures": v["failures"]} for k, v in s["solver"].items()}
    s["link"] = {k: v for k, v in s["link"].items() if k != "sitl_stream"}
    # a deadline miss is a compute time over the tick, in wall time: on a loaded machine one run
    # has one where the other has none (seen at load 6: fc deadline_misses 0 vs 1)
    s["link"]["fc_counters"] = {k: v for k, v in s["link"]["fc_counters"].items()
                                if not k.startswith("deadline_misses")}
    # so is the EKF's cost per tick (summary.json's estimator section)
    if isinstance(s.get("estimator"), dict):
        s["estimator"] = {k: v for k, v in s["estimator"].items() if not k.endswith("_us")}
    return s


def read_csv(path: Path) -> dict[str, np.ndarray]:
    rows = list(csv.DictReader(path.open()))
    return {c: np.array([float(r[c]) for r in rows]) for c in rows[0] if c != "formation"}


def test_lockstep_hover_matches_in_process_sim(tmp_path):
    # GIVEN the hover scenario cut to 10 s (error statistics from 8 s, as in the file)
    out = tmp_path / "run"
    res = run_mavlink("hover", out, duration_s=10.0)
    # THEN both processes finished and the run folder is complete
    assert res.ok, res.message + res.details
    for f in ("summary.json", "timeseries.csv", "sitl.log", "fc.log"):
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "lockstep"
    assert s["sim_time_s"] == pytest.approx(10.0)
    assert s["link"]["lockstep_start_tick"] == 0          # no freewheeling tick: starts at t = 0
    assert s["link"]["sitl_counters"]["replies"] == 1000  # exactly one reply per HIL_SENSOR
    assert s["link"]["sitl_counters"]["stale_replies"] == 0
    assert s["mission"] == {"items_total": 1, "items_reached": 1}
    assert set(s["timing"]) >= {"compute_p50_us", "compute_p99_us", "compute_max_us", "deadline_misses",
                                "tick_jitter_p99_us", "late_actuator_msgs"}
    assert s["timing"]["compute_p50_us"] > 0
    # AND the result matches the in-process loop of the same seed
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=10.0)
    ref = run_closed_loop(sc, af, ControllerTuning.load(), seed=sc.seed)
    ts = read_csv(out / "timeseries.csv")
    for c in ("x_m", "y_m", "z_m"):
        # the only difference is float32 on the wire (~1e-7 relative): the trajectories must
        # agree far below the 2 mm of the issue; 1e-5 m leaves room for chaotic growth
        assert np.max(np.abs(ts[c] - ref.data[c])) < 1e-5, c
    e_run = s["position_error_max_m"]
    e_ref = {a: float(np.max(np.abs(ref.data[f"{a}_m"] - ref.data[f"ref_{a}_m"])[ref.data["t_s"] >= 8.0]))
             for a in "xyz"}
    for a in "xyz":
        # the criterion: within 10 % or 2 mm
        assert abs(e_run[a] - e_ref[a]) <= max(0.1 * e_ref[a], 0.002), (a, e_run[a], e_ref[a])


def test_lockstep_runs_are_deterministic(tmp_path):
    # GIVEN a 4 s hover with a formation change, run twice with the same seed
    scen = short_scenario(tmp_path)
    a = run_mavlink(scen, tmp_path / "a", seed=7)
    b = run_mavlink(scen, tmp_path / "b", seed=7)
    assert a.ok and b.ok, (a.message, b.message)
    sa = json.loads((tmp_path / "a" / "summary.json").read_text())
    sb = json.loads((tmp_path / "b" / "summary.json").read_text())
    # THEN everything except the wall-clock fields is identical
    assert strip_wall(sa) == strip_wall(sb)
    assert [f["name"] for f in sa["formations"]] == ["X", "H"]
    # AND so is the whole trajectory, bit for bit
    ta, tb = read_csv(tmp_path / "a" / "timeseries.csv"), read_csv(tmp_path / "b" / "timeseries.csv")
    for c in ("x_m", "y_m", "z_m", "thrust_cmd_n", "torque_cmd_x_nm", "est_z_m"):
        np.testing.assert_array_equal(ta[c], tb[c])
    # AND a different seed gives a different noise draw (the test can fail)
    c = run_mavlink(scen, tmp_path / "c", seed=8)
    assert c.ok
    tc = read_csv(tmp_path / "c" / "timeseries.csv")
    assert not np.array_equal(ta["est_z_m"], tc["est_z_m"])


def test_slowdown_delays_commands_and_counts_deadline_misses(tmp_path):
    # GIVEN a lockstep run whose commands take effect after 1000 x the compute time:
    # compute is >= ~50 us, so the delay is >= 50 ms > the 10 ms tick on every tick. On the truth:
    # the vehicle arms at t = 0 and lifts off within the first second (on the EKF it would arm
    # only at 0.65 s, once the filter has converged, and both runs would still sit on the ground)
    scen = short_scenario(tmp_path, duration_s=2.0, settle_s=1.0, estimator="truth")
    res = run_mavlink(scen, tmp_path / "slow", slowdown=1000.0)
    assert res.ok, res.message + res.details
    s = res.summary
    c = s["link"]["sitl_counters"]
    assert c["compute_reports"] == 200 and c["missing_compute_reports"] == 0
    # THEN (nearly) every tick is a deadline miss, and the applied thrust lags the command
    assert s["timing"]["deadline_misses"] >= 190
    ref = run_mavlink(scen, tmp_path / "fast")
    assert ref.ok
    slow_z = read_csv(tmp_path / "slow" / "timeseries.csv")["z_m"]
    fast_z = read_csv(tmp_path / "fast" / "timeseries.csv")["z_m"]
    # the delayed vehicle lifts off later: 1 s after the lockstep began it is measurably
    # lower (NED z larger). Each run is compared from its own first answered tick: until
    # the controller's first reply the SITL freewheels on the ground at real time, and on a
    # loaded machine that start-up can take a few ticks longer in one run than the other
    k_slow = s["link"]["lockstep_start_tick"] + 100
    k_fast = ref.summary["link"]["lockstep_start_tick"] + 100
    assert max(k_slow, k_fast) < 200, (k_slow, k_fast)   # both started within the first second
    assert slow_z[k_slow] > fast_z[k_fast] + 1e-3, (slow_z[k_slow], fast_z[k_fast])


def test_realtime_short_run_reports_jitter(tmp_path):
    scen = short_scenario(tmp_path, duration_s=2.0, settle_s=1.0)
    res = run_mavlink(scen, tmp_path / "rt", realtime=True)
    assert res.ok, res.message + res.details
    s = res.summary
    assert s["mode"] == "realtime"
    # all 200 ticks (2 s at 100 Hz) were run: simulated time and the tick accounting are
    # exact whatever the load on the machine. In real time the controller answers only the
    # newest of the HIL_SENSORs that queued up while it was descheduled, so its ticks plus
    # the skipped ones make 200. The SITL's ticks before the controller's first answer
    # (lockstep_start_tick: 4-6 here, the controller still starting) queue up and all but
    # the newest are skipped. After it a controller that keeps up skips only what a stall of
    # the machine queues: alone at load 1.2, 3-5 skipped in all with the start at tick 4-6
    # (none after it); beside three CPU hogs 0-3 after it; in the whole suite at load 2.5 once
    # 28 after it (the controller held off ~0.3 s once: a real-time run on a shared machine).
    # 50 (a quarter of the run) allows such a stall and still fails a controller that cannot
    # answer within the 10 ms period (it would skip every other tick or more: >= 100)
    assert s["sim_time_s"] == pytest.approx(2.0, abs=1e-9)
    f = s["link"]["fc_counters"]
    start = s["link"]["lockstep_start_tick"]
    assert start is not None and start < 100, start
    assert f["ticks"] + f["skipped_sensor_msgs"] == 200 and f["skipped_sensor_msgs"] <= start + 50, (f, start)
    c = s["link"]["sitl_counters"]
    # each tick either got its reply or is counted missing (the reply to the last tick
    # arrives after the run ended); nothing is applied out of order
    assert c["replies"] + c["missing_replies"] == 200 and c["missing_replies"] >= 1
    assert c["stale_replies"] == 0 and c["future_replies"] == 0
    # paced to the wall clock: tick k starts no earlier than k x 10 ms after the first, so
    # the run can never be faster than real time (0.01: the rounding of the factor to two
    # decimals and the one tick the loop does not wait for). A loaded machine only makes
    # it slower, so no upper bound on the wall time is asserted
    assert s["real_time_factor"] <= 1.01
    t = s["timing"]
    # jitter = wall start of each tick minus its schedule, measured from the first
    # answered tick; 100 ms (ten ticks) bounds a pacer that keeps real time even on this
    # shared machine (measured 0.7 ms p99 idle)
    assert s["link"]["lockstep_start_tick"] is not None
    assert 0.0 <= t["tick_jitter_p50_us"] <= t["tick_jitter_p99_us"] < 100_000.0
    # the controller answers in ~0.1-1 ms, far inside the 10 ms tick: almost no late replies.
    # 50, as for the skipped HIL_SENSORs above: the stall of a shared machine that skips them
    # makes the replies around it late too (the clean-clone suite once had 22); a controller
    # slower than the tick makes nearly all 200 late
    assert t["late_actuator_msgs"] <= 50
    # AND it flew: the first 2 s of the take-off to the 2 m hover (the 60 s hover item is
    # not reached yet), tracking the climbing reference from the 1 s settle time on within
    # the paper's horizontal hover bounds (0.04 m) and 0.05 m vertically (measured 0.002 /
    # 0.005 / 0.021 m; a late reply on a loaded machine holds a command one tick longer)
    assert s["mission"] == {"items_total": 1, "items_reached": 0}
    e = s["position_error_max_m"]
    assert e["x"] < 0.04 and e["y"] < 0.04 and e["z"] < 0.05, e
    # AND the attitude MPC kept its constraints: every command it sent within |tau| <= 0.1 N m and
    # within 0.03 N m of its previous one (its own log, 1e-9 for float rounding)
    fc_log = read_flight_log(tmp_path / "rt" / "fc_log.arrows")
    sent = np.stack([np.asarray(fc_log.columns[f"torque_cmd_{a}_nm"]) for a in "xyz"], axis=1)
    assert len(sent) == f["ticks"] and np.abs(sent).max() <= 0.1 + 1e-9
    assert np.abs(np.diff(sent, axis=0)).max() <= 0.03 + 1e-9
    # the run's series (its answer where the controller answered the tick, else what the SITL
    # applied) holds the rate limit between any two ticks the controller answered (its consecutive
    # commands); next to a tick without a reply it may step further: the SITL held the last command
    # while the controller was held off, and its next answer went on from its own last one (the
    # clean-clone suite once had one such step, 0.06 N m after 4 unanswered ticks, load 2.2)
    sitl_log = read_flight_log(tmp_path / "rt" / "sitl_log.arrows")
    answered = np.asarray(sitl_log.columns["reply_received"]) == 1.0
    rows = list(csv.DictReader((tmp_path / "rt" / "timeseries.csv").open()))
    flown = np.array([[float(r[f"torque_cmd_{a}_nm"]) for a in "xyz"] for r in rows])
    steps = np.abs(np.diff(flown, axis=0)).max(axis=1) > 0.03 + 1e-9
    assert len(flown) == len(answered) == 200
    both = answered[:-1] & answered[1:]
    assert not np.any(steps & both), np.flatnonzero(steps & both)
    assert s["constraint_violations"] == int(np.count_nonzero(steps))   # what the summary counted


# -- a live SITL driven by the test as its controller ------------------------------------
def _start_sitl(tmp_path: Path, instance: int, duration_s: float) -> subprocess.Popen:
    scen = short_scenario(tmp_path, duration_s=duration_s, settle_s=0.5)
    return subprocess.Popen(
        [sys.executable, "-m", "foldquad_sitl.sitl_process", "--instance", str(instance), "--scenario",
         str(scen), "--speed", "max", "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def test_garbage_truncated_and_bad_values_are_skipped_and_counted(tmp_path):
    link, _ = load_link_config()
    instance = find_free_instance()
    proc = _start_sitl(tmp_path, instance, duration_s=2.0)
    try:
        stream = MavlinkStream(connect_with_retry("127.0.0.1", hil_port(instance), 30.0), name="test-fc")
        framer = MavlinkFramer()
        rng = np.random.default_rng(3)
        sensors = 0
        end = False
        while True:
            try:
                msgs = stream.recv_messages(10.0)
            except Exception:   # LinkClosedError: the SITL is done
                break
            for m in msgs:
                if type(m).id == mav.MAVLINK_MSG_ID_HEARTBEAT and m.system_status == mav.MAV_STATE_POWEROFF:
                    end = True
                if type(m).id != mav.MAVLINK_MSG_ID_HIL_SENSOR:
                    continue
                t_us = m.time_usec
                cmd = ActuatorCommand(t_us, np.zeros(3), 0.0, np.full(4, np.pi / 4), armed=False)
                reply = hc.encode_actuator_controls(cmd, link.scaling)
                if sensors == 20:
                    # line garbage before the reply
                    stream._sock.sendall(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
                elif sensors == 40:
                    # a packet cut short, then the good reply
                    stream._sock.sendall(framer.encode(reply)[:20])
                elif sensors == 60:
                    reply.controls[0] = float("nan")   # rejected: the previous torque is kept
                    reply.controls[3] = 5.0            # clamped to the thrust maximum
                stream.send(reply)
                sensors += 1
        stream.close()
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = proc.stdout.read().decode()
    assert rc == 0, out
    assert end, "no end-of-run heartbeat"
    s = json.loads((tmp_path / "sitl_summary.json").read_text())
    # THEN every tick was answered and the loop carried on to the end
    assert sensors == 200
    assert s["counters"]["replies"] == 200 and s["counters"]["stale_replies"] == 0
    # AND the bad input was skipped and counted
    assert s["link"]["bytes_skipped"] >= 300 + 20 - 10   # garbage + the truncated packet (header may resync)
    assert s["link"]["truncated"] >= 1
    assert s["counters"]["rejected_channels"] == 1 and s["counters"]["clamped_channels"] == 1
    log = read_flight_log(tmp_path / "sitl_log.arrows")
    assert log.rows == 200 and not log.truncated
    assert np.all(np.isfinite(log.columns["applied_torque_x_nm"]))


def test_sensor_model_adds_seeded_bias_and_noise():
    # the IMU and barometer of HIL_SENSOR (foldquad_sitl.imu_model, baro_model), their drifts off
    # so that the mean offset is the turn-on bias alone
    imu_cfg = ImuConfig(gyro_bias_instability_rad_s=0.0, accel_bias_instability_m_s2=0.0,
                        accel_noise_density_m_s2_sqrt_hz=0.002, accel_turn_on_bias_m_s2=0.05)
    a, b = ImuModel(imu_cfg, 100, np.random.default_rng(5)), ImuModel(imu_cfg, 100, np.random.default_rng(5))
    ideal_acc, ideal_gyro = (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)
    sa = [a.measure(ideal_acc, ideal_gyro) for _ in range(4000)]
    sb = [b.measure(ideal_acc, ideal_gyro) for _ in range(4000)]
    assert sa[10] == sb[10]   # seeded
    acc = np.array([s[0] for s in sa])
    # mean offset = the drawn bias (σ of the mean 0.02/√4000 = 3e-4 m/s²: 5σ tolerance)
    np.testing.assert_allclose(acc.mean(axis=0) - ideal_acc, a.accel_turn_on_bias_m_s2, atol=1.6e-3)
    # spread = the white noise, density 0.002 × √100 Hz = 0.02 (sample σ of 4000 draws: ±~2 %, 10 % tolerance)
    np.testing.assert_allclose(acc.std(axis=0), 0.02, rtol=0.1)
    # the pressure altitude follows the noisy pressure (about 8.3 m per hPa near sea level)
    baro = BaroModel(BaroConfig(noise_hpa=0.01, drift_hpa=0.0, turn_on_offset_hpa=0.1), 100, np.random.default_rng(5))
    p_true = 1013.25 * (1 - 2.25577e-5 * 2.0) ** 5.25588
    r = [baro.measure(p_true) for _ in range(4000)]
    alt = np.array([x[1] for x in r])
    p = np.array([x[0] for x in r])
    assert np.corrcoef(alt, p)[0, 1] < -0.999
    assert abs(np.mean(alt) - 2.0 + 8.3 * baro.turn_on_offset_hpa) < 0.05


