"""Position MPC: model, QP optimality, closed loops, hard rate limits, fallback, config."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import osqp
import pytest
from scipy import sparse  # osqp's own dependency; used only to hand matrices to OSQP

from firmware_model.control.qp_backends import DaqpBackend, QpResult
from firmware_model.control.position_mpc import (
    PositionMpc,
    PositionMpcTuning,
    build_condensed_qp,
    continuous_position_model,
    discretise_position_model,
    load_position_mpc_tuning,
    steady_state_references,
)
from foldquad.bench.position import PointMassParams, bench_position_mpc, simulate_point_mass
from foldquad_core.config import ConfigError

G = 9.81
LIM = math.radians(12.0)


def paper_tuning(**changes) -> PositionMpcTuning:
    return dataclasses.replace(load_position_mpc_tuning(), **changes)


def constant_refs(tuning: PositionMpcTuning, position) -> tuple[np.ndarray, np.ndarray]:
    n = tuning.horizon_steps + 1
    return np.tile(np.asarray(position, float), (n, 1)), np.zeros((n, 3))


def output_input(out, mass_kg: float = 1.0) -> np.ndarray:
    """Output as the model input [roll_cmd, pitch_cmd, thrust/mass] (tilt compensation off)."""
    return np.array([out.roll_rad, out.pitch_rad, out.thrust_n / mass_kg])


def run_linear(mpc: PositionMpc, x0, target, n_steps: int):
    """Closed loop on the MPC's own discrete model (needs tilt_compensation off)."""
    a, b, d = discretise_position_model(mpc.tuning, G)
    rp, rv = constant_refs(mpc.tuning, target)
    x = np.asarray(x0, float).copy()
    xs, us, outs = [x.copy()], [], []
    for _ in range(n_steps):
        out = mpc.step(x, rp, rv)
        u = output_input(out, mpc.mass_kg)
        x = a @ x + b @ u + d
        xs.append(x.copy())
        us.append(u)
        outs.append(out)
    return np.array(xs), np.array(us), outs


# ---------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------
def test_continuous_model_signs_ned_frd():
    # GIVEN hover (psi = 0): positive roll (right wing down) must accelerate east, negative
    # pitch (nose down) north, more thrust up (-D).
    ac, bc, dc = continuous_position_model(paper_tuning(), G)
    assert ac[4, 6] == pytest.approx(G)          # dv_E/dphi = +g
    assert ac[3, 7] == pytest.approx(-G)         # dv_N/dtheta = -g
    assert bc[5, 2] == -1.0                      # dv_D/da_T = -1
    assert dc[5] == pytest.approx(G)             # gravity points down
    assert ac[3, 3] == pytest.approx(-0.01)      # drag
    assert ac[5, 5] == 0.0                       # no vertical drag in this model


def test_discretisation_matches_closed_form():
    tun = paper_tuning(roll_time_constant_s=0.23, pitch_time_constant_s=0.19, roll_gain=0.9,
                       pitch_gain=0.85, drag_coefficient_1_s=0.3)
    ts, k = tun.sample_time_s, tun.drag_coefficient_1_s
    a, b, d = discretise_position_model(tun, G)
    ek = math.exp(-k * ts)
    for ang, vel, pos, tau, gain, sign in ((7, 3, 0, 0.19, 0.85, -1.0), (6, 4, 1, 0.23, 0.9, 1.0)):
        ea = math.exp(-ts / tau)
        c = k - 1.0 / tau
        # attitude: exact first order
        assert a[ang, ang] == pytest.approx(ea, rel=1e-13)
        assert b[ang, ang - 6] == pytest.approx(gain * (1 - ea), rel=1e-12)
        # velocity and position from an initial angle: v = s g th0 (e^{-T/tau} - e^{-kT})/(k - 1/tau)
        assert a[vel, ang] == pytest.approx(sign * G * (ea - ek) / c, rel=1e-12)
        assert a[pos, ang] == pytest.approx(sign * G / c * (tau * (1 - ea) - (1 - ek) / k),
                                            rel=1e-11)
        # velocity from the held command
        assert b[vel, ang - 6] == pytest.approx(
            sign * G * gain * ((1 - ek) / k - (ea - ek) / c), rel=1e-11)
        # drag
        assert a[vel, vel] == pytest.approx(ek, rel=1e-13)
        assert a[pos, vel] == pytest.approx((1 - ek) / k, rel=1e-13)
    # vertical double integrator with gravity and thrust/mass held over the step
    assert a[2, 5] == pytest.approx(ts, rel=1e-13)
    assert b[5, 2] == pytest.approx(-ts, rel=1e-13)
    assert b[2, 2] == pytest.approx(-0.5 * ts ** 2, rel=1e-12)
    assert d[5] == pytest.approx(G * ts, rel=1e-13)
    assert d[2] == pytest.approx(0.5 * G * ts ** 2, rel=1e-12)


def test_discretisation_matches_fine_integration_everywhere():
    # Every entry (including all the zeros) against RK4 of the continuous model with
    # 1000 sub-steps (RK4 global error ~ (1e-4)^4: far below the 1e-10 tolerance).
    tun = paper_tuning(drag_coefficient_1_s=0.2)
    ac, bc, dc = continuous_position_model(tun, G)
    a, b, d = discretise_position_model(tun, G)
    n_sub = 1000
    h = tun.sample_time_s / n_sub

    def flow(x, u):
        for _ in range(n_sub):
            f = lambda z: ac @ z + bc @ u + dc  # noqa: E731
            k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    rng = np.random.default_rng(3)
    for _ in range(3):
        x0, u = rng.standard_normal(8), rng.standard_normal(3)
        np.testing.assert_allclose(a @ x0 + b @ u + d, flow(x0, u), atol=1e-10)


def test_steady_state_references_hold_reference_velocity_against_drag():
    # GIVEN a constant 2 m/s north, 1 m/s east reference with drag 0.5 1/s
    tun = paper_tuning(drag_coefficient_1_s=0.5, pitch_gain=0.8)
    n = tun.horizon_steps + 1
    t = np.arange(n) * tun.sample_time_s
    rp = np.column_stack([2 * t, t, -2 + 0 * t])
    rv = np.tile([2.0, 1.0, 0.0], (n, 1))
    xr, ur = steady_state_references(rp, rv, tun, G)
    # THEN pitch = -k_D v_N / g (nose down), roll = k_D v_E / g, command = angle / gain,
    # thrust/mass = g (no vertical acceleration)
    np.testing.assert_allclose(xr[:, 7], -0.5 * 2 / G, rtol=1e-12)
    np.testing.assert_allclose(ur[:, 1], -0.5 * 2 / G / 0.8, rtol=1e-12)
    np.testing.assert_allclose(xr[:, 6], 0.5 * 1 / G, rtol=1e-12)
    np.testing.assert_allclose(ur[:, 2], G, rtol=1e-12)
    np.testing.assert_allclose(xr[:, 0:3], rp[1:])


# ---------------------------------------------------------------------------------------
# QP optimality
# ---------------------------------------------------------------------------------------
class RecordingBackend(DaqpBackend):
    """DAQP, keeping the last QP data so a test can check the answer independently."""

    def setup(self, hessian, constraint_matrix, lower, upper):
        self.h, self.c = hessian, constraint_matrix
        super().setup(hessian, constraint_matrix, lower, upper)

    def solve(self, gradient, lower, upper):
        self.f, self.lo, self.hi = gradient.copy(), lower.copy(), upper.copy()
        self.res = super().solve(gradient, lower, upper)
        return self.res


def test_box_qp_solution_satisfies_kkt():
    # GIVEN far-off states so that tilt and thrust bounds are active
    be = RecordingBackend()
    mpc = PositionMpc(paper_tuning(tilt_compensation=False), 1.0, 24.0, G, backend=be)
    rng = np.random.default_rng(7)
    n_active = 0
    for _ in range(5):
        x0 = np.concatenate([rng.uniform(-6, 6, 3), rng.uniform(-2, 2, 3), rng.uniform(-.2, .2, 2)])
        mpc.step(x0, *constant_refs(mpc.tuning, (0, 0, -2)))
        x = be.res.solution
        grad = be.h @ x + be.f
        n = x.size
        lo, hi = be.lo[:n], be.hi[:n]
        # tolerances: DAQP's primal tolerance is set to 1e-9; the gradient scale is ~1e3,
        # so stationarity to 1e-6 relative is what an exact active-set answer gives.
        tol_g = 1e-6 * max(1.0, np.abs(be.f).max())
        at_lo, at_hi = x <= lo + 1e-9, x >= hi - 1e-9
        free = ~(at_lo | at_hi)
        assert np.all(np.abs(grad[free]) <= tol_g)
        assert np.all(grad[at_lo] >= -tol_g)     # multiplier of a lower bound >= 0
        assert np.all(grad[at_hi] <= tol_g)
        n_active += int(np.sum(~free))
    assert n_active > 0, "the test states must make some bounds active"


def test_hard_rate_qp_matches_osqp_reference():
    # GIVEN the hard-rate formulation, THEN DAQP's answer equals a tightly converged OSQP
    # solve of the same QP (1e-5: OSQP at eps 1e-10 with polishing)
    tun = paper_tuning(rate_limits_as_hard_constraints=True, input_rate_values=(0.05, 0.05, 0.5),
                       tilt_compensation=False)
    be = RecordingBackend()
    mpc = PositionMpc(tun, 1.0, 24.0, G, backend=be)
    x0 = np.array([3.0, -2.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.05])
    mpc.step(x0, *constant_refs(tun, (0, 0, -2)))
    n = be.res.solution.size
    a = sparse.csc_matrix(np.vstack([np.eye(n), be.c]))
    solver = osqp.OSQP()
    solver.setup(sparse.csc_matrix(np.triu(be.h)), be.f, a, be.lo, be.hi, eps_abs=1e-10,
                 eps_rel=1e-10, polishing=True, max_iter=200000, verbose=False)
    ref = solver.solve(raise_error=False)
    assert ref.info.status == "solved"
    np.testing.assert_allclose(be.res.solution, ref.x, atol=1e-5)
    # and some rate rows are active (otherwise the comparison tests nothing new)
    rates = be.c @ be.res.solution
    assert np.any(np.abs(rates - be.hi[n:]) < 1e-7) or np.any(np.abs(rates - be.lo[n:]) < 1e-7)


# ---------------------------------------------------------------------------------------
# Closed loops
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("axis,target", [(0, (1.0, 0.0, -2.0)), (1, (0.0, 1.0, -2.0)),
                                         (2, (0.0, 0.0, -3.0))])
def test_linear_model_step_reaches_target_without_offset(axis, target):
    # GIVEN hover at (0, 0, -2) and a 1 m step in one axis (z: 1 m up), on the MPC's own model
    mpc = PositionMpc(paper_tuning(tilt_compensation=False), 1.0, 24.0, G)
    x0 = np.zeros(8)
    x0[2] = -2.0
    xs, us, outs = run_linear(mpc, x0, target, 200)    # 20 s
    # THEN it arrives: with the paper weights the tail decays with ~1.4 s (sqrt(Qv/Qp)),
    # so 20 s leaves far less than the 1e-4 m "no offset" tolerance
    np.testing.assert_allclose(xs[-1, 0:3], target, atol=1e-4)
    np.testing.assert_allclose(xs[-1, 3:6], 0.0, atol=1e-4)
    # at rest the thrust is the weight (the input penalty is on u - u_ss, so no sag)
    assert us[-1, 2] == pytest.approx(G, abs=1e-4)
    # and the hard limits held all the way
    assert np.all(np.abs(us[:, 0:2]) <= LIM + 1e-12)
    assert np.all((us[:, 2] >= 0.0) & (us[:, 2] <= 24.0))
    assert all(o.status == "optimal" and not o.fallback for o in outs)
    # halfway point within 3 s (it actually moves, not just ends right)
    assert abs(xs[30, axis] - x0[axis]) > 0.5


def test_large_steps_saturate_tilt_and_thrust_but_never_exceed():
    # GIVEN a 10 m step north, a 10 m climb with max thrust 15 N, and a 10 m descent
    tun = paper_tuning(tilt_compensation=False)
    cases = [((10.0, 0.0, 0.0), 24.0), ((0.0, 0.0, -10.0), 15.0), ((0.0, 0.0, 10.0), 24.0)]
    seen = []
    for target, tmax in cases:
        mpc = PositionMpc(tun, 1.0, tmax, G)
        _, us, _ = run_linear(mpc, np.zeros(8), target, 40)
        assert np.all(np.abs(us[:, 0:2]) <= LIM + 1e-12)
        assert np.all((us[:, 2] >= 0.0) & (us[:, 2] <= tmax + 1e-12))
        seen.append((np.abs(us[:, 1]).max(), us[:, 2].max(), us[:, 2].min()))
    # THEN each bound is actually reached (so the checks above are not vacuous)
    assert seen[0][0] == pytest.approx(LIM, abs=1e-9)
    assert seen[1][1] == pytest.approx(15.0, abs=1e-9)
    assert seen[2][2] == pytest.approx(0.0, abs=1e-9)


def run_point_mass(mpc: PositionMpc, params: PointMassParams, target, yaw_rad=0.0,
                   duration_s=20.0):
    ts = mpc.tuning.sample_time_s
    x = np.zeros(8)
    x[2] = -2.0
    rp, rv = constant_refs(mpc.tuning, target)
    xs, outs = [], []
    for _ in range(int(round(duration_s / ts))):
        out = mpc.step(x, rp, rv, yaw_rad)
        x = simulate_point_mass(x, out.roll_rad, out.pitch_rad, out.thrust_n, yaw_rad, params,
                                ts, 10)
        xs.append(x.copy())
        outs.append(out)
    return np.array(xs), outs


@pytest.mark.parametrize("target", [(1.0, 0.0, -2.0), (0.0, 1.0, -2.0), (0.0, 0.0, -3.0)])
@pytest.mark.parametrize("plant", ["nominal", "mismatched"])
def test_nonlinear_point_mass_step(target, plant):
    # GIVEN the nonlinear point mass (full thrust rotation), nominal or with a slower,
    # weaker attitude loop (tau 0.26 s, K 0.85) and 3x drag, with tilt compensation on
    params = PointMassParams() if plant == "nominal" else PointMassParams(
        roll_time_constant_s=0.26, pitch_time_constant_s=0.26, roll_gain=0.85, pitch_gain=0.85,
        drag_coefficient_1_s=0.03)
    mpc = PositionMpc(paper_tuning(), params.mass_kg, params.max_thrust_n, G)
    xs, outs = run_point_mass(mpc, params, target)
    # THEN it settles on the target: 2 mm after 20 s (the linear tail is ~1e-5 m; the
    # margin covers the nonlinearity and mismatch, which vanish at hover, so no offset)
    np.testing.assert_allclose(xs[-1, 0:3], target, atol=2e-3)
    # with limits held and no fallback
    assert max(max(abs(o.roll_rad), abs(o.pitch_rad)) for o in outs) <= LIM + 1e-12
    assert all(0.0 <= o.thrust_n <= 24.0 and not o.fallback for o in outs)
    # and no large overshoot of the 1 m step (< 10 %, the paper tuning is well damped)
    axis = int(np.argmax(np.abs(np.subtract(target, (0, 0, -2)))))
    direction = np.sign(target[axis] - (0, 0, -2)[axis])
    assert np.max(direction * (xs[:, axis] - target[axis])) < 0.1


def test_nonzero_yaw_is_solved_in_heading_frame():
    # GIVEN the vehicle yawed 90 deg (nose east), a 1 m step north needs a roll (left wing
    # down, phi < 0), not a pitch
    params = PointMassParams()
    mpc = PositionMpc(paper_tuning(), 1.0, 24.0, G)
    xs, outs = run_point_mass(mpc, params, (1.0, 0.0, -2.0), yaw_rad=math.pi / 2)
    np.testing.assert_allclose(xs[-1, 0:3], (1.0, 0.0, -2.0), atol=2e-3)
    rolls = np.array([o.roll_rad for o in outs])
    pitches = np.array([o.pitch_rad for o in outs])
    assert rolls.min() < -0.1 and np.abs(pitches).max() < 1e-6


def test_yaw_reference_passes_through():
    mpc = PositionMpc(paper_tuning(), 1.0, 24.0, G)
    rp, rv = constant_refs(mpc.tuning, (0, 0, 0))
    assert mpc.step(np.zeros(8), rp, rv).yaw_rad == 0.0       # paper: psi* = 0 by default
    assert mpc.step(np.zeros(8), rp, rv, 0.0, 1.25).yaw_rad == 1.25


def test_tilt_compensation_divides_by_cosines():
    # GIVEN at rest at the reference but tilted 10 deg in roll and pitch
    mpc = PositionMpc(paper_tuning(), 1.0, 24.0, G)
    x = np.zeros(8)
    x[6] = x[7] = math.radians(10)
    out = mpc.step(x, *constant_refs(mpc.tuning, (0, 0, 0)))
    plan_thrust = mpc.last_plan()[0, 2]
    assert out.thrust_n == pytest.approx(plan_thrust / math.cos(math.radians(10)) ** 2,
                                         rel=1e-12)


# ---------------------------------------------------------------------------------------
# Hard rate limits
# ---------------------------------------------------------------------------------------
def test_paper_rate_values_as_hard_limits_are_respected():
    # GIVEN the paper's [0.3, 0.3, 0.0025] as hard per-step limits (rad, rad, m/s^2)
    tun = paper_tuning(rate_limits_as_hard_constraints=True, tilt_compensation=False)
    mpc = PositionMpc(tun, 1.0, 24.0, G)
    _, us, outs = run_linear(mpc, np.zeros(8), (1.0, 0.0, -1.0), 60)
    du = np.diff(np.vstack([[0.0, 0.0, G], us]), axis=0)   # first move vs the hover input
    # THEN every step change is within its limit (1e-8: DAQP primal tolerance 1e-9 plus
    # round-off of the clipping)
    assert np.all(np.abs(du[:, 0:2]) <= 0.3 + 1e-8)
    assert np.all(np.abs(du[:, 2]) <= 0.0025 + 1e-8)
    # and the thrust limit binds (as NOTES.md says, 0.0025 m/s^2 per step barely moves)
    assert np.abs(du[:, 2]).max() == pytest.approx(0.0025, abs=1e-8)
    assert all(o.status == "optimal" for o in outs)


def test_tight_hard_tilt_rate_limit_binds_and_still_reaches():
    tun = paper_tuning(rate_limits_as_hard_constraints=True, input_rate_values=(0.02, 0.02, 0.5),
                       tilt_compensation=False)
    mpc = PositionMpc(tun, 1.0, 24.0, G)
    xs, us, outs = run_linear(mpc, np.zeros(8), (1.0, 1.0, -1.0), 250)
    du = np.diff(np.vstack([[0.0, 0.0, G], us]), axis=0)
    assert np.all(np.abs(du) <= np.array([0.02, 0.02, 0.5]) + 1e-8)
    assert np.abs(du[:, 0:2]).max() == pytest.approx(0.02, abs=1e-8)   # it binds
    np.testing.assert_allclose(xs[-1, 0:3], (1.0, 1.0, -1.0), atol=1e-3)
    # soft (default) mode with the same numbers as weights moves faster than 0.02 rad/step
    soft = PositionMpc(dataclasses.replace(tun, rate_limits_as_hard_constraints=False),
                       1.0, 24.0, G)
    _, us_soft, _ = run_linear(soft, np.zeros(8), (1.0, 1.0, -1.0), 20)
    assert np.abs(np.diff(us_soft[:, 0:2], axis=0)).max() > 0.05


# ---------------------------------------------------------------------------------------
# Fallback
# ---------------------------------------------------------------------------------------
class ScriptedBackend(DaqpBackend):
    """Real DAQP, but answers with a scripted failure mode on chosen calls."""

    def __init__(self, script):
        super().__init__()
        self.script = list(script)

    def solve(self, gradient, lower, upper):
        mode = self.script.pop(0) if self.script else "ok"
        if mode == "fail":
            return QpResult(None, False, "iteration_limit", 500)
        if mode == "nan":
            res = super().solve(gradient, lower, upper)
            x = res.solution.copy()
            x[4] = np.nan
            return QpResult(x, True, "optimal", res.iterations)
        if mode == "raise":
            raise RuntimeError("solver crashed")
        return super().solve(gradient, lower, upper)


def assert_finite(out):
    assert all(math.isfinite(v) for v in (out.roll_rad, out.pitch_rad, out.yaw_rad,
                                          out.thrust_n, out.solve_time_s))


def test_fallback_shifts_previous_plan_then_hovers():
    n = 20
    be = ScriptedBackend(["ok"] + ["fail"] * (n + 2) + ["ok"])
    mpc = PositionMpc(paper_tuning(tilt_compensation=False), 1.0, 24.0, G, backend=be)
    rp, rv = constant_refs(mpc.tuning, (3.0, 0.0, -2.0))
    x = np.zeros(8)
    first = mpc.step(x, rp, rv)
    plan = mpc.last_plan()
    assert first.status == "optimal" and not first.fallback
    outs = [mpc.step(x, rp, rv) for _ in range(n + 2)]
    for out in outs:
        assert out.fallback and out.status == "solver:iteration_limit"
        assert_finite(out)
    # THEN failures 1..N-1 replay the previous plan shifted by one step each
    for k in range(1, n):
        np.testing.assert_allclose(output_input(outs[k - 1]), plan[k], atol=1e-12)
    # and once the plan is used up: level attitude and hover thrust
    for out in outs[n - 1:]:
        assert (out.roll_rad, out.pitch_rad) == (0.0, 0.0)
        assert out.thrust_n == pytest.approx(G)
    assert mpc.failures == n + 2 and mpc.fallbacks == n + 2 and mpc.solves == n + 3
    # and the next good solve is used again
    assert mpc.step(x, rp, rv).status == "optimal"
    assert mpc.stats["fallbacks"] == n + 2


@pytest.mark.parametrize("mode,status", [("nan", "non_finite_solution"),
                                         ("raise", "solver:exception:RuntimeError")])
def test_fallback_on_non_finite_solution_and_solver_exception(mode, status):
    be = ScriptedBackend(["ok", mode])
    mpc = PositionMpc(paper_tuning(tilt_compensation=False), 1.0, 24.0, G, backend=be)
    rp, rv = constant_refs(mpc.tuning, (3.0, 0.0, -2.0))
    mpc.step(np.zeros(8), rp, rv)
    plan = mpc.last_plan()
    out = mpc.step(np.zeros(8), rp, rv)
    assert out.fallback and out.status == status
    assert_finite(out)
    np.testing.assert_allclose(output_input(out), plan[1], atol=1e-12)
    assert mpc.failures == 1 and mpc.fallbacks == 1


def test_non_finite_state_or_reference_falls_back_to_hover_without_solving():
    mpc = PositionMpc(paper_tuning(), 1.0, 24.0, G)
    rp, rv = constant_refs(mpc.tuning, (0.0, 0.0, -2.0))
    x = np.full(8, np.nan)
    out = mpc.step(x, rp, rv)
    assert out.fallback and out.status == "non_finite_input"
    assert_finite(out)
    assert (out.roll_rad, out.pitch_rad, out.thrust_n) == (0.0, 0.0, pytest.approx(G))
    rp[3, 1] = np.inf
    assert mpc.step(np.zeros(8), rp, rv).status == "non_finite_input"
    assert mpc.solves == 0 and mpc.fallbacks == 2


def test_wrong_shapes_raise():
    mpc = PositionMpc(paper_tuning(), 1.0, 24.0, G)
    with pytest.raises(ValueError):
        mpc.step(np.zeros(8), np.zeros((5, 3)), np.zeros((5, 3)))


# ---------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------
def test_default_config_holds_paper_values():
    t = load_position_mpc_tuning()
    assert t.sample_time_s == 0.1 and t.horizon_steps == 20
    assert t.state_weights == (40, 40, 60, 80, 80, 80, 0.1, 0.1)
    assert t.input_weights == (25, 25, 8)
    assert t.input_rate_values == (0.3, 0.3, 0.0025)
    assert not t.rate_limits_as_hard_constraints
    assert t.roll_pitch_command_limit_rad == pytest.approx(math.radians(12))
    # tau and K are identified by tools/identify_attitude.py on the closed attitude loop:
    # a first-order fit of 0.1–0.2 s with a gain within 10 % of 1 is what that loop gives
    assert 0.1 <= t.roll_time_constant_s <= 0.2 and 0.1 <= t.pitch_time_constant_s <= 0.2
    assert abs(t.roll_gain - 1.0) < 0.1 and abs(t.pitch_gain - 1.0) < 0.1
    assert t.drag_coefficient_1_s == 0.01


@pytest.mark.parametrize("key,value,fragment", [
    ("input_weights", "[25, -1, 8]", "input_weights[1]"),
    ("horizon_steps", "0", "horizon_steps"),
    ("terminal_cost", "lqr", "terminal_cost"),
    ("roll_pitch_comand_limit_deg", "12", "unknown key"),
])
def test_bad_config_names_file_key_and_value(tmp_path, key, value, fragment):
    p = tmp_path / "pm.yaml"
    p.write_text(f"position_mpc:\n  {key}: {value}\n")
    with pytest.raises(ConfigError) as err:
        load_position_mpc_tuning(p)
    assert str(p) in str(err.value) and fragment in str(err.value)


def test_programmatic_tuning_is_validated_too():
    with pytest.raises(ConfigError):
        PositionMpcTuning(roll_time_constant_s=-0.1)
    with pytest.raises(ConfigError):
        PositionMpcTuning(rate_limits_as_hard_constraints=True, input_rate_values=(0.3, 0.3, 0.0))


def test_riccati_terminal_weight_is_a_fixed_point():
    tun = paper_tuning()
    qp = build_condensed_qp(tun, G)
    a, b, _ = discretise_position_model(tun, G)
    q, r, p = np.diag(tun.state_weights), np.diag(tun.input_weights), qp.terminal_weight
    rhs = q + a.T @ p @ a - a.T @ p @ b @ np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    # round-off of entries up to ~900: 1e-12 of the largest (near-zero entries have no
    # meaningful relative error)
    np.testing.assert_allclose(p, rhs, rtol=0, atol=1e-12 * np.abs(p).max())


def test_bench_returns_finite_percentiles():
    res = bench_position_mpc(n_ticks=30)
    assert set(res) == {"p50_us", "p99_us"}
    assert 0 < res["p50_us"] <= res["p99_us"] < 1e6
