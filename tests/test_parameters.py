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
    assert reg.get("MPC_POS_Q_Z") == 60.0 and reg.get("FRM_TRANS_T") == 2.0
    assert reg.get("COM_OF_LOSS_T") == 1.0 and reg.get("MAV_SR_ATT") == 20.0


@pytest.mark.parametrize("value, why", [(math.nan, "finite"), (math.inf, "finite"), (-1.0, "outside"),
                                        (2e5, "outside"), ("12", "finite")])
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
    # rebuilds are cheap enough to do between two 10 ms ticks on this machine
    print(f"rebuild: attitude {t_att * 1e3:.1f} ms, position {t_pos * 1e3:.1f} ms")
    assert t_att < 0.2 and t_pos < 0.2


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
    from firmware_model.parameters import STREAM_PARAM_NAMES
    text = DOC.read_text()
    names = set(reg.names()) | set(STREAM_PARAM_NAMES.values())
    missing = sorted(n for n in names if f"`{n}`" not in text)
    assert not missing, missing
