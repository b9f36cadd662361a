"""``controller: pid`` flying: selected like every controller, hovering within stated bounds,
its PX4-named gains over the parameter protocol (bad ones refused, the value in force echoed)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from foldquad_core.mavlink2 import mavutil

from foldquad_core.airframe import load_airframe
from foldquad_core.scenario import FormationChange, load_scenario
from foldquad.sim.closed_loop import run_closed_loop, summarize
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.control.pid.law import MODEL_LABEL, PidLaw, body_rates
from firmware_model.control.pid.tuning import PidTuning
from firmware_model.parameters import build_registry

from test_gcs_link import Harness

mav = mavutil.mavlink


def _hover(duration_s: float, schedule=(), tuning: ControllerTuning | None = None):
    af = load_airframe()
    scen = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=duration_s,
                               formation_schedule=list(schedule))
    tuning = tuning or ControllerTuning.load(controller="pid")
    t0 = time.perf_counter()
    log = run_closed_loop(scen, af, tuning, seed=scen.seed)
    return log, summarize(log, scen, mode="in-process", model_mode=tuning.attitude.model_mode,
                          wall_time_s=time.perf_counter() - t0, seed=scen.seed, controller=tuning.controller.name)


def test_pid_hovers_within_the_papers_bounds():
    # take-off to 2 m, then 6 s of hover in X on the scenario's noisy estimate (seed 1).
    # Measured: max |error| 2.0 / 1.5 / 0.9 mm, |tau| 10 mN·m, |dtau| 13 mN·m per tick; the
    # bounds asserted are the paper's (4 / 4 / 2 cm, 0.1 N·m) and the MPC's 0.03 N·m per tick.
    log, s = _hover(14.0)
    assert s["controller"] == "pid" and set(log.formation) == {MODEL_LABEL}
    e = s["position_error_max_m"]
    assert e["x"] < 0.04 and e["y"] < 0.04 and e["z"] < 0.02, e
    assert max(s["torque_cmd_max_abs_nm"]) < 0.1 and max(s["torque_cmd_rate_max_abs_nm"]) < 0.03
    assert s["constraint_violations"] == 0 and not s["errors"]
    z = log.data["z_m"][log.data["t_s"] >= 8.0]
    assert np.abs(z + 2.0).max() < 0.02                        # at 2 m altitude, not only on the reference


@pytest.mark.slow
def test_tuned_gains_hold_h_where_px4_stock_gains_oscillate():
    # H halves the pitch inertia (4.38 -> 1.81 g·m²): PX4's stock rate gains, fine in X, then
    # oscillate (measured |tau_y| 1.4 N·m, 0.9 m altitude loss); the tuned file keeps it.
    change = [FormationChange(10.0, "H")]
    _, tuned = _hover(18.0, change)
    stock_tuning = dataclasses.replace(ControllerTuning.load(controller="pid"), pid=PidTuning())
    _, stock = _hover(18.0, change, stock_tuning)
    assert max(tuned["torque_cmd_max_abs_nm"]) < 0.1 and tuned["position_error_max_m"]["z"] < 0.02
    assert stock["torque_cmd_max_abs_nm"][1] > 0.3 and stock["position_error_max_m"]["z"] > 0.1


def test_selected_by_name_and_only_while_disarmed():
    af = load_airframe()
    ctrl = FlightController(af, ControllerTuning.load(), 100, "X")
    ctrl.select_controller("pid")
    assert ctrl.controller == "pid" and isinstance(ctrl.law, PidLaw) and ctrl.model == MODEL_LABEL
    ctrl.law.formation_commanded("H")                           # formation-unaware: nothing changes
    assert ctrl.model == MODEL_LABEL
    ctrl.armed = True
    with pytest.raises(ValueError, match="DENIED while armed"):
        ctrl.select_controller("paper")
    assert ctrl.controller == "pid"


def test_body_rates_invert_the_euler_rates():
    from firmware_model.control.flight_controller import euler_rates
    eul, w = (0.3, -0.2, 1.0), np.array([0.4, -0.1, 0.25])
    assert body_rates(np.array(eul), euler_rates(eul, w)) == pytest.approx(w, abs=1e-12)


def test_gains_over_the_registry_retune_without_a_step():
    af = load_airframe()
    ctrl = FlightController(af, ControllerTuning.load(controller="pid"), 100, "X")
    reg = build_registry(ctrl)
    assert reg.get("MC_ROLLRATE_K") == pytest.approx(0.25) and reg.get("MPC_XY_P") == pytest.approx(0.95)
    assert reg.get("MPC_TILTMAX_AIR") == pytest.approx(45.0)      # degrees, as PX4
    ctrl.law.cascade.rate.integral = np.array([0.01, -0.02, 0.0])
    r = reg.set("MC_ROLLRATE_P", 0.1)
    assert r.accepted and r.value == pytest.approx(0.1)
    assert ctrl.law.cascade.rate.p[0] == pytest.approx(0.1 * 0.25)   # K applied
    assert ctrl.law.cascade.rate.integral == pytest.approx([0.01, -0.02, 0.0])   # carried over
    bad = reg.set("MC_ROLLRATE_P", 0.9)                          # PX4's max is 0.5
    assert not bad.accepted and "<= 0.5" in bad.reason and bad.value == pytest.approx(0.1)
    bad = reg.set("MPC_THR_MIN", 0.6)                            # PX4's max 0.5
    assert not bad.accepted and bad.value == pytest.approx(0.12)


def test_bad_gains_refused_over_mavlink_with_the_value_in_force_echoed():
    h = Harness()
    try:
        h.ctrl.select_controller("pid")
        h.client.mav.param_request_list_send(1, 1)            # the link learns the ground station
        h.run_until(lambda m: False, timeout_s=0.3)
        for name, bad, in_force in ((b"MC_ROLLRATE_P", 0.9, 0.15), (b"MPC_TILTMAX_AIR", 95.0, 45.0),
                                    (b"MC_RR_INT_LIM", -0.1, 0.3), (b"MPC_XY_VEL_P_ACC", float("nan"), 1.8)):
            h.client.mav.param_set_send(1, 1, name, bad, mav.MAV_PARAM_TYPE_REAL32)
            echo = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name.decode(), 2.0)
            assert echo is not None and echo.param_value == pytest.approx(in_force), name
        h.client.mav.param_set_send(1, 1, b"MC_PITCHRATE_K", 0.5, mav.MAV_PARAM_TYPE_REAL32)
        echo = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MC_PITCHRATE_K", 2.0)
        assert echo.param_value == pytest.approx(0.5)
        assert h.ctrl.tuning.pid.rate.pitch_rate_k == 0.5 and h.ctrl.law.cascade.rate.p[1] == pytest.approx(0.075)
    finally:
        h.close()


def test_bench_controllers_times_every_registered_law(capsys):
    from firmware_model.control.controllers import CONTROLLER_NAMES
    from foldquad.bench.controllers import run_bench
    rows = run_bench(duration_s=1.0)
    out = capsys.readouterr().out
    assert [r["controller"] for r in rows] == list(CONTROLLER_NAMES) and "load average" in out
    for r in rows:
        # one timing per 100 Hz tick; the ratio is the row's own p50 over paper's
        assert r["ticks"] == 100 and 0.0 < r["p50_us"] <= r["p99_us"]
        assert r["p50_ratio_to_paper"] == pytest.approx(r["p50_us"] / rows[0]["p50_us"])


def test_attitude_step_alone_and_no_reference_yet():
    af = load_airframe()
    ctrl = FlightController(af, ControllerTuning.load(controller="pid"), 100, "X")
    law = ctrl.law
    arms = np.radians([45.0] * 4)
    # level, at rest, asked for 0.1 rad of roll: the first tick is the rate P alone (no integral,
    # no D): K·P·(MC_ROLL_P·2·sin(0.05)) normalised, × 3.19 N·m (the X scaling)
    out = law.attitude_step(np.zeros(3), np.zeros(3), np.array([0.1, 0.0, 0.0]), arms)
    rate_sp = 4.0 * 2.0 * np.sin(0.05)
    assert out.torque_nm[0] == pytest.approx(0.25 * 0.15 * rate_sp * law.cascade.torque_scale_nm[0], rel=1e-9)
    assert out.torque_nm[1:] == pytest.approx([0.0, 0.0], abs=1e-12) and out.thrust_n == 0.0
    # before the first reference window the law holds where the vehicle is: no thrust spike
    from firmware_model.control.control_law import ControlInput
    from foldquad_core.messages import StateEstimate
    est = StateEstimate(0, np.array([1.0, 2.0, -3.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
    law = FlightController(af, ControllerTuning.load(controller="pid"), 100, "X").law   # fresh integrals
    o = law.step(ControlInput(0.0, est, np.zeros(3), np.zeros(3), None, False, arms, arms, None, "X", True))
    assert o.thrust_n == pytest.approx(af.mass_kg * 9.81, rel=1e-9) and np.abs(o.torque_nm).max() < 1e-12


def test_formation_change_through_the_commander_completes_with_the_pid():
    # the commander's formation task waits for the commanded model in switching mode; the PID
    # has no per-formation model, so the arms alone decide (found: make run's mission stopped
    # at its first formation item with "arms not within tolerance")
    from firmware_model.mission.commander import MavResult
    from firmware_model.mission.executor import EventKind
    from test_commander import Loop
    lp = Loop()
    lp.ctrl.select_controller("pid")
    lp.run(1.2)
    lp.com.arm(True)
    lp.com.takeoff(2.0)
    lp.run(12.0, until=lambda e: "take-off complete" in e.text)
    assert lp.com.change_formation(1, 1.0).result is MavResult.IN_PROGRESS      # H
    lp.run(4.0, until=lambda e: e.kind is EventKind.COMMAND_DONE)
    done = [e for e in lp.events if e.kind is EventKind.COMMAND_DONE]
    assert done and done[-1].result == MavResult.ACCEPTED and lp.ctrl.model == MODEL_LABEL
    assert abs(lp.pos[2] + 2.0) < 0.05                          # still at 2 m
