"""PX4's attitude failure detection (FD_FAIL_R / FD_FAIL_P with their trigger times) and its action.

The detector (firmware_model/control/failure_detector.py) runs inside the controller on the
estimated roll and pitch; the flight logic (commander, scenario driver) records the event
and ends the flight (docs/failsafes.md, "Attitude failure").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.faults import make_fault
from foldquad_core.scenario import load_scenario
from firmware_model.control.failure_detector import (ATTITUDE_ACTION_LOCKDOWN, ATTITUDE_ACTION_TERMINATE,
                                                     ATTITUDE_ACTION_WARN, CBRK_FLIGHTTERM_KEY,
                                                     AttitudeFailureDetector, FailureDetectorConfig,
                                                     attitude_beyond_limits, attitude_failure_action,
                                                     load_failure_detector_config)
from firmware_model.control.flight_controller import ControllerTuning
from firmware_model.parameters import build_registry
from foldquad.sim.closed_loop import run_closed_loop
from foldquad_sitl.fault_injection import FaultConfig, SitlFaults

from test_commander import Loop

DT = 0.01   # the 100 Hz controller tick


def _fly(det: AttitudeFailureDetector, angles_deg, axis: str = "roll", armed_for0_s: float = 10.0):
    """Feed one angle per tick from t = 0; return (tick index, failure) of the trip, or (None, None)."""
    for k, a in enumerate(angles_deg):
        r, p = (math.radians(a), 0.0) if axis == "roll" else (0.0, math.radians(a))
        f = det.update(k * DT, True, armed_for0_s + k * DT, r, p)
        if f is not None:
            return k, f
    return None, None


def test_shipped_values_are_px4s():
    # PX4 failure_detector_params.c: FD_FAIL_R/P 60 deg (INT32, 0..180, 0 = off),
    # FD_FAIL_R/P_TTRI 0.3 s (0.02..5); the YAML ships the same
    c = load_failure_detector_config()
    assert (c.fail_roll_deg, c.fail_pitch_deg) == (60, 60)
    assert (c.fail_roll_trigger_s, c.fail_pitch_trigger_s) == (0.3, 0.3)
    assert c == FailureDetectorConfig()


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_a_tilt_shorter_than_the_trigger_time_does_not_trip(axis):
    det = AttitudeFailureDetector(FailureDetectorConfig())
    # 29 ticks (0.28 s from the first to the last tick) at 75 deg, then level, three times over
    pattern = ([0.0] * 5 + [75.0] * 29 + [10.0]) * 3
    assert _fly(det, pattern, axis) == (None, None)
    assert det.trips == 0


@pytest.mark.parametrize("axis, sign", [("roll", 1.0), ("pitch", -1.0)])
def test_a_tilt_longer_than_the_trigger_time_trips_within_one_tick_of_it(axis, sign):
    det = AttitudeFailureDetector(FailureDetectorConfig())
    onset = 20
    k, f = _fly(det, [0.0] * onset + [sign * 61.0] * 100, axis)
    # beyond 60 deg from tick 20 (t = 0.20 s): held >= FD_*_TTRI 0.3 s first at tick 50 (t = 0.50 s)
    assert k is not None and 0.3 - 1e-9 <= (k - onset) * DT < 0.3 + DT
    assert f.axis == axis and f.angle_deg == pytest.approx(sign * 61.0)
    assert f.limit_deg == 60 and f.beyond_s == pytest.approx(0.3) and f.trigger_s == 0.3
    assert f.action == ATTITUDE_ACTION_TERMINATE
    assert f.text.startswith(f"attitude failure: {axis} {sign * 61.0:.1f} deg beyond FD_FAIL_{axis[0].upper()} 60 deg "
                             f"for 0.30 s")
    # reported once per arming; disarming resets it
    assert det.update(2.0, True, 12.0, math.radians(90.0), math.radians(90.0)) is None and det.trips == 1
    det.update(2.01, False, 0.0, 0.0, 0.0)
    assert det.failure is None and det.trips == 1


def test_the_trigger_time_and_limits_follow_the_parameters():
    # FD_FAIL_R_TTRI 1.0 s, FD_FAIL_R 30 deg: 40 deg trips after 100 ticks; FD_FAIL_P 0 = off
    det = AttitudeFailureDetector(FailureDetectorConfig(fail_roll_deg=30, fail_roll_trigger_s=1.0, fail_pitch_deg=0))
    k, f = _fly(det, [40.0] * 200, "roll")
    assert k == 100 and f.limit_deg == 30
    det = AttitudeFailureDetector(FailureDetectorConfig(fail_pitch_deg=0))
    assert _fly(det, [89.0] * 200, "pitch") == (None, None)
    # a limit exactly reached is not beyond it; NaN is never beyond (PX4's float comparisons)
    assert attitude_beyond_limits(math.radians(60.0) - 1e-12, 0.0, 60, 60) == (False, False)
    assert attitude_beyond_limits(math.nan, math.nan, 60, 60) == (False, False)


def test_not_armed_never_trips():
    det = AttitudeFailureDetector(FailureDetectorConfig())
    for k in range(200):
        assert det.update(k * DT, False, 0.0, math.pi, math.pi / 2) is None
    assert det.trips == 0


def test_the_action_is_px4s():
    c = FailureDetectorConfig()
    # within COM_LKDOWN_TKO (3 s) of arming: lockdown; later termination; CBRK_FLIGHTTERM 121212: warn
    assert attitude_failure_action(2.99, c) == ATTITUDE_ACTION_LOCKDOWN
    assert attitude_failure_action(3.0, c) == ATTITUDE_ACTION_TERMINATE
    brk = FailureDetectorConfig(cbrk_flightterm=CBRK_FLIGHTTERM_KEY)
    assert attitude_failure_action(10.0, brk) == ATTITUDE_ACTION_WARN
    assert attitude_failure_action(1.0, brk) == ATTITUDE_ACTION_LOCKDOWN


def _hover_loop() -> Loop:
    lp = Loop()
    lp.run(1.2)
    assert lp.com.arm(True).ok
    lp.com.takeoff(2.0)
    lp.run(12.0, until=lambda e: "take-off complete" in e.text)
    return lp


def _set(lp: Loop, **changes) -> None:
    import dataclasses
    cfg = dataclasses.replace(lp.ctrl.failure_config, **changes)
    lp.ctrl.failure_config = lp.ctrl.motor_detector.config = lp.ctrl.attitude_detector.config = cfg


def test_a_take_off_hover_and_formation_changes_never_trip():
    lp = _hover_loop()
    worst = 0.0
    for index in (1, 3, 2, 0):          # H, T, Y, X at the configured 3 s ramps
        assert lp.com.change_formation(index).ok
        for _ in range(50):
            lp.run(0.1)
            r, p, _ = quaternion_to_euler(*lp.sim.estimate().quaternion_wxyz)
            worst = max(worst, abs(math.degrees(r)), abs(math.degrees(p)))
    # the hover and changes tilt by a few degrees at most, 60 deg is far away
    assert worst < 10.0
    assert lp.ctrl.attitude_detector.trips == 0 and lp.ctrl.armed
    assert not any(e["event"] == "attitude_failure" for e in lp.com.failsafe_events)


def test_commander_terminates_on_an_attitude_failure_and_refuses_to_rearm():
    lp = _hover_loop()
    # the motor detector warns only (FD_MOT_ACT 0) and FD_FAIL_R_TTRI 0.05 s: one motor off tumbles
    # the vehicle in roll (|roll| > 60 deg in spells of at most 0.14 s, through level in between: the shipped
    # 0.3 s never trips on this tumble, docs/failsafes.md), and the attitude check ends the flight
    _set(lp, motor_action=0, fail_roll_trigger_s=0.05)
    SitlFaults(lp.sim, FaultConfig(), (), np.random.default_rng(0), lambda s: None).inject(
        make_fault(101, 1, 1), lp.sim.time_s, "test")
    t0 = lp.sim.time_s
    lp.run(1.0, until=lambda e: "flight terminated" in e.text)
    assert not lp.ctrl.armed and lp.com.terminated
    # roll beyond 60 deg from ~0.17 s after the failure, + 0.05 s: tripped within 0.3 s
    assert lp.sim.time_s - t0 < 0.3
    texts = [t for t in lp.texts() if t.startswith("attitude failure: roll")]
    assert len(texts) == 1 and "flight termination" in texts[0]
    ev = [e for e in lp.com.failsafe_events if e["event"] == "attitude_failure"]
    assert len(ev) == 1 and ev[0]["action"] == "terminate" and ev[0]["detail"].startswith("roll ")
    lp.run(0.5)
    assert lp.sim.actuator_status().motor_thrust_n.max() < 0.05   # motors cut (lag 25 ms: ~0 after 0.5 s)
    assert not lp.com.arm(True).ok


@pytest.mark.parametrize("name, value, why", [("FD_FAIL_R", 181, "must be <= 180"), ("FD_FAIL_P", -1, "must be >= 0"),
                                              ("FD_FAIL_R", 45.5, "integer"),
                                              ("FD_FAIL_R_TTRI", 0.01, "must be >= 0.02"),
                                              ("FD_FAIL_P_TTRI", math.nan, "must be finite"),
                                              ("FD_FAIL_P_TTRI", 6.0, "must be <= 5")])
def test_bad_values_are_refused_over_mavlink_with_the_value_in_force(name, value, why):
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    before = reg.get(name)
    r = reg.set(name, value)
    assert not r.accepted and why in r.reason, r.reason
    assert r.value == before == (60 if name in ("FD_FAIL_R", "FD_FAIL_P") else 0.3)
    assert lp.ctrl.attitude_detector.config == FailureDetectorConfig()


def test_a_good_value_applies_to_the_running_detector():
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    assert reg.set("FD_FAIL_R", 45).accepted and reg.set("FD_FAIL_P_TTRI", 0.5).accepted
    assert lp.ctrl.attitude_detector.config.fail_roll_deg == 45
    assert lp.ctrl.attitude_detector.config.fail_pitch_trigger_s == 0.5


def test_an_injected_motor_failure_trips_it_in_a_scenario_run(capfd):
    # the hover scenario (armed at t = 0 by the scenario driver), cut to 11 s, motor 2 OFF at 10 s
    # (airborne at 2 m since ~8 s); the motor detector warns only, FD_FAIL_R_TTRI 0.05 s
    import dataclasses
    from foldquad_core.scenario import ScheduledFault
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=11.0,
                             faults=(ScheduledFault(10.0, make_fault(101, 1, 2)),))
    cfg = FailureDetectorConfig(motor_action=0, fail_roll_trigger_s=0.05, fail_pitch_trigger_s=0.05)
    log = run_closed_loop(sc, af, ControllerTuning.load(), apply_faults=True, failure_config=cfg)
    err = capfd.readouterr().err
    trip = [line for line in err.splitlines() if "attitude failure:" in line]
    assert len(trip) == 1 and "flight termination" in trip[0], err[-2000:]
    t_trip = float(trip[0].rsplit("at t=", 1)[1].split()[0])
    assert 10.0 < t_trip < 10.4
    # the motors were commanded off from the trip on (thrust 0, unarmed)
    t = log.column("t_s")
    thrust = log.column("thrust_cmd_n")
    # (flying from 1 s: on the EKF the driver arms once the filter has converged, at 0.65 s)
    assert np.all(thrust[t > t_trip + 1e-6] == 0.0) and np.all(thrust[(t > 1.0) & (t < 10.0)] > 1.0)
    events = [e for e in log.failsafe_events if e["event"] == "attitude_failure"]
    assert log.fd_attitude_trips == 1 and len(events) == 1 and events[0]["action"] == "terminate"
