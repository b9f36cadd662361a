"""The controller registry and the `controller` setting (issue 16): names, presets, every way in.

* ``paper`` reproduces the golden hover figures of the README (0.019 / 0.005 / 0.003 m);
* ``default`` with every part off is the paper's scheme tick for tick (a preset is data);
* a bad name is one line naming the value and the choices (config, CLI exit 2, campaign);
* ``FQ_CTRL`` changes the controller only while disarmed, DENIED in flight with a
  STATUSTEXT and the value in force echoed.
"""

from __future__ import annotations

import dataclasses
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.config import ConfigError
from foldquad_core.scenario import load_scenario
from foldquad.sim.closed_loop import run_closed_loop, timed_run
from firmware_model.control.controllers import (CONTROLLER_NAMES, CONTROLLERS, ControllerSelection,
                                                UnknownControllerError, controller_entry,
                                                load_controller_selection)
from firmware_model.control.control_law import ControlInput, ControlOutput
from firmware_model.control.flight_controller import ControllerTuning, FlightController
from firmware_model.control.mpc_cascade import CascadeParts
from firmware_model.parameters import CONTROLLER_PARAM, build_registry

ROOT = Path(__file__).resolve().parents[1]


def _tuning(name: str, parts: CascadeParts | None = None) -> ControllerTuning:
    t = ControllerTuning.load(controller=name)
    if parts is not None:
        t = dataclasses.replace(t, controller=ControllerSelection(name, parts))
    return t


@pytest.mark.slow
def test_paper_keeps_the_golden_hover_figures():
    """``foldquad sim --scenario hover --controller paper --estimator truth`` at its default seed (the
    paper's setup: the truth plus the scenario's noise): the README's 0.019 / 0.005 / 0.003 m, to the
    printed 6 decimals of summary.json (the arithmetic of the paper's cascade must not change by a
    bit; 1e-6 m is the rounding of the summary)."""
    af = load_airframe()
    scenario = load_scenario("hover", af.formation_names)
    _, summary = timed_run(scenario, af, _tuning("paper"), estimator="truth")
    assert summary["controller"] == "paper"
    e = summary["position_error_max_m"]
    assert e["x"] == pytest.approx(0.019086, abs=1e-6)
    assert e["y"] == pytest.approx(0.005074, abs=1e-6)
    assert e["z"] == pytest.approx(0.003447, abs=1e-6)
    assert summary["constraint_violations"] == 0


def test_default_with_every_part_off_is_paper_tick_for_tick():
    """A preset is data: the same cascade with its parts off flies the same commands, to the bit
    (8 s of the hover: take-off transient and the first 10 Hz position solves)."""
    af = load_airframe()
    scenario = dataclasses.replace(load_scenario("hover", af.formation_names), duration_s=8.0)
    a = run_closed_loop(scenario, af, _tuning("paper"))
    b = run_closed_loop(scenario, af, _tuning("default", CascadeParts()))
    assert a.controller == "paper" and b.controller == "default"
    for col in ("thrust_cmd_n", "torque_cmd_x_nm", "torque_cmd_y_nm", "torque_cmd_z_nm", "x_m", "z_m"):
        assert np.array_equal(a.column(col), b.column(col)), col


def test_registry_names_and_constructors_stand_behind_one_interface():
    assert CONTROLLER_NAMES[:2] == ("paper", "default")
    af = load_airframe()
    for entry in CONTROLLERS:
        ctrl = FlightController(af, _tuning(entry.name), 100, "X")
        assert ctrl.controller == entry.name
        law = ctrl.law
        for method in ("step", "attitude_step", "formation_commanded", "reset"):
            assert callable(getattr(law, method)), (entry.name, method)
        out = law.attitude_step(np.zeros(3), np.zeros(3), np.array([0.05, 0.0, 0.0]), np.zeros(4))
        assert isinstance(out, ControlOutput)
        # a roll setpoint of +0.05 rad asks for positive roll torque, within the 0.03 N·m rate limit
        assert 0.0 < out.torque_nm[0] <= 0.03 + 1e-12
        assert law.solver_failures == (0, 0)
    assert ControlInput.__dataclass_fields__.keys() >= {"estimate", "reference", "arm_angles_rad",
                                                        "arm_trajectory", "armed"}


def test_bad_names_are_one_line_naming_the_value_and_the_choices(tmp_path):
    with pytest.raises(UnknownControllerError, match=r"controller 'pidd': not one of paper, default"):
        controller_entry("pidd")
    with pytest.raises(UnknownControllerError, match="'bogus'"):
        ControllerTuning.load(controller="bogus")
    f = tmp_path / "controller.yaml"
    f.write_text("controller:\n  name: fast\npresets:\n  default: {}\n")
    with pytest.raises(ConfigError) as exc:
        load_controller_selection(f)
    msg = str(exc.value)
    assert str(f) in msg and "controller.name" in msg and "fast" in msg and "paper, default" in msg
    assert "\n" not in msg
    f.write_text("controller:\n  name: paper\npresets:\n  turbo: {}\n")
    with pytest.raises(ConfigError, match="turbo"):
        load_controller_selection(f)


@pytest.mark.parametrize("argv", [
    [sys.executable, "-m", "foldquad.cli", "sim", "--controller", "bogus"],
    [sys.executable, "-m", "foldquad.cli", "run", "--controller", "bogus"],
    [sys.executable, "-m", "firmware_model.fc_process", "--controller", "bogus"],
])
def test_cli_bad_controller_exits_2_with_one_line(argv):
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=60,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "'bogus'" in lines[0] and "'paper'" in lines[0] and "'default'" in lines[0], lines


def test_campaign_factor_controller(tmp_path):
    from foldquad.campaign.spec import FACTORS, check_value
    f = FACTORS["controller"]
    assert check_value(f, "default", "c.yaml", "factors.controller[0]") == "default"
    with pytest.raises(ConfigError, match=r"factors.controller\[1\].*must be one of paper, default"):
        check_value(f, "bogus", "c.yaml", "factors.controller[1]")


def test_fq_ctrl_changes_only_while_disarmed():
    af = load_airframe()
    ctrl = FlightController(af, _tuning("paper"), 100, "X")
    reg = build_registry(ctrl)
    assert reg.get(CONTROLLER_PARAM) == 0.0
    res = reg.set(CONTROLLER_PARAM, 1)
    assert res.accepted and res.value == 1.0 and ctrl.controller == "default"
    bad = reg.set(CONTROLLER_PARAM, len(CONTROLLER_NAMES))         # beyond the registry
    assert not bad.accepted and bad.value == 1.0 and str(len(CONTROLLER_NAMES)) in bad.reason
    ctrl.armed = True
    res = reg.set(CONTROLLER_PARAM, 0)
    assert not res.accepted and res.value == 1.0 and "DENIED" in res.reason and ctrl.controller == "default"


def _int_as_float(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


@pytest.mark.mavlink
def test_fq_ctrl_over_mavlink_denied_in_flight_with_statustext():
    """Over the ground-station link: disarmed, FQ_CTRL 1 is taken; armed, FQ_CTRL 0 is refused —
    the PARAM_VALUE echo carries the value in force (1) and a STATUSTEXT says DENIED."""
    from test_gcs_link import Harness, mav
    h = Harness()
    try:
        assert h.run_until(lambda m: m.get_type() == "HEARTBEAT", 2.0) is not None
        h.client.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        h.client.mav.param_set_send(1, 1, CONTROLLER_PARAM.encode(), _int_as_float(1), mav.MAV_PARAM_TYPE_INT32)
        echo = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == CONTROLLER_PARAM, 1.0)
        assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 1
        assert h.ctrl.controller == "default"
        for _ in range(150):
            h.tick()
        assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
        h.received.clear()
        h.client.mav.param_set_send(1, 1, CONTROLLER_PARAM.encode(), _int_as_float(0), mav.MAV_PARAM_TYPE_INT32)
        echo = h.run_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == CONTROLLER_PARAM, 1.0)
        assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 1
        texts = [m.text for _, m in h.received if m.get_type() == "STATUSTEXT"]
        joined = "".join(texts)     # a long STATUSTEXT comes in 50-character chunks
        assert "param rejected: FQ_CTRL: DENIED while armed" in joined, texts
        assert h.ctrl.controller == "default"
    finally:
        h.close()
