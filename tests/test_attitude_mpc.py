"""Switching attitude MPC: ZOH model, QP exactness, constraints, switching, LPV, fallbacks."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from firmware_model.control.attitude_mpc import (
    PAPER_FORMATION_INERTIAS_KGM2,
    STATE_NAMES,
    AttitudeMpc,
    AttitudeMpcTuning,
    build_condensed_attitude_qp,
    continuous_attitude_model,
    discretise_attitude_model,
    load_attitude_mpc_tuning,
    wrap_angle,
)
from firmware_model.control.qp_backends import (
    DaqpBackend,
    QpProblem,
    QpResult,
    exact_qp_solution,
)
from foldquad_core.config import ConfigError

FORMATIONS = tuple(PAPER_FORMATION_INERTIAS_KGM2)
BACKENDS = ("daqp", "osqp")
U_MAX = 0.1
DU_MAX = 0.03
# The accuracy requirement on the applied torque vs the exact optimum.
ACCURACY_NM = 1e-6
# Constraint tolerance: the output is clipped to the box and rate window, so only float
# round-off of the clip arithmetic remains.
BOUND_TOL_NM = 1e-12


def paper_tuning(**changes) -> AttitudeMpcTuning:
    return dataclasses.replace(load_attitude_mpc_tuning(), **changes)


def make_mpc(tuning: AttitudeMpcTuning | None = None, **kw) -> AttitudeMpc:
    return AttitudeMpc(tuning or paper_tuning(), PAPER_FORMATION_INERTIAS_KGM2, **kw)


def closed_loop(mpc: AttitudeMpc, x0, ref, n_steps: int, rng=None, noise=0.0):
    """Run the MPC on its own discrete model (true torque state = the lag of the output)."""
    a, b = mpc.active_qp.a, mpc.active_qp.b
    x = np.asarray(x0, float).copy()
    xs, us = [x.copy()], []
    for _ in range(n_steps):
        meas = x[:6] + (noise * rng.standard_normal(6) if noise else 0.0)
        out = mpc.step(meas[:3], meas[3:6], np.asarray(ref, float))
        us.append(out.torque_nm)
        x = a @ x + b @ out.torque_nm
        xs.append(x.copy())
    return np.array(xs), np.array(us)


# ---------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("formation", FORMATIONS)
def test_zoh_discretisation_matches_closed_form(formation):
    # GIVEN one axis: eta' = w, w' = tau / J, tau' = (u - tau) / ta, u held over Ts
    inertia = np.asarray(PAPER_FORMATION_INERTIAS_KGM2[formation])
    ta, ts = 0.025, 0.01
    a, b = discretise_attitude_model(inertia, ta, ts)
    e = math.exp(-ts / ta)
    for axis in range(3):
        jj = inertia[axis]
        # Closed-form response to unit initial conditions / unit held input.
        g1 = ta * (1 - e)                              # integral of exp(-t/ta)
        g2 = ta * ts - ta * ta * (1 - e)               # double integral
        expected = {
            (axis, axis): 1.0, (axis, 3 + axis): ts, (axis, 6 + axis): g2 / jj,
            (3 + axis, 3 + axis): 1.0, (3 + axis, 6 + axis): g1 / jj,
            (6 + axis, 6 + axis): e,
        }
        for (i, j), v in expected.items():
            assert a[i, j] == pytest.approx(v, rel=1e-12), (i, j)
        assert b[6 + axis, axis] == pytest.approx(1 - e, rel=1e-12)
        assert b[3 + axis, axis] == pytest.approx((ts - g1) / jj, rel=1e-10)
        assert b[axis, axis] == pytest.approx((ts * ts / 2 - g2) / jj, rel=1e-9)
    # AND every other entry is zero (axes decoupled, no torque without a demand)
    mask = np.zeros_like(a, dtype=bool)
    for axis in range(3):
        for i, j in ((0, 0), (0, 3), (0, 6), (3, 3), (3, 6), (6, 6)):
            mask[i + axis, j + axis] = True
    assert np.all(np.abs(a[~mask]) < 1e-15)
    bmask = np.zeros_like(b, dtype=bool)
    for axis in range(3):
        bmask[[axis, 3 + axis, 6 + axis], axis] = True
    assert np.all(np.abs(b[~bmask]) < 1e-15)


def test_continuous_model_is_the_papers():
    ac, bc = continuous_attitude_model((0.004, 0.002, 0.008), 0.05)
    np.testing.assert_array_equal(ac[0:3, 3:6], np.eye(3))
    np.testing.assert_allclose(np.diag(ac[3:6, 6:9]), [250.0, 500.0, 125.0])
    np.testing.assert_allclose(np.diag(ac[6:9, 6:9]), [-20.0] * 3)
    np.testing.assert_allclose(bc[6:9], 20.0 * np.eye(3))


# ---------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------
def test_default_tuning_is_the_paper():
    t = load_attitude_mpc_tuning()
    assert (t.prediction_horizon_steps, t.control_horizon_steps) == (40, 12)
    assert t.sample_time_s == 0.01
    assert t.state_weights == (40.0, 40.0, 40.0, 80.0, 80.0, 80.0, 0.1, 0.1, 0.1)
    assert t.input_weights == (80.0, 80.0, 120.0)
    assert t.torque_limit_nm == (0.1,) * 3 and t.torque_rate_limit_nm == (0.03,) * 3
    assert t.torque_time_constant_s == 0.025
    assert t.state_bounds == () and t.model_mode == "switching" and t.backend == "daqp"
    # Beyond the paper (lead's addition): a 0.1 s first-order reference path over the horizon
    assert t.reference_time_constant_s == 0.1
    assert AttitudeMpcTuning().reference_time_constant_s == 0.0   # dataclass: paper literal


@pytest.mark.parametrize("key, value, fragment", [
    ("control_horizon_steps", 41, "control_horizon_steps"),
    ("input_weights", [80.0, 0.0, 120.0], "input_weights[1]"),
    ("torque_limit_nm", [0.1, 0.1], "torque_limit_nm"),
    ("model_mode", "adaptive", "model_mode"),
    ("backend", "qpoases", "backend"),
    ("state_bounds", {"roll_deg": [-1, 1]}, "state_bounds.roll_deg"),
    ("state_bounds", {"roll_rad": [1.0, -1.0]}, "state_bounds.roll_rad"),
    ("torque_time_constant_s", -0.01, "torque_time_constant_s"),
    ("tau_alpha", 0.02, "tau_alpha"),
])
def test_config_errors_name_file_key_and_value(tmp_path, key, value, fragment):
    path = tmp_path / "att.yaml"
    path.write_text(json.dumps({"attitude_mpc": {key: value}}))   # JSON is valid YAML
    with pytest.raises(ConfigError) as exc:
        load_attitude_mpc_tuning(path)
    assert str(path) in str(exc.value) and fragment in str(exc.value)


def test_constructor_rejects_bad_inertias_and_missing_inertia_fn():
    with pytest.raises(ConfigError, match=r"formation_inertias_kgm2\.X"):
        AttitudeMpc(paper_tuning(), {"X": (0.004, -1.0, 0.007)})
    with pytest.raises(ConfigError, match="initial_formation"):
        AttitudeMpc(paper_tuning(), {"H": (0.005, 0.002, 0.007)})
    with pytest.raises(ConfigError, match="inertia_fn"):
        make_mpc(paper_tuning(model_mode="lpv"))


# ---------------------------------------------------------------------------------------
# QP exactness and constraints
# ---------------------------------------------------------------------------------------
def test_reference_solution_is_exact_on_a_hand_solved_qp():
    # GIVEN min (x0 - 1)^2 + (x1 - 2)^2, x <= 0.5 (box), x0 + x1 >= 0.8, solution (0.5, 0.5)
    p = QpProblem(2 * np.eye(2), np.array([-2.0, -4.0]), np.array([[1.0, 1.0]]),
                  np.array([-1.0, -1.0, 0.8]), np.array([0.5, 0.5, 10.0]))
    for guess in (None, np.array([0.5, 0.5]), np.array([-1.0, 0.3])):
        ref = exact_qp_solution(p, guess)
        assert ref.certified
        np.testing.assert_allclose(ref.solution, [0.5, 0.5], atol=1e-15)
    # AND a wrong working set is not certified when it may not be corrected
    wrong = exact_qp_solution(p, np.array([-1.0, -1.0]), max_iterations=0)
    assert not wrong.certified


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("formation", FORMATIONS)
def test_applied_torque_matches_exact_reference(formation, backend):
    # GIVEN hard random states (many active bounds) and a varying previous input
    mpc = make_mpc(backend=backend)
    mpc.select_formation(formation)
    rng = np.random.default_rng(FORMATIONS.index(formation) + 10 * BACKENDS.index(backend))
    worst = 0.0
    n_active = 0
    for _ in range(40):
        out = mpc.step(rng.normal(0.0, 0.2, 3), rng.normal(0.0, 0.5, 3),
                       rng.normal(0.0, 0.2, 3))
        assert out.status == "optimal"
        ref = exact_qp_solution(mpc.last_qp_problem(), mpc.last_plan().ravel())
        assert ref.certified
        n_active += len(ref.active_rows) > 0
        worst = max(worst, float(np.max(np.abs(ref.solution[:3] - out.torque_nm))))
    # THEN the applied torque is within 1e-6 N·m of the exact optimum
    assert worst <= ACCURACY_NM
    assert n_active >= 20   # the test exercised constrained solutions, not only interior ones


def test_constraints_hold_at_the_bounds_including_the_first_move():
    # GIVEN a 1 rad roll and -1 rad pitch error: the torque saturates both limits
    mpc = make_mpc()
    rng = np.random.default_rng(3)
    xs, us = closed_loop(mpc, np.zeros(9), [1.0, -1.0, 0.5], 150, rng, noise=0.002)
    # THEN the first moves climb from the previous input (zero) at exactly the rate limit
    np.testing.assert_allclose(us[:3, 0], [0.03, 0.06, 0.09], atol=1e-9)
    np.testing.assert_allclose(us[:3, 1], [-0.03, -0.06, -0.09], atol=1e-9)
    assert us[3, 0] == pytest.approx(U_MAX, abs=1e-9)
    # AND the box and rate limits hold on every tick, the first move included
    assert np.max(np.abs(us)) <= U_MAX + BOUND_TOL_NM
    du = np.diff(np.vstack([np.zeros(3), us]), axis=0)
    assert np.max(np.abs(du)) <= DU_MAX + BOUND_TOL_NM
    # AND the internal plan respects them too (solver tolerance 1e-10 on the rate rows)
    plan = mpc.last_plan()
    assert np.max(np.abs(plan)) <= U_MAX + BOUND_TOL_NM
    assert np.max(np.abs(np.diff(plan, axis=0))) <= DU_MAX + 1e-9
    assert np.max(np.abs(plan[0] - us[-1])) <= BOUND_TOL_NM


def test_state_bounds_add_rows_and_hold_in_the_prediction():
    # GIVEN a roll-rate bound of 0.3 rad/s and a large roll step (unbounded it exceeds it)
    assert make_mpc().active_qp.constraint_matrix.shape == (36, 36)
    free = make_mpc()
    xs_free, _ = closed_loop(free, np.zeros(9), [1.0, 0.0, 0.0], 100)
    assert np.max(xs_free[:, 3]) > 0.4
    t = paper_tuning(state_bounds=(("roll_rate_rad_s", -0.3, 0.3),))
    mpc = make_mpc(t)
    assert mpc.active_qp.constraint_matrix.shape == (36 + 40, 36)
    a, b = mpc.active_qp.a, mpc.active_qp.b
    x = np.zeros(9)
    worst_pred = 0.0
    for _ in range(100):
        out = mpc.step(x[:3], x[3:6], np.array([1.0, 0.0, 0.0]))
        assert out.status == "optimal"
        qp = mpc.active_qp
        x0 = np.concatenate([x[:6], x[6:9]])
        pred = (qp.prediction_state @ x0 + qp.prediction_input @ mpc.last_plan().ravel())
        worst_pred = max(worst_pred, float(np.max(np.abs(pred.reshape(-1, 9)[:, 3]))))
        ref = exact_qp_solution(mpc.last_qp_problem(), mpc.last_plan().ravel())
        assert ref.certified
        assert np.max(np.abs(ref.solution[:3] - out.torque_nm)) <= ACCURACY_NM
        x = a @ x + b @ out.torque_nm
    # THEN the predicted (and, on the exact model, the flown) roll rate respects the bound
    # (1e-8 rad/s: DAQP's 1e-10 primal tolerance on rows scaled by the prediction gains)
    assert worst_pred <= 0.3 + 1e-8
    assert mpc.fallbacks == 0


# ---------------------------------------------------------------------------------------
# Switching and LPV
# ---------------------------------------------------------------------------------------
def test_model_switch_changes_the_prediction_matrices():
    mpc = make_mpc()
    t = mpc.tuning
    x_qp = mpc.active_qp
    mpc.select_formation("H")
    h_ref = build_condensed_attitude_qp(t, PAPER_FORMATION_INERTIAS_KGM2["H"])
    # THEN the active prediction matrices are exactly H's, and differ from X's
    np.testing.assert_array_equal(mpc.active_qp.prediction_input, h_ref.prediction_input)
    np.testing.assert_array_equal(mpc.active_qp.hessian, h_ref.hessian)
    assert np.max(np.abs(mpc.active_qp.prediction_input - x_qp.prediction_input)) > 1e-3
    np.testing.assert_array_equal(mpc.active_qp.inertia_kgm2, PAPER_FORMATION_INERTIAS_KGM2["H"])
    assert mpc.formation == "H" and mpc.stats["formation_switches"] == 1
    # AND the pitch torque for the same small error (no limit active) follows Iyy (H has
    # the smallest Iyy)
    out_h = mpc.step(np.zeros(3), np.zeros(3), np.array([0.0, 0.002, 0.0]))
    mpc2 = make_mpc()
    out_x = mpc2.step(np.zeros(3), np.zeros(3), np.array([0.0, 0.002, 0.0]))
    assert out_x.torque_nm[1] < DU_MAX - 1e-3
    assert 0.0 < out_h.torque_nm[1] < out_x.torque_nm[1]
    with pytest.raises(ValueError, match="known: X, H, Y, T"):
        mpc.select_formation("Z")


def _blend_inertia(arm_angles_rad):
    """Test stand-in for the airframe model: X at 45 deg, H at 0 deg, linear between."""
    s = float(np.mean(arm_angles_rad)) / (math.pi / 4)
    x = np.asarray(PAPER_FORMATION_INERTIAS_KGM2["X"])
    h = np.asarray(PAPER_FORMATION_INERTIAS_KGM2["H"])
    return h + s * (x - h)


def test_lpv_mode_rebuilds_only_beyond_the_tolerance():
    t = paper_tuning(model_mode="lpv", lpv_inertia_rebuild_tolerance=0.02)
    mpc = make_mpc(t, inertia_fn=_blend_inertia)
    z3 = np.zeros(3)
    # GIVEN arms at X: no rebuild (snaps to nothing, X already active)
    mpc.step(z3, z3, z3, np.full(4, math.pi / 4))
    assert mpc.stats["model_rebuilds"] == 0 and mpc.formation == "X"
    # WHEN the arms move 0.2 deg (Iyy changes ~0.3 %): still no rebuild
    mpc.step(z3, z3, z3, np.full(4, math.pi / 4 - math.radians(0.2)))
    assert mpc.stats["model_rebuilds"] == 0
    # WHEN they move to 30 deg: one rebuild, the model has the scheduled inertia
    arms = np.full(4, math.radians(30.0))
    out = mpc.step(z3, z3, z3, arms)
    assert out.status == "optimal" and mpc.stats["model_rebuilds"] == 1
    assert mpc.formation == "lpv"
    np.testing.assert_allclose(mpc.active_qp.inertia_kgm2, _blend_inertia(arms), rtol=1e-15)
    mpc.step(z3, z3, z3, arms)
    assert mpc.stats["model_rebuilds"] == 1
    # WHEN they reach 0 deg: it snaps to the prebuilt H model instead of building one
    mpc.step(z3, z3, z3, np.zeros(4))
    assert mpc.formation == "H" and mpc.stats["model_rebuilds"] == 1


def test_lpv_bad_inertia_callback_keeps_the_model_and_counts():
    calls = {"n": 0}

    def bad(arms):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("airframe model broke")
        return np.array([np.nan, 0.004, 0.007])

    mpc = make_mpc(paper_tuning(model_mode="lpv"), inertia_fn=bad)
    z3 = np.zeros(3)
    for arms in (np.zeros(4), np.zeros(4), np.full(4, np.nan), np.zeros(3)):
        out = mpc.step(z3, z3, np.array([0.1, 0.0, 0.0]), arms)
        assert out.status == "optimal" and np.all(np.isfinite(out.torque_nm))
    assert mpc.stats["lpv_rejects"] == 4 and mpc.formation == "X"


# ---------------------------------------------------------------------------------------
# Fallbacks
# ---------------------------------------------------------------------------------------
class SwitchableBackend:
    """DAQP, or a scripted failure mode while ``mode`` is set."""

    name = "switchable"

    def __init__(self, control: dict) -> None:
        self._inner = DaqpBackend()
        self._control = control

    def setup(self, *args) -> None:
        self._inner.setup(*args)

    def solve(self, gradient, lower, upper) -> QpResult:
        mode = self._control.get("mode")
        if mode == "status":
            return QpResult(None, False, "iteration_limit", 1000)
        if mode == "nan":
            return QpResult(np.full(gradient.shape, np.nan), True, "optimal", 1)
        if mode == "raise":
            raise RuntimeError("solver crashed")
        return self._inner.solve(gradient, lower, upper)


def test_fallback_shifts_the_plan_then_ramps_to_zero_and_counts():
    control: dict = {}
    mpc = make_mpc(backend=lambda: SwitchableBackend(control))
    z3 = np.zeros(3)
    ref = np.array([0.3, -0.2, 0.1])
    for _ in range(5):
        last = mpc.step(z3, z3, ref)
    plan = mpc.last_plan()
    assert last.status == "optimal" and np.max(np.abs(plan)) > 0.05
    # WHEN the solver fails for 16 ticks (status, NaN solution, exception in turn)
    control["mode"] = "status"
    outs = []
    for k in range(16):
        control["mode"] = ("status", "nan", "raise")[k % 3]
        outs.append(mpc.step(z3, z3, ref))
    us = np.array([o.torque_nm for o in outs])
    # THEN the first Nc-1 outputs are the last optimal plan shifted by one step each
    np.testing.assert_allclose(us[:11], plan[1:12], atol=1e-15)
    # AND then the torque goes to zero at the rate limit, and stays there
    prev = us[10]
    for u in us[11:]:
        expected = prev - np.clip(prev, -DU_MAX, DU_MAX)
        np.testing.assert_allclose(u, expected, atol=1e-15)
        prev = u
    np.testing.assert_array_equal(us[-1], np.zeros(3))
    assert all(o.fallback for o in outs) and np.all(np.isfinite(us))
    assert {o.status for o in outs} == {"solver:iteration_limit", "non_finite_solution",
                                       "solver:exception:RuntimeError"}
    st = mpc.stats
    assert (st["solves"], st["failures"], st["fallbacks"]) == (21, 16, 16)
    # AND the next good solve resumes, rate-limited from zero
    control["mode"] = None
    out = mpc.step(z3, z3, ref)
    assert out.status == "optimal" and not out.fallback
    assert np.max(np.abs(out.torque_nm)) <= DU_MAX + BOUND_TOL_NM


def test_non_finite_or_misshaped_measurements_give_the_fallback_without_solving():
    mpc = make_mpc()
    z3 = np.zeros(3)
    mpc.step(z3, z3, np.array([0.2, 0.0, 0.0]))
    for args in ((np.array([np.nan, 0, 0]), z3, z3), (z3, np.array([0, np.inf, 0]), z3),
                 (z3, z3, np.zeros(4)), (z3, z3, "level")):
        out = mpc.step(*args)
        assert out.fallback and np.all(np.isfinite(out.torque_nm))
    assert mpc.stats["solves"] == 1 and mpc.stats["fallbacks"] == 4
    assert mpc.stats["failures"] == 0


# ---------------------------------------------------------------------------------------
# Closed loop, yaw wrap, torque estimate
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("formation", FORMATIONS)
def test_roll_step_settles_on_the_linear_model(formation):
    # GIVEN the tuning file (paper weights, reference path tau_ref = 0.1 s) and a 0.2 rad
    # roll step on the MPC's own model
    mpc = make_mpc()
    assert mpc.tuning.reference_time_constant_s == 0.1
    mpc.select_formation(formation)
    xs, us = closed_loop(mpc, np.zeros(9), [0.2, 0.0, 0.0], 200)
    # THEN it is within 2 mrad after 0.6 s (measured 0.53 s: the torque saturates at
    # 0.1 N·m for the first part), without overshoot, and at rest after 2 s
    assert np.all(np.abs(xs[60:, 0] - 0.2) < 2e-3)
    assert np.max(xs[:, 0]) <= 0.2 + 1e-6
    assert abs(xs[-1, 0] - 0.2) < 1e-6 and np.max(np.abs(xs[-1, 3:9])) < 1e-5
    assert np.max(np.abs(xs[:, [1, 2]])) < 1e-12       # axes are decoupled
    assert np.max(np.abs(us)) <= U_MAX + BOUND_TOL_NM
    # AND the small-signal loop has the reference path's time constant (0.1 s)
    qp = mpc.active_qp
    k = np.linalg.solve(qp.hessian, qp.gradient_map)[:3, :9]
    lam = max(abs(np.linalg.eigvals(qp.a - qp.b @ k)))
    assert -0.01 / math.log(lam) == pytest.approx(0.1, rel=0.01)


def test_held_step_reference_with_paper_weights_creeps():
    # GIVEN the paper read literally: setpoint held over the horizon, zero rate references
    mpc = make_mpc(paper_tuning(reference_time_constant_s=0.0))
    xs, us = closed_loop(mpc, np.zeros(9), [0.2, 0.0, 0.0], 3000)
    # THEN Q on the rates (80, twice the angles' 40) over a 0.4 s horizon makes the loop
    # creep: dominant time constant ~5.4 s, roll still 0.17 rad short after 1 s
    qp = mpc.active_qp
    k = np.linalg.solve(qp.hessian, qp.gradient_map)[:3, :9]
    lam = max(abs(np.linalg.eigvals(qp.a - qp.b @ k)))
    assert -0.01 / math.log(lam) == pytest.approx(5.4, rel=0.02)
    assert 0.15 < 0.2 - xs[100, 0] < 0.18
    # AND, once no limit is active, the loop is exactly that linear law: propagating the
    # state at 20 s with the closed-loop matrix reproduces the state at 30 s
    acl = qp.a - qp.b @ k
    offset = -qp.b @ np.linalg.solve(qp.hessian, qp.gradient_map)[:3, 9:] @ [0.2, 0.0, 0.0]
    x = xs[2000].copy()
    for _ in range(1000):
        x = acl @ x + offset
    np.testing.assert_allclose(x, xs[3000], atol=1e-12)
    assert np.max(np.abs(us)) < 0.03 and np.max(xs[:, 0]) <= 0.2


def test_yaw_error_is_wrapped():
    z3 = np.zeros(3)
    # GIVEN yaw -pi + 0.01 measured and +pi - 0.01 wanted: 0.02 rad the short way (negative)
    a = make_mpc().step(np.array([0.0, 0.0, -math.pi + 0.01]), z3,
                        np.array([0.0, 0.0, math.pi - 0.01]))
    b = make_mpc().step(z3, z3, np.array([0.0, 0.0, -0.02]))
    # THEN the torque is the one of a -0.02 rad yaw step (not of a 6.26 rad one)
    np.testing.assert_allclose(a.torque_nm, b.torque_nm, atol=1e-12)
    # (the first move of a 0.02 rad step is on the rate limit: -DU_MAX to round-off, 1e-12)
    assert -DU_MAX - 1e-12 <= a.torque_nm[2] < 0.0
    # AND a reference 2 pi away from the measurement asks for no torque
    c = make_mpc().step(np.array([0.0, 0.0, 1.0]), z3, np.array([0.0, 0.0, 1.0 + 2 * math.pi]))
    np.testing.assert_allclose(c.torque_nm, 0.0, atol=1e-12)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_torque_estimate_propagates_the_applied_commands():
    mpc = make_mpc()
    a, b = mpc.active_qp.a, mpc.active_qp.b
    x = np.zeros(9)
    rng = np.random.default_rng(5)
    for _ in range(30):
        out = mpc.step(x[:3], x[3:6], rng.normal(0.0, 0.3, 3))
        x = a @ x + b @ out.torque_nm
        # The plant's torque state evolves by the same lag: the estimate is exact.
        np.testing.assert_allclose(mpc.torque_estimate_nm, x[6:9], atol=1e-15)
    mpc.reset()
    assert np.all(mpc.torque_estimate_nm == 0.0) and mpc.stats["solves"] == 0


def test_paper_hover_scenario_with_switches_and_noise_stays_inside_limits():
    # Formation change every 1.5 s with measurement noise (0.01 rad, 0.05 rad/s); the
    # torque stays within +-0.1 and the rate limit, and the attitude stays near level.
    mpc = make_mpc()
    rng = np.random.default_rng(11)
    x = np.zeros(9)
    us = []
    for k in range(600):
        if k % 150 == 0:
            mpc.select_formation(FORMATIONS[(k // 150) % 4])
        meas = x[:6] + rng.normal(0.0, 1.0, 6) * np.r_[[0.01] * 3, [0.05] * 3]
        out = mpc.step(meas[:3], meas[3:], np.zeros(3))
        assert out.status == "optimal"
        us.append(out.torque_nm)
        x = mpc.active_qp.a @ x + mpc.active_qp.b @ out.torque_nm
    us = np.array(us)
    assert np.max(np.abs(us)) <= U_MAX + BOUND_TOL_NM
    assert np.max(np.abs(np.diff(us, axis=0))) <= DU_MAX + BOUND_TOL_NM
    assert np.max(np.abs(x[:3])) < 0.05
    st = mpc.stats
    assert st["failures"] == 0 and st["formation_switches"] == 3
    assert math.isfinite(st["solve_p99_us"])


def test_state_names_cover_the_state_vector():
    assert len(STATE_NAMES) == 9 and STATE_NAMES[3] == "roll_rate_rad_s"


# ---------------------------------------------------------------------------------------
# Benchmark contract (the lead wires `foldquad bench mpc --json` to run_bench)
# ---------------------------------------------------------------------------------------
def test_bench_json_output_is_exactly_the_contract(capsys):
    from foldquad.bench.mpc import run_bench

    result = run_bench(json_output=True, n_ticks=150, cvxpy_stride=25)
    printed = json.loads(capsys.readouterr().out)   # stdout is one JSON document, nothing else
    assert printed == json.loads(json.dumps(result))
    keys = {"backend", "p50_us", "p99_us", "max_us", "max_abs_err_nm"}
    assert set(printed) == {"attitude", "attitude_backends", "cvxpy_baseline", "position", "controllers"}
    # both controllers' per-tick cost; default's QP (the torque disturbance fed, and with the
    # morphing preview's offsets over the horizon) stays exact
    assert set(printed["controllers"]) == {"paper", "default", "default_morph"}
    for name in ("default", "default_morph"):
        assert printed["controllers"][name]["max_abs_err_nm"] <= ACCURACY_NM
        assert printed["controllers"][name]["p99_vs_paper"] > 0
    assert set(printed["attitude"]) == keys and printed["attitude"]["backend"] == "daqp"
    assert set(printed["attitude_backends"]) == {"daqp", "osqp"}
    assert all(set(v) == keys for v in printed["attitude_backends"].values())
    assert set(printed["cvxpy_baseline"]) == {"p50_us", "p99_us"}
    assert set(printed["position"]) == {"p50_us", "p99_us"}
    # The numbers are measurements: positive, ordered, and the accuracy target holds
    for v in printed["attitude_backends"].values():
        assert 0 < v["p50_us"] <= v["p99_us"] <= v["max_us"]
        assert v["max_abs_err_nm"] <= ACCURACY_NM
    assert printed["cvxpy_baseline"]["p50_us"] > printed["attitude"]["p50_us"]


def test_bench_reports_a_missing_position_bench(monkeypatch, capsys):
    import sys

    from foldquad.bench.mpc import _position_figures

    monkeypatch.setitem(sys.modules, "foldquad.bench.position", None)   # import fails
    figures, note = _position_figures()
    assert figures == {"p50_us": None, "p99_us": None} and "position bench missing" in note


def test_osqp_backend_prints_nothing(capsys):
    # OSQP 1.1 prints a polish message on unconstrained optima unless silenced
    mpc = make_mpc(backend="osqp")
    z3 = np.zeros(3)
    for _ in range(5):
        out = mpc.step(z3, z3, np.array([0.001, 0.0, 0.0]))   # interior optimum
        assert out.status == "optimal"
    assert capsys.readouterr().out == ""
