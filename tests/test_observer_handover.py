"""The observers' hand-over low-pass under loop latency (issue 16, the delay targets).

The mechanism, measured: the torque observer's estimate tracked within two ticks (−3 dB near
20 Hz at ``MPC_TOB_Q`` 0.05) and, fed forward as ``u_ss = −d``, closed a loop around the loop
delay with the attitude MPC. On the MPC's own linear model that loop is stable but has no
margin: at 50 ms a plant with 20 % less inertia than the model limit-cycles at the 0.1 N·m
limit, and 5 mm/s of rate noise gives 3.7× the torque rms of the same loop without the observer.
Handing ``d`` over through a first-order low-pass of ``max(τ_0, k·L)`` keeps the offset-free
steady state and removes both.

Numbers, not shapes: the time-constant rule, ``τ = 0`` is the old hand-over to the bit, the
low-pass's step response and steady state, the linear loop's margin and noise gain, and in
closed loop the hover at 50 ms and the square at 20 ms against the paper's bounds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.scenario import load_scenario
from foldquad.sim.closed_loop import run_closed_loop
from firmware_model.control import delay_predictor as dp
from firmware_model.control.attitude_mpc import (AttitudeMpc, PAPER_FORMATION_INERTIAS_KGM2, discretise_attitude_model,
                                                 load_attitude_mpc_tuning)
from firmware_model.control.disturbance_observer import (AccelerationDisturbanceObserver, TorqueDisturbanceObserver,
                                                         handover_time_constant_s)
from firmware_model.control.flight_controller import ControllerTuning, with_bus_delay
from firmware_model.control.mpc_cascade import CascadeParts

TS = 0.01
# the hand-over as it was before the low-pass; and without the setpoint ramp and the rate filter, which came later
OFF = dict(torque_observer_time_constant_s=0.0, position_observer_time_constant_s=0.0, observer_delay_factor=0.0,
           attitude_setpoint_ramp_s=0.0, rate_filter_noise_rad_s2=0.0)


def test_the_time_constant_is_the_floor_or_k_loop_delays():
    # GIVEN the preset's floors (0.5 s torque, 0.3 s acceleration) and k = 20
    # THEN 0 and 20 ms keep the floors, 50 ms gives 1 s for both
    assert handover_time_constant_s(0.5, 20.0, 0.0) == 0.5
    assert handover_time_constant_s(0.5, 20.0, 0.020) == 0.5
    assert handover_time_constant_s(0.3, 20.0, 0.020) == pytest.approx(0.4)
    assert handover_time_constant_s(0.5, 20.0, 0.050) == pytest.approx(1.0)
    assert handover_time_constant_s(0.0, 0.0, 0.050) == 0.0
    for args, name in (((-0.1, 20.0, 0.0), "floor_s"), ((0.5, math.nan, 0.0), "delay_factor"),
                       ((0.5, 20.0, math.inf), "loop_delay_s")):
        with pytest.raises(ValueError, match=name):
            handover_time_constant_s(*args)


def _torque_run(obs: TorqueDisturbanceObserver, d: np.ndarray, ticks: int, seed: int = 1) -> np.ndarray:
    inertia = PAPER_FORMATION_INERTIAS_KGM2["T"]
    tau = np.array([0.01, 0.0, -0.005])
    rng = np.random.default_rng(seed)
    w = np.zeros(3)
    out = []
    for _ in range(ticks):
        out.append(obs.update(w + rng.normal(0, 0.005, 3), tau, inertia, learn=True))
        w = w + TS * (tau + d) / np.asarray(inertia)
    return np.array(out)


def test_zero_time_constant_hands_the_estimate_over_as_before_to_the_bit():
    d = np.array([0.03, -0.02, 0.01])
    old = _torque_run(TorqueDisturbanceObserver(TS, 0.05, 0.005, 0.5, 0.08), d, 300)
    new = _torque_run(TorqueDisturbanceObserver(TS, 0.05, 0.005, 0.5, 0.08, handover_time_constant_s=0.0), d, 300)
    assert np.array_equal(old, new)
    acc = AccelerationDisturbanceObserver(TS, 0.15, 0.2, 0.002, 0.005, 3.0, 0.025, 0.01, GRAVITY_M_S2)
    for k in range(50):
        got = acc.update(np.full(3, 0.01 * k), np.full(3, 0.1), learn=True)
        assert np.array_equal(got, acc.estimate_m_s2)


def test_the_torque_handed_over_follows_a_first_order_lag_and_is_unbiased():
    # GIVEN a constant 0.03 / -0.02 / 0.01 N m seen from the first tick, the rates with 5 mm/s noise
    d = np.array([0.03, -0.02, 0.01])
    tau_s = 0.5
    obs = TorqueDisturbanceObserver(TS, 0.05, 0.005, 0.5, 0.08, handover_time_constant_s=tau_s)
    out = _torque_run(obs, d, 600)
    # THEN one time constant after the start it is 1 - 1/e of the way (the filter itself converges
    # within a few ticks, so the lag is the low-pass's: 0.632 within 0.03 of d, rate noise included)
    frac = out[int(tau_s / TS)] / d
    assert np.all(np.abs(frac - (1.0 - math.exp(-1.0))) < 0.05), frac
    # AND after 6 tau the mean of the last second is d within 1e-3 N m (1 % of the torque limit)
    late = out[-100:]
    assert np.max(np.abs(late.mean(axis=0) - d)) < 1e-3, late.mean(axis=0)
    # AND the noise handed over is a small fraction of the filter's own (measured 0.017-0.021x per
    # axis: a 0.5 s low-pass on a nearly white estimate): below 0.1x
    raw = _torque_run(TorqueDisturbanceObserver(TS, 0.05, 0.005, 0.5, 0.08), d, 600)[-300:]
    assert np.max(late.std(axis=0) / raw.std(axis=0)) < 0.1, (late.std(axis=0), raw.std(axis=0))


def _attitude_loop(delay_ticks: int, handover_s: float | None, inertia_scale: float = 1.0,
                   rate_noise_rad_s: float = 0.0, ticks: int = 2000) -> np.ndarray:
    """The attitude loop alone, wired as ``MpcCascade.step`` wires it (torque observer, delay
    predictor, attitude MPC), on the MPC's own discrete model of the X formation with the
    command acting ``delay_ticks`` late; ``inertia_scale`` scales the plant's inertia against the
    model's. ``handover_s`` None: no observer. Returns the pitch torque commanded each tick."""
    tun = load_attitude_mpc_tuning()
    mpc = AttitudeMpc(tun, PAPER_FORMATION_INERTIAS_KGM2)
    qp = mpc.active_qp
    a_p, b_p = discretise_attitude_model(np.asarray(qp.inertia_kgm2) * inertia_scale,
                                         tun.torque_time_constant_s, tun.sample_time_s)
    obs = None if handover_s is None else TorqueDisturbanceObserver(TS, 0.05, 0.005, 0.5, 0.08,
                                                                    handover_time_constant_s=handover_s)
    hist = dp.CommandHistory(delay_ticks, 6) if delay_ticks else None
    pending = [np.zeros(3)] * delay_ticks
    x = np.zeros(9)
    x[1] = 0.01                                  # a 10 mrad pitch kick
    prev = np.zeros(3)
    rng = np.random.default_rng(0)
    out = []
    for k in range(ticks):
        rates = x[3:6] + rng.normal(0.0, rate_noise_rad_s, 3) if rate_noise_rad_s else x[3:6].copy()
        sent = None if hist is None else hist.rows()
        d = None
        if obs is not None:
            now = mpc.torque_estimate_nm if sent is None else sent[0, :3].copy()
            d = obs.update(rates, 0.5 * (prev + now), tuple(qp.inertia_kgm2), learn=k > 10)
            prev = now
        eul, rat = x[0:3].copy(), rates
        if sent is not None:
            eul, rat = dp.predict_attitude(qp.a, qp.b, eul, rat, sent[0, :3], sent[:, 3:], d)
        before = mpc.torque_estimate_nm
        u = mpc.step(eul, rat, np.zeros(3), torque_disturbance_nm=d).torque_nm
        if hist is not None:
            hist.push(np.concatenate([before, u]))
        pending.append(u.copy())
        x = a_p @ x + b_p @ pending.pop(0)
        out.append(u[1])
    return np.array(out)


def test_on_the_linear_model_the_fast_hand_over_has_no_margin_at_50_ms_and_the_low_pass_restores_it():
    # GIVEN 5 ticks (50 ms) of delay and a plant with 20 % less inertia than the model
    # WHEN the observer's estimate is handed over as it is, THEN the loop limit-cycles at the
    # 0.1 N m limit (measured rms 0.073 N m over the last 10 s); without the observer and with the
    # 1 s low-pass (the preset at 50 ms) the kick dies out (measured rms 1e-11 N m; bound 1e-4)
    fast = _attitude_loop(5, 0.0, inertia_scale=0.8)[1000:]
    assert np.abs(fast).max() > 0.099 and np.sqrt(np.mean(fast ** 2)) > 0.05
    for handover in (None, 1.0):
        calm = _attitude_loop(5, handover, inertia_scale=0.8)[1000:]
        assert np.sqrt(np.mean(calm ** 2)) < 1e-4, handover


def test_on_the_linear_model_the_low_pass_takes_the_observers_noise_gain_out_at_50_ms():
    # GIVEN 5 mm/s of rate noise (the hover's) and 50 ms of delay, the exact model
    # THEN the pitch torque rms is 22.1 mN m with the estimate handed over as it is, 5.9 without the
    # observer and 6.1 with the 1 s low-pass (measured): within 1.3x of no observer (the tolerance
    # leaves room for another noise draw), and under half of the fast hand-over's
    rms = {h: float(np.sqrt(np.mean(_attitude_loop(5, h, rate_noise_rad_s=0.005, ticks=3000)[1000:] ** 2)))
           for h in (0.0, None, 1.0)}
    assert rms[0.0] > 3.0 * rms[None], rms
    assert rms[1.0] < 1.3 * rms[None] and rms[1.0] < 0.5 * rms[0.0], rms


def _fly(scenario: str, latency_ms: float, **parts):
    af = load_airframe()
    sc = load_scenario(scenario, af.formation_names)
    t = ControllerTuning.load(controller="default")
    if parts:
        t = dataclasses.replace(t, controller=dataclasses.replace(
            t.controller, parts=dataclasses.replace(t.controller.parts, **parts)))
    log = run_closed_loop(sc, af, with_bus_delay(t, latency_ms), controller_latency_ms=latency_ms or None)
    t_s = log.column("t_s")
    after = t_s >= sc.settle_time_s
    err = [float(np.abs(log.column(f"{a}_m")[after] - log.column(f"ref_{a}_m")[after]).max()) for a in "xyz"]
    ty = log.column("torque_cmd_y_nm")
    window = (t_s >= 30.0) & (t_s < 45.0)
    chatter = int((np.abs(ty[window]) > 0.05).sum())
    return err, chatter, [float(np.abs(log.column(f"torque_cmd_{a}_nm")[after]).max()) for a in "xy"]


@pytest.mark.slow
def test_the_hover_at_50_ms_keeps_the_papers_bounds_and_the_pitch_torque_stops_chattering():
    """The hover (seed 1, X → H → Y → T, the scenario's estimate noise) with 50 ms of actuator
    latency, in process, the tuning told the delay: with the estimate handed over as it is x is
    0.091 m and 265 ticks of 30–45 s have |τy| > 0.05 N·m (measured); with the preset's low-pass
    x 0.012 m, z 0.004 m, 91 ticks. Bounds: the paper's 0.04 / 0.04 / 0.02 m; the chatter below
    half of the old count (seeds 1–16: 270 -> 59 mean, at most 115)."""
    err_old, chat_old, _ = _fly("hover", 50.0, **OFF)
    err, chat, _ = _fly("hover", 50.0)
    assert err_old[0] > 0.04 and chat_old > 200, (err_old, chat_old)
    assert err[0] < 0.04 and err[1] < 0.04 and err[2] < 0.02, err
    assert chat < 0.5 * chat_old, (chat, chat_old)


@pytest.mark.slow
def test_the_square_at_20_ms_keeps_the_papers_torque_bound():
    """The square (exact state, 3 s changes) with 20 ms of actuator latency: handed over as it is,
    the torque estimate drives τy to the 0.1 N·m limit in the X → H and H → Y changes; with the
    preset's low-pass max |τx|, |τy| = 0.009 / 0.016 N·m (measured), under the paper's 0.02."""
    _, _, tq_old = _fly("square", 20.0, **OFF)
    _, _, tq = _fly("square", 20.0)
    assert tq_old[1] > 0.05, tq_old
    assert tq[0] < 0.02 and tq[1] < 0.02, tq


def test_the_hand_over_parameters_are_declared_and_bad_values_refused():
    for field, bad in (("torque_observer_time_constant_s", -0.1), ("torque_observer_time_constant_s", 6.0),
                       ("position_observer_time_constant_s", 11.0), ("observer_delay_factor", -1.0),
                       ("observer_delay_factor", 101.0)):
        with pytest.raises(Exception, match=field):
            CascadeParts(**{field: bad})


@pytest.mark.parametrize("name, value, why", [("MPC_TOB_TAU", -1.0, ">= 0"), ("MPC_TOB_TAU", math.nan, "finite"),
                                              ("MPC_DOB_TAU", 20.0, "<= 10"), ("MPC_OBS_DLYK", 500.0, "<= 100")])
def test_mavlink_refuses_bad_hand_over_values_and_echoes_the_value_in_force(name, value, why):
    from test_commander import Loop
    from firmware_model.parameters import build_registry
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    in_force = reg.get(name)
    r = reg.set(name, value)
    assert not r.accepted and why in r.reason and r.value == in_force


def test_a_new_time_constant_over_mavlink_keeps_the_estimate():
    # GIVEN default flying with a learnt torque estimate, WHEN MPC_TOB_TAU and MPC_DELAY_MS change,
    # THEN the observer is the same object with the same estimate and the new time constant
    from test_commander import Loop
    from firmware_model.parameters import build_registry
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    law = lp.ctrl.law
    obs = law.torque_observer
    obs.d_nm = np.array([0.01, -0.02, 0.0])
    assert reg.set("MPC_TOB_TAU", 0.8).accepted and reg.set("MPC_DELAY_MS", 50.0).accepted
    law = lp.ctrl.law
    assert law.torque_observer is obs and np.array_equal(obs.d_nm, [0.01, -0.02, 0.0])
    assert obs.handover_time_constant_s == pytest.approx(max(0.8, 20.0 * 0.05))
    assert law.position_observer.handover_time_constant_s == pytest.approx(max(0.3, 20.0 * 0.05))
