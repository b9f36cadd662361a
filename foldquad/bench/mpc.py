"""Benchmark of the MPCs: attitude MPC per backend vs an exact reference and vs CVXPY.

One run measures, on this machine:

* the attitude MPC's time per tick (the whole :meth:`AttitudeMpc.step`: gradient and
  bound update, solve, output) for each backend over a closed loop on the linear model
  (the MPC's own discretised model per formation, true torque state, seeded measurement
  noise, position-MPC-like attitude setpoints with a 180 deg heading change, a formation
  switch X -> H -> Y -> T every 7.5 s), and the largest deviation of the applied torque
  from the exact optimum of the same QP (:func:`~firmware_model.control.qp_backends.exact_qp_solution`,
  KKT-certified, computed outside the timed region);
* the same condensed QP written in CVXPY with Parameters (x0, reference, previous input)
  and re-solved with CLARABEL at tight tolerances (1e-12) on every 5th tick of the same
  run (the naive baseline), timing ``Problem.solve`` only;
* the position MPC's figures from :func:`foldquad.bench.position.bench_position_mpc`.

``foldquad bench mpc [--json]`` calls :func:`run_bench`; ``python -m foldquad.bench.mpc``
does the same. Timings are wall-clock on a shared machine: noisy, run when load is light.
"""

from __future__ import annotations

import gc
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from firmware_model.control.attitude_mpc import (
    PAPER_FORMATION_INERTIAS_KGM2,
    AttitudeMpc,
    AttitudeMpcTuning,
    build_condensed_attitude_qp,
    load_attitude_mpc_tuning,
    wrap_angle,
)
from firmware_model.control.qp_backends import exact_qp_solution, make_backend_factory

#: Targets of the issue (reported next to the measurements).
TARGET_P99_US = 100.0
TARGET_ERR_NM = 1e-6
TARGET_SPEEDUP = 50.0

_FORMATION_CYCLE = ("X", "H", "Y", "T")


def _percentiles(us: np.ndarray) -> dict[str, float]:
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(np.max(us))}


#: Control ticks of the bench's formation change (0.25 s at 100 Hz).
MORPH_BUMP_TICKS = 25


def morph_bump_nm(ticks: np.ndarray) -> np.ndarray:
    """A 0.25 s change's lag torque on pitch per tick after its command, N·m: the smoothstep's speed
    ``6 p (1 - p)`` scaled to a 0.09 N·m peak (the hover's Y -> T at 0.25 s asks 0.17)."""
    p = np.clip((np.asarray(ticks, dtype=float) + 0.5) / MORPH_BUMP_TICKS, 0.0, 1.0)
    return 0.06 * 6.0 * p * (1.0 - p)


def attitude_closed_loop(tuning: AttitudeMpcTuning, backend: str, n_ticks: int, seed: int = 0,
                         switch_every_ticks: int = 750, angle_noise_rad: float = 0.005,
                         rate_noise_rad_s: float = 0.02, check_exact: bool = True,
                         torque_disturbance_nm: np.ndarray | None = None,
                         morph_offsets: bool = False) -> dict:
    """Fly the attitude MPC on its own linear model and time every ``step``.

    The reference imitates the position MPC's output: roll/pitch setpoints updated at
    10 Hz by a random walk (0.01 rad per update) inside +-12 deg, a jump to a random
    setpoint inside +-12 deg every 5 s (a waypoint turn), and a yaw setpoint of 0 except a
    180 deg heading change (to pi - 0.02) over the second third of the run. The measured
    yaw is wrapped to [-pi, pi), so the wrap is crossed while flying at that heading.

    Parameters
    ----------
    tuning : AttitudeMpcTuning
    backend : str
        ``"daqp"`` or ``"osqp"``.
    n_ticks : int
        Control ticks (0.01 s each with the paper tuning).
    seed : int
        Seed of the noise and reference generator (same sequence for every backend).
    switch_every_ticks : int
        Formation-switch period, ticks (cycle X, H, Y, T).
    angle_noise_rad, rate_noise_rad_s : float
        Standard deviations of the measurement noise.
    check_exact : bool
        Compute the exact reference solution of every solved QP (outside the timing).
    torque_disturbance_nm : ndarray (3,), optional
        ``default``'s offset-free attitude: a constant external torque acts on the model and is
        fed to ``AttitudeMpc.step`` (the shifted QP; the exact check is made in its coordinates).
    morph_offsets : bool
        ``default``'s morphing preview: with every formation switch a change's lag torque
        (:func:`morph_bump_nm`, 0.09 N·m peak on pitch over 0.25 s) acts on the model and the MPC
        is given it over its horizon (``input_offsets_nm``; the exact check solves the same QP).

    Returns
    -------
    dict
        ``step_us`` (ndarray, n_ticks), ``max_abs_err_nm`` (float, nan if unchecked),
        ``uncertified`` (int), ``stats`` (the MPC counters) and ``records``: per tick
        ``(formation, x0 (9), wrapped reference (3), previous input (3), torque (3))``,
        the data the CVXPY baseline re-solves.
    """
    mpc = AttitudeMpc(tuning, PAPER_FORMATION_INERTIAS_KGM2, backend=backend)
    hp = tuning.prediction_horizon_steps
    if morph_offsets:
        mpc.prepare_input_offsets()
    rng = np.random.default_rng(seed)
    sigma = np.array([angle_noise_rad] * 3 + [rate_noise_rad_s] * 3)
    tilt_max = math.radians(12.0)
    x = np.zeros(9)
    ref = np.zeros(3)
    u_prev = np.zeros(3)
    step_us = np.empty(n_ticks)
    worst = 0.0
    uncertified = 0
    records = []
    clock = time.perf_counter
    gc.collect()
    for k in range(n_ticks):
        if k % switch_every_ticks == 0:
            mpc.select_formation(_FORMATION_CYCLE[(k // switch_every_ticks) % 4])
        if k % 500 == 250:
            ref[:2] = rng.uniform(-tilt_max, tilt_max, 2)
        elif k % 10 == 0:
            ref[:2] = np.clip(ref[:2] + 0.01 * rng.standard_normal(2), -tilt_max, tilt_max)
        ref[2] = math.pi - 0.02 if n_ticks // 3 <= k < 2 * n_ticks // 3 else 0.0
        meas = x[:6] + sigma * rng.standard_normal(6)
        meas[2] = wrap_angle(meas[2])
        tau_est = mpc.torque_estimate_nm
        since = k % switch_every_ticks
        offsets = None
        if morph_offsets and since < MORPH_BUMP_TICKS + hp:
            offsets = np.zeros((hp, 3))
            offsets[:, 1] = morph_bump_nm(since + np.arange(hp))
        t0 = clock()
        out = mpc.step(meas[:3], meas[3:6], ref, torque_disturbance_nm=torque_disturbance_nm,
                       input_offsets_nm=offsets)
        step_us[k] = (clock() - t0) * 1e6
        if check_exact and not out.fallback:
            plan = mpc.last_plan()
            shift = np.zeros(3) if torque_disturbance_nm is None else torque_disturbance_nm
            sol = exact_qp_solution(mpc.last_qp_problem(), (plan + shift).ravel())
            if sol.certified:
                worst = max(worst, float(np.max(np.abs(sol.solution[:3] - shift - out.torque_nm))))
            else:
                uncertified += 1
        psi = meas[2]
        ref_wrapped = ref.copy()
        ref_wrapped[2] = psi + (ref[2] - psi + math.pi) % (2 * math.pi) - math.pi
        records.append((mpc.formation, np.concatenate([meas, tau_est]), ref_wrapped,
                        u_prev.copy(), out.torque_nm))
        u_prev = out.torque_nm
        u_model = out.torque_nm if torque_disturbance_nm is None else out.torque_nm + torque_disturbance_nm
        if offsets is not None:
            u_model = u_model + offsets[0]
        x = mpc.active_qp.a @ x + mpc.active_qp.b @ u_model     # tau + d through the lag = the shifted torque
    return {"step_us": step_us, "max_abs_err_nm": worst if check_exact else math.nan,
            "uncertified": uncertified, "stats": mpc.stats, "records": records}


class CvxpyAttitudeBaseline:
    """The same condensed QP per formation as a CVXPY Parameter problem (naive baseline).

    Parameters ``x0`` (9), ``reference`` (3) and ``previous_input`` (3); the gradient
    ``F [x0; r]`` is an expression of the Parameters, so CVXPY's canonicalisation runs its
    parameter map each solve, as a user of CVXPY would have it.

    Parameters
    ----------
    tuning : AttitudeMpcTuning
    solver : str
        CVXPY solver name (default CLARABEL, interior point, tight tolerances).
    """

    def __init__(self, tuning: AttitudeMpcTuning, solver: str = "CLARABEL") -> None:
        import cvxpy as cp  # optional dependency (the `bench` extra)

        self._cp = cp
        self.solver = solver
        nv = 3 * tuning.control_horizon_steps
        lim = np.tile(tuning.torque_limit_nm, tuning.control_horizon_steps)
        rate = np.tile(tuning.torque_rate_limit_nm, tuning.control_horizon_steps)
        diff = np.eye(nv) - np.eye(nv, k=-3)
        e0 = np.zeros((nv, 3))
        e0[:3] = np.eye(3)
        self._problems = {}
        for name, inertia in PAPER_FORMATION_INERTIAS_KGM2.items():
            qp = build_condensed_attitude_qp(tuning, inertia)
            chol = np.linalg.cholesky(np.array(qp.hessian))
            u = cp.Variable(nv)
            x0 = cp.Parameter(9)
            r = cp.Parameter(3)
            up = cp.Parameter(3)
            fmap = np.array(qp.gradient_map)
            grad = fmap[:, :9] @ x0 + fmap[:, 9:] @ r
            obj = cp.Minimize(0.5 * cp.sum_squares(chol.T @ u) + grad @ u)
            rows = diff @ u - e0 @ up
            cons = [u <= lim, u >= -lim, rows <= rate, rows >= -rate]
            prob = cp.Problem(obj, cons)
            self._problems[name] = (prob, u, x0, r, up)

    def solve(self, formation: str, x0: np.ndarray, reference: np.ndarray,
              previous_input: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Solve one tick; return (first move (3) or None, ``Problem.solve`` wall time s)."""
        prob, u, px0, pr, pup = self._problems[formation]
        px0.value = x0
        pr.value = reference
        pup.value = previous_input
        t0 = time.perf_counter()
        if self.solver == "CLARABEL":
            # Tight: at 1e-10 its worst input error on this QP was 3e-6 N·m, at 1e-12 ~6e-8.
            prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                       tol_feas=1e-12, tol_ktratio=1e-10)
        else:
            prob.solve(solver=self.solver)
        dt = time.perf_counter() - t0
        return (None if u.value is None else np.asarray(u.value[:3], dtype=float)), dt


def _position_figures() -> tuple[dict[str, float | None], str | None]:
    try:
        from foldquad.bench.position import bench_position_mpc
    except ImportError as exc:  # another helper's module; the lead connects it
        return {"p50_us": None, "p99_us": None}, f"position bench missing: {exc}"
    res = bench_position_mpc()
    return {"p50_us": float(res["p50_us"]), "p99_us": float(res["p99_us"])}, None


def _lpv_rebuild_us(tuning: AttitudeMpcTuning, backend: str, n: int = 20) -> float:
    """Median time to condense one new model and set its solver up (LPV rebuild), µs."""
    factory = make_backend_factory(backend)
    times = []
    inertia = np.array(PAPER_FORMATION_INERTIAS_KGM2["X"])
    for i in range(n):
        t0 = time.perf_counter()
        qp = build_condensed_attitude_qp(tuning, inertia * (1.0 + 0.01 * i))
        b = factory()
        nv = qp.hessian.shape[0]
        lo = -np.ones(nv + qp.constraint_matrix.shape[0])
        b.setup(qp.hessian, qp.constraint_matrix, lo, -lo)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def run_bench(json_output: bool = False, n_ticks: int = 3000, seed: int = 0,
              cvxpy_stride: int = 5, backends: Sequence[str] = ("daqp", "osqp"),
              tuning: AttitudeMpcTuning | None = None) -> dict:
    """Run the whole benchmark once and print it (a table, or one JSON line).

    Parameters
    ----------
    json_output : bool
        Print exactly ``{"attitude": {...}, "attitude_backends": {...},
        "cvxpy_baseline": {...}, "position": {...}}`` instead of the table.
    n_ticks : int
        Attitude closed-loop ticks per backend (3000 = 30 s, four formation switches).
    seed : int
    cvxpy_stride : int
        CVXPY re-solves every ``cvxpy_stride``-th tick of the default backend's run.
    backends : sequence of str
    tuning : AttitudeMpcTuning, optional
        Default: ``configs/tuning/attitude_mpc.yaml``; its ``backend`` is the headline one.

    Returns
    -------
    dict
        The same structure as the JSON output.
    """
    tuning = tuning if tuning is not None else load_attitude_mpc_tuning()
    default = tuning.backend
    order = [default] + [b for b in backends if b != default]
    runs = {}
    per_backend = {}
    for name in order:
        run = attitude_closed_loop(replace(tuning, backend=name), name, n_ticks, seed)
        runs[name] = run
        per_backend[name] = {"backend": name, **_percentiles(run["step_us"]),
                             "max_abs_err_nm": run["max_abs_err_nm"]}
    cvx_us = []
    cvx_err = 0.0
    cvx_failed = 0
    cvx_note = None
    try:
        baseline = CvxpyAttitudeBaseline(tuning)
    except ImportError as exc:
        baseline = None
        cvx_note = f"cvxpy missing: {exc}"
    if baseline is not None:
        for formation, x0, ref, u_prev, u_applied in runs[default]["records"][::cvxpy_stride]:
            u, dt = baseline.solve(formation, x0, ref, u_prev)
            cvx_us.append(dt * 1e6)
            if u is None:
                cvx_failed += 1
            else:
                cvx_err = max(cvx_err, float(np.max(np.abs(u - u_applied))))
    cvx = ({"p50_us": float(np.percentile(cvx_us, 50)), "p99_us": float(np.percentile(cvx_us, 99))}
           if cvx_us else {"p50_us": None, "p99_us": None})
    position, pos_note = _position_figures()
    # the controllers: paper = the run above; default feeds the torque observer's estimate
    # (here a constant 0.02 / -0.015 / 0.005 N m acting on the model) to the same QP
    d_run = attitude_closed_loop(replace(tuning, backend=default), default, n_ticks, seed,
                                 torque_disturbance_nm=np.array([0.02, -0.015, 0.005]))
    # ... and the morphing preview's offsets over the horizon after every formation switch
    m_run = attitude_closed_loop(replace(tuning, backend=default), default, n_ticks, seed,
                                 torque_disturbance_nm=np.array([0.02, -0.015, 0.005]), morph_offsets=True)
    controllers = {"paper": per_backend[default],
                   "default": {"backend": default, **_percentiles(d_run["step_us"]),
                               "max_abs_err_nm": d_run["max_abs_err_nm"]},
                   "default_morph": {"backend": default, **_percentiles(m_run["step_us"]),
                                     "max_abs_err_nm": m_run["max_abs_err_nm"]}}
    for name in ("default", "default_morph"):
        controllers[name]["p99_vs_paper"] = controllers[name]["p99_us"] / per_backend[default]["p99_us"]
    result = {"attitude": per_backend[default], "attitude_backends": per_backend,
              "cvxpy_baseline": cvx, "position": position, "controllers": controllers}
    if json_output:
        for note in (cvx_note, pos_note):
            if note:
                print(note, file=sys.stderr)
        print(json.dumps(result))
        return result

    print(f"attitude MPC: Np {tuning.prediction_horizon_steps}, Nc {tuning.control_horizon_steps} "
          f"({3 * tuning.control_horizon_steps} QP variables), {n_ticks} closed-loop ticks on the "
          f"linear model, formation switch every 7.5 s, 10 Hz setpoints, noisy states")
    print(f"  time per tick = whole AttitudeMpc.step (gradient + bounds update + solve + output)")
    print(f"  {'backend':<10}{'p50 us':>9}{'p99 us':>9}{'max us':>9}{'max|u-u*| N.m':>16}"
          f"{'fallbacks':>11}{'uncertified':>13}")
    for name in order:
        r, st = per_backend[name], runs[name]["stats"]
        print(f"  {name:<10}{r['p50_us']:>9.1f}{r['p99_us']:>9.1f}{r['max_us']:>9.1f}"
              f"{r['max_abs_err_nm']:>16.2e}{st['fallbacks']:>11d}{runs[name]['uncertified']:>13d}")
    if cvx_us:
        print(f"  cvxpy/CLARABEL (Problem.solve only, {len(cvx_us)} ticks of the {default} run): "
              f"p50 {cvx['p50_us']:.0f} us, p99 {cvx['p99_us']:.0f} us, "
              f"max|u - u_{default}| {cvx_err:.1e} N.m, failed {cvx_failed}")
        for name in order:
            r = per_backend[name]
            print(f"  speed-up of {name} vs CVXPY: p50 {cvx['p50_us'] / r['p50_us']:.0f}x, "
                  f"p99 {cvx['p99_us'] / r['p99_us']:.0f}x")
    else:
        print(f"  CVXPY baseline not run ({cvx_note})")
    cd = controllers["default"]
    print(f"  per controller ({default}, same run length and seed): paper p50 {controllers['paper']['p50_us']:.1f} "
          f"p99 {controllers['paper']['p99_us']:.1f} us; default (torque disturbance fed) p50 {cd['p50_us']:.1f} "
          f"p99 {cd['p99_us']:.1f} us, max|u-u*| {cd['max_abs_err_nm']:.1e} N.m; default/paper p99 "
          f"{cd['p99_vs_paper']:.2f} (target <= 1.5)")
    cm = controllers["default_morph"]
    print(f"  default with the morphing preview's offsets (a 0.25 s change's lag torque after every switch): "
          f"p50 {cm['p50_us']:.1f} p99 {cm['p99_us']:.1f} us, max|u-u*| {cm['max_abs_err_nm']:.1e} N.m; "
          f"/paper p99 {cm['p99_vs_paper']:.2f}")
    print(f"  LPV model rebuild (condense + solver setup, {default}): "
          f"{_lpv_rebuild_us(tuning, default):.0f} us median")
    if position["p50_us"] is None:
        print(f"position MPC: {pos_note}")
    else:
        print(f"position MPC (bench_position_mpc): p50 {position['p50_us']:.1f} us, "
              f"p99 {position['p99_us']:.1f} us")
    head = per_backend[default]
    ok_p99 = head["p99_us"] <= TARGET_P99_US
    ok_err = head["max_abs_err_nm"] <= TARGET_ERR_NM
    ok_cvx = bool(cvx_us) and cvx["p50_us"] / head["p50_us"] >= TARGET_SPEEDUP
    print(f"targets ({default}): p99 <= {TARGET_P99_US:.0f} us {'met' if ok_p99 else 'MISSED'}; "
          f"error <= {TARGET_ERR_NM:.0e} N.m {'met' if ok_err else 'MISSED'}; "
          f">= {TARGET_SPEEDUP:.0f}x faster than CVXPY (p50) {'met' if ok_cvx else 'MISSED'}")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m foldquad.bench.mpc [--json] [--ticks N]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    json_output = "--json" in args
    n_ticks = 3000
    if "--ticks" in args:
        i = args.index("--ticks")
        n_ticks = int(args[i + 1])
    run_bench(json_output=json_output, n_ticks=n_ticks)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
