"""Commander state machine on the real FlightController + Simulator (in process, no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from firmware_model.mission.settings import load_mission_settings
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from firmware_model.mission.commander import (Commander, LandedState, MavResult, Mode, mode_from_custom_mode,
                                              mode_from_px4)
from firmware_model.mission.commander_settings import CommanderConfig, load_commander_config
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.mission.executor import EventKind


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Loop:
    def __init__(self, mode: str = "switching", start=(0.0, 0.0, 0.0)) -> None:
        af = load_airframe()
        self.sim = Simulator(af, SimulatorConfig(initial_position_ned_m=start), np.random.default_rng(1), "X")
        self.ctrl = FlightController(af, ControllerTuning.load(model_mode=mode), 100, "X")
        self.wall = FakeClock()
        self.com = Commander(self.ctrl, load_mission_settings().home, load_commander_config(),
                             af.formation_names, wall_clock=self.wall)
        self.events: list = []

    def run(self, seconds: float, until=None) -> None:
        for _ in range(int(round(seconds * 100))):
            t = self.sim.time_s
            est, act = self.sim.estimate(), self.sim.actuator_status()
            self.com.observe(est, act, None)
            self.com.before_tick(t)
            self.sim.apply(self.ctrl.step(est, act))
            self.com.after_tick(t)
            self.sim.advance(10)
            self.wall.t += 0.01      # wall time follows sim time unless a test moves it
            new = self.com.drain_events()
            self.events += new
            if until is not None and any(until(e) for e in new):
                return

    @property
    def pos(self) -> np.ndarray:
        return self.sim.truth().position_ned_m

    def texts(self) -> list[str]:
        return [e.text for e in self.events if e.kind is EventKind.STATUSTEXT]


def test_px4_custom_mode_numbers():
    # PX4: custom_mode = main << 16 | sub << 24
    assert Mode.POSCTL.custom_mode == 3 << 16
    assert Mode.LOITER.custom_mode == (4 << 16) | (3 << 24)
    assert Mode.MISSION.custom_mode == (4 << 16) | (4 << 24)
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    for m in Mode:
        assert mode_from_custom_mode(m.custom_mode) is m
    assert mode_from_px4(4, 1) is None          # AUTO.READY: not supported
    assert mode_from_px4(1, 0) is None          # MANUAL: no RC here


def test_arm_rules_takeoff_hold_land_disarm():
    lp = Loop()
    # before any estimate: pre-arm fails
    assert lp.com.arm(True).result is MavResult.DENIED
    lp.run(1.2)                                   # land detector needs 1 s on the ground
    assert lp.com.landed_state is LandedState.ON_GROUND
    assert lp.com.prearm_check() == (True, "")
    assert lp.com.arm(True).result is MavResult.ACCEPTED
    assert lp.com.arm(True).result is MavResult.ACCEPTED      # already armed on the ground: no-op
    assert lp.com.takeoff(-1.0).result is MavResult.DENIED     # altitude must be > 0
    assert lp.com.takeoff(math.nan).result is MavResult.DENIED
    assert lp.com.takeoff(1.5).result is MavResult.ACCEPTED
    lp.run(1.0)
    assert lp.com.landed_state is LandedState.TAKEOFF
    # (the reference climbs at <= 0.25 m/s^2 through the 0.5 s prefilter: ~7 s to 1.5 m)
    lp.run(15.0, until=lambda e: "take-off complete" in e.text)
    assert lp.com.mode is Mode.LOITER
    assert lp.pos[2] == pytest.approx(-1.5, abs=0.1)          # 0.1 m: the acceptance radius
    # in flight: arm again and disarm are denied, with the reason
    r = lp.com.arm(True)
    assert r.result is MavResult.DENIED and "flying" in r.reason
    r = lp.com.arm(False)
    assert r.result is MavResult.DENIED and "land first" in r.reason
    # hold keeps the position for 3 s
    p0 = lp.pos.copy()
    lp.run(3.0)
    assert np.max(np.abs(lp.pos - p0)) < 0.05                   # 5 cm: hover noise band of the MPC
    assert lp.com.land().result is MavResult.ACCEPTED
    lp.run(1.0)
    assert lp.com.landed_state is LandedState.LANDING
    lp.run(10.0, until=lambda e: "landed, disarmed" in e.text)
    assert not lp.com.armed and lp.com.landed_state is LandedState.ON_GROUND
    assert abs(lp.pos[2]) < 0.01


def test_prearm_denied_while_servos_move_and_force_overrides():
    lp = Loop()
    lp.run(1.2)
    assert lp.com.change_formation(3, 2.0).result is MavResult.IN_PROGRESS
    lp.run(0.3)
    r = lp.com.arm(True)
    assert r.result is MavResult.DENIED and "arms" in r.reason
    assert lp.com.arm(True, force=True).result is MavResult.ACCEPTED
    assert lp.com.arm(False).result is MavResult.ACCEPTED


def test_disarmed_in_air_is_not_armable():
    lp = Loop(start=(0.0, 0.0, -3.0))
    lp.run(0.05)
    r = lp.com.arm(True)
    assert r.result is MavResult.DENIED and "not on the ground" in r.reason


def test_formation_change_progress_completion_and_failure():
    lp = Loop()
    lp.run(1.2)
    lp.com.arm(True)
    lp.com.takeoff(2.0)
    lp.run(10.0, until=lambda e: "take-off complete" in e.text)
    assert lp.com.change_formation(3, 1.0).result is MavResult.IN_PROGRESS
    assert lp.com.change_formation(1).result is MavResult.TEMPORARILY_REJECTED
    lp.run(3.0, until=lambda e: e.kind is EventKind.COMMAND_DONE)
    done = [e for e in lp.events if e.kind is EventKind.COMMAND_DONE]
    prog = [e.progress for e in lp.events if e.kind is EventKind.COMMAND_PROGRESS]
    assert done[-1].result == MavResult.ACCEPTED
    assert prog == sorted(prog) and prog[-1] >= 90
    assert lp.ctrl.attitude_mpc.formation == "T"
    # measured within the arrival tolerance (1 deg) at completion
    np.testing.assert_allclose(lp.sim.actuator_status().arm_angles_rad, np.radians([0, 90, 90, 0]),
                               atol=math.radians(1.0))
    # the same formation again: ACCEPTED at once
    assert lp.com.change_formation(3).result is MavResult.ACCEPTED
    # a time limit the servos cannot meet with zero margin fails with a reason:
    # 90 deg at 450 deg/s needs 0.2 s + servo lag; ask for 0.05 s and no margin
    lp.com.update_config(CommanderConfig(tasks=type(lp.com.config.tasks)(formation_margin_s=0.0)))
    assert lp.com.change_formation(1, 0.05).result is MavResult.IN_PROGRESS
    lp.run(1.0, until=lambda e: e.kind is EventKind.COMMAND_DONE)
    done = [e for e in lp.events if e.kind is EventKind.COMMAND_DONE]
    assert done[-1].result == MavResult.FAILED and "not within tolerance" in done[-1].text


def test_rtl_returns_home_and_lands():
    lp = Loop()
    lp.run(1.2)
    lp.com.arm(True)
    lp.com.takeoff(1.0)
    # (the reference climbs at <= 0.25 m/s^2 through the 0.5 s prefilter: ~7 s to 1.5 m)
    lp.run(15.0, until=lambda e: "take-off complete" in e.text)
    assert lp.com.reposition(1.0, 0.5, -1.0).result is MavResult.ACCEPTED
    lp.run(8.0)
    assert lp.pos[:2] == pytest.approx([1.0, 0.5], abs=0.05)     # 5 cm: hover band
    assert lp.com.return_to_launch().result is MavResult.ACCEPTED
    top_away = 0.0      # highest altitude while still > 0.9 m from home
    for _ in range(500):    # up to 50 s (gentle 0.25 m/s^2 reference with the 0.5 s prefilter)
        lp.run(0.1)
        if np.linalg.norm(lp.pos[:2]) > 0.9:
            top_away = max(top_away, -lp.pos[2])
        if not lp.com.armed:
            break
    assert not lp.com.armed and "landed, disarmed" in lp.texts()[-2:][0] + lp.texts()[-1]
    # climbed to RTL_RETURN_ALT (2 m) first, away from home, then returned and landed at home
    assert top_away == pytest.approx(2.0, abs=0.1)                # 0.1 m: acceptance radius
    assert np.linalg.norm(lp.pos[:2]) < 0.1                       # 0.1 m: acceptance radius


def test_offboard_needs_stream_and_falls_back_to_hold_on_loss():
    lp = Loop()
    lp.run(1.2)
    lp.com.arm(True)
    lp.com.takeoff(1.0)
    # (the reference climbs at <= 0.25 m/s^2 through the 0.5 s prefilter: ~7 s to 1.5 m)
    lp.run(15.0, until=lambda e: "take-off complete" in e.text)
    r = lp.com.set_mode(Mode.OFFBOARD)
    assert r.result is MavResult.DENIED and "setpoint" in r.reason
    target = np.array([0.5, 0.0, -1.2])
    lp.com.offboard_setpoint(target, None)
    assert lp.com.set_mode(Mode.OFFBOARD).result is MavResult.ACCEPTED
    for _ in range(60):             # a 10 Hz stream for 6 s
        lp.com.offboard_setpoint(target, None)
        lp.run(0.1)
    assert lp.pos == pytest.approx(target, abs=0.05)
    # velocity setpoint: 0.3 m/s east
    for _ in range(30):
        lp.com.offboard_setpoint(None, np.array([0.0, 0.3, 0.0]))
        lp.run(0.1)
    v = lp.sim.truth().velocity_ned_m_s
    assert v[1] == pytest.approx(0.3, abs=0.05)                   # reference reached its speed
    # the stream stops: after COM_OF_LOSS_T (1 s wall) the vehicle holds
    lp.run(0.9)
    assert lp.com.mode is Mode.OFFBOARD
    lp.run(0.3)
    assert lp.com.mode is Mode.LOITER
    assert any("offboard setpoints lost" in t for t in lp.texts())
    lp.run(5.0)
    assert np.linalg.norm(lp.sim.truth().velocity_ned_m_s) < 0.05   # stopped


def test_offboard_loss_counts_wall_time_not_sim_time():
    lp = Loop()
    lp.run(1.2)
    lp.com.offboard_setpoint(np.array([0.0, 0.0, -1.0]), None)
    lp.com.arm(True)
    assert lp.com.set_mode(Mode.OFFBOARD).result is MavResult.ACCEPTED
    # 3 s of simulation while the wall clock stands still (a lockstep run at --speed max)
    for _ in range(300):
        wall = lp.wall.t
        lp.run(0.01)
        lp.wall.t = wall
    assert lp.com.mode is Mode.OFFBOARD


def test_mode_and_command_rejections():
    lp = Loop()
    lp.run(1.2)
    assert lp.com.set_mode(Mode.MISSION).result is MavResult.DENIED      # no mission
    assert lp.com.start_mission().result is MavResult.DENIED
    assert lp.com.set_px4_mode(1, 4, 1).result is MavResult.DENIED       # unsupported sub mode
    assert lp.com.set_px4_mode(0, 4, 3).result is MavResult.DENIED       # custom bit missing
    assert lp.com.set_px4_mode(1, 4, 2).result is MavResult.ACCEPTED     # AUTO.TAKEOFF while disarmed
    assert lp.com.mode is Mode.TAKEOFF
    assert lp.com.change_speed(math.nan).result is MavResult.DENIED
    assert lp.com.change_speed(99.0).result is MavResult.DENIED
    assert lp.com.change_speed(-1.0).result is MavResult.ACCEPTED
    assert lp.com.reposition(1, 1, -1).result is MavResult.DENIED        # not flying
    assert lp.com.set_actuators([0.0, math.nan, math.nan, math.nan]).result is MavResult.DENIED  # switching
    assert lp.com.set_actuators([2.0]).result is MavResult.DENIED
    # arming in AUTO.TAKEOFF starts the climb
    assert lp.com.arm(True).result is MavResult.ACCEPTED
    # (the reference climbs at <= 0.25 m/s^2 through the 0.5 s prefilter: ~7 s to 1.5 m)
    lp.run(15.0, until=lambda e: "take-off complete" in e.text)
    assert lp.pos[2] == pytest.approx(-2.0, abs=0.1)


def test_set_actuators_in_lpv_mode_moves_the_arms():
    lp = Loop(mode="lpv")
    lp.run(1.2)
    r = lp.com.set_actuators([-1.0, 0.0, math.nan, 1.0])    # 0, 45, keep, 90 deg
    assert r.result is MavResult.IN_PROGRESS
    lp.run(4.0, until=lambda e: e.kind is EventKind.COMMAND_DONE)
    done = [e for e in lp.events if e.kind is EventKind.COMMAND_DONE]
    assert done[-1].result == MavResult.ACCEPTED
    np.testing.assert_allclose(lp.sim.actuator_status().arm_angles_rad, np.radians([0, 45, 45, 90]),
                               atol=math.radians(1.0))
    assert lp.com.formation == "custom"


def test_config_file_errors_name_the_key(tmp_path):
    from foldquad_core.config import ConfigError
    p = tmp_path / "gcs.yaml"
    text = (load_commander_config.__globals__["GCS_CONFIG_FILE"]).read_text()
    p.write_text(text.replace("land_speed_m_s: 0.5", "land_speed_m_s: -1"))
    with pytest.raises(ConfigError, match="commander.land_speed_m_s"):
        load_commander_config(p)
