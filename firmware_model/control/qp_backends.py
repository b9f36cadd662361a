"""Dense QP backends for the condensed MPC problems, and an exact reference solution.

All backends solve the same problem, in DAQP's "stacked" convention::

    minimise    0.5 x' H x + f' x
    subject to  lower[:n]  <=   x   <= upper[:n]          (simple bounds, n = len(x))
                lower[n:]  <=  C x  <= upper[n:]          (general rows, C is (m, n))

``H`` and ``C`` are fixed at :meth:`QpBackend.setup`; each :meth:`QpBackend.solve` only
changes ``f`` and the bounds, so no backend refactorises online. A backend never raises
for a numerical failure: it returns a :class:`QpResult` with ``optimal=False`` and a
status text, and the caller decides the fallback.

:func:`exact_qp_solution` is the independent reference used by the tests and the
benchmark: it solves the KKT system of a working set exactly (dense linear algebra) and
returns a *certificate* (primal feasibility, stationarity and multiplier signs all hold
to round-off) rather than trusting any solver's status.
"""

from __future__ import annotations

import dataclasses
import io
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class QpResult:
    """Outcome of one backend solve.

    Attributes
    ----------
    solution : ndarray, shape (n,) or None
        Primal solution (``None`` when the solver returned nothing usable).
    optimal : bool
        True only when the solver reports an optimal (and, for OSQP, solved) status.
    status : str
        Solver status text, e.g. ``"optimal"``, ``"iteration_limit"``.
    iterations : int or None
        Solver iterations, when reported.
    """

    solution: np.ndarray | None
    optimal: bool
    status: str
    iterations: int | None = None


class QpBackend(Protocol):
    """What an MPC needs from a QP solver (tests inject failing implementations).

    ``setup`` is called once per QP (one instance per formation / model) with the fixed
    matrices; ``solve`` once per control tick. Bounds follow the stacked convention of the
    module docstring.
    """

    name: str

    def setup(self, hessian: np.ndarray, constraint_matrix: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> None: ...

    def solve(self, gradient: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult: ...


#: A backend factory: called once for every QP that is built (each formation, each LPV
#: rebuild), so that every QP keeps its own factorisation and warm start.
BackendFactory = Callable[[], QpBackend]


class DaqpBackend:
    """DAQP (dense dual active-set) workspace set up once; ``solve`` updates ``f`` and bounds.

    DAQP keeps the previous active set between ``update``/``solve`` calls (the warm
    start). Exit flag 1 is the only status accepted as optimal. Given its active set the
    solution is exact up to round-off, so accuracy does not depend on tolerances except
    the primal feasibility tolerance, set tight here because the general rows are not
    clipped afterwards.

    Parameters
    ----------
    max_iterations : int
        Active-set iteration limit (a hit is reported as ``iteration_limit``).
    primal_tolerance : float
        Constraint violation DAQP accepts, in the units of the constraint rows.
    """

    name = "daqp"

    _FLAGS = {1: "optimal", 2: "soft_optimal", -1: "infeasible", -2: "cycling",
              -3: "unbounded", -4: "iteration_limit", -5: "nonconvex",
              -6: "overdetermined_initial_active_set"}

    def __init__(self, max_iterations: int = 1000, primal_tolerance: float = 1e-10) -> None:
        import daqp  # lazy: the module imports (docs, config checks) without the solver

        self._daqp = daqp
        self._max_iterations = int(max_iterations)
        self._primal_tolerance = float(primal_tolerance)
        self._model: Any = None

    def setup(self, hessian: np.ndarray, constraint_matrix: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> None:
        n = hessian.shape[0]
        self._model = self._daqp.Model()
        # DAQP's interface takes writable, C-ordered float64 buffers: hand it private copies
        # (the caller's arrays may be read-only views). It holds its own references to them
        # and copies the data it solves with at setup/update, so neither they nor the caller's
        # arrays need to outlive this call (tests/test_qp_backends.py shows both).
        flag, _ = self._model.setup(np.array(hessian, dtype=float, order="C"), np.zeros(n),
                                    np.array(constraint_matrix, dtype=float, order="C"),
                                    np.array(upper, dtype=float), np.array(lower, dtype=float),
                                    np.zeros(lower.shape[0], dtype=np.int32))
        if flag < 0:
            # Build time only (start-up or an LPV rebuild outside the solve).
            raise RuntimeError(f"DAQP setup failed with exit flag {flag}")
        settings = self._model.settings
        settings["iter_limit"] = self._max_iterations
        settings["primal_tol"] = self._primal_tolerance
        self._model.settings = settings

    def solve(self, gradient: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        if self._model is None:
            return QpResult(None, False, "not_set_up")
        self._model.update(f=gradient, bupper=upper, blower=lower)
        x, _, flag, info = self._model.solve()
        flag = int(flag)
        return QpResult(np.asarray(x, dtype=float), flag == 1,
                        self._FLAGS.get(flag, f"exit_flag_{flag}"),
                        int(info.get("iterations", -1)))


class _Discard(io.TextIOBase):
    """A text stream that swallows everything written to it."""

    def write(self, text: str) -> int:
        return len(text)


class _StdoutSilencer:
    """Context manager that points ``sys.stdout`` at a discarding stream for its duration.

    OSQP 1.1 prints "Polishing not needed - no active set detected at optimal point" on
    every polished solve whose optimum has no active constraint, whatever ``verbose``
    says; at 100 Hz that floods the controller's stdout and would corrupt
    ``foldquad bench mpc --json``. Its Python bindings print through ``sys.stdout``
    (``PySys_WriteStdout``, measured), so swapping the object is enough (~0.1 us, no
    system call). Output from other threads during the window is lost: acceptable for
    the non-default OSQP backend, and the reason it is a setting.
    """

    def __init__(self) -> None:
        self._discard = _Discard()
        self._saved: Any = None

    def __enter__(self) -> None:
        self._saved = sys.stdout
        sys.stdout = self._discard

    def __exit__(self, *exc: object) -> None:
        sys.stdout = self._saved
        self._saved = None


class OsqpBackend:
    """OSQP 1.x (ADMM) set up once; ``solve`` calls ``update(q=, l=, u=)`` (no refactorisation).

    The attitude Hessian is ill-conditioned (cond ~ 4e4 with the paper tuning), so
    OSQP's default tolerances return inputs off by a sizeable fraction of the rate limit.
    Tight ``eps`` plus solution polishing (an exact solve on the guessed active set) is
    needed for 1e-6 N·m; a polish that fails is accepted (the ADMM iterate met ``eps``)
    but counted in :attr:`unpolished`. A polish skipped because no constraint is active is
    not a failure (the unconstrained optimum only depends on ``eps``).

    Parameters
    ----------
    eps_abs, eps_rel : float
        ADMM absolute and relative tolerances.
    max_iterations : int
        ADMM iteration limit (a hit is not optimal).
    polish_refine_iterations : int
        Iterative-refinement steps of the polish.
    silence_output : bool
        Swallow OSQP's unconditional polish message (see :class:`_StdoutSilencer`).
    """

    name = "osqp"

    def __init__(self, eps_abs: float = 1e-10, eps_rel: float = 1e-10,
                 max_iterations: int = 20000, polish_refine_iterations: int = 5,
                 silence_output: bool = True) -> None:
        import osqp  # lazy, as DaqpBackend
        from scipy import sparse  # osqp's own dependency, only to hand it sparse matrices

        self._osqp = osqp
        self._sparse = sparse
        self._settings = dict(eps_abs=float(eps_abs), eps_rel=float(eps_rel),
                              max_iter=int(max_iterations), polishing=True,
                              polish_refine_iter=int(polish_refine_iterations),
                              warm_starting=True, verbose=False)
        self._solver: Any = None
        self._n = 0
        self._silencer = _StdoutSilencer() if silence_output else None
        self.unpolished = 0

    def setup(self, hessian: np.ndarray, constraint_matrix: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> None:
        sp = self._sparse
        n = hessian.shape[0]
        self._n = n
        p = sp.triu(sp.csc_matrix(hessian), format="csc")
        a = sp.vstack([sp.identity(n, format="csc"), sp.csc_matrix(constraint_matrix)],
                      format="csc")
        self._solver = self._osqp.OSQP()
        self._solver.setup(p, np.zeros(n), a, np.asarray(lower, dtype=float),
                           np.asarray(upper, dtype=float), **self._settings)

    def solve(self, gradient: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        if self._solver is None:
            return QpResult(None, False, "not_set_up")
        self._solver.update(q=gradient, l=lower, u=upper)
        if self._silencer is not None:
            with self._silencer:
                res = self._solver.solve(raise_error=False)
        else:
            res = self._solver.solve(raise_error=False)
        info = res.info
        optimal = int(info.status_val) == 1   # OSQP_SOLVED; "solved inaccurate" is not enough
        # status_polish: 1 success, 2 no active set (nothing to polish), < 0 failed.
        if optimal and int(info.status_polish) < 0:
            self.unpolished += 1
        x = None if res.x is None else np.asarray(res.x, dtype=float)
        return QpResult(x, optimal, "optimal" if optimal else str(info.status).replace(" ", "_"),
                        int(info.iter))


def make_backend_factory(name: str, *, max_iterations: int = 1000,
                         osqp_eps_abs: float = 1e-10, osqp_eps_rel: float = 1e-10,
                         osqp_max_iterations: int = 20000) -> BackendFactory:
    """Factory of a named backend (``"daqp"`` or ``"osqp"``).

    Raises
    ------
    ValueError
        For an unknown name.
    """
    if name == "daqp":
        return lambda: DaqpBackend(max_iterations)
    if name == "osqp":
        return lambda: OsqpBackend(osqp_eps_abs, osqp_eps_rel, osqp_max_iterations)
    raise ValueError(f"unknown QP backend {name!r} (known: daqp, osqp)")


# ---------------------------------------------------------------------------------------
# Exact reference
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QpProblem:
    """One QP instance in the stacked convention (a copy of what a backend was given).

    Attributes
    ----------
    hessian : ndarray, shape (n, n)
    gradient : ndarray, shape (n,)
    constraint_matrix : ndarray, shape (m, n)
    lower, upper : ndarray, shape (n + m,)
    """

    hessian: np.ndarray
    gradient: np.ndarray
    constraint_matrix: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


@dataclass(frozen=True)
class ReferenceSolution:
    """Result of :func:`exact_qp_solution`.

    Attributes
    ----------
    solution : ndarray, shape (n,)
    certified : bool
        KKT conditions hold: primal violation <= ``primal_tol``, multiplier signs within
        ``dual_tol`` (relative), stationarity residual at round-off.
    active_rows : tuple of int
        Stacked row indices (0..n+m-1) of the final working set.
    iterations : int
        Working-set changes made.
    max_primal_violation : float
        Largest bound violation of the returned point, in row units.
    stationarity_residual : float
        ``|H x + f + M_W' lambda|_inf`` (should be round-off).
    """

    solution: np.ndarray
    certified: bool
    active_rows: tuple[int, ...]
    iterations: int
    max_primal_violation: float
    stationarity_residual: float


def exact_qp_solution(problem: QpProblem, guess: np.ndarray | None = None, *,
                      primal_tol: float = 1e-12, dual_tol: float = 1e-12,
                      guess_tol: float = 1e-7, max_iterations: int = 1000) -> ReferenceSolution:
    """Exact solution of a strictly convex QP, with a KKT certificate.

    Two stages, both ending in the same check:

    1. If ``guess`` is given, the rows it nearly activates (within ``guess_tol``) are
       taken as the working set and its equality-constrained KKT system is solved
       exactly (dense, with iterative refinement). This is only a fast path.
    2. Otherwise, or if stage 1 does not certify, the Goldfarb-Idnani dual active-set
       method (finite for a positive-definite Hessian, needs no feasible start) finds
       the optimal active set from scratch, and its KKT system is solved the same way.

    The returned point is *certified* when it satisfies the KKT conditions: primal
    feasibility within ``primal_tol``, multipliers of the right sign within ``dual_tol``
    (relative to ``max(1, |f|_inf)``) and stationarity by construction. For a
    positive-definite Hessian that point is the unique optimum, so the result does not
    depend on the solver that produced ``guess``.

    Parameters
    ----------
    problem : QpProblem
    guess : ndarray, shape (n,), optional
        A solver's solution, used to seed stage 1.
    primal_tol : float
        Accepted bound violation, row units (N·m for the attitude QP's input rows).
    dual_tol : float
        Accepted wrong-sign multiplier, relative.
    guess_tol : float
        Distance to a bound under which a row of ``guess`` is taken as active.
    max_iterations : int
        Goldfarb-Idnani iteration limit.

    Returns
    -------
    ReferenceSolution
    """
    h = np.asarray(problem.hessian, dtype=float)
    f = np.asarray(problem.gradient, dtype=float)
    n = h.shape[0]
    rows = np.vstack([np.eye(n),
                      np.asarray(problem.constraint_matrix, dtype=float).reshape(-1, n)])
    lo = np.asarray(problem.lower, dtype=float)
    hi = np.asarray(problem.upper, dtype=float)
    dtol = dual_tol * max(1.0, float(np.max(np.abs(f))) if f.size else 1.0)
    iterations = 0
    if guess is not None and np.all(np.isfinite(guess)):
        v = rows @ np.asarray(guess, dtype=float)
        work = {i: (1 if hi[i] - v[i] <= guess_tol else -1) for i in range(rows.shape[0])
                if hi[i] - v[i] <= guess_tol or v[i] - lo[i] <= guess_tol}
        ref = _certify(h, f, rows, lo, hi, work, primal_tol, dtol, 0)
        if ref.certified:
            return ref
    work, iterations, feasible = _goldfarb_idnani(h, f, rows, lo, hi, primal_tol,
                                                  max_iterations)
    ref = _certify(h, f, rows, lo, hi, work, primal_tol, dtol, iterations)
    return ref if feasible else dataclasses.replace(ref, certified=False)


def _certify(h: np.ndarray, f: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray,
             work: dict[int, int], primal_tol: float, dtol: float, iterations: int
             ) -> ReferenceSolution:
    """Solve the KKT system of the working set ``work`` and check the KKT conditions."""
    idx = sorted(work)
    x, lam = _solve_kkt(h, f, rows, lo, hi, idx, work)
    # Multiplier sign: lambda >= 0 at an upper bound, <= 0 at a lower bound.
    sign_ok = all(lam[k] * work[i] >= -dtol for k, i in enumerate(idx))
    grad = h @ x + f
    if idx:
        grad = grad + rows[idx].T @ lam
    v = rows @ x
    max_viol = float(max(np.max(v - hi), np.max(lo - v), 0.0)) if v.size else 0.0
    return ReferenceSolution(x, bool(sign_ok and max_viol <= primal_tol), tuple(idx),
                             iterations, max_viol,
                             float(np.max(np.abs(grad))) if x.size else 0.0)


def _goldfarb_idnani(h: np.ndarray, f: np.ndarray, rows: np.ndarray, lo: np.ndarray,
                     hi: np.ndarray, primal_tol: float, max_iterations: int
                     ) -> tuple[dict[int, int], int, bool]:
    """Optimal active set by the Goldfarb-Idnani (1983) dual method.

    Each stacked row gives two one-sided constraints ``c' x >= b``: ``row x >= lo`` and
    ``-row x >= -hi``. Starting from the unconstrained minimum, the most violated
    constraint is added; partial steps drop constraints whose multiplier would turn
    negative. Plain dense algebra (inverse of ``H`` once, small solves per step): this is
    a reference, not a real-time solver.

    Returns
    -------
    work : dict
        Stacked row index -> +1 (upper bound active) or -1 (lower bound active).
    iterations : int
    feasible : bool
        False if the QP is infeasible or the iteration limit was hit.
    """
    n = h.shape[0]
    big = 1e20     # bounds beyond this are treated as absent
    cols, rhs, tags = [], [], []
    for i in range(rows.shape[0]):
        if lo[i] > -big:
            cols.append(rows[i])
            rhs.append(lo[i])
            tags.append((i, -1))
        if hi[i] < big:
            cols.append(-rows[i])
            rhs.append(-hi[i])
            tags.append((i, 1))
    c = np.array(cols).T if cols else np.zeros((n, 0))
    b = np.array(rhs)
    hinv = np.linalg.inv(h)
    hinv = 0.5 * (hinv + hinv.T)
    x = -hinv @ f
    active: list[int] = []
    u = np.zeros(0)
    it = 0
    while it < max_iterations:
        s = c.T @ x - b
        if not s.size or float(np.min(s)) >= -primal_tol:
            return {tags[j][0]: tags[j][1] for j in active}, it, True
        p = int(np.argmin(s))
        up = np.append(u, 0.0)
        npv = c[:, p]
        scale_p = float(npv @ hinv @ npv)
        while True:
            it += 1
            if it > max_iterations:
                return {tags[j][0]: tags[j][1] for j in active}, it, False
            if active:
                na = c[:, active]
                hna = hinv @ na
                nstar = np.linalg.solve(na.T @ hna, hna.T)   # (q, n)
                r = nstar @ npv
                z = hinv @ npv - hna @ r
            else:
                r = np.zeros(0)
                z = hinv @ npv
            # Partial (dual) step: largest step keeping the active multipliers >= 0.
            t1, k = np.inf, -1
            for j, rj in enumerate(r):
                if rj > 1e-14 and up[j] / rj < t1:
                    t1, k = up[j] / rj, j
            zn = float(z @ npv)
            sp_val = float(npv @ x - b[p])
            t2 = -sp_val / zn if zn > 1e-12 * max(scale_p, 1e-300) else np.inf
            if not np.isfinite(t1) and not np.isfinite(t2):
                return {tags[j][0]: tags[j][1] for j in active}, it, False   # infeasible
            if not np.isfinite(t2):
                up[:-1] -= t1 * r
                up[-1] += t1
                del active[k]
                up = np.delete(up, k)
                continue
            t = min(t1, t2)
            x = x + t * z
            up[:-1] -= t * r
            up[-1] += t
            if t2 <= t1:
                active.append(p)
                u = up
                break
            del active[k]
            up = np.delete(up, k)
    return {tags[j][0]: tags[j][1] for j in active}, it, False


def _solve_kkt(h: np.ndarray, f: np.ndarray, rows: np.ndarray, lo: np.ndarray,
               hi: np.ndarray, idx: list[int], work: dict[int, int]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``[H M'; M 0] [x; lam] = [-f; b]`` for the working rows ``idx`` exactly."""
    n = h.shape[0]
    if not idx:
        return np.linalg.solve(h, -f), np.zeros(0)
    m = rows[idx]
    b = np.array([hi[i] if work[i] > 0 else lo[i] for i in idx])
    k = len(idx)
    kkt = np.zeros((n + k, n + k))
    kkt[:n, :n] = h
    kkt[:n, n:] = m.T
    kkt[n:, :n] = m
    rhs = np.concatenate([-f, b])
    try:
        sol = np.linalg.solve(kkt, rhs)
        solve = lambda r: np.linalg.solve(kkt, r)  # noqa: E731
    except np.linalg.LinAlgError:
        # Linearly dependent working rows (degenerate vertex): minimum-norm multipliers.
        pinv = np.linalg.pinv(kkt)
        sol = pinv @ rhs
        solve = lambda r: pinv @ r  # noqa: E731
    # Iterative refinement: the KKT matrix mixes Hessian entries ~1e3 with unit rows, so
    # one solve loses a few digits; three corrections recover them.
    for _ in range(3):
        sol = sol + solve(rhs - kkt @ sol)
    return sol[:n], sol[n:]
