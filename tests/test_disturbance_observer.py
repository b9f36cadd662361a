"""Offset-free MPC (issue 16 items 1 and 2): the disturbance observers and the MPCs that read them.

Numbers, not shapes: the observers converge on a known constant force and torque, follow a step,
stay bounded and freeze under saturation; each MPC answers a known disturbance with exactly its
steady-state input; in closed loop a constant error leaves no offset.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.scenario import load_scenario
from foldquad.campaign.mismatch import true_airframe
from foldquad.sim.closed_loop import run_closed_loop, summarize
from firmware_model.control.attitude_mpc import AttitudeMpc, PAPER_FORMATION_INERTIAS_KGM2, load_attitude_mpc_tuning
from firmware_model.control.controllers import ControllerSelection
from firmware_model.control.disturbance_observer import AccelerationDisturbanceObserver, TorqueDisturbanceObserver
from firmware_model.control.flight_controller import ControllerTuning
from firmware_model.control.position_mpc import PositionMpc, load_position_mpc_tuning

TS = 0.01
MASS = 1.0
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _acc_observer(limit: float = 3.0) -> AccelerationDisturbanceObserver:
    return AccelerationDisturbanceObserver(TS, 0.15, 0.2, 0.002, 0.005, limit, 0.025, 0.01, GRAVITY_M_S2)


def _fly_point_mass(obs: AccelerationDisturbanceObserver, d_of_t, seconds: float, seed: int = 0,
                    learn=lambda t: True) -> list[np.ndarray]:
    """A point mass driven by the observer's own model acceleration plus the true d(t), measured
    with the scenario's estimate noise (2 mm, 5 mm/s); returns the estimate at every tick."""
    rng = np.random.default_rng(seed)
    p, v = np.array([0.0, 0.0, -2.0]), np.zeros(3)
    out = []
    for k in range(int(round(seconds / TS))):
        t = k * TS
        est = obs.update(p + rng.normal(0, 0.002, 3), v + rng.normal(0, 0.005, 3), learn=learn(t))
        out.append(est)
        obs.command(MASS * GRAVITY_M_S2, MASS, LEVEL, v)
        a = obs._accel + d_of_t(t)          # what the model predicts + the disturbance
        p = p + TS * v + 0.5 * TS * TS * a
        v = v + TS * a
    return out


def test_acceleration_observer_converges_on_a_known_constant_force():
    d = np.array([0.3, -0.2, 0.5])     # m/s^2: 0.3 N of wind on 1 kg, a 5 % thrust error
    est = _fly_point_mass(_acc_observer(), lambda t: d, 6.0)
    # within 0.03 m/s^2 (0.3 deg of tilt) after 4 s, on the noisy estimate; 63 % by 1.5 s
    assert np.max(np.abs(est[-1] - d)) < 0.03, est[-1]
    assert np.all(np.abs(est[150]) > 0.63 * np.abs(d) - 0.03), est[150]


def test_acceleration_observer_follows_a_step_and_stays_bounded():
    step = np.array([0.0, 0.0, 1.0])
    est = _fly_point_mass(_acc_observer(), lambda t: step if t >= 2.0 else np.zeros(3), 6.0)
    assert abs(est[199][2]) < 0.05            # before the step: nothing
    assert abs(est[-1][2] - 1.0) < 0.05       # 4 s after it: the step
    big = _fly_point_mass(_acc_observer(limit=0.5), lambda t: np.array([0.0, 0.0, 2.0]), 4.0)
    assert big[-1][2] == pytest.approx(0.5)   # clipped at the bound, not 2


def test_acceleration_observer_freezes_while_saturated():
    d = np.array([0.0, 0.4, 0.0])
    est = _fly_point_mass(_acc_observer(), lambda t: d, 4.0, learn=lambda t: t < 1.0)
    frozen = est[100:]
    # from t = 1 s the estimate no longer moves (anti-windup), whatever the innovation says
    assert np.ptp([e[1] for e in frozen]) == 0.0 and 0.0 < frozen[0][1] < 0.4


def test_acceleration_observer_predict_made_ahead_gives_the_same_bits():
    """prepare() (foldquad-fc calls it after its reply) makes the next update's predict step
    ahead: every estimate must be the same to the bit as without it, through skipped (NaN)
    measurements, frozen ticks, resets and a prepare() before a new command."""
    rng = np.random.default_rng(3)
    ahead, plain = _acc_observer(), _acc_observer()
    p, v = np.array([0.0, 0.0, -2.0]), np.zeros(3)
    used = 0
    for k in range(300):
        meas_p, meas_v = p + rng.normal(0, 0.002, 3), v + rng.normal(0, 0.005, 3)
        if k % 37 == 5:
            meas_p = np.array([math.nan, 0.0, 0.0])     # skipped: the state and prediction stay
        learn = k % 11 != 0
        if k == 150:
            ahead.reset(), plain.reset()
        if ahead._predicted is not None and ahead._predicted[0] is ahead.x:
            used += 1
            # the prepared prediction is what this update uses: spoil the model it was made from
            ahead.f = np.full((3, 3), math.nan)
        est_a = ahead.update(meas_p, meas_v, learn=learn)
        ahead.f = plain.f
        est_p = plain.update(meas_p, meas_v, learn=learn)
        assert est_a.tobytes() == est_p.tobytes(), k
        assert ahead.x is None and plain.x is None or ahead.x.tobytes() == plain.x.tobytes(), k
        if k % 13 == 0:
            ahead.prepare()                              # before the command: stale, made anew
        thrust = MASS * GRAVITY_M_S2 * (1.0 + 0.05 * math.sin(0.1 * k))
        for obs in (ahead, plain):
            obs.command(thrust, MASS, LEVEL, v)
        ahead.prepare()
        a = plain._accel + np.array([0.2, -0.1, 0.3])
        p, v = p + TS * v + 0.5 * TS * TS * a, v + TS * a
    # nearly every tick used the prediction made ahead (not the ones after a skip or reset)
    assert used > 250, used


def test_torque_observer_converges_on_a_known_torque():
    inertia = PAPER_FORMATION_INERTIAS_KGM2["T"]
    obs = TorqueDisturbanceObserver(TS, 0.05, 0.005, 0.5, 0.08)
    d = np.array([0.03, -0.02, 0.01])          # N m: a 3 mm CoG error on 1 kg is 0.029 N m
    tau = np.array([0.01, 0.0, -0.005])       # the MPC's own torque, acting all along
    rng = np.random.default_rng(1)
    w = np.zeros(3)
    ests = []
    for _ in range(600):
        ests.append(obs.update(w + rng.normal(0, 0.005, 3), tau, inertia, learn=True))
        w = w + TS * (tau + d) / np.asarray(inertia)
    late = np.array(ests[400:])      # the last 2 s
    # unbiased: the mean within 1e-3 N m (1 % of the 0.1 N m limit); the 5 mm/s rate noise of each
    # tick leaves a spread of a few 1e-3 N m (kept below 5e-3 N m, 5 % of the limit)
    assert np.max(np.abs(late.mean(axis=0) - d)) < 1e-3, late.mean(axis=0)
    assert np.max(late.std(axis=0)) < 5e-3, late.std(axis=0)


def test_position_mpc_answers_a_known_disturbance_with_its_steady_state_input():
    tun = load_position_mpc_tuning()
    mpc = PositionMpc(tun, MASS, 24.0)
    d = np.array([0.2, -0.1, 0.5])
    g = GRAVITY_M_S2
    roll, pitch = -d[1] / g, d[0] / g                 # the tilt that holds d (NED/FRD signs)
    x0 = np.array([0.0, 0.0, -2.0, 0.0, 0.0, 0.0, roll, pitch])
    n = tun.horizon_steps + 1
    ref_p, ref_v = np.tile([0.0, 0.0, -2.0], (n, 1)), np.zeros((n, 3))
    for _ in range(30):                               # u_prev settles on the steady-state input
        out = mpc.step(x0, ref_p, ref_v, disturbance_ned_m_s2=d)
    assert out.pitch_rad == pytest.approx(pitch / tun.pitch_gain, abs=1e-6)
    assert out.roll_rad == pytest.approx(roll / tun.roll_gain, abs=1e-6)
    tilt = math.cos(roll) * math.cos(pitch)
    assert out.thrust_n == pytest.approx(MASS * (g + d[2]) / tilt, abs=1e-5)
    # the paper's model (no d) at the same state does not hold it: it commands the tilt away
    # (0.023 rad the other way here), so the vehicle leaves the reference
    paper = PositionMpc(tun, MASS, 24.0)
    assert abs(paper.step(x0, ref_p, ref_v).pitch_rad - pitch / tun.pitch_gain) > 0.01


def test_attitude_mpc_with_a_torque_disturbance_has_no_offset():
    """The attitude MPC's own model (torque lag + inertia) with a constant external torque: with
    the disturbance fed in, the roll settles at the setpoint and u -> -d; without it (the paper)
    it settles off it."""
    tun = load_attitude_mpc_tuning()
    inertia = np.asarray(PAPER_FORMATION_INERTIAS_KGM2["X"])
    d = np.array([0.02, -0.015, 0.0])
    a = math.exp(-TS / tun.torque_time_constant_s)
    finals = {}
    for name, feed in (("offset_free", True), ("paper", False)):
        mpc = AttitudeMpc(tun, PAPER_FORMATION_INERTIAS_KGM2)
        eta, rate, tau = np.zeros(3), np.zeros(3), np.zeros(3)
        for _ in range(500):
            u = mpc.step(eta, rate, np.zeros(3), torque_disturbance_nm=d if feed else None).torque_nm
            # exact enough for a check: 10 sub-steps of the lag and the rigid body per tick
            for _ in range(10):
                tau = tau + (1 - a ** 0.1) * (u - tau)
                rate = rate + 0.1 * TS * (tau + d) / inertia
                eta = eta + 0.1 * TS * rate
        finals[name] = (eta.copy(), u.copy())
    eta, u = finals["offset_free"]
    assert np.max(np.abs(eta[:2])) < 1e-4 and np.allclose(u[:2], -d[:2], atol=1e-4), finals
    assert np.max(np.abs(finals["paper"][0][:2])) > 1e-3       # the paper's scheme keeps an offset


def _hover(mass_error: float, controller: str, cog_x_m: float = 0.0) -> dict:
    af = load_airframe()
    sc = load_scenario("hover", af.formation_names)
    tuning = ControllerTuning.load(controller=controller)
    log = run_closed_loop(sc, true_airframe(af, mass_error=mass_error, cog_error_m=(cog_x_m, 0.0, 0.0)),
                          tuning, nominal_airframe=af)
    return summarize(log, sc, mode="in-process", model_mode="switching", wall_time_s=1.0, seed=sc.seed)


@pytest.mark.slow
def test_a_mass_error_leaves_no_altitude_offset_with_default():
    """+10 % mass against the nominal airframe, the full hover: the paper's scheme sags 0.44 m
    (the README's robustness figure), default holds the 2 cm altitude bound."""
    paper, default = _hover(0.1, "paper"), _hover(0.1, "default")
    assert paper["position_error_max_m"]["z"] > 0.3
    assert default["position_error_max_m"]["z"] < 0.02
    assert default["position_error_max_m"]["x"] < 0.04 and default["position_error_max_m"]["y"] < 0.04


def test_parts_off_in_default_are_the_paper(tmp_path):
    sel = ControllerTuning.load(controller="default").controller
    assert sel.parts.position_observer == 1 and sel.parts.torque_observer == 1
    off = dataclasses.replace(sel.parts, position_observer=0, torque_observer=0)
    assert ControllerSelection("default", off).parts.position_observer == 0


def _mode_change_sag_m(observer_mode_reset: int, mass_error: float) -> float:
    """Largest |z + 2| of a hover at 2 m (Commander + SITL in lockstep, the plant ``mass_error``
    heavier, the controller nominal) over three flight-mode changes 5 s apart, LOITER -> OFFBOARD
    -> LOITER -> OFFBOARD, with MPC_DOB_RST as given (set over the parameter registry)."""
    from firmware_model.parameters import build_registry
    from foldquad_core.px4_vocabulary import Mode
    from test_failsafes import InProcessVehicle
    v = InProcessVehicle(45.0, true_airframe=true_airframe(load_airframe(), mass_error))
    reg = build_registry(v.com.ctrl, v.com)
    assert reg.set("MPC_DOB_RST", observer_mode_reset).accepted
    v.take_off(2.0, until_s=20.0)     # the observer has learnt the mass error by then
    sp = np.array([0.0, 0.0, -2.0])
    worst = 0.0
    for k in range(3):
        if k % 2 == 0:
            v.com.offboard_setpoint(sp, None)
            assert v.com.set_mode(Mode.OFFBOARD).ok
        else:
            assert v.com.set_mode(Mode.LOITER).ok
        t1 = v.t
        while v.t < t1 + 5.0:
            if v.com.mode is Mode.OFFBOARD:
                v.com.offboard_setpoint(sp, None)
            v.step()
            worst = max(worst, abs(float(v.position[2]) + 2.0))
    return worst


def test_mode_changes_keep_the_disturbance_estimate_unless_mpc_dob_rst():
    # The estimate describes the vehicle (its mass), not the mode: kept (MPC_DOB_RST 0, default),
    # a +10 % heavier vehicle holds 2 m through three mode changes within the paper's 0.02 m z
    # bound (measured 5.1 mm, the same as the nominal vehicle's 5.0); restarted at each change
    # (MPC_DOB_RST 1, the first wording) it sags while the observer learns again
    # (measured 98 mm: the position MPC loses the 0.98 m/s^2 it was compensating)
    kept = _mode_change_sag_m(0, 0.10)
    restarted = _mode_change_sag_m(1, 0.10)
    assert kept < 0.02, kept
    assert restarted > 0.05, restarted


def test_mpc_dob_rst_is_a_validated_parameter():
    from firmware_model.parameters import build_registry
    from test_failsafes import InProcessVehicle
    v = InProcessVehicle(1.0)
    reg = build_registry(v.com.ctrl, v.com)
    assert reg.get("MPC_DOB_RST") == 0
    r = reg.set("MPC_DOB_RST", 2)                 # a switch: 0 or 1
    assert not r.accepted and r.value == 0 and "MPC_DOB_RST" in r.reason
