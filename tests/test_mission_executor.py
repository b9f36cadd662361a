"""MissionExecutor on the real in-process loop (Simulator + FlightController + Commander)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.mission.commander import MavResult, Mode
from firmware_model.mission.executor import EventKind, FlightTaskConfig, LandDetector
from firmware_model.mission.items import MissionLimits, MissionState, RawMissionItem, validate_mission
from foldquad_core.messages import StateEstimate

from test_commander import Loop

LOCAL, MISSION = 1, 2


def _wp(seq, n, e, d, hold=0.0, radius=0.0):
    return RawMissionItem(seq, LOCAL, 16, param1=hold, param2=radius, param4=math.nan, x=n, y=e, z=d)


def _mission(lp, raws):
    m = validate_mission(raws, MissionLimits(), lp.com.home, lp.com.formation_names)
    assert not hasattr(m, "result"), m
    lp.com.set_mission(m)
    return m


def _fly(lp, seconds=60.0):
    lp.run(1.2)
    assert lp.com.set_mode(Mode.MISSION).result is MavResult.ACCEPTED
    assert lp.com.arm(True).result is MavResult.ACCEPTED
    lp.run(seconds, until=lambda e: e.kind in (EventKind.MISSION_FINISHED, EventKind.MISSION_FAILED))


def reached(lp):
    return [e.seq for e in lp.events if e.kind is EventKind.ITEM_REACHED]


def test_takeoff_two_waypoints_formation_land():
    lp = Loop()
    _mission(lp, [
        RawMissionItem(0, LOCAL, 22, z=-1.5),
        _wp(1, 1.0, 0.0, -1.5, hold=1.0),
        RawMissionItem(2, MISSION, 31010, param1=3),          # T
        _wp(3, 1.0, 1.0, -1.5),
        RawMissionItem(4, LOCAL, 21, x=math.nan, y=math.nan),
    ])
    positions = {}
    lp.run(1.2)
    lp.com.set_mode(Mode.MISSION)
    lp.com.arm(True)
    for _ in range(600):
        lp.run(0.1)
        for e in lp.events:
            if e.kind is EventKind.ITEM_REACHED and e.seq not in positions:
                positions[e.seq] = lp.pos.copy()
        if any(e.kind is EventKind.MISSION_FINISHED for e in lp.events):
            break
    assert reached(lp) == [0, 1, 2, 3, 4]
    # each nav item was reached where it should be (0.1 m acceptance radius + <0.1 s of drift)
    assert positions[0][2] == pytest.approx(-1.5, abs=0.12)
    assert positions[1] == pytest.approx([1.0, 0.0, -1.5], abs=0.12)
    assert positions[3] == pytest.approx([1.0, 1.0, -1.5], abs=0.12)
    assert lp.ctrl.formation == "T" and lp.ctrl.attitude_mpc.formation == "T"
    np.testing.assert_allclose(lp.sim.actuator_status().arm_angles_rad, np.radians([0, 90, 90, 0]),
                               atol=math.radians(1.0))
    assert not lp.com.armed and lp.com.mission_state is MissionState.COMPLETE
    assert lp.pos == pytest.approx([1.0, 1.0, 0.0], abs=0.1)
    # the current item followed progress
    cur = [e.seq for e in lp.events if e.kind is EventKind.CURRENT_CHANGED]
    assert cur == [1, 2, 3, 4]


def test_hold_time_jump_repeat_and_speed_change():
    lp = Loop(start=(0.0, 0.0, -1.0))
    _mission(lp, [
        RawMissionItem(0, MISSION, 178, param1=1, param2=0.5),   # 0.5 m/s
        _wp(1, 0.5, 0.0, -1.0),
        _wp(2, 0.0, 0.0, -1.0, hold=2.0),
        RawMissionItem(3, MISSION, 177, param1=1, param2=2),      # back to 1, twice
    ])
    lp.ctrl.armed = True              # starts in the air at 1 m: armed from the first tick (as ScenarioDriver)
    assert lp.com.start_mission(0).result is MavResult.ACCEPTED
    t0 = lp.sim.time_s
    lp.run(120.0, until=lambda e: e.kind is EventKind.MISSION_FINISHED)   # budget, not a target
    assert reached(lp) == [0, 1, 2, 3, 1, 2, 3, 1, 2, 3]
    assert lp.ctrl.reference.cruise_speed_m_s == 0.5
    # three legs of 0.5 m out and back at <= 0.5 m/s plus three 2 s holds: > 3 * (2 * 1 + 2) s
    assert lp.sim.time_s - t0 > 12.0


def test_failed_formation_item_pauses_the_mission_and_holds():
    lp = Loop()
    lp.com.update_config(type(lp.com.config)(tasks=FlightTaskConfig(formation_margin_s=0.0)))
    _mission(lp, [
        RawMissionItem(0, LOCAL, 22, z=-1.0),
        RawMissionItem(1, MISSION, 31010, param1=3, param2=0.05),   # faster than the servos can
        _wp(2, 1.0, 0.0, -1.0),
    ])
    _fly(lp, 20.0)
    fails = [e for e in lp.events if e.kind is EventKind.MISSION_FAILED]
    assert len(fails) == 1 and fails[0].seq == 1 and "not within tolerance" in fails[0].text
    assert reached(lp) == [0]
    assert lp.com.mode is Mode.LOITER and lp.com.armed
    p = lp.pos.copy()
    lp.run(2.0)
    assert np.linalg.norm(lp.pos - p) < 0.05 and abs(p[2] + 1.0) < 0.1   # holding at the take-off point


def test_autocontinue_zero_pauses_until_restarted():
    lp = Loop()
    _mission(lp, [
        RawMissionItem(0, LOCAL, 22, z=-1.0, autocontinue=0),
        _wp(1, 0.5, 0.0, -1.0),
    ])
    _fly(lp, 10.0)
    lp.run(3.0)
    assert reached(lp) == [0] and lp.com.mission_state is MissionState.PAUSED
    assert lp.com.start_mission().result is MavResult.ACCEPTED
    lp.run(15.0, until=lambda e: e.kind is EventKind.MISSION_FINISHED)
    assert reached(lp) == [0, 1]


def test_land_detector_needs_low_slow_and_time():
    det = LandDetector(FlightTaskConfig(landed_time_s=1.0), hover_thrust_n=9.81)
    z = np.zeros(3)
    q = np.array([1.0, 0, 0, 0])
    air = StateEstimate(0, np.array([0, 0, -1.0]), z, q, z)
    assert det.update(0.0, air) is False
    ground = StateEstimate(0, z, z, q, z)
    assert det.update(1.0, ground) is False          # just arrived
    assert det.update(1.99, ground) is False
    assert det.update(2.0, ground) is True           # 1 s low and slow
    moving = StateEstimate(0, z, np.array([0.5, 0, 0]), q, z)
    assert det.update(2.01, moving) is False          # sliding = not landed
