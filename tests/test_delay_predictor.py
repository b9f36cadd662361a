"""Delay compensation (issue 16 item 3): the predictor against exact delayed simulations.

Numbers: the prediction over the delay equals a delayed simulation of the MPCs' own linear models
to 1e-9 (same arithmetic, so only round-off is left); over 50 ms of the nonlinear plant it is
within the stated tolerances; zero delay is the identity; the MAVLink parameters refuse bad
values and echo the value in force.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.attitude import quaternion_to_euler
from foldquad_core.messages import ActuatorCommand
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from firmware_model.control import delay_predictor as dp
from firmware_model.control.attitude_mpc import PAPER_FORMATION_INERTIAS_KGM2, discretise_attitude_model, \
    load_attitude_mpc_tuning
from firmware_model.control.flight_controller import euler_rates
from firmware_model.control.mpc_cascade import CascadeParts
from firmware_model.control.position_mpc import continuous_position_model, load_position_mpc_tuning

TS = 0.01


def _att_model():
    tun = load_attitude_mpc_tuning()
    return discretise_attitude_model(PAPER_FORMATION_INERTIAS_KGM2["X"], tun.torque_time_constant_s, TS)


def test_delay_ticks_rounds_and_refuses_bad_values():
    assert dp.delay_ticks(0.0, 100) == 0 and dp.delay_ticks(20.0, 100) == 2 and dp.delay_ticks(50.0, 100) == 5
    assert dp.delay_ticks(14.9, 100) == 1 and dp.delay_ticks(20.0, 50) == 1
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="delay_ms"):
            dp.delay_ticks(bad, 100)


@pytest.mark.parametrize("sensor_ticks, actuator_ticks", [(0, 5), (5, 0), (2, 3)])
def test_attitude_prediction_equals_an_exact_delayed_simulation(sensor_ticks, actuator_ticks):
    """The plant is the attitude MPC's own discrete model; commands act actuator_ticks after they
    are sent and the measurement is sensor_ticks old. Predicting the measured state over
    D = sensor + actuator ticks with the torques sent since gives the state the next command
    acts on, to round-off (1e-9)."""
    a, b = _att_model()
    rng = np.random.default_rng(4)
    d_total = sensor_ticks + actuator_ticks
    n = 60
    sent = rng.uniform(-0.05, 0.05, (n, 3))
    x = np.zeros((n + actuator_ticks + 1, 9))
    x[0] = np.concatenate([rng.normal(0, 0.1, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.02, 3)])
    for p in range(n + actuator_ticks):
        u = sent[p - actuator_ticks] if 0 <= p - actuator_ticks < n else np.zeros(3)
        x[p + 1] = a @ x[p] + b @ u
    worst = 0.0
    for k in range(d_total + 1, n):
        meas = x[k - sensor_ticks]            # what tick k measures
        eta, rate = dp.predict_attitude(a, b, meas[0:3], meas[3:6], meas[6:9], sent[k - d_total:k])
        truth = x[k + actuator_ticks]         # the state when the command of tick k starts acting
        worst = max(worst, float(np.max(np.abs(np.concatenate([eta, rate]) - truth[0:6]))))
    assert worst < 1e-9


def test_position_prediction_equals_an_exact_delayed_simulation_with_yaw_and_disturbance():
    """The position MPC's model (drag, tilt lag, gravity) with a held external acceleration,
    flown in NED at 30 deg yaw from its continuous model by one expm per tick: the predicted state
    over 5 ticks equals it to 1e-9."""
    tun = load_position_mpc_tuning()
    ac, bc, cc = continuous_position_model(tun)
    a, b, c, g = dp.position_model_at(ac, bc, cc, TS)
    yaw, d_ned = math.radians(30.0), np.array([0.4, -0.3, 0.2])
    rng = np.random.default_rng(7)
    cy, sy = math.cos(yaw), math.sin(yaw)
    dh = np.array([cy * d_ned[0] + sy * d_ned[1], -sy * d_ned[0] + cy * d_ned[1], d_ned[2]])
    cd = cc.copy()
    cd[3:6] += dh                                 # the disturbance in the heading-frame model
    ea, eb, ec = dp.discretise_affine(ac, bc, cd, TS)
    rot = np.eye(8)
    rot[0:2, 0:2] = rot[3:5, 3:5] = [[cy, -sy], [sy, cy]]   # heading -> NED
    cmds = np.column_stack([rng.uniform(-0.1, 0.1, 5), rng.uniform(-0.1, 0.1, 5), rng.uniform(8.0, 11.0, 5)])
    x0_ned = np.array([1.0, -2.0, -3.0, 0.5, -0.4, 0.1, 0.05, -0.03])
    xh = rot.T @ x0_ned
    for u in cmds:
        xh = ea @ xh + eb @ u + ec
    pred = dp.predict_position(a, b, c, x0_ned, yaw, cmds, dp.disturbance_term(g, d_ned, yaw))
    assert np.max(np.abs(pred - rot @ xh)) < 1e-9


def test_zero_delay_is_the_identity():
    a, b = _att_model()
    eta, rate = dp.predict_attitude(a, b, np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, 3.0]),
                                    np.full(3, 0.05), np.zeros((0, 3)), np.full(3, 0.01))
    assert eta.tolist() == [0.1, -0.2, 0.3] and rate.tolist() == [1.0, 2.0, 3.0]
    tun = load_position_mpc_tuning()
    pa, pb, pc, _ = dp.position_model_at(*continuous_position_model(tun), TS)
    s = np.array([1.0, 2.0, -3.0, 0.1, 0.2, 0.3, 0.01, 0.02])
    assert np.array_equal(dp.predict_position(pa, pb, pc, s, 0.0, np.zeros((0, 3))), s)
    h = dp.CommandHistory(0, 3)
    h.push(np.ones(3))
    assert h.rows().shape == (0, 3)


def test_command_history_is_a_ring_of_the_last_rows_oldest_first():
    h = dp.CommandHistory(3, 2, np.array([9.0, 9.0]))
    assert h.rows().tolist() == [[9, 9]] * 3
    for i in range(5):
        h.push(np.array([i, -i]))
    assert h.rows().tolist() == [[2, -2], [3, -3], [4, -4]]
    h.clear()
    assert not h.rows().any()


def test_command_history_rows_made_ahead_are_the_rows_of_the_buffer_as_it_is():
    # GIVEN a history whose next rows() are made ahead (foldquad-fc: after its reply)
    h = dp.CommandHistory(3, 2, np.array([9.0, 9.0]))
    for i in range(4):
        h.push(np.array([i, -i]))
    h.prepare()
    ready = h._prepared
    # THEN rows() hands that array out, once, equal to the ring read now
    out = h.rows()
    assert out is ready and out.tolist() == [[1, -1], [2, -2], [3, -3]]
    assert h.rows() is not ready and h.rows().tolist() == out.tolist()
    # a push or a clear after prepare() drops it: rows() reads the buffer as it is then
    h.prepare()
    h.push(np.array([7, -7]))
    assert h.rows().tolist() == [[2, -2], [3, -3], [7, -7]]
    h.prepare()
    h.clear(np.array([5.0, 5.0]))
    assert h.rows().tolist() == [[5, 5]] * 3
    # a caller writing into its rows cannot change the history's next answer
    h.prepare()
    h.rows()[:] = -1.0
    assert h.rows().tolist() == [[5, 5]] * 3
    dp.CommandHistory(0, 2).prepare()   # no depth: nothing to make


def test_attitude_prediction_matches_the_plant_over_50_ms():
    """The SITL's plant (rigid body with gyroscopic terms, Euler kinematics, the motors' lag
    through the mixer) hovering in X, driven by torques of up to 0.03 N m changed every tick: the
    attitude model's 50 ms prediction (D = 5) from the true state, with the torque state the
    model's own lag estimate, against the truth 5 ticks later. Tolerance 3e-4 rad and 1e-2 rad/s:
    the model leaves out the gyroscopic and kinematic couplings and its torque lag is the MPC's
    tau_alpha, not the motors' (this test fails with no prediction: the rates change by ~0.1 rad/s
    over 50 ms at these torques)."""
    af = load_airframe()
    tun = load_attitude_mpc_tuning()
    a, b = _att_model()
    sim = Simulator(af, SimulatorConfig(initial_position_ned_m=(0.0, 0.0, -5.0)), np.random.default_rng(0), "X")
    hover = af.mass_kg * 9.80665
    lag = math.exp(-TS / tun.torque_time_constant_s)
    rng = np.random.default_rng(3)
    arms = np.array(sim.actuator_status().arm_angles_rad, dtype=float)
    n, d = 40, 5
    states, sent, tau = [], [], np.zeros(3)
    # spin the motors up to hover first (zero torque), so the thrust lag does not enter
    for _ in range(30):
        sim.apply(ActuatorCommand(sim.time_us, np.zeros(3), hover, arms, True))
        sim.advance(sim.config.steps_per_tick)
    for k in range(n + d):
        tr = sim.truth()
        eul = quaternion_to_euler(*tr.quaternion_wxyz)
        states.append((np.array(eul), euler_rates(eul, np.asarray(tr.angular_velocity_frd_rad_s)), tau.copy()))
        u = rng.uniform(-0.03, 0.03, 3)
        sent.append(u)
        sim.apply(ActuatorCommand(sim.time_us, u, hover, arms, True))
        sim.advance(sim.config.steps_per_tick)
        tau = lag * tau + (1.0 - lag) * u
    ang_err = rate_err = rate_change = ang_change = 0.0
    for k in range(n):
        e0, r0, t0 = states[k]
        eta, rate = dp.predict_attitude(a, b, e0, r0, t0, np.array(sent[k:k + d]))
        e1, r1, _ = states[k + d]
        ang_err = max(ang_err, float(np.max(np.abs(eta - e1))))
        rate_err = max(rate_err, float(np.max(np.abs(rate - r1))))
        rate_change = max(rate_change, float(np.max(np.abs(r1 - r0))))
        ang_change = max(ang_change, float(np.max(np.abs(e1 - e0))))
    # measured: 2.0e-4 rad, 6.7e-3 rad/s (changes without prediction 1.6e-1 rad/s)
    assert ang_err < 3e-4 and rate_err < 1e-2
    assert rate_change > 10 * rate_err and ang_change > 3 * ang_err   # the prediction closes the gap


def test_delay_parts_are_declared_and_bad_values_refused():
    with pytest.raises(Exception, match="delay_ms"):
        CascadeParts(delay_ms=-5.0)
    with pytest.raises(Exception, match="delay_compensation"):
        CascadeParts(delay_compensation=2)


@pytest.mark.parametrize("name, value, why", [("MPC_DELAY_MS", -1.0, ">= 0"), ("MPC_DELAY_MS", 500.0, "<= 200"),
                                              ("MPC_DELAY_MS", math.nan, "finite"), ("MPC_DELAY_EN", 2, "<= 1")])
def test_mavlink_refuses_bad_delay_values_and_echoes_the_value_in_force(name, value, why):
    from test_commander import Loop
    from firmware_model.parameters import build_registry
    lp = Loop()
    reg = build_registry(lp.ctrl, lp.com, None)
    assert reg.set("MPC_DELAY_MS", 20.0).accepted
    assert lp.ctrl.tuning.controller.parts.delay_ms == 20.0
    in_force = reg.get(name)
    r = reg.set(name, value)
    assert not r.accepted and why in r.reason and r.value == in_force
    assert lp.ctrl.tuning.controller.parts.delay_ms == 20.0


def test_default_law_takes_the_delay_from_its_parts_and_a_parameter_set():
    from firmware_model.control.controllers import controller_entry
    from firmware_model.control.flight_controller import ControllerTuning
    t = ControllerTuning.load(controller="default")
    law = controller_entry("default").make(load_airframe(), t, 100, "X")
    assert t.controller.parts.delay_compensation == 1 and law.delay_ticks == 0   # lockstep: no delay
    law.set_parts(dataclasses.replace(t.controller.parts, delay_ms=50.0))
    assert law.delay_ticks == 5
    law.set_parts(dataclasses.replace(t.controller.parts, delay_ms=50.0, delay_compensation=0))
    assert law.delay_ticks == 0


def test_the_boards_bus_latency_is_added_to_the_compensated_delay():
    """foldquad-fc: --bus-latency-ms (foldquad run passes the SITL's; default the --target's mean
    sensor + actuator latency) adds to MPC_DELAY_MS; a sum beyond its range is refused by name."""
    from firmware_model.control.flight_controller import ControllerTuning
    from firmware_model.control.flight_controller import with_bus_delay
    from firmware_model.fc_process import build_parser
    t = ControllerTuning.load(controller="default")
    assert with_bus_delay(t, 0.0) is t
    assert with_bus_delay(t, 40.0).controller.parts.delay_ms == t.controller.parts.delay_ms + 40.0
    with pytest.raises(Exception, match="delay_ms"):
        with_bus_delay(t, 250.0)
    assert build_parser().parse_args(["--bus-latency-ms", "20"]).bus_latency_ms == 20.0
    for bad in ("-1", "nan", "x", "300"):
        with pytest.raises(SystemExit) as exc:
            build_parser().parse_args(["--bus-latency-ms", bad])
        assert exc.value.code == 2
