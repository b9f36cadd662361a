"""The EKF flying the in-process closed loop on the SITL's sensor suite (``--estimator ekf``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.config import ConfigError, Section
from foldquad_core.scenario import load_scenario, scenario_from_section
from foldquad.sim.closed_loop import timed_run
from firmware_model.control.flight_controller import ControllerTuning

AF = load_airframe()


@pytest.fixture(scope="module")
def hover_ekf():
    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=20.0)
    return timed_run(sc, AF, ControllerTuning.load(), estimator="ekf", aiding="mocap")


def test_ekf_with_mocap_holds_the_issue_bounds_in_hover(hover_ekf):
    _, s = hover_ekf
    e = s["estimator"]
    assert e["kind"] == "ekf" and e["aiding"] == "mocap"
    # the issue's targets: estimate position RMS <= 1 cm per axis, attitude RMS <= 0.5 deg
    # (measured 0.4 mm and 0.015 deg)
    assert all(v <= 0.01 for v in e["position_error_rms_m"]), e
    assert all(v <= 0.5 for v in e["attitude_error_rms_deg"].values()), e
    # every sensor still trusted; the gates rejected next to nothing of 2000 mocap samples
    assert all(e["trusted"].values()) and e["events"] == []
    assert sum(e["innovation_rejections"].values()) <= 5
    assert e["update_p99_us"] is not None and e["update_p99_us"] > 0
    # and the flight keeps the paper's hover bounds (X only in these 20 s)
    assert s["position_error_max_m"]["x"] < 0.04 and s["position_error_max_m"]["z"] < 0.02


def test_ekf_on_mocap_is_the_default_and_truth_reports_its_noise():
    sc = load_scenario("hover", AF.formation_names)
    # the onboard EKF on motion capture is what every scenario flies unless told otherwise (issue 17)
    assert sc.estimator == "ekf" and sc.aiding == "mocap"
    sc = dataclasses.replace(sc, duration_s=10.0, estimator="truth")
    _, s = timed_run(sc, AF, ControllerTuning.load())
    e = s["estimator"]
    assert e["kind"] == "truth" and e["update_p99_us"] is None
    # the scenario's estimate noise is 2 mm per axis: its RMS within 20 % after settling
    assert all(0.0016 <= v <= 0.0024 for v in e["position_error_rms_m"]), e


def test_scenario_keys_validated():
    base = {"name": "x", "duration_s": 1.0, "waypoints": [{"position_ned_m": [0, 0, -1]}]}
    sc = scenario_from_section(Section(dict(base, estimator="ekf", aiding="gps"), "f.yaml"), AF.formation_names)
    assert (sc.estimator, sc.aiding) == ("ekf", "gps")
    with pytest.raises(ConfigError, match="estimator"):
        scenario_from_section(Section(dict(base, estimator="kalman"), "f.yaml"), AF.formation_names)
    with pytest.raises(ConfigError, match="aiding"):
        scenario_from_section(Section(dict(base, aiding="vio"), "f.yaml"), AF.formation_names)


def test_cli_refuses_an_unknown_estimator(capsys):
    from foldquad.cli import main
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--estimator", "kalman"])
    assert exc.value.code == 2
    assert "--estimator" in capsys.readouterr().err


def test_estimator_status_and_health_bits_follow_the_ekf():
    """ESTIMATOR_STATUS from the EKF's status; a distrusted sensor clears its SYS_STATUS bit."""
    import types

    import numpy as np

    from foldquad_core.mavlink2 import mavlink2 as mav
    from firmware_model.estimation.onboard import OnboardEstimator
    from firmware_model.estimation.synthetic import fly, replay
    from firmware_model.mavlink.telemetry_streams import TelemetryStreams
    from firmware_model.sensor_health import SensorHealthMonitor

    onboard = OnboardEstimator.build(AF, "mocap", (0.0, 0.0, -2.0), 0.01)
    replay(onboard.ekf, fly(3.0, np.random.default_rng(1), motion=0.2), aiding=("mocap",))
    health = SensorHealthMonitor()
    com = types.SimpleNamespace(estimator=onboard, sensor_health=health)
    tel = TelemetryStreams.__new__(TelemetryStreams)
    tel.mav, tel.commander = mav.MAVLink(None, 1, 1), com
    m = tel.estimator_status()
    # attitude, velocity and relative position valid: a healthy mocap-aided filter
    want = mav.ESTIMATOR_ATTITUDE | mav.ESTIMATOR_VELOCITY_HORIZ | mav.ESTIMATOR_POS_HORIZ_REL
    assert m.flags & want == want
    assert 0.0 <= m.pos_horiz_ratio < 1.0 and 0.0 < m.pos_horiz_accuracy < 0.01
    com.estimator = None
    assert tel.estimator_status() is None                   # flying on truth: no ESTIMATOR_STATUS
    # the EKF's verdict clears the health bit that SYS_STATUS reports, and its recovery sets it again
    health.set_estimator_verdict("mag", "innovations beyond the gate")
    assert "mag" in health.unhealthy
    health.set_estimator_verdict("mag", None)
    assert "mag" not in health.unhealthy


@pytest.mark.parametrize("unit, ftype", [("mag", "wrong"), ("gyro", "garbage"), ("accel", "garbage")])
def test_injected_sensor_fault_is_caught_in_flight(unit, ftype):
    """A sensor fault injected in a hover on the EKF: the sensor distrusted within 3 s (the issue's bound)."""
    from foldquad_core.scenario import ScheduledFault
    from foldquad_core.faults import fault_from_names

    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=16.0,
                             faults=(ScheduledFault(12.0, fault_from_names(unit, ftype, 0)),))
    _, s = timed_run(sc, AF, ControllerTuning.load(), estimator="ekf", aiding="mocap")
    lost = [e for e in s["estimator"]["events"] if e["event"] == "distrusted"]
    assert lost and lost[0]["sensor"] == unit, s["estimator"]["events"]
    assert 12.0 <= lost[0]["t_s"] <= 15.0
    if unit in ("mag", "accel"):
        # motion capture (and for the accelerometer the thrust model) still hold the estimate: the
        # hover keeps the paper's bounds (measured with accel GARBAGE: 9 / 9 / 4 mm)
        assert s["position_error_max_m"]["x"] < 0.04 and s["position_error_max_m"]["z"] < 0.02


@pytest.mark.parametrize("ftype", ["wrong", "garbage"])
@pytest.mark.parametrize("seed", [1, 2])
def test_gyro_fault_in_a_hover_lands_in_place_on_the_motion_capture_rates(ftype, seed):
    """Issue 17: a gyro set to WRONG (turned 90 deg about z) or GARBAGE in a hover on the EKF with
    motion capture: its health bit cleared within 3 s, no fly-away (within 1.5 m), landed where it was."""
    import numpy as np

    from foldquad_core.faults import fault_from_names
    from foldquad_core.scenario import ScheduledFault
    from foldquad.sim.closed_loop import run_closed_loop

    # GIVEN the hover at 2 m (hold point 0, 0), the gyro failing at 12 s
    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=25.0, seed=seed,
                             faults=(ScheduledFault(12.0, fault_from_names("gyro", ftype, 0)),))
    log = run_closed_loop(sc, AF, ControllerTuning.load(), seed=seed, apply_faults=True, estimator="ekf",
                          aiding="mocap")
    d = log.data
    after = d["t_s"] >= 12.0
    # THEN the EKF distrusts the gyro (the health bit) within 3 s (measured 0.04 s GARBAGE: 5 refused in a row, 1.1-1.5 s WRONG) ...
    lost = [e for e in log.estimator["events"] if e["event"] == "distrusted"]
    assert lost and lost[0]["sensor"] == "gyro" and 12.0 <= lost[0]["t_s"] <= 15.0, log.estimator["events"]
    # ... the failsafe lands (the flight logic's event names the sensor) ...
    fs = [e for e in log.failsafe_events if e["event"] == "gyro_lost"]
    assert fs and fs[0]["action"] == "land", log.failsafe_events
    # ... the vehicle stays within 1.5 m of the hold point (measured <= 0.05 m) and is on the ground at the
    # end, disarmed, within 0.15 m of it (measured <= 0.05 m: 3x that)
    hor = np.hypot(d["x_m"][after], d["y_m"][after])
    assert hor.max() < 1.5, hor.max()
    assert abs(d["z_m"][-1]) < 0.01 and hor[-1] < 0.15, (d["z_m"][-1], hor[-1])
    assert d["thrust_cmd_n"][-1] == 0.0 and not any("attitude_failure" == e["event"] for e in log.failsafe_events)
    assert log.estimator["stats"]["gyro_fallback_ticks"] > 0


@pytest.mark.parametrize("ftype, seed", [("wrong", 1), ("wrong", 2), ("wrong", 3), ("wrong", 4), ("wrong", 5),
                                         ("garbage", 1)])
def test_gyro_fault_with_gps_aiding_is_not_a_fly_away(ftype, seed):
    """Issue 17 with GPS aiding: nothing measures the attitude fast enough to replace the gyro, so a gyro that
    fails ends the flight where the vehicle is. GARBAGE is refused at its first samples; WRONG (turned 90 deg
    about z) reads plausible rates, and its angular acceleration departs from the motor torques' within
    ~0.1 s (FQ_GYR_TQ_GATE): distrusted, the health bit cleared, flight terminated, the vehicle falls within
    centimetres of the hold point (before the check: the attitude failure detector 0.81-0.96 s after the
    fault, 1.26-2.66 m away, seeds 1-5)."""
    import re

    import numpy as np

    from foldquad_core.faults import fault_from_names
    from foldquad_core.scenario import ScheduledFault
    from foldquad.sim.closed_loop import run_closed_loop

    # GIVEN the GPS hover at 2 m, the gyro failing at 12 s (WRONG: 10 s on, past when the pass per window that
    # stands in for the motion capture's check would have trusted it again, 20.0 s before that was stopped)
    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=22.0 if ftype == "wrong" else 16.0,
                             seed=seed,
                             faults=(ScheduledFault(12.0, fault_from_names("gyro", ftype, 0)),))
    log = run_closed_loop(sc, AF, ControllerTuning.load(), seed=seed, apply_faults=True, estimator="ekf",
                          aiding="gps")
    d = log.data
    after = d["t_s"] >= 12.0
    k0 = int(np.argmax(after))
    hor = np.hypot(d["x_m"][after] - d["x_m"][k0], d["y_m"][after] - d["y_m"][k0])   # from the hold point
    ev = {e["event"]: e for e in log.failsafe_events}
    # THEN the EKF distrusts the gyro (its health bit) within 3 s -- measured 0.04 s GARBAGE (5 refused in a
    # row), 0.11-0.18 s WRONG (seeds 1-5) -- for the reason that fits the fault ...
    lost = [e for e in log.estimator["events"] if e["event"] == "distrusted"]
    assert lost and lost[0]["sensor"] == "gyro" and 12.0 <= lost[0]["t_s"] <= 15.0, log.estimator["events"]
    want = "motor torques" if ftype == "wrong" else "out of range|jumps"
    assert re.search(want, lost[0]["reason"]), lost[0]
    # ... the failsafe terminates on the gyro's loss before the attitude failure detector would have (it took
    # 0.81-0.96 s), the motors are off and the vehicle is on the ground at the end ...
    assert ev["gyro_lost"]["action"] == "terminate" and ev["gyro_lost"]["t_s"] - 12.0 <= 0.3, log.failsafe_events
    assert "attitude_failure" not in ev, log.failsafe_events
    assert abs(d["z_m"][-1]) < 0.01 and d["thrust_cmd_n"][-1] == 0.0
    # ... and it fell within 0.3 m of the hold point from 2 m (the issue's bound is 1.5 m; measured 0.030-0.107 m
    # WRONG, 0.055 m GARBAGE seed 1: about 3x the worst)
    assert hor.max() < 0.3, hor.max()
    # ... and a gyro shown wrong stays distrusted on the ground (its health bit stays clear)
    assert [e["event"] for e in log.estimator["events"] if e["sensor"] == "gyro"] == ["distrusted"]
    assert log.estimator["trusted"]["gyro"] is False


@pytest.mark.parametrize("scenario, seed", [("hover", 2), ("square", 3)])
def test_the_gyro_torque_check_never_trips_a_healthy_gps_flight(scenario, seed):
    """The gyro/torque check (FQ_GYR_TQ_GATE 5 rad/s^2) beside healthy GPS flights: the hover with its three
    formation changes and the square (turns, changes mid-side) judge tens of windows and stay far under the
    gate (measured over GPS hovers 1-10, squares 1-3: at most 0.57 rad/s^2; every airborne window, judged or
    not, at most 0.59 on d3e68e1), and nothing is distrusted."""
    from foldquad.sim.closed_loop import run_closed_loop

    sc = dataclasses.replace(load_scenario(scenario, AF.formation_names), seed=seed)
    log = run_closed_loop(sc, AF, ControllerTuning.load(), seed=seed, estimator="ekf", aiding="gps")
    st = log.estimator["stats"]
    assert not log.estimator["events"] and not log.failsafe_events, (log.estimator["events"], log.failsafe_events)
    # judged at all (the take-off's settling and a calm hover's noise-level rates are not) ...
    assert st["gyro_torque_judged"] >= 20, st
    # ... and at most a fifth of the gate (measured 0.571 hover seed 2, 0.339 square seed 3)
    assert st["gyro_torque_max_rad_s2"] < 1.0, st


def test_accel_wrong_is_undetectable_in_a_hover_and_harmless(monkeypatch):
    """docs/estimation.md's claim, numerically: an accelerometer turned 90 deg about body z reads in a hover
    what a good one reads, but for twice its horizontal specific force (drag, lever arm), far under its
    own noise: nothing can tell, and the EKF flies on it as well."""
    import numpy as np

    from foldquad_core.faults import fault_from_names
    from foldquad_core.scenario import ScheduledFault
    from foldquad.sim import closed_loop as cl

    seen: list[tuple] = []
    step = cl.SimulatedSensorsEstimator.step

    def beside(self, sim, k, act):
        est = step(self, sim, k, act)
        if sim.time_s >= 12.0:
            seen.append(sim.imu_gc_tuple()[1])        # the tick's noise-free specific force (the suite's sample)
        return est

    monkeypatch.setattr(cl.SimulatedSensorsEstimator, "step", beside)
    sc = dataclasses.replace(load_scenario("hover", AF.formation_names), duration_s=20.0,
                             faults=(ScheduledFault(12.0, fault_from_names("accel", "wrong", 0)),))
    log = cl.run_closed_loop(sc, AF, ControllerTuning.load(), apply_faults=True, estimator="ekf", aiding="mocap")
    f = np.array(seen)
    # the turn (x, y, z) -> (y, -x, z) changes a sample by sqrt(2) |f_xy|: measured max 5e-4 m/s^2, under the
    # BMI088's 0.0157 m/s^2 white noise per 100 Hz sample (0.01 asserted) and the thrust-model check's 3 m/s^2
    turned = np.column_stack([f[:, 1], -f[:, 0], f[:, 2]])
    assert np.abs(turned - f).max() < 0.01, np.abs(turned - f).max()
    assert np.all(np.abs(f[:, 2] + 9.81) < 0.2)           # thrust along body z carries the weight
    # the EKF keeps trusting it and the hover keeps the paper's bounds (measured 9 / 23 / 2 mm after the fault)
    assert not any(e["sensor"] == "accel" for e in log.estimator["events"]), log.estimator["events"]
    d = log.data
    after = (d["t_s"] >= 12.0)
    assert np.abs(d["x_m"][after]).max() < 0.04 and np.abs(d["y_m"][after]).max() < 0.04
    assert np.abs(d["z_m"][after] + 2.0).max() < 0.02


def test_ekf_parameters_over_mavlink_registry():
    """With the EKF flying, its EKF2_* parameters are in the registry, bounded as declared, and live."""
    from firmware_model.control.flight_controller import FlightController
    from firmware_model.estimation.onboard import OnboardEstimator
    from firmware_model.parameters import build_registry

    ctrl = FlightController(AF, ControllerTuning.load(), 100, "X")
    onboard = OnboardEstimator.build(AF, "mocap", (0.0, 0.0, 0.0), 0.01)
    assert "EKF2_GYR_NOISE" not in build_registry(ctrl).names()          # flying on truth: none
    reg = build_registry(ctrl, estimator=onboard)
    for name in ("EKF2_GYR_NOISE", "EKF2_ACC_NOISE", "EKF2_EV_DELAY", "EKF2_EVP_GATE", "EKF2_GPS_P_NOISE",
                 "EKF2_MAG_GATE", "EKF2_IMU_POS_X", "FQ_EKF_FAULT_T"):
        assert name in reg.names(), name
    assert reg.set("EKF2_EVP_GATE", 3.0).accepted and onboard.ekf.params.ev_pos_gate_sd == 3.0
    r = reg.set("EKF2_GYR_NOISE", 5.0)                                     # max 0.1 rad/s
    assert not r.accepted and onboard.ekf.params.gyro_noise_rad_s == pytest.approx(0.004)


def test_square_start_on_ekf_arms_once_the_filter_has_converged():
    # GIVEN the square's first 3 s on the EKF with motion capture (default controller, seed 2)
    sc = dataclasses.replace(load_scenario("square", AF.formation_names), duration_s=3.0)
    log, s = timed_run(sc, AF, ControllerTuning.load(), estimator="ekf", aiding="mocap")
    d = log.data
    t = d["t_s"]
    tq = np.abs(np.stack([d[f"torque_cmd_{a}_nm"] for a in "xyz"], axis=1))
    # THEN the script arms when FQ_ARM_ATT_SD is met (0.65 s; the covariance does not depend on the
    # noise draws), and until then nothing is commanded: no thrust, no torque
    armed = t >= 0.65 - 1e-9
    assert np.all(d["thrust_cmd_n"][~armed] == 0.0) and np.all(tq[~armed] == 0.0)
    assert d["thrust_cmd_n"][armed][0] > 9.0
    # ... and the error statistics start settle_time_s after the arming, not after t = 0 (the
    # take-off starts at the arming; summary.json says both)
    assert s["armed_at_s"] == pytest.approx(0.65, abs=1e-9)
    assert s["settled_after_s"] == pytest.approx(sc.settle_time_s + 0.65, abs=1e-9)
    # AND the start keeps the square's 0.02 N m. Before (armed at t = 0 on a 10 ms old filter): yaw
    # 0.0212 N m at 0.01 s (the first pose's 0.29 deg yaw error, passed at once to the yaw loop) and
    # pitch 0.0222 at 0.5 s (the velocity learnt from the first poses in flight). Measured now: 0.0169 /
    # 0.0143 / 0.0048; the yaw's bound 0.01 is the steady gyro-noise answer (0.0075 over the whole
    # square) with margin, far below the 0.0212 of before
    assert tq[:, 2].max() < 0.01, tq[:, 2].max()
    assert tq[:, :2].max() < 0.02, tq[:, :2].max(axis=0)
