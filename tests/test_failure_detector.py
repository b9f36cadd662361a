"""The controller's failure detector: expected motor thrusts, the motor residual, the servo monitor,
the nearest-formation fallback and the configured motor action."""

from __future__ import annotations

import math

import numpy as np
import pytest

from foldquad_core.airframe import GRAVITY_M_S2, formation_angles, load_airframe
from foldquad_core.faults import make_fault
from foldquad_core.geometry import GeometryConstants
from firmware_model.control.failure_detector import (MOTOR_ACTION_LAND, MOTOR_ACTION_WARN, FailureDetectorConfig,
                                                     MotorFailureDetector, allocation_inverse, arms_off_target,
                                                     INVERSE_REFRESH_RAD, arms_moved, expected_motor_thrusts_n,
                                                     expected_motor_thrusts_scalar, nearest_formation)
from foldquad_sitl.fault_injection import FaultConfig, SitlFaults

from test_commander import Loop


@pytest.fixture(scope="module")
def af():
    return load_airframe()


def test_expected_thrusts_of_a_level_hover_in_x_are_a_quarter_each(af):
    # GIVEN X (symmetric: CoG at the GC) and the hover wrench m*g with zero torque
    inv = allocation_inverse(formation_angles(af, "X"), GeometryConstants.from_airframe(af))
    f = expected_motor_thrusts_n(af.mass_kg * GRAVITY_M_S2, (0.0, 0.0, 0.0), inv, 0.0, 6.0)
    # THEN each motor carries a quarter (1e-9: exact inverse of an exact matrix)
    assert f == pytest.approx([af.mass_kg * GRAVITY_M_S2 / 4] * 4, abs=1e-9)
    # a demand outside a motor's range is clipped to it
    big = expected_motor_thrusts_n(40.0, (0.0, 0.0, 0.0), inv, 0.0, 6.0)
    assert np.all(big == 6.0)


def test_expected_thrusts_in_t_match_the_papers_split(af):
    inv = allocation_inverse(formation_angles(af, "T"), GeometryConstants.from_airframe(af))
    f = expected_motor_thrusts_n(af.mass_kg * GRAVITY_M_S2, (0.0, 0.0, 0.0), inv, 0.0, 6.0)
    # the paper's T hover: 3.5 N front, 1.4 N rear (README: 3.51 / 1.39 from the fitted airframe)
    assert f == pytest.approx([3.51, 1.39, 1.39, 3.51], abs=0.01)


def _run_detector(af, fail_at_s: float | None, motor: int = 2, seconds: float = 2.0, cfg=None):
    """A motor model (the 25 ms lag) fed with the hover command; motor ``motor`` stops at fail_at_s."""
    det = MotorFailureDetector(af, cfg or FailureDetectorConfig())
    arms = formation_angles(af, "Y")
    inv = allocation_inverse(arms, GeometryConstants.from_airframe(af))
    cmd = (af.mass_kg * GRAVITY_M_S2, (0.004, -0.003, 0.001))
    f = np.zeros(4)
    a = 1.0 - math.exp(-0.01 / af.motor_time_constant_s)
    found = []
    for k in range(int(seconds * 100)):
        t = k * 0.01
        target = expected_motor_thrusts_n(cmd[0], cmd[1], inv, 0.0, 6.0)
        if fail_at_s is not None and t >= fail_at_s:
            target[motor - 1] = 0.0
        f = f + a * (target - f)
        found += det.update(t, True, cmd[0], cmd[1], f, arms)
    return found


def test_healthy_motors_are_never_flagged(af):
    # spin-up from 0 included: the expectation follows the same lag, the residual stays small
    assert _run_detector(af, None) == []


def test_an_off_motor_is_detected_within_the_bound(af):
    found = _run_detector(af, 1.0, motor=2)
    assert len(found) == 1 and found[0].motor == 2
    dt = found[0].t_s - 1.0
    # below 20 % of 1.6 N after ln(5) x 25 ms = 40 ms, then FD_MOT_TOUT 0.1 s: 0.14-0.15 s
    assert 0.12 <= dt <= 0.17 and dt <= 0.5
    assert found[0].measured_n < 0.2 * found[0].expected_n


def test_disabled_or_disarmed_detector_reports_nothing(af):
    assert _run_detector(af, 1.0, cfg=FailureDetectorConfig(motor_check_enabled=0)) == []
    det = MotorFailureDetector(af, FailureDetectorConfig())
    arms = formation_angles(af, "X")
    for k in range(100):   # disarmed: motors at 0 on purpose
        assert det.update(k * 0.01, False, 9.8, (0.0, 0.0, 0.0), np.zeros(4), arms) == []


def test_arms_off_target_and_nearest_formation(af):
    forms = {f.name: formation_angles(af, f.name) for f in af.formations}
    deg = np.radians
    assert arms_off_target(deg([0, 45, 90, 0]), deg([0, 90, 90, 0]), deg(1.0)) == (2,)
    assert arms_off_target(deg([0, 89.5, 90, math.nan]), deg([0, 90, 90, 0]), deg(1.0)) == (4,)
    # arm 2 stuck half-way through Y -> T: the three others at T, so T is nearest
    assert nearest_formation(deg([0, 43.4, 90, 0]), forms) == "T"
    assert nearest_formation(deg([40, 5, 0, 44]), forms) == "Y"


def _hover_loop(mode="switching") -> Loop:
    lp = Loop(mode)
    lp.run(1.2)
    assert lp.com.arm(True).ok
    lp.com.takeoff(2.0)
    lp.run(12.0, until=lambda e: "take-off complete" in e.text)
    return lp


def test_stuck_servo_falls_back_to_the_nearest_model_and_fails_the_change():
    lp = _hover_loop()
    faults = SitlFaults(lp.sim, FaultConfig(), (), np.random.default_rng(0), lambda s: None)
    faults.inject(make_fault(102, 2, 2), lp.sim.time_s, "test")    # arm 2 stuck at X's 45 deg
    assert lp.com.change_formation(3).result.name == "IN_PROGRESS"   # T
    lp.run(6.0, until=lambda e: e.kind.name == "COMMAND_DONE")
    done = [e for e in lp.events if e.kind.name == "COMMAND_DONE"][-1]
    assert done.result == 4 and "arm 2 at 45.0 deg (target 90.0)" in done.text   # MAV_RESULT_FAILED
    assert lp.ctrl.failed_arms == (2,) and lp.ctrl.attitude_mpc.formation == "T"
    assert any("servo failure: arm 2" in t and "model T" in t for t in lp.texts())
    lp.run(5.0)
    # it hovers on: 3 cm (the nominal hover holds ~5 mm; the arms stopped mid-way)
    assert np.linalg.norm(lp.pos - np.array([0.0, 0.0, -2.0])) < 0.03
    assert lp.com.change_formation(1).result.name == "DENIED"


def test_motor_off_default_action_terminates():
    lp = _hover_loop()
    SitlFaults(lp.sim, FaultConfig(), (), np.random.default_rng(0), lambda s: None).inject(
        make_fault(101, 1, 1), lp.sim.time_s, "test")
    t0 = lp.sim.time_s
    lp.run(1.0, until=lambda e: "flight terminated" in e.text)
    assert not lp.ctrl.armed and lp.ctrl.failed_motors == (1,)
    assert lp.sim.time_s - t0 <= 0.5
    assert any(t.startswith("motor 1 failure detected") and "terminate" in t for t in lp.texts())


@pytest.mark.parametrize("action", [MOTOR_ACTION_WARN, MOTOR_ACTION_LAND])
def test_motor_action_land_and_warn(action):
    lp = _hover_loop()
    lp.ctrl.failure_config = lp.ctrl.motor_detector.config = FailureDetectorConfig(motor_action=action)
    SitlFaults(lp.sim, FaultConfig(), (), np.random.default_rng(0), lambda s: None).inject(
        make_fault(101, 1, 3), lp.sim.time_s, "test")
    lp.run(0.5)
    # not terminated: the controller keeps the motors armed; land switches to AUTO.LAND
    assert lp.ctrl.armed and lp.ctrl.failed_motors == (3,)
    assert (lp.com.mode.name == "LAND") is (action == MOTOR_ACTION_LAND)


def test_scalar_expectation_equals_the_numpy_reference(af):
    # the tick's scalar path and the matrix form are the same arithmetic: equal to 1e-12 N
    # (summation order only), over every formation and a spread of wrenches incl. clipping
    geo = GeometryConstants.from_airframe(af)
    rng = np.random.default_rng(3)
    for name in ("X", "H", "Y", "T"):
        inv = allocation_inverse(formation_angles(af, name), geo)
        ref_rows = tuple(tuple(float(v) for v in row) for row in inv)
        for _ in range(50):
            thrust = float(rng.uniform(0.0, 30.0))
            torque = tuple(float(v) for v in rng.uniform(-0.3, 0.3, 3))
            ref = np.clip(inv @ np.array([thrust, *torque]), 0.0, 6.0)
            assert expected_motor_thrusts_scalar(thrust, torque, ref_rows, 0.0, 6.0) == pytest.approx(ref, abs=1e-12)


def test_the_inverse_follows_the_arms_but_not_their_noise(af):
    # servo noise (well under 1 mrad) must not refresh M(θ)⁻¹ every tick, a real move must
    arms = list(formation_angles(af, "Y"))
    assert not arms_moved([a + 5e-4 for a in arms], arms, INVERSE_REFRESH_RAD)
    assert arms_moved([arms[0], arms[1] + 2e-3, arms[2], arms[3]], arms, INVERSE_REFRESH_RAD)
    assert arms_moved(arms, None, INVERSE_REFRESH_RAD)
