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
                                                     allocation, expectation_at, expected_motor_thrusts_mixed,
                                                     lag_toward,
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


def test_lag_toward_is_the_exact_first_order_lag():
    # GIVEN a 25 ms lag from 0 towards 2 N on motor 1 (the others at their target)
    e = lag_toward((0.0, 1.0, 1.0, 1.0), (2.0, 1.0, 1.0, 1.0), 0.025, 0.025)
    # THEN one time constant gives 1 - 1/e of the step (1e-12: float arithmetic)
    assert e == pytest.approx((2.0 * (1.0 - math.exp(-1.0)), 1.0, 1.0, 1.0), abs=1e-12)
    # and two steps of 4 + 6 ms equal one of 10 ms (the lag is exact for a held target)
    two = lag_toward(lag_toward((0.0,) * 4, (2.0,) * 4, 0.004, 0.025), (2.0,) * 4, 0.006, 0.025)
    assert two == pytest.approx(lag_toward((0.0,) * 4, (2.0,) * 4, 0.010, 0.025), abs=1e-12)
    assert lag_toward((0.0,) * 4, (2.0,) * 4, 0.01, 0.0) == (2.0,) * 4      # no lag
    assert lag_toward((1.0,) * 4, (2.0,) * 4, -0.01, 0.025) == (1.0,) * 4   # no time, no change


def test_expectation_at_picks_the_segment_of_the_sample_time():
    z, one, two = (0.0,) * 4, (1.0,) * 4, (2.0,) * 4
    hist = [(1.00, z, two), (1.01, one, two), (1.02, two, z)]
    assert expectation_at(hist, 0.99, 0.025) is None                 # before the history: unknown
    assert expectation_at(hist, 1.01, 0.025) == one                  # at a segment's start
    # 5 ms into the second segment: 1 + (1 - e^-0.2) x (2 - 1)
    assert expectation_at(hist, 1.015, 0.025)[0] == pytest.approx(1.0 + (1.0 - math.exp(-0.2)), abs=1e-12)
    # the newest segment holds on: 10 ms after 1.02 s towards 0
    assert expectation_at(hist, 1.03, 0.025)[3] == pytest.approx(2.0 * math.exp(-0.4), abs=1e-12)


def test_the_expectation_follows_the_mixers_saturation_priority(af):
    from foldquad_core.mixer import mix
    geo = GeometryConstants.from_airframe(af)
    arms = formation_angles(af, "X")
    m = allocation(arms, geo)
    rows = tuple(tuple(float(v) for v in r) for r in np.linalg.inv(m))
    # GIVEN an unsaturated wrench: exactly the scalar M^-1 w (the hover path: no mixer call)
    hover = (af.mass_kg * GRAVITY_M_S2, (0.004, -0.003, 0.001))
    assert expected_motor_thrusts_mixed(*hover, rows, m, 0.0, 6.0) == expected_motor_thrusts_scalar(
        *hover, rows, 0.0, 6.0)
    # GIVEN zero collective with roll and yaw torque at their 0.1 N.m limit (the 300 ms
    # sensor-latency climb does this): the mixer keeps roll, shifts the collective and
    # scales the yaw into what is left, so motor 2 gets 0.05 N where the clip says 1.46 N
    w = (0.0, (0.1, -0.02, 0.1))
    got = expected_motor_thrusts_mixed(*w, rows, m, 0.0, 6.0)
    ref = mix(np.array([0.0, 0.1, -0.02, 0.1]), np.linalg.inv(m), m, 0.0, 6.0).thrust_n
    assert got == pytest.approx(tuple(ref), abs=1e-12)        # the board's own function
    clip = expected_motor_thrusts_scalar(*w, rows, 0.0, 6.0)
    assert clip[1] > 1.4 and got[1] < 0.1                      # the clip would call motor 2 failed


ESC_TIMEOUT_S = 0.1   # configs/sitl.yaml esc_timeout_ms


def _fly_detector(af, seconds: float, *, stalls=(), latency_s: float = 0.0, off_at_s: float | None = None,
                  motor: int = 3, cfg=None, formation: str = "Y"):
    """The controller's detector against motors integrated at 1 kHz (the SITL's physics rate)
    behind ESCs that stop them after ESC_TIMEOUT_S without a command (the SITL in real time).

    The controller ticks every 10 ms and sends the hover command, except while stalled
    (``stalls``: (start_s, duration_s) pairs; it then answers the newest tick only, as
    ``foldquad-fc --realtime`` does). Its feedback sample is ``latency_s`` old. Motor
    ``motor`` stops at ``off_at_s``. Returns (failures, detector, time the ESCs were cut, s).
    """
    det = MotorFailureDetector(af, cfg or FailureDetectorConfig())
    arms = formation_angles(af, formation)
    inv = allocation_inverse(arms, GeometryConstants.from_airframe(af))
    cmd = (af.mass_kg * GRAVITY_M_S2, (0.004, -0.003, 0.001))
    target = expected_motor_thrusts_n(cmd[0], cmd[1], inv, af.motor_thrust_min_n, af.motor_thrust_max_n)
    tau = af.motor_time_constant_s
    f = np.zeros(4)
    samples = [(0, f.copy())]            # (time ms, motor thrusts) after each physics step
    last_cmd_ms = None
    cut_ms = 0
    found = []
    for k in range(int(round(seconds * 100))):
        t_ms = 10 * k
        if not any(a * 1000 <= t_ms < (a + d) * 1000 for a, d in stalls):
            # the sample of latency ago (the newest one not newer, as SensorDelayLine picks it)
            want = t_ms - int(round(latency_s * 1000))
            s_ms, s_f = next((s for s in reversed(samples) if s[0] <= want), samples[0])
            found += det.update(t_ms * 1e-3, True, cmd[0], cmd[1], s_f, arms, s_ms * 1e-3)
            last_cmd_ms = t_ms
        for j in range(10):             # the physics steps of this tick
            now = t_ms + j
            cut = last_cmd_ms is None or now - last_cmd_ms > ESC_TIMEOUT_S * 1000
            cut_ms += cut and last_cmd_ms is not None
            g = np.zeros(4) if cut else target.copy()
            if off_at_s is not None and now >= off_at_s * 1000:
                g[motor - 1] = 0.0
            f = f + (1.0 - math.exp(-0.001 / tau)) * (g - f)
            samples.append((now + 1, f.copy()))
        del samples[:-1200]             # 1.2 s of samples is plenty
    return found, det, cut_ms * 1e-3


def test_a_controller_stall_that_trips_the_esc_timeout_is_not_a_motor_failure(af):
    # GIVEN a hover in Y, the controller stalled for 150 ms, back for one tick, stalled again
    # for 150 ms (the 10-minute soak's pattern: the ESCs cut twice, the motors fall to
    # e^-2 = 14 % of their thrust, below the 20 % ratio, and the one tick in between
    # started the persistence timer: the old detector terminated here)
    found, det, cut_s = _fly_detector(af, 3.0, stalls=((1.0, 0.15), (1.16, 0.15)))
    # THEN the ESCs did cut (2 x ~50 ms), no motor is flagged, and both gaps were seen
    assert cut_s >= 0.08
    assert found == [] and det.counters["stream_gaps"] == 2 and det.counters["samples_held"] >= 10
    # ... and so for single stalls of 150, 300 and 500 ms
    for d in (0.15, 0.3, 0.5):
        found, det, cut_s = _fly_detector(af, 3.0, stalls=((1.0, d),))
        assert found == [] and det.counters["stream_gaps"] == 1 and cut_s >= d - ESC_TIMEOUT_S - 0.011


def test_a_motor_off_right_after_a_stall_is_still_detected_within_the_bound(af):
    # GIVEN a 300 ms stall, and motor 3 stopping 20 ms after the controller is back
    found, det, _ = _fly_detector(af, 3.0, stalls=((1.0, 0.3),), off_at_s=1.32)
    # THEN it is detected once the spin-up hold (0.1 s after the stream is back at 1.30 s)
    # has passed and the residual persisted FD_MOT_TOUT (0.1 s): 1.50 s, 0.18 s after it stopped
    assert [f.motor for f in found] == [3]
    assert 0.12 <= found[0].t_s - 1.32 <= 0.25 and found[0].t_s - 1.32 <= 0.5
    # and without a stall the same fault is detected as before (0.14-0.15 s)
    found, _, _ = _fly_detector(af, 3.0, off_at_s=1.32)
    assert [f.motor for f in found] == [3] and 0.12 <= found[0].t_s - 1.32 <= 0.17


@pytest.mark.parametrize("latency_s", [0.03, 0.3])
def test_delayed_thrust_feedback_is_compared_with_the_expectation_of_its_time(af, latency_s):
    # GIVEN the thrust feedback latency_s old (HIL sensor-latency emulation): the spin-up from
    # 0 is seen latency_s late, so a tick-time comparison sees 0 N against hover thrust
    # (the old detector terminated at 0.61 s with 300 ms)
    found, det, _ = _fly_detector(af, 2.0, latency_s=latency_s)
    assert found == [] and det.counters["samples_too_old"] <= int(latency_s * 100) + 1
    # THEN a motor that stops is detected a latency later than without it: 0.14-0.15 s after
    # the sample showing it stop arrived (the sample timer runs in sample time)
    found, _, _ = _fly_detector(af, 3.0, latency_s=latency_s, off_at_s=1.5)
    assert [f.motor for f in found] == [3]
    assert 0.12 <= found[0].sample_t_s - 1.5 <= 0.17
    assert found[0].t_s - found[0].sample_t_s == pytest.approx(latency_s, abs=0.0011)


def test_samples_older_than_the_history_are_not_judged(af):
    found, det, _ = _fly_detector(af, 2.0, latency_s=0.3, off_at_s=1.0,
                                  cfg=FailureDetectorConfig(motor_history_s=0.2))
    # (only the first tick's sample is judged: the run is younger than the latency, so it gets
    # the oldest sample, of its own time, as SensorDelayLine does; nothing is expected then)
    assert found == [] and det.counters["samples_judged"] == 1 and det.counters["samples_too_old"] > 150


def test_a_slower_control_loop_is_no_stream_gap(af):
    # a 50 Hz loop (a target's loop_rate_hz) calls the detector every 20 ms: 1.5 periods = 30 ms
    det = MotorFailureDetector(af, FailureDetectorConfig(motor_command_gap_s=0.01), control_period_s=0.02)
    assert det.gap_s == pytest.approx(0.03)
    arms = formation_angles(af, "X")
    for k in range(50):
        det.update(k * 0.02, True, 9.8, (0.0, 0.0, 0.0), np.full(4, 2.45), arms)
    assert det.counters["stream_gaps"] == 0 and det.counters["samples_judged"] == 50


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


# -- PX4's attitude failure detection (FD_FAIL_R / FD_FAIL_P and their _TTRI; issue 16 item 6) --
# (more in tests/test_attitude_failure.py: the action, the flight logic, MAVLink, a scenario run)
def test_attitude_failure_detector_needs_the_angle_beyond_its_limit_for_ttri():
    import math as _m

    from firmware_model.control.failure_detector import AttitudeFailureDetector, FailureDetectorConfig
    cfg = FailureDetectorConfig()
    assert (cfg.fail_roll_deg, cfg.fail_pitch_deg, cfg.fail_roll_trigger_s) == (60, 60, 0.3)   # PX4's
    off = FailureDetectorConfig(fail_roll_deg=0, fail_pitch_deg=0)
    assert AttitudeFailureDetector(off).update(5.0, True, 5.0, _m.radians(90.0), 0.0) is None
    det = AttitudeFailureDetector(cfg)
    ticks = [k * 0.01 for k in range(100)]
    # 70 deg of roll for 0.25 s, back to 10 deg: never 0.3 s beyond -> no failure
    assert all(det.update(t, True, 5.0 + t, _m.radians(70.0 if t < 0.25 else 10.0), 0.0) is None for t in ticks)
    # 65 deg of pitch held: detected on the tick 0.3 s after it crossed (t = 1.30 s), once
    found = [(t, det.update(1.0 + t, True, 6.0 + t, 0.0, _m.radians(65.0))) for t in ticks]
    hits = [(t, x) for t, x in found if x is not None]
    assert len(hits) == 1 and hits[0][0] == pytest.approx(0.30, abs=1e-9) and "pitch 65.0 deg" in hits[0][1].text
    # disarmed: never judged
    assert AttitudeFailureDetector(cfg).update(5.0, False, 0.0, _m.radians(90.0), 0.0) is None


def test_loss_of_control_terminates_the_flight_in_a_scenario_run():
    """A vehicle at 80 deg of roll: the FlightController's detector disarms it 0.3 s later
    (the action works without a ground station: the command's armed flag stops the motors)."""
    import math as _m

    from foldquad_core.airframe import load_airframe
    from foldquad_core.messages import ActuatorStatus, StateEstimate
    from firmware_model.control.flight_controller import ControllerTuning, FlightController

    from firmware_model.control.failure_detector import FailureDetectorConfig
    af = load_airframe()
    # FD_FAIL_R / FD_FAIL_P 60 (PX4's); armed at t = 0, so COM_LKDOWN_TKO 0 to see the termination
    # (within 3 s of arming it is a lockdown: tests/test_attitude_failure.py::test_the_action_is_px4s)
    cfg = FailureDetectorConfig(lockdown_takeoff_s=0.0)
    ctrl = FlightController(af, ControllerTuning.load(), 100, "X", failure_config=cfg)
    ctrl.armed = True
    half = _m.radians(80.0) / 2
    q = np.array([_m.cos(half), _m.sin(half), 0.0, 0.0])
    arms = np.radians([45.0] * 4)
    cmd = None
    for k in range(40):
        est = StateEstimate(k * 10_000, np.array([0.0, 0.0, -2.0]), np.zeros(3), q, np.zeros(3))
        cmd = ctrl.step(est, ActuatorStatus(k * 10_000, np.full(4, 2.45), arms))
        if k == 29:
            assert ctrl.armed          # 0.29 s beyond: still flying
    assert not ctrl.armed and not cmd.armed and cmd.thrust_n == 0.0
    assert any("attitude failure: roll 80.0 deg" in text and "flight termination" in text
               for _, text in ctrl.failure_notices)
