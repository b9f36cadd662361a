"""Parameter registry: declarations, every rejection, QP rebuilds between ticks in flight."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_model.parameters import ParamSpec, ParameterRegistry, build_registry

from test_commander import Loop

DOC = Path(__file__).resolve().parents[1] / "docs" / "ground-station.md"


class _FakeLink:
    datalink_loss_timeout_s = 10.0

    def __init__(self) -> None:
        self.rates = {"attitude": 20.0, "vfr_hud": 4.0}

    def stream_names(self):
        return tuple(self.rates)

    def get_stream_rate_hz(self, name):
        return self.rates[name]

    def set_stream_rate_hz(self, name, hz):
        self.rates[name] = hz


def _registry():
    lp = Loop()
    link = _FakeLink()
    return lp, link, build_registry(lp.ctrl, lp.com, link)


def test_declarations_px4_style():
    _, _, reg = _registry()
    assert len(reg) >= 40
    for s in reg.specs:
        assert len(s.name) <= 16 and s.name == s.name.upper()
        assert s.min <= s.default <= s.max
        assert s.get() == pytest.approx(s.default)
        assert s.description and s.type in ("REAL32", "INT32")
    # values come from the configuration files
    assert reg.get("MPC_ATT_Q_ROLL") == 40.0 and reg.get("MPC_ATT_R_YAW") == 120.0
    assert reg.get("MPC_POS_Q_Z") == 60.0 and reg.get("FRM_TRANS_T") == 3.0   # formation.yaml
    assert reg.get("COM_OF_LOSS_T") == 1.0 and reg.get("MAV_SR_ATT") == 20.0


@pytest.mark.parametrize("value, why", [(math.nan, "must be finite"), (math.inf, "must be finite"),
                                        (-1.0, "must be >= 0"), (2e5, "must be <= 100000"),
                                        ("12", "expected a number")])
def test_rejections_keep_the_old_value(value, why):
    lp, _, reg = _registry()
    before = lp.ctrl.attitude_mpc
    r = reg.set("MPC_ATT_Q_ROLL", value)
    assert not r.accepted and why in r.reason and r.value == 40.0
    assert lp.ctrl.attitude_mpc is before and reg.sets_rejected == 1


def test_unknown_name_integer_type_and_failing_apply():
    lp, _, reg = _registry()
    with pytest.raises(KeyError):
        reg.set("NO_SUCH_PARAM", 1.0)
    store = {"v": 3.0}

    def boom(v):
        raise ValueError("the solver would not build")
    r2 = ParameterRegistry([
        ParamSpec("TEST_INT", "INT32", 3, 0, 10, "", "an integer", "x", lambda: store["v"],
                  lambda v: store.update(v=v)),
        ParamSpec("TEST_BOOM", "REAL32", 1, 0, 10, "", "apply fails", "x", lambda: 1.0, boom)])
    assert not r2.set("TEST_INT", 2.5).accepted and store["v"] == 3.0
    assert r2.set("TEST_INT", 7).accepted and store["v"] == 7
    r = r2.set("TEST_BOOM", 2.0)
    assert not r.accepted and "would not build" in r.reason and r.value == 1.0
    with pytest.raises(ValueError):
        ParamSpec("THIS_NAME_IS_TOO_LONG", "REAL32", 0, 0, 1, "", "", "x", lambda: 0.0, lambda v: None)
    # the tuning dataclass re-validates: a torque limit below the rate limit is still legal,
    # an attitude input weight of 0 is outside the declared range
    assert not reg.set("MPC_ATT_R_ROLL", 0.0).accepted


def _hover(lp):
    lp.run(1.2)
    lp.com.arm(True)
    lp.com.takeoff(2.0)
    lp.run(10.0, until=lambda e: "take-off complete" in e.text)
    lp.run(3.0)


def _torques(lp, seconds):
    out, pos = [], []
    for _ in range(int(seconds * 100)):
        lp.run(0.01)
        out.append(lp.ctrl.last.torque_cmd_nm.copy())
        pos.append(lp.pos.copy())
    return np.array(out), np.array(pos)


def test_rebuild_between_ticks_keeps_flying():
    lp, _, reg = _registry()
    _hover(lp)
    tau_before, _ = _torques(lp, 0.5)
    att_before, pos_before = lp.ctrl.attitude_mpc, lp.ctrl.position_mpc
    t0 = time.perf_counter()
    assert reg.set("MPC_ATT_R_ROLL", 60.0).accepted
    t_att = time.perf_counter() - t0
    t0 = time.perf_counter()
    assert reg.set("MPC_POS_Q_Z", 80.0).accepted
    t_pos = time.perf_counter() - t0
    assert lp.ctrl.attitude_mpc is not att_before and lp.ctrl.position_mpc is not pos_before
    assert lp.ctrl.tuning.attitude.input_weights == (60.0, 80.0, 120.0)
    assert lp.ctrl.tuning.position.state_weights[2] == 80.0
    assert lp.ctrl.attitude_mpc.formation == "X"
    tau_after, pos_after = _torques(lp, 3.0)
    # continuity: the first torque after the rebuild moves by less than the rate limit (0.03 N m)
    assert np.max(np.abs(tau_after[0] - tau_before[-1])) <= 0.03 + 1e-9
    # and the hover is undisturbed: within 2 cm of the 2 m hover point for the next 3 s
    assert np.max(np.abs(pos_after - np.array([0.0, 0.0, -2.0]))) < 0.02
    assert np.max(np.abs(tau_after)) < 0.02
    assert lp.ctrl.attitude_mpc.failures == 0
    # the rebuild's cost is `foldquad bench rebuild`'s to measure (a timed unit test is noise on this
    # shared machine: 0.23 s at load 9-13 against a 0.2 s bound); here only that it is not seconds
    print(f"rebuild: attitude {t_att * 1e3:.1f} ms, position {t_pos * 1e3:.1f} ms")
    assert t_att < 2.0 and t_pos < 2.0


def test_a_rebuild_is_built_in_pieces_and_equals_a_whole_build():
    from firmware_model.control.attitude_mpc import build_condensed_attitude_qp
    from firmware_model.control.position_mpc import build_condensed_qp
    lp, _, reg = _registry()
    att0, pos0 = lp.ctrl.attitude_mpc, lp.ctrl.position_mpc
    ps = reg.prepare_set("MPC_ATT_R_ROLL", 60.0)
    pieces = 0
    while not ps.build_step():
        pieces += 1
        assert lp.ctrl.attitude_mpc is att0           # building changes nothing live
    # one piece per formation's condensed QP; the call after the last sets the solvers up
    names = [f.name for f in lp.ctrl.airframe.formations]
    assert pieces == ps.pieces == len(names) and ps.built
    assert ps.commit().accepted and lp.ctrl.attitude_mpc is not att0
    new_tuning = lp.ctrl.tuning.attitude
    for f in lp.ctrl.airframe.formations:
        # bit for bit the QP a whole build gives (same arithmetic, only spread over calls)
        whole = build_condensed_attitude_qp(new_tuning, f.inertia_table_kgm2)
        got = lp.ctrl.attitude_mpc._models[f.name].qp
        assert np.array_equal(got.hessian, whole.hessian) and np.array_equal(got.gradient_map, whole.gradient_map)
    ps = reg.prepare_set("MPC_POS_Q_Z", 80.0)
    assert not ps.build_step() and ps.build_step()    # the position QP, then the set-up
    assert ps.commit().accepted and lp.ctrl.position_mpc is not pos0
    assert np.array_equal(lp.ctrl.position_mpc.qp.hessian, build_condensed_qp(lp.ctrl.tuning.position).hessian)


def test_a_build_that_fails_halfway_is_rejected_with_nothing_changed(monkeypatch):
    import firmware_model.parameters as params
    lp, _, reg = _registry()
    att0, tuning0 = lp.ctrl.attitude_mpc, lp.ctrl.tuning
    calls = []
    real = params.build_condensed_attitude_qp

    def fail_second(tuning, inertia):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("condensation failed (test)")
        return real(tuning, inertia)
    monkeypatch.setattr(params, "build_condensed_attitude_qp", fail_second)
    ps = reg.prepare_set("MPC_ATT_R_ROLL", 60.0)
    assert not ps.build_step() and ps.build_step()     # the second piece fails and ends the build
    res = ps.commit()
    assert not res.accepted and "MPC_ATT_R_ROLL" in res.reason and "condensation failed" in res.reason
    assert lp.ctrl.attitude_mpc is att0 and lp.ctrl.tuning is tuning0 and res.value == 80.0
    assert reg.get("MPC_ATT_R_ROLL") == 80.0


def test_formation_commander_and_link_parameters_apply():
    lp, link, reg = _registry()
    assert reg.set("FRM_TRANS_T", 1.0).accepted and lp.ctrl.tuning.formation.transition_time_s == 1.0
    assert reg.set("MIS_TAKEOFF_ALT", 3.0).accepted and lp.com.config.takeoff_altitude_m == 3.0
    assert reg.set("MPC_LAND_SPEED", 0.3).accepted and lp.com.executor.config.land_speed_m_s == 0.3
    assert reg.set("MAV_SR_ATT", 5.0).accepted and link.rates["attitude"] == 5.0
    assert reg.set("COM_DL_LOSS_T", 3.0).accepted and link.datalink_loss_timeout_s == 3.0
    assert reg.set("MPC_XY_CRUISE", 0.5).accepted and lp.ctrl.reference.cruise_speed_m_s == 0.5


def test_doc_lists_every_parameter():
    _, _, reg = _registry()
    from firmware_model.parameters import STREAM_PARAM_NAMES, default_parameter_table
    text = DOC.read_text()
    names = set(reg.names()) | set(STREAM_PARAM_NAMES.values())
    missing = sorted(n for n in names if f"`{n}`" not in text)
    assert not missing, missing
    # the table is the generated one, row for row (python -m firmware_model.parameters)
    assert default_parameter_table() in text


# --------------------------------------------------------------------------------------
# The MPCs' public hand-over (carry_state_from), used by the rebuilds
# --------------------------------------------------------------------------------------
def _att_mpc(**changes):
    import dataclasses
    from firmware_model.control.attitude_mpc import PAPER_FORMATION_INERTIAS_KGM2, AttitudeMpc, load_attitude_mpc_tuning
    t = dataclasses.replace(load_attitude_mpc_tuning(), **changes)
    return AttitudeMpc(t, PAPER_FORMATION_INERTIAS_KGM2, inertia_fn=_blend_inertia)


def _blend_inertia(arm_angles_rad):
    """Stand-in airframe: X at 45 deg, H at 0 deg, linear between (as test_attitude_mpc)."""
    from firmware_model.control.attitude_mpc import PAPER_FORMATION_INERTIAS_KGM2
    s = float(np.mean(arm_angles_rad)) / (math.pi / 4)
    x, h = (np.asarray(PAPER_FORMATION_INERTIAS_KGM2[k]) for k in ("X", "H"))
    return h + s * (x - h)


Z3 = np.zeros(3)
ROLL_STEP = np.array([0.3, 0.0, 0.0])   # rad: saturates the roll torque within a few ticks


def test_attitude_hand_over_carries_estimate_input_plan_formation_counters():
    # GIVEN an MPC in formation T that has been pushing a roll step for 10 ticks
    old = _att_mpc()
    old.select_formation("T")
    for _ in range(10):
        last = old.step(Z3, Z3, ROLL_STEP)
    assert abs(last.torque_nm[0]) > 0.05               # far from the zero a fresh MPC starts at
    # WHEN a new MPC with other input weights (starting in X) takes over
    new = _att_mpc(input_weights=(60.0, 80.0, 120.0))
    new.carry_state_from(old)
    # THEN it continues where the old one stopped (bit-identical copies)
    assert new.formation == "T"
    np.testing.assert_array_equal(new.torque_estimate_nm, old.torque_estimate_nm)
    np.testing.assert_array_equal(new.last_plan(), old.last_plan())
    keys = ("solves", "failures", "fallbacks", "model_rebuilds", "formation_switches", "lpv_rejects")
    assert {k: new.stats[k] for k in keys} == {k: old.stats[k] for k in keys}
    # and its first move is within the rate limit of the old last input (a fresh MPC would
    # be limited to 0.03 N m from zero: a jump of > 0.02 N m here)
    out = new.step(Z3, Z3, ROLL_STEP)
    assert out.status == "optimal"
    assert np.max(np.abs(out.torque_nm - last.torque_nm)) <= 0.03 + 1e-12   # exact clip, round-off only
    # the old MPC is untouched
    assert old.formation == "T" and old.stats["solves"] == 10


def test_attitude_hand_over_into_a_lower_torque_limit_stays_feasible():
    # GIVEN the roll torque saturated at 0.1 N m
    old = _att_mpc()
    for _ in range(20):
        last = old.step(Z3, Z3, ROLL_STEP)
    assert last.torque_nm[0] == pytest.approx(0.1, abs=1e-9)
    # WHEN the limit drops to 0.05 N m (MPC_ATT_TAU_MAX): the old input is outside the new
    # box by more than one rate step (0.1 - 0.03 > 0.05), so copying it raw would make the
    # first QP infeasible
    new = _att_mpc(torque_limit_nm=(0.05, 0.05, 0.05))
    new.carry_state_from(old)
    out = new.step(Z3, Z3, ROLL_STEP)
    # THEN the new limit applies at once and the QP solves
    assert out.status == "optimal" and new.failures == 0
    assert np.max(np.abs(out.torque_nm)) <= 0.05 + 1e-12
    assert np.max(np.abs(new.last_plan())) <= 0.05 + 1e-12


def test_attitude_hand_over_in_lpv_mode_keeps_the_scheduled_model():
    # GIVEN an LPV MPC scheduled on arms at 30 deg (between X and H: a built "lpv" model)
    arms = np.full(4, math.radians(30.0))
    old = _att_mpc(model_mode="lpv")
    for _ in range(5):
        old.step(Z3, Z3, ROLL_STEP, arms)
    assert old.formation == "lpv" and old.stats["model_rebuilds"] == 1
    # WHEN a new LPV MPC with other weights takes over
    new = _att_mpc(model_mode="lpv", input_weights=(60.0, 80.0, 120.0))
    new.carry_state_from(old)
    # THEN it predicts with the same inertia at once, on its own (new) weights
    assert new.formation == "lpv"
    np.testing.assert_array_equal(new.active_qp.inertia_kgm2, old.active_qp.inertia_kgm2)
    assert not np.array_equal(new.active_qp.hessian, old.active_qp.hessian)
    assert new.stats["model_rebuilds"] == 1
    new.step(Z3, Z3, ROLL_STEP, arms)                  # the same arms: no further rebuild
    assert new.formation == "lpv" and new.stats["model_rebuilds"] == 1
    # a switching MPC cannot take over a scheduled model
    with pytest.raises(ValueError, match="LPV"):
        _att_mpc().carry_state_from(old)


def test_position_hand_over_carries_input_plan_prediction_counters():
    import dataclasses
    from firmware_model.control.position_mpc import PositionMpc, load_position_mpc_tuning
    tuning = load_position_mpc_tuning()
    hz = tuning.horizon_steps
    refs = np.tile([1.0, 0.5, -2.0], (hz + 1, 1)), np.zeros((hz + 1, 3))
    state = np.array([0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    # GIVEN a position MPC that has solved towards a point 1 m away
    old = PositionMpc(tuning, 1.0, 24.0)
    for _ in range(3):
        old.step(state, *refs, yaw_rad=0.3)
    # WHEN one with another Q and a lower tilt limit (5 deg) takes over
    low = math.radians(5.0)
    new = PositionMpc(dataclasses.replace(tuning, state_weights=(40.0, 40.0, 80.0, 80.0, 80.0, 80.0, 0.1, 0.1),
                                          roll_pitch_command_limit_rad=low), 1.0, 24.0)
    new.carry_state_from(old)
    # THEN the plan (clipped into the new tilt limit), the last solve's state and the
    # counters carry over
    np.testing.assert_array_equal(new.last_plan(), np.clip(old.last_plan(), new.input_lower, new.input_upper))
    assert np.max(np.abs(old.last_plan()[:, :2])) > low          # the clip did something
    assert new.last_prediction() is not None
    assert new.stats["solves"] == old.stats["solves"] == 3
    out = new.step(state, *refs, yaw_rad=0.3)
    assert out.status == "optimal" and abs(out.roll_rad) <= low + 1e-12 and abs(out.pitch_rad) <= low + 1e-12


def test_registry_rebuild_in_lpv_mode_keeps_the_scheduled_model():
    # GIVEN the controller in LPV mode with the arms commanded to 30 deg (DO_SET_ACTUATOR)
    lp = Loop(mode="lpv")
    reg = build_registry(lp.ctrl, lp.com, _FakeLink())
    n30 = -1.0 + 2.0 * 30.0 / 90.0
    assert lp.com.set_actuators([n30] * 4).result == 5   # MAV_RESULT_IN_PROGRESS: the arms move
    lp.run(5.0)   # the arms ramp there (3 s smoothstep) and stop: checked below
    old = lp.ctrl.attitude_mpc
    assert old.formation == "lpv"
    assert np.allclose(np.degrees(lp.sim.actuator_status().arm_angles_rad), 30.0, atol=0.5)
    # WHEN an attitude weight is set (the QPs are rebuilt between ticks)
    assert reg.set("MPC_ATT_R_YAW", 100.0).accepted
    new = lp.ctrl.attitude_mpc
    # THEN the new MPC runs the scheduled model of the same arms, on the new weights
    assert new is not old and new.formation == "lpv"
    np.testing.assert_array_equal(new.active_qp.inertia_kgm2, old.active_qp.inertia_kgm2)
    assert new.tuning.input_weights[2] == 100.0
    np.testing.assert_array_equal(new.torque_estimate_nm, old.torque_estimate_nm)
    lp.run(0.5)
    assert new.failures == 0 and new.stats["model_rebuilds"] == old.stats["model_rebuilds"]
