"""The morphing preview (issue 16, item 4): the torque the motors' lag leaves out of a change.

* the preview's arms equal the SITL's servos over a change (same rate limit and lag);
* its input offset ``v`` makes the attitude MPC's torque model match the plant's torque over
  a Y → T change at 0.25 s (the worst case: 0.19 N·m of lag torque), where the paper's model
  (no offset) is off by the whole lag torque;
* zero offsets change nothing to the bit; ``MPC_MORPH_EN`` 0 is today's ``default`` to the bit
  (figures recorded from main before the part existed);
* in closed loop the hover at 0.25 s ramps keeps the paper's bounds with the preview and not
  without it;
* the parameters are declared with their ranges and bad values are refused over MAVLink with
  the value in force echoed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import formation_angles, load_airframe
from foldquad_core.messages import ActuatorCommand
from foldquad_core.scenario import load_scenario
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from foldquad.sim.closed_loop import run_closed_loop
from firmware_model.control.attitude_mpc import AttitudeMpc, PAPER_FORMATION_INERTIAS_KGM2, load_attitude_mpc_tuning
from firmware_model.control.control_law import ArmTrajectory
from firmware_model.control.flight_controller import ControllerTuning
from firmware_model.control.morph_preview import MorphPreview
from firmware_model.control.mpc_cascade import CascadeParts

RATE_HZ = 100
TS = 1.0 / RATE_HZ


def _fly_change(ramp_s: float, start: str = "Y", end: str = "T"):
    """The SITL plant with a constant hover wrench while the arms change from ``start`` to ``end``;
    per control tick: the plant's torque M(θ)·f, the measured arms, and what the preview gives."""
    af = load_airframe()
    sim = Simulator(af, SimulatorConfig(physics_rate_hz=1000, control_rate_hz=RATE_HZ),
                    np.random.default_rng(0), start)
    hover = af.hover_thrust_n
    a0 = formation_angles(af, start)
    for _ in range(50):     # 0.5 s: the motors settle on the hover thrusts (20 time constants)
        sim.apply(ActuatorCommand(sim.time_us, np.zeros(3), hover, a0, True))
        sim.advance(10)
    traj = ArmTrajectory(a0, formation_angles(af, end), sim.time_s, ramp_s, "smoothstep")
    prev = MorphPreview(af, RATE_HZ, 40)
    a = math.exp(-TS / af.motor_time_constant_s)
    tau_plant, tau_model, tau_paper, arms_err = [], [], [], []
    tm = (sim.allocation @ np.array(sim.motor_thrust_n))[1:]
    model, paper = tm.copy(), tm.copy()
    first = None
    for k in range(int(round((ramp_s + 0.2) / TS))):
        t = sim.time_s
        meas = np.array(sim.arm_angles_rad)
        targets = traj.at(t)
        idx = prev.update(t, traj if not traj.done_at(t) else None, meas, targets)
        if first is None:
            first = (idx, prev.offsets(idx, hover, model))
        if idx is not None:
            arms_err.append(float(np.max(np.abs(prev.arms_at(idx, 0) - meas))))
        v = np.zeros(3) if idx is None else prev.offsets(idx, hover, model)[0]
        sim.apply(ActuatorCommand(sim.time_us, np.zeros(3), hover, targets, True))
        sim.advance(10)
        # the attitude MPC's torque model over the tick, demand u = 0: with the offset and without
        model = a * model + (1.0 - a) * v
        paper = a * paper
        tau_plant.append((sim.allocation @ np.array(sim.motor_thrust_n))[1:])
        tau_model.append(model.copy())
        tau_paper.append(paper.copy())
    return np.array(tau_plant), np.array(tau_model), np.array(tau_paper), np.array(arms_err), first, prev


def test_the_previewed_arms_are_the_servos_of_the_plant():
    """Y → T at 0.25 s: 90 deg on arms 2 and 3, faster than the servos' 450 deg/s at the peak of the
    smoothstep, so the rate limit and the 30 ms lag both act; the preview follows the SITL's servos to
    1e-9 rad (the same model, sub-stepped at the physics rate), and never re-seeds."""
    _, _, _, arms_err, _, prev = _fly_change(0.25)
    assert arms_err.size >= 40
    assert arms_err.max() < 1e-9
    assert prev.reseeds == 0


@pytest.mark.parametrize("ramp_s", [0.25, 0.5, 1.0])
def test_the_preview_model_matches_the_plant_torque_over_a_transition(ramp_s):
    """The plant's torque M(θ)·f (motors lagging the mixer's redistribution) against the attitude
    MPC's torque model: with the preview's offset within 3 % of the peak lag torque, tick by tick
    (measured 2.1 / 2.3 / 2.8 %: the offset is the tick's mean, the lag weighs its end more); without
    it the model misses the whole lag torque. The peak is 0.048 N·m s / ramp (0.048 N·m at 1 s), less
    at 0.25 s where the servos' 450 deg/s rate limit stretches the change (measured 0.162 / 0.093 /
    0.047 N·m)."""
    plant, model, paper, _, _, _ = _fly_change(ramp_s)
    peak = np.abs(plant[:, 1]).max()
    assert peak == pytest.approx({0.25: 0.162, 0.5: 0.093, 1.0: 0.047}[ramp_s], rel=0.02)
    err_model = np.abs(plant - model).max()
    err_paper = np.abs(plant - paper).max()
    assert err_model < 0.03 * peak, (err_model, peak)
    assert err_paper > 0.9 * peak
    assert np.abs(plant[:, [0, 2]]).max() < 1e-9     # Y -> T is symmetric: roll and yaw stay zero


def test_the_horizon_preview_from_the_first_tick_predicts_the_whole_change():
    """The offsets the MPC gets on the change's first tick (0.4 s of horizon over a 0.25 s ramp and
    the servo tail), propagated open loop through the lag, match the plant's torque over the whole
    horizon within 5 % of the peak (the torque in force is held at its first-tick value)."""
    plant, _, _, _, (idx, v), _ = _fly_change(0.25)
    assert idx == 0 and v.shape == (40, 3)
    a = math.exp(-TS / load_airframe().motor_time_constant_s)
    tau, pred = plant[0] * 0.0, []
    for k in range(40):
        tau = a * tau + (1.0 - a) * v[k]
        pred.append(tau.copy())
    pred = np.array(pred)
    peak = np.abs(plant[:40, 1]).max()
    assert np.abs(pred - plant[:40]).max() < 0.05 * peak


def test_zero_offsets_change_nothing_to_the_bit():
    """``input_offsets_nm`` of zeros solves the same QP (the gradient gains exactly 0) and moves the
    torque estimate by exactly 0: the same torques as without, bit for bit, over 200 ticks."""
    tuning = load_attitude_mpc_tuning()
    a = AttitudeMpc(tuning, PAPER_FORMATION_INERTIAS_KGM2)
    b = AttitudeMpc(tuning, PAPER_FORMATION_INERTIAS_KGM2)
    rng = np.random.default_rng(3)
    zeros = np.zeros((tuning.prediction_horizon_steps, 3))
    for k in range(200):
        eul, rates = rng.normal(0, 0.05, 3), rng.normal(0, 0.2, 3)
        ref = np.array([0.02, -0.03, 0.1])
        ua = a.step(eul, rates, ref).torque_nm
        ub = b.step(eul, rates, ref, input_offsets_nm=zeros).torque_nm
        assert np.array_equal(ua, ub), k
    assert np.array_equal(a.torque_estimate_nm, b.torque_estimate_nm)


def test_a_known_offset_is_cancelled_within_the_limit():
    """A constant offset v = 0.04 N·m on pitch over the horizon: the optimum answers u = −v (the
    feed-forward; ``R`` weighs u + v, so it costs nothing), reached within the rate limit's ramp
    (0.03 N·m a tick): after 30 ticks u_y = −0.04 within 1e-4 N·m and the pitch within 1e-3 rad; a
    bad offsets array is refused (counted) and the tick solves without it."""
    tuning = load_attitude_mpc_tuning()
    mpc = AttitudeMpc(tuning, PAPER_FORMATION_INERTIAS_KGM2)
    inertia = PAPER_FORMATION_INERTIAS_KGM2["X"]
    v = np.zeros((tuning.prediction_horizon_steps, 3))
    v[:, 1] = 0.04
    lag = math.exp(-TS / tuning.torque_time_constant_s)
    tau, rate, pitch = 0.0, 0.0, 0.0
    for _ in range(30):
        u = mpc.step(np.array([0.0, pitch, 0.0]), np.array([0.0, rate, 0.0]), np.zeros(3),
                     input_offsets_nm=v).torque_nm
        for _ in range(10):   # the true lag at 1 ms
            tau += (1.0 - math.exp(-1e-3 / tuning.torque_time_constant_s)) * (u[1] + 0.04 - tau)
            rate += tau / inertia[1] * 1e-3
            pitch += rate * 1e-3
    assert u[1] == pytest.approx(-0.04, abs=1e-4)
    assert abs(pitch) < 1e-3
    assert mpc.torque_estimate_nm[1] == pytest.approx(tau, abs=1e-3)
    assert lag < 1.0
    mpc.step(np.zeros(3), np.zeros(3), np.zeros(3), input_offsets_nm=np.full((3, 3), np.nan))
    assert mpc.offset_rejects == 1


# -- the part in the cascade ------------------------------------------------------------
def _hover_tuning(controller: str, ramp_s: float, **parts) -> ControllerTuning:
    t = ControllerTuning.load(controller=controller)
    t = dataclasses.replace(t, formation=dataclasses.replace(t.formation, transition_time_s=ramp_s))
    if parts:
        t = dataclasses.replace(t, controller=dataclasses.replace(
            t.controller, parts=dataclasses.replace(t.controller.parts, **parts)))
    return t


def test_switch_off_is_todays_default_to_the_bit():
    """``default`` with ``MPC_MORPH_EN`` 0 (the part is only built when on): the hover's first 32 s
    with 0.5 s changes gives the figures main gave before the part existed, recorded to the last
    digit (sum and max of |τy|, of x, of the thrust over 3200 ticks)."""
    af = load_airframe()
    # on the truth, as flown then (the EKF became the default estimator later)
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=32.0, estimator="truth")
    # and without the observers' hand-over low-pass (MPC_TOB_TAU, MPC_DOB_TAU, MPC_OBS_DLYK), the setpoint
    # ramp and the rate filter (MPC_ATT_RAMP, MPC_RATE_KF_Q), which came later
    t = _hover_tuning("default", 0.5, morph_preview=0, torque_observer_time_constant_s=0.0,
                      position_observer_time_constant_s=0.0, observer_delay_factor=0.0,
                      attitude_setpoint_ramp_s=0.0, rate_filter_noise_rad_s2=0.0)
    log = run_closed_loop(sc, af, t)
    got = {c: (float(np.abs(log.column(c)).sum()), float(np.abs(log.column(c)).max()))
           for c in ("torque_cmd_y_nm", "x_m", "thrust_cmd_n")}
    assert got == {"torque_cmd_y_nm": (50.06650361753435, 0.08224011875830826),
                   "x_m": (6.589144833872719, 0.010202450293380372),
                   "thrust_cmd_n": (31395.639495785297, 10.087313238523302)}


@pytest.mark.slow
def test_the_hover_at_quarter_second_changes_keeps_the_papers_bounds_with_the_preview():
    """The hover (X → H → Y → T every 15 s) with every change ramped over 0.25 s (the servos' speed):
    Y → T asks 0.17 N·m of lag torque against the 0.1 N·m limit. Without the preview the x error
    passes 0.5 m (measured: paper 1.28 m, default 0.63 m); with it (the preset: MPC_MORPH_EN 1, the
    servos 100 ms after the command) every axis stays within the paper's 0.04 / 0.04 / 0.02 m
    (measured 0.011 / 0.008 / 0.006 m) with no torque-constraint violation."""
    af = load_airframe()
    sc = load_scenario("hover", af.formation_names)
    on = run_closed_loop(sc, af, _hover_tuning("default", 0.25))
    off = run_closed_loop(sc, af, _hover_tuning("default", 0.25, morph_preview=0))

    def err(log):
        t = log.column("t_s") >= sc.settle_time_s
        return [float(np.abs(log.column(f"{a}_m")[t] - log.column(f"ref_{a}_m")[t]).max()) for a in "xyz"]

    e_on, e_off = err(on), err(off)
    assert e_on[0] < 0.04 and e_on[1] < 0.04 and e_on[2] < 0.02, e_on
    assert e_off[0] > 0.5, e_off
    tq = np.stack([on.column(f"torque_cmd_{a}_nm") for a in "xyz"])
    assert np.abs(tq).max() <= 0.1 + 1e-9 and np.abs(np.diff(tq, axis=1)).max() <= 0.03 + 1e-9


def test_morph_parts_are_declared_and_bad_values_refused():
    for field, bad in (("morph_preview", 2), ("morph_preview_gain", -0.1), ("morph_preview_gain", 2.5),
                       ("morph_schedule_lead_ms", 500.0), ("morph_servo_delay_ms", -1.0)):
        with pytest.raises(Exception, match=field):
            CascadeParts(**{field: bad})


@pytest.mark.parametrize("name, value, why", [("MPC_MORPH_EN", 2, "<= 1"), ("MPC_MORPH_K", 3.0, "<= 2"),
                                              ("MPC_MORPH_K", math.nan, "finite"),
                                              ("MPC_MORPH_LEAD", -5.0, ">= 0"), ("MPC_MORPH_DLY", 600.0, "<= 500")])
def test_mavlink_refuses_bad_morph_values_and_echoes_the_value_in_force(name, value, why):
    from test_commander import Loop
    from firmware_model.parameters import build_registry
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    assert reg.set("MPC_MORPH_K", 0.5).accepted
    assert lp.ctrl.tuning.controller.parts.morph_preview_gain == 0.5
    in_force = reg.get(name)
    r = reg.set(name, value)
    assert not r.accepted and why in r.reason and r.value == in_force
    assert lp.ctrl.tuning.controller.parts.morph_preview_gain == 0.5


def test_the_offset_maps_equal_the_explicit_block_toeplitz_prediction():
    """``input_offset_maps``' backward recursion against ``Sv`` formed block by block
    (``(k, j) = A^(k-j) B``): the gradient map ``2 Su' Q Sv + 2 R E`` to 1e-9 relative (``E`` puts
    ``v_k`` on the move acting at step k: ``u_k``, the held last move from ``Nc - 1`` on), the
    state-bound rows (roll and pitch-rate bounds on) equal to ``Sv``'s rows of the bounded states to 1e-12."""
    from firmware_model.control.attitude_mpc import (N_INPUTS, N_STATES, build_condensed_attitude_qp,
                                                     input_offset_maps)
    tuning = dataclasses.replace(load_attitude_mpc_tuning(),
                                 state_bounds=(("roll_rad", -0.3, 0.3), ("pitch_rate_rad_s", -2.0, 2.0)))
    qp = build_condensed_attitude_qp(tuning, PAPER_FORMATION_INERTIAS_KGM2["H"])
    gv, bmap = input_offset_maps(tuning, qp)
    n, m, hp = N_STATES, N_INPUTS, tuning.prediction_horizon_steps
    sv = np.zeros((n * hp, m * hp))
    for k in range(hp):
        for j in range(k + 1):
            sv[n * k:n * (k + 1), m * j:m * (j + 1)] = np.linalg.matrix_power(qp.a, k - j) @ qp.b
    ref = 2.0 * (qp.prediction_input.T * np.tile(tuning.state_weights, hp)) @ sv
    hc = tuning.control_horizon_steps
    for k in range(hp):
        i = min(k, hc - 1)
        ref[m * i:m * (i + 1), m * k:m * (k + 1)] += 2.0 * np.diag(tuning.input_weights)
    assert np.abs(gv - ref).max() <= 1e-9 * np.abs(ref).max()
    sel = [n * k + i for i in (0, 4) for k in range(hp)]
    assert np.abs(bmap - sv[sel]).max() < 1e-12


def test_the_batch_allocation_is_the_airframes_allocation_matrix():
    """``allocation_batch`` and ``allocation_scalar`` (the preview's M(θ): many arm states in numpy,
    one in floats) against ``geometry_snapshot_scalar`` (the plant's) at 50 random arm states, with
    a body CoG offset: equal to 1e-15 N·m/N."""
    from foldquad_core.geometry import GeometryConstants, geometry_snapshot_scalar
    from firmware_model.control.morph_preview import allocation_batch, allocation_scalar
    af = dataclasses.replace(load_airframe(), body_cog_offset_m=(0.004, -0.003, 0.002))
    geo = GeometryConstants.from_airframe(af)
    th = np.random.default_rng(0).uniform(0.0, math.pi / 2, (50, 4))
    ref = np.array([np.reshape(geometry_snapshot_scalar(t.tolist(), geo)[1], (4, 4)) for t in th])
    assert np.abs(allocation_batch(th, geo) - ref).max() <= 1e-15
    one = np.array([np.reshape(allocation_scalar(t.tolist(), geo), (4, 4)) for t in th])
    assert np.abs(one - ref).max() <= 1e-15


def test_a_slow_servo_reseeds_the_preview_from_the_measured_arms():
    """Arms that do not follow the preview (a servo at half its rate) restart it from the measured
    angles (counted), so the offsets follow the arms that move, not the ones commanded."""
    af = load_airframe()
    sim = Simulator(af, SimulatorConfig(physics_rate_hz=1000, control_rate_hz=RATE_HZ),
                    np.random.default_rng(0), "Y")
    sim.set_servo_rate_scale(1, 0.3)
    traj = ArmTrajectory(formation_angles(af, "Y"), formation_angles(af, "T"), 0.0, 0.25, "smoothstep")
    prev = MorphPreview(af, RATE_HZ, 40)
    for _ in range(30):
        t = sim.time_s
        k = prev.update(t, traj, np.array(sim.arm_angles_rad), traj.at(t))
        assert k is not None and np.max(np.abs(prev.arms_at(k, 0) - np.array(sim.arm_angles_rad))) <= 2e-3
        sim.apply(ActuatorCommand(sim.time_us, np.zeros(3), 0.0, traj.at(t), False))
        sim.advance(10)
    assert prev.reseeds > 0


def test_the_campaign_factor_sets_the_default_parts_and_refuses_other_controllers():
    from foldquad.campaign.build import build_run
    from foldquad.campaign.spec import load_campaign
    import yaml
    from pathlib import Path
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "c.yaml"
        f.write_text(yaml.safe_dump({"name": "m", "runner": "sim", "base": {"scenario": "hover"},
                                     "grid": {"controller": ["default"], "morph_preview": [0, 1]}}))
        spec = load_campaign(f)
        built = [build_run(r.as_task(), "sim") for r in spec.runs]
        assert [b.tuning.controller.parts.morph_preview for b in built] == [0, 1]
        assert [b.effective["morph_preview"] for b in built] == [0, 1]
        f.write_text(yaml.safe_dump({"name": "m", "runner": "sim", "base": {"scenario": "hover"},
                                     "grid": {"controller": ["paper"], "morph_preview": [1]}}))
        with pytest.raises(Exception, match="morph_preview"):
            load_campaign(f)


def test_arms_measured_a_loop_delay_ago_are_checked_against_their_own_step():
    """With delay compensation the measured arms are D ticks older than the command's start: given
    that age (D = 2) the preview keeps its seed over a 0.25 s Y → T; checked against the current step
    instead, the arms look 'off' and it re-seeds."""
    af = load_airframe()
    traj = ArmTrajectory(formation_angles(af, "Y"), formation_angles(af, "T"), 0.0, 0.25, "smoothstep")
    truth = MorphPreview(af, RATE_HZ, 40)
    truth.update(0.0, traj, formation_angles(af, "Y"), traj.at(0.0))
    for age, expect_reseeds in ((2, False), (0, True)):
        prev = MorphPreview(af, RATE_HZ, 40)
        for k in range(30):
            meas = truth.arms_at(max(0, k - 2), 0)          # the arms 2 ticks ago
            prev.update(k * TS, traj, meas, traj.at(k * TS), measured_age_steps=age)
        assert (prev.reseeds > 0) == expect_reseeds, age


@pytest.mark.parametrize("preview, lead_s", [(1, 0.1), (0, 0.0)])
def test_the_servos_start_a_change_the_previews_delay_after_the_command(preview, lead_s):
    """``default`` with the preview (``MPC_MORPH_DLY`` 100 ms in the preset) starts the servo ramp
    0.1 s after the command, so the attitude MPC sees the change's lag torque coming; the ramp keeps
    its 0.5 s smoothstep (3p² − 2p³ of p = (t − 0.1 s)/0.5 s, 1e-12 rad); without the preview (and
    for paper) it starts at the next tick, as before."""
    from test_flight_controller import TICK_US, _estimate, _status
    from firmware_model.control.flight_controller import FlightController
    af = load_airframe()
    t = ControllerTuning.load(controller="default")
    assert t.controller.parts.morph_servo_delay_ms == 100.0 and t.controller.parts.morph_preview == 1
    t = dataclasses.replace(t, controller=dataclasses.replace(
        t.controller, parts=dataclasses.replace(t.controller.parts, morph_preview=preview)))
    ctrl = FlightController(af, t, RATE_HZ, "X")
    assert ctrl.law.formation_lead_s == lead_s
    ctrl.armed = True
    ctrl.set_waypoints([])
    ctrl.hold_at(np.array([0.0, 0.0, -2.0]))
    x, h = formation_angles(af, "X"), formation_angles(af, "H")
    ctrl.command_formation("H", 0.5)
    hover_n = af.hover_thrust_n / 4
    for k in range(80):
        ctrl.step(_estimate(k * TICK_US), _status(k * TICK_US, ctrl.servo_targets_rad, hover_n))
        p = min(1.0, max(0.0, k * TS - lead_s) / 0.5)
        np.testing.assert_allclose(ctrl.servo_targets_rad, x + p * p * (3 - 2 * p) * (h - x), rtol=0, atol=1e-12,
                                   err_msg=f"tick {k}")
    assert ctrl.arm_trajectory() is None      # done after lead + ramp (0.6 s)


@pytest.mark.parametrize("latency_ms, delay_ticks", [(0.0, 0), (20.0, 2), (50.0, 5)])
def test_under_loop_latency_the_offsets_are_the_plants_lag_torque_where_the_command_acts(
        monkeypatch, latency_ms, delay_ticks):
    """In closed loop with ``latency_ms`` on the actuator bus (the controller told it, as ``foldquad
    run`` tells foldquad-fc: ``with_bus_delay``, MPC_DELAY_MS = the latency), the preview's first
    offset at tick k is the plant's lag torque ``τ_m [Ṁ M⁻¹ g]_τ`` (from the plant's arms and motor
    thrusts, step-averaged as the preview's) over tick ``k + D``, where tick k's command acts: the
    servo targets ride the same bus as the torque, so preview step k is already that tick and no
    shift by ``D`` is wanted. A Y → T at 0.25 s (0.17 N·m of lag torque): rms of the pitch
    difference where |v| > 0.01 N·m below 2 mN·m (measured 0.34 / 0.30 / 0.31 mN·m for D = 0 / 2 / 5),
    one tick early or late above 5 mN·m (measured 10.3-10.4 mN·m). The offsets shifted by D (the
    hypothesis that they were indexed from the wrong tick) fail it: 20 / 46 mN·m at D = 2 / 5."""
    from foldquad_core.geometry import GeometryConstants
    from foldquad_core.scenario import FormationChange
    from firmware_model.control import morph_preview as mp
    from firmware_model.control.flight_controller import with_bus_delay

    used: dict[int, np.ndarray] = {}
    tick = [0]
    update, offsets = mp.MorphPreview.update, mp.MorphPreview.offsets

    def updating(self, t_s, *args, **kw):
        tick[0] = int(round(t_s / TS))                          # the tick being computed
        return update(self, t_s, *args, **kw)

    def recording(self, k, thrust_n, torque_nm, gain=1.0):
        v = offsets(self, k, thrust_n, torque_nm, gain)
        used[tick[0]] = v[0].copy()                             # the offset that tick's MPC is given
        return v

    monkeypatch.setattr(mp.MorphPreview, "update", updating)
    monkeypatch.setattr(mp.MorphPreview, "offsets", recording)
    af = load_airframe()
    sc = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=11.0,
                             formation_schedule=(FormationChange(8.0, "Y"), FormationChange(10.0, "T")))
    tuning = with_bus_delay(_hover_tuning("default", 0.25), latency_ms)
    assert tuning.controller.parts.delay_ms == latency_ms
    log = run_closed_loop(sc, af, tuning, controller_latency_ms=latency_ms or None)
    arms = np.stack([log.column(f"arm_{i}_rad") for i in range(1, 5)], axis=1)
    f = np.stack([log.column(f"motor_{i}_n") for i in range(1, 5)], axis=1)
    geo = GeometryConstants.from_airframe(af)
    m = mp.allocation_batch(arms, geo)
    m_mid_inv = np.linalg.inv(mp.allocation_batch(0.5 * (arms[1:] + arms[:-1]), geo))
    g = np.einsum("nij,nj->ni", m[:-1], f[:-1])
    plant = af.motor_time_constant_s * np.einsum("nij,njk,nk->ni", (m[1:] - m[:-1])[:, 1:4, :] / TS, m_mid_inv, g)
    assert np.abs(plant[:, 1]).max() > 0.15          # the change is there (0.17 N·m)
    ticks = np.array(sorted(used))
    v = np.array([used[k] for k in ticks])

    def rms(shift: int) -> float:
        idx = ticks + shift
        ok = idx < len(plant)
        big = np.abs(plant[idx[ok], 1]) > 0.01
        return float(np.sqrt(np.mean((v[ok][big, 1] - plant[idx[ok][big], 1]) ** 2)))

    assert rms(delay_ticks) < 2e-3, rms(delay_ticks)
    assert rms(delay_ticks - 1) > 5e-3 and rms(delay_ticks + 1) > 5e-3, (rms(delay_ticks - 1), rms(delay_ticks + 1))
