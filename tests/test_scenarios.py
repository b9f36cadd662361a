"""The paper's two simulations as acceptance tests (in-process closed loop, issue 3).

Each run is 55–65 s of simulated flight (a few seconds of wall time), so they are marked
slow; `make test` runs them (it runs every mark).
"""

from __future__ import annotations

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad.sim.closed_loop import check_acceptance, timed_run
from foldquad_core.scenario import load_scenario
from firmware_model.control.flight_controller import ControllerTuning

# one xdist worker for the whole module: its module fixtures fly once (make test: --dist loadgroup)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("scenarios")]


@pytest.fixture(scope="module")
def airframe():
    return load_airframe()


@pytest.fixture(scope="module", params=["switching", "lpv"])
def hover_run(request, airframe):
    sc = load_scenario("hover", airframe.formation_names)
    log, summary = timed_run(sc, airframe, ControllerTuning.load(model_mode=request.param))
    return sc, log, summary


@pytest.fixture(scope="module", params=["switching", "lpv"])
def square_run(request, airframe):
    sc = load_scenario("square", airframe.formation_names)
    log, summary = timed_run(sc, airframe, ControllerTuning.load(model_mode=request.param))
    return sc, log, summary


def test_hover_holds_the_papers_bounds_through_every_switch(hover_run):
    sc, log, s = hover_run
    # THEN after settling: |e_x|, |e_y| < 0.04 m and |e_z| < 0.02 m (the paper's figures)
    assert s["position_error_max_m"]["x"] < 0.04
    assert s["position_error_max_m"]["y"] < 0.04
    assert s["position_error_max_m"]["z"] < 0.02
    # every formation was flown, in the paper's order
    assert [f["name"] for f in s["formations"]] == ["X", "H", "Y", "T"]
    assert check_acceptance(s, sc) == []


def test_hover_t_formation_motor_forces_match_the_paper(hover_run):
    _, _, s = hover_run
    t = next(f for f in s["formations"] if f["name"] == "T")
    m = t["motor_thrust_mean_n"]
    # paper: motors 1,4 ~ 3.5 N, motors 2,3 ~ 1.4 N; +-0.2 N as the issue states
    assert abs(m[0] - 3.5) <= 0.2 and abs(m[3] - 3.5) <= 0.2
    assert abs(m[1] - 1.4) <= 0.2 and abs(m[2] - 1.4) <= 0.2
    # sum = m g within the drag/noise-induced 1 %
    assert abs(sum(m) - 9.81) < 0.1


def test_hover_torques_respect_bounds_and_rate_limit(hover_run):
    _, log, s = hover_run
    tq = np.stack([log.data[f"torque_cmd_{a}_nm"] for a in "xyz"], axis=1)
    # |u| <= 0.1 N m and |du| <= 0.03 N m per 10 ms step (1e-9: float rounding of the QP)
    assert np.max(np.abs(tq)) <= 0.1 + 1e-9
    assert np.max(np.abs(np.diff(tq, axis=0))) <= 0.03 + 1e-9
    assert s["constraint_violations"] == 0
    assert s["solver"]["attitude"]["failures"] == 0 and s["solver"]["position"]["failures"] == 0
    assert s["errors"] == []


def test_square_reaches_every_waypoint_and_tracks_attitude(square_run):
    sc, log, s = square_run
    assert s["mission"]["items_reached"] == s["mission"]["items_total"] == 5
    assert check_acceptance(s, sc) == []
    # altitude held within 1 cm along the whole square (no noise in this scenario)
    assert s["position_error_max_m"]["z"] < 0.01
    # horizontal tracking of the moving reference within 10 cm (measured 4.5 cm)
    assert s["position_error_max_m"]["x"] < 0.1 and s["position_error_max_m"]["y"] < 0.1
    # roll/pitch follow their references: RMS below 0.5 deg (measured 0.05 / 0.17 deg)
    assert s["attitude_tracking_rms_deg"]["roll"] < 0.5
    assert s["attitude_tracking_rms_deg"]["pitch"] < 0.5
    # the paper's |tau_x|, |tau_y| < 0.02 N m (measured 0.009 / 0.018 N m: the prefilter and the
    # 3 s smoothstep formation changes; README "Where we depart from the paper")
    assert s["torque_cmd_max_abs_nm"][0] < 0.02
    assert s["torque_cmd_max_abs_nm"][1] < 0.02
    # yaw torque ~ 0 (measured 2e-4 N m): nothing on the square asks for yaw
    assert s["torque_cmd_max_abs_nm"][2] < 0.005
    # the formations cycle X -> H (at a corner) -> Y -> T -> X (mid-side)
    assert [f["name"] for f in s["formations"]] == ["X", "H", "Y", "T", "X"]
